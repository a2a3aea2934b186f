"""Compiled (numba) inner loops of the tracker: the exact discretisation, the Kalman prediction
of every track through its command pieces, and the update with its gate.

Each kernel walks the tracks row by row and does the arithmetic of ``vision.tracker``'s model
(docs/tracker.md) in scalars: the per-call cost of the few dozen numpy operations per command
piece on arrays of ~22 rows was most of the tracker's time. No fast-math, the same formulas in
the same order, so the results agree with the numpy form they replaced to rounding (A/B on
recorded sequences: ≤ 1e-11, docs/vision.md "Tracker speed"). Imported lazily
(``vision.jit.tracker_kernels``), compiled once per checkout and cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from core.clock import NS_PER_S
from core.jit import JIT_OPTIONS

_JIT = JIT_OPTIONS


def _array(dtype, ndim: int, readonly: bool = True):
    # any memory layout, read-only inputs (writable arrays convert): one compiled version each
    return types.Array(dtype, ndim, "A", readonly=readonly)


_F1, _F2, _F3, _F4 = (_array(types.float64, d) for d in (1, 2, 3, 4))
_I1 = _array(types.int64, 1)
_B1 = _array(types.boolean, 1)
_f8, _i8, _b1 = types.float64, types.int64, types.boolean


@njit(_f8(_f8, _f8), **_JIT)
def _int_exp(c, h):
    """∫₀ʰ e^(−c·s) ds."""
    return h if c == 0.0 else -math.expm1(-c * h) / c


@njit(_f8(_f8, _f8), **_JIT)
def _int_s_exp(c, h):
    """∫₀ʰ s·e^(−c·s) ds, by its series where c·h is small."""
    ch = c * h
    series = h * h * (0.5 - ch / 3.0 + ch * ch / 8.0)
    if c == 0.0 or abs(ch) < 1e-3:
        return series
    return (1.0 - math.exp(-ch) * (1.0 + ch)) / (c * c)


@njit(types.void(_f8, _f8, _f8, _array(types.float64, 1, False)), **_JIT)
def _transition(h, alpha, beta, out):
    """F and B of ``vision.tracker.transition`` for one duration into ``out`` (7,):
    F01, F02, F11, F12, F22, B0, B1 (F00 = 1, the rest 0)."""
    e_a = math.exp(-alpha * h)
    e_b = math.exp(-beta * h)
    i_a = _int_exp(alpha, h)
    if alpha == beta:
        f_va = h * e_a
        f_pa = _int_s_exp(alpha, h)
    else:
        f_va = (e_b - e_a) / (alpha - beta)
        f_pa = (_int_exp(beta, h) - i_a) / (alpha - beta)
    out[0] = i_a
    out[1] = f_pa
    out[2] = e_a
    out[3] = f_va
    out[4] = e_b
    out[5] = h - i_a
    out[6] = 1.0 - e_a


@njit(types.UniTuple(_array(types.float64, 2, False), 2)(_F1, _f8, _f8), **_JIT)
def transition_rows(h, alpha, beta):
    """F (N, 3, 3) flattened to (N, 9) and B (N, 3) of ``vision.tracker.transition``."""
    n = h.shape[0]
    F = np.zeros((n, 9))
    B = np.zeros((n, 3))
    c = np.empty(7)
    for i in range(n):
        _transition(h[i], alpha, beta, c)
        F[i, 0] = 1.0
        F[i, 1] = c[0]
        F[i, 2] = c[1]
        F[i, 4] = c[2]
        F[i, 5] = c[3]
        F[i, 8] = c[4]
        B[i, 0] = c[5]
        B[i, 1] = c[6]
    return F, B


_OUT2, _OUT3 = _array(types.float64, 2, False), _array(types.float64, 3, False)


@njit(types.void(_OUT2, _OUT3, _b1, _f8, _F1, _f8, _f8, _F1, _b1,
                 _array(types.float64, 1, False)), **_JIT)
def _step(x, P, with_P, h, q, alpha, beta, u, has_u, c):
    """One prediction of one track in place: state ``x`` (A, 3), covariance ``P`` (A, 3, 3), over
    ``h`` seconds; with ``has_u`` the velocity follows ``u`` (A,) (α = ``alpha``), else α = 0.
    ``c`` (7,) is scratch space for the transition."""
    _transition(h, alpha if has_u else 0.0, beta, c)
    f01, f02, f11, f12, f22 = c[0], c[1], c[2], c[3], c[4]
    for a in range(x.shape[0]):
        x0, x1, x2 = x[a, 0], x[a, 1], x[a, 2]
        n0 = x0 + f01 * x1 + f02 * x2
        n1 = f11 * x1 + f12 * x2
        n2 = f22 * x2
        if has_u:
            n0 += c[5] * u[a]
            n1 += c[6] * u[a]
        x[a, 0], x[a, 1], x[a, 2] = n0, n1, n2
    if not with_P:
        return
    g0, g1, g2 = h**3 / 6.0, h * h / 2.0, abs(h)
    for a in range(P.shape[0]):
        p = P[a]
        # F P: rows of F are (1, f01, f02), (0, f11, f12), (0, 0, f22)
        m00 = p[0, 0] + f01 * p[1, 0] + f02 * p[2, 0]
        m01 = p[0, 1] + f01 * p[1, 1] + f02 * p[2, 1]
        m02 = p[0, 2] + f01 * p[1, 2] + f02 * p[2, 2]
        m10 = f11 * p[1, 0] + f12 * p[2, 0]
        m11 = f11 * p[1, 1] + f12 * p[2, 1]
        m12 = f11 * p[1, 2] + f12 * p[2, 2]
        m20 = f22 * p[2, 0]
        m21 = f22 * p[2, 1]
        m22 = f22 * p[2, 2]
        qa = q[a]
        # (F P) Fᵀ + Q, Q = G Gᵀ q of the white jerk
        p[0, 0] = m00 + m01 * f01 + m02 * f02 + g0 * g0 * qa
        p[0, 1] = m01 * f11 + m02 * f12 + g0 * g1 * qa
        p[0, 2] = m02 * f22 + g0 * g2 * qa
        p[1, 0] = m10 + m11 * f01 + m12 * f02 + g1 * g0 * qa
        p[1, 1] = m11 * f11 + m12 * f12 + g1 * g1 * qa
        p[1, 2] = m12 * f22 + g1 * g2 * qa
        p[2, 0] = m20 + m21 * f01 + m22 * f02 + g2 * g0 * qa
        p[2, 1] = m21 * f11 + m22 * f12 + g2 * g1 * qa
        p[2, 2] = m22 * f22 + g2 * g2 * qa


_TRACKS = types.Tuple((_array(types.float64, 3, False), _array(types.float64, 4, False)))


@njit(_TRACKS(_F3, _F4, _b1, _F1, _F1, _f8, _F2, _B1, _f8), **_JIT)
def predict_rows(x, P, with_P, dt, q, beta, u, has_u, alpha_u):
    """``vision.tracker.predict`` on (N, A, 3) states and (N, A, 3, 3) covariances (none when
    not ``with_P``); ``u`` (N, A) applies where ``has_u`` (N,) with α = ``alpha_u``."""
    xo = x.copy()
    Po = P.copy()
    c = np.empty(7)
    scratch = np.empty((x.shape[1], 3, 3))
    for i in range(x.shape[0]):
        _step(xo[i], Po[i] if with_P else scratch, with_P, dt[i], q, alpha_u, beta, u[i],
              has_u[i], c)
    return xo, Po


@njit(_f8(_f8), **_JIT)
def wrap(a):
    """``core.geometry.wrap_angle`` of one angle: (−π, π]."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


