"""Lazy access to compiled-kernel modules: numba is imported, and a module's kernels loaded from
its cache, by the first call that needs them, so a process that imports a package without
running its kernels (the CLI, most tests) does not pay for it."""

from __future__ import annotations

import importlib
from functools import cache
from types import ModuleType

#: The options of every ``@njit`` kernel: compiled once and cached on disk, the GIL released,
#: and numpy's error model (a division by zero gives inf/nan as in the numpy code it replaced).
JIT_OPTIONS = {"cache": True, "nogil": True, "error_model": "numpy"}


@cache
def kernels(module: str) -> ModuleType:
    """The kernel module ``module`` (e.g. ``"sim.kernels"``), imported on first use."""
    return importlib.import_module(module)
