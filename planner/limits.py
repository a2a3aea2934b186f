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
from planner.jit import kernels
from planner.segments import Segments
from planner.solver import RuckigSolver

_PSI_MIN = 1e-3
#: The smallest and largest share of the speed, accel and jerk limits an axis gets (sin, cos ψ
#: of the split angle ψ kept from 0 and π/2 by _PSI_MIN).
SHARE_MIN, SHARE_MAX = math.sin(_PSI_MIN), math.cos(_PSI_MIN)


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
    spd, acc, brk, jrk = (np.asarray(x, dtype=float).reshape(-1) for x in (speed, accel,
                                                                          brake, jerk))
    disp = np.asarray(disp, dtype=float)
    rows = kernels().split_rows(np.zeros_like(disp), np.asarray(v0, dtype=float),
                                np.asarray(a0, dtype=float), np.arange(len(disp)), disp, spd,
                                acc, brk, jrk, SHARE_MIN, SHARE_MAX)
    return AxisLimits(v0=rows[1], vmax=rows[4], amax=rows[5], amin=rows[6], jmax=rows[7],
                      a0=rows[2], share=rows[8])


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


def solve_segments(solver: RuckigSolver, p0, v0, a0, goal, lim: Limits2D,
                   rows=None) -> Segments:
    """Time-optimal direct translations (M) from (p0, v0, a0) to rest at ``goal`` (M, 2)
    (float64 arrays), split limits (the split and the Ruckig inputs in one compiled call).
    With ``rows`` (M,) row i starts from robot ``rows[i]``'s state and limits (``p0`` … (N,
    2), ``lim`` (N)), else from the i-th."""
    c = lim.columns
    index = np.arange(len(goal)) if rows is None else np.asarray(rows, np.int64)
    inputs = kernels().split_rows(p0, v0, a0, index, goal, c[0, :, 0], c[1, :, 0], c[2, :, 0],
                                  c[3, :, 0], SHARE_MIN, SHARE_MAX)
    return solver.solve_rows(inputs[:8])
