"""What our robots must keep clear of: one class per obstacle kind, each with one signed distance
(and its gradient) that the clearance, the time-aware collision check and the goal push-out
(``planner.avoid``) all use.

A kind holds Q obstacles and a mask (N, Q) of which of our N robots avoids which. Its
``distance(x, y, q, t_s)`` is the signed distance (m; negative inside) from points (P, K) to
obstacle ``q`` (P,) at times ``t_s`` (K,) after now, with the unit gradient when asked; ``need(q,
t_s)`` is the clearance it demands beyond the robot's own radius (its size, margin and, for
predictions, a margin growing with time). A robot at p violates obstacle q at t when
distance < robot radius + need. ``bounds`` give each obstacle's reach for the pair prefilter,
``resting`` which ones a goal must be moved off and ``exit`` where a point inside leaves.

Adding a kind is one class here (and one line in ``planner.motion.build_obstacles``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from planner.jit import kernels

DEEPER_TOL_M = 1e-4  # escape rule: a robot inside gets closer once its gap shrinks by more
# than this
_STATIC_MPS = 0.3  # circles slower than this are standing: no growing margin, goals pushed off
_NOW = np.zeros(1)


class ObstacleKind:
    """Base of the kinds (see the module docstring). ``moving`` kinds are checked only up to
    the moving-obstacle horizon; ``grows`` kinds have a margin that widens with time."""

    moving = False
    keeps_in = False  # the free space is inside (its distance is positive inside)
    # this kind's code in ``planner.kernels.push_out`` (its avoided kinds or, for ``keeps_in``
    # kinds, its keep-ins), None: the push-out takes ``rest_depth``/``exit``/``narrow`` (numpy);
    # a subclass that changes those must set it back to None
    push_code: int | None = None
    mask: np.ndarray

    @property
    def count(self) -> int:
        return self.mask.shape[1]

    def _arrays(self, **dtypes) -> None:
        """The named fields as arrays of their dtypes, once when built (the compiled kernels
        take them as they are)."""
        d = self.__dict__
        for name, dtype in dtypes.items():
            d[name] = np.asarray(d[name], dtype)

    def distance(self, x, y, q, t_s, grad: bool = False):
        raise NotImplementedError

    def need(self, q, t_s) -> np.ndarray:
        """Clearance beyond the robot radius (P, 1) or (P, K)."""
        raise NotImplementedError

    def grow(self, q, t_s) -> np.ndarray | None:
        """The part of ``need`` that grows with time (P, K), not the robot closing in (for the
        escape rule); None when nothing grows."""
        return None

    def bounds(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """Lowest and highest (x, y) (Q, 2) each obstacle reaches over ``t_s``, ``need``
        included."""
        raise NotImplementedError

    def resting(self) -> np.ndarray:
        """Which obstacles (Q,) stand still, so a goal inside one must be moved off it."""
        return np.ones(self.count, bool)

    def track(self, t_s):
        """For the ``moving`` kinds (moving points: distance = |p − centre(t)|): centres
        (Q, 2, K), ``need`` (Q, K) and its growing part (Q, K) or None at ``t_s`` (K,), which
        the collision check takes in one compiled pass (``planner.kernels.track_hits``)."""
        raise NotImplementedError

    def check_track(self, xy, owner, radius, radius_max, t_s, first, inside) -> bool:
        """For a ``moving`` kind with a compiled collision check that builds its track itself:
        ``check`` over its track at ``t_s`` (K,) (``planner.kernels.track_hits``, robots up to
        ``radius_max``), and True. False (the default): the check takes ``track``."""
        return False

    def rest_distance(self, x, y, q, grad: bool = True):
        """Distance (and with ``grad`` its gradient x, y) of points (P, 1) to where obstacle q
        rests."""
        return self.distance(x, y, q, _NOW, grad=grad)

    def rest_depth(self, p, owner, radius, extra_m: float):
        """How far points ``p`` (P, 2) of robots ``owner`` (P,), radii ``radius`` (P,), lie
        inside the clearance (+ ``extra_m``) of the resting obstacles they avoid (P, Q); −inf
        where a robot does not avoid an obstacle or it does not rest. None when no point lies
        inside any (what ``planner.avoid.push_out`` moves goals off)."""
        mask = self.mask[owner] & self.resting()[None, :]
        pm, pq = mask.nonzero()
        if not len(pm):
            return None
        d = self.rest_distance(p[pm, 0:1], p[pm, 1:2], pq, grad=False)[:, 0]
        over = radius[pm] + self.need(pq, _NOW)[:, 0] + extra_m - d
        if not (over > 0).any():
            return None
        depth = np.full(mask.shape, -np.inf)
        depth[pm, pq] = over
        return depth

    def narrow(self, lo, hi, owner, radius) -> None:
        """For the ``keeps_in`` kinds: raise ``lo`` and lower ``hi`` (P, 2), the lowest and
        highest centre robots ``owner`` (P,) of radii ``radius`` (P,) may take, to inside."""
        raise NotImplementedError

    def check(self, xy, owner, radius, first, inside) -> bool:
        """For a static kind with a compiled collision check: lower ``first`` (M,) to the first
        sample of plans ``xy`` (M, 2, K) of robots ``owner`` (M,), radii ``radius`` (M,), that
        collides with one of these obstacles (escape rule included), mark ``inside`` (M,) where
        the first sample violates one, and return True. False (the default): the collision
        check uses ``distance`` (numpy), which gives the same result."""
        return False

    def exit(self, p, q, need, lo, hi):
        """Points (P, 2) inside obstacles q (P,) moved out to clearance ``need`` (P,) (robot
        radius + extra included); ``lo``/``hi`` (P, 2) bound where each robot may stand. Default:
        along the gradient of the distance to where the obstacle rests."""
        d, gx, gy = self.rest_distance(p[:, :1], p[:, 1:], q)
        step = (need - d[:, 0])[:, None]
        return p + step * np.column_stack([gx[:, 0], gy[:, 0]])


def _unit(dx, dy, d):
    """(dx, dy) / d, (1, 0) where d is zero."""
    safe = d > 1e-12
    inv = np.where(safe, 1.0 / np.where(safe, d, 1.0), 0.0)
    return np.where(safe, dx * inv, 1.0), dy * inv


def _point_distance(x, y, cx, cy, grad: bool):
    """Distance (and with ``grad`` its gradient) of points (x, y) to centres (cx, cy)."""
    dx, dy = x - cx, y - cy
    d = np.sqrt(dx * dx + dy * dy)
    return (d, *_unit(dx, dy, d)) if grad else d


def _compiled_depth(kind: ObstacleKind, p, owner, radius, extra_m, centres, need, rects,
                    resting):
    """``ObstacleKind.rest_depth`` in one compiled call (``planner.kernels.rest_depth``) for
    obstacles that rest at points ``centres`` (Q, 2) (``rects`` then has no rows) or are boxes
    ``rects`` (Q, 4) (``centres`` has no rows)."""
    f = np.asarray
    depth, inside = kernels().rest_depth(f(p, float), f(owner, np.int64), f(radius, float),
                                         extra_m, f(centres, float), f(need, float),
                                         f(rects, float), f(kind.mask, bool),
                                         f(resting, bool))
    return depth if inside else None


_NO_ROWS = np.zeros((0, 4))


class _MovingPoints(ObstacleKind):
    """Kinds whose obstacles are points moving over time: distance = |p − centre(t)|."""

    moving = True

    def _centres(self, q, t_s) -> np.ndarray:
        """Centres (P, 2, K) of obstacles q at times t_s."""
        raise NotImplementedError

    def distance(self, x, y, q, t_s, grad=False):
        c = self._centres(q, t_s)
        return _point_distance(x, y, c[:, 0], c[:, 1], grad)


@dataclass(frozen=True)
class Circles(_MovingPoints):
    """Circles moving at constant velocity (held after ``predict_s``): robots and the ball.
    ``radius`` (Q,) is the obstacle's size plus any rule distance; the clearance grows by
    ``growth_mps`` × t for circles at ≥ 0.3 m/s (their prediction gets less certain)."""

    push_code = 0  # planner.kernels._CIRCLES

    pos: np.ndarray
    vel: np.ndarray
    radius: np.ndarray
    margin_m: float
    growth_mps: float
    predict_s: float
    mask: np.ndarray

    def __post_init__(self) -> None:
        self._arrays(pos=float, vel=float, radius=float, mask=bool)

    @property
    def fast(self) -> np.ndarray:
        """Which circles (Q,) move at ≥ 0.3 m/s (computed on first use: the circles of our own
        robots are usually replaced by their plans before anything asks; one compiled pass,
        ``planner.kernels.fast_points``, kept in the instance without ``cached_property``'s
        lock)."""
        fast = self.__dict__.get("_fast_cached")
        if fast is None:
            fast = self.__dict__["_fast_cached"] = kernels().fast_points(
                self.vel.reshape(-1, 2), _STATIC_MPS**2)
        return fast

    def _centres(self, q, t_s):
        tk = np.minimum(np.asarray(t_s, float), self.predict_s)
        return (self.pos[q][..., None] + self.vel[q][..., None] * tk)      # (P, 2, K)

    def _fast(self, q) -> np.ndarray:
        return self.fast[q]

    def track(self, t_s):
        f = np.asarray
        return kernels().circle_tracks(self.pos, self.vel, self.radius, self.fast, self.margin_m,
                                       self.growth_mps, self.predict_s, f(t_s, float))

    def check_track(self, xy, owner, radius, radius_max, t_s, first, inside) -> bool:
        kernels().circle_hits(xy, owner, radius, self.pos, self.vel, self.radius, self.fast,
                              self.margin_m, self.growth_mps, self.predict_s,
                              np.asarray(t_s, float), self.mask, radius_max,
                              first, inside, DEEPER_TOL_M)
        return True

    def need(self, q, t_s):
        base = (self.margin_m + self.radius[q])[:, None]
        return base if self.growth_mps == 0 else base + self.grow(q, t_s)

    def grow(self, q, t_s):
        return self.growth_mps * np.asarray(t_s, float) * self._fast(q)[:, None]

    def bounds(self, t_s):
        q = np.arange(self.count)
        c = self._centres(q, t_s)
        reach = (self.margin_m + self.radius + self.growth_mps * np.max(t_s))[:, None]
        return c.min(axis=2) - reach, c.max(axis=2) + reach

    def resting(self):
        return ~self.fast

    def rest_depth(self, p, owner, radius, extra_m):
        return _compiled_depth(self, p, owner, radius, extra_m, self.pos,
                               self.margin_m + self.radius, _NO_ROWS, ~self.fast)

    def without_first(self, count: int) -> Circles:
        """These circles less the first ``count`` (our own robots, when their plans replace
        them): views of this instance's arrays, already of their dtypes (``_made``)."""
        if not count:
            return self
        return _made(Circles, pos=self.pos[count:], vel=self.vel[count:],
                     radius=self.radius[count:], margin_m=self.margin_m,
                     growth_mps=self.growth_mps, predict_s=self.predict_s,
                     mask=self.mask[:, count:])


