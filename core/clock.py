"""Clocks that give ``t_ns``: the monotonic wall clock and a stepped simulation clock.

Pure stages take time as an argument; only a node's loop reads a clock.
"""

from __future__ import annotations

import time
from typing import Protocol

#: The one home of the nanoseconds in a second; every other time unit is derived from it.
NS_PER_S = 1_000_000_000
NS_PER_MS = NS_PER_S // 1000


class Clock(Protocol):
    """Anything that tells the current instant in integer nanoseconds."""

    def now_ns(self) -> int: ...


class MonotonicClock:
    """``time.monotonic_ns()``: the clock of real hardware runs."""

    def now_ns(self) -> int:
        return time.monotonic_ns()


class SimClock:
    """A clock that moves only when the simulation steps it."""

    def __init__(self, start_ns: int = 0) -> None:
        self._t_ns = int(start_ns)

    def now_ns(self) -> int:
        return self._t_ns

    def advance(self, dt_ns: int) -> int:
        """Move forward by ``dt_ns`` (> 0) and return the new time."""
        if dt_ns <= 0:
            raise ValueError(f"SimClock.advance: dt_ns must be positive, got {dt_ns}")
        self._t_ns += int(dt_ns)
        return self._t_ns