@njit(_i8(_I1, _i8, _i8, _i8), **_JIT)
def _bisect_right(t, lo, hi, v):
    while lo < hi:
        mid = (lo + hi) // 2
        if v < t[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@njit(_i8(_I1, _i8, _i8, _i8), **_JIT)
def _bisect_left(t, lo, hi, v):
    while lo < hi:
        mid = (lo + hi) // 2
        if t[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(types.void(_OUT2, _OUT3, _b1, _f8, _F1, _f8, _f8, _F1, _OUT2,
                 _array(types.float64, 1, False)), **_JIT)
def _drive(x, P, with_P, h, q, alpha_u, beta, u, xb, c):
    """One commanded piece of one robot in place: the translation predicted in the robot's
    frame (velocity and acceleration turned by −θ at the start, the displacement back by the
    mid-piece heading, the velocity by the end heading), the heading axis as it is."""
    th0 = x[2, 0]
    cs, sn = math.cos(-th0), math.sin(-th0)
    for a in range(x.shape[0]):
        for k in range(3):
            xb[a, k] = x[a, k]
    for k in (1, 2):
        xb[0, k] = cs * x[0, k] - sn * x[1, k]
        xb[1, k] = sn * x[0, k] + cs * x[1, k]
    xb[0, 0] = 0.0
    xb[1, 0] = 0.0
    _step(xb, P, with_P, h, q, alpha_u, beta, u, True, c)
    th1 = xb[2, 0]
    mid = (th0 + th1) / 2.0
    cs, sn = math.cos(mid), math.sin(mid)
    x[0, 0] = x[0, 0] + (cs * xb[0, 0] - sn * xb[1, 0])
    x[1, 0] = x[1, 0] + (sn * xb[0, 0] + cs * xb[1, 0])
    cs, sn = math.cos(th1), math.sin(th1)
    for k in (1, 2):
        x[0, k] = cs * xb[0, k] - sn * xb[1, k]
        x[1, k] = sn * xb[0, k] + cs * xb[1, k]
    for a in range(2, x.shape[0]):
        for k in range(3):
            x[a, k] = xb[a, k]


_I2 = _array(types.int64, 2)


@njit(_i8(_array(types.int64, 1, False), _i8, _i8), **_JIT)
def _insert_sorted(values, m, v):
    """Insert ``v`` into the sorted distinct ``values[:m]`` unless there already; the new m.
    (A handful of cuts: an insertion beats a sort, and compiles in a fraction of the time.)"""
    k = m
    while k > 0 and values[k - 1] > v:
        k -= 1
    if k > 0 and values[k - 1] == v:
        return m
    for j in range(m, k, -1):
        values[j] = values[j - 1]
    values[k] = v
    return m + 1


@njit(types.void(_OUT3, _array(types.float64, 4, False), _b1, _I1, _i8, _I1, _F1, _I1, _I2, _F3,
                 _i8, _F1, _f8, _f8, _i8), **_JIT)
def _propagate_rows(xo, Po, with_P, t0_ns, t1_ns, slot, gain, cmd_n, cmd_t, cmd_u, hold_ns, q,
                    beta, alpha_u, wrap_axis):
    """``propagate`` in place on ``xo``, ``Po``."""
    n, axes = xo.shape[0], xo.shape[1]
    c = np.empty(7)
    zero_u = np.zeros(axes)
    u = np.empty(axes)
    xb = np.empty((axes, 3))
    scratch = np.empty((axes, 3, 3))
    commanded = False
    backwards = False
    lo = t1_ns
    for i in range(n):
        if slot[i] >= 0:
            commanded = True
        if t0_ns[i] > t1_ns:
            backwards = True
        lo = min(lo, t0_ns[i])
    if n and (not commanded or backwards):
        for i in range(n):
            _step(xo[i], Po[i] if with_P else scratch, with_P, (t1_ns - t0_ns[i]) / NS_PER_S,
                  q, 0.0, beta, zero_u, False, c)
    elif n:
        # the cuts: every command instant and watchdog expiry inside (lo, t1], and t1
        room = 1
        for i in range(n):
            if slot[i] >= 0:
                room += 2 * cmd_n[slot[i]]
        cuts = np.empty(room, np.int64)
        cuts[0] = t1_ns
        m_cuts = 1
        for i in range(n):
            s = slot[i]
            if s < 0:
                continue
            times, m = cmd_t[s], cmd_n[s]
            for k in range(_bisect_right(times, 0, m, lo), _bisect_left(times, 0, m, t1_ns)):
                m_cuts = _insert_sorted(cuts, m_cuts, times[k])
            for k in range(_bisect_right(times, 0, m, lo - hold_ns),
                           _bisect_left(times, 0, m, t1_ns - hold_ns)):
                expiry = times[k] + hold_ns
                if k + 1 == m or times[k + 1] > expiry:
                    m_cuts = _insert_sorted(cuts, m_cuts, expiry)
        edges = cuts[:m_cuts]
        start = np.empty(n, np.int64)
        dur = np.empty(n)
        prev = lo
        for e in range(edges.shape[0]):
            nxt = edges[e]
            moving = False
            for i in range(n):
                start[i] = max(t0_ns[i], prev)
                dur[i] = (max(t0_ns[i], nxt) - start[i]) / NS_PER_S
                moving = moving or dur[i] != 0.0
            prev = nxt
            if not moving:
                continue
            for i in range(n):
                s = slot[i]
                k = -1
                if s >= 0:
                    k = _bisect_right(cmd_t[s], 0, cmd_n[s], start[i]) - 1
                P_i = Po[i] if with_P else scratch
                if k < 0:
                    _step(xo[i], P_i, with_P, dur[i], q, 0.0, beta, zero_u, False, c)
                    continue
                for a in range(u.shape[0]):
                    u[a] = cmd_u[s, k, a] if start[i] < cmd_t[s, k] + hold_ns else 0.0
                u[0] *= gain[i]
                u[1] *= gain[i]
                _drive(xo[i], P_i, with_P, dur[i], q, alpha_u, beta, u, xb, c)
    if wrap_axis >= 0:
        for i in range(n):
            xo[i, wrap_axis, 0] = wrap(xo[i, wrap_axis, 0])


@njit(_TRACKS(_F3, _F4, _b1, _I1, _i8, _I1, _F1, _I1, _I2, _F3, _i8, _F1, _f8, _f8, _i8),
      **_JIT)
def propagate(x, P, with_P, t0_ns, t1_ns, slot, gain, cmd_n, cmd_t, cmd_u, hold_ns, q, beta,
              alpha_u, wrap_axis):
    """Tracks ``x`` (N, A, 3), ``P`` (N, A, 3, 3) valid at ``t0_ns`` (N,) predicted to ``t1_ns``.

    Track i's commands are the first ``cmd_n[s]`` of row ``s = slot[i]`` of ``cmd_t`` (effect
    instants, sorted) and ``cmd_u`` (body commands vx, vy, ω), none where ``s < 0``; the
    commanded translation is scaled by the track's ``gain[i]`` (its trust in the commands,
    ``measure``), the turn is not. Without any, or
    when some track would go back in time, every track takes one uncommanded step. Otherwise
    the interval is cut at every command instant and watchdog expiry of any track and each
    piece is one step for every track: a track with a command known at the piece's start is
    driven in its own frame (``_drive``), any other coasts. The angle on ``wrap_axis`` (−1:
    none) is wrapped at the end. ``P`` is not read unless ``with_P``.
    """
    xo = x.copy()
    Po = P.copy()
    _propagate_rows(xo, Po, with_P, t0_ns, t1_ns, slot, gain, cmd_n, cmd_t, cmd_u, hold_ns, q,
                    beta, alpha_u, wrap_axis)
    return xo, Po


@njit(types.Tuple((_OUT3, _array(types.float64, 4, False), _array(types.float64, 1, False)))(
    _F3, _F4, _F2, _F2, _i8), **_JIT)
def update(x, P, z, R, wrap_axis):
    """``vision.tracker.update``: states (N, A, 3), covariances (N, A, 3, 3), position measurements
    ``z`` (N, A) of variance ``R`` (N, A); the angle on ``wrap_axis`` (−1: none) the short way.
    Returns the updated states and covariances and the Mahalanobis distances² (N,)."""
    n, axes = x.shape[0], x.shape[1]
    xo = x.copy()
    Po = P.copy()
    d2 = np.zeros(n)
    for i in range(n):
        total = 0.0
        for a in range(axes):
            p = P[i, a]
            innovation = z[i, a] - x[i, a, 0]
            if a == wrap_axis:
                innovation = wrap(innovation)
            S = p[0, 0] + R[i, a]
            k0, k1, k2 = p[0, 0] / S, p[1, 0] / S, p[2, 0] / S
            xo[i, a, 0] = x[i, a, 0] + k0 * innovation
            xo[i, a, 1] = x[i, a, 1] + k1 * innovation
            xo[i, a, 2] = x[i, a, 2] + k2 * innovation
            po = Po[i, a]
            po[0, 0] = p[0, 0] - k0 * k0 * S
            po[0, 1] = p[0, 1] - k0 * k1 * S
            po[0, 2] = p[0, 2] - k0 * k2 * S
            po[1, 0] = p[1, 0] - k1 * k0 * S
            po[1, 1] = p[1, 1] - k1 * k1 * S
            po[1, 2] = p[1, 2] - k1 * k2 * S
            po[2, 0] = p[2, 0] - k2 * k0 * S
            po[2, 1] = p[2, 1] - k2 * k1 * S
            po[2, 2] = p[2, 2] - k2 * k2 * S
            if a == wrap_axis:
                xo[i, a, 0] = wrap(xo[i, a, 0])
            total += innovation * innovation / S
        d2[i] = total
    return xo, Po, d2


_W1F, _W1I = _array(types.float64, 1, False), _array(types.int64, 1, False)


@njit(types.void(_I1, _I2, _F3, _i8, _i8, _i8, _i8, _f8, _array(types.float64, 1, False)),
      **_JIT)
def _commanded_step(cmd_n, cmd_t, cmd_u, hold_ns, s, t0, t1, theta, out):
    """Into ``out[0:2]``: the world-frame displacement over (t0, t1] that robot slot ``s``'s
    command in effect at ``t0`` asks for at heading ``theta`` (0: no slot, no command yet, its
    watchdog expired, or (t0, t1] longer than the watchdog's hold, where one command says little
    of the path taken)."""
    out[0] = 0.0
    out[1] = 0.0
    if s < 0 or t1 <= t0 or t1 - t0 > hold_ns:
        return
    k = _bisect_right(cmd_t[s], 0, cmd_n[s], t0) - 1
    if k < 0 or t0 >= cmd_t[s, k] + hold_ns:
        return
    h = (t1 - t0) / NS_PER_S
    cs, sn = math.cos(theta), math.sin(theta)
    ux, uy = cmd_u[s, k, 0], cmd_u[s, k, 1]
    out[0] = (cs * ux - sn * uy) * h
    out[1] = (sn * ux + cs * uy) * h


@njit(types.UniTuple(_i8, 2)(
    _OUT3, _array(types.float64, 4, False), _W1I, _W1I, _W1F, _W1I, _OUT2, _W1I, _W1F, _OUT2,
    _I1, _F2, _F2, _F1, _i8, _f8, _i8, _I1, _I1, _I2, _F3, _i8, _F1, _f8, _f8, _i8, _f8, _f8,
    _f8, _f8, _f8), **_JIT)
def measure(x, P, t_ns, seen_ns, confidence, outliers, alt_z, alt_ns, gain, trust, rows, z, R,
            conf, t, gate, reset_after, slot, cmd_n, cmd_t, cmd_u, hold_ns, q, beta, alpha_u,
            wrap_axis, unknown_speed, unknown_accel, trust_rate, trust_prior, trust_full):
    """Fuse measurements ``z`` (K, A) of variance ``R`` (K, A) and confidence ``conf`` (K,),
    taken at ``t``, into the bank's tracks ``rows`` (K,), in place (``Tracker._measure``).

    Each track is predicted to ``t`` (``propagate``; ``slot`` its command history, ``gain`` its
    trust in it), updated, and gated: a Mahalanobis distance² beyond ``gate`` keeps the
    prediction and counts an outlier; the ``reset_after``-th in a row restarts the track at
    ``z`` with the velocity between the last two outliers (a new track's velocity and
    acceleration sigmas ``unknown_speed``, ``unknown_accel``, the speed's halved when it is
    known). Returns (outliers, restarts).

    The trust of a commanded track (``trust_rate`` > 0), from every detection, outlier or not
    (a robot stopped by a wall is an outlier first): with e the displacement its command in
    effect asked for since its last update and m the one measured (the detection minus the
    track's position then), the bank's ``trust`` (N, 2) holds Σ m·e and Σ e·e, each term fading
    with ``trust_rate`` (1/s) and m·e clipped to [−e·e, 2·e·e] (one false detection counts as a
    step back or two forward at most); the fit ``(Σ m·e + prior) / (Σ e·e + prior)`` is the least
    squares share of the commanded motion the robot makes, ``trust_prior`` (m²) holding it at 1
    until the commands ask for more motion than the noise hides, and ``gain = clip(fit /
    trust_full, 0, 1)``: a robot making ``trust_full`` of it or more follows its commands (the
    drive model's own error shows as a share a little below 1). A robot
    held still while commanded to move gets a gain near 0 and is predicted where it is seen; a
    restart keeps the fit.
    """
    k_n, axes = rows.shape[0], x.shape[1]
    xr = np.empty((k_n, axes, 3))
    Pr = np.empty((k_n, axes, 3, 3))
    t0 = np.empty(k_n, np.int64)
    g = np.empty(k_n)
    asked = np.zeros((k_n, 2))
    step = np.empty(2)
    for j in range(k_n):
        i = rows[j]
        xr[j] = x[i]
        Pr[j] = P[i]
        t0[j] = t_ns[i]
        g[j] = gain[i]
        if trust_rate > 0.0 and axes > 2:
            _commanded_step(cmd_n, cmd_t, cmd_u, hold_ns, slot[j], t0[j], t, x[i, 2, 0], step)
            asked[j, 0], asked[j, 1] = step[0], step[1]
    x_before = xr[:, :, 0].copy()
    _propagate_rows(xr, Pr, True, t0, t, slot, g, cmd_n, cmd_t, cmd_u, hold_ns, q, beta,
                    alpha_u, wrap_axis)
    xu, Pu, d2 = update(xr, Pr, z, R, wrap_axis)
    n_out = 0
    n_restart = 0
    for j in range(k_n):
        i = rows[j]
        ex, ey = asked[j, 0], asked[j, 1]
        if ex != 0.0 or ey != 0.0:
            fade = math.exp(-trust_rate * (t - t0[j]) / NS_PER_S)
            ee = ex * ex + ey * ey
            me = (z[j, 0] - x_before[j, 0]) * ex + (z[j, 1] - x_before[j, 1]) * ey
            trust[i, 0] = fade * trust[i, 0] + min(max(me, -ee), 2.0 * ee)
            trust[i, 1] = fade * trust[i, 1] + ee
            fit = (trust[i, 0] + trust_prior) / (trust[i, 1] + trust_prior)
            gain[i] = min(max(fit / trust_full, 0.0), 1.0)
        t_ns[i] = t
        if d2[j] <= gate:
            x[i] = xu[j]
            P[i] = Pu[j]
            seen_ns[i] = t
            confidence[i] = conf[j]
            outliers[i] = 0
            continue
        x[i] = xr[j]
        P[i] = Pr[j]
        n_out += 1
        outliers[i] += 1
        if outliers[i] < reset_after:
            for a in range(axes):
                alt_z[i, a] = z[j, a]
            alt_ns[i] = t
            continue
        # the object really is elsewhere: restart there, moving as the outliers did
        n_restart += 1
        dt_s = (t - alt_ns[i]) / NS_PER_S
        moving = outliers[i] > 1 and dt_s > 0
        for a in range(axes):
            v = 0.0
            if moving:
                step = z[j, a] - alt_z[i, a]
                if a == wrap_axis:
                    step = wrap(step)
                v = step / dt_s
            for r in range(3):
                x[i, a, r] = 0.0
                for cc in range(3):
                    P[i, a, r, cc] = 0.0
            x[i, a, 0] = z[j, a]
            x[i, a, 1] = v
            P[i, a, 0, 0] = R[j, a]
            P[i, a, 1, 1] = unknown_speed**2 / 4 if moving else unknown_speed**2
            P[i, a, 2, 2] = unknown_accel**2
        seen_ns[i] = t
        confidence[i] = conf[j]
        outliers[i] = 0
    return n_out, n_restart