@dataclass(frozen=True)
class Paths(_MovingPoints):
    """Our own robots along their plans: positions ``pos`` (Q, K, 2) at the avoider's sample
    times ``t_s`` (K,); known, so no growing margin."""

    push_code = 2  # planner.kernels._PATHS

    pos: np.ndarray
    t_s: np.ndarray
    radius: np.ndarray
    margin_m: float
    mask: np.ndarray

    def __post_init__(self) -> None:
        self._arrays(pos=float, t_s=float, radius=float, mask=bool)

    def _centres(self, q, t_s):
        k = np.minimum(np.searchsorted(self.t_s, np.asarray(t_s, float) - 1e-9), len(self.t_s) - 1)
        return self.pos[q][:, k].transpose(0, 2, 1)                        # (P, 2, K)

    def need(self, q, t_s):
        return (self.margin_m + self.radius[q])[:, None]

    def track(self, t_s):
        kq = len(t_s)
        if kq > self.pos.shape[1] or (kq and self.t_s[kq - 1] != t_s[-1]):
            c = self._centres(np.arange(self.count), t_s)
        else:
            c = self.pos[:, :kq].transpose(0, 2, 1)
        return c, np.repeat((self.margin_m + self.radius)[:, None], kq, axis=1), None

    def check_track(self, xy, owner, radius, radius_max, t_s, first, inside) -> bool:
        kq = len(t_s)
        if kq > self.pos.shape[1] or (kq and self.t_s[kq - 1] != t_s[-1]):
            return False                        # not a prefix of the sample grid: ``track``
        kernels().path_hits(xy, owner, radius, self.pos, self.radius, self.margin_m, kq,
                            self.mask, radius_max, first, inside,
                            DEEPER_TOL_M)
        return True

    def bounds(self, t_s):
        c = self._centres(np.arange(self.count), t_s)
        reach = (self.margin_m + self.radius)[:, None]
        return c.min(axis=2) - reach, c.max(axis=2) + reach

    def resting(self):
        """Paths whose robot comes to rest within the horizon (goals keep off where it stops)."""
        end = self.pos[:, -1]
        return np.hypot(*(end - self.pos[:, -2]).T) < 1e-3

    def rest_distance(self, x, y, q, grad: bool = True):
        end = self.pos[q, -1]
        return _point_distance(x, y, end[:, :1], end[:, 1:], grad)

    def rest_depth(self, p, owner, radius, extra_m):
        f = np.asarray
        depth, inside = kernels().path_rest_depth(f(p, float), f(owner, np.int64),
                                                  f(radius, float), extra_m, f(self.pos, float),
                                                  f(self.radius, float), self.margin_m,
                                                  f(self.mask, bool))
        return depth if inside else None


