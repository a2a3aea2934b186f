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

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from core.clock import NS_PER_S
from core.geometry import FieldGeometry
from planner.config import AvoidConfig
from planner.jit import kernels
from planner.limits import SHARE_MAX, SHARE_MIN, Limits2D
from planner.obstacles import (
    DEEPER_TOL_M,
    Boxes,
    Capsules,
    Circles,
    FieldKeepIn,
    KeepIn,
    ObstacleKind,
    Obstacles,
    Paths,
)
from planner.segments import Plan, Segments, concat_plans
from planner.solver import RuckigSolver

_INF = np.array([np.inf])
_NOW = np.zeros(1)
_ESCAPES = 8  # escape directions tried when a robot starts inside an obstacle


def no_obstacles(robot_radius_m, cfg: AvoidConfig,
                 keep_in=(-1e6, 1e6, -1e6, 1e6)) -> Obstacles:
    """Nothing to avoid but the ``keep_in`` box (default: unbounded), for robots of radii
    ``robot_radius_m`` (N,)."""
    r = np.asarray(robot_radius_m, dtype=float)
    return Obstacles(r, (KeepIn(np.asarray(keep_in, float), cfg.boundary_margin_m,
                                np.ones((len(r), 1), bool)),))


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


def _hits(gap: np.ndarray, grow=None) -> np.ndarray:
    """Collisions from clearance gaps (…, K) along the last axis (time), with the escape rule:
    an obstacle violated from the start counts only where the robot gets closer to it or after
    it was once clear. ``grow`` (K,) is the part of the required clearance that grows with time
    (prediction uncertainty): it is not the robot getting closer."""
    viol = gap < 0.0
    ever_clear = np.logical_or.accumulate(~viol, axis=-1)
    dist = gap if grow is None else gap + grow
    deeper = np.zeros_like(viol)
    deeper[..., 1:] = dist[..., 1:] < dist[..., :-1] - DEEPER_TOL_M
    return viol & (ever_clear | deeper)


def _pairs(kind: ObstacleKind, olo, ohi, lo, hi, owner_mask, reach):
    """(plan, obstacle) pairs (P,), (P,) whose bounding boxes meet: plans spanning ``lo``..``hi``
    (M, 2), widened by their robots' radii ``reach`` (M,), and obstacles' ``bounds`` ``olo``..
    ``ohi``; for the keep-in box, the plans that come within reach of a wall."""
    rr = reach[:, None, None]
    if kind.keeps_in:
        near = ((lo[:, None, :] < olo + rr) | (hi[:, None, :] > ohi - rr)).any(axis=2)
        return (owner_mask & near).nonzero()
    meet = (lo[:, None, :] <= ohi + rr) & (hi[:, None, :] >= olo - rr)
    return (owner_mask & meet[..., 0] & meet[..., 1]).nonzero()


def clearance(points, owner, obs: Obstacles, t_s: float = 0.0,
              resting_only: bool = False) -> np.ndarray:
    """Smallest gap (N,) between robots ``owner`` at ``points`` (N, 2) and what they must avoid
    at time ``t_s`` (negative: violated); with ``resting_only`` only what stands still, where it
    rests (the obstacles a goal is moved off)."""
    p = np.asarray(points, dtype=float)
    owner = np.asarray(owner)
    r = obs.robot_radius_m[owner]
    gap = np.full(len(p), np.inf)
    t = np.array([t_s], dtype=float)
    for kind in obs.kinds:
        if not kind.count:
            continue
        mask = kind.mask[owner]
        if resting_only:
            mask = mask & kind.resting()[None, :]
        pm, pq = np.nonzero(mask)
        if not len(pm):
            continue
        xs, ys = p[pm, 0:1], p[pm, 1:2]
        d = (kind.rest_distance(xs, ys, pq, grad=False) if resting_only
             else kind.distance(xs, ys, pq, t))
        g = d[:, 0] - r[pm] - kind.need(pq, t)[:, 0]
        np.minimum.at(gap, pm, g)
    return gap


def _first_hits(gap: np.ndarray, none: int, grow=None):
    """Index (P,) of the first collision along the last axis of gaps (P, K) (``none`` if there is
    none), with the escape rule of ``_hits`` (only pairs violated at the first sample need it),
    and the rows violated at the first sample (None if there are none)."""
    viol = gap < 0.0
    start = viol[:, 0]
    rows = None
    if start.any():
        rows = start.nonzero()[0]
        viol[rows] = _hits(gap[rows], None if grow is None else grow[rows])
    first = viol.argmax(axis=1)
    first[~viol[np.arange(len(first)), first]] = none
    return first, rows


