"""Obstacle avoidance: the time-aware collision check, goal push-out, escape, a wall of robots,
defense areas, and 100 crowded random fields without a single contact."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.config import RobotConfig
from core.clock import NS_PER_S
from core.geometry import field
from core.msgs import RefCommand
from planner import avoid as avoid_module
from planner.avoid import (
    _escape_points_numpy,
    _rays,
    clearance,
    escape_points,
    first_collision,
    push_out,
)
from planner.config import PlannerConfig
from planner.motion import Goals, MotionPlanner, build_obstacles
from planner.obstacles import Boxes, Capsules, Circles, Obstacles, Paths
from planner.plant import KinematicPlant, simulate
from planner.rules import robot_rules

CFG = PlannerConfig()
ROBOT = RobotConfig()
GEO = field("B")
CONTACT_M = 2 * ROBOT.radius_m
TAU = CFG.feedback.actuator_tau_s


def _rules(n=1, command=RefCommand.FORCE_START, keeper=9, **kw):
    return robot_rules(command, "blue", range(n), keeper, rules=CFG.rules, limits=CFG.limits,
                       **kw)


def _brute_first_collision(pos, t, owner, obs):
    """The escape-aware first collision, one sample and one obstacle at a time, from the
    obstacles' raw data (not their ``distance`` methods)."""
    (circles,) = obs.of(Circles)
    paths = obs.of(Paths)
    out = []
    for m in range(len(pos)):
        r = obs.robot_radius_m[owner[m]]
        gaps, grows = [], []
        for k, tk in enumerate(t):
            x, y = pos[m, k]
            g, grow = [], []
            for o in range(len(circles.pos)):
                c = circles.pos[o] + circles.vel[o] * min(tk, circles.predict_s)
                moving = np.hypot(*circles.vel[o]) >= 0.3
                gr = circles.growth_mps * tk * moving
                need = r + circles.margin_m + circles.radius[o] + gr
                ok = circles.mask[owner[m], o]
                g.append(math.hypot(x - c[0], y - c[1]) - need if ok else np.inf)
                grow.append(gr)
            for pth in paths:
                for q in range(pth.pos.shape[0]):
                    grow.append(0.0)
                    if k >= pth.pos.shape[1] or not pth.mask[owner[m], q]:
                        g.append(np.inf)
                        continue
                    need = r + pth.margin_m + pth.radius[q]
                    g.append(math.hypot(x - pth.pos[q, k, 0], y - pth.pos[q, k, 1]) - need)
            for boxes in obs.of(Boxes):
                for q, (x0, x1, y0, y1) in enumerate(boxes.rects):
                    dx, dy = max(x0 - x, 0.0, x - x1), max(y0 - y, 0.0, y - y1)
                    sd = math.hypot(dx, dy) if dx > 0 or dy > 0 else -min(x - x0, x1 - x,
                                                                          y - y0, y1 - y)
                    g.append(sd - r - boxes.margin[q] if boxes.mask[owner[m], q] else np.inf)
                    grow.append(0.0)
            for caps in obs.of(Capsules):
                for s, (ax, ay, bx, by, rad) in enumerate(caps.caps):
                    ex, ey = bx - ax, by - ay
                    u = min(max(((x - ax) * ex + (y - ay) * ey) / max(ex * ex + ey * ey, 1e-12),
                                0), 1)
                    d = math.hypot(x - ax - u * ex, y - ay - u * ey) - r - caps.margin_m - rad
                    g.append(d if caps.mask[owner[m], s] else np.inf)
                    grow.append(0.0)
            keep = obs.keep_in
            k_in = keep.box
            g.append(min(x - k_in[0], k_in[1] - x, y - k_in[2], k_in[3] - y) - r - keep.margin_m)
            grow.append(0.0)
            gaps.append(g)
            grows.append(grow)
        gap = np.array(gaps)
        dist = gap + np.array(grows)                    # growth: not the robot closing in
        clear = gap[0] >= 0
        first = np.inf
        for k in range(len(t)):
            viol = gap[k] < 0
            deeper = dist[k] < dist[k - 1] - 1e-4 if k else np.zeros_like(viol)
            clear |= ~viol
            if np.any(viol & (clear | deeper)):
                first = t[k]
                break
        out.append(first)
    return np.array(out)