@dataclass(frozen=True)
class Boxes(ObstacleKind):
    """Keep-out boxes (Q, 4) (x_min, x_max, y_min, y_max) with extra clearance ``margin`` (Q,):
    defense areas and goals."""

    push_code = 1  # planner.kernels._BOXES

    rects: np.ndarray
    margin: np.ndarray
    mask: np.ndarray

    def __post_init__(self) -> None:
        self._arrays(rects=float, margin=float, mask=bool)

    def distance(self, x, y, q, t_s, grad=False):
        if not grad:
            f = np.asarray
            xk, yk = f(x, float), f(y, float)
            if xk.shape != yk.shape or xk.ndim != 2:
                xk, yk = np.broadcast_arrays(xk.reshape(len(q), -1), yk.reshape(len(q), -1))
            return kernels().box_distance(xk, yk, f(self.rects, float), f(q, np.int64))
        x0, x1, y0, y1 = (self.rects[q, i][:, None] for i in range(4))
        lx, hx, ly, hy = x0 - x, x - x1, y0 - y, y - y1
        ex, ey = np.maximum(lx, hx), np.maximum(ly, hy)
        dx, dy = np.maximum(ex, 0.0), np.maximum(ey, 0.0)
        outside = np.sqrt(dx * dx + dy * dy)
        d = np.where(outside > 0.0, outside, np.maximum(ex, ey))
        # outside: from the nearest point; inside: the normal of the nearest side
        ox, oy = _unit(np.where(lx > 0, -dx, dx), np.where(ly > 0, -dy, dy), outside)
        inside_x = ex >= ey
        gx = np.where(outside > 0, ox, np.where(inside_x, np.where(lx > hx, -1.0, 1.0), 0.0))
        gy = np.where(outside > 0, oy, np.where(inside_x, 0.0, np.where(ly > hy, -1.0, 1.0)))
        return d, gx, gy

    def need(self, q, t_s):
        return self.margin[q][:, None]

    def rest_depth(self, p, owner, radius, extra_m):
        return _compiled_depth(self, p, owner, radius, extra_m, _NO_ROWS[:, :2], self.margin,
                               self.rects, np.ones(self.count, bool))

    def check(self, xy, owner, radius, first, inside) -> bool:
        kernels().box_hits(xy, owner, radius, self.rects, self.margin, self.mask, first,
                           inside, DEEPER_TOL_M)
        return True

    def bounds(self, t_s):
        m = self.margin[:, None]
        return self.rects[:, 0::2] - m, self.rects[:, 1::2] + m          # (x, y) min, max

    def exit(self, p, q, need, lo, hi):
        """Out through the nearest side whose exit lies inside the walls (a defense area's goal
        line is no exit)."""
        box = self.rects[q] + np.array([-1.0, 1.0, -1.0, 1.0]) * need[:, None]
        exits = np.abs(np.column_stack([p[:, 0] - box[:, 0], box[:, 1] - p[:, 0],
                                        p[:, 1] - box[:, 2], box[:, 3] - p[:, 1]]))
        blocked = np.column_stack([box[:, 0] < lo[:, 0], box[:, 1] > hi[:, 0],
                                   box[:, 2] < lo[:, 1], box[:, 3] > hi[:, 1]])
        side = np.argmin(np.where(blocked, np.inf, exits), axis=1)
        rows = np.arange(len(p))
        out = p.copy()
        out[:, 0] = np.where(side < 2, box[rows, np.minimum(side, 1)], p[:, 0])
        out[:, 1] = np.where(side >= 2, box[rows, np.maximum(side, 2)], p[:, 1])
        return out


