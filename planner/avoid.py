"""Time-aware obstacle avoidance by sub-destination sampling (TIGERs-style), vectorised.

Obstacles: moving circles (robots predicted along their velocity, the ball), keep-out boxes (goals,
defense areas), keep-out capsules (ball placement corridor) and the keep-in box of the boundary
walls. A plan collides at the first sample time where the robot's centre comes closer to an
obstacle than robot radius + obstacle radius + margin (+ ``growth·t`` for moving circles, whose
prediction grows less certain). An obstacle the robot already violates at the start does not count
while the robot gets out of it (distance not shrinking) and counts again once it was clear.

When the direct Ruckig plan collides, sub-destinations are sampled at ``angles_deg`` off the direct
line on both sides and ``length_factors`` times its length; the robot heads there and switches back
to the goal at a fraction of that leg's duration. Last tick's winner is kept as a candidate, plus an
escape point when the start is inside an obstacle; the fastest collision-free plan wins (a new one
must beat the kept winner by ``hysteresis_s``), or, if none is free, the one colliding latest.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from core.geometry import FieldGeometry
from planner.config import AvoidConfig
from planner.trajectory import Plan, RuckigSolver, concat_plans, split_limits

_BIG = 1e9
_DEEPER_TOL_M = 1e-4
_ESCAPES = 8  # escape directions tried when a robot starts inside an obstacle
_STATIC_MPS = 0.3  # circles slower than this are standing: no growing margin, goals pushed off


@dataclass(frozen=True)
class Obstacles:
    """Everything N planned robots must keep clear of during one tick.

    Circles (O): centre ``circle_pos`` moving at ``circle_vel`` (held after ``predict_s``), radius
    ``circle_radius`` (the obstacle's own size plus any rule distance); ``circle_mask`` (N, O) says
    which robot avoids which. Boxes (R, 4) are (x_min, x_max, y_min, y_max) with extra clearance
    ``rect_margin`` (R,) and mask (N, R). Capsules (S, 5) are (x0, y0, x1, y1, radius), mask (N, S).
    ``keep_in`` (x_min, x_max, y_min, y_max) is the area inside the boundary walls. The first
    ``team`` circles are our own robots (``with_team_paths`` replaces them by their plans):
    ``paths`` (P, K, 2) are positions at the planner's sample times, radius ``path_radius``,
    mask (N, P).
    """

    robot_radius_m: float
    margin_m: float
    growth_mps: float
    predict_s: float
    circle_pos: np.ndarray
    circle_vel: np.ndarray
    circle_radius: np.ndarray
    circle_mask: np.ndarray
    rects: np.ndarray
    rect_margin: np.ndarray
    rect_mask: np.ndarray
    capsules: np.ndarray
    capsule_mask: np.ndarray
    keep_in: np.ndarray
    keep_in_margin_m: float
    team: int = 0
    paths: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 1, 2)))
    path_radius: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    path_mask: np.ndarray | None = None

    def with_team_paths(self, paths, visible) -> Obstacles:
        """Our robots as the paths (N, K, 2) of their plans instead of constant-velocity circles:
        robot i avoids every other visible robot j along j's plan."""
        n = len(paths)
        mask = self.circle_mask.copy()
        mask[:, :self.team] = False
        return dataclasses.replace(
            self, circle_mask=mask, paths=np.asarray(paths, float),
            path_radius=np.full(n, self.robot_radius_m),
            path_mask=~np.eye(n, dtype=bool) & np.asarray(visible, bool)[None, :])

    @staticmethod
    def empty(n_robots: int, cfg: AvoidConfig, keep_in=(-1e6, 1e6, -1e6, 1e6)) -> Obstacles:
        """No obstacles but the ``keep_in`` box (default: unbounded)."""
        return Obstacles(cfg.robot_radius_m, cfg.margin_m, cfg.margin_growth_mps,
                         cfg.obstacle_predict_s, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0),
                         np.zeros((n_robots, 0), bool), np.zeros((0, 4)), np.zeros(0),
                         np.zeros((n_robots, 0), bool), np.zeros((0, 5)),
                         np.zeros((n_robots, 0), bool), np.asarray(keep_in, float),
                         cfg.boundary_margin_m)


