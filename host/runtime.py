"""Loops that drive nodes: lock-step on the simulation clock, or paced to the wall clock.

In lock-step every node ticks at its period on one ``SimClock``; after each node the bus is settled
so the next node sees exactly what was published. Delivery goes through real Zenoh sessions, yet the
run is reproducible, and as fast as the CPU allows. With ``speed`` > 0 the same loop sleeps so that
simulated time runs at ``speed`` × real time.

A part process on its own (``smallsize radio``, ``sim serve``) runs one tick function on the
monotonic clock with ``run_paced``.
"""

from __future__ import annotations

import atexit
import gc
import time
from collections.abc import Callable
from dataclasses import dataclass

from core.bus import Bus
from core.clock import NS_PER_S, Clock, SimClock


def freeze_heap() -> None:
    """Call once set-up is done, just before a process's loop: collect, then move every object
    alive into the permanent generation (``gc.freeze``), so that the collector's full scans
    during the loop no longer walk the ~116 k objects of the imported stack (modules, numba,
    protobuf, Zenoh): one full scan of them was 65 ms CPU here, a stall of several frames each
    time one came due. Objects made in the loop are collected as before (docs/match.md). At
    exit the heap is unfrozen, so the interpreter's last collection frees the frozen objects too
    (frozen, Ruckig's nanobind objects were reported as leaked at every exit)."""
    gc.collect()
    gc.freeze()
    atexit.unregister(gc.unfreeze)      # once, however often a process freezes
    atexit.register(gc.unfreeze)


def collect_due(t_ns: int | None = None) -> int | None:
    """Run the collection the interpreter has coming, now, once it is half due: the generation
    it would pick (the oldest whose count is above its threshold; the youngest at least), when
    the youngest's count of new objects has reached half its threshold; the generation
    collected, or None. A lock-step stack runs it after its radio's tick (``host.stack.
    after_packets``), so that the young collections, ~0.1-0.2 ms each, come between frames
    instead of inside one (in the loop bench they fell in 13 of 199 frames). The interpreter's
    own schedule is kept (each young collection still counts toward the next older one) except
    that a full collection comes as soon as its count is due, without CPython's extra wait for a
    quarter of the long-lived objects to be new: after ``freeze_heap`` it scans only what the
    loop made. ``t_ns`` is unused (a ``Lockstep`` task passes the step's instant)."""
    count, threshold = gc.get_count(), gc.get_threshold()
    if not gc.isenabled() or threshold[0] <= 0 or count[0] < threshold[0] // 2:
        return None
    generation = next((g for g in (2, 1) if threshold[g] > 0 and count[g] > threshold[g]), 0)
    gc.collect(generation)
    return generation


def embedded_ready() -> None:
    """Just before the embedded stack's loop (``smallsize match``, the loop bench): the compiled
    kernels of the tracker and the planner loaded (loaded by their first frame instead, they
    stalled it by ~1 s), then the heap frozen (``freeze_heap``)."""
    from planner.jit import kernels as planner_kernels
    from vision.jit import tracker_kernels

    planner_kernels()
    tracker_kernels()
    freeze_heap()


@dataclass
class Task:
    """A node's tick function and how often it runs (``period_ns`` a multiple of the step)."""

    name: str
    period_ns: int
    tick: Callable[[int], None]


class Lockstep:
    """Runs tasks in order at each multiple of their period on a stepped clock."""

    def __init__(self, bus: Bus, clock: SimClock, step_ns: int, tasks: list[Task],
                 settle_timeout_s: float = 2.0) -> None:
        for task in tasks:
            if task.period_ns % step_ns:
                raise ValueError(f"task {task.name}: period {task.period_ns} ns is not a multiple "
                                 f"of the step {step_ns} ns")
        self.bus = bus
        self.clock = clock
        self.step_ns = step_ns
        self.tasks = tasks
        self.settle_timeout_s = settle_timeout_s   # how long a stage's delivery may take

    def step(self) -> int:
        """Advance one step and tick every task that is due; returns the new time."""
        t = self.clock.advance(self.step_ns)
        for task in self.tasks:
            if t % task.period_ns == 0:
                task.tick(t)
                self.bus.settle(self.settle_timeout_s)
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
                    time.sleep(ahead_ns / NS_PER_S)


@dataclass
class PacedStats:
    """What a ``run_paced`` loop did: ticks run, and deadlines skipped because it ran late."""

    ticks: int = 0
    skipped: int = 0


def run_paced(tick: Callable[[int], None], period_ns: int, clock: Clock,
              should_stop: Callable[[], bool],
              sleep: Callable[[float], None] = time.sleep) -> PacedStats:
    """Call ``tick(t_ns)`` every ``period_ns`` of ``clock`` until ``should_stop()`` is true.

    ``t_ns`` is the clock reading as the tick starts. Deadlines are absolute (start + k·period), so
    jitter does not accumulate; after a tick that ends more than a period late, the missed
    deadlines are skipped (counted) instead of run back to back, since a burst of stale ticks helps
    nobody. ``should_stop`` is checked before every tick and after every sleep.
    """
    if period_ns <= 0:
        raise ValueError(f"run_paced: period_ns must be > 0, got {period_ns}")
    stats = PacedStats()
    next_ns = clock.now_ns()
    while not should_stop():
        now = clock.now_ns()
        if now < next_ns:
            sleep((next_ns - now) / NS_PER_S)
            continue
        tick(now)
        stats.ticks += 1
        next_ns += period_ns
        behind = clock.now_ns() - next_ns
        if behind >= period_ns:
            missed = behind // period_ns
            next_ns += missed * period_ns
            stats.skipped += missed
    return stats
