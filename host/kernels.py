"""Every compiled-kernel module of the stack, compiled (or loaded from numba's on-disk cache)
at once: ``make`` runs ``python -m host.kernels`` after installing, so a fresh checkout pays
numba's compile (about 1 min CPU) there, not in the first plan, frame or step of a game or
test."""

from __future__ import annotations

import time

from core.jit import kernels

#: Each module with ``@njit`` kernels of explicit signatures (compiled when imported).
MODULES = ("planner.kernels", "vision.kernels", "vision.tracker_kernels", "sim.kernels",
           "control.kernels")


def load_all() -> dict[str, float]:
    """Import every kernel module; the CPU seconds each took."""
    took = {}
    for name in MODULES:
        start = time.process_time()
        kernels(name)
        took[name] = time.process_time() - start
    return took


if __name__ == "__main__":
    took = load_all()
    print("compiled kernels ready: " + ", ".join(f"{n} {s:.1f} s" for n, s in took.items()))