def field_boxes(field: FieldGeometry, own_side: int, goal_margin_m: float):
    """Named keep-out boxes of a field: own/opponent defense area and goal (with its walls), and
    the keep-in box inside the boundary walls. ``own_side`` is +1 if our goal is at +x."""
    boxes = {}
    for name, side in (("own", own_side), ("opp", -own_side)):
        boxes[f"{name}_defense"] = field.defense_area(side)
        x_line = side * field.half_length_m
        x_back = side * (field.half_length_m + field.goal_depth_m + field.goal_wall_thickness_m)
        hw = field.goal_width_m / 2 + field.goal_wall_thickness_m
        # the goal box starts a hair behind the goal line so a keeper may stand on the line
        boxes[f"{name}_goal"] = (min(x_line, x_back) + (goal_margin_m if side > 0 else 0.0),
                                 max(x_line, x_back) - (0.0 if side > 0 else goal_margin_m),
                                 -hw, hw)
    ex, ey = field.outer_extent_m()
    return boxes, np.array([-ex, ex, -ey, ey])


def _box_distance(x, y, x0, x1, y0, y1):
    """Signed distance of points (x, y) to boxes [x0, x1] × [y0, y1], elementwise with
    broadcasting: positive outside, negative inside."""
    lx, hx, ly, hy = x0 - x, x - x1, y0 - y, y - y1
    ex, ey = np.maximum(lx, hx), np.maximum(ly, hy)
    dx, dy = np.maximum(ex, 0.0), np.maximum(ey, 0.0)
    outside = np.sqrt(dx * dx + dy * dy)
    return np.where(outside > 0.0, outside, np.maximum(ex, ey))


def _capsule_distance(x, y, caps):
    """Distance (S, …) of points x, y (…) to capsule axes (segments) of ``caps`` (S, 5)."""
    shape = (-1,) + (1,) * np.ndim(x)
    ax, ay, bx, by = (caps[:, k].reshape(shape) for k in range(4))
    ex, ey = bx - ax, by - ay
    den = np.maximum(ex * ex + ey * ey, 1e-12)
    s = np.clip(((x - ax) * ex + (y - ay) * ey) / den, 0.0, 1.0)
    qx, qy = x - (ax + s * ex), y - (ay + s * ey)
    return np.sqrt(qx * qx + qy * qy)


def _hits(gap: np.ndarray, grow=None) -> np.ndarray:
    """Collisions from clearance gaps (…, K) along the last axis (time), with the escape rule:
    an obstacle violated from the start counts only where the robot gets closer to it or after
    it was once clear. ``grow`` (K,) is the part of the required clearance that grows with time
    (prediction uncertainty): it is not the robot getting closer."""
    viol = gap < 0.0
    ever_clear = np.logical_or.accumulate(~viol, axis=-1)
    dist = gap if grow is None else gap + grow
    deeper = np.zeros_like(viol)
    deeper[..., 1:] = dist[..., 1:] < dist[..., :-1] - _DEEPER_TOL_M
    return viol & (ever_clear | deeper)


def clearance(points, owner, obs: Obstacles, t_s: float = 0.0,
              circle_max_mps: float = np.inf) -> np.ndarray:
    """Smallest gap (N,) between robots at ``points`` (N, 2) and what they must avoid at time
    ``t_s`` (negative: violated), over circles (those slower than ``circle_max_mps``), boxes,
    capsules and the keep-in box."""
    p = np.asarray(points, dtype=float)
    x, y = p[:, 0:1], p[:, 1:2]
    r = obs.robot_radius_m
    k = obs.keep_in
    gaps = [np.minimum(np.minimum(x - k[0], k[1] - x), np.minimum(y - k[2], k[3] - y))
            - (r + obs.keep_in_margin_m)]
    tk = min(t_s, obs.predict_s)
    c = obs.circle_pos + obs.circle_vel * tk
    d = np.sqrt((x - c[:, 0]) ** 2 + (y - c[:, 1]) ** 2)
    speed = np.hypot(obs.circle_vel[:, 0], obs.circle_vel[:, 1])
    need = r + obs.margin_m + obs.circle_radius + obs.growth_mps * t_s * (speed >= _STATIC_MPS)
    slow = speed < circle_max_mps
    gaps.append(np.where(obs.circle_mask[owner] & slow, d - need, np.inf))
    if obs.paths.shape[0]:
        q = obs.paths[:, 0]
        dq = np.sqrt((x - q[:, 0]) ** 2 + (y - q[:, 1]) ** 2)
        gaps.append(np.where(obs.path_mask[owner], dq - (r + obs.margin_m + obs.path_radius),
                             np.inf))
    sd = _box_distance(x, y, *obs.rects.T) - (r + obs.rect_margin)
    gaps.append(np.where(obs.rect_mask[owner], sd, np.inf))
    near = _capsule_nearest(p, obs.capsules)
    dc = np.sqrt((x - near[..., 0]) ** 2 + (y - near[..., 1]) ** 2)
    gaps.append(np.where(obs.capsule_mask[owner], dc - (r + obs.margin_m + obs.capsules[:, 4]),
                         np.inf))
    return np.min(np.concatenate(gaps, axis=1), axis=1, initial=np.inf)