@dataclass(frozen=True)
class Capsules(ObstacleKind):
    """Keep-out capsules (Q, 5) (x0, y0, x1, y1, radius): the ball placement corridor."""

    caps: np.ndarray
    margin_m: float
    mask: np.ndarray

    def distance(self, x, y, q, t_s, grad=False):
        ax, ay, bx, by = (self.caps[q, i][:, None] for i in range(4))
        ex, ey = bx - ax, by - ay
        den = np.maximum(ex * ex + ey * ey, 1e-12)
        s = np.clip(((x - ax) * ex + (y - ay) * ey) / den, 0.0, 1.0)
        dx, dy = x - (ax + s * ex), y - (ay + s * ey)
        d = np.sqrt(dx * dx + dy * dy)
        return (d, *_unit(dx, dy, d)) if grad else d

    def need(self, q, t_s):
        return (self.margin_m + self.caps[q, 4])[:, None]

    def bounds(self, t_s):
        reach = (self.margin_m + self.caps[:, 4])[:, None]
        lo = np.minimum(self.caps[:, 0:2], self.caps[:, 2:4])
        hi = np.maximum(self.caps[:, 0:2], self.caps[:, 2:4])
        return lo - reach, hi + reach


def _inner_distance(x, y, x0, x1, y0, y1, grad: bool):
    """Distance of points (x, y) to the nearest side of a box, positive inside (and with
    ``grad`` its gradient, toward the inside)."""
    sides = (x - x0, x1 - x, y - y0, y1 - y)
    d = np.minimum(np.minimum(sides[0], sides[1]), np.minimum(sides[2], sides[3]))
    if not grad:
        return d
    gx = np.where(d == sides[0], 1.0, np.where(d == sides[1], -1.0, 0.0))
    gy = np.where(gx != 0, 0.0, np.where(d == sides[2], 1.0, -1.0))
    return d, gx, gy


