"""Lazy access to the compiled kernels of the detector (``vision.kernels``) and the tracker
(``vision.tracker_kernels``): numba is imported, and the kernels loaded from its cache, by the
first call that needs them, so a process that imports vision without detecting or tracking (the
CLI, most tests) does not pay for it. A command that detects or tracks in a loop calls the
loader before it."""

from __future__ import annotations

from functools import cache
from types import ModuleType


@cache
def kernels() -> ModuleType:
    """The ``vision.kernels`` module (the detector's), imported on first use."""
    from vision import kernels as k

    return k


@cache
def tracker_kernels() -> ModuleType:
    """The ``vision.tracker_kernels`` module, imported on first use."""
    from vision import tracker_kernels as k

    return k
