"""Compiled (numba) inner loop of the wheel drive: the implicit motor + traction step of every
robot with its slip passes, and the frame rotations around it (docs/sim.md, "Compiled drive
step").

Per robot, in compiled code: y = z · T[set] (the precomputed linear map of ``sim.drive``, one
sum per output in input order), wheels over μN clamped and the product repeated until the
slipping set stops growing. numpy's ``vecmat`` did the same products through BLAS, whose
summation order (blocked, fused multiply-add on some CPUs) depends on the CPU; a plain ordered
sum rounds the same on every machine. Imported lazily (``sim.jit``); compiled once and cached
on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from core.jit import JIT_OPTIONS

_JIT = JIT_OPTIONS
_F1, _F2, _F3 = (types.Array(types.float64, d, "C") for d in (1, 2, 3))
_RO_F2, _RO_F3 = (types.Array(types.float64, d, "C", readonly=True) for d in (2, 3))
_B2 = types.Array(types.boolean, 2, "C")
_f8, _i8 = types.float64, types.int64


@njit((_F2, _i8, _RO_F3, _i8, _i8, _F1), **_JIT)
def _product(z, j, maps, row, n_in, acc):
    """y = z[j, :n_in] · maps[row, :n_in] into ``acc``: each output the sum over the inputs in
    their order (all outputs advance together, along the map's contiguous rows)."""
    acc[:] = 0.0
    for m in range(n_in):
        zm = z[j, m]
        for p in range(acc.size):
            acc[p] += zm * maps[row, m, p]


@njit(_i8(_i8, _F2, _RO_F2, _RO_F3, _f8, _F2, _B2, _F1), **_JIT)
def _robot(j, z, pwm, maps, f_max, y, slipping, acc):
    """One robot's drive step (row j): z = [ω, PWM, q, F_clamped] in, y = [wrench, traction,
    new ω] out, ω updated; its number of slipping wheels. ``acc``: scratch of y's width."""
    k = pwm.shape[1]
    n_in, n_out = z.shape[1], y.shape[1]
    for i in range(k):
        z[j, k + i] = pwm[j, i]
    _product(z, j, maps, j << k, 2 * k + 3, acc)   # no slip: its clamped-force rows are zero
    for p in range(n_out):
        y[j, p] = acc[p]
    count = 0
    for i in range(k):
        slip = abs(y[j, 3 + i]) > f_max
        slipping[j, i] = slip
        count += slip
    if count:
        # Wheels over the limit are clamped with the sign they went over with; those already
        # clamped come back as exactly ±μN, so they stay in the set (≥). The set only grows:
        # it is complete when its count stays.
        for _ in range(k):
            code = 0
            for i in range(k):
                z[j, 2 * k + 3 + i] = math.copysign(f_max, y[j, 3 + i])
                if slipping[j, i]:
                    code |= 1 << i
            _product(z, j, maps, (j << k) | code, n_in, acc)
            for p in range(n_out):
                y[j, p] = acc[p]
            grown = 0
            for i in range(k):
                slip = abs(y[j, 3 + i]) >= f_max
                slipping[j, i] = slip
                grown += slip
            if grown == count:
                break
            count = grown
    for i in range(k):
        z[j, i] = y[j, 3 + k + i]
    return count


@njit(_i8(_F2, _RO_F2, _RO_F3, _f8, _F2, _B2), **_JIT)
def drive_step(z, pwm, maps, f_max, y, slipping):
    """Every robot's drive step with the body velocities already in z; slipping wheels in all."""
    acc = np.empty(y.shape[1])
    total = 0
    for j in range(z.shape[0]):
        total += _robot(j, z, pwm, maps, f_max, y, slipping, acc)
    return total


@njit(_i8(_RO_F2, _F2, _RO_F2, _RO_F3, _f8, _F2, _B2, _F2, _F2), **_JIT)
def drive_step_field(state, z, pwm, maps, f_max, y, slipping, rot, wrench):
    """Every robot's drive step from its body state (rows angle, x, y, vx, vy, ω in the field
    frame, as ``sim.batch`` reads them): the velocity rotated into the robot frame, the step,
    the wrench rotated back into ``wrench`` (fx, fy, torque); cos θ and sin θ left in ``rot``
    (n, 2). Slipping wheels in all."""
    k = pwm.shape[1]
    n = z.shape[0]
    if (state.shape[0] != n or state.shape[1] < 6 or rot.shape[0] != n or rot.shape[1] < 2
            or wrench.shape[0] != n or wrench.shape[1] < 3):
        raise ValueError("drive_step_field: state (n, 6), rot (n, 2), wrench (n, 3) for n robots")
    acc = np.empty(y.shape[1])
    total = 0
    for j in range(n):
        c, s = math.cos(state[j, 0]), math.sin(state[j, 0])
        rot[j, 0], rot[j, 1] = c, s
        vx, vy = state[j, 3], state[j, 4]
        z[j, 2 * k] = c * vx + s * vy
        z[j, 2 * k + 1] = c * vy - s * vx
        z[j, 2 * k + 2] = state[j, 5]
        total += _robot(j, z, pwm, maps, f_max, y, slipping, acc)
        fx, fy = y[j, 0], y[j, 1]
        wrench[j, 0] = c * fx - s * fy
        wrench[j, 1] = s * fx + c * fy
        wrench[j, 2] = y[j, 2]
    return total
