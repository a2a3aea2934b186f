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
from core.patterns import ROBOT_RADIUS_M
from planner.config import AvoidConfig
from planner.trajectory import Plan, RuckigSolver, Segments, concat_plans, split_limits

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
        visible = np.asarray(visible, bool)
        others = ~np.eye(n, dtype=bool)
        return Obstacles(self.robot_radius_m, self.margin_m, self.growth_mps, self.predict_s,
                         self.circle_pos, self.circle_vel, self.circle_radius, mask, self.rects,
                         self.rect_margin, self.rect_mask, self.capsules, self.capsule_mask,
                         self.keep_in, self.keep_in_margin_m, self.team,
                         np.asarray(paths, float), np.full(n, self.robot_radius_m),
                         others if visible.all() else others & visible[None, :])

    @staticmethod
    def empty(n_robots: int, cfg: AvoidConfig, keep_in=(-1e6, 1e6, -1e6, 1e6)) -> Obstacles:
        """No obstacles but the ``keep_in`` box (default: unbounded)."""
        return Obstacles(ROBOT_RADIUS_M, cfg.margin_m, cfg.margin_growth_mps,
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
    gap = (np.minimum(np.minimum(x[:, 0] - k[0], k[1] - x[:, 0]),
                      np.minimum(y[:, 0] - k[2], k[3] - y[:, 0])) - (r + obs.keep_in_margin_m))
    if obs.circle_pos.shape[0]:
        c = obs.circle_pos + obs.circle_vel * min(t_s, obs.predict_s)
        d = np.sqrt((x - c[:, 0]) ** 2 + (y - c[:, 1]) ** 2)
        speed = np.hypot(obs.circle_vel[:, 0], obs.circle_vel[:, 1])
        need = (r + obs.margin_m + obs.circle_radius
                + obs.growth_mps * t_s * (speed >= _STATIC_MPS))
        mask = obs.circle_mask[owner] & (speed < circle_max_mps)
        np.minimum(gap, np.where(mask, d - need, np.inf).min(axis=1), out=gap)
    if obs.paths.shape[0]:
        q = obs.paths[:, 0]
        dq = np.sqrt((x - q[:, 0]) ** 2 + (y - q[:, 1]) ** 2)
        np.minimum(gap, np.where(obs.path_mask[owner],
                                 dq - (r + obs.margin_m + obs.path_radius), np.inf).min(axis=1),
                   out=gap)
    if obs.rects.shape[0]:
        sd = _box_distance(x, y, *obs.rects.T) - (r + obs.rect_margin)
        np.minimum(gap, np.where(obs.rect_mask[owner], sd, np.inf).min(axis=1), out=gap)
    if obs.capsules.shape[0]:
        near = _capsule_nearest(p, obs.capsules)
        dc = np.sqrt((x - near[..., 0]) ** 2 + (y - near[..., 1]) ** 2)
        np.minimum(gap, np.where(obs.capsule_mask[owner],
                                 dc - (r + obs.margin_m + obs.capsules[:, 4]), np.inf).min(axis=1),
                   out=gap)
    return gap


def _first_hits(gap: np.ndarray, none: int, grow=None):
    """Index (P,) of the first collision along the last axis of gaps (P, K) (``none`` if there is
    none), with the escape rule of ``_hits`` (only pairs violated at the first sample need it),
    and the rows violated at the first sample (None if there are none)."""
    viol = gap < 0.0
    start = viol[:, 0]
    rows = None
    if start.any():
        rows = np.flatnonzero(start)
        viol[rows] = _hits(gap[rows], None if grow is None else grow[rows])
    first = viol.argmax(axis=1)
    first[~viol[np.arange(len(first)), first]] = none
    return first, rows


def first_collision(pos, t_s, owner, obs: Obstacles, k_moving: int | None = None,
                    with_start: bool = False):
    """Time (M,) of each plan's first collision among sample times ``t_s`` (K,); inf if none.
    With ``with_start`` also whether each plan starts inside an obstacle (M,) (its first sample
    violates one: ``clearance`` < 0 there).

    ``pos`` (M, K, 2) are the plans' positions, ``owner`` (M,) the robot each plan is for.
    Moving circles are checked on the first ``k_moving`` samples only (their prediction horizon),
    boxes, capsules and walls on all. Circles, team paths and boxes are only checked for
    plan/obstacle pairs whose bounding boxes meet; the walls only for plans that come near them.
    """
    t_s = np.asarray(t_s, dtype=float)
    xy = np.asarray(pos, dtype=float).transpose(0, 2, 1)                  # (M, 2, K)
    m, _, k = xy.shape
    x, y = xy[:, 0], xy[:, 1]                                             # (M, K)
    r = obs.robot_radius_m
    first = np.full(m, k)
    inside = np.zeros(m, bool)
    km = k if k_moving is None else k_moving
    # moving obstacles as tracks: positions (Q, 2, Kq), clearance (Q,), its growth (Q, Kq) (not
    # the robot closing in, for the escape rule), bounding-box reach (Q,), mask (N, Q)
    tracks = []
    if obs.circle_pos.shape[0]:
        tc = t_s[:km]
        tk = np.minimum(tc, obs.predict_s)
        cxy = obs.circle_pos[:, :, None] + obs.circle_vel[:, :, None] * tk      # (O, 2, Kc)
        need = r + obs.margin_m + obs.circle_radius                            # (O,)
        cv = obs.circle_vel
        moving = np.hypot(cv[:, 0], cv[:, 1]) >= _STATIC_MPS
        grow = obs.growth_mps * tc * moving[:, None]                           # (O, Kc)
        tracks.append((cxy, need, grow, need + obs.growth_mps * tc[-1], obs.circle_mask))
    if obs.paths.shape[0]:
        # our robots along their own plans: known, so no growing margin
        need = r + obs.margin_m + obs.path_radius
        txy = obs.paths.transpose(0, 2, 1)
        if tracks and txy.shape[2] == km:
            cxy, c_need, grow, reach, mask = tracks[0]
            tracks[0] = (np.concatenate([cxy, txy]), np.concatenate([c_need, need]),
                         np.concatenate([grow, np.zeros((len(need), km))]),
                         np.concatenate([reach, need]),
                         np.concatenate([mask, obs.path_mask], axis=1))
        else:
            tracks.append((txy, need, np.zeros((len(need), txy.shape[2])), need,
                           obs.path_mask))
    for txy, need, grow, reach, mask in tracks:
        kq = txy.shape[2]
        seen = xy[:, :, :kq]
        lo, hi = seen.min(axis=2), seen.max(axis=2)                           # (M, 2)
        t_lo = txy.min(axis=2) - reach[:, None]                                # (Q, 2)
        t_hi = txy.max(axis=2) + reach[:, None]
        meet = (lo[:, None, :] <= t_hi) & (hi[:, None, :] >= t_lo)              # (M, Q, 2)
        pm, pq = np.nonzero(mask[owner] & meet[..., 0] & meet[..., 1])
        if not len(pm):
            continue
        d = seen[pm] - txy[pq]                                                  # (P, 2, Kq)
        d *= d
        g = grow[pq]
        gap = np.sqrt(d[:, 0] + d[:, 1]) - need[pq][:, None] - g
        hit, start = _first_hits(gap, k, g)
        np.minimum.at(first, pm, hit)
        if start is not None:
            inside[pm[start]] = True
    lo, hi = xy.min(axis=2), xy.max(axis=2)                                    # (M, 2)
    if obs.rects.shape[0]:
        grow = r + obs.rect_margin                                             # (R,)
        rc = obs.rects
        near = (obs.rect_mask[owner] & (lo[:, None, 0] <= rc[:, 1] + grow)
                & (hi[:, None, 0] >= rc[:, 0] - grow) & (lo[:, None, 1] <= rc[:, 3] + grow)
                & (hi[:, None, 1] >= rc[:, 2] - grow))
        pm, pr = np.nonzero(near)
        if len(pm):
            box = rc[pr]
            gap = (_box_distance(x[pm], y[pm], box[:, 0:1], box[:, 1:2], box[:, 2:3], box[:, 3:4])
                   - grow[pr][:, None])                                          # (P, K)
            hit, start = _first_hits(gap, k)
            np.minimum.at(first, pm, hit)
            if start is not None:
                inside[pm[start]] = True
    if obs.capsules.shape[0]:
        gap = (_capsule_distance(x, y, obs.capsules)
               - (r + obs.margin_m + obs.capsules[:, 4])[:, None, None])   # (S, M, K)
        mask = obs.capsule_mask[owner].T[:, :, None]
        hit = np.any(_hits(gap) & mask, axis=0)
        idx = hit.argmax(axis=1)
        np.minimum(first, np.where(hit[np.arange(m), idx], idx, k), out=first)
        inside |= np.any((gap[..., 0:1] < 0.0) & mask, axis=0)[:, 0]
    kb = obs.keep_in
    lim = r + obs.keep_in_margin_m
    near = ((lo[:, 0] - kb[0] < lim) | (kb[1] - hi[:, 0] < lim) | (lo[:, 1] - kb[2] < lim)
            | (kb[3] - hi[:, 1] < lim))
    if near.any():
        rows = np.flatnonzero(near)
        xr, yr = x[rows], y[rows]
        wall = np.minimum(np.minimum(xr - kb[0], kb[1] - xr), np.minimum(yr - kb[2], kb[3] - yr))
        hit, start = _first_hits(wall - lim, k)
        np.minimum.at(first, rows, hit)
        if start is not None:
            inside[rows[start]] = True
    t_hit = np.append(t_s, np.inf)[first]
    return (t_hit, inside) if with_start else t_hit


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
    has_caps = obs.capsules.shape[0] > 0
    cap_mask = obs.capsule_mask[owner]
    cap_need = r + obs.margin_m + obs.capsules[:, 4] + extra_m
    for _ in range(passes):
        inside = np.minimum(np.maximum(p, lo), hi)
        rect_depth = np.where(rect_mask, rect_need - _box_distance(
            p[:, :1], p[:, 1:], *obs.rects.T), -1.0)                            # (N, R)
        cx = p[:, :1] - centres[:, 0]
        cy = p[:, 1:] - centres[:, 1]
        circ_d = np.sqrt(cx * cx + cy * cy)                                      # (N, O)
        circ_depth = np.where(circle_mask, circle_need - circ_d, -1.0)
        leave = [(circ_depth, cx, cy, circ_d, None)]
        if has_caps:
            near = _capsule_nearest(p, obs.capsules)                             # (N, S, 2)
            qx, qy = p[:, None, 0] - near[..., 0], p[:, None, 1] - near[..., 1]
            cap_d = np.sqrt(qx * qx + qy * qy)
            leave.append((np.where(cap_mask, cap_need - cap_d, -1.0), qx, qy, cap_d, near))
        moved = bool((inside != p).any())
        p = inside
        if (rect_depth > 0).any():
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
        for depth, ox, oy, d, centre in leave:
            if not (depth > 0).any():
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


def solve_segments(solver: RuckigSolver, p0, v0, a0, goal, lim: Limits2D) -> Segments:
    """Time-optimal direct translations (M) from (p0, v0, a0) to rest at ``goal``, split limits."""
    ax = split_limits(goal - p0, v0, a0, lim.speed, lim.accel, lim.brake, lim.jerk)
    return solver.solve(p0, ax.v0, ax.a0, goal, ax.vmax, ax.amax, ax.amin, ax.jmax)


@dataclass(frozen=True)
class AvoidResult:
    """The chosen plan per robot, its first collision time (inf: free), whether it is a detour,
    the candidates tried, the chosen plans' positions (N, K, 2) at the avoider's sample
    times (NaN for robots not checked), and which robots kept last tick's plan (N,)."""

    plan: Plan
    t_hit_s: np.ndarray
    detour: np.ndarray
    candidates: int
    positions: np.ndarray
    held: np.ndarray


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
        self._detour = np.zeros(n_robots, bool)

    def forget(self, which) -> None:
        """Drop the kept winner and pending detour search of robots ``which``."""
        self._kept[which] = False
        self._need[which] = False
        self._detour[which] = False

    def plan(self, t_eff_ns: int, p0, v0, a0, goal, lim: Limits2D, obs: Obstacles,
             active, reuse=None, kept: Plan | None = None) -> AvoidResult:
        """Plans (N) from start states (N, 2) to goals (N, 2); ``active`` (N,) robots avoid.

        Robots in ``reuse`` (N,) keep ``kept`` (one row per such robot, last tick's plan
        already shifted to start now) in place of their direct plan: no solve, no candidates,
        detour flag and pending search unchanged. A kept plan is checked with the direct plans;
        if it collides, its robot gets a fresh direct plan and, if that collides too, its
        candidates (kept winner included) in the second round.

        One batch per tick: the direct plans of all robots and the candidates of the robots whose
        direct plan collided last tick are solved and checked together. A robot whose direct plan
        now collides within ``urgent_s`` without having had candidates gets them in a second
        round; one that collides later gets them from the next tick on. Robots with candidates
        whose start lies inside an obstacle (the first check tells) get their escape points in
        that second round too.
        """
        p0, v0, a0, goal = (np.asarray(x, dtype=float) for x in (p0, v0, a0, goal))
        n = self.n
        active = np.asarray(active, bool)
        held = np.zeros(n, bool) if reuse is None else np.asarray(reuse, bool).copy()
        r = np.flatnonzero(held)
        idx = np.flatnonzero(self._need & active & ~held)
        self._kept &= self._need & active
        cand = self._candidates(t_eff_ns, idx, p0, goal, obs)
        n_c = len(cand[0])
        fresh = np.flatnonzero(~held) if len(r) else np.arange(n)
        n_f = len(fresh)
        switch = None
        if n_c:
            rows = np.concatenate([fresh, cand[0]])
            first = solve_segments(self.solver, p0[rows], v0[rows], a0[rows],
                                   np.concatenate([goal[fresh], cand[1]]), lim.take(rows))
            plans, switch = self._two_legs(cand, first, n_f, goal, lim)
        elif n_f:
            plans = Plan.direct(solve_segments(self.solver, p0[fresh], v0[fresh], a0[fresh],
                                               goal[fresh], lim.take(fresh)))
        if not n_f and not n_c:
            plans = kept
        elif len(r):
            # back to the layout N direct rows (kept ones in place), then the candidates
            plans = _place(concat_plans([plans, kept]), n, fresh, n_c, r)
        checked = np.flatnonzero(active)
        n_checked = len(checked)
        every = plans if n_checked == n else plans.take(
            np.concatenate([checked, np.arange(n, n + n_c)]))
        owners = np.concatenate([checked, cand[0]])
        pos_all = every.positions(self.t_s)
        hit_all, inside = first_collision(pos_all, self.t_s, owners, obs, self.k_moving,
                                          with_start=True)
        xy_all = pos_all.transpose(0, 2, 1)               # (M, 2, K), contiguous: sampled so
        t_hit = np.full(n, np.inf)
        t_hit[checked] = hit_all[:n_checked]
        c_hit = hit_all[n_checked:]
        stuck = np.zeros(n, bool)
        stuck[checked] = inside[:n_checked]
        replan = np.zeros(0, int)
        if len(r):
            bad = r[np.isfinite(t_hit[r])]
            if len(bad):
                # a kept plan collides: its robot is planned afresh, direct plan and candidates
                direct = Plan.direct(solve_segments(self.solver, p0[bad], v0[bad], a0[bad],
                                                    goal[bad], lim.take(bad)))
                pos_b = direct.positions(self.t_s)
                hit_b, in_b = first_collision(pos_b, self.t_s, bad, obs, self.k_moving,
                                              with_start=True)
                pick = np.arange(n + n_c)
                pick[bad] = n + n_c + np.arange(len(bad))
                plans = concat_plans([plans, direct]).take(pick)
                xy_all[np.searchsorted(checked, bad)] = pos_b.transpose(0, 2, 1)
                t_hit[bad], stuck[bad] = hit_b, in_b
                held[bad] = False
                r = np.flatnonzero(held)
                replan = bad[np.isfinite(hit_b)]
        xy_robot = np.full((n, 2, len(self.t_s)), np.nan)
        xy_robot[checked] = xy_all[:n_checked]

        urgent = np.flatnonzero(active & (t_hit <= self.cfg.urgent_s) & ~self._need)
        if len(replan):
            urgent = np.union1d(urgent, replan)
        more = []
        if len(idx) and stuck[idx].any():
            more.append(self._escapes(idx[stuck[idx]], p0, obs))
        if len(urgent):
            more.append(self._candidates(t_eff_ns, urgent, p0, goal, obs))
            if stuck[urgent].any():
                more.append(self._escapes(urgent[stuck[urgent]], p0, obs))
        if more:
            more = _join(more)
            leg1 = solve_segments(self.solver, p0[more[0]], v0[more[0]], a0[more[0]], more[1],
                                  lim.take(more[0]))
            plans2, switch2 = self._two_legs(more, leg1, 0, goal, lim)
            pos2 = plans2.positions(self.t_s)
            hit2 = first_collision(pos2, self.t_s, more[0], obs, self.k_moving)
            xy_all = np.concatenate([xy_all, pos2.transpose(0, 2, 1)])
            cand = _join([cand, more])
            plans = concat_plans([plans, plans2])
            switch = switch2 if switch is None else np.concatenate([switch, switch2])
            c_hit = np.concatenate([c_hit, hit2])
            idx = np.union1d(idx, urgent)
        need = active & np.isfinite(t_hit)
        need[r] = self._need[r]
        self._need = need
        if switch is None:
            res = AvoidResult(plans, t_hit, np.zeros(n, bool), 0, xy_robot.transpose(0, 2, 1),
                              held)
        else:
            res = self._choose(t_eff_ns, idx, plans, t_hit, cand, switch, c_hit, xy_robot,
                               xy_all[n_checked:], held)
        res.detour[r] = self._detour[r]
        self._detour = res.detour.copy()
        return res

    def _two_legs(self, cand, first: Segments, n_direct: int, goal, lim: Limits2D):
        """Plans from a solved batch ``first``: its first ``n_direct`` rows as direct plans, the
        rest as the first legs of candidates ``cand``, completed by a second leg from the state
        at the switch to the goal; and the switch times (C,)."""
        c_owner, _, c_frac, c_abs, _ = cand
        leg1 = first.take(slice(n_direct, None))
        switch = np.where(np.isnan(c_frac), np.minimum(c_abs, leg1.duration),
                          c_frac * leg1.duration)
        ps, vs, as_ = leg1.state_at(switch)
        leg2 = solve_segments(self.solver, ps, vs, as_, goal[c_owner], lim.take(c_owner))
        peak = first.peak_speed()
        peak[n_direct:] = np.maximum(peak[n_direct:], leg2.peak_speed())
        return Plan.two_leg(first, n_direct, switch, leg2, peak), switch

    def _choose(self, t_eff_ns, idx, plans: Plan, t_hit, cand, switch, c_hit, xy_robot,
                c_xy, held) -> AvoidResult:
        """Per robot in ``idx`` the fastest free plan among its direct plan (``plans`` row i) and
        candidates (rows N + c), or the one colliding latest; keeps the winning
        sub-destinations for the next tick. ``xy_robot`` (N, 2, K) and ``c_xy`` (C, 2, K) are
        the sampled positions of the direct plans and the candidates."""
        n = self.n
        c_owner, c_point, _, _, c_slot = cand
        width = 2 + _ESCAPES + self.cfg.candidates_per_tick
        row = np.searchsorted(idx, c_owner)
        dur = np.full((len(idx), width), np.inf)
        hit = np.full((len(idx), width), -np.inf)
        dur[:, 0] = plans.duration[idx]
        hit[:, 0] = t_hit[idx]
        dur[row, c_slot] = plans.duration[n:] - np.where(c_slot == 1, self.cfg.hysteresis_s, 0.0)
        hit[row, c_slot] = c_hit
        free = hit == np.inf
        late = np.where(np.isfinite(hit), hit, -_BIG)
        score = np.where(free, dur, _BIG - late + 1e-3 * np.minimum(dur, _BIG))
        best = np.argmin(score, axis=1)

        lookup = np.full((len(idx), width), -1)
        lookup[row, c_slot] = np.arange(len(c_owner))
        chosen = lookup[np.arange(len(idx)), best]
        won = chosen >= 0
        pick = np.arange(n)
        pick[idx[won]] = n + chosen[won]
        out = plans.take(pick)
        hits = np.concatenate([t_hit, c_hit])[pick]

        rob, sel = idx[won], chosen[won]
        self._kept[idx] = False
        self._kept[rob] = True
        self._kept_point[rob] = c_point[sel]
        self._kept_switch_ns[rob] = t_eff_ns + np.rint(switch[sel] * 1e9).astype(np.int64)
        detour = np.zeros(n, bool)
        detour[rob] = True
        xy_robot[rob] = c_xy[sel]
        return AvoidResult(out, hits, detour, len(c_owner), xy_robot.transpose(0, 2, 1), held)

    def _candidates(self, t_eff_ns, idx, p0, goal, obs: Obstacles):
        """Candidate sub-destinations for robots ``idx``: arrays (C,) of owner, point (C, 2),
        switch fraction (nan: absolute switch time in ``abs``), absolute switch s, score slot.

        New candidates share ``candidate_budget`` among the robots (at least one each, at most
        ``candidates_per_tick``); each robot also keeps last tick's winner.
        """
        cfg = self.cfg
        if not len(idx):
            return (np.zeros(0, int), np.zeros((0, 2)), np.zeros(0), np.zeros(0),
                    np.zeros(0, int))
        n_new = min(max(cfg.candidate_budget // len(idx), 1), cfg.candidates_per_tick)
        first_new = 2 + _ESCAPES
        order = np.argsort(self.rng.random((len(idx), len(self._grid))), axis=1)[:, :n_new]
        g = self._grid[order]                                             # (n, c, 3)
        start = p0[idx]
        d = goal[idx] - start
        length = np.hypot(d[:, 0], d[:, 1])
        base = np.where(length > 1e-6, np.arctan2(d[:, 1], d[:, 0]), 0.0)
        reach = np.maximum(length, cfg.min_length_m)[:, None] * g[..., 1]
        ang = base[:, None] + g[..., 0]
        pts = np.empty((len(idx), n_new, 2))
        pts[..., 0] = start[:, 0:1] + np.cos(ang) * reach
        pts[..., 1] = start[:, 1:2] + np.sin(ang) * reach
        count = len(idx) * n_new
        owners = [np.repeat(idx, n_new)]
        points = [pts.reshape(-1, 2)]
        fracs = [g[..., 2].reshape(-1)]
        abss = [np.zeros(count)]
        slots = [np.arange(count) % n_new + first_new]
        kept = idx[self._kept[idx] & (self._kept_switch_ns[idx] > t_eff_ns)]
        if len(kept):
            owners.append(kept)
            points.append(self._kept_point[kept])
            fracs.append(np.full(len(kept), np.nan))
            abss.append((self._kept_switch_ns[kept] - t_eff_ns) / 1e9)
            slots.append(np.ones(len(kept), int))
        point = _keep_in(np.concatenate(points), obs)
        return (np.concatenate(owners), point, np.concatenate(fracs), np.concatenate(abss),
                np.concatenate(slots))

    def _escapes(self, stuck, p0, obs: Obstacles):
        """Escape candidates (``_candidates``' layout) for robots ``stuck`` whose start violates
        an obstacle: the nearest free point on each of ``_ESCAPES`` rays, reached at rest."""
        ways = escape_points(p0[stuck], stuck, obs, extra_m=0.05, dirs=_ESCAPES)
        sv, se = np.nonzero(np.all(np.isfinite(ways), axis=2))               # (V, E)
        return (stuck[sv], _keep_in(ways[sv, se], obs), np.ones(len(sv)), np.zeros(len(sv)),
                2 + se)


def _keep_in(points, obs: Obstacles) -> np.ndarray:
    """Sub-destinations (C, 2) moved inside the keep-in box, where a robot may rest."""
    k = obs.keep_in
    lim = obs.robot_radius_m + obs.keep_in_margin_m + 1e-3
    return np.minimum(np.maximum(points, (k[0] + lim, k[2] + lim)), (k[1] - lim, k[3] - lim),
                      out=points)


def _place(plans: Plan, n: int, fresh, n_c: int, kept) -> Plan:
    """``plans`` laid out as solved (direct rows of robots ``fresh``, ``n_c`` candidates, then
    the kept plans of robots ``kept``) reordered to N direct rows followed by the candidates."""
    order = np.empty(n + n_c, int)
    order[fresh] = np.arange(len(fresh))
    order[kept] = len(fresh) + n_c + np.arange(len(kept))
    order[n:] = len(fresh) + np.arange(n_c)
    return plans.take(order)


def _join(parts):
    """Candidate tuples (``Avoider._candidates``' layout) concatenated field by field."""
    return tuple(np.concatenate(f) for f in zip(*parts, strict=True))