def first_collision(pos, t_s, owner, obs: Obstacles, k_moving: int | None = None) -> np.ndarray:
    """Time (M,) of each plan's first collision among sample times ``t_s`` (K,); inf if none.

    ``pos`` (M, K, 2) are the plans' positions, ``owner`` (M,) the robot each plan is for.
    Moving circles are checked on the first ``k_moving`` samples only (their prediction horizon),
    boxes, capsules and walls on all. Circles and boxes are only checked for plan/obstacle pairs
    whose bounding boxes meet.
    """
    t_s = np.asarray(t_s, dtype=float)
    m = pos.shape[0]
    x, y = pos[..., 0], pos[..., 1]                                      # (M, K)
    r = obs.robot_radius_m
    hit = np.zeros(x.shape, bool)
    lo, hi = pos.min(axis=1), pos.max(axis=1)                              # (M, 2)
    if obs.circle_pos.shape[0]:
        km = x.shape[1] if k_moving is None else k_moving
        tc = t_s[:km]
        lo_c, hi_c = pos[:, :km].min(axis=1), pos[:, :km].max(axis=1)
        tk = np.minimum(tc, obs.predict_s)
        cx = obs.circle_pos[:, 0:1] + obs.circle_vel[:, 0:1] * tk          # (O, Kc)
        cy = obs.circle_pos[:, 1:2] + obs.circle_vel[:, 1:2] * tk
        need = r + obs.margin_m + obs.circle_radius                        # (O,)
        moving = np.hypot(obs.circle_vel[:, 0], obs.circle_vel[:, 1]) >= _STATIC_MPS
        reach = need + obs.growth_mps * tc[-1]
        near = (obs.circle_mask[owner]
                & (lo_c[:, None, 0] <= cx.max(axis=1) + reach)
                & (hi_c[:, None, 0] >= cx.min(axis=1) - reach)
                & (lo_c[:, None, 1] <= cy.max(axis=1) + reach)
                & (hi_c[:, None, 1] >= cy.min(axis=1) - reach))
        pm, po = np.nonzero(near)
        if len(pm):
            dx, dy = x[pm, :km] - cx[po], y[pm, :km] - cy[po]              # (P, Kc)
            grow = obs.growth_mps * tc * moving[po][:, None]
            gap = np.sqrt(dx * dx + dy * dy) - need[po][:, None] - grow
            h = _hits(gap, grow)
            starts = np.flatnonzero(np.r_[True, pm[1:] != pm[:-1]])
            hit[pm[starts], :km] |= np.logical_or.reduceat(h, starts, axis=0)
    if obs.paths.shape[0]:
        # our robots along their own plans: known, so no growing margin
        km = obs.paths.shape[1]
        need = r + obs.margin_m + obs.path_radius                            # (P,)
        p_lo, p_hi = obs.paths.min(axis=1) - need[:, None], obs.paths.max(axis=1) + need[:, None]
        lo_c, hi_c = pos[:, :km].min(axis=1), pos[:, :km].max(axis=1)
        near = (obs.path_mask[owner] & np.all(lo_c[:, None] <= p_hi[None], axis=2)
                & np.all(hi_c[:, None] >= p_lo[None], axis=2))
        pm, pq = np.nonzero(near)
        if len(pm):
            dx = x[pm, :km] - obs.paths[pq, :, 0]
            dy = y[pm, :km] - obs.paths[pq, :, 1]
            h = _hits(np.sqrt(dx * dx + dy * dy) - need[pq][:, None])
            starts = np.flatnonzero(np.r_[True, pm[1:] != pm[:-1]])
            hit[pm[starts], :km] |= np.logical_or.reduceat(h, starts, axis=0)
    if obs.rects.shape[0]:
        grow = (r + obs.rect_margin)[:, None]
        rc = obs.rects
        near = (obs.rect_mask[owner] & (lo[:, None, 0] <= rc[:, 1] + grow[:, 0])
                & (hi[:, None, 0] >= rc[:, 0] - grow[:, 0])
                & (lo[:, None, 1] <= rc[:, 3] + grow[:, 0])
                & (hi[:, None, 1] >= rc[:, 2] - grow[:, 0]))
        pm, pr = np.nonzero(near)
        if len(pm):
            box = [rc[pr, q][:, None] for q in range(4)]
            gap = _box_distance(x[pm], y[pm], *box) - grow[pr]             # (P, K)
            h = _hits(gap)
            starts = np.flatnonzero(np.r_[True, pm[1:] != pm[:-1]])
            hit[pm[starts]] |= np.logical_or.reduceat(h, starts, axis=0)
    if obs.capsules.shape[0]:
        gap = (_capsule_distance(x, y, obs.capsules)
               - (r + obs.margin_m + obs.capsules[:, 4])[:, None, None])   # (S, M, K)
        hit |= np.any(_hits(gap) & obs.capsule_mask[owner].T[:, :, None], axis=0)
    k = obs.keep_in
    inside = np.minimum(np.minimum(x - k[0], k[1] - x), np.minimum(y - k[2], k[3] - y))
    hit |= _hits(inside - (r + obs.keep_in_margin_m))
    first = np.argmax(hit, axis=1)
    return np.where(hit[np.arange(m), first], t_s[first], np.inf)


