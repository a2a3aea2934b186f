"""Compiled (numba) per-blob loops of the detector: contour moments and outline classes, the
id dots of each centre and the pattern fit, the ball filters, and the window blobs.

Each kernel computes, contour by contour or centre by centre in compiled code, what the numpy
form it replaced computed with a few dozen whole-array calls (``docs/vision.md``, "Compiled
per-blob stage"): with ~100 blobs and ~20 centres a frame those calls cost more in overhead
than in work. Pixels stay with OpenCV (a per-pixel numba loop measured slower than ``cv2.LUT``
and ``cv2.multiply``). Imported lazily (``vision.jit``) so that only a process that detects
pays numba's import; compiled once and cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from core import patterns
from core.jit import JIT_OPTIONS

CENTRE_RADIUS_M = patterns.CENTER_DOT_DIAMETER_M / 2

_JIT = JIT_OPTIONS


def _array(dtype, ndim: int, readonly: bool = True):
    # any layout ("A"), read-only inputs (writable arrays convert): one compiled version each
    return types.Array(dtype, ndim, "A", readonly=readonly)


_I4_1, _I8_1 = _array(types.int32, 1), _array(types.int64, 1)
_U1_1, _U2_1 = _array(types.uint8, 1), _array(types.uint16, 1)
_C16_2, _B1_2 = _array(types.complex128, 2), _array(types.boolean, 2)
_F8_1, _B1_1 = _array(types.float64, 1), _array(types.boolean, 1)
_F8_2, _I8_2 = _array(types.float64, 2), _array(types.int64, 2)
_f8, _i8 = types.float64, types.int64


@njit(types.Array(types.float64, 2, "C")(_I4_1, _I8_1), **_JIT)
def contour_moments(vertices, lengths):
    """Per contour (vertices: flat int32 x0, y0, x1, y1, ... contour after contour; ``lengths``
    its vertex count): centroid of its pixels (u, v), pixel count, elongation and bounding box,
    the columns of ``vision.blobs.Blobs.data`` (the formulas are ``vision.blobs``')."""
    n = lengths.shape[0]
    out = np.empty((n, 8))
    start = 0
    for k in range(n):
        m = lengths[k]
        a2 = boundary = mx = my = mxx = myy = mxy = bx = by = 0.0
        x0 = y0 = math.inf
        x1 = y1 = -math.inf
        for i in range(m):
            j = start + i
            nx = start + i + 1 if i + 1 < m else start
            x, y = float(vertices[2 * j]), float(vertices[2 * j + 1])
            xn, yn = float(vertices[2 * nx]), float(vertices[2 * nx + 1])
            sx, sy = x + xn, y + yn
            cross = x * yn - xn * y
            steps = max(abs(xn - x), abs(yn - y))
            a2 += cross
            boundary += steps
            mx += sx * cross
            my += sy * cross
            mxx += (sx * sx - x * xn) * cross
            myy += (sy * sy - y * yn) * cross
            mxy += (sx * sy + x * y + xn * yn) * cross
            bx += steps * sx
            by += steps * sy
            x0, x1 = min(x0, x), max(x1, x)
            y0, y1 = min(y0, y), max(y1, y)
        bx /= 2
        by /= 2
        count = abs(a2) / 2 + boundary / 2 + 1  # Pick
        sign = 1.0 if a2 > 0 else (-1.0 if a2 < 0 else 0.0)
        nb = max(boundary, 1.0)
        if boundary == 0:  # a single pixel
            out[k, 0], out[k, 1] = float(vertices[2 * start]), float(vertices[2 * start + 1])
        else:
            out[k, 0] = (sign * mx / 6 + bx / 2 + bx / nb) / count
            out[k, 1] = (sign * my / 6 + by / 2 + by / nb) / count
        out[k, 2] = count
        if abs(a2) < 1e-9:  # a flat polygon: no second moments
            mu20 = mu02 = mu11 = 0.0
        else:
            pu, pv = mx / (3 * a2), my / (3 * a2)
            mu20 = mxx / (6 * a2) - pu * pu
            mu02 = myy / (6 * a2) - pv * pv
            mu11 = mxy / (12 * a2) - pu * pv
        half_tr = (mu20 + mu02) / 2
        disc = math.sqrt(max(half_tr * half_tr - (mu20 * mu02 - mu11 * mu11), 0.0))
        out[k, 3] = math.sqrt((half_tr + disc + 1 / 12 + 0.25)
                              / (max(half_tr - disc, 0.0) + 1 / 12 + 0.25))
        out[k, 4], out[k, 5], out[k, 6], out[k, 7] = x0, y0, x1, y1
        start += m
    return out


_BY_CLASS = types.Tuple((types.Array(types.float64, 2, "C"), types.Array(types.int64, 1, "C")))


@njit(_BY_CLASS(_F8_2, _I8_1, _f8, _i8), **_JIT)
def blobs_by_class(rows, labels, min_area_px, n_labels):
    """The blobs (``contour_moments`` rows, labels 0..``n_labels - 1``) of at least
    ``min_area_px`` pixels, and their labels, grouped by label: a stable sort by label of
    the rows kept."""
    start = np.zeros(n_labels + 1, np.int64)
    for k in range(rows.shape[0]):
        if rows[k, 2] >= min_area_px:
            start[labels[k] + 1] += 1
    for c in range(n_labels):
        start[c + 1] += start[c]
    out = np.empty((start[n_labels], 8))
    out_labels = np.empty(start[n_labels], np.int64)
    for k in range(rows.shape[0]):
        if rows[k, 2] >= min_area_px:
            c = labels[k]
            for j in range(8):
                out[start[c], j] = rows[k, j]
            out_labels[start[c]] = c
            start[c] += 1
    return out, out_labels


@njit([types.Array(types.int64, 1, "C")(_I4_1, _I8_1, bits, _i8, _I8_1)
       for bits in (_U1_1, _U2_1)], **_JIT)
def outline_class(vertices, lengths, bits, width, class_of):
    """Per outline (flat vertices as in ``contour_moments``): the class ``class_of[bits]`` all
    of its pixels share in the classified image ``bits`` (flat, rows of ``width``), or -1 when
    they mix classes or one is of several."""
    n = lengths.shape[0]
    out = np.empty(n, np.int64)
    start = 0
    for k in range(n):
        c = -2
        for i in range(start, start + lengths[k]):
            ci = class_of[bits[vertices[2 * i + 1] * width + vertices[2 * i]]]
            if c == -2:
                c = ci
            elif ci != c:
                c = -1
                break
        out[k] = max(c, -1)
        start += lengths[k]
    return out


_C16_1 = _array(types.complex128, 1)
_FIT = types.Tuple((types.Array(types.complex128, 1, "C"), types.Array(types.complex128, 1, "C"),
                    types.Array(types.int64, 2, "C"), types.Array(types.int64, 1, "C"),
                    types.Array(types.float64, 1, "C")))


@njit(_FIT(_C16_2, _B1_2, _B1_2, _f8, _f8, _C16_1, _C16_1, _i8), **_JIT)
def fit_sorted(z, valid, reliable, slot_tol_m, centre_weight, model, inv_slot_unit, anchors):
    """``vision.patterns.fit_sorted`` centre by centre (its docstring says what is fitted):
    unit, offset, slot dot per slot (C, 4), slots filled, RMS residual."""
    c_n, k_n = z.shape
    a_n = min(anchors, k_n)
    unit = np.empty(c_n, np.complex128)
    offset = np.empty(c_n, np.complex128)
    slot_dot = np.empty((c_n, 4), np.int64)
    n_filled = np.empty(c_n, np.int64)
    rms = np.empty(c_n)
    for c in range(c_n):
        best, best_score, best_unit = 0, -math.inf, 0j
        for a in range(a_n):
            ra = abs(z[c, a])
            unit_a = z[c, a] * (1.0 / (ra if ra > 0 else 1.0))  # numpy's complex / real
            for j in range(4):
                score = 0.0
                for s in range(4):
                    slot = unit_a * (model[s] * inv_slot_unit[j])
                    d2 = math.inf  # squared distance to the nearest valid dot
                    for k in range(k_n):
                        if valid[c, k]:
                            dx, dy = slot.real - z[c, k].real, slot.imag - z[c, k].imag
                            d2 = min(d2, dx * dx + dy * dy)
                    dmin = math.sqrt(d2)
                    if dmin <= slot_tol_m:
                        score += 10.0 - dmin / slot_tol_m
                if not valid[c, a]:
                    score = -math.inf
                if score > best_score or (a == 0 and j == 0):
                    best, best_score, best_unit = a * 4 + j, score, unit_a
        # the winning hypothesis' dots: the nearest to each of its slots (the first of equals)
        ja = best % 4
        wsum = centre_weight
        filled = 0
        m_bar = 0j
        p_sum = 0j
        for s in range(4):
            slot = best_unit * (model[s] * inv_slot_unit[ja])
            d2, arg = math.inf, 0
            for k in range(k_n):
                if valid[c, k]:
                    dx, dy = slot.real - z[c, k].real, slot.imag - z[c, k].imag
                    if dx * dx + dy * dy < d2:
                        d2, arg = dx * dx + dy * dy, k
            slot_dot[c, s] = arg if (math.sqrt(d2) <= slot_tol_m and valid[c, 0]) else -1
        for s in range(4):
            col = max(slot_dot[c, s], 0)
            w = 1.0 if (slot_dot[c, s] >= 0 and reliable[c, col]) else 0.0
            filled += slot_dot[c, s] >= 0
            wsum += w
            m_bar += model[s] * w
            p_sum += w * z[c, col]
        m_bar *= 1.0 / wsum
        p_bar = p_sum * (1.0 / wsum)
        corr = 0j
        for s in range(4):
            col = max(slot_dot[c, s], 0)
            w = 1.0 if (slot_dot[c, s] >= 0 and reliable[c, col]) else 0.0
            corr += w * np.conj(model[s] - m_bar) * (z[c, col] - p_bar)
        corr += centre_weight * np.conj(m_bar) * p_bar
        size = abs(corr)
        if wsum > centre_weight:
            u = corr * (1.0 / (size if size > 0 else 1.0))
        else:  # no reliable dot: the winning hypothesis' rotation
            u = best_unit * inv_slot_unit[ja]
        off = p_bar - u * m_bar
        res = 0.0
        for s in range(4):
            col = max(slot_dot[c, s], 0)
            w = 1.0 if (slot_dot[c, s] >= 0 and reliable[c, col]) else 0.0
            res += w * abs(u * model[s] + (off - z[c, col])) ** 2
        unit[c], offset[c], n_filled[c] = u, off, filled
        rms[c] = math.sqrt((res + centre_weight * abs(off) ** 2) / wsum)
    return unit, offset, slot_dot, n_filled, rms


_RING = types.Tuple((types.int64, types.Array(types.int64, 2, "C"),
                     types.Array(types.float64, 2, "C"), *_FIT.types[:2], *_FIT.types[3:]))


@njit(_RING(_C16_2, _I8_1, _I8_1, _I8_1, _F8_1, types.boolean, _F8_1, _B1_1, _f8, _f8, _f8,
            _f8, _f8, _i8, _f8, _C16_1, _C16_1, _i8), **_JIT)
def ring_fit(plane, hp, ci, di, s, divide, area, edge, ring_m, ring_tol_m, dot_area_m2,
             dot_lo, dot_hi, max_candidates, slot_tol_m, model, inv_slot_unit, anchors):
    """The id dots of each centre blob ``ci[c]`` among the dot blobs ``di``, fitted
    (``vision.detector.Detector._robots``' candidate selection, then ``fit_sorted``).

    A dot's position relative to its centre is ``plane[hp[c], dot] - plane[hp[c], ci[c]]``,
    divided by ``s[c]`` when ``divide`` (pixel mode; else ``s`` is only the scale, px per m);
    a candidate lies within ``ring_tol_m`` of the ring and has ``dot_lo``..``dot_hi`` times
    a dot's area at that scale. The ``max_candidates`` nearest the ring enter the fit (as many
    columns as the most any centre has); those cut by the border (``edge``) keep their colour
    but take no part in the pose. Returns the most candidates any centre has, and per centre
    the blob in each slot (-1: none), its distance to the centre, and the fit's unit, offset,
    slots filled and RMS residual.
    """
    c_n, d_n = ci.shape[0], di.shape[0]
    rel = np.empty((c_n, d_n), np.complex128)
    dev = np.empty((c_n, d_n))
    ok = np.zeros((c_n, d_n), np.bool_)
    n_valid = np.zeros(c_n, np.int64)
    # a loose test on the squared distance first: only dots near the ring take a square root
    near_lo = max(ring_m - ring_tol_m - 1e-9, 0.0) ** 2
    near_hi = (ring_m + ring_tol_m + 1e-9) ** 2
    for c in range(c_n):
        inv = 1.0 / s[c]
        zc = plane[hp[c], ci[c]]
        dot_px = dot_area_m2 * s[c] * s[c]
        for j in range(d_n):
            r = plane[hp[c], di[j]] - zc
            if divide:  # numpy's complex / real
                r = complex(r.real * inv, r.imag * inv)
            r2 = r.real * r.real + r.imag * r.imag
            if r2 < near_lo or r2 > near_hi:
                continue
            rel[c, j] = r
            dev[c, j] = abs(abs(r) - ring_m)
            ratio = area[di[j]] / dot_px
            ok[c, j] = (dev[c, j] <= ring_tol_m) & (ratio >= dot_lo) & (ratio <= dot_hi)
            n_valid[c] += ok[c, j]
    most = n_valid.max() if c_n else 0
    k_n = min(max_candidates, most)
    z = np.zeros((c_n, max(k_n, 1)), np.complex128)
    valid = np.zeros((c_n, max(k_n, 1)), np.bool_)
    reliable = np.zeros((c_n, max(k_n, 1)), np.bool_)
    pick = np.full((c_n, max(k_n, 1)), -1, np.int64)
    for c in range(c_n):  # the candidates nearest the ring first
        n = 0
        for j in range(d_n):
            if not ok[c, j]:
                continue
            p = min(n, k_n)  # insertion among the kept, nearest first (the first of equals)
            while p > 0 and dev[c, pick[c, p - 1]] > dev[c, j]:
                if p < k_n:
                    pick[c, p] = pick[c, p - 1]
                p -= 1
            if p < k_n:
                pick[c, p] = j
            n += 1
        for m in range(min(n, k_n)):
            z[c, m] = rel[c, pick[c, m]]
            valid[c, m] = True
            reliable[c, m] = not edge[di[pick[c, m]]]
    unit, offset, slot_col, n_filled, rms = fit_sorted(z, valid, reliable, slot_tol_m, 1.0,
                                                       model, inv_slot_unit, anchors)
    slot_blob = np.full((c_n, 4), -1, np.int64)
    slot_dist = np.zeros((c_n, 4))
    for c in range(c_n):
        for q in range(4):
            if slot_col[c, q] >= 0:
                j = pick[c, slot_col[c, q]]
                slot_blob[c, q] = di[j]
                slot_dist[c, q] = abs(rel[c, j])
    return most, slot_blob, slot_dist, unit, offset, n_filled, rms


_FITTED = types.Tuple((types.Array(types.int64, 1, "C"), types.Array(types.int64, 2, "C"),
                       types.Array(types.int64, 1, "C"), types.Array(types.float64, 1, "C"),
                       types.Array(types.complex128, 1, "C")))


@njit(_FITTED(_I8_2, _I8_1, _I8_1, _F8_1, _f8, _C16_1, _C16_1, _F8_1, _i8, _I8_1), **_JIT)
def fitted_robots(slot_blob, cls, n_filled, rms, max_rms_m, zc, offset, ratio, pink,
                  id_of_code):
    """The pattern fits of ``ring_fit`` that make robots (3 slots filled or 4, RMS residual
    within ``max_rms_m``): their indices, slot colours (0 pink, 1 green: the slot blob's class
    ``cls`` minus ``pink``; -1 no blob), ids (``id_of_code`` of the slot bits, -1 while a slot
    has no colour), confidences and positions (centre ``zc`` + fit ``offset``).

    Confidence: 1 for 4 dots, 0.7 for 3, times exp(-(rms / 8 mm)^2 / 2 - ln(ratio)^2 / (4 ln 2))
    with ``ratio`` the centre's area over a centre dot's there (empty in pixel mode: no term).
    """
    n = n_filled.shape[0]
    g = np.empty(n, np.int64)
    m = 0
    for c in range(n):
        if n_filled[c] >= 3 and rms[c] <= max_rms_m:
            g[m] = c
            m += 1
    colours = np.empty((m, 4), np.int64)
    ids = np.empty(m, np.int64)
    conf = np.empty(m, np.float64)
    origin = np.empty(m, np.complex128)
    size_term = 0.25 / math.log(2)
    for r in range(m):
        c = g[r]
        code = 0
        for q in range(4):
            b = slot_blob[c, q]
            colours[r, q] = cls[b] - pink if b >= 0 else -1
            if colours[r, q] < 0:
                code = -1
            elif code >= 0:
                code += colours[r, q] << q
        ids[r] = id_of_code[code] if code >= 0 else -1
        x = rms[c] / 0.008
        e = -0.5 * (x * x)
        if ratio.shape[0]:
            lr = math.log(ratio[c])
            e -= size_term * (lr * lr)
        conf[r] = (1.0 if n_filled[c] == 4 else 0.7) * math.exp(e)
        origin[r] = zc[c] + offset[c]
    return g[:m].copy(), colours, ids, conf, origin


@njit(**_JIT)
def _lit_mean(image, x, y, gains, tile_row, tile_col, out):
    """The 3 x 3 mean BGR (float32) into ``out`` (3,) around the nearest pixel of (x, y),
    clamped one pixel inside the image, times its lighting tile's ``gains`` (``tile_row`` of
    every image row, ``tile_col`` of every column); whether (x, y) lies one pixel inside."""
    h, w = image.shape[0], image.shape[1]
    u = int(min(max(np.rint(x), 1.0), w - 2.0))
    v = int(min(max(np.rint(y), 1.0), h - 2.0))
    for c in range(3):
        total = 0
        for dv in range(-1, 2):
            for du in range(-1, 2):
                total += image[v + dv, u + du, c]
        out[c] = np.float32(total) / np.float32(9.0) * gains[tile_row[v], tile_col[u], c]
    return x >= 1 and x <= w - 2 and y >= 1 and y <= h - 2


_BALLS = types.Tuple((types.Array(types.int64, 1, "C"), types.Array(types.complex128, 1, "C"),
                      types.Array(types.float64, 1, "C")))


@njit(_BALLS(_F8_2, _B1_1, _i8, _i8, _i8, _F8_1, _C16_2, types.boolean, _i8, _I8_1, _C16_1,
             _C16_1, _C16_1, _F8_1, _f8, _f8, _f8, _f8, _f8, _f8, _f8, _array(types.uint8, 3),
             _array(types.float32, 3), _I8_1, _I8_1), **_JIT)
def ball_candidates(d, edge, o1, t0, t1, s, plane, projected, ball_plane, robot_plane,
                    robot_xy, robot_unit, pix, extent, margin_m, ball_area_m2, area_lo,
                    area_hi, max_elongation, pattern_radius_m, front_cut_m, image, gains,
                    tile_row, tile_col):
    """The orange blobs (rows ``:o1`` of ``d``, ``Blobs.data``) that may be the ball, and their
    field positions (``vision.detector.Detector._balls``' filters, in its order).

    A ball blob is not cut by the border, not too elongated, of ``area_lo``..``area_hi`` times
    a ball's area at its scale ``s`` (no size test where ``s`` <= 0), on the carpet (half
    ``extent`` grown by ``margin_m``; none when ``extent`` is empty), off every robot top (the
    blob on that robot's plane ``robot_plane``, within the pattern radius and behind the front
    cut of the robot at ``robot_xy`` facing ``robot_unit``), and no team-colour blob (rows
    ``t0:t1``) of at least 3 px and a quarter of its area lies within the pattern radius.
    ``projected``: ``plane`` (planes, N) holds every blob on every plane (camera mode); else
    ``plane[0]`` is the pixel-mode top view, scaled by ``1 / s`` and sized by the dots.
    Returns the blobs kept, their positions and their confidence: with a size prior 1 at a
    ball's area, falling off with the log of the ratio (0.5 at 2x or 0.5x); without one
    (``s`` <= 0) larger and rounder blobs first; times the redness (R - max(G, B)) / R of
    the lit 3 x 3 mean at the blob's centre (``_lit_mean``), full weight from 0.25 (a ball is
    ~0.4-0.6, JPEG-smeared line edges that pass the orange box are hardly red).
    """
    keep = np.empty(o1, np.int64)
    xy = np.empty(o1, np.complex128)
    conf = np.empty(o1, np.float64)
    ln2 = math.log(2.0)
    bgr = np.empty(3, np.float32)
    one, full_red, zero = np.float32(1.0), np.float32(0.25), np.float32(0.0)
    n = 0
    for i in range(o1):
        area = d[i, 2]
        if d[i, 3] > max_elongation or edge[i]:
            continue
        if s[i] > 0:
            ratio = area / max(ball_area_m2 * s[i] * s[i], 1e-9)
            if ratio < area_lo or ratio > area_hi:
                continue
        if projected:
            p = plane[ball_plane, i]
            if extent.shape[0] and (abs(p.real) > extent[0] + margin_m
                                    or abs(p.imag) > extent[1] + margin_m):
                continue
        else:
            inv = 1.0 / (s[i] if s[i] > 0 else 1.0)  # numpy's complex / real
            p = complex(plane[0, i].real * inv, plane[0, i].imag * inv)
        on_top = False
        for r in range(robot_xy.shape[0]):
            top = (plane[robot_plane[r], i] if projected else p) - robot_xy[r]
            if abs(top) < pattern_radius_m and (top * np.conj(robot_unit[r])).real < front_cut_m:
                on_top = True
                break
        if on_top:
            continue
        near = False
        for t in range(t0, t1):
            if d[t, 2] < 3:
                continue
            if projected:
                reach = pattern_radius_m * s[i]
            else:
                reach = math.sqrt(d[t, 2] / math.pi) * (pattern_radius_m / CENTRE_RADIUS_M)
            if abs(pix[i] - pix[t]) < reach and d[t, 2] >= 0.25 * area:
                near = True
                break
        if near:
            continue
        keep[n], xy[n] = i, p
        if s[i] > 0:
            x = math.log(max(area, 1e-9) / max(ball_area_m2 * s[i] * s[i], 1e-9)) / ln2
            conf[n] = math.exp(-ln2 * (x * x))
        else:
            conf[n] = 0.5 * (1 - math.exp(-area / 20)) / d[i, 3]
        _lit_mean(image, d[i, 0], d[i, 1], gains, tile_row, tile_col, bgr)
        red = (bgr[2] - max(bgr[0], bgr[1])) / max(bgr[2], one)
        conf[n] *= min(max(red / full_red, zero), one)
        n += 1
    return keep[:n].copy(), xy[:n].copy(), conf[:n].copy()


_WINDOW_BLOBS = types.Tuple((types.Array(types.float64, 2, "C"), types.Array(types.int64, 1, "C"),
                             types.Array(types.boolean, 1, "C")))


@njit(_WINDOW_BLOBS(_F8_2, _I8_1, _I8_2, _I8_1, _i8, _i8), **_JIT)
def window_blobs(d, cls, windows, rows, width, height):
    """The blobs of a window mosaic (rows of ``Blobs.data``, mosaic pixels; window k of
    ``windows`` (x0, y0, x1, y1, ends excluded) at mosaic row ``rows[k]``, column 0) in image
    pixels, without those cut by a window side that is not the image's, each blob seen by two
    overlapping windows once (the first: same class, centroids within 1 px), and which touch
    the image border (``vision.detector.Detector._window_blobs``)."""
    n, n_win = d.shape[0], windows.shape[0]
    out = np.empty((n, 8))
    label = np.empty(n, np.int64)
    m = 0
    for i in range(n):
        k = 0  # the last window starting at or above the blob (rows ascend)
        while k + 1 < n_win and rows[k + 1] <= d[i, 1]:
            k += 1
        x0, y0, x1, y1 = windows[k, 0], windows[k, 1], windows[k, 2], windows[k, 3]
        r = rows[k]
        if ((x0 > 0 and d[i, 4] <= 0) or (y0 > 0 and d[i, 5] <= r)
                or (x1 < width and d[i, 6] >= x1 - x0 - 1)
                or (y1 < height and d[i, 7] >= r + y1 - y0 - 1)):
            continue
        for c in range(8):
            out[m, c] = d[i, c]
        for c in (0, 4, 6):
            out[m, c] += x0
        for c in (1, 5, 7):
            out[m, c] += y0 - r
        label[m] = cls[i]
        m += 1
    overlap = False
    for a in range(n_win):
        for b in range(a + 1, n_win):
            if (windows[a, 0] < windows[b, 2] and windows[b, 0] < windows[a, 2]
                    and windows[a, 1] < windows[b, 3] and windows[b, 1] < windows[a, 3]):
                overlap = True
    keep = np.ones(m, np.bool_)
    if overlap:  # a blob inside two overlapping windows appears twice
        for j in range(m):
            for i in range(j):
                if (label[i] == label[j] and abs(out[i, 0] - out[j, 0]) < 1.0
                        and abs(out[i, 1] - out[j, 1]) < 1.0):
                    keep[j] = False
                    break
    n_out = 0
    for j in range(m):
        n_out += keep[j]
    res = np.empty((n_out, 8))
    res_label = np.empty(n_out, np.int64)
    border = np.empty(n_out, np.bool_)
    q = 0
    for j in range(m):
        if keep[j]:
            res[q] = out[j]
            res_label[q] = label[j]
            border[q] = (out[j, 4] <= 0 or out[j, 5] <= 0 or out[j, 6] >= width - 1
                         or out[j, 7] >= height - 1)
            q += 1
    return res, res_label, border


_PLANES = types.Tuple((types.Array(types.complex128, 2, "C"), types.Array(types.int64, 1, "C"),
                       types.Array(types.float64, 1, "C")))


@njit(_PLANES(_F8_2, _F8_2, types.complex128, _F8_1, _F8_1, _I8_1, _I8_1, _F8_2), **_JIT)
def blob_planes(uv, xy, origin, plane_ratio, grid_inv, cls, class_plane, scales):
    """Every blob on every plane, its node of the detector's 33 x 25 grids and its image scale
    (``vision.detector.Detector._interpret``, camera mode).

    ``xy`` (N, 2): the blobs' pixels ``uv`` (N, 2) projected on the lowest plane (NaN: a ray
    that misses it, put far off at 1e6); blob i on plane k is ``origin + (xy_i - origin) *
    plane_ratio[k]`` (along its ray). Its node: the grid node nearest its pixel (``grid_inv``:
    nodes per pixel along u and v); its scale: ``scales[class_plane[cls[i]], node]``.
    """
    n, p = uv.shape[0], plane_ratio.shape[0]
    plane = np.empty((p, n), np.complex128)
    node = np.empty(n, np.int64)
    scale = np.empty(n, np.float64)
    for i in range(n):
        x, y = xy[i, 0], xy[i, 1]
        z = complex(x if x == x else 1e6, y if y == y else 1e6) - origin
        for k in range(p):
            plane[k, i] = origin + z * complex(plane_ratio[k], 0.0)
        gu = int(min(max(uv[i, 0] * grid_inv[0] + 0.5, 0.0), 32.0))
        gv = int(min(max(uv[i, 1] * grid_inv[1] + 0.5, 0.0), 24.0))
        node[i] = gu + 33 * gv
        scale[i] = scales[class_plane[cls[i]], node[i]]
    return plane, node, scale


@njit(types.Array(types.boolean, 1, "C")(_F8_2, _f8, _f8), **_JIT)
def on_border(d, width, height):
    """Which blobs (rows of ``Blobs.data``) touch the border of a ``width`` x ``height``
    image."""
    out = np.empty(d.shape[0], np.bool_)
    for i in range(d.shape[0]):
        out[i] = (d[i, 4] <= 0 or d[i, 5] <= 0 or d[i, 6] >= width - 1
                  or d[i, 7] >= height - 1)
    return out


@njit(types.Array(types.float64, 2, "C")(_F8_2, _f8, _f8, _f8, _f8, _F8_2, _F8_1, _f8), **_JIT)
def ssl_image_to_field(uv, focal_length, ppx, ppy, distortion, rotation, origin, height_m):
    """``core.camera.SslCamera.image_to_field`` of pixels ``uv`` (N, 2) on one plane, pixel by
    pixel (the same arithmetic; NaN where the ray does not reach the plane): for the ~100
    blobs of a frame the numpy form's dozen whole-array calls cost more than their work."""
    n = uv.shape[0]
    out = np.empty((n, 2), np.float64)
    for i in range(n):
        x = (uv[i, 0] - ppx) / focal_length
        y = (uv[i, 1] - ppy) / focal_length
        c = 1.0 + distortion * (x * x + y * y)
        x, y = x * c, y * c
        rz = x * rotation[0, 2] + y * rotation[1, 2] + rotation[2, 2]
        s = (height_m - origin[2]) / rz if rz != 0.0 else math.nan
        if not s > 0:
            out[i, 0] = out[i, 1] = math.nan
            continue
        out[i, 0] = origin[0] + s * (x * rotation[0, 0] + y * rotation[1, 0] + rotation[2, 0])
        out[i, 1] = origin[1] + s * (x * rotation[0, 1] + y * rotation[1, 1] + rotation[2, 1])
    return out


_COLOUR_AT = types.Tuple((types.Array(types.float32, 2, "C"), types.Array(types.boolean, 1, "C")))


@njit(_COLOUR_AT(_array(types.uint8, 3), _F8_2, _array(types.float32, 3), _I8_1, _I8_1),
      **_JIT)
def colour_at(image, px, gains, tile_row, tile_col):
    """``vision.detector.Detector._colour_at``: the 3 x 3 mean BGR (float32) around the
    nearest pixel of each of ``px`` (N, 2, finite; clamped one pixel inside the image) times
    its lighting tile's ``gains`` (``tile_row`` of every image row, ``tile_col`` of every
    column), and which of ``px`` lie at least one pixel inside."""
    n = px.shape[0]
    out = np.empty((n, 3), np.float32)
    ok = np.empty(n, np.bool_)
    for i in range(n):
        ok[i] = _lit_mean(image, px[i, 0], px[i, 1], gains, tile_row, tile_col, out[i])
    return out, ok


@njit(types.Array(types.int64, 1, "C")(_C16_1, _I8_1, _F8_1, _f8), **_JIT)
def strongest_apart(xy, identity, conf, distance_m):
    """Indices of the candidates (positions complex x + iy) kept, best first: a candidate with
    a valid identity (>= 0) is dropped when a better one kept has the same identity or lies
    within ``distance_m`` (greedy, by falling confidence; equal ones in index order)."""
    cand = np.flatnonzero(identity >= 0)
    cand = cand[np.argsort(-conf[cand], kind="mergesort")]
    kept = np.empty(len(cand), np.int64)
    n = 0
    for a in cand:
        for j in range(n):
            b = kept[j]
            if abs(xy[a] - xy[b]) < distance_m or identity[a] == identity[b]:
                break
        else:
            kept[n] = a
            n += 1
    return kept[:n].copy()


@njit(types.Array(types.float64, 2, "C")(
    _I8_1, _I8_1, _I8_1, _I8_1, _C16_1, _C16_1, _array(types.complex128, 3), _C16_1, _C16_1,
    _F8_1, _F8_1, _F8_1, _C16_1, types.boolean), **_JIT)
def robot_table(keep, ci, hp, node, offset, pix, jac, unit, origin, conf, fit_scale, planes,
                origin_px, projected):
    """The rows (x, y, theta, confidence, pixel u, v, height, scale) of the robots kept
    (``keep`` indexes the fitted candidates: centre blob ``ci``, plane ``hp``, heading
    ``unit``, position ``origin``, fit ``offset`` from the centre, ``conf``, ``fit_scale``).

    The pattern origin's pixel: with a camera (``projected``) the centre's pixel ``pix`` moved
    by the offset along the local derivatives ``jac[plane, node of the centre]`` (pixels per m
    along field x and y); in pixel mode ``origin_px`` as given. Headings in (-pi, pi].
    """
    out = np.empty((keep.shape[0], 8), np.float64)
    for r in range(keep.shape[0]):
        k = keep[r]
        c, h = ci[k], hp[k]
        if projected:
            off = offset[k]
            j = jac[h, node[c]]
            px = pix[c] + j[0] * complex(off.real, 0.0) + j[1] * complex(off.imag, 0.0)
        else:
            px = origin_px[k]
        theta = math.atan2(unit[k].imag, unit[k].real)
        out[r, 0], out[r, 1] = origin[k].real, origin[k].imag
        out[r, 2] = theta if theta > -math.pi else math.pi
        out[r, 3] = min(conf[k], 1.0)
        out[r, 4], out[r, 5] = px.real, px.imag
        out[r, 6], out[r, 7] = planes[h], fit_scale[k]
    return out


_CENTRES = types.Tuple((types.Array(types.int64, 1, "C"), types.Array(types.int64, 1, "C"),
                        types.Array(types.float64, 1, "C"), types.Array(types.float64, 1, "C")))


@njit(_CENTRES(_F8_2, _B1_1, _i8, _i8, _F8_1, _f8, _f8, _f8, _f8), **_JIT)
def centres_and_dots(d, edge, t0, t1, scale, max_elongation, centre_area_m2, area_lo,
                     area_hi):
    """The pattern-centre candidates among the team-colour blobs (rows ``t0:t1`` of ``d``,
    ``Blobs.data``) and the id-dot candidates (rows ``t1:``): their rows, and per centre its
    image ``scale`` and area ratio to a centre dot's there.

    A centre is not cut by the border, not too elongated and, where ``scale`` is given (camera
    mode; empty in pixel mode: scale and ratio 0), of ``area_lo``..``area_hi`` times a centre
    dot's area ``centre_area_m2`` at its scale; a dot only not too elongated."""
    ci = np.empty(t1 - t0, np.int64)
    s = np.zeros(t1 - t0, np.float64)
    ratio = np.zeros(t1 - t0, np.float64)
    n = 0
    sized = scale.shape[0] > 0
    for i in range(t0, t1):
        if not d[i, 3] <= max_elongation or edge[i]:
            continue
        if sized:
            r = d[i, 2] / max(centre_area_m2 * (scale[i] * scale[i]), 1e-9)
            if not (r >= area_lo and r <= area_hi):
                continue
            ratio[n], s[n] = r, scale[i]
        ci[n] = i
        n += 1
    di = np.empty(d.shape[0] - t1, np.int64)
    m = 0
    for i in range(t1, d.shape[0]):
        if d[i, 3] <= max_elongation:
            di[m] = i
            m += 1
    return ci[:n].copy(), di[:m].copy(), s[:n].copy(), ratio[:n].copy()


# --- pixels of the window mosaic: gathered and traced in compiled loops ----------------------
#
# Indices here are unsigned: numba checks every signed index for a negative wrap-around, which
# keeps LLVM from vectorising a row copy (measured 8x slower than the unsigned loop).

_U0, _U1, _U2, _U3, _U7, _U8 = (np.uint64(v) for v in (0, 1, 2, 3, 7, 8))
_U1_1W = types.Array(types.uint8, 1, "C")


@njit(types.void(types.Array(types.uint8, 1, "C", readonly=True), _i8, _i8, _I8_2, _I8_1,
                 _U1_1W, _i8), **_JIT)
def gather_windows(image, width, channels, windows, rows, out, out_width):
    """Window k (x0, y0, x1, y1, ends excluded) of ``windows`` of an image (flat, rows of
    ``width`` pixels of ``channels`` bytes) copied to column 0, row ``rows[k]`` of the mosaic
    ``out`` (flat, rows of ``out_width`` pixels); the rest of ``out`` is set to 0."""
    out[:] = 0
    for k in range(windows.shape[0]):
        x0, y0, x1, y1 = windows[k, 0], windows[k, 1], windows[k, 2], windows[k, 3]
        n = np.uint64((x1 - x0) * channels)
        for y in range(y0, y1):
            a = np.uint64((y * width + x0) * channels)
            o = np.uint64((rows[k] + y - y0) * out_width * channels)
            for j in range(n):
                out[o + j] = image[a + j]


@njit([types.void(types.Array(types.uint8, 1, "C", readonly=True),
                  types.Array(t, 2, "C", readonly=True), types.Array(t, 1, "C"))
       for t in (types.uint8, types.uint16)], **_JIT)
def lookup_bits(bgr, tables, out):
    """``tables[0][b] & tables[1][g] & tables[2][r]`` of every pixel of a BGR image (flat,
    three bytes a pixel) into ``out`` (flat, one value a pixel): ``cv2.split``, three
    ``cv2.LUT`` and two ``bitwise_and`` in one pass (measured 1.6x faster at both frame
    sizes, the planes never written)."""
    t0, t1, t2 = tables[0], tables[1], tables[2]
    for i in range(np.uint64(out.shape[0])):
        q = np.uint64(3) * i
        out[i] = t0[bgr[q]] & t1[bgr[q + _U1]] & t2[bgr[q + _U2]]


_CHAIN_DX = np.array([1, 1, 0, -1, -1, -1, 0, 1], np.int64)  # OpenCV's chain codes: E, NE, N..
_CHAIN_DY = np.array([0, -1, -1, -1, 0, 1, 1, 1], np.int64)
_NEW, _RIGHT = 2, 130  # OpenCV's marks of a traced border pixel: nbd, nbd | 0x80 (negative)
_CONTOURS = types.Tuple((types.Array(types.int32, 1, "C"), types.Array(types.int64, 1, "C")))


@njit(_CONTOURS(_U1_1W, _i8, _i8, _i8), **_JIT)
def outer_contours(work, height, width, y_offset):
    """``cv2.findContours(mask, RETR_EXTERNAL, CHAIN_APPROX_NONE, offset=(0, y_offset))`` of a
    0/1 ``mask`` (``height`` x ``width``) held in ``work`` inside a one-pixel frame (rows of
    ``width + 2`` bytes, the frame's contents ignored): the same contours in the same order
    (the last found first, each from its first pixel in raster order), as one flat int32
    buffer of their vertices (x0, y0, x1, y1, ...) and the vertex count of each.

    Suzuki and Abe's border following as OpenCV does it in this mode: the rows are scanned in
    raster order; an unmarked pixel after a 0 starts an outer border unless the last border
    pixel met on the row before it was marked from the inside (so blobs in the holes of other
    blobs are skipped), and the border is followed counter-clockwise, each of its pixels marked
    "right" when its east neighbour was examined and found 0, else "new". ``work`` (at least
    (height + 2) x (width + 2) + 8 bytes) is overwritten: the frame zeroed, the marks, and a
    nonzero sentinel after the frame that ends the word-at-a-time skips over the background.
    """
    h, stride = height + 2, width + 2
    ustride = np.uint64(stride)
    n = h * stride
    for j in range(stride):
        work[j] = work[n - stride + j] = 0
    for y in range(1, h - 1):
        work[y * stride] = work[y * stride + stride - 1] = 0
    work[n] = 1
    words = work[:work.shape[0] - work.shape[0] % 8].view(np.uint64)
    nbr = np.empty(16, np.uint64)  # neighbour offsets by direction, twice (negative ones wrap)
    for s in range(16):
        nbr[s] = np.uint64(_CHAIN_DX[s & 7] + _CHAIN_DY[s & 7] * stride)
    xy = np.empty(2048, np.int32)
    starts = np.zeros(64, np.int64)
    k = m = 0
    end = np.uint64(h - 1) * ustride
    i, row, row_end, last = ustride, _U0, ustride, _U0
    prev = 0
    while i < end:
        if prev == 0:  # skip the background, a word at a time up to the sentinel
            while (i & _U7) != _U0 and work[i] == 0:
                i += _U1
            while words[i >> _U3] == _U0:
                i += _U8
            while work[i] == 0:
                i += _U1
            if i >= end:
                break
        p = work[i]
        if p == prev:
            i += _U1
            continue
        while i >= row_end:  # a new row: no border met on it yet
            row = row_end
            row_end += ustride
            last = row
        if prev == 0 and p == 1:
            if work[last] != _NEW:  # none met on the row, or last left through its east
                i0 = i
                px = np.int64(i - row) - 1
                py = np.int64(row // ustride) - 1 + y_offset
                s = 4  # the first neighbour clockwise from the west (4 again: none)
                while True:
                    s = (s - 1) & 7
                    if work[i0 + nbr[s]] != 0 or s == 4:
                        break
                i1 = i0 + nbr[s]
                i3 = i0
                while True:
                    if 2 * m + 2 > xy.shape[0]:
                        grown = np.empty(2 * xy.shape[0], np.int32)
                        grown[:2 * m] = xy[:2 * m]
                        xy = grown
                    xy[2 * m] = px
                    xy[2 * m + 1] = py
                    m += 1
                    if s == 4 and i3 == i0:  # a single pixel (the trace never enters
                        # its start from the west, a 0)
                        work[i0] = _RIGHT
                        break
                    s_end = s
                    while True:  # counter-clockwise from the pixel before
                        s += 1
                        i4 = i3 + nbr[s]
                        if work[i4] != 0:
                            break
                    s &= 7
                    if 1 <= s <= s_end:
                        work[i3] = _RIGHT
                    elif work[i3] == 1:
                        work[i3] = _NEW
                    px += _CHAIN_DX[s]
                    py += _CHAIN_DY[s]
                    if i4 == i0 and i3 == i1:
                        break
                    i3 = i4
                    s = (s + 4) & 7
                k += 1
                if k + 1 > starts.shape[0]:
                    grown_s = np.zeros(2 * starts.shape[0], np.int64)
                    grown_s[:k] = starts[:k]
                    starts = grown_s
                starts[k] = m
                last = i0
                prev = work[i0]
                i += _U1
                continue
        elif p == 0 and prev == _NEW:
            last = i - _U1
        prev = p
        if prev >= _NEW:  # a traced border pixel, either mark
            last = i
        i += _U1
    lengths = np.empty(k, np.int64)
    out = np.empty(2 * m, np.int32)
    q = 0
    for c in range(k - 1, -1, -1):
        lengths[k - 1 - c] = starts[c + 1] - starts[c]
        for j in range(2 * starts[c], 2 * starts[c + 1]):
            out[q] = xy[j]
            q += 1
    return out, lengths


@njit
def _mask_rows(bits, class_bits, r0, r1, work):
    """Rows ``r0:r1`` of ``bits & class_bits`` as 0/1 inside ``work``'s frame (the layout of
    ``outer_contours``)."""
    stride = np.uint64(bits.shape[1] + 2)
    for y in range(r0, r1):
        src = bits[y]
        o = np.uint64(y - r0 + 1) * stride + _U1
        for x in range(np.uint64(bits.shape[1])):
            work[o + x] = 1 if src[x] & class_bits else 0


_MOSAIC_BLOBS = types.Tuple((*_WINDOW_BLOBS.types, types.boolean))


@njit([_MOSAIC_BLOBS(types.Array(t, 2, "C", readonly=True), _i8, _I8_1, _I8_1, _B1_1, _I8_2,
                     _I8_1, _I8_1, _f8, _i8, _i8, _i8, _U1_1W)
       for t in (types.uint8, types.uint16)], **_JIT)
def mosaic_blobs(bits, shared_bits, alone_bits, alone_labels, alone_windows, windows, rows,
                 class_of, min_area_px, n_labels, width, height, work):
    """``vision.blobs.find_bits_blobs`` and ``window_blobs`` of a window mosaic in one call
    (``vision.detector.Detector._window_blobs``): the classes of bits ``alone_bits`` (labels
    ``alone_labels``) traced in the rows of the windows flagged ``alone_windows``, the shared
    classes (``shared_bits``) in one mask, the blobs grouped by label, then mapped to the image
    (``window_blobs``'s rows: data, label, on the image border). The last item is False (and
    the rest empty) when an outline mixes classes: the caller takes the general path."""
    hm, wm = bits.shape
    xy = np.empty(0, np.int32)
    n_pts = np.empty(0, np.int64)
    labels = np.empty(0, np.int64)
    for c in range(alone_bits.shape[0]):
        for k in range(windows.shape[0]):
            if not alone_windows[k]:
                continue
            r0, r1 = rows[k], rows[k] + windows[k, 3] - windows[k, 1]
            _mask_rows(bits, alone_bits[c], r0, r1, work)
            band_xy, band_n = outer_contours(work, r1 - r0, wm, r0)
            xy = np.concatenate((xy, band_xy))
            n_pts = np.concatenate((n_pts, band_n))
            labels = np.concatenate((labels, np.full(band_n.shape[0], alone_labels[c])))
    _mask_rows(bits, shared_bits, 0, hm, work)
    shared_xy, shared_n = outer_contours(work, hm, wm, 0)
    lo = outline_class(shared_xy, shared_n, bits.ravel(), wm, class_of)
    for i in range(lo.shape[0]):
        if lo[i] < 0:
            return np.empty((0, 8)), np.empty(0, np.int64), np.empty(0, np.bool_), False
    data, label = blobs_by_class(
        contour_moments(np.concatenate((xy, shared_xy)), np.concatenate((n_pts, shared_n))),
        np.concatenate((labels, lo)), min_area_px, n_labels)
    d, cls, border = window_blobs(data, label, windows, rows, width, height)
    return d, cls, border, True


_WINDOWS = types.Tuple((types.Array(types.int64, 2, "C"), types.Array(types.boolean, 1, "C")))


@njit(_WINDOWS(_F8_2, _F8_1, _B1_1, _i8, _i8), **_JIT)
def windows_around(px, reach, ball, width, height):
    """``vision.detector.Detector._windows``: windows (x0, y0, x1, y1, ends excluded) around
    the finite pixels ``px`` (n, 2) by ``reach`` (n,), clipped to the image, and which are the
    ball's (of ``ball``); those under 3 px a side dropped."""
    n = px.shape[0]
    out = np.empty((n, 4), np.int64)
    is_ball = np.empty(n, np.bool_)
    m = 0
    for i in range(n):
        u, v, r = px[i, 0], px[i, 1], reach[i]
        if not (math.isfinite(u) and math.isfinite(v)):
            continue
        x0, y0 = max(int(u - r), 0), max(int(v - r), 0)
        x1, y1 = min(int(u + r) + 2, width), min(int(v + r) + 2, height)
        if x1 - x0 >= 3 and y1 - y0 >= 3:
            out[m, 0], out[m, 1], out[m, 2], out[m, 3] = x0, y0, x1, y1
            is_ball[m] = ball[i]
            m += 1
    return out[:m].copy(), is_ball[:m].copy()


_REACHES = types.Tuple((types.Array(types.float64, 2, "C"), types.Array(types.float64, 1, "C")))


@njit(_REACHES(_F8_2, _B1_1, _f8, _f8, _f8), **_JIT)
def track_reaches(state, is_robot, dt_s, robot_reach_m, ball_reach_m):
    """``vision.detector.Detector._track_reaches`` of tracks (rows u, v, vu, vv, scale of
    ``state``) ``dt_s`` after them: predicted pixels and reach (px), the same arithmetic."""
    n = state.shape[0]
    px = np.empty((n, 2))
    reach = np.empty(n)
    for i in range(n):
        px[i, 0] = state[i, 0] + state[i, 2] * dt_s
        px[i, 1] = state[i, 1] + state[i, 3] * dt_s
        r = state[i, 4] * (robot_reach_m if is_robot[i] else ball_reach_m)
        reach[i] = r + 0.5 * math.hypot(state[i, 2], state[i, 3]) * abs(dt_s) + 3
    return px, reach


@njit(types.void(_array(types.float64, 2, False), _I8_1, _F8_2, _I8_1, _f8), **_JIT)
def track_velocities(state, codes, old_state, old_codes, dt_s):
    """``vision.detector._Tracks.updated``: the pixel velocity (columns 2, 3 of ``state``)
    of each object (track ``codes``) also in the old tracks (the last row of its code there),
    from its move over ``dt_s``."""
    for i in range(state.shape[0]):
        for j in range(old_codes.shape[0] - 1, -1, -1):
            if old_codes[j] == codes[i]:
                state[i, 2] = (state[i, 0] - old_state[j, 0]) / dt_s
                state[i, 3] = (state[i, 1] - old_state[j, 1]) / dt_s
                break
