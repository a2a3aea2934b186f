"""``planner.contact``: no command drives into an opponent faster than the robot can stop at the
touch, so a robot in contact never presses an opponent (at a line: off the field)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from control.config import RobotConfig
from control.kinematics import world_to_body
from core.clock import NS_PER_S
from core.geometry import field
from core.msgs import RefCommand
from planner.config import PlannerConfig
from planner.contact import _closing_limited_numpy, closing_limited
from planner.motion import Goals, MotionPlanner
from planner.rules import robot_rules

R = RobotConfig().radius_m
BRAKE = PlannerConfig().limits.max_brake_mps2
MARGIN = PlannerConfig().avoid.contact_margin_m
GEO = field("B")

coord = st.floats(-1.5, 1.5)
speed = st.floats(-3.0, 3.0)


def _toward(v, p, q) -> float:
    d = np.asarray(q, float) - np.asarray(p, float)
    return float(np.asarray(v) @ (d / np.hypot(*d)))


@settings(max_examples=150, deadline=None, derandomize=True)
@given(st.tuples(speed, speed), st.tuples(coord, coord), st.tuples(speed, speed))
def test_speed_toward_an_opponent_on_course_stops_at_the_touch(vel, opp, opp_vel):
    """The law, one opponent: on course to hit it, the speed toward it is at most √(2·a·gap),
    the gap between the bodies less the margin (whatever the opponent does: one pushed away
    moves away); never faster than asked; off course, unchanged."""
    p = np.zeros(2)
    if math.hypot(*opp) < 1e-3:
        return
    v = closing_limited([vel], [p], [opp], [opp_vel], [R], R, BRAKE, MARGIN)[0]
    d = np.asarray(opp)
    dist = math.hypot(*d)
    n = d / dist
    gap = max(dist - 2 * R - MARGIN, 0.0)
    allowed = math.sqrt(2 * BRAKE * gap)
    assert math.hypot(*v) <= math.hypot(*vel) + 1e-12
    assert float(v @ n) <= max(allowed, float(np.asarray(vel) @ n)) + 1e-9
    rel = np.asarray(vel) - np.asarray(opp_vel)
    closing = float(rel @ n)
    lateral = abs(rel[0] * d[1] - rel[1] * d[0]) / max(math.hypot(*rel), 1e-9)
    on_course = closing > 0 and (lateral < 2 * R or gap <= 0)
    if on_course:
        assert float(v @ n) <= allowed + 1e-9
    else:
        assert tuple(v) == tuple(vel)


@given(st.sampled_from([(-1, -1), (-1, 1), (1, -1), (1, 1)]), st.booleans())
@settings(max_examples=8, deadline=None, derandomize=True)
def test_never_presses_an_opponent_pinned_in_a_corner(corner, swap):
    """Self-play seed 4 in every corner: an opponent standing 5 cm inside both lines, ours
    coming at it from the field at 1.1 m/s and already touching (centres 0.17 m apart): no
    speed is left toward it (nothing pushes it over the lines), the speed along its side is
    kept."""
    sx, sy = corner
    hx, hy = GEO.half_length_m, GEO.half_width_m
    pinned = np.array([sx * (hx - 0.045), sy * (hy - 0.047)])
    inward = -np.array([sx, sy]) * (np.array([0.93, 0.37]) if not swap else np.array([0.37, 0.93]))
    inward /= np.hypot(*inward)
    ours = pinned + inward * 0.17
    vel = -inward * 1.1 + np.array([-inward[1], inward[0]]) * 0.3     # at it, and along its side
    v = closing_limited([vel], [ours], [pinned], [[0.0, 0.0]], [R], R, BRAKE, MARGIN)[0]
    assert _toward(v, ours, pinned) <= 1e-12
    side = np.array([-inward[1], inward[0]])
    assert math.isclose(float(v @ side), 0.3, abs_tol=1e-9)


def test_between_two_opponents_every_limit_holds():
    """Squeezed between two opponents whose cuts undo each other, the robot is slowed until it
    presses neither."""
    ours = np.zeros(2)
    opps = np.array([[0.17, 0.04], [-0.04, 0.17]])      # both touching it
    v = closing_limited([[0.8, 0.8]], [ours], opps, np.zeros((2, 2)), [R], R, BRAKE, MARGIN)[0]
    for q in opps:
        assert _toward(v, ours, q) <= 1e-9


def test_opponents_far_or_behind_leave_the_command_alone():
    v = np.array([[2.0, 0.5], [-1.0, 0.0]])
    pos = np.array([[0.0, 0.0], [1.0, 1.0]])
    opp = np.array([[-1.0, 0.0], [1.0, -1.0]])    # behind the first, beside the second's way
    assert np.array_equal(closing_limited(v, pos, opp, np.zeros((2, 2)), [R, R], R, BRAKE,
                                          MARGIN), v)


def test_planner_tick_cuts_the_command_into_a_touching_opponent():
    """``MotionPlanner.tick`` with ``opponents``: a robot planned through an opponent it touches
    is commanded no speed toward it, its robot-frame command the field one turned by its
    heading; without opponents (or with them far away) the commands are the planner's own."""
    cfg = PlannerConfig()
    robots = dict.fromkeys(range(2), RobotConfig())
    rules = robot_rules(RefCommand.FORCE_START, "blue", range(2), 9, rules=cfg.rules,
                        limits=cfg.limits)
    pose = np.array([[0.0, 0.0, 0.7], [2.0, 2.0, 0.0]])
    vel = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    goals = Goals.poses([[2.0, 0.0, 0.7], [2.0, 2.0, 0.0]])
    near = (np.array([[0.17, 0.0]]), np.zeros((1, 2)))
    far = (np.array([[-3.0, -2.0]]), np.zeros((1, 2)))
    out = {}
    for name, opp in (("none", None), ("far", far), ("near", near)):
        planner = MotionPlanner(cfg, robots)
        for k in range(3):
            t = k * round(cfg.tick_s * NS_PER_S)
            res = planner.tick(t, t, pose, vel, np.ones(2, bool), goals, rules, None,
                               opponents=opp)
        out[name] = res
    assert np.array_equal(out["far"].body, out["none"].body)
    assert out["none"].field[0, 0] > 0.5                  # the plan drives on through it
    cut = out["near"]
    assert cut.field[0, 0] <= 1e-9
    theta = cut.pred_pose[0, 2] + cut.field[0, 2] * cfg.tick_s / 2
    assert np.allclose(cut.body[0], world_to_body(cut.field[0], theta), atol=1e-9)
    assert np.array_equal(cut.body[1], out["none"].body[1])


pairs = st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), speed, speed),
                 min_size=0, max_size=6)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(pairs, pairs)
def test_the_compiled_form_is_the_numpy_one_to_the_last_bit(ours, theirs):
    """``closing_limited`` (one compiled call) equals its numpy reference bit for bit, robots
    and opponents crowded into 2 m × 2 m so that every kind of pair occurs (touching, on
    course, between two)."""
    a, b = (np.array(x, float).reshape(-1, 4) for x in (ours, theirs))
    args = (a[:, 2:], a[:, :2], b[:, :2], b[:, 2:], np.full(len(a), R), R, BRAKE, MARGIN)
    assert np.array_equal(closing_limited(*args), _closing_limited_numpy(*args))