def push_out(points, owner, obs: Obstacles, extra_m: float, static_mps: float = _STATIC_MPS,
             passes: int = 4) -> np.ndarray:
    """Move points (N, 2) of robots ``owner`` out of the obstacles they lie in, by ``extra_m``
    more than the clearance: into the keep-in box, off boxes through the nearest side, radially
    off capsules and off circles slower than ``static_mps`` (a moving one will not stay there).
    Each pass leaves the deepest violated obstacle; ``passes`` handles overlapping ones."""
    p = np.array(points, dtype=float)
    r = obs.robot_radius_m
    rows = np.arange(len(p))
    k = obs.keep_in
    lim = r + obs.keep_in_margin_m + extra_m
    lo = np.array([k[0] + lim, k[2] + lim])
    hi = np.array([k[1] - lim, k[3] - lim])
    rect_need = r + obs.rect_margin + extra_m                                    # (R,)
    rect_mask = obs.rect_mask[owner]
    centres, radius, circle_mask = _resting_circles(obs, owner, static_mps)
    circle_need = r + obs.margin_m + radius + extra_m                            # (O,)
    cap_mask = obs.capsule_mask[owner]
    cap_need = r + obs.margin_m + obs.capsules[:, 4] + extra_m
    for _ in range(passes):
        inside = np.clip(p, lo, hi)
        rect_depth = np.where(rect_mask, rect_need - _box_distance(
            p[:, :1], p[:, 1:], *obs.rects.T), -1.0)                            # (N, R)
        cx = p[:, :1] - centres[:, 0]
        cy = p[:, 1:] - centres[:, 1]
        circ_d = np.sqrt(cx * cx + cy * cy)                                      # (N, O)
        circ_depth = np.where(circle_mask, circle_need - circ_d, -1.0)
        near = _capsule_nearest(p, obs.capsules)                                 # (N, S, 2)
        qx, qy = p[:, None, 0] - near[..., 0], p[:, None, 1] - near[..., 1]
        cap_d = np.sqrt(qx * qx + qy * qy)
        cap_depth = np.where(cap_mask, cap_need - cap_d, -1.0)
        moved = np.any(inside != p)
        p = inside
        if np.any(rect_depth > 0):
            j = np.argmax(rect_depth, axis=1)
            move = rect_depth[rows, j] > 0
            box = obs.rects[j] + np.array([-1.0, 1.0, -1.0, 1.0]) * rect_need[j][:, None]
            exits = np.abs(np.column_stack([p[:, 0] - box[:, 0], box[:, 1] - p[:, 0],
                                            p[:, 1] - box[:, 2], box[:, 3] - p[:, 1]]))
            # a side whose exit lies beyond the walls (a defense area's goal line) is no exit
            blocked = np.column_stack([box[:, 0] < lo[0], box[:, 1] > hi[0],
                                       box[:, 2] < lo[1], box[:, 3] > hi[1]])
            side = np.argmin(np.where(blocked, np.inf, exits), axis=1)
            target = p.copy()
            target[:, 0] = np.where(side < 2, box[rows, np.minimum(side, 1)], p[:, 0])
            target[:, 1] = np.where(side >= 2, box[rows, np.maximum(side, 2)], p[:, 1])
            p = np.where(move[:, None], target, p)
            moved = True
        for depth, ox, oy, d, centre in ((circ_depth, cx, cy, circ_d, None),
                                         (cap_depth, qx, qy, cap_d, near)):
            if not np.any(depth > 0):
                continue
            j = np.argmax(depth, axis=1)
            move = depth[rows, j] > 0
            dd = d[rows, j]
            unit = np.column_stack([ox[rows, j], oy[rows, j]])
            unit = np.where(dd[:, None] > 1e-9, unit / np.maximum(dd, 1e-12)[:, None],
                            np.array([1.0, 0.0]))
            base = centres[j] if centre is None else centre[rows, j]
            need = (circle_need if centre is None else cap_need)[j]
            p = np.where(move[:, None], base + unit * need[:, None], p)
            moved = True
        if not moved:
            return p
    stuck = np.flatnonzero(clearance(p, owner, obs, circle_max_mps=static_mps) < 0.5 * extra_m)
    if len(stuck):
        p[stuck] = _ring_search(p[stuck], owner[stuck], obs, extra_m, static_mps)
    return p


