"""Plan reuse: a kept translation plan is last tick's plan shifted in time, equal to a fresh
time-optimal solve from its reference state, and a changed goal or a new collision replans."""

from __future__ import annotations

import numpy as np

from control.config import RobotConfig
from core.clock import NS_PER_S
from core.geometry import field
from core.msgs import RefCommand
from planner.config import PlannerConfig
from planner.limits import Limits2D, solve_segments
from planner.motion import Goals, MotionPlanner, build_obstacles
from planner.plant import KinematicPlant
from planner.rules import robot_rules
from planner.segments import Segments
from planner.solver import RuckigSolver

CFG = PlannerConfig()
ROBOT = RobotConfig()
GEO = field("B")
TICK_NS = round(CFG.tick_s * NS_PER_S)
START = np.array([[-2.0, -1.0, 0.0], [0.0, -1.5, 0.5], [1.5, 1.0, -1.0]])
GOAL = np.array([[1.0, -1.0, 0.3], [0.0, 1.2, 0.5], [-0.5, 0.2, 2.0]])


def _rules(n=3):
    return robot_rules(RefCommand.FORCE_START, "blue", range(n), 9, rules=CFG.rules,
                       limits=CFG.limits)


def _run(planner, plant, goals, rules, ticks, t0=0, obstacles=lambda pose, vel: None,
         each=lambda t, out: None):
    t = t0
    out = None
    for _ in range(ticks):
        t_state, pose, vel = plant.observe()
        out = planner.tick(t, t_state, pose, vel, np.ones(len(pose), bool), goals, rules,
                           obstacles(pose, vel))
        each(t, out)
        plant.send(t, out.body)
        t += TICK_NS
        plant.run_until(t)
    return t, out


def _setup():
    planner = MotionPlanner(CFG, dict.fromkeys(range(3), ROBOT))
    plant = KinematicPlant(START, tau_s=CFG.feedback.actuator_tau_s,
                           cmd_delay_s=CFG.latency.radio_latency_s, vision_delay_s=0.04,
                           dt_s=0.002)
    return planner, plant


def test_shifted_segments_equal_the_original_later():
    seg = RuckigSolver(2).solve([[0.0, 0.0]], [[1.0, -0.5]], [[0.0, 0.0]], [[2.0, 1.0]],
                                [[2.0, 2.0]], [[3.0, 3.0]], [[-3.0, -3.0]], [[40.0, 40.0]])
    t = np.linspace(0.0, 3.0, 61)
    for dt in (0.0, 0.013, 0.4, 5.0):
        a = seg.shifted(dt).at(t)
        b = seg.at(t + dt)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_allclose(x, y, atol=1e-12)
        assert seg.shifted(dt).duration[0] == max(seg.duration[0] - dt, 0.0)


