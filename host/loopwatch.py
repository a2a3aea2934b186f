"""Watching the loop: per-stage costs and the end-to-end latency of each camera frame.

Pure: every call takes the instants it is about (``t_ns`` on the stack's clock, costs in wall
nanoseconds); ``host.loop_status`` feeds it from a running loop and publishes what it says.

A frame is followed through a chain of stages (tracker → planner → radio by default): it enters
with ``frame`` (its capture instant, and what it cost before the chain: the detector's run in
frames mode), waits at the input of each stage, and moves on when that stage runs and passes its
output on (the tracker published a world, the radio sent every robot its packet). A newer frame
waiting at the same input replaces the older one (``superseded``): the loop acts on the newest
picture. A frame that leaves the last stage is done: its latency is that stage's instant minus
the capture instant, its compute the sum of the costs of the runs that carried it.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from core.clock import NS_PER_S
from core.msgs import GameState, LoopStats, StageTiming

NS_PER_MS = 1_000_000
CHAIN = ("tracker", "planner", "radio")
#: Samples kept per stage (a window of a 1 kHz stage at most this long is exact).
MAX_SAMPLES = 4096


@dataclass(frozen=True)
class _Token:
    t_capture_ns: int
    cost_ns: int


def _ms(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) / NS_PER_MS


class LoopWatch:
    """Stage costs and frame latencies over the last ``window_ns`` of the stack's clock."""

    def __init__(self, chain: Sequence[str] = CHAIN, window_ns: int = NS_PER_S) -> None:
        if not chain:
            raise ValueError("LoopWatch: the chain needs at least one stage")
        if window_ns <= 0:
            raise ValueError(f"LoopWatch: window_ns must be > 0, got {window_ns}")
        self.chain = tuple(chain)
        self._index = {name: k for k, name in enumerate(self.chain)}
        self.window_ns = window_ns
        self._waiting: list[_Token | None] = [None] * len(self.chain)
        self._costs: dict[str, deque[tuple[int, int]]] = {}
        self._done: deque[tuple[int, int, int]] = deque(maxlen=MAX_SAMPLES)
        self._marks: deque[tuple[int, int]] = deque()
        self.frames_in = 0
        self.frames_done = 0
        self.superseded = 0
        self._first_ns: int | None = None     # the first run seen: the window starts no earlier

    def frame(self, t_capture_ns: int, cost_ns: int = 0) -> None:
        """A frame captured at ``t_capture_ns`` reached the chain's first stage, having cost
        ``cost_ns`` of wall time on the way (0 when it arrived ready)."""
        self.frames_in += 1
        self._wait(0, _Token(t_capture_ns, cost_ns))

    def ran(self, stage: str, t_ns: int, cost_ns: int, passed: bool = True,
            idle: bool = False) -> None:
        """Stage ``stage`` ran at ``t_ns`` for ``cost_ns`` of wall time; ``passed``: it passed
        its output on (what waited at its input goes on with it); ``idle``: it had nothing to
        do (a poll that found nothing), so the run is not one of the stage's cost samples."""
        if self._first_ns is None:
            self._first_ns = t_ns
        if not idle:
            samples = self._costs.get(stage)
            if samples is None:
                samples = self._costs[stage] = deque(maxlen=MAX_SAMPLES)
            samples.append((t_ns, cost_ns))
        k = self._index.get(stage)
        if k is None or not passed or self._waiting[k] is None:
            return
        token = self._waiting[k]
        self._waiting[k] = None
        token = _Token(token.t_capture_ns, token.cost_ns + cost_ns)
        if k + 1 < len(self.chain):
            self._wait(k + 1, token)
        else:
            self.frames_done += 1
            self._done.append((t_ns, t_ns - token.t_capture_ns, token.cost_ns))

    def _wait(self, k: int, token: _Token) -> None:
        old = self._waiting[k]
        if old is not None:
            self.superseded += 1
            if old.t_capture_ns > token.t_capture_ns:   # an older frame never replaces a newer
                return
        self._waiting[k] = token

    def stats(self, t_ns: int, wall_ns: int, robots_seen: int = 0) -> LoopStats:
        """The figures of the window ending at ``t_ns`` (``wall_ns``: the wall clock now, for
        the speed of the stack's clock against it)."""
        start = t_ns - self.window_ns
        self._marks.append((t_ns, wall_ns))
        while len(self._marks) > 1 and self._marks[1][0] <= start:   # keep one at the start
            self._marks.popleft()
        t0, w0 = self._marks[0]
        speed = (t_ns - t0) / (wall_ns - w0) if wall_ns > w0 and t_ns > t0 else None
        stages = []
        for name, samples in self._costs.items():
            while samples and samples[0][0] < start:
                samples.popleft()
            if not samples:
                continue
            cost = np.fromiter((c for _, c in samples), float, len(samples))
            stages.append(StageTiming(stage=name, runs=len(cost),
                                      mean_ms=float(cost.mean()) / NS_PER_MS,
                                      p50_ms=_ms(cost, 50), p99_ms=_ms(cost, 99),
                                      max_ms=float(cost.max()) / NS_PER_MS))
        while self._done and self._done[0][0] < start:
            self._done.popleft()
        out = {}
        if self._done:
            done = np.array(self._done, float)
            out = {"latency_p50_ms": _ms(done[:, 1], 50), "latency_p99_ms": _ms(done[:, 1], 99),
                   "compute_p50_ms": max(0.0, _ms(done[:, 2], 50)),
                   "compute_p99_ms": max(0.0, _ms(done[:, 2], 99))}
        frames = len(self._done)
        span_ns = t_ns - max(start, self._first_ns if self._first_ns is not None else start)
        return LoopStats(t_ns=t_ns, window_s=self.window_ns / NS_PER_S, frames=frames,
                         frames_hz=frames * NS_PER_S / span_ns if span_ns > 0 else 0.0,
                         speed=speed,
                         robots_seen=robots_seen, stages=tuple(stages), **out)


def status_line(stats: LoopStats | None, game: GameState | None, t_s: float,
                stages: Iterable[str] = ("vision", "tracker", "play", "planner", "radio")) -> str:
    """The one-line live status: time, robots seen, loop rate, latency, score, referee state."""
    parts = [f"{t_s:7.1f} s"]
    if stats is None:
        parts.append("waiting for the loop")
    else:
        parts.append(f"{stats.robots_seen} robots seen")
        speed = f" ×{stats.speed:.2f}" if stats.speed is not None else ""
        parts.append(f"{stats.frames_hz:.0f} frames/s{speed}")
        if stats.latency_p50_ms is None:
            parts.append("latency -")
        else:
            parts.append(f"latency {stats.latency_p50_ms:.1f}/{stats.latency_p99_ms:.1f} ms "
                         f"(compute {stats.compute_p50_ms:.2f}/{stats.compute_p99_ms:.2f} ms)")
        cost = {s.stage: s.p50_ms for s in stats.stages}
        shown = [f"{name} {cost[name]:.2f}" for name in stages if name in cost]
        if shown:
            parts.append("ms " + " ".join(shown))
    if game is None:
        parts.append("no referee")
    else:
        blue = game.blue.score if game.blue is not None else 0
        yellow = game.yellow.score if game.yellow is not None else 0
        parts.append(f"blue {blue}:{yellow} yellow")
        parts.append(game.command.name)
    return " | ".join(parts)