def _random_obstacles(rng, n, command):
    own = np.column_stack([rng.uniform(-4.5, 4.5, (n, 2)), np.zeros(n)])
    rules = _rules(n, command, keeper=0, placement_target=(1.0, 1.0), ball_xy=(0.0, 0.0),
                   avoid_ball=rng.random(n) < 0.5)
    own_vel = np.column_stack([rng.uniform(-1, 1, (n, 2)), np.zeros(n)])
    return build_obstacles(CFG, GEO, -1, rules, own, own_vel, np.ones(n, bool),
                           rng.uniform(-4, 4, (6, 2)), rng.uniform(-1, 1, (6, 2)),
                           ball_xy=(0.2, -0.3), ball_vel=(0.5, 0.0))


def _random_plans(rng, t, n_plans=16, n_robots=4):
    owner = rng.integers(0, n_robots, n_plans)
    pos = (rng.uniform(-5, 5, (n_plans, 1, 2))
           + rng.uniform(-3, 3, (n_plans, 1, 2)) * t[None, :, None])
    return owner, pos


def _with_team(rng, obs, t, n=4):
    """``obs`` with our n robots along random straight paths sampled at ``t``."""
    paths = rng.uniform(-4, 4, (n, 1, 2)) + rng.uniform(-1, 1, (n, 1, 2)) * t[None, :, None]
    return obs.with_team_paths(paths, t, np.arange(n) != 3, CFG.avoid.margin_m)


@pytest.mark.parametrize("seed", range(18))
def test_collision_check_matches_a_brute_force_one(seed):
    rng = np.random.default_rng(seed)
    command = (RefCommand.STOP, RefCommand.FORCE_START, RefCommand.BALL_PLACEMENT_YELLOW)[seed % 3]
    obs = _random_obstacles(rng, 4, command)
    t = np.arange(0.0, 2.0, 0.05)
    if seed >= 12:
        obs = _with_team(rng, obs, t)                        # our robots along their plans
    owner, pos = _random_plans(rng, t)
    expected = _brute_first_collision(pos, t, owner, obs)
    assert np.array_equal(first_collision(pos, t, owner, obs), expected)
    assert np.isfinite(expected).any() and np.isinf(expected).any()


@pytest.mark.parametrize("seed", range(6))
def test_collision_check_tells_the_first_collision_with_what_does_not_move(seed):
    """The time the avoider ranks lower when no plan is free (``static_priority_s``): the first
    collision with the boxes, capsules and keep-in boxes alone; the plain first collision is
    unchanged by asking for it."""
    rng = np.random.default_rng(200 + seed)
    command = (RefCommand.STOP, RefCommand.FORCE_START, RefCommand.BALL_PLACEMENT_YELLOW)[seed % 3]
    t = np.arange(0.0, 2.0, 0.05)
    obs = _with_team(rng, _random_obstacles(rng, 4, command), t)
    owner, pos = _random_plans(rng, t, n_plans=40)
    hit, static = first_collision(pos, t, owner, obs, with_static=True)
    assert np.array_equal(hit, first_collision(pos, t, owner, obs))
    still = Obstacles(obs.robot_radius_m, tuple(k for k in obs.kinds if not k.moving))
    assert np.array_equal(static, first_collision(pos, t, owner, still))
    assert (static > hit).any() and np.isfinite(static).any()


@pytest.mark.parametrize("seed", range(8))
def test_collision_check_in_one_call_equals_the_kind_by_kind_check(seed, monkeypatch):
    """Circles, teammates' paths, boxes and walls in one compiled call
    (``planner.kernels.plan_hits``): the same first collisions (all kinds and the static ones
    alone) and start flags as the check kind by kind, with and without the moving-sample
    horizon, bit for bit."""
    rng = np.random.default_rng(300 + seed)
    command = (RefCommand.STOP, RefCommand.FORCE_START)[seed % 2]
    t = np.arange(0.0, 2.0, 0.05)
    obs = _random_obstacles(rng, 4, command)
    if seed >= 2:
        obs = _with_team(rng, obs, t)
    owner, pos = _random_plans(rng, t, n_plans=30)
    k_moving = None if seed % 4 < 2 else 25
    assert avoid_module._hit_kinds(obs, t[:k_moving]) is not None
    fused = first_collision(pos, t, owner, obs, k_moving, with_start=True, with_static=True)
    alone = first_collision(pos, t, owner, obs, k_moving)
    monkeypatch.setattr(avoid_module, "_hit_args", lambda *a: None)
    by_kind = first_collision(pos, t, owner, obs, k_moving, with_start=True, with_static=True)
    for got, want in ((fused[0], by_kind[0]), (alone, by_kind[0]), (fused[2], by_kind[2])):
        assert np.array_equal(got.view(np.uint64), want.view(np.uint64))
    assert np.array_equal(fused[1], by_kind[1])
    assert np.isfinite(fused[0]).any() and np.isinf(fused[0]).any() and fused[1].any()
    assert (fused[2] > fused[0]).any() and np.isfinite(fused[2]).any()


