"""Path-following references (line, circle, waypoints) and their closed-loop tracking, including
the paper's line (149, 333) → (468, 136) mm and its 100 mm circle at 0.25 m/s."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from control.config import RobotConfig
from core.clock import NS_PER_S
from core.msgs import (
    CircleGoal,
    LineGoal,
    RefCommand,
    WaypointsGoal,
)
from planner.config import PlannerConfig
from planner.follow import CircleReference, PathReference, reference_from_goal
from planner.motion import Goals, Mode, MotionPlanner
from planner.plant import KinematicPlant, simulate
from planner.rules import robot_rules

CFG = PlannerConfig()
LIM = CFG.limits
ROBOT = RobotConfig()
RULES = robot_rules(RefCommand.FORCE_START, "blue", [1], 0, rules=CFG.rules, limits=LIM)
LIMS = (LIM.max_accel_mps2, LIM.max_brake_mps2, LIM.max_jerk_mps3)
P0, P1 = np.array([0.149, 0.333]), np.array([0.468, 0.136])


def _noisy(seed, pos_sigma=0.0013, heading_sigma=0.01, vel_sigma=0.02):
    """The sim's realistic vision noise on what the planner sees."""
    rng = np.random.default_rng(seed)

    def sense(pose, vel):
        pose = pose + rng.normal(0.0, 1.0, pose.shape) * [pos_sigma, pos_sigma, heading_sigma]
        return pose, vel + rng.normal(0.0, vel_sigma, vel.shape)

    return sense


def _follow(ref, start_pose, ticks, tau_s=None, delay_s=0.045, sense=None):
    cfg = CFG if tau_s is None else msgspec.structs.replace(
        CFG, feedback=msgspec.structs.replace(CFG.feedback, actuator_tau_s=tau_s))
    planner = MotionPlanner(cfg, dict.fromkeys(range(1), ROBOT))
    plant = KinematicPlant([start_pose], tau_s=cfg.feedback.actuator_tau_s, cmd_delay_s=0.01,
                           vision_delay_s=delay_s)
    goals = Goals(np.array([Mode.PATH]), np.zeros((1, 3)), (ref,))
    return simulate(planner, plant, ticks, goals, RULES, sense=sense)


def test_line_reference_stays_on_the_line_within_limits():
    ref = PathReference([P0, P1], 0.3, 0.3, *LIMS)
    t = np.linspace(0.0, ref.duration_s + 0.5, 2000)
    pos, vel, acc = ref.at(t)
    u = (P1 - P0) / np.linalg.norm(P1 - P0)
    assert np.abs((pos[:, :2] - P0) @ np.array([-u[1], u[0]])).max() < 1e-12
    along = (pos[:, :2] - P0) @ u
    assert along.min() >= -1e-12 and along.max() <= np.linalg.norm(P1 - P0) + 1e-12
    speed = np.linalg.norm(vel[:, :2], axis=1)
    assert speed.max() == pytest.approx(0.3, rel=1e-9)
    a_along = acc[:, :2] @ u
    assert a_along.max() <= LIM.max_accel_mps2 + 1e-9
    assert a_along.min() >= -LIM.max_brake_mps2 - 1e-9
    assert np.allclose(pos[0, :2], P0) and np.allclose(pos[-1, :2], P1)
    assert speed[0] == 0.0 and speed[-1] < 1e-12
    assert np.all(pos[:, 2] == 0.3)
    assert ref.duration_s > np.linalg.norm(P1 - P0) / 0.3


def test_circle_reference_radius_speed_and_total_acceleration():
    ref = CircleReference((1.0, -0.5), 0.05, 0.25, True, 2.0, 0.0, 0.3, LIM.max_accel_mps2,
                          LIM.max_jerk_mps3)
    t = np.linspace(0.0, ref.duration_s + 0.2, 4000)
    pos, vel, acc = ref.at(t)
    radius = np.hypot(pos[:, 0] - 1.0, pos[:, 1] + 0.5)
    assert np.abs(radius - 0.05).max() < 1e-12
    speed = np.linalg.norm(vel[:, :2], axis=1)
    assert speed.max() == pytest.approx(0.25, rel=1e-9)
    assert np.linalg.norm(acc[:, :2], axis=1).max() <= LIM.max_accel_mps2 * (1 + 1e-9)
    angle = np.unwrap(np.arctan2(pos[:, 1] + 0.5, pos[:, 0] - 1.0))
    assert np.all(np.diff(angle) >= -1e-12)                           # counter-clockwise
    assert angle[-1] - angle[0] == pytest.approx(4 * math.pi, abs=1e-9)
    # the velocity is tangent: perpendicular to the radius
    radial = np.column_stack([pos[:, 0] - 1.0, pos[:, 1] + 0.5])
    assert np.abs(np.sum(radial * vel[:, :2], axis=1)).max() < 1e-12
    cw = CircleReference((0.0, 0.0), 0.05, 0.25, False, 1.0, 0.0, 0.0, 3.0, 50.0)
    p, _, _ = cw.at([0.0, 0.2])
    assert p[1, 1] < 0.0                                               # clockwise goes down


