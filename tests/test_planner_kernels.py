"""The compiled parts of the planner tick against the numpy definitions they replace (same
numbers, bit for bit where the arithmetic is the same), and the brake read-out law."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Synchronization, Trajectory

from control.config import RobotConfig
from control.kinematics import TeamWheels, WheelLayout, body_to_world, world_to_body
from core.geometry import wrap_angle
from planner.avoid import _push_kinds, _push_passes, _rest_clearance, clearance
from planner.command import robot_commands
from planner.config import FeedbackConfig
from planner.jit import kernels
from planner.obstacles import Boxes, Circles, FieldKeepIn, KeepIn, ObstacleKind, Obstacles, Paths
from planner.segments import Plan, Segments, concat, concat_plans
from planner.solver import RuckigSolver
from planner.wheels import rotation_budget, wheel_rows


def _random_problem(rng, inp, dofs: int) -> None:
    """Random Ruckig inputs, the start often outside the limits (brake pre-phases)."""
    vmax = rng.uniform(0.1, 3.0, dofs)
    amax = rng.uniform(0.5, 4.0, dofs)
    inp.current_position = rng.uniform(-5, 5, dofs).tolist()
    inp.current_velocity = (rng.uniform(-1.5, 1.5, dofs) * vmax).tolist()
    inp.current_acceleration = (rng.uniform(-1.5, 1.5, dofs) * amax).tolist()
    inp.target_position = rng.uniform(-5, 5, dofs).tolist()
    inp.max_velocity = vmax.tolist()
    inp.max_acceleration = amax.tolist()
    inp.min_acceleration = (-amax * rng.uniform(0.8, 1.3, dofs)).tolist()
    inp.max_jerk = rng.uniform(5, 60, dofs).tolist()


def test_a_profile_leaves_its_input_state_exactly_when_it_has_a_brake_pre_phase():
    """``RuckigSolver`` reads a brake only where a profile does not start from the input state
    (reading ``Profile.brake`` costs more than the rest): both ways equivalent, position and
    velocity interface, 1 and 2 DoFs."""
    rng = np.random.default_rng(5)
    for dofs in (1, 2):
        for velocity in (False, True):
            otg, traj, inp = Ruckig(dofs), Trajectory(dofs), InputParameter(dofs)
            inp.synchronization = Synchronization.Phase
            if velocity:
                inp.control_interface = ControlInterface.Velocity
                inp.target_velocity = [0.0] * dofs
            brakes = 0
            for _ in range(1500):
                _random_problem(rng, inp, dofs)
                if otg.calculate(inp, traj) != Result.Working:
                    continue
                for q, pr in enumerate(traj.profiles[0]):
                    moved = (pr.p[0] != inp.current_position[q]
                             or pr.v[0] != inp.current_velocity[q]
                             or pr.a[0] != inp.current_acceleration[q])
                    assert moved == (pr.brake.duration > 0.0)
                    brakes += moved
            assert brakes > 100                                   # the law was exercised


def test_integrated_phase_states_agree_with_ruckig_s_own():
    """``RuckigSolver`` integrates the states at the phase starts from the input state (and
    reads them from Ruckig for a brake pre-phase): equal to Ruckig's to 1e-12 (relative to the
    state's scale), 1 and 2 DoFs, position and velocity interface."""
    rng = np.random.default_rng(8)
    for dofs in (1, 2):
        for velocity in (False, True):
            solver = RuckigSolver(dofs, brake=velocity)
            otg, traj, inp = Ruckig(dofs), Trajectory(dofs), solver._inp
            worst = 0.0
            for _ in range(150):
                _random_problem(rng, inp, dofs)
                if otg.calculate(inp, traj) != Result.Working:
                    continue
                args = [inp.current_position, inp.current_velocity, inp.current_acceleration,
                        inp.target_position, inp.max_velocity, inp.max_acceleration,
                        inp.min_acceleration, inp.max_jerk]
                seg = solver.solve_rows(np.array(args, float)[:, None, :])
                for q, pr in enumerate(traj.profiles[0]):
                    for k, ruckig in ((1, pr.p), (2, pr.v), (3, pr.a)):
                        ours = seg.coef[k, 0, q, 2:]
                        scale = max(1.0, float(np.max(np.abs(ruckig))))
                        worst = max(worst, float(np.max(np.abs(ours - ruckig))) / scale)
            assert worst < 1e-12


def _boxes(rng, q: int, n: int) -> Boxes:
    lo = rng.uniform(-3, 2, (q, 2))
    size = rng.uniform(0.2, 1.5, (q, 2))
    rects = np.column_stack([lo[:, 0], lo[:, 0] + size[:, 0], lo[:, 1], lo[:, 1] + size[:, 1]])
    return Boxes(rects, rng.uniform(0.0, 0.2, q), rng.random((n, q)) < 0.8)


def test_compiled_box_distance_is_the_gradient_form_s_distance():
    rng = np.random.default_rng(6)
    boxes = _boxes(rng, 5, 3)
    x, y = rng.uniform(-4, 4, (2, 300, 7))
    q = rng.integers(0, 5, 300)
    d, _, _ = boxes.distance(x, y, q, np.zeros(1), grad=True)
    assert np.array_equal(boxes.distance(x, y, q, np.zeros(1)), d)
    assert (d < 0).any() and (d > 0).any()                       # points inside and outside
    # a column of points (the clearance and push-out form) gives the same numbers
    assert np.array_equal(boxes.distance(x[:, :1], y[:, :1], q, np.zeros(1))[:, 0], d[:, 0])


