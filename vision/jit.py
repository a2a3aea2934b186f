"""Lazy access to the compiled kernels (``vision.kernels``): numba is imported, and the kernels
loaded from its cache, by the first call that needs them, so a process that imports vision
without tracking (the CLI, the detector's tests) does not pay for it."""

from __future__ import annotations

from functools import cache
from types import ModuleType


@cache
def kernels() -> ModuleType:
    """The ``vision.kernels`` module, imported on first use."""
    from vision import kernels as k

    return k