@dataclass(frozen=True)
class KeepIn(ObstacleKind):
    """The area inside the boundary walls, ``box`` (x_min, x_max, y_min, y_max), with
    ``margin_m``: its distance is positive inside (one obstacle everyone avoids)."""

    push_code = 0  # the walls

    box: np.ndarray
    margin_m: float
    mask: np.ndarray
    keeps_in = True

    def __post_init__(self) -> None:
        self._arrays(box=float, mask=bool)

    def distance(self, x, y, q, t_s, grad=False):
        return _inner_distance(x, y, *self.box, grad)

    def need(self, q, t_s):
        return np.full((len(q), 1), self.margin_m)

    def check(self, xy, owner, radius, first, inside) -> bool:
        kernels().keep_in_hits(xy, owner, radius, self.box, self.margin_m, self.mask, first,
                               inside, DEEPER_TOL_M)
        return True

    def bounds(self, t_s):
        """Inverted (the obstacle is outside): lo/hi of the free area less the margin."""
        m = self.margin_m
        k = self.box
        return np.array([[k[0] + m, k[2] + m]]), np.array([[k[1] - m, k[3] - m]])

    def exit(self, p, q, need, lo, hi):
        return np.minimum(np.maximum(p, lo), hi)

    def narrow(self, lo, hi, owner, radius) -> None:
        """Raise ``lo`` and lower ``hi`` (P, 2), the lowest and highest centre robots ``owner``
        (P,) of radii ``radius`` (P,) may take, to inside the walls (less the margin) for the
        robots that keep in (one compiled call, ``planner.kernels.keep_in_limits``)."""
        kernels().keep_in_limits(lo, hi, owner, radius, self.box.reshape(1, 4), self.margin_m,
                                 self.mask)