def first_collision(pos, t_s, owner, obs: Obstacles, k_moving: int | None = None,
                    with_start: bool = False, with_static: bool = False):
    """Time (M,) of each plan's first collision among sample times ``t_s`` (K,); inf if none.
    With ``with_start`` also whether each plan starts inside an obstacle (M,) (its first sample
    violates one: ``clearance`` < 0 there); with ``with_static`` also (last) the time of the
    first collision with what does not move (M,): boxes, capsules, keep-in boxes.

    ``pos`` (M, K, 2) are the plans' positions, ``owner`` (M,) the robot each plan is for.
    Moving kinds (circles, team paths: ``ObstacleKind.track``) are checked on the first
    ``k_moving`` samples only (their prediction horizon), the others on all. Distances are
    computed only for plan/obstacle pairs whose bounding boxes meet (the walls only for plans
    that come near them).
    """
    t_s = np.asarray(t_s, dtype=float)
    xy = np.asarray(pos, dtype=float).transpose(0, 2, 1)                  # (M, 2, K)
    m, _, k = xy.shape
    owner = np.asarray(owner, dtype=np.int64)
    km = k if k_moving is None else k_moving
    args = _hit_args(obs, t_s[:km]) if len(t_s) == k else None
    if args is not None:
        inside = np.zeros(m, bool)
        t_hit, t_static = kernels().plan_hits(xy, owner, np.asarray(obs.robot_radius_m, float),
                                              t_s, km, *args, inside, DEEPER_TOL_M)
        return _collisions(t_hit, inside, t_static, with_start, with_static)
    r = np.asarray(obs.robot_radius_m, dtype=float)[owner]
    first = np.empty(m, np.int64)
    first.fill(k)
    inside = np.zeros(m, bool)
    if m:
        # every moving point (circles, teammates' paths), kind by kind, in compiled passes
        r_max = float(np.maximum.reduce(obs.robot_radius_m))
        t_moving = t_s[:km]
        for kind in obs.movers:
            if kind.check_track(xy, owner, r, r_max, t_moving, first, inside):
                continue
            centres, need, grow = kind.track(t_moving)
            kernels().track_hits(xy, owner, r, np.asarray(centres, float),
                                 np.asarray(need, float),
                                 np.asarray(need if grow is None else grow, float),
                                 grow is not None, np.asarray(kind.mask, bool), r_max, first,
                                 inside, DEEPER_TOL_M)
    moving_first = first
    if with_static:
        first = np.full(m, k)
    span = None
    for kind in obs.statics:
        if kind.check(xy, owner, r, first, inside):
            continue
        if span is None:
            span = np.minimum.reduce(xy, axis=2), np.maximum.reduce(xy, axis=2)
        pm, pq = _pairs(kind, *kind.bounds(_NOW), *span, kind.mask[owner], r)
        if not len(pm):
            continue
        g = kind.grow(pq, t_s)
        gap = kind.distance(xy[pm, 0], xy[pm, 1], pq, t_s) - r[pm][:, None] - kind.need(pq, t_s)
        hit, start = _first_hits(gap, k, g)
        np.minimum.at(first, pm, hit)
        if start is not None:
            inside[pm[start]] = True
    times = np.concatenate((t_s, _INF))
    return _collisions(times[np.minimum(first, moving_first)], inside, times[first], with_start,
                       with_static)


def _sampled_hits(coef, t_s, owner, obs: Obstacles, k_moving: int):
    """Positions (M, K, 2) of the plans ``coef`` (5, M, 2, S) at the sample times ``t_s``
    (K,), and their ``first_collision`` (``with_start``, ``with_static``): sampled and checked
    in one compiled call (``planner.kernels.sample_hits``) when the kinds are those of
    ``_hit_args``."""
    args = _hit_args(obs, t_s[:k_moving])
    if args is None:
        pos = kernels().sample(coef, t_s, False)[0]
        return (pos, *first_collision(pos, t_s, owner, obs, k_moving, with_start=True,
                                      with_static=True))
    pos, hits, inside = kernels().sample_hits(coef, t_s, owner,
                                              np.asarray(obs.robot_radius_m, float), k_moving,
                                              *args, DEEPER_TOL_M)
    return pos, hits[0], inside, hits[1]


