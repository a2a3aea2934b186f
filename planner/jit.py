"""Lazy access to the planner's compiled kernels (``planner.kernels``) through the one loader
of ``core.jit``: numba is imported, and the kernels loaded from its cache, by the first call
that needs them, so a process that imports the planner without planning (the CLI, most tests)
does not pay for it."""

from __future__ import annotations

from types import ModuleType

from core import jit


def kernels() -> ModuleType:
    """The ``planner.kernels`` module, imported on first use."""
    return jit.kernels("planner.kernels")
