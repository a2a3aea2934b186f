"""Pacing ``sim serve`` to the wall clock, and the spawn formations of sim serve and match."""

from __future__ import annotations

import math

import numpy as np

from control.config import RobotConfig
from core.geometry import field
from sim.formation import rows
from sim.pacer import MAX_CATCH_UP_STEPS, STEP_SLICE, SimPacer

MS = 1_000_000


class FakeClock:
    def __init__(self, t_ns: int = 0) -> None:
        self.t_ns = t_ns

    def now_ns(self) -> int:
        return self.t_ns


class FakeSimNode:
    def __init__(self) -> None:
        self.t_ns = 0
        self.world = type("W", (), {"dt_ns": MS})()
        self.paused = False
        self.speed = 1.0
        self.pending_steps = 0
        self.controls = 0

    def serve_control(self) -> None:
        self.controls += 1

    def tick(self, t_ns: int) -> None:
        assert t_ns == self.t_ns + MS
        self.t_ns = t_ns


def test_sim_pacer_follows_speed_pause_steps_and_drops_lag():
    node, clock = FakeSimNode(), FakeClock(0)
    pacer = SimPacer(node, clock, budget_ns=MS)
    pacer.tick(0)
    pacer.tick(10 * MS)
    assert node.t_ns == 10 * MS                  # speed 1: sim time = wall time
    node.speed = 2.0
    pacer.tick(10 * MS)
    pacer.tick(15 * MS)
    assert node.t_ns == 20 * MS                  # re-anchored at the speed change
    node.paused, node.pending_steps = True, 3
    pacer.tick(100 * MS)
    assert node.t_ns == 23 * MS and node.pending_steps == 0
    node.pending_steps = 2 * STEP_SLICE + 1      # a large request runs in slices, one per tick
    for left in (STEP_SLICE + 1, 1, 0):
        pacer.tick(100 * MS)
        assert node.pending_steps == left
    node.t_ns = 23 * MS
    node.paused = False
    pacer.tick(100 * MS)
    pacer.tick(1000 * MS)                        # far behind: at most MAX_CATCH_UP steps, lag reset
    assert node.t_ns == 23 * MS + MAX_CATCH_UP_STEPS * MS and pacer.lag_resets == 1
    assert node.controls == 10


def test_rows_put_each_team_on_its_own_half_facing_the_other_goal():
    g = field("B")
    for team, sign, theta in (("blue", -1, 0.0), ("yellow", 1, math.pi)):
        spawns = rows(team, list(range(16)), g)
        xy = np.array([(x, y) for _, _, x, y, _ in spawns])
        assert np.all(np.sign(xy[:, 0]) == sign) and np.all(np.abs(xy[:, 0]) < g.half_length_m)
        assert np.all(np.abs(xy[:, 1]) < g.width_m / 2)
        gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(16)
        assert gaps.min() > 2 * RobotConfig().radius_m
        assert {th for *_, th in spawns} == {theta} and [s[1] for s in spawns] == list(range(16))