def _collisions(t_hit, inside, t_static, with_start: bool, with_static: bool):
    """``first_collision``'s result: ``t_hit``, then ``inside`` and ``t_static`` if asked."""
    out = (t_hit, *((inside,) if with_start else ()), *((t_static,) if with_static else ()))
    return out if len(out) > 1 else t_hit


def _hit_args(obs: Obstacles, t_moving):
    """``_hit_kinds`` of ``obs``, kept in it for the next check of the tick at the same
    moving sample times (the avoider's second round)."""
    key = (len(t_moving), float(t_moving[-1]) if len(t_moving) else 0.0)
    kept = obs.__dict__.get("_hit_args")
    if kept is not None and kept[0] == key:
        return kept[1]
    args = _hit_kinds(obs, t_moving)
    obs.__dict__["_hit_args"] = (key, args)
    return args


def _hit_kinds(obs: Obstacles, t_moving):
    """The kinds' arguments of ``planner.kernels.plan_hits`` (circles, paths, boxes, walls;
    empty for a kind absent), or None when the set has another kind, two of one class, or
    paths whose samples do not begin with the moving sample times ``t_moving`` (then
    ``first_collision`` checks kind by kind, as ``Paths.check_track`` decides)."""
    c = p = b = w = None
    kq = len(t_moving)
    for kind in obs.movers:
        cls = type(kind)
        if cls is Circles and c is None:
            c = kind
        elif (cls is Paths and p is None and kq <= kind.pos.shape[1]
              and (not kq or kind.t_s[kq - 1] == t_moving[-1])):
            p = kind
        else:
            return None
    for kind in obs.statics:
        cls = type(kind)
        if cls is Boxes and b is None:
            b = kind
        elif cls is KeepIn and w is None:
            w = kind
        else:
            return None
    none = _none_mask(len(obs.robot_radius_m))
    return (*((True, c.pos, c.vel, c.radius, c.fast, c.margin_m, c.growth_mps, c.predict_s,
               c.mask) if c is not None else
              (False, _NONE_F2, _NONE_F2, _NONE_F1, _NONE_B1, 0.0, 0.0, 0.0, none)),
            *((True, p.pos, p.radius, p.margin_m, p.mask) if p is not None else
              (False, _NONE_F3, _NONE_F1, 0.0, none)),
            *((True, b.rects, b.margin, b.mask) if b is not None else
              (False, _NONE_RECTS, _NONE_F1, none)),
            *((True, w.box, w.margin_m, w.mask) if w is not None else
              (False, _NO_BOX, 0.0, none)))


def push_out(points, owner, obs: Obstacles, extra_m: float, passes: int = 4) -> np.ndarray:
    """Move points (N, 2) of robots ``owner`` out of what stands still and they lie in, by
    ``extra_m`` more than the clearance: into the keep-in boxes (walls, field), off boxes
    through the nearest side, along the gradient off circles slower than 0.3 m/s (a moving one
    will not stay there), capsules and where teammates come to rest. Each pass leaves, kind by
    kind, the deepest violated obstacle; ``passes`` handles overlapping ones. The passes run
    in one compiled call (``planner.kernels.push_out``) when the avoided kinds are circles,
    boxes and teammates' paths (at most one of each), else kind by kind in numpy."""
    p = np.array(points, dtype=float)
    owner = np.asarray(owner, np.int64)
    r = obs.robot_radius_m[owner]
    args = _push_kinds(obs)
    if args is None:
        still = _push_passes(p, owner, r, obs, extra_m, passes, *obs.stand_limits(owner, extra_m))
    else:
        still = kernels().push_out(p, owner, np.asarray(r, float), extra_m, passes, *args)
    if still:
        stuck = np.flatnonzero(_rest_clearance(p, owner, obs, args) < 0.5 * extra_m)
        if len(stuck):
            p[stuck] = _ring_search(p[stuck], owner[stuck], obs, extra_m, args)
    return p


def _rest_clearance(points, owner, obs: Obstacles, args) -> np.ndarray:
    """``clearance(points, owner, obs, resting_only=True)``, in one compiled call
    (``planner.kernels.rest_gaps``) when ``args``, ``_push_kinds(obs)``, are not None."""
    if args is None:
        return clearance(points, owner, obs, resting_only=True)
    order = 5                                   # the push-out's kind order: not a gap's
    return kernels().rest_gaps(np.asarray(points, float), np.asarray(owner, np.int64),
                               np.asarray(obs.robot_radius_m, float)[owner],
                               *args[:order], *args[order + 1:])


_NONE_F1, _NONE_F2, _NONE_F3 = np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2, 2))
_NONE_RECTS, _NONE_B1 = np.zeros((0, 4)), np.zeros(0, bool)
_NO_BOX = np.zeros(4)