def test_kept_plan_equals_a_fresh_solve():
    """Straight drives from rest: every kept plan matches a fresh Ruckig solve from the same
    start state with the same limits (principle of optimality), to 1 µm and 1 µm/s."""
    planner, plant = _setup()
    goals = Goals.poses(GOAL)
    rules = _rules()
    lim = CFG.limits
    solver = RuckigSolver(2)
    t_s = np.linspace(0.0, 2.5, 101)
    kept = []

    def check(t, out):
        held = np.flatnonzero(out.held)
        for i in held:                                  # robot i's periodic replan tick
            assert (t // TICK_NS + i) % CFG.replan_ticks != 0
        if not len(held):
            return
        p0, v0, a0 = planner.last_start
        n = len(held)
        fresh = solve_segments(solver, p0[held, :2], v0[held, :2], a0[held, :2],
                               GOAL[held, :2], Limits2D(planner.speed_max_mps[held],
                                                        np.full(n, lim.max_accel_mps2),
                                                        np.full(n, lim.max_brake_mps2),
                                                        np.full(n, lim.max_jerk_mps3)))
        xy, _, t0 = planner.plans
        assert t0 == out.t_eff_ns
        mine = Segments(xy.seg.coef[:, held], xy.duration[held])
        for x, y in zip(mine.at(t_s), fresh.at(t_s), strict=True):
            np.testing.assert_allclose(x, y, atol=1e-6)
        np.testing.assert_allclose(mine.duration, fresh.duration, atol=1e-6)
        kept.append(n)

    _run(planner, plant, goals, rules, 150, each=check)
    assert sum(kept) >= 0.8 * 3 * 150                  # most robot-ticks kept their plan


def test_changed_goal_forces_a_replan():
    planner, plant = _setup()
    rules = _rules()
    t, out = _run(planner, plant, Goals.poses(GOAL), rules, 12)
    assert out.held.all()
    moved = GOAL.copy()
    moved[1, :2] += (0.3, 0.0)
    goals = Goals.poses(moved)
    t, out = _run(planner, plant, goals, rules, 1, t0=t)
    assert list(out.held) == [True, False, True]
    xy, _, _ = planner.plans
    end = xy.seg.at(np.array([xy.duration[1] + 0.1]))[0][1, 0]
    np.testing.assert_allclose(end, moved[1, :2], atol=1e-9)
    _, out = _run(planner, plant, goals, rules, 1, t0=t)
    assert out.held.all()                               # the new plan is kept from then on


def test_new_collision_forces_a_replan():
    """A robot appearing on robot 0's path: its kept plan collides, it is replanned at once
    (direct plan and candidates) to a collision-free detour; the others keep theirs."""
    planner, plant = _setup()
    rules = _rules()
    apart = GOAL.copy()
    apart[1:, :2] = [[0.0, -2.3], [2.5, 2.0]]           # paths that do not meet
    goals = Goals.poses(apart)
    blocker = np.array([[0.0, 2.5]])

    def obstacles(pose, vel):
        return build_obstacles(CFG, GEO, -1, rules, pose, vel, np.ones(3, bool), blocker,
                               np.zeros((1, 2)))

    t, out = _run(planner, plant, goals, rules, 12, obstacles=obstacles)
    assert out.held.all() and np.isinf(out.t_hit_s).all()
    _, pose, _ = plant.observe()
    blocker = np.array([[pose[0, 0] + 0.8, -1.0]])       # on robot 0's straight line ahead
    _, out = _run(planner, plant, goals, rules, 1, t0=t, obstacles=obstacles)
    assert list(out.held) == [False, True, True]
    assert out.detour[0] and out.candidates > 0
    assert np.isinf(out.t_hit_s).all()


def test_ticks_at_another_period_plan_as_if_each_start_were_sampled_then():
    """A planner ticked every 13 ms and then every 7 ms (not ``tick_s``) samples each next
    start state ahead at the interval its ticks came at: commands, references and plans are
    those of a planner that samples every start state at its tick (a prediction of the wrong
    instant would make them differ)."""
    def obstacles(pose, vel):
        return build_obstacles(CFG, GEO, -1, _rules(), pose, vel, np.ones(3, bool),
                               np.zeros((0, 2)), np.zeros((0, 2)))

    outs = []
    for ahead in (True, False):
        planner, plant = _setup()
        if not ahead:                       # every start sampled at its own tick
            planner._next_samples = lambda t_eff_ns, p=planner: p._t_samples
        got = []
        t = 0
        for period in (13_000_000,) * 30 + (7_000_000,) * 30:
            t_state, pose, vel = plant.observe()
            out = planner.tick(t, t_state, pose, vel, np.ones(3, bool), Goals.poses(GOAL),
                               _rules(), obstacles(pose, vel))
            got.append(np.concatenate([out.body, out.ref_pose, out.eta_s[:, None]], axis=1))
            plant.send(t, out.body)
            t += period
            plant.run_until(t)
        outs.append(np.array(got))
        assert (planner._ref.next_ns - planner._ref.t0_ns) == (7_000_000 if ahead else TICK_NS)
    assert outs[0].tobytes() == outs[1].tobytes()