def test_compiled_rest_depth_equals_the_generic_numpy_form():
    """Circles, teammates' rest places and boxes: how deep each point lies in what rests, the
    same numbers as ``ObstacleKind.rest_depth`` (the numpy form every other kind uses)."""
    rng = np.random.default_rng(7)
    n, k = 6, 9
    radius = rng.uniform(0.07, 0.1, n)
    owner = np.arange(n)
    vel = rng.uniform(-1, 1, (8, 2)) * (rng.random((8, 1)) < 0.5)     # half standing
    circles = Circles(rng.uniform(-2, 2, (8, 2)), vel, rng.uniform(0.05, 0.6, 8), 0.03, 0.05,
                      1.5, rng.random((n, 8)) < 0.7)
    pos = rng.uniform(-2, 2, (n, k, 2))
    pos[: n // 2, -2] = pos[: n // 2, -1]                              # some come to rest
    paths = Paths(pos, np.arange(k) * 0.1, radius, 0.03, ~np.eye(n, dtype=bool))
    kinds = (circles, paths, _boxes(rng, 4, n))
    inside = 0
    for _ in range(40):
        p = rng.uniform(-2.5, 2.5, (n, 2))
        for kind in kinds:
            got = kind.rest_depth(p, owner, radius, 0.01)
            want = ObstacleKind.rest_depth(kind, p, owner, radius, 0.01)
            assert (got is None) == (want is None)
            if got is not None:
                assert np.array_equal(got, want)
                inside += 1
    assert inside > 20


def test_compiled_team_wheel_budget_equals_the_per_layout_budget():
    """A mixed team (a three-wheeled robot with slower wheels): the compiled per-robot budget
    equals each layout's own numpy budget, from rest to above the speed that leaves nothing."""
    default = RobotConfig()
    three = RobotConfig(wheel_angles_deg=(60.0, 180.0, 300.0), max_wheel_speed_radps=120.0)
    layouts = [WheelLayout.from_config(c) for c in (default, three, default, three)]
    team = TeamWheels(layouts)
    for v in np.linspace(0.0, 5.0, 11):
        speed = np.array([v, v * 0.5, v * 1.2, v])
        got = rotation_budget(team, speed, 0.1, 20.0, 2.0)
        want = [rotation_budget(lay, s, 0.1, 20.0, 2.0) for lay, s in zip(layouts, speed,
                                                                         strict=True)]
        assert np.array_equal(got, np.array(want, float))


def test_compiled_rotation_step_equals_its_numpy_form():
    """``kernels.rotation_rows`` (one call) against the tick's numpy form it replaced: which
    robots keep their rotation, the Ruckig inputs (short way round, the wheel budget at the
    lesser of the plan's peak and the speed limit) and least durations of the others, bit
    for bit, with braking robots, NaN peaks and headings off by less and more than 1e-9."""
    rng = np.random.default_rng(11)
    three = RobotConfig(wheel_angles_deg=(60.0, 180.0, 300.0), max_wheel_speed_radps=120.0)
    n = 9
    team = TeamWheels([WheelLayout.from_config(three if i % 3 == 0 else RobotConfig())
                       for i in range(n)])
    h, cap, floor, alpha, jerk = 0.1, 20.0, 2.0, 30.0, 300.0
    k = kernels()
    for trial in range(60):
        p0, v0, a0 = (rng.uniform(-4, 4, (n, 3)) for _ in range(3))
        ref = p0 + rng.choice([0.0, 5e-10, 1e-6], (n, 1)) * rng.uniform(-1, 1, (n, 3))
        peak, speed, duration = (rng.uniform(0, 4, n) for _ in range(3))
        peak[rng.random(n) < 0.1] = np.nan
        held, brake = rng.random(n) < 0.6, rng.random(n) < (0.3 if trial % 2 else 0.0)
        goal = rng.uniform(-7, 7, n)
        last = np.where(rng.random(n) < 0.7, goal, goal + 0.1)
        # the numpy form
        omega = rotation_budget(team, np.minimum(peak, speed), h, cap, floor)
        keep = held & (goal == last) & (np.abs(p0[:, 2] - ref[:, 2]) < 1e-9) & ~brake
        want_rows = (~keep).nonzero()[0]
        th0 = p0[want_rows, 2]
        want_inputs = np.stack([th0, v0[want_rows, 2], a0[want_rows, 2],
                                th0 + wrap_angle(goal[want_rows] - th0), omega[want_rows],
                                np.full(len(want_rows), alpha), np.full(len(want_rows), -alpha),
                                np.full(len(want_rows), jerk)])[:, :, None]
        want_mins = np.where(brake, 0.0, duration)[want_rows]
        # the compiled step
        rows, inputs, mins = np.zeros(n, np.int64), np.zeros((8, n, 1)), np.zeros(n)
        last_theta = last.copy()
        m = k.rotation_rows(peak, speed, *wheel_rows(team), h, cap, floor, held, goal,
                            last_theta, p0, v0, a0, ref, brake, duration, alpha, jerk, rows,
                            inputs, mins)
        assert m == len(want_rows)
        assert np.array_equal(rows[:m], want_rows)
        assert np.array_equal(inputs[:, :m], want_inputs, equal_nan=True)
        assert np.array_equal(mins[:m], want_mins)
        assert np.array_equal(last_theta, goal)


def test_compiled_tick_flags_equal_their_numpy_form():
    """``kernels.tick_modes``' flags against the numpy tests the tick made before: all
    visible, the visible robots' states finite (an unseen robot's NaN does not count), any
    path or brake mode, all pose mode."""
    rng = np.random.default_rng(12)
    k = kernels()
    seen = set()
    for _ in range(300):
        n = int(rng.integers(1, 8))
        pose, vel = rng.uniform(-3, 3, (n, 3)), rng.uniform(-3, 3, (n, 3))
        for x in (pose, vel):
            x[rng.random((n, 3)) < 0.03] = rng.choice([np.nan, np.inf, -np.inf])
        visible = rng.random(n) < 0.85
        mode = rng.choice(3, n, p=[0.8, 0.1, 0.1]).astype(np.int64)
        flags = k.tick_modes(pose, vel, visible, mode, 0, 1, 2)
        want = {k.ALL_VISIBLE: visible.all(),
                k.FINITE: np.isfinite(pose[visible]).all() and np.isfinite(vel[visible]).all(),
                k.ANY_PATH: (mode == 1).any(), k.ANY_BRAKE: (mode == 2).any(),
                k.ALL_POSE: (mode == 0).all()}
        for bit, value in want.items():
            assert bool(flags & bit) == bool(value)
        seen.add(flags)
    assert len(seen) > 12


def test_compiled_avoider_robot_sets_equal_their_numpy_form():
    """``kernels.avoid_rows``, ``avoid_hits`` and ``avoid_need`` against the numpy index
    bookkeeping of ``Avoider.plan`` they replaced (held, fresh, searching, colliding kept,
    urgent robots and the next tick's search flags)."""
    rng = np.random.default_rng(13)
    k = kernels()
    for _ in range(300):
        n = int(rng.integers(1, 12))
        need, active, held0, kept = (rng.random((4, n)) < [[0.4], [0.8], [0.5], [0.5]])
        t_hit = np.where(rng.random(n) < 0.6, np.inf, rng.uniform(0, 2, n))
        t_hit[rng.random(n) < 0.05] = np.nan
        # numpy form
        r = held0.nonzero()[0]
        want_idx = (need & active & ~held0).nonzero()[0]
        want_fresh = (~held0).nonzero()[0] if len(r) else np.arange(n)
        want_kept = kept & need & active
        bad = r[np.isfinite(t_hit[r])]
        want_held = held0.copy()
        want_held[bad] = False
        want_r = want_held.nonzero()[0]
        urgent = active & (t_hit <= 0.5) & ~need
        urgent[bad] = True
        want_need = active & np.isfinite(t_hit)
        want_need[want_r] = need[want_r]
        # compiled
        held = held0.copy()
        sets, a, b, c = k.avoid_rows(need, active, held, kept)
        assert np.array_equal(sets[:a], r) and np.array_equal(sets[a:n], want_fresh)
        assert a + b == n and np.array_equal(sets[n:n + c], want_idx)
        assert np.array_equal(kept, want_kept)
        sets, a, b, c = k.avoid_hits(r, t_hit, active, need, 0.5, held)
        assert np.array_equal(sets[:a], bad) and np.array_equal(held, want_held)
        assert np.array_equal(sets[n:n + b], want_r)
        assert np.array_equal(sets[2 * n:2 * n + c], urgent.nonzero()[0])
        assert np.array_equal(k.avoid_need(active, t_hit, want_r, need), want_need)


def test_compiled_circle_tracks_are_the_circles_own_centres_and_clearances():
    rng = np.random.default_rng(8)
    vel = rng.uniform(-2, 2, (7, 2)) * (rng.random((7, 1)) < 0.6)
    c = Circles(rng.uniform(-3, 3, (7, 2)), vel, rng.uniform(0.05, 0.6, 7), 0.03, 0.05, 1.5,
                np.ones((2, 7), bool))
    t = np.concatenate([np.arange(0.0, 0.8, 0.05), np.arange(0.9, 2.0, 0.1)])
    centres, need, grow = c.track(t)
    q = np.arange(7)
    assert np.array_equal(centres, c._centres(q, t))
    assert np.array_equal(need, c.need(q, t))
    assert np.array_equal(grow, c.grow(q, t))


def test_compiled_start_state_equals_its_numpy_definition():
    rng = np.random.default_rng(9)
    n = 40
    ref = [rng.uniform(-1, 1, (n, 3)) for _ in range(3)]
    ref[0][:, 2] *= 4.0
    pred = ref[0] + rng.normal(0.0, 0.15, (n, 3)) * (rng.random((n, 1)) < 0.5)
    pred_vel = rng.uniform(-1, 1, (n, 3))
    valid, visible = rng.random(n) < 0.8, rng.random(n) < 0.9
    keep, (p0, v0, a0) = kernels().start_state(*ref, valid, pred, pred_vel, visible, 0.15, 0.5)
    d = ref[0] - pred
    want = (valid & visible & (np.hypot(d[:, 0], d[:, 1]) <= 0.15)
            & (np.abs(wrap_angle(d[:, 2])) <= 0.5))
    assert np.array_equal(keep, want) and want.any() and not want.all()
    k = want[:, None]
    p = np.where(k, ref[0], pred)
    p[:, 2] = wrap_angle(p[:, 2])
    assert np.array_equal(p0, p)
    assert np.array_equal(v0, np.where(k, ref[1], pred_vel))
    assert np.array_equal(a0, np.where(k, ref[2], 0.0))


def test_compiled_team_paths_shift_last_samples_or_extrapolate():
    """Robots with last tick's samples follow them shifted in time (linear between samples,
    held after the last); the others (no samples, NaN rows, not valid) move at their predicted
    velocity, held after the prediction horizon."""
    rng = np.random.default_rng(10)
    n = 5
    grid = np.concatenate([np.arange(0.0, 0.8, 0.05), np.arange(0.9, 1.55, 0.1),
                           np.arange(1.75, 4.55, 0.15)])
    t = grid[:23]
    last = rng.uniform(-3, 3, (n, len(grid), 2))
    last[1] = np.nan
    valid = np.array([True, True, False, True, True])
    pred, pred_vel = rng.uniform(-3, 3, (n, 3)), rng.uniform(-1, 1, (n, 3))
    out = kernels().team_paths(pred, pred_vel, t, 1.0, last, grid, 0.01, valid, True)
    when = np.minimum(t + 0.01, grid[-1])
    for i in range(n):
        if valid[i] and i != 1:
            want = np.stack([np.interp(when, grid, last[i, :, q]) for q in range(2)])
            assert np.allclose(out[i], want, rtol=0.0, atol=1e-12)
        else:
            want = pred[i, :2, None] + pred_vel[i, :2, None] * np.minimum(t, 1.0)
            assert np.array_equal(out[i], want)
    none = kernels().team_paths(pred, pred_vel, t, 1.0, last, grid, 0.01, valid, False)
    assert np.array_equal(none, pred[:, :2, None] + pred_vel[:, :2, None] * np.minimum(t, 1.0))


def test_a_tick_takes_goal_flags_and_limits_of_any_numeric_type():
    """The compiled steps take bool and float arrays: integer avoid flags and integer speed
    limits of a goal are converted at the tick's edge (not a numba type error), and mean the
    same as their bool / float forms."""
    from core.msgs import RefCommand
    from planner.config import PlannerConfig
    from planner.motion import Goals, MotionPlanner
    from planner.rules import robot_rules

    cfg = PlannerConfig()
    rules = robot_rules(RefCommand.FORCE_START, "blue", np.arange(2), 0, rules=cfg.rules,
                        limits=cfg.limits)
    pose = np.array([[0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    target = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    bodies = []
    for avoid, speed in ((np.array([1, 0]), np.array([2, 3])),
                         (np.array([True, False]), np.array([2.0, 3.0]))):
        planner = MotionPlanner(cfg, {0: RobotConfig(), 1: RobotConfig()})
        goals = Goals(np.zeros(2, int), target, (None, None), avoid, speed)
        for t in range(3):
            out = planner.tick(t * 10_000_000, t * 10_000_000, pose, np.zeros((2, 3)),
                               np.ones(2, bool), goals, rules)
        bodies.append(out.body)
    assert np.abs(bodies[0]).max() > 0.01
    assert np.array_equal(bodies[0], bodies[1])


@settings(derandomize=True, max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([1.0, 10.0, 1e3, 1e152]))
def test_compiled_robot_commands_equal_the_law_rotation_and_saturation_they_fuse(seed, scale):
    """``robot_commands`` (one compiled call) against its readable steps: the command law,
    zeroed rows, ``world_to_body`` at the mid-tick heading, ``TeamWheels.saturate`` (a mixed
    team, speeds from slow to near the float maximum) and ``body_to_world``: bit for bit."""
    rng = np.random.default_rng(seed)
    n = 7
    three = RobotConfig(wheel_angles_deg=(60.0, 180.0, 300.0), max_wheel_speed_radps=120.0)
    wheels = TeamWheels([WheelLayout.from_config(three if i % 3 == 1 else RobotConfig())
                         for i in range(n)])
    fb = FeedbackConfig()
    ref_pos, pred = rng.uniform(-4, 4, (2, n, 3))
    ref_vel, ref_acc = rng.uniform(-1, 1, (2, n, 3)) * scale
    cap = rng.choice([0.3, 1.5, np.inf], n)
    zero = rng.random(n) < 0.3
    body, field = robot_commands(ref_pos, ref_vel, ref_acc, pred, fb, cap, zero, 0.005, wheels)
    u = kernels().command(ref_pos, ref_vel, ref_acc, pred, fb.actuator_tau_s, fb.kp_pos_per_s,
                          fb.kp_theta_per_s, fb.max_correction_mps, fb.max_correction_radps,
                          cap)
    u[zero] = 0.0
    theta_mid = pred[:, 2] + ref_vel[:, 2] * 0.01 / 2
    want = wheels.saturate(world_to_body(u, theta_mid))
    assert np.array_equal(body, want)
    assert np.array_equal(field, body_to_world(want, theta_mid))
    if scale >= 10.0:                                    # saturation was exercised
        assert not np.array_equal(want, world_to_body(u, theta_mid))
    if scale <= 10.0:
        assert (np.abs(wheels.wheel_speeds(body)).max(axis=1)
                <= wheels.max_wheel_speed_radps * (1 + 1e-12)).all()


def _choose_numpy(idx, n, duration, t_hit, c_owner, c_slot, c_hit, hysteresis_s, width):
    """The choice of ``Avoider._choose`` as numpy (the readable form ``kernels.choose``
    replaced): a score table (robot × slot), free plans by duration, colliding ones by how
    late they collide."""
    big = 1e9
    row = np.searchsorted(idx, c_owner)
    dur = np.full((len(idx), width), np.inf)
    hit = np.full((len(idx), width), -np.inf)
    dur[:, 0] = duration[idx]
    hit[:, 0] = t_hit[idx]
    dur[row, c_slot] = duration[n:] - np.where(c_slot == 1, hysteresis_s, 0.0)
    hit[row, c_slot] = c_hit
    late = np.where(np.isfinite(hit), hit, -big)
    score = np.where(hit == np.inf, dur, big - late + 1e-3 * np.minimum(dur, big))
    best = np.argmin(score, axis=1)
    lookup = np.full((len(idx), width), -1)
    lookup[row, c_slot] = np.arange(len(c_owner))
    chosen = lookup[np.arange(len(idx)), best]
    pick = np.arange(n)
    pick[idx[chosen >= 0]] = n + chosen[chosen >= 0]
    return pick, chosen


@settings(derandomize=True, max_examples=150, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_compiled_candidate_choice_equals_its_numpy_score_table(seed):
    """Robots with 0–8 candidates in distinct slots (kept winner, escapes, new draws), free
    and colliding plans, ties included: the same winner and plan rows as the score table."""
    rng = np.random.default_rng(seed)
    n, width = 8, 14
    idx = np.flatnonzero(rng.random(n) < 0.6)
    owner, slot = [], []
    for i in idx:
        s = rng.choice(np.arange(1, width), rng.integers(0, 9), replace=False)
        owner += [i] * len(s)
        slot += list(s)
    owner, slot = np.array(owner, np.int64), np.array(slot, np.int64)
    c = len(owner)
    duration = rng.choice([0.5, 1.0, 1.05, 2.0], n + c) + rng.random(n + c) * (rng.random() < 0.5)
    t_hit = np.where(rng.random(n) < 0.5, np.inf, rng.choice([0.1, 0.3, 0.3], n))
    c_hit = np.where(rng.random(c) < 0.5, np.inf, rng.choice([0.1, 0.3, 0.6], c))
    got = kernels().choose(idx, n, duration, t_hit, owner, slot, c_hit, 0.05, width)
    want = _choose_numpy(idx, n, duration, t_hit, owner, slot, c_hit, 0.05, width)
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])


def _two_leg_numpy(first, n_direct, switch, leg2):
    """``Plan.two_leg`` as numpy (the readable form ``kernels.two_leg`` replaced): segment data,
    durations and speed bounds."""
    s1, s2 = first.coef.shape[3], leg2.coef.shape[3]
    coef = np.zeros((5, first.count, first.coef.shape[2], s1 + s2))
    coef[..., :s1] = first.coef
    coef[0, :n_direct, :, s1:] = np.inf
    coef[:, n_direct:, :, s1:] = leg2.coef
    starts = coef[0, n_direct:]
    np.minimum(starts[..., :s1], switch[:, None, None], out=starts[..., :s1])
    starts[..., s1:] += switch[:, None, None]
    duration = first.duration.copy()
    duration[n_direct:] = switch + leg2.duration
    peak = first.peak_speed()
    peak[n_direct:] = np.maximum(peak[n_direct:], leg2.peak_speed())
    return coef, duration, peak


@settings(derandomize=True, max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 4), st.integers(1, 6))
def test_compiled_two_leg_plans_equal_their_numpy_construction(seed, n_direct, n_cand):
    """The switch (a fraction of leg 1, or an absolute time capped at its end), leg 1's state
    there, and the two legs laid end to end with their speed bound: the numpy forms' numbers,
    bit for bit, on solved Ruckig problems."""
    from planner.solver import RuckigSolver

    rng = np.random.default_rng(seed)
    solver = RuckigSolver(2)
    m = n_direct + n_cand

    def solve(p0, v0, rows):
        vmax = np.full((rows, 2), 2.0)
        amax = np.full((rows, 2), 3.0)
        return solver.solve(p0, v0, np.zeros((rows, 2)), rng.uniform(-3, 3, (rows, 2)), vmax,
                            amax, -amax, np.full((rows, 2), 30.0))

    first = solve(rng.uniform(-3, 3, (m, 2)), rng.uniform(-1, 1, (m, 2)), m)
    frac = np.where(rng.random(n_cand) < 0.5, np.nan, rng.choice([0.4, 0.7, 1.0], n_cand))
    absolute = rng.uniform(0.0, 3.0, n_cand)
    switch, state = kernels().leg_switch(first.coef, first.duration, n_direct, frac, absolute)
    leg1 = first.take(slice(n_direct, None))
    want = np.where(np.isnan(frac), np.minimum(absolute, leg1.duration), frac * leg1.duration)
    assert np.array_equal(switch, want)
    for got, ref in zip(state, leg1.state_at(want), strict=True):
        assert np.array_equal(got, ref)
    leg2 = solve(state[0], state[1], n_cand)
    plan = Plan.two_leg(first, n_direct, switch, leg2)
    coef, duration, peak = _two_leg_numpy(first, n_direct, switch, leg2)
    assert np.array_equal(plan.seg.coef, coef)
    assert np.array_equal(plan.duration, duration) and np.array_equal(plan.peak, peak)


@settings(derandomize=True, max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 5))
def test_compiled_candidate_set_equals_its_numpy_assembly(seed, n_new):
    """New sub-destinations along the drawn directions, then the kept winners, all moved inside
    the keep-in box: the numpy assembly ``Avoider._candidates`` had, bit for bit."""
    rng = np.random.default_rng(seed)
    n = 8
    idx = np.flatnonzero(rng.random(n) < 0.7)
    kept = idx[rng.random(len(idx)) < 0.5]
    ang = rng.uniform(-4, 4, (len(idx), n_new))
    g_len, g_frac = rng.choice([0.5, 1.0, 1.5], (2, len(idx), n_new))
    start = rng.uniform(-6, 6, (len(idx), 2))
    length = rng.choice([0.0, 0.2, 3.0], len(idx))
    kept_point, kept_ns = rng.uniform(-7, 7, (n, 2)), rng.integers(10**9, 3 * 10**9, n)
    radius, box = rng.uniform(0.07, 0.1, n), np.array([-6.2, 6.2, -4.7, 4.7])
    ints, floats = kernels().candidates(idx, kept, np.cos(ang), np.sin(ang), g_len, g_frac,
                                        start, length, 0.4, 10, kept_point, kept_ns, 5 * 10**8,
                                        10**9, radius, box, 0.05)
    got = (ints[0], floats[:, :2], floats[:, 2], floats[:, 3], ints[1])
    reach = np.maximum(length, 0.4)[:, None] * g_len
    pts = np.empty((len(idx), n_new, 2))
    pts[..., 0] = start[:, 0:1] + np.cos(ang) * reach
    pts[..., 1] = start[:, 1:2] + np.sin(ang) * reach
    owner = np.concatenate([np.repeat(idx, n_new), kept])
    point = np.concatenate([pts.reshape(-1, 2), kept_point[kept]])
    lim = (radius[owner] + 0.05 + 1e-3)[:, None]
    point = np.minimum(np.maximum(point, box[0::2] + lim), box[1::2] - lim)
    want = (owner, point, np.concatenate([g_frac.reshape(-1), np.full(len(kept), np.nan)]),
            np.concatenate([np.zeros(len(idx) * n_new), (kept_ns[kept] - 5 * 10**8) / 10**9]),
            np.concatenate([np.arange(len(idx) * n_new) % n_new + 10, np.ones(len(kept), int)]))
    for a, b in zip(got, want, strict=True):
        assert np.array_equal(a, b, equal_nan=True)


@settings(derandomize=True, max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_compiled_winner_bookkeeping_equals_its_numpy_form(seed):
    """Kept sub-destinations, absolute switches (rounded to ns), detour flags and the winners'
    sampled positions: what ``Avoider._choose`` did with numpy, bit for bit; robots outside
    ``idx`` untouched."""
    rng = np.random.default_rng(seed)
    n, c_n, k = 8, 12, 5
    idx = np.flatnonzero(rng.random(n) < 0.7)
    chosen = np.where(rng.random(len(idx)) < 0.5, -1, rng.integers(0, c_n, len(idx)))
    point, switch = rng.uniform(-5, 5, (c_n, 2)), rng.uniform(0.0, 3.0, c_n)
    c_xy, t_eff = rng.uniform(-5, 5, (c_n, 2, k)), int(rng.integers(0, 10**12))
    kept0, point0 = rng.random(n) < 0.5, rng.uniform(-5, 5, (n, 2))
    switch0, xy0 = rng.integers(0, 10**12, n), rng.uniform(-5, 5, (n, 2, k))
    got = [kept0.copy(), point0.copy(), switch0.copy(), np.zeros(n, bool), xy0.copy()]
    kernels().keep_winners(idx, chosen, t_eff, 1e9, point, switch, *got[:4], got[4], c_xy)
    want = [kept0.copy(), point0.copy(), switch0.copy(), np.zeros(n, bool), xy0.copy()]
    won = chosen >= 0
    rob, sel = idx[won], chosen[won]
    want[0][idx] = False
    want[0][rob] = True
    want[1][rob] = point[sel]
    want[2][rob] = t_eff + np.rint(switch[sel] * 10**9).astype(np.int64)
    want[3][rob] = True
    want[4][rob] = c_xy[sel]
    for a, b in zip(got, want, strict=True):
        assert np.array_equal(a, b)


@settings(derandomize=True, max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_compiled_choice_in_one_call_equals_its_steps(seed):
    """``choose_plans`` bit for bit against the steps it fuses: ``choose`` on the ranks
    ``np.minimum(hit, static - p)``, ``take_rows`` of the picks, the picks' first collisions
    and ``keep_winners`` (free plans, colliding ones, NaN and a kept winner's slot)."""
    rng = np.random.default_rng(seed)
    n, c_n, k, width = 6, 10, 4, 8
    idx = np.flatnonzero(rng.random(n) < 0.7)
    if not len(idx):
        idx = np.array([0])
    owner = np.sort(rng.choice(idx, c_n))
    slot = rng.integers(1, width, c_n)
    plans = Plan(Segments(rng.uniform(0, 3, (5, n + c_n, 2, 3)), rng.uniform(0.5, 3, n + c_n)),
                 rng.uniform(0, 3, n + c_n))
    def times(m):
        t = np.where(rng.random(m) < 0.4, np.inf, rng.uniform(0, 2, m))
        t[rng.random(m) < 0.05] = np.nan
        return t
    t_hit, t_static, c_hit, c_static = times(n), times(n), times(c_n), times(c_n)
    point, switch = rng.uniform(-5, 5, (c_n, 2)), rng.uniform(0.0, 3.0, c_n)
    c_xy, t_eff = rng.uniform(-5, 5, (c_n, 2, k)), int(rng.integers(0, 10**12))
    state0 = (rng.random(n) < 0.5, rng.uniform(-5, 5, (n, 2)), rng.integers(0, 10**12, n),
              np.zeros(n, bool), rng.uniform(-5, 5, (n, 2, k)))
    got = [a.copy() for a in state0]
    coef, rows = kernels().choose_plans(idx, n, plans.seg.coef, plans.peak, plans.seg.duration,
                                        t_hit, t_static, owner, slot, c_hit, c_static, 0.3,
                                        0.05, width, t_eff, 1e9, point, switch, *got, c_xy)
    want = [a.copy() for a in state0]
    with np.errstate(invalid="ignore"):
        pick, chosen = kernels().choose(idx, n, plans.seg.duration,
                                        np.minimum(t_hit, t_static - 0.3), owner, slot,
                                        np.minimum(c_hit, c_static - 0.3), 0.05, width)
    taken = plans.take(pick)
    kernels().keep_winners(idx, chosen, t_eff, 1e9, point, switch, *want, c_xy)
    assert coef.tobytes() == taken.seg.coef.tobytes()
    assert rows[0].tobytes() == taken.peak.tobytes()
    assert rows[1].tobytes() == taken.seg.duration.tobytes()
    assert rows[2].tobytes() == np.concatenate([t_hit, c_hit])[pick].tobytes()
    for a, b in zip(got, want, strict=True):
        assert a.tobytes() == b.tobytes()


@settings(derandomize=True, max_examples=80, deadline=None)
@given(st.integers(0, 2**32 - 1), st.permutations([0, 1, 2]), st.integers(1, 3))
def test_compiled_push_out_passes_equal_the_kind_by_kind_numpy_passes(seed, order, n_kinds):
    """``planner.kernels.push_out`` against ``planner.avoid._push_passes`` and
    ``Obstacles.stand_limits`` bit for bit: the walls and field keep-ins, circles (some fast),
    boxes and teammates' paths (some resting) in any order, overlapping, points inside several,
    on a centre, NaN and outside the walls."""
    obs, owner, p = _push_case(seed, order, n_kinds, 12, 0.4)
    r = obs.robot_radius_m[owner]
    lo, hi = obs.stand_limits(owner, 0.01)
    for passes in (1, 4):
        want, got = p.copy(), p.copy()
        still = _push_passes(want, owner, r, obs, 0.01, passes, lo, hi)
        assert kernels().push_out(got, owner, r, 0.01, passes, *_push_kinds(obs)) == still
        np.testing.assert_array_equal(got, want)


@settings(derandomize=True, max_examples=80, deadline=None)
@given(st.integers(0, 2**32 - 1), st.permutations([0, 1, 2]), st.integers(0, 3))
def test_compiled_rest_gaps_equal_the_resting_clearance(seed, order, n_kinds):
    """``planner.kernels.rest_gaps`` (the push-out's stuck check and ring search) against
    ``planner.avoid.clearance(resting_only=True)`` bit for bit: walls, field keep-ins, circles
    (some fast, moving), boxes and teammates' paths (some resting), points inside several, on
    a centre, NaN and outside the walls."""
    obs, owner, p = _push_case(seed, order, n_kinds, 16, 0.6)
    with np.errstate(invalid="ignore"):
        want = clearance(p, owner, obs, resting_only=True)
    got = _rest_clearance(p, owner, obs, _push_kinds(obs))
    assert got.tobytes() == want.tobytes()


def _push_case(seed: int, order, n_kinds: int, p_n: int, speed_mps: float):
    """A push-out case of 5 robots: the walls, for odd seeds the field keep-ins, then kinds
    ``order[:n_kinds]`` (0 circles, some moving up to ``speed_mps`` a side, 1 boxes, 2
    teammates' paths, some resting), overlapping; ``p_n`` points of random robots, one on a
    circle's centre (the (1, 0) exit), one NaN, some outside the walls."""
    rng = np.random.default_rng(seed)
    n = 5
    radius = rng.uniform(0.08, 0.09, n)
    made = {
        0: lambda q: Circles(rng.uniform(-2, 2, (q, 2)),
                             rng.uniform(-speed_mps, speed_mps, (q, 2))
                             * (rng.random((q, 1)) < 0.5),
                             rng.uniform(0.05, 0.5, q), 0.05, 0.4, 0.5, rng.random((n, q)) < 0.8),
        1: lambda q: Boxes(np.sort(rng.uniform(-2.5, 2.5, (q, 2, 2)), axis=2).reshape(q, 4),
                           rng.uniform(0.0, 0.2, q), rng.random((n, q)) < 0.8),
        2: lambda q: Paths(_paths(rng, q), np.linspace(0, 1, 6), rng.uniform(0.08, 0.09, q),
                           0.05, rng.random((n, q)) < 0.8),
    }
    kinds = [KeepIn(np.array([-3.0, 3.0, -2.0, 2.0]), 0.1, np.ones((n, 1), bool))]
    if seed % 2:                              # the field keep-in of the robots that keep to it
        kinds.append(FieldKeepIn(np.array([[-2.9, 2.8, -1.9, 1.7], [-2.7, 2.9, -1.5, 1.9]]),
                                 rng.random((n, 2)) < 0.6))
    kinds += [made[c](int(rng.integers(1, 6))) for c in order[:n_kinds]]
    obs = Obstacles(radius, tuple(kinds))
    owner = rng.integers(0, n, p_n)
    p = rng.uniform(-3.5, 3.5, (p_n, 2))
    circles = [k for k in kinds if isinstance(k, Circles)]
    if circles:
        p[0] = circles[0].pos[0]
    p[1] = np.nan
    return obs, owner, p


def _paths(rng, q):
    """Straight teammates' paths (Q, 6, 2), about half of them at rest over the last step."""
    start = rng.uniform(-2, 2, (q, 1, 2))
    step = rng.uniform(-0.3, 0.3, (q, 1, 2)) * (rng.random((q, 1, 1)) < 0.5)
    pos = start + step * np.arange(6)[None, :, None]
    pos[:, -1] = np.where(rng.random((q, 1)) < 0.5, pos[:, -2], pos[:, -1])
    return pos


@settings(derandomize=True, max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 4))
def test_compiled_candidate_draw_equals_its_numpy_steps(seed, n_new):
    """The grid rows of each robot's smallest draws, the directions off the way to the goal
    (0 for a way under 1 µm) and the robots keeping a winner: the numpy steps
    ``Avoider._candidates`` had, bit for bit."""
    rng = np.random.default_rng(seed)
    n, per = 8, 4
    idx = np.flatnonzero(rng.random(n) < 0.7)
    grid = rng.uniform(-3, 3, (30, 3))
    draw = rng.random((len(idx), len(grid)))
    p0 = rng.uniform(-6, 6, (n, 2))
    goal = np.where(rng.random((n, 1)) < 0.2, p0 + 1e-7, rng.uniform(-6, 6, (n, 2)))
    kept, switch_ns = rng.random(n) < 0.5, rng.integers(0, 10**9, n)
    ang = np.empty((len(idx), n_new))
    factor, frac, start = np.zeros((n, per)), np.zeros((n, per)), np.zeros((n, 2))
    length, rows = np.zeros(n), np.zeros(n, np.int64)
    n_kept = kernels().candidate_draw(idx, draw, n_new, grid, p0, goal, kept, switch_ns,
                                      5 * 10**8, ang, factor, frac, start, length, rows)
    g = grid[np.argsort(draw, axis=1)[:, :n_new]]
    d = goal[idx] - p0[idx]
    want_len = np.hypot(d[:, 0], d[:, 1])
    want_ang = (np.where(want_len > 1e-6, np.arctan2(d[:, 1], d[:, 0]), 0.0)[:, None]
                + g[..., 0])
    m = len(idx)
    for got, want in ((ang, want_ang), (factor[:m, :n_new], g[..., 1]),
                      (frac[:m, :n_new], g[..., 2]), (start[:m], p0[idx]),
                      (length[:m], want_len)):
        assert np.array_equal(got.view(np.uint64), np.ascontiguousarray(want).view(np.uint64))
    want_kept = idx[kept[idx] & (switch_ns[idx] > 5 * 10**8)]
    assert np.array_equal(rows[:n_kept], want_kept)


def test_compiled_fast_points_equal_the_numpy_test():
    """Which circles move at ≥ 0.3 m/s: numpy's ``vx ** 2 + vy ** 2 >= 0.3 ** 2``, at the
    threshold's last bits, NaN and inf velocities included."""
    rng = np.random.default_rng(3)
    ang = rng.uniform(-np.pi, np.pi, 4000)
    speed = 0.3 * (1 + rng.integers(-4, 5, 4000) * 2.0**-52)
    vel = np.column_stack([speed * np.cos(ang), speed * np.sin(ang)])
    vel[:5] = [[np.nan, 0.0], [np.inf, 0.0], [0.0, -np.inf], [0.0, 0.0], [0.3, 0.0]]
    want = vel[:, 0] ** 2 + vel[:, 1] ** 2 >= 0.3**2
    got = kernels().fast_points(vel, 0.3**2)
    assert want[:1000].any() and not want[:1000].all()
    assert np.array_equal(got, want)


def test_plan_take_of_indices_equals_numpy_fancy_indexing():
    """``Plan.take`` of int64 indices (compiled copy): numpy's fancy indexing of every array,
    bit for bit, negative indices included; an index out of range raises IndexError."""
    rng = np.random.default_rng(5)
    coef = rng.normal(size=(5, 7, 2, 20))
    coef[0, 2, :, 15:] = np.inf
    plan = Plan(Segments(coef, rng.random(7)), rng.random(7))
    index = np.array([3, 0, -1, 3, 6, -7], np.int64)
    got = plan.take(index)
    assert np.array_equal(got.seg.coef, coef[:, index])
    assert np.array_equal(got.seg.duration, plan.seg.duration[index])
    assert np.array_equal(got.peak, plan.peak[index])
    empty = plan.take(np.zeros(0, np.int64))
    assert empty.seg.coef.shape == (5, 0, 2, 20) and empty.peak.shape == (0,)
    for bad in (7, -8):
        with pytest.raises(IndexError):
            plan.take(np.array([0, bad], np.int64))


def test_concat_of_two_plans_equals_the_padded_numpy_concatenation():
    """Two plans of different segment counts joined in one compiled copy: the numpy
    concatenation of their padded forms (start +inf, zero state), bit for bit."""
    rng = np.random.default_rng(6)
    a = Plan(Segments(rng.normal(size=(5, 3, 2, 10)), rng.random(3)), rng.random(3))
    b = Plan(Segments(rng.normal(size=(5, 4, 2, 20)), rng.random(4)), rng.random(4))
    for x, y in ((a, b), (b, a), (a, a)):
        got = concat_plans([x, y])
        want = concat([x.seg, y.seg])
        assert np.array_equal(got.seg.coef, want.coef)
        assert np.array_equal(got.seg.duration, want.duration)
        assert np.array_equal(got.peak, np.concatenate([x.peak, y.peak]))