def test_waypoints_are_passed_at_rest_in_order():
    pts = [(0.0, 0.0), (0.5, 0.0), (0.5, 0.4), (-0.2, 0.4)]
    ref = PathReference(pts, 0.0, 1.0, *LIMS)
    t = np.linspace(0.0, ref.duration_s, 3000)
    pos, vel, _ = ref.at(t)
    for p in pts:
        d = np.hypot(pos[:, 0] - p[0], pos[:, 1] - p[1])
        k = int(np.argmin(d))
        assert d[k] < 2e-3
        assert np.linalg.norm(vel[k, :2]) < 0.05
    visits = [int(np.argmin(np.hypot(pos[:, 0] - p[0], pos[:, 1] - p[1]))) for p in pts]
    assert visits == sorted(visits)


def test_paper_line_is_tracked_closely_with_vision_noise():
    ref = PathReference([P0, P1], 0.0, 0.3, *LIMS)
    log = _follow(ref, [*P0, 0.0], 260, sense=_noisy(6))
    pos = log["pose"][:, 0]
    u = (P1 - P0) / np.linalg.norm(P1 - P0)
    cross = (pos[:, :2] - P0) @ np.array([-u[1], u[0]])
    assert np.sqrt(np.mean(cross**2)) < 1.5e-3
    end = np.hypot(*(pos[-1, :2] - P1))
    assert end < 5e-3
    assert abs(math.degrees(pos[-1, 2])) < 2.0


def test_paper_line_with_the_papers_90_ms_drive_and_40_ms_delay():
    ref = PathReference([P0, P1], 0.0, 0.3, *LIMS)
    log = _follow(ref, [*P0, 0.0], 260, tau_s=0.09, delay_s=0.04)
    pos = log["pose"][:, 0]
    u = (P1 - P0) / np.linalg.norm(P1 - P0)
    cross = (pos[:, :2] - P0) @ np.array([-u[1], u[0]])
    assert np.abs(cross).max() < 1e-4
    along = (pos[:, :2] - P0) @ u
    t = log["t_ns"] / NS_PER_S
    ref_along = (ref.at(t - t[0])[0][:, :2] - P0) @ u
    assert np.abs(along - ref_along).max() < 0.02                      # on schedule too
    assert np.hypot(*(pos[-1, :2] - P1)) < 1e-3


@pytest.mark.parametrize("tau_s", [None, 0.09])
def test_paper_circle_radial_error_is_small(tau_s):
    ref = CircleReference((0.0, 0.0), 0.05, 0.25, True, 2.0, 0.0, -math.pi / 2,
                          LIM.max_accel_mps2, LIM.max_jerk_mps3)
    log = _follow(ref, [0.0, -0.05, 0.0], int(ref.duration_s * 100) + 20, tau_s=tau_s,
                  sense=_noisy(7))
    pos = log["pose"][:, 0]
    radial = np.hypot(pos[:, 0], pos[:, 1]) - 0.05
    assert np.sqrt(np.mean(radial**2)) < 2e-3
    swept = np.unwrap(np.arctan2(pos[:, 1], pos[:, 0]))
    assert swept[-1] - swept[0] == pytest.approx(4 * math.pi, abs=0.05)


def test_a_robot_away_from_the_path_drives_to_its_start_first():
    ref = PathReference([P0, P1], 0.5, 0.3, *LIMS)
    log = _follow(ref, [-0.6, -0.4, -1.0], 400)
    pos = log["pose"][:, 0]
    near_start = np.hypot(pos[:, 0] - P0[0], pos[:, 1] - P0[1]) < 0.01
    assert near_start.any()
    first = int(np.argmax(near_start))
    u = (P1 - P0) / np.linalg.norm(P1 - P0)
    cross = (pos[first:, :2] - P0) @ np.array([-u[1], u[0]])
    assert np.abs(cross).max() < 0.01
    assert np.hypot(*(pos[-1, :2] - P1)) < 2e-3
    assert abs(pos[-1, 2] - 0.5) < math.radians(1)


def test_references_from_goal_messages():
    line = reference_from_goal(LineGoal(x0_m=0.149, y0_m=0.333, x1_m=0.468, y1_m=0.136,
                                        theta_rad=0.0, speed_mps=0.3), (0.0, 0.0), LIM)
    assert np.allclose(line.start_pose, [0.149, 0.333, 0.0])
    circle = reference_from_goal(CircleGoal(cx_m=1.0, cy_m=0.0, radius_m=0.05, speed_mps=0.25,
                                            theta_rad=0.0), (1.0, 1.0), LIM)
    assert np.allclose(circle.start_pose[:2], [1.0, 0.05])             # nearest point
    fast = reference_from_goal(WaypointsGoal(points_m=((0.0, 0.0), (3.0, 0.0)), theta_rad=0.0,
                                             speed_mps=9.0), (0.0, 0.0), LIM, speed_cap_mps=1.4)
    _, vel, _ = fast.at(np.linspace(0, fast.duration_s, 500))
    assert np.linalg.norm(vel[:, :2], axis=1).max() == pytest.approx(1.4)


def test_impossible_references_are_refused_with_the_reason():
    with pytest.raises(ValueError, match=r"speed_mps 2\.0 needs"):
        CircleReference((0.0, 0.0), 0.05, 2.0, True, 1.0, 0.0, 0.0, 3.0, 50.0)
    with pytest.raises(ValueError, match="all points coincide"):
        PathReference([(1.0, 1.0), (1.0, 1.0)], 0.0, 1.0, *LIMS)
    with pytest.raises(ValueError, match="speed_mps must be"):
        PathReference([(0.0, 0.0), (1.0, 1.0)], 0.0, -1.0, *LIMS)
    with pytest.raises(ValueError, match=r"points must be \(P ≥ 2, 2\)"):
        PathReference([(0.0, 0.0)], 0.0, 1.0, *LIMS)