@dataclass(frozen=True)
class FieldKeepIn(ObstacleKind):
    """Keep-in boxes (Q, 4) (x_min, x_max, y_min, y_max), one per robot that must stay on the
    field (``mask`` (N, Q)); like ``KeepIn`` the distance is positive inside and the robot's
    body must stay inside its box (no extra margin). ``planner.motion.build_obstacles`` grows
    the field lines by each robot's radius plus the allowed overhang, so the box bounds where
    the robot's centre may go (docs/planner.md, "Keeping to the field")."""

    push_code = 1  # the field keep-ins

    boxes: np.ndarray
    mask: np.ndarray
    keeps_in = True

    def __post_init__(self) -> None:
        self._arrays(boxes=float, mask=bool)

    def distance(self, x, y, q, t_s, grad=False):
        return _inner_distance(x, y, *(self.boxes[q, i][:, None] for i in range(4)), grad)

    def need(self, q, t_s):
        return np.zeros((len(q), 1))

    def check(self, xy, owner, radius, first, inside) -> bool:
        """The ``KeepIn`` kernel once per distinct box (robots of one radius share it)."""
        boxes = self.boxes
        for box in np.unique(boxes, axis=0):
            same = (boxes == box).all(axis=1)
            on = np.ascontiguousarray(self.mask[:, same].any(axis=1)[:, None])
            kernels().keep_in_hits(xy, owner, radius, np.ascontiguousarray(box), 0.0, on,
                                   first, inside, DEEPER_TOL_M)
        return True

    def bounds(self, t_s):
        """Inverted, as ``KeepIn``'s: lo/hi of each free box."""
        return self.boxes[:, [0, 2]].copy(), self.boxes[:, [1, 3]].copy()

    def exit(self, p, q, need, lo, hi):
        return np.minimum(np.maximum(p, lo), hi)

    def narrow(self, lo, hi, owner, radius) -> None:
        """As ``KeepIn.narrow``: inside every box a robot keeps in (no margin)."""
        kernels().keep_in_limits(lo, hi, owner, radius, self.boxes, 0.0, self.mask)


