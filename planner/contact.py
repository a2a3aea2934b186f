"""The last word on a command before it is sent: never drive into an opponent faster than the
robot can stop before touching it.

The avoider plans around robots as they are predicted (along their velocity), and when no plan
is free the one colliding latest wins: a robot chasing a point an opponent is about to stop on
(two attackers going for the same ball in a corner) drives at full speed until the collision,
then pushes the opponent for as long as its own plan brakes (self-play seed 4: 1.1 m/s into a
robot standing 5 cm inside both lines, pushing it 14 cm over them in 0.3 s, wholly off the
field). Pushing an opponent is a foul of its own in the rules, and near a line it pushes the
opponent off the field.

So for each of our robots and each opponent it is on course to hit (the relative motion's line
passes within the two bodies' reach), the command's speed toward the opponent is cut to what
still stops ``margin_m`` short of the touch: √(2·a·gap), ``a`` the planner's braking limit, gap
the distance between the bodies less the margin (the tracker sees a pushed robot a few cm
behind where it is). A robot in contact therefore does not press at all, and the part of its
command along the opponent's side (going round it) is kept. The opponent's own speed away is
not added: a robot pushed away moves away, and following it at that speed kept pushing it
(seed 4 again, at 0.2–0.3 m/s for 0.5 s until it was off). One compiled call over the (N, M)
pairs (``planner.kernels.closing_limited``: in numpy it cost 100–200 µs a tick, a third of the
rest of the tick); ``_closing_limited_numpy`` is its reference, equal to the last bit.
"""

from __future__ import annotations

import numpy as np

from planner.jit import kernels


def closing_limited(vel, pos, opp_pos, opp_vel, radius_m, opp_radius_m, brake_mps2: float,
                    margin_m: float = 0.0, passes: int = 2) -> np.ndarray:
    """Field-frame velocities ``vel`` (N, 2) of our robots at ``pos`` (N, 2), radii
    ``radius_m`` (N,), with the speed toward each opponent (``opp_pos``, ``opp_vel`` (M, 2),
    radius ``opp_radius_m``) they are on course to hit cut to what stops at the touch (module
    docstring, ``margin_m`` short of the touch); rows not on course to hit anyone are returned
    unchanged. ``passes``: rounds over the pairs (a cut for one opponent may turn the robot
    onto another), after which a robot still too fast toward one is slowed, its direction
    kept, until it meets every limit (at rest it meets them all). (``MotionPlanner.tick``
    calls the kernel itself, its arrays already of the kernel's types.)"""
    f = np.asarray
    v = f(vel, float).reshape(-1, 2)
    radius = np.broadcast_to(f(radius_m, float).reshape(-1), (len(v),))
    return kernels().closing_limited(v, f(pos, float).reshape(-1, 2),
                                     f(opp_pos, float).reshape(-1, 2),
                                     f(opp_vel, float).reshape(-1, 2), radius,
                                     float(opp_radius_m), float(brake_mps2), float(margin_m),
                                     0.0, int(passes))[0]


def _closing_limited_numpy(vel, pos, opp_pos, opp_vel, radius_m, opp_radius_m, brake_mps2: float,
                           margin_m: float = 0.0, passes: int = 2) -> np.ndarray:
    """``closing_limited``'s reference in numpy (the kernel's arithmetic, pair by pair)."""
    v = np.array(vel, dtype=float).reshape(-1, 2)
    p = np.asarray(pos, float).reshape(-1, 2)
    q = np.asarray(opp_pos, float).reshape(-1, 2)
    w = np.asarray(opp_vel, float).reshape(-1, 2)
    if not len(v) or not len(q):
        return v
    d = q[None, :, :] - p[:, None, :]                                    # (N, M, 2)
    dist = np.maximum(np.hypot(d[..., 0], d[..., 1]), 1e-9)
    n = d / dist[..., None]
    reach = np.asarray(radius_m, float).reshape(-1, 1) + opp_radius_m    # (N, 1)
    gap = np.maximum(dist - reach - margin_m, 0.0)
    allowed = np.sqrt(2.0 * brake_mps2 * gap)                            # (N, M)
    for _ in range(passes):
        hit, toward = _hits(v, w, d, n, gap, reach, allowed)
        if not hit.any():
            return v
        for i, j in zip(*np.nonzero(hit), strict=True):
            cut = (v[i, 0] * n[i, j, 0] + v[i, 1] * n[i, j, 1]) - allowed[i, j]
            if cut > 0.0:
                v[i] -= cut * n[i, j]
    # a robot between opponents, its cut for one turning it onto another: slowed, the direction
    # kept, until it meets every limit (at rest it meets them all)
    hit, toward = _hits(v, w, d, n, gap, reach, allowed)
    if hit.any():
        scale = np.where(hit, allowed / np.maximum(toward, 1e-12), 1.0).min(axis=1)
        v *= np.minimum(scale, 1.0)[:, None]
    return v


def _hits(v, w, d, n, gap, reach, allowed):
    """The (N, M) pairs whose robot is on course to hit the opponent (closing, and the relative
    motion's line passing within ``reach`` of its centre, or already touching) faster than
    ``allowed`` toward it, and every pair's speed toward the opponent."""
    rel = v[:, None, :] - w[None, :, :]                                  # (N, M, 2)
    closing = (rel * n).sum(axis=2)
    speed = np.maximum(np.hypot(rel[..., 0], rel[..., 1]), 1e-9)
    lateral = np.abs(rel[..., 0] * d[..., 1] - rel[..., 1] * d[..., 0]) / speed
    toward = (v[:, None, :] * n).sum(axis=2)
    hit = (closing > 0.0) & ((lateral < reach) | (gap <= 0.0)) & (toward > allowed)
    return hit, toward
