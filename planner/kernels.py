"""Compiled (numba) inner loops of the planner tick: the 2-D limit split, sampling of
constant-jerk segments, speed bounds and the collision check of moving points.

Each kernel does, row by row in compiled code, exactly the arithmetic of the numpy form it
replaces (same operations in the same order, no fast-math), so the results are equal to the
last bit; what it saves is the call overhead of the dozens of numpy calls on arrays of 10–40
rows (docs/planner.md, "Compiled kernels"). Imported lazily (``planner.jit``) so that only a
process that plans pays numba's import; compiled once and cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from control.kinematics import HUGE_BODY_VEL
from core.jit import JIT_OPTIONS

_JIT = JIT_OPTIONS
# explicit signatures of any memory layout ("A"), inputs read-only (writable arrays convert):
# one compiled version per kernel, loaded from the cache when this module is imported, whatever
# views the callers pass
def _array(dtype, ndim: int, readonly: bool = True):
    return types.Array(dtype, ndim, "A", readonly=readonly)


_F1, _F2, _F3, _F4 = (_array(types.float64, d) for d in (1, 2, 3, 4))
_I1 = _array(types.int64, 1)
_B1, _B2 = _array(types.boolean, 1), _array(types.boolean, 2)
_OUT_I1, _OUT_B1 = _array(types.int64, 1, False), _array(types.boolean, 1, False)
_OUT_F1, _OUT_F2, _OUT_F3 = (_array(types.float64, d, False) for d in (1, 2, 3))
_f8, _i8, _b1 = types.float64, types.int64, types.boolean
#: ``split_rows`` cruising (|v0| from ``_CRUISE_FRAC`` to ``_CRUISE_OVER`` of the speed limit,
#: the upper end for rounding and a reference held at the limit, not a limit that dropped): where
#: the split that fits v0 leaves an axis under ``_STARVED`` of the share the displacement asks,
#: ψ moves ``_TURN_BLEND`` of the way toward the displacement (see its docstring)
_CRUISE_FRAC = 0.97
_CRUISE_OVER = 1.02
_STARVED = 0.5
_TURN_BLEND = 0.3


@njit(**_JIT)
def _split_row(out, i, p0, v0, a0, r, g0, g1, spd, acc, brk, jrk, lr, c_min, c_max, work):
    """``split_rows``' row ``i`` of ``out``: from the state ``p0``, ``v0``, ``a0`` [r] to
    (``g0``, ``g1``) within the limits of robot ``lr`` (``work``: (4, 2) scratch)."""
    share = out[8]
    up_l, down_l, need, nv = work[0], work[1], work[2], work[3]
    s_ = spd[lr if spd.shape[0] > 1 else 0]
    ac = acc[lr if acc.shape[0] > 1 else 0]
    br = brk[lr if brk.shape[0] > 1 else 0]
    jr = jrk[lr if jrk.shape[0] > 1 else 0]
    d0 = g0 - p0[r, 0]
    d1 = g1 - p0[r, 1]
    for j in range(2):
        dj = d0 if j == 0 else d1
        if dj >= 0.0:
            up_l[j], down_l[j] = ac, br
        else:
            up_l[j], down_l[j] = br, ac
        vj, aj = v0[r, j], a0[r, j]
        av, aa = abs(vj), abs(aj)
        nv[j] = av / s_
        side = up_l[j] if aj >= 0.0 else down_l[j]
        root = math.sqrt(vj * vj + 2.0 * s_ * aj * aj / jr)
        lead = (av if aj * vj > 0.0 else -av)
        need[j] = max(max(aa / side, nv[j]), (lead + root) / (2.0 * s_))
    c_lo = need[0]
    c_hi = math.sqrt(max(1.0 - need[1] * need[1], 0.0))
    ok = (need[1] <= 1.0) and (c_lo <= c_hi)
    over = False
    if not ok:
        vel_ok = nv[0] * nv[0] + nv[1] * nv[1] <= 1.0
        c_lo = nv[0]
        c_hi = math.sqrt(max(1.0 - nv[1] * nv[1], 0.0))
        over = not vel_ok
    dist = math.hypot(d0, d1)
    v_abs = math.hypot(v0[r, 0], v0[r, 1])
    c_vel = abs(v0[r, 0]) / max(v_abs, 1e-12) if v_abs > 1e-9 else math.sqrt(0.5)
    c_des = abs(d0) / max(dist, 1e-12) if dist > 1e-9 else c_vel
    c = min(max(c_des, c_lo), max(c_lo, c_hi))
    if over:
        c = c_vel
    s_des = math.sqrt(max(1.0 - c_des * c_des, 0.0))
    starved = (c < _STARVED * c_des) or (math.sqrt(max(1.0 - c * c, 0.0)) < _STARVED * s_des)
    if starved and _CRUISE_FRAC * s_ <= v_abs <= _CRUISE_OVER * s_:
        c += _TURN_BLEND * (c_des - c)
    sh0 = min(max(c, c_min), c_max)
    share[i, 0] = sh0
    share[i, 1] = math.sqrt(1.0 - sh0 * sh0)
    for j in range(2):
        f = share[i, j]
        vj = v0[r, j]
        av = abs(vj)
        vmax = s_ * f
        jmax = jr * f
        up = up_l[j] * f
        down = down_l[j] * f
        a_fit = min(max(a0[r, j], -down), up)
        if a_fit * vj > 0.0 and not over:
            a_cap = math.sqrt(2.0 * jmax * max(vmax - av, 0.0))
            a_fit = min(max(a_fit, -a_cap), a_cap)
        v_fit = min(max(vj, -vmax), vmax) if av <= vmax * (1.0 + 1e-9) else vj
        out[0, i, j] = p0[r, j]
        out[1, i, j] = v_fit
        out[2, i, j] = a_fit
        out[3, i, j] = g0 if j == 0 else g1
        out[4, i, j] = vmax
        out[5, i, j] = up
        out[6, i, j] = -down
        out[7, i, j] = jmax


@njit((_F2, _F2, _F2, _I1, _F2, _F1, _F1, _F1, _F1, _f8, _f8), **_JIT)
def split_rows(p0, v0, a0, rows, goal, spd, acc, brk, jrk, c_min, c_max):
    """``planner.limits.split_limits`` for M rows, and the Ruckig inputs in one array.

    Row i starts from the state ``p0``, ``v0``, ``a0`` (N, 2) of robot ``rows[i]`` (M,) and
    goes to ``goal[i]`` (M, 2) within that robot's limits (N,) (or the one limit, (1,)).
    Returns (9, M, 2): p0, fitted v0, fitted a0, goal, vmax, amax, amin, jmax (the order of
    ``RuckigSolver.solve``'s arguments), then the shares.

    Cruising (|v0| ≈ V) the only box that fits v0 is the one aligned with it: for travel along
    x, sin ψ = 0.001, and a goal off that line took Ruckig ~100 s on the other axis, so the
    robot ran on straight at full speed, tick after tick (the next reference had the same
    state). There, when the fitted split leaves an axis under ``_STARVED`` of the share the
    displacement asks, ψ moves ``_TURN_BLEND`` of the way toward the displacement and Ruckig
    brakes the axis whose velocity no longer fits (the speed may pass V by < 1 % for that
    moment). Elsewhere the fitted split is kept: moved in every clamped case, detours around a
    defense area got 14–23 % slower. Far above V (the limit dropped, e.g. STOP) the brake
    stays straight.
    """
    m = rows.shape[0]
    out = np.empty((9, m, 2))
    work = np.empty((4, 2))
    for i in range(m):
        r = rows[i]
        _split_row(out, i, p0, v0, a0, r, goal[i, 0], goal[i, 1], spd, acc, brk, jrk, r,
                   c_min, c_max, work)
    return out


@njit((_F2, _F2, _F2, _I1, _F2, _I1, _F2, _F1, _F1, _F1, _F1, _f8, _f8), **_JIT)
def split_pairs(p0, v0, a0, fresh, goal, c_owner, c_point, spd, acc, brk, jrk, c_min, c_max):
    """``split_rows`` of the avoider's batch: robots ``fresh`` (F,) to their ``goal`` rows
    (N, 2), then candidates' robots ``c_owner`` (C,) to their sub-destinations ``c_point``
    (C, 2), each from its robot's state within its limits (9, F + C, 2)."""
    n_f, c_n = fresh.shape[0], c_owner.shape[0]
    out = np.empty((9, n_f + c_n, 2))
    work = np.empty((4, 2))
    for i in range(n_f):
        r = fresh[i]
        _split_row(out, i, p0, v0, a0, r, goal[r, 0], goal[r, 1], spd, acc, brk, jrk, r,
                   c_min, c_max, work)
    for c in range(c_n):
        r = c_owner[c]
        _split_row(out, n_f + c, p0, v0, a0, r, c_point[c, 0], c_point[c, 1], spd, acc, brk,
                   jrk, r, c_min, c_max, work)
    return out


@njit((_F2, _i8), **_JIT)
def profile_segments(raw, d):
    """Segment data (5, M, D, 10) of Ruckig profiles ``raw`` (M, D·38 + 1: per DoF the 7 phase
    durations, position, velocity, acceleration at the 8 phase boundaries, the 7 jerks; then
    the problem's duration), without brake pre-phases (``planner.solver._segments`` adds
    those): 2 empty brake segments, the 7 phases from their cumulated start times, and a tail
    holding the end state."""
    m = raw.shape[0]
    coef = np.zeros((5, m, d, 10))
    for i in range(m):
        for q in range(d):
            o = 38 * q
            t = 0.0
            for n in range(7):
                t += raw[i, o + n]
                coef[0, i, q, 3 + n] = t
                coef[4, i, q, 2 + n] = raw[i, o + 31 + n]
            for n in range(8):
                coef[1, i, q, 2 + n] = raw[i, o + 7 + n]
                coef[2, i, q, 2 + n] = raw[i, o + 15 + n]
                coef[3, i, q, 2 + n] = raw[i, o + 23 + n]
    return coef


@njit(_i8(_F1, _f8, _i8), **_JIT)
def _find(starts, t, s):
    """Index of the last of ``s`` non-decreasing ``starts`` at or before ``t`` (at least 0)."""
    idx = 0
    while idx + 1 < s and starts[idx + 1] <= t:
        idx += 1
    return idx


@njit(**_JIT)
def _sample_into(coef, t, derivatives, pos, vel, acc, q0):
    """Write the samples of ``coef`` (5, M, D, S) at sorted times ``t`` (K,) into DoFs
    q0..q0 + D of ``pos`` (and with ``derivatives`` ``vel``, ``acc``) (M, K, ·)."""
    _, m, d, s = coef.shape
    k = t.shape[0]
    for i in range(m):
        for q in range(d):
            idx = 0
            for n in range(k):
                tn = t[n]
                while idx + 1 < s and coef[0, i, q, idx + 1] <= tn:
                    idx += 1
                dt = tn - coef[0, i, q, idx]
                p0 = coef[1, i, q, idx]
                v0 = coef[2, i, q, idx]
                a0 = coef[3, i, q, idx]
                j = coef[4, i, q, idx]
                pos[i, n, q0 + q] = p0 + dt * (v0 + dt * (a0 * 0.5 + dt * j * (1.0 / 6.0)))
                if derivatives:
                    a = a0 + dt * j
                    acc[i, n, q0 + q] = a
                    vel[i, n, q0 + q] = v0 + dt * (a0 + a) * 0.5


@njit((_F4, _F1, _b1), **_JIT)
def sample(coef, t, derivatives):
    """Positions (and with ``derivatives`` velocities and accelerations) (M, K, D) of the
    ``Segments`` ``coef`` (5, M, D, S) at sorted times ``t`` (K,), stacked in one array
    (1 or 3, M, K, D)."""
    _, m, d, _ = coef.shape
    k = t.shape[0]
    out = np.empty((3 if derivatives else 1, m, k, d))
    pos = out[0]
    vel = out[1] if derivatives else pos
    acc = out[2] if derivatives else pos
    _sample_into(coef, t, derivatives, pos, vel, acc, 0)
    return out


@njit((_F4, _F4, _F1), **_JIT)
def sample_pose(xy, theta, t):
    """Pose, velocity, acceleration (M, K, 3), stacked (3, M, K, 3), of translation plans
    ``xy`` (5, M, 2, S) and rotation plans ``theta`` (5, M, 1, S') at sorted times ``t``
    (K,)."""
    m = xy.shape[1]
    k = t.shape[0]
    out = np.empty((3, m, k, 3))                       # one array to return
    pos, vel, acc = out[0], out[1], out[2]
    _sample_into(xy, t, True, pos, vel, acc, 0)
    _sample_into(theta, t, True, pos, vel, acc, 2)
    return out


@njit(**_JIT)
def _put_rows(coef, dst, part, src):
    """Copy segment data ``part``'s rows ``src`` into ``coef``'s rows ``dst`` (both (R,)),
    padding the segments ``part`` lacks (starting at +inf, zero state)."""
    _, _, d, s = coef.shape
    have = part.shape[3]
    for r in range(dst.shape[0]):
        i, k = dst[r], src[r]
        for q in range(d):
            for n in range(s):
                if n < have:
                    for c in range(5):
                        coef[c, i, q, n] = part[c, k, q, n]
                else:
                    coef[0, i, q, n] = np.inf
                    for c in range(1, 5):
                        coef[c, i, q, n] = 0.0


@njit((_F4, _F1, _F1, _I1, _F4, _F1, _F1, _F4, _F1, _F1, _f8), **_JIT)
def replace_rows(coef, peak, duration, rows, other, other_peak, other_duration, extra,
                 extra_peak, extra_duration, shift_s):
    """``planner.segments.Plan.replaced``: plans (``coef`` (5, M, D, S), speed bounds and
    durations (M,)), shifted ``shift_s`` into them (``Segments.shifted``; none when 0), with
    rows ``rows`` (R,) replaced by ``other``'s (R), followed by ``extra``'s (X, none when it
    has no rows), in one buffer of the most segments; speed bounds and durations stacked
    (2, M + X)."""
    _, m, d, s0 = coef.shape
    x = extra.shape[1]
    s = max(s0, other.shape[3])
    if x:
        s = max(s, extra.shape[3])
    out = np.empty((5, m + x, d, s))
    bounds = np.empty((2, m + x))
    out_peak, out_dur = bounds[0], bounds[1]
    _put_rows(out, np.arange(m), coef, np.arange(m))
    out_peak[:m] = peak
    out_dur[:m] = duration
    if shift_s != 0.0:
        for i in range(m):
            for q in range(d):
                for n in range(s0):
                    out[0, i, q, n] -= shift_s
            v = out_dur[i] - shift_s
            out_dur[i] = v if (v >= 0.0 or math.isnan(v)) else 0.0   # np.maximum(v, 0.0)
    r = rows.shape[0]
    _put_rows(out, rows, other, np.arange(r))
    for k in range(r):
        out_peak[rows[k]] = other_peak[k]
        out_dur[rows[k]] = other_duration[k]
    if x:
        _put_rows(out, np.arange(m, m + x), extra, np.arange(x))
        out_peak[m:] = extra_peak
        out_dur[m:] = extra_duration
    return out, bounds


@njit((_F4, _F1, _F1, _I1), **_JIT)
def take_rows(coef, peak, duration, index):
    """``planner.segments.Plan.take`` of indices ``index`` (R,) (negative ones count from the
    end, as numpy's): rows of plans ``coef`` (5, M, D, S) and their speed bounds and durations
    (M,), stacked (2, R); IndexError for an index out of range."""
    _, m, d, s = coef.shape
    r_n = index.shape[0]
    out = np.empty((5, r_n, d, s))
    bounds = np.empty((2, r_n))
    for r in range(r_n):
        i = index[r]
        if i < -m or i >= m:
            raise IndexError("Plan.take: index out of range")
        if i < 0:
            i += m
        for c in range(5):
            for q in range(d):
                for n in range(s):
                    out[c, r, q, n] = coef[c, i, q, n]
        bounds[0, r] = peak[i]
        bounds[1, r] = duration[i]
    return out, bounds


@njit((_F4, _F1), **_JIT)
def state_at(coef, t):
    """Position, velocity, acceleration (M, D) of each trajectory of ``coef`` at its own time
    ``t`` (M,)."""
    _, m, d, s = coef.shape
    pos = np.empty((m, d))
    vel = np.empty((m, d))
    acc = np.empty((m, d))
    for i in range(m):
        for q in range(d):
            idx = _find(coef[0, i, q], t[i], s)
            dt = t[i] - coef[0, i, q, idx]
            p0 = coef[1, i, q, idx]
            v0 = coef[2, i, q, idx]
            a0 = coef[3, i, q, idx]
            j = coef[4, i, q, idx]
            a = a0 + dt * j
            acc[i, q] = a
            vel[i, q] = v0 + dt * (a0 + a) * 0.5
            pos[i, q] = p0 + dt * (v0 + dt * (a0 * 0.5 + dt * j * (1.0 / 6.0)))
    return pos, vel, acc


@njit((_F4,), **_JIT)
def peak_speed(coef):
    """``Segments.peak_speed``: per trajectory the per-axis speed peaks combined (M,)."""
    _, m, d, s = coef.shape
    out = np.empty(m)
    for i in range(m):
        total = 0.0
        for q in range(d):
            peak = 0.0
            for n in range(s):
                v = coef[2, i, q, n]
                a = coef[3, i, q, n]
                j = coef[4, i, q, n]
                seg_len = coef[0, i, q, n + 1] - coef[0, i, q, n] if n + 1 < s else 0.0
                tau = 0.0
                if j != 0.0:
                    tau = -a / j
                    if not (tau > 0.0 and tau < seg_len):
                        tau = 0.0
                v_int = v + tau * (a + tau * j * 0.5)
                peak = max(peak, max(abs(v), abs(v_int)))
            total += peak * peak
        out[i] = math.sqrt(total)
    return out


@njit(_f8(_f8, _f8), **_JIT)
def _np_min(a, b):
    """``np.minimum`` of two floats: NaN if either is."""
    if math.isnan(a) or math.isnan(b):
        return math.nan
    return a if a < b else b


@njit(_f8(_f8, _f8), **_JIT)
def _np_max(a, b):
    """``np.maximum`` of two floats: NaN if either is."""
    if math.isnan(a) or math.isnan(b):
        return math.nan
    return a if a > b else b


@njit((_F4, _F1, _i8, _F1, _F1), **_JIT)
def leg_switch(coef, duration, n_direct, switch_frac, switch_s):
    """``planner.avoid.Avoider._two_legs``' switch to the goal: the first legs are rows
    ``n_direct``.. of ``coef`` (5, M, D, S) (durations ``duration`` (M,)); candidate c switches
    at ``switch_frac`` [c] of its leg's duration, or where that is NaN at ``switch_s`` [c] s
    (at most the leg's duration). The switch times (C,) and each leg's position, velocity and
    acceleration there (``state_at``), stacked (3, C, D)."""
    c_n = switch_frac.shape[0]
    switch = np.empty(c_n)
    for c in range(c_n):
        d1 = duration[n_direct + c]
        f = switch_frac[c]
        switch[c] = _np_min(switch_s[c], d1) if math.isnan(f) else f * d1
    pos, vel, acc = state_at(coef[:, n_direct:], switch)
    states = np.empty((3, c_n, coef.shape[2]))
    states[0] = pos
    states[1] = vel
    states[2] = acc
    return switch, states


@njit((_F4, _F1, _i8, _F1, _F1, _F2, _I1, _F1, _F1, _F1, _F1, _f8, _f8), **_JIT)
def leg2_inputs(coef, duration, n_direct, switch_frac, switch_s, goal, owner, spd, acc, brk,
                jrk, c_min, c_max):
    """``leg_switch`` and the second legs' ``split_rows`` in one call: candidate c goes on
    from its first leg's state at the switch to its robot ``owner`` [c]'s ``goal`` row (N, 2)
    within that robot's limits. The switch times (C,) and the Ruckig inputs (9, C, 2)."""
    switch, states = leg_switch(coef, duration, n_direct, switch_frac, switch_s)
    c_n = owner.shape[0]
    out = np.empty((9, c_n, 2))
    work = np.empty((4, 2))
    pos, vel, acc0 = states[0], states[1], states[2]
    for c in range(c_n):
        r = owner[c]
        _split_row(out, c, pos, vel, acc0, c, goal[r, 0], goal[r, 1], spd, acc, brk, jrk, r,
                   c_min, c_max, work)
    return switch, out


@njit((_F4, _F1, _i8, _F1, _F4, _F1), **_JIT)
def two_leg(first, first_duration, n_direct, switch, leg2, leg2_duration):
    """``planner.segments.Plan.two_leg``: plans of a solved batch ``first`` (5, M, D, S1), its
    first ``n_direct`` rows direct (padding segments that never start), the others followed
    until ``switch`` (M − n_direct,) and then ``leg2`` (5, ·, D, S2), laid end to end; their
    segment data, and durations and speed bounds (``peak_speed`` of each leg, the larger of
    the two) stacked (2, M)."""
    _, m, d, s1 = first.shape
    s2 = leg2.shape[3]
    coef = np.zeros((5, m, d, s1 + s2))
    bounds = np.empty((2, m))
    duration, peak = bounds[0], bounds[1]
    duration[:] = first_duration
    peak[:] = peak_speed(first)
    peak2 = peak_speed(leg2)
    for i in range(m):
        for q in range(d):
            for n in range(s1):
                for k in range(5):
                    coef[k, i, q, n] = first[k, i, q, n]
            if i < n_direct:
                for n in range(s1, s1 + s2):
                    coef[0, i, q, n] = np.inf
                continue
            c = i - n_direct
            sw = switch[c]
            for n in range(s1):
                coef[0, i, q, n] = _np_min(coef[0, i, q, n], sw)
            for n in range(s2):
                for k in range(5):
                    coef[k, i, q, s1 + n] = leg2[k, c, q, n]
                coef[0, i, q, s1 + n] += sw
        if i >= n_direct:
            c = i - n_direct
            duration[i] = switch[c] + leg2_duration[c]
            a, b = peak[i], peak2[c]
            peak[i] = math.nan if math.isnan(a) or math.isnan(b) else max(a, b)
    return coef, bounds


@njit((_F2, _F2, _F1, _f8, _F3, _F1, _f8, _B1, _b1), **_JIT)
def team_paths(pred, pred_vel, t, predict_s, last_xy, grid, since_s, valid, has_last):
    """``planner.motion.MotionPlanner._team_paths``: each robot's position (N, 2, K) at times
    ``t`` (K,) from now: its last plan's samples ``last_xy`` (N, G, 2) at the sample grid
    ``grid`` (G,), taken ``since_s`` ago (linear between samples, held after the last), where
    it has one (``has_last``, not NaN, ``valid``); else from the prediction ``pred`` at
    ``pred_vel`` (N, 3), held after ``predict_s``."""
    n = pred.shape[0]
    k = t.shape[0]
    g = grid.shape[0]
    out = np.empty((n, 2, k))
    for i in range(n):
        known = has_last and valid[i]
        if known:
            for c in range(k):
                when = min(max(since_s + t[c], 0.0), grid[g - 1])
                j = 0
                while j + 1 < g and grid[j + 1] <= when:
                    j += 1
                j = min(j, g - 2)
                w = (when - grid[j]) / (grid[j + 1] - grid[j])
                for q in range(2):
                    out[i, q, c] = last_xy[i, j, q] * (1.0 - w) + last_xy[i, j + 1, q] * w
            known = not math.isnan(out[i, 0, 0])
        if not known:
            for c in range(k):
                tk = min(t[c], predict_s)
                for q in range(2):
                    out[i, q, c] = pred[i, q] + pred_vel[i, q] * tk
    return out


@njit((_F3, _F2, _f8), **_JIT)
def track_bounds(centres, need, radius_m):
    """Reach of tracks ``centres`` (Q, 2, K) with clearances ``need`` (Q, K) for robots of
    radius up to ``radius_m``: lowest and highest (x, y) (Q, 2)."""
    q_n, _, k = centres.shape
    lo = np.empty((q_n, 2))
    hi = np.empty((q_n, 2))
    for q in range(q_n):
        reach = -np.inf
        for c in range(k):
            reach = max(reach, need[q, c])
        reach += radius_m
        for d in range(2):
            a = np.inf
            b = -np.inf
            for c in range(k):
                a = min(a, centres[q, d, c])
                b = max(b, centres[q, d, c])
            lo[q, d] = a - reach
            hi[q, d] = b + reach
    return lo, hi


@njit(**_JIT)
def _span(xy, i, k):
    """Lowest and highest x and y (x_lo, x_hi, y_lo, y_hi) of plan ``i`` of ``xy`` (M, 2, K)
    over its first ``k`` samples."""
    x_lo = x_hi = xy[i, 0, 0]
    y_lo = y_hi = xy[i, 1, 0]
    for n in range(1, k):
        x_lo = min(x_lo, xy[i, 0, n])
        x_hi = max(x_hi, xy[i, 0, n])
        y_lo = min(y_lo, xy[i, 1, n])
        y_hi = max(y_hi, xy[i, 1, n])
    return x_lo, x_hi, y_lo, y_hi


@njit(_i8(_F1, _F1, _b1, _i8, _i8, _f8), **_JIT)
def _first_hit(gap, grow, has_grow, k, none, tol_m):
    """The first of ``k`` samples of ``gap`` that counts as a collision (``none`` if none),
    with the escape rule of ``planner.avoid._hits``: when the first sample is violated, a
    violation counts only once the robot was clear, or where it gets closer (``gap`` plus
    its growing part ``grow`` if ``has_grow`` shrinking by more than ``tol_m``)."""
    if not gap[0] < 0.0:                   # (NaN as numpy's ``gap < 0`` takes it: not violated)
        for n in range(1, k):
            if gap[n] < 0.0:
                return n
        return none
    ever_clear = False
    for n in range(1, k):
        if not gap[n] < 0.0:
            ever_clear = True
            continue
        now = gap[n] + grow[n] if has_grow else gap[n]
        before = gap[n - 1] + grow[n - 1] if has_grow else gap[n - 1]
        if ever_clear or now < before - tol_m:
            return n
    return none


@njit((_F3, _I1, _F1, _F3, _F2, _F2, _b1, _B2, _f8, _OUT_I1, _OUT_B1, _f8), **_JIT)
def track_hits(xy, owner, radius, centres, need, grow, has_grow, mask, radius_max, first,
               inside, tol_m):
    """A moving kind (``planner.obstacles.ObstacleKind.track``) in the collision check of
    ``planner.avoid.first_collision``: plans ``xy`` (M, 2, K) of robots ``owner`` (M,) with
    radii ``radius`` (M,) against tracks ``centres`` (Q, 2, Kq) with clearance ``need``
    (Q, Kq) (its growing part ``grow``, used if ``has_grow``), for the pairs in ``mask``
    (N, Q) whose reach (``track_bounds`` for robots up to ``radius_max``) meets the plan's
    span over the first Kq samples: lowers ``first`` (M,) to each plan's first colliding
    sample (the escape rule of ``planner.avoid._hits``) and marks ``inside`` (M,) the plans
    whose first sample violates one."""
    m, _, k = xy.shape
    q_n, _, kq = centres.shape
    lo, hi = track_bounds(centres, need, radius_max)
    gap = np.empty(kq)
    for i in range(m):
        x_lo, x_hi, y_lo, y_hi = _span(xy, i, kq)
        row = mask[owner[i]]
        r = radius[i]
        for q in range(q_n):
            if not row[q]:
                continue
            if not (x_lo <= hi[q, 0] and x_hi >= lo[q, 0] and y_lo <= hi[q, 1]
                    and y_hi >= lo[q, 1]):
                continue
            for n in range(kq):
                dx = xy[i, 0, n] - centres[q, 0, n]
                dy = xy[i, 1, n] - centres[q, 1, n]
                gap[n] = math.sqrt(dx * dx + dy * dy) - r - need[q, n]
            hit = _first_hit(gap, grow[q], has_grow, kq, k, tol_m)
            if gap[0] < 0.0:
                inside[i] = True
            if hit < first[i]:
                first[i] = hit


@njit((_F2, _f8), **_JIT)
def fast_points(vel, min_speed_sq):
    """Which points (Q,) of velocities ``vel`` (Q, 2) move at least at the speed whose square
    is ``min_speed_sq``: ``vx ** 2 + vy ** 2 >= min_speed_sq`` as numpy computes it."""
    out = np.empty(vel.shape[0], np.bool_)
    for q in range(vel.shape[0]):
        out[q] = vel[q, 0] * vel[q, 0] + vel[q, 1] * vel[q, 1] >= min_speed_sq
    return out


@njit((_F2, _F2, _F1, _B1, _f8, _f8, _f8, _F1), **_JIT)
def circle_tracks(pos, vel, radius, fast, margin_m, growth_mps, predict_s, t):
    """``planner.obstacles.Circles.track``: centres (Q, 2, K) of circles at ``pos`` moving at
    ``vel`` (Q, 2) (held after ``predict_s``) at times ``t`` (K,), the clearance they demand
    (Q, K) and its part growing with time (Q, K) (``growth_mps`` × t for the ``fast`` ones)."""
    q_n = pos.shape[0]
    k = t.shape[0]
    centres = np.empty((q_n, 2, k))
    need = np.empty((q_n, k))
    grow = np.empty((q_n, k))
    for q in range(q_n):
        base = margin_m + radius[q]
        f = 1.0 if fast[q] else 0.0
        for c in range(k):
            tk = min(t[c], predict_s)
            centres[q, 0, c] = pos[q, 0] + vel[q, 0] * tk
            centres[q, 1, c] = pos[q, 1] + vel[q, 1] * tk
            g = growth_mps * t[c] * f
            grow[q, c] = g
            need[q, c] = base + g
    return centres, need, grow


@njit((_F3, _I1, _F1, _F2, _F2, _F1, _B1, _f8, _f8, _f8, _F1, _B2, _f8, _OUT_I1, _OUT_B1,
       _f8), **_JIT)
def circle_hits(xy, owner, radius, pos, vel, circle_radius, fast, margin_m, growth_mps,
                predict_s, t, mask, radius_max, first, inside, tol_m):
    """``track_hits`` of ``planner.obstacles.Circles`` (their ``circle_tracks`` at ``t``) in
    one call."""
    centres, need, grow = circle_tracks(pos, vel, circle_radius, fast, margin_m, growth_mps,
                                        predict_s, t)
    track_hits(xy, owner, radius, centres, need, grow, True, mask, radius_max, first, inside,
               tol_m)


@njit((_F3, _I1, _F1, _F3, _F1, _f8, _i8, _B2, _f8, _OUT_I1, _OUT_B1, _f8), **_JIT)
def path_hits(xy, owner, radius, pos, path_radius, margin_m, kq, mask, radius_max, first,
              inside, tol_m):
    """``track_hits`` of ``planner.obstacles.Paths`` over their first ``kq`` samples ``pos``
    (Q, K, 2), clearance ``margin_m`` + ``path_radius`` (Q,), in one call."""
    q_n = pos.shape[0]
    centres = np.empty((q_n, 2, kq))
    need = np.empty((q_n, kq))
    for q in range(q_n):
        base = margin_m + path_radius[q]
        for n in range(kq):
            centres[q, 0, n] = pos[q, n, 0]
            centres[q, 1, n] = pos[q, n, 1]
            need[q, n] = base
    track_hits(xy, owner, radius, centres, need, need, False, mask, radius_max, first, inside,
               tol_m)


@njit(**_JIT)
def _box_gap(rects, q, x, y):
    """Signed distance of (x, y) to box ``rects[q]`` (x_min, x_max, y_min, y_max), negative
    inside (``planner.obstacles.Boxes.distance``)."""
    ex = max(rects[q, 0] - x, x - rects[q, 1])
    ey = max(rects[q, 2] - y, y - rects[q, 3])
    dx = max(ex, 0.0)
    dy = max(ey, 0.0)
    outside = math.sqrt(dx * dx + dy * dy)
    return outside if outside > 0.0 else max(ex, ey)


@njit((_F2, _I1, _F1, _f8, _F2, _F1, _F2, _B2, _B1), **_JIT)
def rest_depth(p, owner, radius, extra_m, centres, need, rects, mask, resting):
    """How far points ``p`` (P, 2) of robots ``owner`` (P,), radii ``radius`` (P,), lie inside
    the clearance (+ ``extra_m``) of resting obstacles (P, Q): points ``centres`` (Q, 2), or
    boxes ``rects`` (Q, 4) when ``centres`` has no rows, demanding ``need`` (Q,); −inf where a
    robot does not avoid an obstacle (``mask`` (N, Q)) or it does not rest (``resting`` (Q,)).
    Also whether any point lies inside one (``planner.avoid.push_out``)."""
    p_n = p.shape[0]
    q_n = need.shape[0]
    boxes = centres.shape[0] == 0
    depth = np.full((p_n, q_n), -np.inf)
    inside = False
    for i in range(p_n):
        x, y = p[i, 0], p[i, 1]
        for q in range(q_n):
            if not (mask[owner[i], q] and resting[q]):
                continue
            if boxes:
                d = _box_gap(rects, q, x, y)
            else:
                dx = x - centres[q, 0]
                dy = y - centres[q, 1]
                d = math.sqrt(dx * dx + dy * dy)
            over = radius[i] + need[q] + extra_m - d
            depth[i, q] = over
            if over > 0.0:
                inside = True
    return depth, inside


@njit((_F2, _I1, _F1, _f8, _F3, _F1, _f8, _B2), **_JIT)
def path_rest_depth(p, owner, radius, extra_m, pos, path_radius, margin_m, mask):
    """``rest_depth`` of ``planner.obstacles.Paths``: teammates' plans ``pos`` (Q, K, 2) rest
    at their last sample where they moved less than 1 mm over the last step (``Paths.resting``);
    the clearance is ``margin_m`` + ``path_radius`` (Q,)."""
    q_n, k, _ = pos.shape
    centres = np.empty((q_n, 2))
    need = np.empty(q_n)
    resting = np.empty(q_n, np.bool_)
    for q in range(q_n):
        centres[q, 0] = pos[q, k - 1, 0]
        centres[q, 1] = pos[q, k - 1, 1]
        resting[q] = math.hypot(pos[q, k - 1, 0] - pos[q, k - 2, 0],
                                pos[q, k - 1, 1] - pos[q, k - 2, 1]) < 1e-3
        need[q] = margin_m + path_radius[q]
    return rest_depth(p, owner, radius, extra_m, centres, need, np.empty((0, 4)), mask,
                      resting)



@njit((_OUT_F2, _OUT_F2, _I1, _F1, _F2, _f8, _B2), **_JIT)
def keep_in_limits(lo, hi, owner, radius, boxes, margin_m, mask):
    """``planner.obstacles.Obstacles.stand_limits`` of one keep-in kind, in place: raise
    ``lo`` and lower ``hi`` (P, 2), the lowest and highest centre robots ``owner`` (P,) of
    radii ``radius`` (P,) may take, to inside each box ``boxes`` (Q, 4) (x_min, x_max, y_min,
    y_max) less ``margin_m`` that ``mask`` (N, Q) says the robot keeps in."""
    for i in range(owner.shape[0]):
        room = radius[i] + margin_m
        row = mask[owner[i]]
        for q in range(boxes.shape[0]):
            if not row[q]:
                continue
            lo[i, 0] = max(lo[i, 0], boxes[q, 0] + room)
            lo[i, 1] = max(lo[i, 1], boxes[q, 2] + room)
            hi[i, 0] = min(hi[i, 0], boxes[q, 1] - room)
            hi[i, 1] = min(hi[i, 1], boxes[q, 3] - room)


_CIRCLES, _BOXES, _PATHS = 0, 1, 2       # ``push_out`` kind codes (``planner.avoid``)


@njit((_OUT_F2, _I1, _F1, _f8, _i8, _F2, _f8, _B2, _F2, _B2, _I1, _F2, _F1, _B1, _f8, _B2,
       _F2, _F1, _B2, _F3, _F1, _f8, _B2), **_JIT)
def push_out(p, owner, radius, extra_m, passes, k_box, k_margin_m, k_mask, f_boxes, f_mask,
             order, c_pos, c_radius, c_fast, c_margin_m, c_mask, rects, b_margin, b_mask, t_pos,
             t_radius, t_margin_m, t_mask):
    """``planner.avoid.push_out`` in place on points ``p`` (P, 2) of robots ``owner`` (P,),
    radii ``radius`` (P,): the stand limits of the walls (``k_box`` (0 or 1, 4), ``k_margin_m``)
    and the field keep-ins (``f_boxes`` (Q, 4)) as ``keep_in_limits``, then the passes,
    ``_push_passes``'s, for avoided kinds in ``order``
    (codes ``_CIRCLES``, ``_BOXES``, ``_PATHS``, each at most once): circles (``c_*``, resting
    where not fast), boxes (``rects`` (Q, 4), ``b_margin``) and teammates' paths (``t_pos``
    (Q, K, 2), resting where the last step is under 1 mm). Each pass clamps into the limits,
    then kind by kind moves every point out of its deepest violated obstacle (the first of
    equal depths; none if a depth is NaN), as the numpy form does. True when the last pass
    still moved something (the caller's stuck check then runs)."""
    p_n = p.shape[0]
    lo = np.full((p_n, 2), -np.inf)
    hi = np.full((p_n, 2), np.inf)
    room = np.empty(p_n)
    for i in range(p_n):
        room[i] = radius[i] + extra_m
    keep_in_limits(lo, hi, owner, room, k_box, k_margin_m, k_mask)
    keep_in_limits(lo, hi, owner, room, f_boxes, 0.0, f_mask)
    moved = False
    for _ in range(passes):
        moved = False
        for i in range(p_n):
            for a in range(2):
                v = np.minimum(np.maximum(p[i, a], lo[i, a]), hi[i, a])
                if v != p[i, a]:
                    moved = True
                p[i, a] = v
        for code in order:
            if code == _BOXES:
                q_n = rects.shape[0]
            elif code == _CIRCLES:
                q_n = c_pos.shape[0]
            else:
                q_n = t_pos.shape[0]
            # the deepest obstacle of every point first (the depths of this kind all read the
            # points before any of them moves)
            best_q = np.zeros(p_n, np.int64)
            best = np.full(p_n, -np.inf)
            any_in = False
            for i in range(p_n):
                x, y = p[i, 0], p[i, 1]
                for q in range(q_n):
                    if code == _BOXES:
                        if not b_mask[owner[i], q]:
                            continue
                        d = _box_gap(rects, q, x, y)
                        need = b_margin[q]
                    elif code == _CIRCLES:
                        if not c_mask[owner[i], q] or c_fast[q]:
                            continue
                        dx = x - c_pos[q, 0]
                        dy = y - c_pos[q, 1]
                        d = math.sqrt(dx * dx + dy * dy)
                        need = c_margin_m + c_radius[q]
                    else:
                        k = t_pos.shape[1]
                        if not t_mask[owner[i], q] or not (
                                math.hypot(t_pos[q, k - 1, 0] - t_pos[q, k - 2, 0],
                                           t_pos[q, k - 1, 1] - t_pos[q, k - 2, 1]) < 1e-3):
                            continue
                        dx = x - t_pos[q, k - 1, 0]
                        dy = y - t_pos[q, k - 1, 1]
                        d = math.sqrt(dx * dx + dy * dy)
                        need = t_margin_m + t_radius[q]
                    over = radius[i] + need + extra_m - d
                    if over > 0.0:
                        any_in = True
                    if over != over:                    # numpy's argmax stops at a NaN
                        best[i] = over
                        best_q[i] = q
                        break
                    if over > best[i]:
                        best[i] = over
                        best_q[i] = q
            if not any_in:
                continue
            moved = True
            for i in range(p_n):
                if not best[i] > 0.0:
                    continue
                q = best_q[i]
                x, y = p[i, 0], p[i, 1]
                if code == _BOXES:
                    need = radius[i] + b_margin[q] + extra_m
                    box0, box1 = rects[q, 0] - need, rects[q, 1] + need
                    box2, box3 = rects[q, 2] - need, rects[q, 3] + need
                    side = 0
                    low = np.inf
                    for s in range(4):
                        if s == 0:
                            e, blocked = abs(x - box0), box0 < lo[i, 0]
                        elif s == 1:
                            e, blocked = abs(box1 - x), box1 > hi[i, 0]
                        elif s == 2:
                            e, blocked = abs(y - box2), box2 < lo[i, 1]
                        else:
                            e, blocked = abs(box3 - y), box3 > hi[i, 1]
                        v = np.inf if blocked else e
                        if v != v:                      # numpy's argmin stops at a NaN
                            side = s
                            break
                        if v < low:
                            low = v
                            side = s
                    if side == 0:
                        p[i, 0] = box0
                    elif side == 1:
                        p[i, 0] = box1
                    elif side == 2:
                        p[i, 1] = box2
                    else:
                        p[i, 1] = box3
                    continue
                if code == _CIRCLES:
                    cx, cy = c_pos[q, 0], c_pos[q, 1]
                    need = radius[i] + (c_margin_m + c_radius[q]) + extra_m
                else:
                    k = t_pos.shape[1]
                    cx, cy = t_pos[q, k - 1, 0], t_pos[q, k - 1, 1]
                    need = radius[i] + (t_margin_m + t_radius[q]) + extra_m
                dx, dy = x - cx, y - cy
                d = math.sqrt(dx * dx + dy * dy)
                if d > 1e-12:
                    inv = 1.0 / d
                    gx, gy = dx * inv, dy * inv
                else:
                    gx, gy = 1.0, dy * 0.0
                step = need - d
                p[i, 0] = x + step * gx
                p[i, 1] = y + step * gy
        if not moved:
            return False
    return moved


@njit(_OUT_F1(_F2, _I1, _F1, _F2, _f8, _B2, _F2, _B2, _F2, _F1, _B1, _f8, _B2, _F2, _F1, _B2,
              _F3, _F1, _f8, _B2), **_JIT)
def rest_gaps(p, owner, radius, k_box, k_margin_m, k_mask, f_boxes, f_mask, c_pos, c_radius,
              c_fast, c_margin_m, c_mask, rects, b_margin, b_mask, t_pos, t_radius, t_margin_m,
              t_mask):
    """``planner.avoid.clearance`` with ``resting_only``, for the kinds ``push_out`` takes (its
    arguments but the passes and the order): the smallest gap (P,) of points ``p`` (P, 2) of
    robots ``owner`` (P,), radii ``radius`` (P,), to the walls and field keep-ins (distance
    positive inside), the resting circles (not fast, at their centres), the boxes and the
    teammates' paths resting at their last sample; each gap distance − radius − need, the
    numpy form's arithmetic, the minimum NaN if a gap is (``np.minimum``)."""
    p_n = p.shape[0]
    out = np.full(p_n, np.inf)
    k = t_pos.shape[1]
    for i in range(p_n):
        x, y = p[i, 0], p[i, 1]
        o = owner[i]
        r = radius[i]
        gap = out[i]
        for q in range(k_box.shape[0]):
            if k_mask[o, q]:
                d = _np_min(_np_min(x - k_box[q, 0], k_box[q, 1] - x),
                            _np_min(y - k_box[q, 2], k_box[q, 3] - y))
                gap = _np_min(gap, d - r - k_margin_m)
        for q in range(f_boxes.shape[0]):
            if f_mask[o, q]:
                d = _np_min(_np_min(x - f_boxes[q, 0], f_boxes[q, 1] - x),
                            _np_min(y - f_boxes[q, 2], f_boxes[q, 3] - y))
                gap = _np_min(gap, d - r - 0.0)
        for q in range(c_pos.shape[0]):
            if c_mask[o, q] and not c_fast[q]:
                dx = x - c_pos[q, 0]
                dy = y - c_pos[q, 1]
                d = math.sqrt(dx * dx + dy * dy)
                gap = _np_min(gap, d - r - (c_margin_m + c_radius[q]))
        for q in range(rects.shape[0]):
            if b_mask[o, q]:
                gap = _np_min(gap, _box_gap(rects, q, x, y) - r - b_margin[q])
        for q in range(t_pos.shape[0]):
            if t_mask[o, q] and (math.hypot(t_pos[q, k - 1, 0] - t_pos[q, k - 2, 0],
                                            t_pos[q, k - 1, 1] - t_pos[q, k - 2, 1]) < 1e-3):
                dx = x - t_pos[q, k - 1, 0]
                dy = y - t_pos[q, k - 1, 1]
                d = math.sqrt(dx * dx + dy * dy)
                gap = _np_min(gap, d - r - (t_margin_m + t_radius[q]))
        out[i] = gap
    return out


@njit((_F2, _F2, _F2, _I1), **_JIT)
def box_distance(x, y, rects, q):
    """``planner.obstacles.Boxes.distance`` without gradient: signed distance (P, K) of points
    ``x``, ``y`` (P, K) to boxes ``rects[q]`` (P,) (negative inside)."""
    p_n, k = x.shape
    out = np.empty((p_n, k))
    for i in range(p_n):
        x0, x1, y0, y1 = rects[q[i], 0], rects[q[i], 1], rects[q[i], 2], rects[q[i], 3]
        for c in range(k):
            ex = max(x0 - x[i, c], x[i, c] - x1)
            ey = max(y0 - y[i, c], y[i, c] - y1)
            dx = max(ex, 0.0)
            dy = max(ey, 0.0)
            outside = math.sqrt(dx * dx + dy * dy)
            out[i, c] = outside if outside > 0.0 else max(ex, ey)
    return out


@njit((_F3, _I1, _F1, _F2, _F1, _B2, _OUT_I1, _OUT_B1, _f8), **_JIT)
def box_hits(xy, owner, radius, rects, margin, mask, first, inside, tol_m):
    """``planner.obstacles.Boxes`` in the collision check: plans ``xy`` (M, 2, K) of robots
    ``owner`` (M,), radii ``radius`` (M,), against keep-out boxes ``rects`` (Q, 4) with
    ``margin`` (Q,) where ``mask`` (N, Q): lowers ``first`` (M,) to each plan's first
    colliding sample and marks ``inside`` (M,) the plans whose first sample violates one."""
    m, _, k = xy.shape
    gap = np.empty(k)
    none = np.zeros(1)
    for i in range(m):
        row = mask[owner[i]]
        r = radius[i]
        x_lo, x_hi, y_lo, y_hi = _span(xy, i, k)
        for q in range(rects.shape[0]):
            if not row[q]:
                continue
            x0, x1, y0, y1 = rects[q, 0], rects[q, 1], rects[q, 2], rects[q, 3]
            # a plan whose span stays farther than its clearance (and 1 nm) from the box has
            # every gap > 0: no collision, nothing violated at the start
            reach = r + margin[q] + 1e-9
            if x_hi < x0 - reach or x_lo > x1 + reach or y_hi < y0 - reach or y_lo > y1 + reach:
                continue
            for n in range(k):
                x, y = xy[i, 0, n], xy[i, 1, n]
                ex = max(x0 - x, x - x1)
                ey = max(y0 - y, y - y1)
                dx, dy = max(ex, 0.0), max(ey, 0.0)
                outside = math.sqrt(dx * dx + dy * dy)
                d = outside if outside > 0.0 else max(ex, ey)
                gap[n] = d - r - margin[q]
            hit = _first_hit(gap, none, False, k, k, tol_m)
            if gap[0] < 0.0:
                inside[i] = True
            if hit < first[i]:
                first[i] = hit


@njit((_F3, _I1, _F1, _F1, _f8, _B2, _OUT_I1, _OUT_B1, _f8), **_JIT)
def keep_in_hits(xy, owner, radius, box, margin_m, mask, first, inside, tol_m):
    """``planner.obstacles.KeepIn`` in the collision check (see ``box_hits``): the distance to
    the nearest wall of ``box`` (x_min, x_max, y_min, y_max), positive inside."""
    m, _, k = xy.shape
    gap = np.empty(k)
    none = np.zeros(1)
    for i in range(m):
        if not mask[owner[i], 0]:
            continue
        r = radius[i]
        for n in range(k):
            x, y = xy[i, 0, n], xy[i, 1, n]
            d = min(min(x - box[0], box[1] - x), min(y - box[2], box[3] - y))
            gap[n] = d - r - margin_m
        hit = _first_hit(gap, none, False, k, k, tol_m)
        if gap[0] < 0.0:
            inside[i] = True
        if hit < first[i]:
            first[i] = hit


@njit(_OUT_F2(_F3, _I1, _F1, _F1, _i8, _b1, _F2, _F2, _F1, _B1, _f8, _f8, _f8, _B2, _b1, _F3,
             _F1, _f8, _B2, _b1, _F2, _F1, _B2, _b1, _F1, _f8, _B2, _OUT_B1, _f8), **_JIT)
def plan_hits(xy, owner, robot_radius, t, k_moving, has_circles, c_pos, c_vel, c_radius,
              c_fast, c_margin_m, c_growth_mps, c_predict_s, c_mask, has_paths, p_pos, p_radius,
              p_margin_m, p_mask, has_boxes, b_rects, b_margin, b_mask, has_walls, w_box,
              w_margin_m, w_mask, inside, tol_m):
    """``planner.avoid.first_collision`` of an obstacle set of at most one ``Circles``,
    ``Paths`` (their samples a prefix of ``t``), ``Boxes`` and ``KeepIn`` (the ``has_*``
    flags), in one call: the moving kinds over the first ``k_moving`` of the sample times
    ``t`` (K,) (``circle_hits``, ``path_hits``), the static ones over all (``box_hits``,
    ``keep_in_hits``) — each lowers the plans' first colliding sample, so their order does not
    matter. Plans ``xy`` (M, 2, K) of robots ``owner`` (M,) of radii ``robot_radius`` (N,);
    returns the first collision time and the first one with a static kind (2, M) (inf: none)
    and marks ``inside`` (M,, zeros on entry) the plans whose first sample violates an
    obstacle."""
    m, _, k = xy.shape
    radius = np.empty(m)
    first = np.empty(m, np.int64)
    static = np.empty(m, np.int64)
    for i in range(m):
        radius[i] = robot_radius[owner[i]]
        first[i] = k
        static[i] = k
    if m:
        r_max = robot_radius[0]
        for j in range(1, robot_radius.shape[0]):
            r_max = _np_max(r_max, robot_radius[j])
        t_moving = t[:k_moving]
        if has_circles:
            circle_hits(xy, owner, radius, c_pos, c_vel, c_radius, c_fast, c_margin_m,
                        c_growth_mps, c_predict_s, t_moving, c_mask, r_max, first, inside,
                        tol_m)
        if has_paths:
            path_hits(xy, owner, radius, p_pos, p_radius, p_margin_m, t_moving.shape[0],
                      p_mask, r_max, first, inside, tol_m)
    if has_boxes:
        box_hits(xy, owner, radius, b_rects, b_margin, b_mask, static, inside, tol_m)
    if has_walls:
        keep_in_hits(xy, owner, radius, w_box, w_margin_m, w_mask, static, inside, tol_m)
    out = np.empty((2, m))
    for i in range(m):
        j = min(first[i], static[i])
        out[0, i] = t[j] if j < t.shape[0] else np.inf
        j = static[i]
        out[1, i] = t[j] if j < t.shape[0] else np.inf
    return out


@njit((_F4, _F1, _I1, _F1, _i8, _b1, _F2, _F2, _F1, _B1, _f8, _f8, _f8, _B2, _b1, _F3, _F1,
       _f8, _B2, _b1, _F2, _F1, _B2, _b1, _F1, _f8, _B2, _f8), **_JIT)
def sample_hits(coef, t, owner, robot_radius, k_moving, has_circles, c_pos, c_vel, c_radius,
                c_fast, c_margin_m, c_growth_mps, c_predict_s, c_mask, has_paths, p_pos,
                p_radius, p_margin_m, p_mask, has_boxes, b_rects, b_margin, b_mask, has_walls,
                w_box, w_margin_m, w_mask, tol_m):
    """``sample`` of plans ``coef`` (5, M, 2, S) at ``t`` (K,) and ``plan_hits`` of those
    positions in one call: the positions (M, K, 2), the first collision and first static
    collision times (2, M) and whether each plan starts inside an obstacle (M,)."""
    pos = sample(coef, t, False)[0]
    inside = np.zeros(coef.shape[1], np.bool_)
    hits = plan_hits(pos.transpose(0, 2, 1), owner, robot_radius, t, k_moving, has_circles,
                     c_pos, c_vel, c_radius, c_fast, c_margin_m, c_growth_mps, c_predict_s,
                     c_mask, has_paths, p_pos, p_radius, p_margin_m, p_mask, has_boxes,
                     b_rects, b_margin, b_mask, has_walls, w_box, w_margin_m, w_mask, inside,
                     tol_m)
    return pos, hits, inside


@njit(_f8(_f8), **_JIT)
def _wrap(a):
    """``core.geometry.wrap_angle`` of one angle: (−π, π]."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


@njit(_f8(_F2, _F2, _F1, _i8, _f8, _f8, _f8, _f8), **_JIT)
def _budget(row_xy, row_w, limit, i, speed, headroom_frac, cap, floor):
    """``rotation_budget`` of robot ``i`` at speed ``speed``."""
    room = (1.0 - headroom_frac) * limit[i]
    w = np.inf
    for j in range(row_xy.shape[1]):
        x = (room - row_xy[i, j] * speed) / row_w[i, j]
        if math.isnan(x) or x < w:
            w = x
        if math.isnan(w):
            break
    if not math.isnan(w):
        w = min(max(w, floor), cap)
    return w


@njit((_F2, _F2, _F1, _F1, _f8, _f8, _f8), **_JIT)
def rotation_budget(row_xy, row_w, limit, speed, headroom_frac, cap, floor):
    """``planner.wheels.rotation_budget`` for N robots: per robot the least over its wheels
    (rows ``row_xy``, ``row_w`` (N, n), limits (N,)) of ((1 − h)·limit − ‖J_xy‖·|v|) / |J_ω|
    at speeds ``speed`` (N,), clipped to [``floor``, ``cap``] (NaN propagates, as in numpy)."""
    n = row_xy.shape[0]
    out = np.empty(n)
    for i in range(n):
        out[i] = _budget(row_xy, row_w, limit, i, speed[i], headroom_frac, cap, floor)
    return out


@njit(_i8(_F1, _F1, _F2, _F2, _F1, _f8, _f8, _f8, _B1, _F1, _OUT_F1, _F2, _F2, _F2, _F2, _B1,
          _F1, _f8, _f8, _OUT_I1, _OUT_F3, _OUT_F1), **_JIT)
def rotation_rows(peak, speed, row_xy, row_w, limit, headroom_frac, cap, floor, held,
                  goal_theta, last_theta, p0, v0, a0, ref_pos, brake, duration, alpha, jerk,
                  rows, inputs, mins):
    """The rotation step of ``planner.motion.MotionPlanner.tick`` for N robots, the number M
    of rotations to solve returned. A robot keeps last tick's rotation when it keeps its
    translation (``held``), its goal heading equals ``last_theta``'s, its start heading
    ``p0`` is the reference's ``ref_pos`` (within 1e-9) and it does not ``brake``; the
    others' indices go to ``rows[:M]``, their Ruckig inputs to ``inputs[:, :M]`` (8, ·, 1):
    start heading, rate and angular acceleration, the goal heading the short way round
    (``planner.limits.unwrap_target``), the rate limit (``rotation_budget`` at the lesser of
    the translation's ``peak`` and ``speed``), ±``alpha``, ``jerk``; and their least
    durations to ``mins[:M]`` (the translation's ``duration``, 0 when braking).
    ``last_theta`` becomes ``goal_theta``."""
    m = 0
    for i in range(peak.shape[0]):
        goal = goal_theta[i]
        keep = (held[i] and goal == last_theta[i] and abs(p0[i, 2] - ref_pos[i, 2]) < 1e-9
                and not brake[i])
        last_theta[i] = goal
        if keep:
            continue
        rows[m] = i
        th0 = p0[i, 2]
        inputs[0, m, 0] = th0
        inputs[1, m, 0] = v0[i, 2]
        inputs[2, m, 0] = a0[i, 2]
        inputs[3, m, 0] = th0 + _wrap(goal - th0)
        inputs[4, m, 0] = _budget(row_xy, row_w, limit, i, _np_min(peak[i], speed[i]),
                                  headroom_frac, cap, floor)
        inputs[5, m, 0] = alpha
        inputs[6, m, 0] = -alpha
        inputs[7, m, 0] = jerk
        mins[m] = 0.0 if brake[i] else duration[i]
        m += 1
    return m


#: ``tick_modes``' flag bits
ALL_VISIBLE, FINITE, ANY_PATH, ANY_BRAKE, ALL_POSE = 1, 2, 4, 8, 16


@njit(_i8(_F2, _F2, _B1, _I1, _i8, _i8, _i8), **_JIT)
def tick_modes(pose, vel, visible, mode, pose_mode, path_mode, brake_mode):
    """The start of ``planner.motion.MotionPlanner.tick`` for N robots as flag bits: every
    robot ``visible`` (``ALL_VISIBLE``), the poses and velocities (N, 3) of the visible ones
    all finite (``FINITE``), and whether any robot's ``mode`` is ``path_mode`` (``ANY_PATH``)
    or ``brake_mode`` (``ANY_BRAKE``), or all are ``pose_mode`` (``ALL_POSE``)."""
    all_visible = finite = all_pose = True
    any_path = any_brake = False
    for i in range(mode.shape[0]):
        if visible[i]:
            for q in range(3):
                if not (math.isfinite(pose[i, q]) and math.isfinite(vel[i, q])):
                    finite = False
        else:
            all_visible = False
        k = mode[i]
        any_path |= k == path_mode
        any_brake |= k == brake_mode
        all_pose &= k == pose_mode
    return (ALL_VISIBLE * all_visible + FINITE * finite + ANY_PATH * any_path
            + ANY_BRAKE * any_brake + ALL_POSE * all_pose)


@njit((_B1, _B1, _B1, _B1, _F1, _F1, _B1, _B1, _F2, _F2, _i8, _i8), **_JIT)
def reusable(keep, planned, last_planned, last_free, speed, last_speed, avoid, last_avoid,
             goal, last_goal, tick, every):
    """``planner.motion.MotionPlanner._reusable``'s test per robot (N,): it continues its
    reference, was and is planned, was free, with the same speed limit, avoid flag and goal,
    and (tick + i) is not a multiple of ``every``; and whether any robot passes."""
    n = keep.shape[0]
    out = np.empty(n, np.bool_)
    anyone = False
    for i in range(n):
        ok = (keep[i] and planned[i] and last_planned[i] and last_free[i]
              and speed[i] == last_speed[i] and avoid[i] == last_avoid[i]
              and goal[i, 0] == last_goal[i, 0] and goal[i, 1] == last_goal[i, 1]
              and (tick + i) % every != 0)
        out[i] = ok
        anyone |= ok
    return out, anyone


@njit((_F2, _F2, _F2, _B1, _F2, _F2, _B1, _f8, _f8), **_JIT)
def start_state(ref_pos, ref_vel, ref_acc, valid, pred, pred_vel, visible, reseed_m,
                reseed_rad):
    """The tick's start states (``planner.motion.MotionPlanner.tick``, step 2): which robots
    continue their reference (valid, visible, the prediction within ``reseed_m`` /
    ``reseed_rad`` of it) (N,), and the start pose (θ wrapped), velocity and acceleration
    (N, 3), stacked (3, N, 3): the reference's, or the prediction with acceleration 0."""
    n = pred.shape[0]
    keep = np.empty(n, np.bool_)
    out = np.empty((3, n, 3))                          # p0, v0, a0: one array to return
    p0, v0, a0 = out[0], out[1], out[2]
    for i in range(n):
        k = (valid[i] and visible[i]
             and math.hypot(ref_pos[i, 0] - pred[i, 0], ref_pos[i, 1] - pred[i, 1]) <= reseed_m
             and abs(_wrap(ref_pos[i, 2] - pred[i, 2])) <= reseed_rad)
        keep[i] = k
        for q in range(3):
            p0[i, q] = ref_pos[i, q] if k else pred[i, q]
            v0[i, q] = ref_vel[i, q] if k else pred_vel[i, q]
            a0[i, q] = ref_acc[i, q] if k else 0.0
        p0[i, 2] = _wrap(p0[i, 2])
    return keep, out


@njit((_F2, _F2, _I1, _B1, _F3, _F3, _B2, _i8, _i8, _f8, _f8, _f8, _f8),
      **_JIT)
def predict(pose, vel, times, known, u_hist, b_hist, valid, t_state, t_eff, tau_s,
            reset_mps, reset_radps, ns_per_s):
    """``planner.predict.LatencyPredictor.predict``: pose (N, 3), field velocity (N, 3) and
    body velocity (N, 3), stacked (3, N, 3), at ``t_eff`` from the measured ``pose``/``vel``
    at ``t_state`` and the command history (``times`` (H,) where ``known``, oldest first;
    body commands ``u_hist`` and model body velocities ``b_hist`` (H, N, 3), ``valid``
    (H, N))."""
    n = pose.shape[0]
    h = times.shape[0]
    out = np.empty((3, n, 3))                          # p, v, b: one array to return
    p, v, b = out[0], out[1], out[2]
    p[:] = pose
    for i in range(n):
        c, s = math.cos(p[i, 2]), math.sin(p[i, 2])
        b[i, 0] = c * vel[i, 0] + s * vel[i, 1]
        b[i, 1] = -s * vel[i, 0] + c * vel[i, 1]
        b[i, 2] = vel[i, 2]
    k0 = -1
    first_known = -1
    for k in range(h):
        if known[k]:
            if first_known < 0:
                first_known = k
            if times[k] <= t_state:
                k0 = k
    if k0 >= 0:
        # the model's velocity at t_state, unless the measurement disagrees
        dt = (t_state - times[k0]) / ns_per_s
        e = math.exp(-max(dt, 0.0) / tau_s) if tau_s > 0.0 else 0.0
        for i in range(n):
            m0 = u_hist[k0, i, 0] + (b_hist[k0, i, 0] - u_hist[k0, i, 0]) * e
            m1 = u_hist[k0, i, 1] + (b_hist[k0, i, 1] - u_hist[k0, i, 1]) * e
            m2 = u_hist[k0, i, 2] + (b_hist[k0, i, 2] - u_hist[k0, i, 2]) * e
            if (valid[k0, i] and math.hypot(m0 - b[i, 0], m1 - b[i, 1]) <= reset_mps
                    and abs(m2 - b[i, 2]) <= reset_radps):
                b[i, 0], b[i, 1], b[i, 2] = m0, m1, m2
        t_from = t_state
    else:
        # no command known at t_state: constant measured velocity until the first one
        k0 = first_known if first_known >= 0 else h
        t_from = min(t_eff, times[k0]) if first_known >= 0 else t_eff
        dt = max(t_from - t_state, 0) / ns_per_s
        for i in range(n):
            for q in range(3):
                p[i, q] += vel[i, q] * dt
    heading = p[:, 2].copy()
    for k in range(k0, h):
        end = times[k + 1] if k + 1 < h and times[k + 1] < t_eff else t_eff
        begin = times[k] if times[k] > t_from else t_from
        if end <= begin:
            continue
        d = (end - begin) / ns_per_s
        e = math.exp(-d / tau_s) if tau_s > 0.0 else 0.0
        lag = tau_s * -math.expm1(-d / max(tau_s, 1e-12))
        for i in range(n):
            ok = valid[k, i]
            u0 = u_hist[k, i, 0] if ok else b[i, 0]
            u1 = u_hist[k, i, 1] if ok else b[i, 1]
            u2 = u_hist[k, i, 2] if ok else b[i, 2]
            d0 = u0 * d + (b[i, 0] - u0) * lag
            d1 = u1 * d + (b[i, 1] - u1) * lag
            d2 = u2 * d + (b[i, 2] - u2) * lag
            b[i, 0] = u0 + (b[i, 0] - u0) * e
            b[i, 1] = u1 + (b[i, 1] - u1) * e
            b[i, 2] = u2 + (b[i, 2] - u2) * e
            mid = heading[i] + d2 / 2
            heading[i] += d2
            c, s = math.cos(mid), math.sin(mid)
            p[i, 0] += c * d0 - s * d1
            p[i, 1] += s * d0 + c * d1
            p[i, 2] += d2
    for i in range(n):
        p[i, 2] = _wrap(p[i, 2])
        c, s = math.cos(p[i, 2]), math.sin(p[i, 2])
        v[i, 0] = c * b[i, 0] - s * b[i, 1]
        v[i, 1] = s * b[i, 0] + c * b[i, 1]
        v[i, 2] = b[i, 2]
    return out


@njit((_array(types.int64, 1, False), _OUT_B1, _array(types.float64, 3, False),
       _array(types.float64, 3, False), _array(types.boolean, 2, False), _i8, _F2, _F2),
      **_JIT)
def record(t_ns, known, u, b, valid, t_eff_ns, u_body, b_start):
    """``planner.predict.LatencyPredictor.record``: drop the oldest piece of the command
    history (rows, oldest first) and append the commands ``u_body`` (N, 3) taking effect at
    ``t_eff_ns`` with the model body velocity ``b_start`` (N, 3) there."""
    h, n, _ = u.shape
    for r in range(h - 1):
        t_ns[r] = t_ns[r + 1]
        known[r] = known[r + 1]
        for i in range(n):
            valid[r, i] = valid[r + 1, i]
            for q in range(3):
                u[r, i, q] = u[r + 1, i, q]
                b[r, i, q] = b[r + 1, i, q]
    t_ns[h - 1] = t_eff_ns
    known[h - 1] = True
    for i in range(n):
        valid[h - 1, i] = True
        for q in range(3):
            u[h - 1, i, q] = u_body[i, q]
            b[h - 1, i, q] = b_start[i, q]


@njit(**_JIT)
def _command_row(ref_pos, ref_vel, ref_acc, pred, i, lead_s, kp_pos, kp_theta, max_corr_mps,
                 max_corr_radps, cap_mps):
    """Robot ``i``'s field-frame command (x, y, ω) of ``command``."""
    v0, v1, w = ref_vel[i, 0], ref_vel[i, 1], ref_vel[i, 2]
    f0 = v0 + lead_s * ref_acc[i, 0]
    f1 = v1 + lead_s * ref_acc[i, 1]
    f2 = w + lead_s * ref_acc[i, 2]
    f0 += lead_s * w * v1
    f1 -= lead_s * w * v0
    e0 = (ref_pos[i, 0] - pred[i, 0]) * kp_pos
    e1 = (ref_pos[i, 1] - pred[i, 1]) * kp_pos
    scale = min(1.0, max_corr_mps / max(math.hypot(e0, e1), 1e-12))
    c2 = min(max(kp_theta * _wrap(ref_pos[i, 2] - pred[i, 2]), -max_corr_radps),
             max_corr_radps)
    u0 = f0 + e0 * scale
    u1 = f1 + e1 * scale
    cap = max(cap_mps[i], math.hypot(f0, f1))
    slow = min(1.0, cap / max(math.hypot(u0, u1), 1e-12))
    return u0 * slow, u1 * slow, f2 + c2


@njit((_F2, _F2, _F2, _F2, _f8, _f8, _f8, _f8, _f8, _F1), **_JIT)
def command(ref_pos, ref_vel, ref_acc, pred, lead_s, kp_pos, kp_theta, max_corr_mps,
            max_corr_radps, cap_mps):
    """The command law for N robots (``planner.command.feed_forward`` and, per robot,
    ``robot_commands``): feed-forward, clamped P feedback, and the translation scaled down to
    the larger of ``cap_mps`` (N,) and the feed-forward's own speed (N, 3)."""
    n = ref_pos.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        out[i, 0], out[i, 1], out[i, 2] = _command_row(
            ref_pos, ref_vel, ref_acc, pred, i, lead_s, kp_pos, kp_theta, max_corr_mps,
            max_corr_radps, cap_mps)
    return out




@njit((_F2, _F2, _F2, _F2, _f8, _f8, _f8, _f8, _f8, _F1, _B1, _f8, _F3, _F1), **_JIT)
def robot_commands(ref_pos, ref_vel, ref_acc, pred, lead_s, kp_pos, kp_theta, max_corr_mps,
                   max_corr_radps, cap_mps, zero, half_tick_s, jacobian, max_wheel_radps):
    """``planner.command.robot_commands``: per robot (N) the command law (``command``), zero
    for robots ``zero``, rotated into the robot frame at the heading mid-tick (predicted θ +
    reference ω · ``half_tick_s``), scaled by one factor so that no wheel of its Jacobian
    ``jacobian`` (N, n, 3) exceeds ``max_wheel_radps`` (N,) (``control.kinematics.saturate``,
    same operations), and rotated back: robot-frame and field-frame commands (N, 3)."""
    n = ref_pos.shape[0]
    nw = jacobian.shape[1]
    body = np.empty((n, 3))
    field = np.empty((n, 3))
    for i in range(n):
        if zero[i]:
            u0 = u1 = u2 = 0.0
        else:
            u0, u1, u2 = _command_row(ref_pos, ref_vel, ref_acc, pred, i, lead_s, kp_pos,
                                      kp_theta, max_corr_mps, max_corr_radps, cap_mps)
        mid = pred[i, 2] + ref_vel[i, 2] * half_tick_s
        c, s = math.cos(mid), math.sin(mid)
        b0 = c * u0 + s * u1
        b1 = -s * u0 + c * u1
        b2 = u2
        big = max(max(abs(b0), abs(b1)), abs(b2))
        if big > HUGE_BODY_VEL:
            shrink = HUGE_BODY_VEL / big
            b0, b1, b2 = b0 * shrink, b1 * shrink, b2 * shrink
        peak = 0.0
        for j in range(nw):
            w = abs(jacobian[i, j, 0] * b0 + jacobian[i, j, 1] * b1 + jacobian[i, j, 2] * b2)
            if w > peak or math.isnan(w):
                peak = w
            if math.isnan(peak):
                break
        factor = max_wheel_radps[i] / peak
        if not (factor < 1.0 or math.isnan(factor)):
            factor = 1.0
        b0, b1, b2 = b0 * factor, b1 * factor, b2 * factor
        body[i, 0], body[i, 1], body[i, 2] = b0, b1, b2
        field[i, 0] = c * b0 - s * b1
        field[i, 1] = s * b0 + c * b1
        field[i, 2] = b2
    return body, field


#: The score of a colliding plan in ``choose`` starts above any free plan's duration (s)
_BIG = 1e9


_ROWS = types.Tuple((types.int64[::1], _i8, _i8, _i8))


@njit(_ROWS(_B1, _B1, _B1, _OUT_B1), **_JIT)
def avoid_rows(need, active, held, kept):
    """``planner.avoid.Avoider.plan``'s robot sets at its start (N robots; ascending, as
    ``nonzero``): the ``held`` ones (``out[:a]``), the others, planned afresh
    (``out[a:a + b]``, a + b = N), and those whose search goes on (``need`` and ``active``,
    not held: ``out[N:N + c]``), returned with a, b, c; ``kept`` &= ``need`` & ``active``."""
    n = need.shape[0]
    out = np.empty(2 * n, np.int64)
    a = c = 0
    for i in range(n):
        if held[i]:
            out[a] = i
            a += 1
    b = a
    for i in range(n):
        if not held[i]:
            out[b] = i
            b += 1
        if need[i] and active[i] and not held[i]:
            out[n + c] = i
            c += 1
        kept[i] = kept[i] and need[i] and active[i]
    return out, a, b - a, c


@njit(_ROWS(_I1, _F1, _B1, _B1, _f8, _OUT_B1), **_JIT)
def avoid_hits(held_rows, t_hit, active, need, urgent_s, held):
    """``planner.avoid.Avoider.plan``'s robot sets after its first check (N robots,
    ascending): the ``held_rows`` whose kept plan collides (finite ``t_hit``, ``out[:a]``;
    they are no longer ``held``), the robots still held (``out[N:N + b]``) and those that get
    candidates now (``out[2N:2N + c]``: ``active``, colliding within ``urgent_s`` and not yet
    searching (``need``), or just no longer held), returned with a, b, c."""
    n = t_hit.shape[0]
    out = np.empty(3 * n, np.int64)
    a = 0
    for k in range(held_rows.shape[0]):
        i = held_rows[k]
        if math.isfinite(t_hit[i]):
            held[i] = False
            out[a] = i
            a += 1
    b = c = 0
    for i in range(n):
        if held[i]:
            out[n + b] = i
            b += 1
        bad = False
        for k in range(a):
            bad |= out[k] == i
        if (active[i] and t_hit[i] <= urgent_s and not need[i]) or bad:
            out[2 * n + c] = i
            c += 1
    return out, a, b, c


@njit(_OUT_B1(_B1, _F1, _I1, _B1), **_JIT)
def avoid_need(active, t_hit, held_rows, need):
    """Which robots (N,) search on next tick (``planner.avoid.Avoider.plan``'s end): the
    ``active`` ones whose plan collides (finite ``t_hit``), but the ``held_rows`` keep their
    ``need``."""
    n = t_hit.shape[0]
    out = np.empty(n, np.bool_)
    for i in range(n):
        out[i] = active[i] and math.isfinite(t_hit[i])
    for k in range(held_rows.shape[0]):
        out[held_rows[k]] = need[held_rows[k]]
    return out


@njit((_I1, _i8, _F1, _F1, _I1, _I1, _F1, _f8, _i8), **_JIT)
def choose(idx, n, duration, t_hit, c_owner, c_slot, c_hit, hysteresis_s, width):
    """``planner.avoid.Avoider._choose``'s choice: for robots ``idx`` (R,) (sorted), the
    fastest free plan among the direct one (row i of ``duration`` (N + C,) and ``t_hit``
    (N,), first collision, inf: free) and the candidates (rows N + c; owner, score slot and
    first collision ``c_owner``, ``c_slot``, ``c_hit`` (C,)), a kept winner (slot 1) less
    ``hysteresis_s``; if none is free, the one colliding latest (then the shortest). Returns
    the plan row each robot takes (N,) and the winning candidate of each of ``idx`` (R,; −1:
    the direct plan)."""
    m = idx.shape[0]
    dur = np.full((m, width), np.inf)
    hit = np.full((m, width), -np.inf)
    lookup = np.full((m, width), -1, np.int64)
    for r in range(m):
        dur[r, 0] = duration[idx[r]]
        hit[r, 0] = t_hit[idx[r]]
    for c in range(c_owner.shape[0]):
        row = np.searchsorted(idx, c_owner[c])
        slot = c_slot[c]
        dur[row, slot] = duration[n + c] - (hysteresis_s if slot == 1 else 0.0)
        hit[row, slot] = c_hit[c]
        lookup[row, slot] = c
    pick = np.arange(n)
    chosen = np.empty(m, np.int64)
    for r in range(m):
        best = -1
        best_score = 0.0
        for j in range(width):
            h, d = hit[r, j], dur[r, j]
            if h == np.inf:
                score = d
            else:
                late = h if math.isfinite(h) else -_BIG
                score = _BIG - late + 1e-3 * (_BIG if d > _BIG else d)
            if best < 0 or score < best_score or math.isnan(score):
                best, best_score = j, score
                if math.isnan(score):                   # numpy's argmin: the first NaN
                    break
        chosen[r] = lookup[r, best]
        if chosen[r] >= 0:
            pick[idx[r]] = n + chosen[r]
    return pick, chosen


@njit((_I1, _I1, _i8, _f8, _F2, _F1, _OUT_B1, _array(types.float64, 2, False), _OUT_I1,
       _OUT_B1, _array(types.float64, 3, False), _F3), **_JIT)
def keep_winners(idx, chosen, t_eff_ns, ns_per_s, c_point, switch, kept, kept_point,
                 kept_switch_ns, detour, xy_robot, c_xy):
    """``planner.avoid.Avoider._choose``'s bookkeeping of ``choose``'s winners ``chosen``
    (R,; −1: the direct plan) of robots ``idx`` (R,), in place: each winning candidate's
    sub-destination ``c_point`` (C, 2) and absolute switch (now ``t_eff_ns`` + ``switch``
    (C,) s, rounded to ns) are kept (``kept``, ``kept_point``, ``kept_switch_ns`` (N,)) and
    its sampled positions ``c_xy`` (C, 2, K) written into ``xy_robot`` (N, 2, K); ``detour``
    (N,) marks the winners; a robot whose direct plan won keeps nothing."""
    for r in range(idx.shape[0]):
        i = idx[r]
        c = chosen[r]
        if c < 0:
            kept[i] = False
            continue
        kept[i] = True
        kept_point[i, 0] = c_point[c, 0]
        kept_point[i, 1] = c_point[c, 1]
        kept_switch_ns[i] = t_eff_ns + np.int64(np.rint(switch[c] * ns_per_s))
        detour[i] = True
        xy_robot[i] = c_xy[c]


@njit((_I1, _i8, _F4, _F1, _F1, _F1, _F1, _I1, _I1, _F1, _F1, _f8, _f8, _i8, _i8, _f8, _F2,
       _F1, _OUT_B1, _array(types.float64, 2, False), _OUT_I1, _OUT_B1,
       _array(types.float64, 3, False), _F3), **_JIT)
def choose_plans(idx, n, coef, peak, duration, t_hit, t_static, c_owner, c_slot, c_hit,
                 c_static, static_priority_s, hysteresis_s, width, t_eff_ns, ns_per_s, c_point,
                 switch, kept, kept_point, kept_switch_ns, detour, xy_robot, c_xy):
    """``planner.avoid.Avoider._choose`` in one call: ``choose`` ranked by the first
    collisions with those with what does not move counted ``static_priority_s`` earlier
    (``np.minimum(t_hit, t_static - p)``, the candidates' alike), the chosen plans'
    ``take_rows`` of ``coef``, ``peak``, ``duration`` (N + C rows), ``keep_winners`` in place;
    the plans' segment data and their speed bounds, durations and first collisions stacked
    (3, N)."""
    t_rank = np.empty(n)
    for i in range(n):
        t_rank[i] = _np_min(t_hit[i], t_static[i] - static_priority_s)
    c_n = c_hit.shape[0]
    c_rank = np.empty(c_n)
    for c in range(c_n):
        c_rank[c] = _np_min(c_hit[c], c_static[c] - static_priority_s)
    pick, chosen = choose(idx, n, duration, t_rank, c_owner, c_slot, c_rank, hysteresis_s,
                          width)
    out, bounds = take_rows(coef, peak, duration, pick)
    rows = np.empty((3, n))
    for i in range(n):
        rows[0, i] = bounds[0, i]
        rows[1, i] = bounds[1, i]
        j = pick[i]
        rows[2, i] = t_hit[j] if j < n else c_hit[j - n]
    keep_winners(idx, chosen, t_eff_ns, ns_per_s, c_point, switch, kept, kept_point,
                 kept_switch_ns, detour, xy_robot, c_xy)
    return out, rows


@njit(_i8(_I1, _F2, _i8, _F2, _F2, _F2, _B1, _I1, _i8, _OUT_F2, _OUT_F2, _OUT_F2, _OUT_F2,
          _OUT_F1, _OUT_I1), **_JIT)
def candidate_draw(idx, draw, n_new, grid, p0, goal, kept, kept_switch_ns, t_eff_ns, ang,
                   length_factor, switch_frac, start, length, kept_rows):
    """``planner.avoid.Avoider._candidates``' steps around its random draw, into the first
    rows of the buffers: per robot ``idx`` [r] the grid rows of its ``n_new`` smallest draws
    (``draw`` [r], ascending: ``np.argsort(draw)[:, :n_new]``; the draws are distinct), the
    direction ``ang`` [r, c] (the grid angle off the way to the goal: ``np.arctan2`` of it, 0
    for a way shorter than 1 µm), ``length_factor`` and ``switch_frac`` [r, c], ``start`` [r]
    and ``length`` [r] of the way; ``kept_rows`` the robots of ``idx`` with a ``kept`` winner
    whose switch (``kept_switch_ns``) is after ``t_eff_ns``, and returns their count."""
    g_n = draw.shape[1]
    n_kept = 0
    for r in range(idx.shape[0]):
        i = idx[r]
        if kept[i] and kept_switch_ns[i] > t_eff_ns:
            kept_rows[n_kept] = i
            n_kept += 1
        start[r, 0] = p0[i, 0]
        start[r, 1] = p0[i, 1]
        dx = goal[i, 0] - p0[i, 0]
        dy = goal[i, 1] - p0[i, 1]
        d = np.hypot(dx, dy)
        length[r] = d
        base = np.arctan2(dy, dx) if d > 1e-6 else 0.0
        last = -np.inf
        last_j = -1
        for c in range(n_new):
            best_j = -1
            best = np.inf
            for j in range(g_n):
                v = draw[r, j]
                if (v > last or (v == last and j > last_j)) and (best_j < 0 or v < best):
                    best, best_j = v, j
            last, last_j = best, best_j
            ang[r, c] = base + grid[best_j, 0]
            length_factor[r, c] = grid[best_j, 1]
            switch_frac[r, c] = grid[best_j, 2]
    return n_kept


@njit((_I1, _I1, _F2, _F2, _F2, _F2, _F2, _F1, _f8, _i8, _F2, _I1, _i8, _i8, _F1, _F1, _f8),
      **_JIT)
def candidates(idx, kept, cos, sin, length_factor, switch_frac, start, length, min_length_m,
               first_slot, kept_point, kept_switch_ns, t_eff_ns, ns_per_s, radius, keep_box,
               keep_margin_m):
    """``planner.avoid.Avoider._candidates``' set from its draw: robot ``idx`` [r]'s c-th new
    sub-destination lies at ``length_factor`` [r, c] × max(``length`` [r], ``min_length_m``)
    from ``start`` [r] along (``cos``, ``sin``) [r, c] (the draw's directions, numpy's trig),
    switching at ``switch_frac`` [r, c], score slot ``first_slot`` + c; then each robot of
    ``kept`` keeps its last winner (``kept_point``, absolute switch ``kept_switch_ns`` − now,
    slot 1). Every point is moved inside the keep-in box ``keep_box`` less ``radius`` of its
    robot + ``keep_margin_m`` + 1 mm (``_keep_in``). Owners and slots (2, C), and points,
    switch fractions (NaN: absolute) and absolute switches (s) (C, 4)."""
    r_n, c_n = cos.shape
    count = r_n * c_n
    total = count + kept.shape[0]
    ints = np.empty((2, total), np.int64)
    floats = np.zeros((total, 4))
    owner, slot = ints[0], ints[1]
    point = floats[:, :2]
    frac = floats[:, 2]
    switch_s = floats[:, 3]
    for r in range(r_n):
        reach0 = length[r] if length[r] > min_length_m or math.isnan(length[r]) else min_length_m
        for c in range(c_n):
            k = r * c_n + c
            reach = reach0 * length_factor[r, c]
            owner[k] = idx[r]
            point[k, 0] = start[r, 0] + cos[r, c] * reach
            point[k, 1] = start[r, 1] + sin[r, c] * reach
            frac[k] = switch_frac[r, c]
            slot[k] = k % c_n + first_slot
    for j in range(kept.shape[0]):
        k = count + j
        i = kept[j]
        owner[k] = i
        point[k, 0] = kept_point[i, 0]
        point[k, 1] = kept_point[i, 1]
        frac[k] = math.nan
        switch_s[k] = (kept_switch_ns[i] - t_eff_ns) / ns_per_s
        slot[k] = 1
    for k in range(total):
        lim = radius[owner[k]] + keep_margin_m + 1e-3
        for q in range(2):
            lo = keep_box[2 * q] + lim
            hi = keep_box[2 * q + 1] - lim
            point[k, q] = _np_min(_np_max(point[k, q], lo), hi)
    return ints, floats


@njit((_F2, _I1, _F1, _F2, _F1, _f8, _I1, _F2, _F1, _B2), **_JIT)
def escape_rays(points, owner, radius, unit, dist, extra_m, shape, geom, need, mask):
    """``planner.avoid.escape_points`` marched ray by ray: for each point (V, 2) of robot
    ``owner`` (V,) and each direction ``unit`` (D, 2), the first of the points at ``dist`` (S,)
    along it whose gap (distance − robot radius − ``need``) to every obstacle the robot avoids
    (``mask`` (N, Q)) is at least ``extra_m``, NaN where none is (V, D, 2). Obstacle q is a
    point (``shape`` 0, ``geom`` x, y), a segment (1: x0, y0, x1, y1), a keep-out box (2: x_min,
    x_max, y_min, y_max) or a keep-in box (3, distance positive inside); a ray stops at its
    first free point and a point at its first obstacle too close, the numpy form's arithmetic
    otherwise."""
    v_n, d_n, s_n, q_n = points.shape[0], unit.shape[0], dist.shape[0], shape.shape[0]
    out = np.full((v_n, d_n, 2), np.nan)
    for v in range(v_n):
        i = owner[v]
        r = radius[i]
        for d in range(d_n):
            for s in range(s_n):
                x = points[v, 0] + dist[s] * unit[d, 0]
                y = points[v, 1] + dist[s] * unit[d, 1]
                free = True
                for q in range(q_n):
                    if not mask[i, q]:
                        continue
                    g = geom[q]
                    k = shape[q]
                    if k == 0:
                        dx, dy = x - g[0], y - g[1]
                        dq = math.sqrt(dx * dx + dy * dy)
                    elif k == 1:
                        ex, ey = g[2] - g[0], g[3] - g[1]
                        den = max(ex * ex + ey * ey, 1e-12)
                        f = ((x - g[0]) * ex + (y - g[1]) * ey) / den
                        f = min(max(f, 0.0), 1.0)
                        dx, dy = x - (g[0] + f * ex), y - (g[1] + f * ey)
                        dq = math.sqrt(dx * dx + dy * dy)
                    elif k == 2:
                        bx = max(g[0] - x, x - g[1])
                        by = max(g[2] - y, y - g[3])
                        ox, oy = max(bx, 0.0), max(by, 0.0)
                        outside = math.sqrt(ox * ox + oy * oy)
                        dq = outside if outside > 0.0 else max(bx, by)
                    else:
                        dq = min(min(x - g[0], g[1] - x), min(y - g[2], g[3] - y))
                    if not (dq - r - need[q] >= extra_m):
                        free = False
                        break
                if free:
                    out[v, d, 0] = x
                    out[v, d, 1] = y
                    break
    return out


@njit(**_JIT)
def _closing_hits(v, w, dx, dy, nx, ny, gap, radius, opp_radius, allowed, hit, toward):
    """``planner.contact._hits`` into ``hit`` and ``toward`` (N, M); whether any pair hits."""
    anyone = False
    for i in range(v.shape[0]):
        reach = radius[i] + opp_radius
        for j in range(w.shape[0]):
            rx, ry = v[i, 0] - w[j, 0], v[i, 1] - w[j, 1]
            closing = rx * nx[i, j] + ry * ny[i, j]
            speed = max(math.hypot(rx, ry), 1e-9)
            lateral = abs(rx * dy[i, j] - ry * dx[i, j]) / speed
            toward[i, j] = v[i, 0] * nx[i, j] + v[i, 1] * ny[i, j]
            h = (closing > 0.0 and (lateral < reach or gap[i, j] <= 0.0)
                 and toward[i, j] > allowed[i, j])
            hit[i, j] = h
            anyone = anyone or h
    return anyone


@njit((_F2, _F2, _F2, _F2, _F1, _f8, _f8, _f8, _f8, _i8), **_JIT)
def closing_limited(vel, pos, opp_pos, opp_vel, radius, opp_radius, brake, margin, ahead_s,
                    passes):
    """``planner.contact.closing_limited`` (its numpy form, ``_closing_limited_numpy``, is the
    reference: the same arithmetic pair by pair, so equal to the last bit): the velocities
    ``vel`` (N, 2) with the speed toward each opponent they are on course to hit cut to
    √(2·``brake``·gap), the gap between the bodies less ``margin``, the opponents moved on
    ``ahead_s`` along their velocity; ``passes`` rounds, then a robot still too fast toward one
    slowed along its direction. Returns the velocities and which rows were cut (N,)."""
    n_r, m_o = vel.shape[0], opp_pos.shape[0]
    v = vel.copy()
    cut_rows = np.zeros(n_r, np.bool_)
    if n_r == 0 or m_o == 0:
        return v, cut_rows
    dx = np.empty((n_r, m_o))
    dy = np.empty((n_r, m_o))
    nx = np.empty((n_r, m_o))
    ny = np.empty((n_r, m_o))
    gap = np.empty((n_r, m_o))
    allowed = np.empty((n_r, m_o))
    for i in range(n_r):
        reach = radius[i] + opp_radius
        for j in range(m_o):
            ddx = (opp_pos[j, 0] + opp_vel[j, 0] * ahead_s) - pos[i, 0]
            ddy = (opp_pos[j, 1] + opp_vel[j, 1] * ahead_s) - pos[i, 1]
            dist = max(math.hypot(ddx, ddy), 1e-9)
            dx[i, j], dy[i, j] = ddx, ddy
            nx[i, j], ny[i, j] = ddx / dist, ddy / dist
            gap[i, j] = max(dist - reach - margin, 0.0)
            allowed[i, j] = math.sqrt(2.0 * brake * gap[i, j])
    hit = np.zeros((n_r, m_o), np.bool_)
    toward = np.empty((n_r, m_o))
    for _ in range(passes):
        if not _closing_hits(v, opp_vel, dx, dy, nx, ny, gap, radius, opp_radius, allowed, hit,
                             toward):
            return v, cut_rows
        for i in range(n_r):
            for j in range(m_o):
                if hit[i, j]:
                    cut = (v[i, 0] * nx[i, j] + v[i, 1] * ny[i, j]) - allowed[i, j]
                    if cut > 0.0:
                        v[i, 0] -= cut * nx[i, j]
                        v[i, 1] -= cut * ny[i, j]
                        cut_rows[i] = True
    if _closing_hits(v, opp_vel, dx, dy, nx, ny, gap, radius, opp_radius, allowed, hit, toward):
        for i in range(n_r):
            scale = np.inf
            for j in range(m_o):
                s = allowed[i, j] / max(toward[i, j], 1e-12) if hit[i, j] else 1.0
                scale = min(scale, s)
            scale = min(scale, 1.0)
            v[i, 0] *= scale
            v[i, 1] *= scale
            cut_rows[i] = cut_rows[i] or scale < 1.0
    return v, cut_rows