@dataclass(frozen=True)
class Obstacles:
    """Everything N planned robots must keep clear of during one tick: our robots' radii (N,)
    and the obstacle kinds. The first ``team`` circles of ``circles`` are our own robots
    (``with_team_paths`` replaces them by the paths of their plans; its result has ``team`` 0)."""

    robot_radius_m: np.ndarray
    kinds: tuple[ObstacleKind, ...]
    team: int = 0
    # sorted out of ``kinds`` once (every check and the push-out read them): the walls' kind,
    # and the kinds with obstacles that keep in (walls, field), keep out, do not move, move
    keep_in: KeepIn | None = field(init=False, repr=False, compare=False)
    keepers: tuple[ObstacleKind, ...] = field(init=False, repr=False, compare=False)
    avoided: tuple[ObstacleKind, ...] = field(init=False, repr=False, compare=False)
    statics: tuple[ObstacleKind, ...] = field(init=False, repr=False, compare=False)
    movers: tuple[ObstacleKind, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # into the instance's dict at once (fields of a frozen dataclass)
        self.__dict__.update(_sorted_kinds(self.kinds))

    def stand_limits(self, owner, extra_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Lowest and highest centre (P, 2) robots ``owner`` (P,) may take with ``extra_m`` to
        spare: inside every keep-in kind (walls, field) they obey."""
        owner = np.asarray(owner, np.int64)
        r = self.robot_radius_m[owner] + extra_m
        lo = np.full((len(owner), 2), -np.inf)
        hi = -lo
        for kind in self.keepers:
            kind.narrow(lo, hi, owner, r)
        return lo, hi





    def of(self, kind: type) -> list[ObstacleKind]:
        """The kinds of one class."""
        return [k for k in self.kinds if isinstance(k, kind)]

    def with_team_paths(self, paths, t_s, visible, margin_m: float) -> Obstacles:
        """Our robots as the paths (N, K, 2) of their plans at times ``t_s`` (K,) instead of
        constant-velocity circles (their circles are dropped): robot i avoids every other
        ``visible`` (N,; None: all) robot j along j's plan."""
        others = _others(len(paths))
        if visible is not None and not (visible := np.asarray(visible, bool)).all():
            others = others & visible[None, :]
        kinds = [k.without_first(self.team) if isinstance(k, Circles) else k
                 for k in self.kinds]
        f = np.asarray
        kinds.append(_made(Paths, pos=f(paths, float), t_s=f(t_s, float),
                           radius=f(self.robot_radius_m, float), margin_m=margin_m,
                           mask=f(others, bool)))
        kinds = tuple(kinds)
        return _made(Obstacles, robot_radius_m=self.robot_radius_m, kinds=kinds, team=0,
                     **_sorted_kinds(kinds))


def _sorted_kinds(kinds: tuple[ObstacleKind, ...]) -> dict:
    """``Obstacles``' kinds sorted once: the walls' kind, and the kinds with obstacles that keep
    in (walls, field), keep out, do not move, move."""
    keep_in, keepers, avoided, statics, movers = None, [], [], [], []
    for k in kinds:
        if keep_in is None and isinstance(k, KeepIn):
            keep_in = k
        if not k.mask.shape[1]:
            continue
        (keepers if k.keeps_in else avoided).append(k)
        (movers if k.moving else statics).append(k)
    return {"keep_in": keep_in, "keepers": tuple(keepers), "avoided": tuple(avoided),
            "statics": tuple(statics), "movers": tuple(movers)}


def _made(cls, **fields):
    """An instance of the frozen dataclass ``cls`` holding ``fields`` as given, without its
    ``__init__`` (a frozen setattr per field) and ``__post_init__`` (the dtype conversions):
    for arrays already of the kind's dtypes, derived from instances that were converted
    (``with_team_paths``: ~15 us a tick less)."""
    out = object.__new__(cls)
    out.__dict__.update(fields)
    return out


@lru_cache(maxsize=8)
def _others(n: int) -> np.ndarray:
    """(n, n): True off the diagonal (each robot avoids every other one); read-only, shared."""
    out = ~np.eye(n, dtype=bool)
    out.flags.writeable = False
    return out