def _resting_circles(obs: Obstacles, owner, static_mps: float):
    """(centres (Q, 2), radius (Q,), mask (N, Q)) of what stands still: circles slower than
    ``static_mps`` and the end points of team paths that come to rest within the horizon."""
    slow = obs.circle_vel[:, 0] ** 2 + obs.circle_vel[:, 1] ** 2 < static_mps**2
    centres, radius, mask = [obs.circle_pos], [obs.circle_radius], [obs.circle_mask[owner] & slow]
    if obs.paths.shape[0]:
        end = obs.paths[:, -1]
        rests = np.hypot(*(end - obs.paths[:, -2]).T) < 1e-3
        centres.append(end)
        radius.append(obs.path_radius)
        mask.append(obs.path_mask[owner] & rests)
    return np.concatenate(centres), np.concatenate(radius), np.concatenate(mask, axis=1)


def _ring_search(points, owner, obs: Obstacles, extra_m: float, static_mps: float,
                 rings: int = 10, dirs: int = 16) -> np.ndarray:
    """For points the analytic push-out left inside (squeezed between obstacles or against a
    wall): the nearest free point on rings of growing radius around each, else the point."""
    ang = np.linspace(0.0, 2 * np.pi, dirs, endpoint=False)
    rad = 0.05 * 1.5 ** np.arange(rings)
    ring = (rad[:, None, None] * np.stack([np.cos(ang), np.sin(ang)], -1)[None]).reshape(-1, 2)
    cand = points[:, None, :] + ring[None]                                       # (V, C, 2)
    gap = clearance(cand.reshape(-1, 2), np.repeat(owner, len(ring)), obs,
                    circle_max_mps=static_mps).reshape(len(points), -1)
    ok = gap >= extra_m
    first = np.argmax(ok, axis=1)
    found = ok[np.arange(len(points)), first]
    return np.where(found[:, None], cand[np.arange(len(points)), first], points)


def escape_points(points, owner, obs: Obstacles, extra_m: float, dirs: int = 8,
                  reach_m: float = 2.5) -> np.ndarray:
    """For each point (V, 2), the nearest point clear of every obstacle (circles at their current
    place) along each of ``dirs`` directions, up to ``reach_m`` (NaN where none): ways out when
    a robot starts inside something. Distances grow geometrically from 5 cm (×1.25)."""
    ang = np.linspace(0.0, 2 * np.pi, dirs, endpoint=False)
    unit = np.stack([np.cos(ang), np.sin(ang)], axis=-1)                      # (D, 2)
    dist = 0.05 * 1.25 ** np.arange(int(np.log(reach_m / 0.05) / np.log(1.25)) + 1)
    cand = points[:, None, None, :] + dist[None, None, :, None] * unit[None, :, None, :]
    v, d, s = cand.shape[:3]
    gap = clearance(cand.reshape(-1, 2), np.repeat(owner, d * s), obs).reshape(v, d, s)
    ok = gap >= extra_m
    first = np.argmax(ok, axis=2)
    found = np.take_along_axis(ok, first[..., None], axis=2)[..., 0]
    best = np.take_along_axis(cand, first[..., None, None].repeat(2, -1), axis=2)[..., 0, :]
    return np.where(found[..., None], best, np.nan)