@pytest.mark.parametrize("seed", range(8))
def test_collision_check_tells_which_plans_start_inside_an_obstacle(seed):
    """The flag the avoider uses instead of a separate clearance check: a plan starts inside
    exactly when ``clearance`` is negative at its first sample."""
    rng = np.random.default_rng(100 + seed)
    command = (RefCommand.STOP, RefCommand.FORCE_START, RefCommand.BALL_PLACEMENT_YELLOW)[seed % 3]
    t = np.arange(0.0, 2.0, 0.05)
    obs = _random_obstacles(rng, 4, command)
    if seed % 2:
        obs = _with_team(rng, obs, t)
    owner, pos = _random_plans(rng, t, n_plans=40)
    hit, inside = first_collision(pos, t, owner, obs, with_start=True)
    assert np.array_equal(hit, first_collision(pos, t, owner, obs))
    expected = clearance(pos[:, 0], owner, obs) < 0.0
    assert np.array_equal(inside, expected)
    assert inside.any() and not inside.all()


@pytest.mark.parametrize("seed", range(9))
def test_escape_points_compiled_march_matches_the_numpy_form(seed):
    """The compiled ray march gives, to the last bit, the numpy form's escape points (the
    nearest free rung on each ray, NaN where none) over every obstacle kind: circles, boxes,
    the placement capsule, the walls, the field keep-in and our robots' paths; each point it
    gives is free by ``clearance``."""
    rng = np.random.default_rng(300 + seed)
    command = (RefCommand.STOP, RefCommand.FORCE_START, RefCommand.BALL_PLACEMENT_YELLOW)[seed % 3]
    n = 4
    own = np.column_stack([rng.uniform(-4.5, 4.5, (n, 2)), np.zeros(n)])
    rules = _rules(n, command, keeper=0, placement_target=(1.0, 1.0), ball_xy=(0.0, 0.0),
                   avoid_ball=rng.random(n) < 0.5)
    opp = rng.uniform(-4, 4, (6, 2))
    obs = build_obstacles(CFG, GEO, -1, rules, own, rng.uniform(-1, 1, (n, 3)),
                          np.ones(n, bool), opp, rng.uniform(-1, 1, (6, 2)), ball_xy=(0.2, -0.3),
                          ball_vel=(0.5, 0.0), on_field=np.arange(n) != 1)
    t = np.arange(0.0, 2.0, 0.05)
    if seed % 2:
        obs = _with_team(rng, obs, t, n)
    # starts inside opponents, at the ball, the placement corridor, defense areas, off the field
    near = np.concatenate([opp, [[0.2, -0.3], [0.6, 0.35], [-GEO.half_length_m + 0.3, 0.0],
                                 [GEO.half_length_m + 0.25, 1.0]]])
    points = np.concatenate([near + rng.normal(0.0, 0.08, near.shape),
                             rng.uniform(-5.0, 5.0, (6, 2))])
    owner = rng.integers(0, n, len(points))
    for dirs, reach_m in ((8, 2.5), (5, 0.4)):
        got = escape_points(points, owner, obs, 0.05, dirs, reach_m)
        want = _escape_points_numpy(points, owner, obs, 0.05, *_rays(dirs, reach_m))
        assert np.array_equal(got, want, equal_nan=True)
        found = np.isfinite(got[..., 0])
        gap = clearance(got[found], np.broadcast_to(owner[:, None], found.shape)[found], obs)
        assert np.all(gap >= 0.05)
    assert found.any() and not found.all()                # a short reach leaves some rays


