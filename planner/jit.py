"""Lazy access to the compiled kernels (``planner.kernels``): numba is imported, and the
kernels loaded from its cache, by the first call that needs them, so a process that imports
the planner without planning (the CLI, most tests) does not pay for it."""

from __future__ import annotations

from functools import cache
from types import ModuleType


@cache
def kernels() -> ModuleType:
    """The ``planner.kernels`` module, imported on first use."""
    from planner import kernels as k

    return k
