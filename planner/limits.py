"""The 2-D limit split of translation problems and θ's short way round.

Ruckig's limits are per axis. With a split angle ψ the axis limits are L·cos ψ (x) and L·sin ψ (y)
for speed, jerk, acceleration toward the goal (``max_accel``) and acceleration away from it
(``max_brake``); since cos² + sin² = 1 any motion inside that box keeps |v| ≤ V, |a| ≤ max(A, B)
and the acceleration along the box diagonal ≤ A, in every direction. ψ is the direction of the
displacement, clamped so the current velocity and acceleration fit inside the box (and the velocity
cannot overshoot it under the jerk limit); see docs/planner.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.geometry import angle_diff
from planner.segments import Segments
from planner.solver import RuckigSolver

_PSI_MIN = 1e-3
_C_MIN, _C_MAX = math.sin(_PSI_MIN), math.cos(_PSI_MIN)


@dataclass(frozen=True)
class AxisLimits:
    """Per-axis Ruckig limits (M, 2) for x and y, and the start velocity and acceleration made to
    fit them (velocity only by rounding; acceleration as ``split_limits`` says)."""

    v0: np.ndarray
    vmax: np.ndarray
    amax: np.ndarray
    amin: np.ndarray
    jmax: np.ndarray
    a0: np.ndarray
    share: np.ndarray


def split_limits(disp, v0, a0, speed, accel, brake, jerk) -> AxisLimits:
    """Per-axis limits for 2-D motion with displacement ``disp`` (M, 2) from state (v0, a0).

    ``speed``, ``accel``, ``brake``, ``jerk`` are 2-D limits, (M,) or scalars. With c = cos ψ,
    s = sin ψ the axis limits are L·c and L·s. ψ is the displacement's direction, clamped into the
    interval where the start state fits the box: |a0| within the accelerating or braking side, and
    the velocity unable to overshoot when its acceleration is ramped to zero at the jerk limit,
    i.e. share f ≥ (σ|v| + √(v² + 2V·a²/J)) / 2V (σ = +1 if a speeds up, −1 if it slows) and
    f ≥ |v|/V. Velocity has priority: if v0 and a0 cannot both fit, only v0 is fitted and a0 is
    clipped into the box (velocity stays continuous); if |v0| exceeds ``speed``, ψ follows v0 so
    Ruckig brakes along a straight line.
    """
    spd, acc, brk, jrk = (np.asarray(x, dtype=float).reshape(-1, 1)
                          for x in (speed, accel, brake, jerk))
    return _split(disp, v0, a0, spd, acc, brk, jrk)


def _split(disp, v0, a0, spd, acc, brk, jrk) -> AxisLimits:
    """``split_limits`` with the limits as columns (M, 1) or (1, 1)."""
    disp = np.asarray(disp, dtype=float)
    v0 = np.asarray(v0, dtype=float)
    a0 = np.asarray(a0, dtype=float)
    toward_pos = disp >= 0.0
    up_lim = np.where(toward_pos, acc, brk)                          # toward +axis
    down_lim = np.where(toward_pos, brk, acc)                        # toward -axis
    av, aa = np.abs(v0), np.abs(a0)
    nv = av / spd
    side = np.where(a0 >= 0.0, up_lim, down_lim)
    root = np.sqrt(v0 * v0 + 2.0 * spd * a0 * a0 / jrk)
    need = np.maximum(np.maximum(aa / side, nv),
                      (np.where(a0 * v0 > 0.0, av, -av) + root) / (2.0 * spd))
    c_lo = need[:, 0]
    c_hi = np.sqrt(np.maximum(1.0 - need[:, 1] ** 2, 0.0))
    ok = (need[:, 1] <= 1.0) & (c_lo <= c_hi)
    all_ok = bool(ok.all())
    if not all_ok:
        vel_ok = nv[:, 0] ** 2 + nv[:, 1] ** 2 <= 1.0
        c_lo = np.where(ok, c_lo, nv[:, 0])
        c_hi = np.where(ok, c_hi, np.sqrt(np.maximum(1.0 - nv[:, 1] ** 2, 0.0)))
    dist = np.hypot(disp[:, 0], disp[:, 1])
    v_abs = np.hypot(v0[:, 0], v0[:, 1])
    c_vel = np.where(v_abs > 1e-9, av[:, 0] / np.maximum(v_abs, 1e-12), math.sqrt(0.5))
    c_des = np.where(dist > 1e-9, np.abs(disp[:, 0]) / np.maximum(dist, 1e-12), c_vel)
    c = np.minimum(np.maximum(c_des, c_lo), np.maximum(c_lo, c_hi))
    if not all_ok:
        over = ~ok & ~vel_ok
        c = np.where(over, c_vel, c)
    share = np.empty_like(disp)
    share[:, 0] = np.minimum(np.maximum(c, _C_MIN), _C_MAX)
    share[:, 1] = np.sqrt(1.0 - share[:, 0] * share[:, 0])
    vmax = spd * share
    jmax = jrk * share
    up = up_lim * share
    down = down_lim * share
    a_fit = np.minimum(np.maximum(a0, -down), up)
    cut = a_fit * v0 > 0.0
    if not all_ok:
        cut &= ~over[:, None]
    if cut.any():
        a_cap = np.sqrt(2.0 * jmax * np.maximum(vmax - av, 0.0))
        a_fit = np.where(cut, np.minimum(np.maximum(a_fit, -a_cap), a_cap), a_fit)
    v_fit = np.where(av <= vmax * (1.0 + 1e-9), np.minimum(np.maximum(v0, -vmax), vmax), v0)
    return AxisLimits(v0=v_fit, vmax=vmax, amax=up, amin=-down, jmax=jmax, a0=a_fit,
                      share=share)


def brake_limits(v0, a0, decel, jerk):
    """Per-axis (decel (M, 2), jerk (M, 2), a0 fitted (M, 2)) for a stop along the velocity:
    the box is aligned with v0 so braking stays on a straight line with |a| ≤ ``decel``."""
    v0 = np.asarray(v0, dtype=float)
    psi = np.clip(np.arctan2(np.abs(v0[:, 1]), np.abs(v0[:, 0])), _PSI_MIN,
                  np.pi / 2 - _PSI_MIN)
    share = np.stack([np.cos(psi), np.sin(psi)], axis=1)
    amax = decel * share
    return amax, jerk * share, np.clip(np.asarray(a0, dtype=float), -amax, amax)


def unwrap_target(theta0_rad, goal_rad):
    """Goal angle expressed next to θ0 so that θ takes the short way round (|Δ| ≤ π)."""
    return np.asarray(theta0_rad) + angle_diff(goal_rad, theta0_rad)


class Limits2D:
    """2-D translation limits per robot (N,): speed, accelerating, braking, jerk, held as
    ``columns`` (4, N, 1), the form ``split_limits`` computes with."""

    __slots__ = ("columns",)

    def __init__(self, speed, accel, brake, jerk) -> None:
        self.columns = np.array((speed, accel, brake, jerk), dtype=float)[..., None]

    speed = property(lambda self: self.columns[0, :, 0])
    accel = property(lambda self: self.columns[1, :, 0])
    brake = property(lambda self: self.columns[2, :, 0])
    jerk = property(lambda self: self.columns[3, :, 0])

    def take(self, index) -> Limits2D:
        out = object.__new__(Limits2D)
        out.columns = self.columns[:, index]
        return out


def solve_segments(solver: RuckigSolver, p0, v0, a0, goal, lim: Limits2D) -> Segments:
    """Time-optimal direct translations (M) from (p0, v0, a0) to rest at ``goal``, split limits."""
    ax = _split(goal - p0, v0, a0, *lim.columns)
    return solver.solve(p0, ax.v0, ax.a0, goal, ax.vmax, ax.amax, ax.amin, ax.jmax)
