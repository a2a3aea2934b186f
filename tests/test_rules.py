"""Referee rules: HALT stops every robot within 2 s, STOP holds 1.5 m/s and 0.5 m from the ball,
free kicks, ball placement, and who may enter which defense area."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.config import RobotConfig
from core.geometry import field
from core.msgs import RefCommand
from planner.config import PlannerConfig
from planner.motion import Goals, MotionPlanner, build_obstacles
from planner.plant import KinematicPlant, simulate
from planner.rules import robot_rules

CFG = PlannerConfig()
ROBOT = RobotConfig()
GEO = field("B")
TAU = CFG.feedback.actuator_tau_s
BALL = np.array([0.5, 0.2])


def _rules(command, n=3, keeper=0, **kw):
    return robot_rules(command, "blue", range(n), keeper, rules=CFG.rules, limits=CFG.limits,
                       **kw)


def _run(pose, goals, ticks, rules_at, body=None, ball=None):
    n = len(pose)
    planner = MotionPlanner(CFG, dict.fromkeys(range(n), ROBOT))
    plant = KinematicPlant(pose, tau_s=TAU, dt_s=0.002, body=body)

    def obstacles(t_ns, seen_pose, seen_vel):
        return build_obstacles(CFG, GEO, -1, rules_at(t_ns), seen_pose, seen_vel,
                               np.ones(n, bool), np.zeros((0, 2)), np.zeros((0, 2)),
                               ball_xy=ball)

    return simulate(planner, plant, ticks, Goals.poses(goals), None, obstacles,
                    rules_at=rules_at)


def test_command_numbers_and_unknown_commands():
    assert [int(c) for c in (RefCommand.HALT, RefCommand.STOP, RefCommand.NORMAL_START,
                             RefCommand.FORCE_START)] == [0, 1, 2, 3]
    assert robot_rules(0, "blue", [0], 0, rules=CFG.rules, limits=CFG.limits).halt
    with pytest.raises(ValueError, match="unknown SSL command number 10"):
        robot_rules(10, "blue", [0], 0, rules=CFG.rules, limits=CFG.limits)
    with pytest.raises(ValueError, match="our_team"):
        robot_rules(1, "green", [0], 0, rules=CFG.rules, limits=CFG.limits)


def test_halt_brakes_every_robot_to_rest_within_2_s():
    rng = np.random.default_rng(3)
    n = 6
    heading = rng.uniform(-np.pi, np.pi, n)
    speed = np.linspace(0.5, 3.0, n)
    body = np.column_stack([speed * np.cos(heading), speed * np.sin(heading),
                            rng.uniform(-6.0, 6.0, n)])
    pose = np.column_stack([rng.uniform(-2, 2, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    halt = _rules(RefCommand.HALT, n)
    goals = pose.copy()
    goals[:, 0] += 2.0
    log = _run(pose, goals, 250, lambda t: halt, body=body)
    t = log["t_ns"] / 1e9
    v = np.hypot(log["vel"][..., 0], log["vel"][..., 1])
    w = np.abs(log["vel"][..., 2])
    assert v[0].max() > 2.5                                   # they were really moving
    after = t >= 2.0
    assert v[after].max() < 1e-3 and w[after].max() < 1e-2
    assert np.all(log["body"][after] == 0.0)                  # and are told to stand still
    accel = np.abs(np.diff(v, axis=0)) / np.diff(t)[:, None]
    assert accel.max() <= CFG.rules.halt_brake_mps2 * 1.15    # a controlled stop, not a crash
    stopped = np.argmax(v < 0.01, axis=0)
    assert t[stopped].max() < 1.0                             # in practice well inside 2 s


def test_halt_during_a_fast_drive():
    go, halt = _rules(RefCommand.FORCE_START, 1), _rules(RefCommand.HALT, 1)
    log = _run(np.array([[-3.0, 0.0, 0.0]]), np.array([[3.0, 0.0, 0.0]]), 300,
               lambda t: go if t < 1_000_000_000 else halt)
    t = log["t_ns"] / 1e9
    v = np.hypot(log["vel"][:, 0, 0], log["vel"][:, 0, 1])
    assert v[t < 1.0].max() > 2.0
    assert v[t >= 3.0].max() < 1e-3


def test_stop_holds_1_5_m_s_and_0_5_m_from_the_ball():
    go, stop = _rules(RefCommand.FORCE_START, 3), _rules(RefCommand.STOP, 3)
    pose = np.array([[-3.0, -1.0, 0.0], [-3.0, 1.0, 0.0], [BALL[0] + 0.25, BALL[1], 0.0]])
    goals = np.array([[3.0, -1.0, 0.0], [BALL[0] - 0.1, BALL[1] + 0.1, 0.0],   # at the ball
                      [BALL[0] + 0.3, BALL[1], 0.0]])                         # next to it
    t_stop = 1_000_000_000
    log = _run(pose, goals, 450, lambda t: go if t < t_stop else stop, ball=BALL)
    t = log["t_ns"] / 1e9
    v = np.hypot(log["vel"][..., 0], log["vel"][..., 1])
    assert v[t < 1.0, 0].max() > 2.5                            # robot 0 was fast before STOP
    settled = t >= 1.0 + 1.0                                    # within the rules' grace
    assert v[settled].max() <= CFG.rules.stop_speed_mps
    body_cmd = np.hypot(log["body"][..., 0], log["body"][..., 1])
    assert body_cmd[settled].max() <= CFG.rules.stop_speed_mps
    ball_gap = np.hypot(*(log["pose"][..., :2] - BALL).transpose(2, 0, 1)) - ROBOT.radius_m
    late = t >= 1.0 + 1.5
    assert ball_gap[late].min() >= CFG.rules.stop_ball_distance_m
    # robot 2 was too close when STOP came: it never gets closer while inside the 0.5 m
    gap2 = ball_gap[t >= 1.02, 2]
    inside = gap2[:-1] < CFG.rules.stop_ball_distance_m
    assert inside[0] and np.all(np.diff(gap2)[inside] >= -1e-4)
    # and robots parked where they were told, as close as the rule allows
    assert ball_gap[-1, 1] < CFG.rules.stop_ball_distance_m + CFG.rules.stop_ball_margin_m + 0.05


def test_free_kicks_and_kick_offs_per_team():
    ours = _rules(RefCommand.DIRECT_FREE_BLUE)
    theirs = _rules(RefCommand.DIRECT_FREE_YELLOW)
    need = CFG.rules.stop_ball_distance_m + CFG.rules.stop_ball_margin_m
    assert np.all(theirs.ball_clearance_m == pytest.approx(need))
    assert np.all(ours.ball_clearance_m == 0.0)
    assert ours.opp_defense_margin_m > theirs.opp_defense_margin_m
    assert ours.opp_defense_margin_m == pytest.approx(0.02 + CFG.rules.opponent_defense_distance_m)
    kickoff = _rules(RefCommand.PREPARE_KICKOFF_YELLOW)
    assert np.all(kickoff.ball_clearance_m == pytest.approx(need))
    assert not np.isfinite(ours.speed_cap_mps).any()


def test_ball_placement_corridor_only_for_the_opponents_placement():
    target = (2.0, 1.0)
    theirs = _rules(RefCommand.BALL_PLACEMENT_YELLOW, placement_target=target, ball_xy=BALL)
    ours = _rules(RefCommand.BALL_PLACEMENT_BLUE, placement_target=target, ball_xy=BALL)
    assert theirs.placement == (BALL[0], BALL[1], 2.0, 1.0)
    assert ours.placement is None
    assert np.all(theirs.speed_cap_mps <= CFG.rules.stop_speed_mps)
    # a robot whose goal is on the corridor parks beside it instead
    log = _run(np.array([[1.2, -1.0, 0.0]]), np.array([[1.25, 0.6, 0.0]]), 250,
               lambda t: _rules(RefCommand.BALL_PLACEMENT_YELLOW, 1, placement_target=target,
                                ball_xy=BALL), ball=BALL)
    p = log["pose"][:, 0, :2]
    a, b = BALL, np.array(target)
    s = np.clip((p - a) @ (b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    dist = np.hypot(*(p - (a + s[:, None] * (b - a))).T) - ROBOT.radius_m
    assert dist.min() >= CFG.rules.placement_distance_m


def test_stop_and_timeout_share_constraints_and_the_keeper_owns_the_area():
    stop, timeout = _rules(RefCommand.STOP, 4, keeper=2), _rules(RefCommand.TIMEOUT_BLUE, 4,
                                                                 keeper=2)
    for a, b in ((stop.speed_cap_mps, timeout.speed_cap_mps),
                 (stop.ball_clearance_m, timeout.ball_clearance_m)):
        assert np.array_equal(a, b)
    assert list(stop.own_defense) == [True, True, False, True]
    assert stop.plan_speed_mps.max() < stop.speed_cap_mps.min() <= CFG.rules.stop_speed_mps
    normal = _rules(RefCommand.NORMAL_START, 4, avoid_ball=[True, False, False, True])
    assert list(normal.ball_clearance_m > 0) == [True, False, False, True]
    assert normal.opp_defense_margin_m < stop.opp_defense_margin_m
    assert not normal.halt and math.isinf(normal.speed_cap_mps[0])