def test_goals_inside_obstacles_are_moved_out_to_the_nearest_free_place():
    """Goals in boxes, circles (standing robots, the ball in STOP), the placement corridor or
    outside the walls end up clear of all of them; free goals are left alone."""
    rng = np.random.default_rng(4)
    moved = 0
    for trial in range(200):
        command = (RefCommand.STOP, RefCommand.FORCE_START,
                   RefCommand.BALL_PLACEMENT_YELLOW)[trial % 3]
        rules = _rules(5, command, keeper=0, placement_target=(1.0, 1.0), ball_xy=(0.0, 0.0))
        own = np.column_stack([rng.uniform(-4.5, 4.5, (5, 2)), np.zeros(5)])
        obs = build_obstacles(CFG, GEO, -1, rules, own, np.zeros((5, 3)), np.ones(5, bool),
                              rng.uniform(-4, 4, (6, 2)), np.zeros((6, 2)), ball_xy=(0.0, 0.0))
        goals = rng.uniform(-5.5, 5.5, (5, 2))
        out = push_out(goals, np.arange(5), obs, extra_m=0.01)
        before = clearance(goals, np.arange(5), obs)
        after = clearance(out, np.arange(5), obs)
        assert np.all(after >= 0.005)
        free = before >= 0.01
        assert np.allclose(out[free], goals[free])                    # free goals untouched
        moved += int(np.sum(~free))
    assert moved > 300


def _drive(start, goal, obstacles_xy, obstacles_vel, ticks, keeper=9, command=None,
           robot_ids=(1,)):
    """Closed loop of one robot among moving circles; returns the log and the obstacle paths."""
    n = len(robot_ids)
    planner = MotionPlanner(CFG, dict.fromkeys(range(n), ROBOT))
    plant = KinematicPlant(np.atleast_2d(start), tau_s=TAU, dt_s=0.005)
    rules = robot_rules(command or RefCommand.FORCE_START, "blue", robot_ids, keeper,
                        rules=CFG.rules, limits=CFG.limits)
    o0 = np.asarray(obstacles_xy, float).reshape(-1, 2)
    ov = np.asarray(obstacles_vel, float).reshape(-1, 2)

    def obstacles(t_ns, pose, vel):
        seen = plant.t_ns - plant.vision_delay_ns
        return build_obstacles(CFG, GEO, -1, rules, pose, vel, np.ones(n, bool),
                               o0 + ov * (seen / NS_PER_S), ov)

    log = simulate(planner, plant, ticks, Goals.poses(np.atleast_2d(goal)), rules, obstacles)
    t = log["t_ns"] / NS_PER_S
    obs_path = o0[None] + ov[None] * t[:, None, None]
    return log, obs_path


def _min_distance(log, obs_path):
    d = log["pose"][:, :, None, :2] - obs_path[:, None, :, :]
    return float(np.min(np.hypot(d[..., 0], d[..., 1])))


def test_a_wall_of_robots_is_driven_around_without_contact():
    wall = np.column_stack([np.zeros(11), np.linspace(-0.9, 0.9, 11)])
    log, path = _drive([-2.0, 0.0, 0.0], [2.0, 0.0, 0.0], wall, np.zeros_like(wall), 450)
    assert _min_distance(log, path) >= CONTACT_M + CFG.avoid.margin_m * 0.5
    pos = log["pose"][:, 0, :2]
    assert np.hypot(*(pos[-1] - [2.0, 0.0])) < 0.01
    assert np.abs(pos[np.argmin(np.abs(pos[:, 0])), 1]) > 0.9 + CONTACT_M   # went round an end


def test_an_oncoming_robot_is_dodged():
    log, path = _drive([-2.0, 0.0, 0.0], [2.0, 0.0, 0.0], [[2.0, 0.0]], [[-1.5, 0.0]], 400)
    assert _min_distance(log, path) >= CONTACT_M
    assert np.hypot(*(log["pose"][-1, 0, :2] - [2.0, 0.0])) < 0.02


def test_escape_from_inside_an_obstacle_and_never_deeper():
    # starts overlapping a standing robot and inside our own defense area (not the keeper)
    start = np.array([-4.2, 0.3, 0.0])
    other = np.array([[-4.1, 0.3]])
    log, _ = _drive(start, [-1.0, 0.3, 0.0], other, [[0.0, 0.0]], 400)
    pos = log["pose"][:, 0, :2]
    d = np.hypot(*(pos - other[0]).T)
    first_clear = int(np.argmax(d >= CONTACT_M))
    assert np.all(np.diff(d[:first_clear]) >= -1e-6)             # only ever moved away
    assert np.all(d[first_clear:] >= CONTACT_M)
    assert np.hypot(*(pos[-1] - [-1.0, 0.3])) < 0.01


