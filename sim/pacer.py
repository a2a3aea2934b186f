"""Pacing a simulator that serves the bus on its own (``smallsize sim serve``) to the wall clock."""

from __future__ import annotations

from collections.abc import Callable

from core.clock import Clock
from sim.node import SimNode

MAX_CATCH_UP_STEPS = 50      # behind by more physics steps than this: drop the lag (re-anchor)
STEP_SLICE = 200             # requested single steps run per wall period at most, so a large
                             # request never keeps the loop from seeing SIGTERM


class SimPacer:
    """Keeps sim time at ``node.speed`` × wall time, one call per wall period.

    Each call answers the pending ``sim/control`` queries, runs requested single steps (at most
    ``STEP_SLICE`` and ``budget_ns`` of wall time per call; the rest in the next calls, so the
    process can stop in between), and then (unless paused and once no requested step is left)
    steps the world until sim time has caught up with the wall clock. Sim time that falls more than
    ``MAX_CATCH_UP_STEPS`` behind is given up (``lag_resets``) rather than run in a burst. Speed 0
    steps for ``budget_ns`` of wall time per call. ``step`` is one physics step of whatever the
    sim drives (default: the node alone; ``smallsize match``: its whole lock-step loop, so pausing
    the sim pauses every stage with it).
    """

    def __init__(self, node: SimNode, clock: Clock, budget_ns: int,
                 step: Callable[[], object] | None = None) -> None:
        self.node = node
        self.clock = clock
        self.budget_ns = budget_ns
        self.steps = 0
        self.lag_resets = 0
        self._anchor: tuple[int, int, float] | None = None   # (wall ns, sim ns, speed)
        self._step_once = step or (lambda: node.tick(node.t_ns + node.world.dt_ns))

    def _step(self) -> None:
        self._step_once()
        self.steps += 1

    def tick(self, wall_ns: int) -> None:
        node = self.node
        node.serve_control()
        if node.pending_steps:
            self._anchor = None
            deadline = self.clock.now_ns() + self.budget_ns
            for _ in range(min(node.pending_steps, STEP_SLICE)):
                self._step()
                node.pending_steps -= 1
                if self.clock.now_ns() >= deadline:
                    break
            if node.pending_steps:
                return
        if node.paused:
            self._anchor = None
            return
        if node.speed == 0:
            deadline = wall_ns + self.budget_ns
            while self.clock.now_ns() < deadline:
                self._step()
            self._anchor = None
            return
        if self._anchor is None or self._anchor[2] != node.speed:
            self._anchor = (wall_ns, node.t_ns, node.speed)
        wall0, sim0, speed = self._anchor
        target = sim0 + (wall_ns - wall0) * speed
        for _ in range(MAX_CATCH_UP_STEPS):
            if node.t_ns >= target:
                return
            self._step()
        if node.t_ns < target:
            self.lag_resets += 1
            self._anchor = None
