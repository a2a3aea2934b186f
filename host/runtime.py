"""Loops that drive nodes: lock-step on the simulation clock, or paced to the wall clock.

In lock-step every node ticks at its period on one ``SimClock``; after each node the bus is settled
so the next node sees exactly what was published. Delivery goes through real Zenoh sessions, yet the
run is reproducible, and as fast as the CPU allows. With ``speed`` > 0 the same loop sleeps so that
simulated time runs at ``speed`` × real time.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from core.bus import Bus
from core.clock import SimClock


@dataclass
class Task:
    """A node's tick function and how often it runs (``period_ns`` a multiple of the step)."""

    name: str
    period_ns: int
    tick: Callable[[int], None]


class Lockstep:
    """Runs tasks in order at each multiple of their period on a stepped clock."""

    def __init__(self, bus: Bus, clock: SimClock, step_ns: int, tasks: list[Task]) -> None:
        for task in tasks:
            if task.period_ns % step_ns:
                raise ValueError(f"task {task.name}: period {task.period_ns} ns is not a multiple "
                                 f"of the step {step_ns} ns")
        self.bus = bus
        self.clock = clock
        self.step_ns = step_ns
        self.tasks = tasks

    def step(self) -> int:
        """Advance one step and tick every task that is due; returns the new time."""
        t = self.clock.advance(self.step_ns)
        for task in self.tasks:
            if t % task.period_ns == 0:
                task.tick(t)
                self.bus.settle()
        return t

    def run(self, duration_ns: int, speed: float = 0.0,
            should_stop: Callable[[], bool] = lambda: False) -> None:
        """Step until ``duration_ns`` of simulated time has passed (or ``should_stop``).

        ``speed`` 0 runs flat out; otherwise simulated time is paced to ``speed`` × wall time.
        """
        end = self.clock.now_ns() + duration_ns
        wall0 = time.monotonic_ns()
        sim0 = self.clock.now_ns()
        while self.clock.now_ns() < end and not should_stop():
            t = self.step()
            if speed > 0:
                ahead_ns = (t - sim0) / speed - (time.monotonic_ns() - wall0)
                if ahead_ns > 2_000_000:
                    time.sleep(ahead_ns / 1e9)
