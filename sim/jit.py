"""Lazy access to the sim's compiled kernels (``sim.kernels``): numba is imported, and the
kernels loaded from its cache, by the first ``WheelDrive`` built, before any step runs, so a
process that imports the sim without building a world (the CLI, most host modules) does not pay
for it."""

from __future__ import annotations

from functools import cache
from types import ModuleType


@cache
def kernels() -> ModuleType:
    """The ``sim.kernels`` module, imported on first use."""
    from sim import kernels as k

    return k