@lru_cache(maxsize=8)
def _none_mask(n: int) -> np.ndarray:
    """(n, 0): no robot avoids an absent kind; read-only, shared."""
    out = np.zeros((n, 0), bool)
    out.flags.writeable = False
    return out


@lru_cache(maxsize=32)
def _kind_order(codes: tuple[int, ...]) -> np.ndarray:
    """The avoided kinds' push-out codes in their order, as the kernel takes them; read-only,
    shared."""
    out = np.array(codes, np.int64)
    out.flags.writeable = False
    return out


def _push_kinds(obs: Obstacles):
    """The kinds' arguments of ``planner.kernels.push_out`` (walls, field keep-ins, kind order,
    circles, boxes, paths; empty for a kind absent), or None when another kind (capsules), a
    second kind of one class or paths of fewer than two samples are in the set."""
    keep: dict[int, ObstacleKind] = {}
    for kind in obs.keepers:
        code = kind.push_code
        if code is None or code in keep:
            return None
        keep[code] = kind
    kinds: dict[int, ObstacleKind] = {}
    for kind in obs.avoided:
        code = kind.push_code
        if code is None or code in kinds or (code == 2 and kind.pos.shape[1] < 2):
            return None
        kinds[code] = kind
    none = _none_mask(len(obs.robot_radius_m))
    w, fk = keep.get(0), keep.get(1)
    c, b, t = kinds.get(0), kinds.get(1), kinds.get(2)
    # the kinds' arrays have their dtypes from when they were built (``ObstacleKind._arrays``)
    return (*((w.box.reshape(1, 4), w.margin_m, w.mask)
              if w is not None else (_NONE_RECTS, 0.0, none)),
            *((fk.boxes, fk.mask) if fk is not None else (_NONE_RECTS, none)),
            _kind_order(tuple(kinds)),
            *((c.pos, c.radius, c.fast, c.margin_m, c.mask)
              if c is not None else (_NONE_F2, _NONE_F1, _NONE_B1, 0.0, none)),
            *((b.rects, b.margin, b.mask)
              if b is not None else (_NONE_RECTS, _NONE_F1, none)),
            *((t.pos, t.radius, t.margin_m, t.mask)
              if t is not None else (_NONE_F3, _NONE_F1, 0.0, none)))


def _push_passes(p, owner, r, obs: Obstacles, extra_m: float, passes: int, lo, hi) -> bool:
    """``push_out``'s passes in numpy, in place on ``p``, kind by kind (any kind); True when
    the last pass still moved something (the compiled form's reference, tested against it)."""
    zero = np.zeros(1)
    for _ in range(passes):
        inside = np.minimum(np.maximum(p, lo), hi)
        moved = bool((inside != p).any())
        p[:] = inside
        for kind in obs.avoided:
            depth = kind.rest_depth(p, owner, r, extra_m)
            if depth is None:
                continue
            j = np.argmax(depth, axis=1)
            rows = (depth[np.arange(len(p)), j] > 0).nonzero()[0]
            q = j[rows]
            p[rows] = kind.exit(p[rows], q, r[rows] + kind.need(q, zero)[:, 0] + extra_m,
                                lo[rows], hi[rows])
            moved = True
        if not moved:
            return False
    return True


def _ring_search(points, owner, obs: Obstacles, extra_m: float, args=None, rings: int = 10,
                 dirs: int = 16) -> np.ndarray:
    """For points the analytic push-out left inside (squeezed between obstacles or against a
    wall): the nearest free point on rings of growing radius around each, else the point
    (``args``: ``_push_kinds(obs)``, or None)."""
    ang = np.linspace(0.0, 2 * np.pi, dirs, endpoint=False)
    rad = 0.05 * 1.5 ** np.arange(rings)
    ring = (rad[:, None, None] * np.stack([np.cos(ang), np.sin(ang)], -1)[None]).reshape(-1, 2)
    cand = points[:, None, :] + ring[None]                                       # (V, C, 2)
    gap = _rest_clearance(cand.reshape(-1, 2), np.repeat(owner, len(ring)), obs,
                          args).reshape(len(points), -1)
    ok = gap >= extra_m
    first = np.argmax(ok, axis=1)
    found = ok[np.arange(len(points)), first]
    return np.where(found[:, None], cand[np.arange(len(points)), first], points)