def _capsule_nearest(p, caps):
    """Nearest points (N, S, 2) on the capsule axes (S, 5) to points p (N, 2)."""
    ax, ay = caps[:, 0], caps[:, 1]
    ex, ey = caps[:, 2] - ax, caps[:, 3] - ay
    den = np.maximum(ex * ex + ey * ey, 1e-12)
    s = np.clip(((p[:, :1] - ax) * ex + (p[:, 1:] - ay) * ey) / den, 0.0, 1.0)
    return np.stack([ax + s * ex, ay + s * ey], axis=-1)


@dataclass(frozen=True)
class Limits2D:
    """2-D translation limits per robot (N,): speed, accelerating, braking, jerk."""

    speed: np.ndarray
    accel: np.ndarray
    brake: np.ndarray
    jerk: np.ndarray

    def take(self, index) -> Limits2D:
        return Limits2D(self.speed[index], self.accel[index], self.brake[index], self.jerk[index])


def solve_direct(solver: RuckigSolver, p0, v0, a0, goal, lim: Limits2D) -> Plan:
    """Time-optimal direct translation plans (N) from (p0, v0, a0) to rest at ``goal``."""
    ax = split_limits(goal - p0, v0, a0, lim.speed, lim.accel, lim.brake, lim.jerk)
    return Plan.direct(solver.solve(p0, ax.v0, ax.a0, goal, ax.vmax, ax.amax, ax.amin, ax.jmax))


@dataclass(frozen=True)
class AvoidResult:
    """The chosen plan per robot, its first collision time (inf: free), whether it is a detour,
    the candidates tried, and the chosen plans' positions (N, K, 2) at the avoider's sample
    times (NaN for robots not checked)."""

    plan: Plan
    t_hit_s: np.ndarray
    detour: np.ndarray
    candidates: int
    positions: np.ndarray


