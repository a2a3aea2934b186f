"""Lazy access to the compiled kernels of the detector (``vision.kernels``) and the tracker
(``vision.tracker_kernels``) through the one loader of ``core.jit``: numba is imported, and the
kernels loaded from its cache, by the first call that needs them, so a process that imports
vision without detecting or tracking (the CLI, most tests) does not pay for it. A command that
detects or tracks in a loop calls the loader before it."""

from __future__ import annotations

from types import ModuleType

from core import jit


def kernels() -> ModuleType:
    """The ``vision.kernels`` module (the detector's), imported on first use."""
    return jit.kernels("vision.kernels")


def tracker_kernels() -> ModuleType:
    """The ``vision.tracker_kernels`` module, imported on first use."""
    return jit.kernels("vision.tracker_kernels")