def _box_distance(p, box):
    """Euclidean distance of points (K, 2) to a box (x0, x1, y0, y1); 0 inside."""
    x0, x1, y0, y1 = box
    dx = np.maximum(np.maximum(x0 - p[:, 0], p[:, 0] - x1), 0.0)
    dy = np.maximum(np.maximum(y0 - p[:, 1], p[:, 1] - y1), 0.0)
    return np.hypot(dx, dy)


def test_only_the_keeper_enters_our_defense_area():
    # our goal is at -x: from below our defense area to above it, next to the goal line
    x0, _, y0, y1 = GEO.defense_area(-1)
    start, goal = [x0 + 0.3, y0 - 0.4, 0.0], [x0 + 0.3, y1 + 0.4, 0.0]
    field_log, _ = _drive(start, goal, np.zeros((0, 2)), np.zeros((0, 2)), 350, keeper=9)
    p = field_log["pose"][:, 0, :2]
    assert _box_distance(p, GEO.defense_area(-1)).min() >= ROBOT.radius_m
    assert np.hypot(*(p[-1] - goal[:2])) < 0.01
    keeper_log, _ = _drive(start, goal, np.zeros((0, 2)), np.zeros((0, 2)), 300, keeper=1)
    pk = keeper_log["pose"][:, 0, :2]
    assert GEO.in_defense_area(pk[:, 0], pk[:, 1], -1).any()      # the keeper cuts through
    assert np.hypot(*(pk[-1] - goal[:2])) < 0.01


def test_the_opponent_defense_area_is_kept_0_2_m_clear_in_stop():
    x0, _, y0, _ = GEO.defense_area(1)
    start, goal = [x0 - 0.5, y0 - 0.4, 0.0], [x0 + 0.3, 0.0, 0.0]     # goal inside it
    log, _ = _drive(start, goal, np.zeros((0, 2)), np.zeros((0, 2)), 300,
                    command=RefCommand.STOP)
    p = log["pose"][:, 0, :2]
    body = ROBOT.radius_m + CFG.rules.opponent_defense_distance_m
    assert _box_distance(p, GEO.defense_area(1)).min() >= body
    assert x0 - p[-1, 0] < body + 0.05                                 # parked close in front


def test_same_seed_same_commands():
    wall = np.column_stack([np.zeros(7), np.linspace(-0.6, 0.6, 7)])
    a, _ = _drive([-2.0, 0.1, 0.0], [2.0, 0.0, 0.0], wall, np.zeros_like(wall), 120)
    b, _ = _drive([-2.0, 0.1, 0.0], [2.0, 0.0, 0.0], wall, np.zeros_like(wall), 120)
    assert np.array_equal(a["body"], b["body"])


def _crowded(seed, n_obs=8, speed_mps=1.0):
    rng = np.random.default_rng(seed)
    hl, hw = GEO.half_length_m - 0.6, GEO.half_width_m - 0.3

    def free(p):
        return not (GEO.in_defense_area(p[0], p[1], 1, 0.15)
                    or GEO.in_defense_area(p[0], p[1], -1, 0.15))

    while True:
        start, goal = rng.uniform([-hl, -hw], [hl, hw], (2, 2))
        if 1.5 < np.hypot(*(goal - start)) < 3.0 and free(start) and free(goal):
            break
    pos: list[np.ndarray] = []
    while len(pos) < n_obs:
        p = rng.uniform([-hl, -hw], [hl, hw])
        if (np.hypot(*(p - start)) > 1.0 and np.hypot(*(p - goal)) > 0.5
                and all(np.hypot(*(p - q)) > 0.4 for q in pos)):
            pos.append(p)
    heading = rng.uniform(-math.pi, math.pi, n_obs)
    vel = rng.uniform(0.0, speed_mps, n_obs)[:, None] * np.column_stack(
        [np.cos(heading), np.sin(heading)])
    return np.array([*start, 0.0]), np.array([*goal, 0.0]), np.array(pos), vel


@pytest.mark.slow
def test_crowded_random_fields_have_no_contact():
    """100 fields of 8 robots crossing at up to 1 m/s (they keep their predicted motion): our
    robot, sent 1.5–3 m across, never touches one, and most runs arrive within 2 s."""
    arrived = 0
    for seed in range(100):
        start, goal, o0, ov = _crowded(seed)
        log, path = _drive(start, goal, o0, ov, 200)
        assert _min_distance(log, path) >= CONTACT_M, f"contact in field {seed}"
        arrived += np.hypot(*(log["pose"][-1, 0, :2] - goal[:2])) < 0.02
    assert arrived >= 85