def escape_points(points, owner, obs: Obstacles, extra_m: float, dirs: int = 8,
                  reach_m: float = 2.5) -> np.ndarray:
    """For each point (V, 2), the nearest point clear of every obstacle (circles at their current
    place) along each of ``dirs`` directions, up to ``reach_m`` (NaN where none): ways out when
    a robot starts inside something. Distances grow geometrically from 5 cm (×1.25).

    One compiled call marches each ray outward and stops at its first free point
    (``planner.kernels.escape_rays``); obstacles of a kind it does not know send the search
    to the numpy form (``_escape_points_numpy``, every point against every obstacle), which
    gives the same points."""
    unit, dist = _rays(dirs, reach_m)
    shapes = _ray_shapes(obs)
    if shapes is None:
        return _escape_points_numpy(points, owner, obs, extra_m, unit, dist)
    f = np.asarray
    return kernels().escape_rays(f(points, float), f(owner, np.int64),
                                 f(obs.robot_radius_m, float), unit, dist, float(extra_m),
                                 *shapes)


def _rays(dirs: int, reach_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The escape search's directions (D, 2) and distances (S,) along them."""
    ang = np.linspace(0.0, 2 * np.pi, dirs, endpoint=False)
    unit = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    dist = 0.05 * 1.25 ** np.arange(int(np.log(reach_m / 0.05) / np.log(1.25)) + 1)
    return unit, dist


def _escape_points_numpy(points, owner, obs: Obstacles, extra_m: float, unit, dist):
    """``escape_points`` by ``clearance`` of all rays' points at once."""
    cand = points[:, None, None, :] + dist[None, None, :, None] * unit[None, :, None, :]
    v, d, s = cand.shape[:3]
    gap = clearance(cand.reshape(-1, 2), np.repeat(owner, d * s), obs).reshape(v, d, s)
    ok = gap >= extra_m
    first = np.argmax(ok, axis=2)
    found = np.take_along_axis(ok, first[..., None], axis=2)[..., 0]
    best = np.take_along_axis(cand, first[..., None, None].repeat(2, -1), axis=2)[..., 0, :]
    return np.where(found[..., None], best, np.nan)


_POINT, _SEGMENT, _OUT_BOX, _IN_BOX = range(4)  # obstacle shapes of ``kernels.escape_rays``


def _ray_shapes(obs: Obstacles):
    """Every obstacle of ``obs`` where it is now, as ``kernels.escape_rays`` takes them: shape
    codes (Q,), geometry (Q, 4), clearance beyond the robot radius (Q,) and who avoids which
    (N, Q); None if a kind is not one of the shapes (a moving kind is a moving point: its
    centre and need at t = 0 from its ``track``)."""
    shape, geom, need, mask = [], [], [], []
    for kind in obs.kinds:
        q_n = kind.count
        if not q_n:
            continue
        if kind.moving:
            c, nd, _ = kind.track(_NOW)
            code, g, nq = _POINT, np.concatenate([c[:, :, 0], c[:, :, 0]], axis=1), nd[:, 0]
        elif isinstance(kind, Boxes):
            code, g, nq = _OUT_BOX, kind.rects, kind.margin
        elif isinstance(kind, Capsules):
            code, g, nq = _SEGMENT, kind.caps[:, :4], kind.margin_m + kind.caps[:, 4]
        elif isinstance(kind, KeepIn):
            code, g, nq = _IN_BOX, np.reshape(kind.box, (1, 4)), np.full(1, kind.margin_m)
        elif isinstance(kind, FieldKeepIn):
            code, g, nq = _IN_BOX, kind.boxes, np.zeros(q_n)
        else:
            return None
        shape.append(np.full(q_n, code, np.int64))
        geom.append(g)
        need.append(nq)
        mask.append(kind.mask)
    if not shape:
        return (np.zeros(0, np.int64), np.zeros((0, 4)), np.zeros(0),
                np.zeros((len(obs.robot_radius_m), 0), bool))
    return (np.concatenate(shape), np.concatenate(geom, dtype=float),
            np.concatenate(need, dtype=float), np.concatenate(mask, axis=1, dtype=bool))


@dataclass(frozen=True)
class Candidates:
    """Sub-destination candidates (C,): the robot each is for, the sub-destination (C, 2), when
    to switch back to the goal (a fraction of leg 1's duration, or NaN and an absolute time
    from now in ``switch_s``), and the score slot (0 direct, 1 kept winner, 2.. escapes, then
    new draws) it competes in."""

    owner: np.ndarray
    point: np.ndarray
    switch_frac: np.ndarray
    switch_s: np.ndarray
    slot: np.ndarray

    def __len__(self) -> int:
        return len(self.owner)

    @staticmethod
    def none() -> Candidates:
        """No candidates (one shared read-only instance)."""
        return _NO_CANDIDATES

    @staticmethod
    def join(parts: list[Candidates]) -> Candidates:
        """All candidates of ``parts`` in order (the one part itself when only one has any)."""
        some = [c for c in parts if len(c)]
        if len(some) <= 1:
            return some[0] if some else _NO_CANDIDATES
        return Candidates(*(np.concatenate([getattr(c, f) for c in some]) for f in
                            ("owner", "point", "switch_frac", "switch_s", "slot")))


def _frozen(*arrays) -> list[np.ndarray]:
    for a in arrays:
        a.flags.writeable = False
    return list(arrays)


_NO_CANDIDATES = Candidates(*_frozen(np.zeros(0, int), np.zeros((0, 2)), np.zeros(0),
                                     np.zeros(0), np.zeros(0, int)))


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
        # ``_candidates``' buffers (its compiled draw step writes their first rows): length
        # factors, switch fractions (N, candidates_per_tick), starts (N, 2), way lengths (N,),
        # robots keeping a winner (N,)
        per = cfg.candidates_per_tick
        self._draw_buffers = (np.zeros((n_robots, per)), np.zeros((n_robots, per)),
                              np.zeros((n_robots, 2)),
                              np.zeros(n_robots), np.zeros(n_robots, np.int64))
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
             active, reuse=None, kept: Plan | None = None,
             kept_shift_s: float = 0.0) -> AvoidResult:
        """Plans (N) from start states (N, 2) to goals (N, 2); ``active`` (N,) robots avoid.

        Robots in ``reuse`` (N,) keep their row of ``kept`` (N: last tick's plans, shifted
        ``kept_shift_s`` into them to start now) in place of their direct plan: no solve, no
        candidates, detour flag and pending search unchanged. A kept plan is checked with the
        direct plans; if it collides, its robot gets a fresh direct plan and its candidates
        (kept winner included) together in the second round.

        One batch per tick: the direct plans of all robots and the candidates of the robots whose
        direct plan collided last tick are solved and checked together. A robot whose direct plan
        now collides within ``urgent_s`` without having had candidates gets them in a second
        round; one that collides later gets them from the next tick on. Robots with candidates
        whose start lies inside an obstacle (the first check tells) get their escape points in
        that second round too.
        """
        f = np.asarray
        p0, v0, a0, goal = f(p0, float), f(v0, float), f(a0, float), f(goal, float)
        n = self.n
        active = np.asarray(active, bool)
        held = np.zeros(n, bool) if reuse is None else np.asarray(reuse, bool).copy()
        k = kernels()
        sets, n_r, n_f, n_i = k.avoid_rows(self._need, active, held, self._kept)
        r, fresh, idx = sets[:n_r], sets[n_r:n], sets[n:n + n_i]
        cand = self._candidates(t_eff_ns, idx, p0, goal, obs)
        n_c = len(cand)
        switch = None
        if n_c:
            first = self._solve(p0, v0, a0, fresh, goal, cand, lim)
            plans, switch = self._two_legs(cand, first, n_f, goal, lim)
        elif n_f:
            plans = Plan.direct(self._solve(p0, v0, a0, fresh, goal, _NO_CANDIDATES, lim))
        if not n_f and not n_c:
            plans = kept.shifted(kept_shift_s)
        elif len(r):
            # the layout N direct rows (kept ones in place), then the candidates
            plans = (kept.replaced_split(fresh, plans, n_f, kept_shift_s)
                     if n_c else kept.replaced(fresh, plans, shift_s=kept_shift_s))
        checked = active.nonzero()[0]
        n_checked = len(checked)
        every = plans if n_checked == n else plans.take(
            np.concatenate([checked, np.arange(n, n + n_c)]))
        owners = np.concatenate([checked, cand.owner]) if n_c else checked
        pos_all, hit_all, inside, static_all = _sampled_hits(every.seg.coef, self.t_s, owners,
                                                             obs, self.k_moving)
        xy_all = pos_all.transpose(0, 2, 1)               # (M, 2, K), contiguous: sampled so
        everyone = n_checked == n
        if everyone:                                      # the robots' rows come first
            t_hit, stuck = hit_all[:n], inside[:n]
        else:
            t_hit = np.full(n, np.inf)
            t_hit[checked] = hit_all[:n_checked]
            stuck = np.zeros(n, bool)
            stuck[checked] = inside[:n_checked]
        c_hit = hit_all[n_checked:]
        if everyone:
            t_static = static_all[:n]
        else:
            t_static = np.full(n, np.inf)
            t_static[checked] = static_all[:n_checked]
        c_static = static_all[n_checked:]
        # a kept plan that collides: its robot is planned afresh at once, direct plan and
        # candidates in one batch (as on its periodic replan tick)
        sets, n_b, n_r, n_u = k.avoid_hits(r, t_hit, active, self._need, self.cfg.urgent_s,
                                           held)
        bad, r, urgent = sets[:n_b], sets[n:n + n_r], sets[2 * n:2 * n + n_u]
        more = []
        if len(idx) and stuck[idx].any():
            more.append(self._escapes(idx[stuck[idx]], p0, obs))
        if len(urgent):
            more.append(self._candidates(t_eff_ns, urgent, p0, goal, obs))
            if stuck[urgent].any():
                more.append(self._escapes(urgent[stuck[urgent]], p0, obs))
        if more:
            more = Candidates.join(more)
            nb = len(bad)
            rows = np.concatenate([bad, more.owner]) if nb else more.owner
            first2 = self._solve(p0, v0, a0, bad, goal, more, lim)
            plans2, switch2 = self._two_legs(more, first2, nb, goal, lim)
            pos2, hit2, _, static2 = _sampled_hits(plans2.seg.coef, self.t_s, rows, obs,
                                                   self.k_moving)
            xy2 = pos2.transpose(0, 2, 1)
            if nb:
                t_hit[bad] = hit2[:nb]
                t_static[bad] = static2[:nb]
                xy_all[checked.searchsorted(bad)] = xy2[:nb]
                plans = plans.replaced_split(bad, plans2, nb)
            else:
                plans = concat_plans([plans, plans2])
            xy_all = np.concatenate([xy_all, xy2[nb:]])
            cand = Candidates.join([cand, more])
            switch = switch2 if switch is None else np.concatenate([switch, switch2])
            c_hit = np.concatenate([c_hit, hit2[nb:]])
            c_static = np.concatenate([c_static, static2[nb:]])
            idx = _union(idx, urgent, n)
        if everyone:
            xy_robot = xy_all[:n]
        else:
            xy_robot = np.full((n, 2, len(self.t_s)), np.nan)
            xy_robot[checked] = xy_all[:n_checked]
        self._need = k.avoid_need(active, t_hit, r, self._need)
        if switch is None:
            res = AvoidResult(plans, t_hit, np.zeros(n, bool), 0, xy_robot.transpose(0, 2, 1),
                              held)
        else:
            res = self._choose(t_eff_ns, idx, plans, t_hit, t_static, cand, switch, c_hit,
                               c_static, xy_robot, xy_all[n_checked:], held)
        res.detour[r] = self._detour[r]
        self._detour = res.detour.copy()
        return res

    def _two_legs(self, cand: Candidates, first: Segments, n_direct: int, goal,
                  lim: Limits2D):
        """Plans from a solved batch ``first``: its first ``n_direct`` rows as direct plans, the
        rest as the first legs of candidates ``cand``, completed by a second leg from the state
        at the switch to the goal; and the switch times (C,)."""
        c = lim.columns
        switch, inputs = kernels().leg2_inputs(
            first.coef, first.duration, n_direct, np.asarray(cand.switch_frac, float),
            np.asarray(cand.switch_s, float), goal, cand.owner, c[0, :, 0], c[1, :, 0],
            c[2, :, 0], c[3, :, 0], SHARE_MIN, SHARE_MAX)
        leg2 = self.solver.solve_rows(inputs[:8])
        return Plan.two_leg(first, n_direct, switch, leg2), switch

    def _solve(self, p0, v0, a0, fresh, goal, cand: Candidates, lim: Limits2D) -> Segments:
        """One batch (``solve_segments``' split and solve): the direct translations of robots
        ``fresh`` to their ``goal`` rows, then the first legs of candidates ``cand`` (the split
        of both in one compiled call, ``planner.kernels.split_pairs``)."""
        c = lim.columns
        return self.solver.solve_rows(kernels().split_pairs(
            p0, v0, a0, fresh, goal, cand.owner, cand.point, c[0, :, 0], c[1, :, 0],
            c[2, :, 0], c[3, :, 0], SHARE_MIN, SHARE_MAX)[:8])

    def _choose(self, t_eff_ns, idx, plans: Plan, t_hit, t_static, cand: Candidates, switch,
                c_hit, c_static, xy_robot, c_xy, held) -> AvoidResult:
        """Per robot in ``idx`` the fastest free plan among its direct plan (``plans`` row i) and
        candidates (rows N + c), or the one colliding latest (the first collisions ``t_hit`` /
        ``c_hit``, one with what does not move, ``t_static`` / ``c_static``, counted
        ``static_priority_s`` earlier); keeps the winning sub-destinations for the next tick.
        ``xy_robot`` (N, 2, K) and ``c_xy`` (C, 2, K) are the sampled positions of the direct
        plans and the candidates. One compiled call (``planner.kernels.choose_plans``: the
        ranking, the chosen plans' copy and the winners' bookkeeping)."""
        n = self.n
        detour = np.zeros(n, bool)
        coef, rows = kernels().choose_plans(
            idx, n, plans.seg.coef, plans.peak, plans.seg.duration, t_hit, t_static, cand.owner,
            cand.slot, c_hit, c_static, self.cfg.static_priority_s, self.cfg.hysteresis_s,
            2 + _ESCAPES + self.cfg.candidates_per_tick, int(t_eff_ns), float(NS_PER_S),
            cand.point, switch, self._kept, self._kept_point, self._kept_switch_ns, detour,
            xy_robot, c_xy)
        return AvoidResult(Plan(Segments(coef, rows[1]), rows[0]), rows[2], detour, len(cand),
                           xy_robot.transpose(0, 2, 1), held)

    def _candidates(self, t_eff_ns, idx, p0, goal, obs: Obstacles) -> Candidates:
        """Candidate sub-destinations for robots ``idx``.

        New candidates share ``candidate_budget`` among the robots (at least one each, at most
        ``candidates_per_tick``); each robot also keeps last tick's winner.
        """
        cfg = self.cfg
        n_idx = len(idx)
        if not n_idx:
            return Candidates.none()
        n_new = min(max(cfg.candidate_budget // n_idx, 1), cfg.candidates_per_tick)
        # the draw stays numpy's to the last bit; its grid rows, the directions off the way to
        # the goal and the kept winners in one compiled call, the directions' trig numpy's,
        # the set in another compiled call
        draw = self.rng.random((n_idx, len(self._grid)))
        ang = np.empty((n_idx, n_new))          # contiguous, as numpy's trig had it before
        factor, frac, start, length, kept = self._draw_buffers
        n_kept = kernels().candidate_draw(idx, draw, n_new, self._grid, p0, goal, self._kept,
                                          self._kept_switch_ns, int(t_eff_ns), ang, factor,
                                          frac, start, length, kept)
        keep = obs.keep_in
        ints, floats = kernels().candidates(
            idx, kept[:n_kept], np.cos(ang), np.sin(ang), factor[:n_idx, :n_new],
            frac[:n_idx, :n_new], start[:n_idx], length[:n_idx], cfg.min_length_m,
            2 + _ESCAPES, self._kept_point, self._kept_switch_ns, int(t_eff_ns), NS_PER_S,
            obs.robot_radius_m, np.asarray(keep.box, float), keep.margin_m)
        return Candidates(ints[0], floats[:, :2], floats[:, 2], floats[:, 3], ints[1])

    def _escapes(self, stuck, p0, obs: Obstacles) -> Candidates:
        """Escape candidates for robots ``stuck`` whose start violates an obstacle: the nearest
        free point on each of ``_ESCAPES`` rays, reached at rest."""
        ways = escape_points(p0[stuck], stuck, obs, extra_m=0.05, dirs=_ESCAPES)
        sv, se = np.nonzero(np.all(np.isfinite(ways), axis=2))               # (V, E)
        return Candidates(stuck[sv], _keep_in(ways[sv, se], stuck[sv], obs), np.ones(len(sv)),
                          np.zeros(len(sv)), 2 + se)


def _keep_in(points, owner, obs: Obstacles) -> np.ndarray:
    """Sub-destinations (C, 2) of robots ``owner`` (C,) moved inside their keep-in boxes, where
    a robot may rest."""
    lo, hi = obs.stand_limits(owner, 1e-3)
    return np.minimum(np.maximum(points, lo), hi, out=points)


def _union(a, b, n: int) -> np.ndarray:
    """Sorted union of robot indices ``a`` and ``b`` (< ``n``) (``np.union1d`` sorts and costs
    several times more)."""
    mask = np.zeros(n, bool)
    mask[a] = True
    mask[b] = True
    return mask.nonzero()[0]