class Avoider:
    """Sub-destination search over N robots; keeps each robot's last winner between ticks."""

    def __init__(self, n_robots: int, cfg: AvoidConfig) -> None:
        self.cfg = cfg
        self.n = n_robots
        self.solver = RuckigSolver(2)
        self.rng = np.random.default_rng(cfg.seed)
        fine = np.arange(0.0, min(cfg.coarse_after_s, cfg.horizon_s), cfg.sample_dt_s)
        coarse = np.arange(fine[-1] + 2 * cfg.sample_dt_s, cfg.horizon_s + 1e-9,
                           2 * cfg.sample_dt_s)
        tail = np.arange(coarse[-1] + 3 * cfg.sample_dt_s, cfg.static_horizon_s + 1e-9,
                         3 * cfg.sample_dt_s)
        self.t_s = np.concatenate([fine, coarse, tail])
        self.k_moving = len(fine) + len(coarse)
        ang = np.deg2rad(np.asarray(cfg.angles_deg, float))
        grid = [(s * a, f, w) for a in ang for s in (1.0, -1.0) for f in cfg.length_factors
                for w in cfg.switch_fractions]
        self._grid = np.asarray(grid)                                    # (G, 3)
        self._kept_point = np.zeros((n_robots, 2))
        self._kept_switch_ns = np.zeros(n_robots, np.int64)
        self._kept = np.zeros(n_robots, bool)
        self._need = np.zeros(n_robots, bool)

    def forget(self, which) -> None:
        """Drop the kept winner and pending detour search of robots ``which``."""
        self._kept[which] = False
        self._need[which] = False

    def plan(self, t_eff_ns: int, p0, v0, a0, goal, lim: Limits2D, obs: Obstacles,
             active) -> AvoidResult:
        """Plans (N) from start states (N, 2) to goals (N, 2); ``active`` (N,) robots avoid.

        One batch per tick: the direct plans of all robots and the candidates of the robots whose
        direct plan collided last tick are solved and checked together. A robot whose direct plan
        now collides within ``urgent_s`` without having had candidates gets them in a second
        round; one that collides later gets them from the next tick on.
        """
        p0, v0, a0, goal = (np.asarray(x, dtype=float) for x in (p0, v0, a0, goal))
        n = self.n
        active = np.asarray(active, bool)
        idx = np.flatnonzero(self._need & active)
        self._kept &= self._need & active
        cand = self._candidates(t_eff_ns, idx, p0, goal, obs)
        rows = np.concatenate([np.arange(n), cand[0]])
        first = solve_direct(self.solver, p0[rows], v0[rows], a0[rows],
                             np.concatenate([goal, cand[1]]), lim.take(rows)).leg1
        direct = Plan.direct(first.take(slice(0, n)))
        checked = np.flatnonzero(active)
        plans, switch = self._second_legs(cand, first.take(slice(n, None)), goal, lim)
        every = direct.take(checked) if plans is None else concat_plans(
            [direct.take(checked), plans])
        owners = np.concatenate([checked, cand[0]])
        pos_all = every.positions(self.t_s)
        hit_all = first_collision(pos_all, self.t_s, owners, obs, self.k_moving)
        pos_robot = np.full((n, len(self.t_s), 2), np.nan)
        pos_robot[checked] = pos_all[:len(checked)]
        t_hit = np.full(n, np.inf)
        t_hit[checked] = hit_all[:len(checked)]
        c_hit = hit_all[len(checked):]

        urgent = np.flatnonzero(active & (t_hit <= self.cfg.urgent_s) & ~self._need)
        if len(urgent):
            more = self._candidates(t_eff_ns, urgent, p0, goal, obs)
            leg1 = solve_direct(self.solver, p0[more[0]], v0[more[0]], a0[more[0]], more[1],
                                lim.take(more[0])).leg1
            plans2, switch2 = self._second_legs(more, leg1, goal, lim)
            pos2 = plans2.positions(self.t_s)
            hit2 = first_collision(pos2, self.t_s, more[0], obs, self.k_moving)
            pos_all = np.concatenate([pos_all, pos2])
            cand = tuple(np.concatenate([x, y]) for x, y in zip(cand, more, strict=True))
            plans = plans2 if plans is None else concat_plans([plans, plans2])
            switch = np.concatenate([switch, switch2])
            c_hit = np.concatenate([c_hit, hit2])
            idx = np.union1d(idx, urgent)
        self._need = active & np.isfinite(t_hit)
        detour = np.zeros(n, bool)
        if plans is None:
            return AvoidResult(direct, t_hit, detour, 0, pos_robot)
        c_pos = pos_all[len(checked):]
        return self._choose(t_eff_ns, idx, direct, t_hit, cand, plans, switch, c_hit, pos_robot,
                            c_pos)

    def _second_legs(self, cand, leg1, goal, lim: Limits2D):
        """Two-leg plans for candidates ``cand`` from their first legs, and the switch times."""
        c_owner, _, c_frac, c_abs, _ = cand
        if not len(c_owner):
            return None, np.zeros(0)
        switch = np.where(np.isnan(c_frac), np.minimum(c_abs, leg1.duration),
                          np.nan_to_num(c_frac) * leg1.duration)
        ps, vs, as_ = (x[:, 0, :] for x in leg1.at(switch[:, None]))
        leg2 = solve_direct(self.solver, ps, vs, as_, goal[c_owner], lim.take(c_owner)).leg1
        return Plan(leg1, switch, leg2), switch

    def _choose(self, t_eff_ns, idx, direct: Plan, t_hit, cand, plans: Plan, switch,
                c_hit, pos_robot, c_pos) -> AvoidResult:
        """Per robot in ``idx`` the fastest free plan among its direct plan and candidates, or
        the one colliding latest; keeps the winning sub-destinations for the next tick."""
        n = self.n
        c_owner, c_point, _, _, c_slot = cand
        width = 2 + _ESCAPES + self.cfg.candidates_per_tick
        row = np.searchsorted(idx, c_owner)
        dur = np.full((len(idx), width), np.inf)
        hit = np.full((len(idx), width), -np.inf)
        dur[:, 0] = direct.duration[idx]
        hit[:, 0] = t_hit[idx]
        dur[row, c_slot] = plans.duration - np.where(c_slot == 1, self.cfg.hysteresis_s, 0.0)
        hit[row, c_slot] = c_hit
        free = np.isposinf(hit)
        late = np.where(np.isfinite(hit), hit, -_BIG)
        score = np.where(free, dur, _BIG - late + 1e-3 * np.minimum(dur, _BIG))
        best = np.argmin(score, axis=1)

        lookup = np.full((len(idx), width), -1)
        lookup[row, c_slot] = np.arange(len(c_owner))
        chosen = lookup[np.arange(len(idx)), best]
        won = chosen >= 0
        pick = np.arange(n)
        pick[idx[won]] = n + chosen[won]
        out = concat_plans([direct, plans]).take(pick)
        hits = np.concatenate([t_hit, c_hit])[pick]

        rob, sel = idx[won], chosen[won]
        self._kept[idx] = False
        self._kept[rob] = True
        self._kept_point[rob] = c_point[sel]
        self._kept_switch_ns[rob] = t_eff_ns + np.round(switch[sel] * 1e9).astype(np.int64)
        detour = np.zeros(n, bool)
        detour[rob] = True
        pos_robot[rob] = c_pos[sel]
        return AvoidResult(out, hits, detour, len(c_owner), pos_robot)

    def _candidates(self, t_eff_ns, idx, p0, goal, obs: Obstacles):
        """Candidate sub-destinations for robots ``idx``: arrays (C,) of owner, point (C, 2),
        switch fraction (nan: absolute switch time in ``abs``), absolute switch s, score slot.

        New candidates share ``candidate_budget`` among the robots (at least one each, at most
        ``candidates_per_tick``); each robot also keeps last tick's winner and, if its start
        violates an obstacle, gets an escape point (the nearest free point).
        """
        cfg = self.cfg
        if not len(idx):
            return (np.zeros(0, int), np.zeros((0, 2)), np.zeros(0), np.zeros(0),
                    np.zeros(0, int))
        n_new = int(np.clip(cfg.candidate_budget // len(idx), 1, cfg.candidates_per_tick))
        first_new = 2 + _ESCAPES
        order = np.argsort(self.rng.random((len(idx), len(self._grid))), axis=1)[:, :n_new]
        g = self._grid[order]                                             # (n, c, 3)
        d = goal[idx] - p0[idx]
        length = np.hypot(d[:, 0], d[:, 1])
        base = np.where(length > 1e-6, np.arctan2(d[:, 1], d[:, 0]), 0.0)
        reach = np.maximum(length, cfg.min_length_m)[:, None] * g[..., 1]
        ang = base[:, None] + g[..., 0]
        pts = p0[idx][:, None, :] + np.stack([np.cos(ang), np.sin(ang)], -1) * reach[..., None]
        owners = [np.repeat(idx, n_new)]
        points = [pts.reshape(-1, 2)]
        fracs = [g[..., 2].reshape(-1)]
        abss = [np.zeros(len(idx) * n_new)]
        slots = [np.tile(np.arange(first_new, first_new + n_new), len(idx))]
        kept = idx[self._kept[idx] & (self._kept_switch_ns[idx] > t_eff_ns)]
        if len(kept):
            owners.append(kept)
            points.append(self._kept_point[kept])
            fracs.append(np.full(len(kept), np.nan))
            abss.append((self._kept_switch_ns[kept] - t_eff_ns) / 1e9)
            slots.append(np.ones(len(kept), int))
        stuck = idx[clearance(p0[idx], idx, obs) < 0.0]
        if len(stuck):
            ways = escape_points(p0[stuck], stuck, obs, extra_m=0.05, dirs=_ESCAPES)
            ok = np.all(np.isfinite(ways), axis=2)                         # (V, E)
            sv, se = np.nonzero(ok)
            owners.append(stuck[sv])
            points.append(ways[sv, se])
            fracs.append(np.ones(len(sv)))
            abss.append(np.zeros(len(sv)))
            slots.append(2 + se)
        point = np.concatenate(points)
        k = obs.keep_in
        lim = obs.robot_radius_m + obs.keep_in_margin_m + 1e-3
        point[:, 0] = np.clip(point[:, 0], k[0] + lim, k[1] - lim)
        point[:, 1] = np.clip(point[:, 1], k[2] + lim, k[3] - lim)
        return (np.concatenate(owners), point, np.concatenate(fracs), np.concatenate(abss),
                np.concatenate(slots))