@pytest.mark.parametrize("seed", range(1, 7))
def test_fused_batch_steps_equal_the_steps_they_replace(seed):
    """The avoider's fused steps bit for bit against the steps they replace: the batch's split
    of direct rows and candidates (``split_pairs`` = ``split_rows`` of the concatenated rows
    and points), the second legs' inputs (``leg2_inputs`` = ``leg_switch`` + ``split_rows``
    with the candidates' robots' limits) and sampling with the collision check
    (``_sampled_hits`` = ``sample`` + ``first_collision``), and a batch written into kept plans
    (``Plan.replaced_split`` = ``Plan.replaced`` of its two parts)."""
    from planner.avoid import _sampled_hits
    from planner.jit import kernels
    from planner.limits import SHARE_MAX, SHARE_MIN, Limits2D, solve_segments
    from planner.segments import Plan
    from planner.solver import RuckigSolver

    rng = np.random.default_rng(400 + seed)
    n, c_n = 5, 9
    p0, goal = rng.uniform(-4, 4, (n, 2)), rng.uniform(-4, 4, (n, 2))
    v0, a0 = rng.uniform(-2.5, 2.5, (n, 2)), rng.uniform(-3, 3, (n, 2))
    lim = Limits2D(rng.uniform(1.0, 3.0, n), rng.uniform(2, 4, n), rng.uniform(2, 5, n),
                   rng.uniform(20, 60, n))
    c = lim.columns
    cols = (c[0, :, 0], c[1, :, 0], c[2, :, 0], c[3, :, 0], SHARE_MIN, SHARE_MAX)
    fresh = np.flatnonzero(rng.random(n) < 0.6)
    owner = rng.integers(0, n, c_n)
    point = rng.uniform(-4, 4, (c_n, 2))
    got = kernels().split_pairs(p0, v0, a0, fresh, goal, owner, point, *cols)
    want = kernels().split_rows(p0, v0, a0, np.concatenate([fresh, owner]),
                                np.concatenate([goal[fresh], point]), *cols)
    assert got.tobytes() == want.tobytes()
    solver = RuckigSolver(2)
    first = solver.solve_rows(got[:8])
    frac = np.where(rng.random(c_n) < 0.3, np.nan, rng.uniform(0.2, 0.9, c_n))
    absolute = rng.uniform(0.0, 2.0, c_n)
    switch, inputs = kernels().leg2_inputs(first.coef, first.duration, len(fresh), frac,
                                           absolute, goal, owner, *cols)
    switch0, (ps, vs, as_) = kernels().leg_switch(first.coef, first.duration, len(fresh), frac,
                                                  absolute)
    assert switch.tobytes() == switch0.tobytes()
    leg2 = solve_segments(solver, ps, vs, as_, goal[owner], lim.take(owner))
    assert solver.solve_rows(inputs[:8]).coef.tobytes() == leg2.coef.tobytes()
    t = np.arange(0.0, 2.0, 0.05)
    obs = _with_team(rng, _random_obstacles(rng, n, RefCommand.FORCE_START), t, n)
    plans = Plan.two_leg(first, len(fresh), switch, leg2)
    kept = Plan.direct(solver.solve_rows(kernels().split_rows(
        p0, v0, a0, np.arange(n), goal[::-1].copy(), *cols)[:8]))
    split = kept.replaced_split(fresh, plans, len(fresh), 0.02)
    joined = kept.replaced(fresh, plans.take(slice(0, len(fresh))),
                           plans.take(slice(len(fresh), None)), 0.02)
    for a, b in ((split.seg.coef, joined.seg.coef), (split.peak, joined.peak),
                 (split.seg.duration, joined.seg.duration)):
        assert a.tobytes() == b.tobytes()
    rows = np.concatenate([fresh, owner])
    pos, hit, inside, static = _sampled_hits(plans.seg.coef, t, rows, obs, 25)
    pos0 = kernels().sample(plans.seg.coef, t, False)[0]
    want = first_collision(pos0, t, rows, obs, 25, with_start=True, with_static=True)
    assert pos.tobytes() == pos0.tobytes()
    for a, b in zip((hit, inside, static), want, strict=True):
        assert a.tobytes() == b.tobytes()
    assert np.isfinite(hit).any()
