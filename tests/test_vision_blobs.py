"""Blob moments from contours against OpenCV's own pixel counts, the pattern fit's laws, and
the compiled grouping of blobs and reading of fits against their numpy definitions."""

from __future__ import annotations

import math

import cv2
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from core import patterns
from vision import blobs as blobs_module
from vision.blobs import find_bits_blobs, find_class_blobs
from vision.jit import kernels
from vision.patterns import ID_OF_CODE, fit_patterns, read_ids


@settings(derandomize=True, max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_blob_areas_and_centroids_match_opencv(seed):
    rng = np.random.default_rng(seed)
    masks = [np.zeros((120, 160), np.uint8) for _ in range(2)]
    for k in range(12):  # one convex blob per 40 x 40 cell: no holes, no touching
        cx, cy = 20 + 40 * (k % 4), 20 + 40 * (k // 4)
        c = (int((cx + rng.uniform(-8, 8)) * 16), int((cy + rng.uniform(-8, 8)) * 16))
        axes = (int(rng.uniform(0.5, 10) * 16), int(rng.uniform(0.5, 10) * 16))
        cv2.ellipse(masks[k % 2], c, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1,
                    cv2.LINE_8, 4)
    blobs, cls = find_class_blobs(masks, 1.0)
    for k, mask in enumerate(masks):
        n, _, stats, cent = cv2.connectedComponentsWithStats(mask, connectivity=8)
        mine = np.nonzero(cls == k)[0]
        assert len(mine) == n - 1
        # match each component to the nearest blob centroid
        for j in range(1, n):
            d = np.hypot(blobs.u[mine] - cent[j, 0], blobs.v[mine] - cent[j, 1])
            i = mine[d.argmin()]
            assert blobs.area_px[i] == stats[j, cv2.CC_STAT_AREA]
            assert d.min() < 0.05  # the centroid of the blob's pixels (the polygon's: 0.3 px)
            assert blobs.x0[i] == stats[j, cv2.CC_STAT_LEFT]
            assert blobs.x1[i] == stats[j, cv2.CC_STAT_LEFT] + stats[j, cv2.CC_STAT_WIDTH] - 1


def _class_of(class_bits, shared) -> np.ndarray:
    values = np.arange(256)
    hits = np.array([(values & b) != 0 if sh else np.zeros(256, bool)
                     for b, sh in zip(class_bits, shared, strict=True)])
    return np.where(hits.sum(axis=0) == 1, hits.argmax(axis=0), -1)


@settings(derandomize=True, max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_classes_traced_together_give_each_class_masks_blobs(seed):
    """Shared classes traced in one mask give the blobs of one mask per class, also where
    blobs of different classes touch or overlap, or pixels have two classes' bits (bits 2 and
    16: one class of two boxes; 8 with 4: a pixel in two classes). Only a blob wholly inside an
    outline of another class's pixels is not reported (it is part of that blob)."""
    rng = np.random.default_rng(seed)
    class_bits, shared = [1, 2 | 16, 4, 8], [False, True, True, True]
    bits = np.zeros((90, 120), np.uint8)
    for _ in range(14):
        value = int(rng.choice([1, 2, 16, 2 | 16, 4, 8, 8 | 4, 8 | 1]))
        c = (int(rng.uniform(0, 120) * 16), int(rng.uniform(0, 90) * 16))
        axes = (int(rng.uniform(0.5, 9) * 16), int(rng.uniform(0.5, 9) * 16))
        layer = np.zeros_like(bits)
        cv2.ellipse(layer, c, axes, float(rng.uniform(0, 180)), 0, 360, value, -1,
                    cv2.LINE_8, 4)
        bits = bits | layer if rng.uniform() < 0.5 else np.where(layer > 0, layer, bits)
    want, want_cls = find_class_blobs([((bits & b) != 0).astype(np.uint8) for b in class_bits])
    got, got_cls = find_bits_blobs(bits, class_bits, shared, _class_of(class_bits, shared))
    assert got_cls.tolist() == sorted(got_cls.tolist())
    rows = {(k, *np.round(r, 9)) for k, r in zip(want_cls.tolist(), want.data, strict=True)}
    mine = {(k, *np.round(r, 9)) for k, r in zip(got_cls.tolist(), got.data, strict=True)}
    assert mine <= rows
    for k, *row in rows - mine:  # enclosed: inside the box of a bigger blob of another class
        inside = ((got_cls != k) & (got.x0 <= row[4]) & (got.y0 <= row[5]) & (got.x1 >= row[6])
                  & (got.y1 >= row[7]) & (got.area_px > row[2]))
        assert shared[k] and inside.any()


def test_classes_traced_alone_only_in_their_bands_of_rows():
    class_bits, shared = [1, 2, 4], [False, True, True]
    bits = np.zeros((60, 40), np.uint8)
    for (u, v), value in [((10, 10), 1), ((10, 45), 1), ((30, 10), 2), ((30, 45), 4)]:
        cv2.circle(bits, (u, v), 4, value, -1)
    everywhere, cls = find_bits_blobs(bits, class_bits, shared, _class_of(class_bits, shared))
    banded, cls_b = find_bits_blobs(bits, class_bits, shared, _class_of(class_bits, shared),
                                    alone_rows=[(30, 60)])
    assert cls.tolist() == [0, 0, 1, 2] and cls_b.tolist() == [0, 1, 2]
    np.testing.assert_allclose(banded.data[0], everywhere.data[cls == 0][everywhere.v[:2] > 30][0])
    np.testing.assert_allclose(banded.data[1:], everywhere.data[2:])


def test_elongation_tells_dots_from_lines():
    mask = np.zeros((100, 200), np.uint8)
    cv2.circle(mask, (40, 50), 6, 1, -1)
    cv2.rectangle(mask, (100, 48), (180, 51), 1, -1)
    blobs, _ = find_class_blobs([mask])
    by_x = np.argsort(blobs.u)
    assert blobs.elongation[by_x[0]] < 1.15
    assert blobs.elongation[by_x[1]] > 10


def pattern_dots(theta: float, missing: int | None = None, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    c, s = math.cos(theta), math.sin(theta)
    pts = patterns.ID_DOT_OFFSETS_M @ np.array([[c, s], [-s, c]])
    pts = pts + rng.normal(0, noise, pts.shape)
    keep = [j for j in range(4) if j != missing]
    return pts[keep], keep


@settings(derandomize=True, max_examples=60, deadline=None)
@given(st.floats(-math.pi, math.pi), st.sampled_from([None, 0, 1, 2, 3]),
       st.floats(-0.01, 0.01), st.floats(-0.01, 0.01))
def test_fit_recovers_heading_offset_and_slots(theta, missing, ox, oy):
    dots, slots = pattern_dots(theta, missing)
    # the centre blob is off the pattern's origin by (ox, oy); two unrelated dots nearby
    rel = np.concatenate([dots - (ox, oy), [[0.3, 0.2], [-0.05, 0.25]]])[None]
    n = len(rel[0])
    fit = fit_patterns(rel, np.ones((1, n), bool), np.ones((1, n), bool), 0.022, 0.02,
                       centre_weight=0.0)
    assert abs(math.remainder(fit.theta_rad[0] - theta, 2 * math.pi)) < 1e-9
    np.testing.assert_allclose(fit.offset_m[0], (-ox, -oy), atol=1e-9)
    want = [-1] * 4
    for i, j in enumerate(slots):
        want[j] = i
    assert fit.slot_dot[0].tolist() == want
    assert fit.n_filled[0] == len(slots)


def test_ids_read_from_slot_colours_cover_the_table():
    codes = np.array([[0 if c == "pink" else 1 for c in patterns.pattern(k)] for k in range(16)])
    assert read_ids(codes).tolist() == list(range(16))
    codes[3, 2] = -1
    assert read_ids(codes)[3] == -1


@settings(derandomize=True, max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_blobs_by_class_is_a_stable_sort_of_the_kept_moments(seed):
    """The grouping of a frame's blobs: the rows of ``contour_moments`` under the minimum
    area dropped, the rest stably sorted by label."""
    k = kernels()
    rng = np.random.default_rng(seed)
    mask = np.zeros((60, 80), np.uint8)
    for _ in range(int(rng.integers(0, 20))):
        cv2.circle(mask, (int(rng.integers(0, 80)), int(rng.integers(0, 60))),
                   int(rng.integers(0, 5)), 255, -1)
    found, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    rows = k.contour_moments(np.frombuffer(b"".join(found), np.int32),
                             np.array([len(c) for c in found], np.int64))
    labels = rng.integers(0, 5, len(found))
    min_area = float(rng.choice([1.0, 5.0, 30.0]))
    data, got = k.blobs_by_class(rows, labels, min_area, 5)
    keep = rows[:, 2] >= min_area
    order = np.argsort(labels[keep], kind="stable")
    assert got.tolist() == labels[keep][order].tolist()
    assert np.array_equal(data, rows[keep][order])


@settings(derandomize=True, max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_fitted_robots_reads_ids_and_confidences_like_the_slot_table(seed):
    """The fits kept (3+ slots, residual in bound), their ids by ``read_ids`` (-1 with a slot
    empty), and confidence 1 or 0.7 times the residual's and the centre size's factors."""
    rng = np.random.default_rng(seed)
    n, pink = int(rng.integers(0, 12)), 3
    cls = rng.integers(pink, pink + 2, 40)
    slot_blob = np.where(rng.uniform(size=(n, 4)) < 0.2, -1, rng.integers(0, 40, (n, 4)))
    n_filled = (slot_blob >= 0).sum(axis=1)
    rms = rng.uniform(0, 0.02, n)
    zc, offset = (rng.normal(size=n) + 1j * rng.normal(size=n) for _ in range(2))
    ratio = rng.uniform(0.4, 2.5, n) if rng.uniform() < 0.7 else np.zeros(0)
    g, colours, ids, conf, origin = kernels().fitted_robots(
        slot_blob, cls, n_filled, rms, 0.015, zc, offset, ratio, pink, ID_OF_CODE)
    want = np.flatnonzero((n_filled >= 3) & (rms <= 0.015))
    assert g.tolist() == want.tolist()
    want_colours = np.where(slot_blob[g] >= 0, cls[np.maximum(slot_blob[g], 0)] - pink, -1)
    assert colours.tolist() == want_colours.tolist()
    assert ids.tolist() == read_ids(want_colours).tolist()
    size = np.log(ratio[g]) ** 2 * 0.25 / math.log(2) if len(ratio) else 0.0
    np.testing.assert_allclose(conf, np.where(n_filled[g] == 4, 1.0, 0.7)
                               * np.exp(-0.5 * (rms[g] / 0.008) ** 2 - size), rtol=1e-12)
    np.testing.assert_array_equal(origin, zc[g] + offset[g])


# --- the compiled pixel passes against the OpenCV and numpy calls they replaced ----------------

@settings(derandomize=True, max_examples=300, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 40), st.integers(1, 40),
       st.floats(0.02, 0.9), st.booleans(), st.integers(0, 9))
def test_outer_contours_are_findcontours_vertex_for_vertex(seed, h, w, density, blobby,
                                                           y_offset):
    """Every vertex, in order, and the contours' order of ``findContours(RETR_EXTERNAL,
    CHAIN_APPROX_NONE)``: specks, one-pixel lines, rings with islands, blobs at the borders,
    any spare bytes after the scratch."""
    rng = np.random.default_rng(seed)
    mask = (rng.random((h, w)) < density).astype(np.uint8)
    if blobby:
        mask = cv2.dilate(mask * (rng.random((h, w)) < 0.15), np.ones((3, 3), np.uint8))
        mask[rng.random((h, w)) < 0.1] ^= 1
    work = np.full(blobs_module.work_bytes((h, w), np.uint8) + int(rng.integers(0, 9)), 77,
                   np.uint8)
    xy, lengths = blobs_module._outer_contours(mask * 3, 2, work, y_offset)
    want = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE,
                            offset=(0, y_offset))[0]
    assert lengths.tolist() == [len(c) for c in want]
    assert xy.tolist() == (np.concatenate(want).ravel().tolist() if want else [])


@settings(derandomize=True, max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([np.uint8, np.uint16]))
def test_lookup_bits_is_split_lut_and(seed, dtype):
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    tables = rng.integers(0, np.iinfo(dtype).max + 1, (3, 256)).astype(dtype)
    out = np.empty((37, 53), dtype)
    kernels().lookup_bits(image.reshape(-1), tables, out.reshape(-1))
    b, g, r = cv2.split(image)
    assert np.array_equal(out, tables[0][b] & tables[1][g] & tables[2][r])
    if dtype == np.uint8:
        lut = [cv2.LUT(p, t) for p, t in zip((b, g, r), tables, strict=True)]
        assert np.array_equal(out, cv2.bitwise_and(cv2.bitwise_and(lut[0], lut[1]), lut[2]))


@settings(derandomize=True, max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_gathered_mosaic_is_the_window_slices(seed):
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    x0, y0 = rng.integers(0, 70, 6), rng.integers(0, 50, 6)
    windows = np.stack([x0, y0, np.minimum(x0 + rng.integers(3, 30, 6), 80),
                        np.minimum(y0 + rng.integers(3, 30, 6), 60)], 1).astype(np.int64)
    rows = np.concatenate([[0], np.cumsum(windows[:-1, 3] - windows[:-1, 1] + 1)])
    shape = (int((rows + windows[:, 3] - windows[:, 1]).max()) + 1,
             int((windows[:, 2] - windows[:, 0]).max()), 3)
    want = np.zeros(shape, np.uint8)
    for (a, b, c, d), r in zip(windows.tolist(), rows.tolist(), strict=True):
        want[r:r + d - b, :c - a] = image[b:d, a:c]
    got = np.full(shape, 9, np.uint8)
    kernels().gather_windows(image.reshape(-1), 80, 3, windows, rows, got.reshape(-1), shape[1])
    assert np.array_equal(got, want)


@settings(derandomize=True, max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(-0.05, 0.2))
def test_window_kernels_are_the_numpy_expressions_they_replaced(seed, dt_s):
    """Tracking windows: predicted pixels, reaches and windows bit for bit as the numpy code
    computed them (``np.hypot``, truncating casts, clipping, the 3 px minimum)."""
    rng = np.random.default_rng(seed)
    n = 12
    state = np.column_stack([rng.uniform(-30, 810, n), rng.uniform(-30, 610, n),
                             rng.normal(0, 400, n), rng.normal(0, 400, n),
                             rng.uniform(50, 300, n)])
    state[0, 0] = np.nan
    is_robot = rng.random(n) < 0.8
    px, reach = kernels().track_reaches(state, is_robot, dt_s, 0.1, 0.1 * 0.9)
    want_px = state[:, 0:2] + state[:, 2:4] * dt_s
    want_reach = (state[:, 4] * np.where(is_robot, 0.1, 0.1 * 0.9)
                  + 0.5 * np.hypot(state[:, 2], state[:, 3]) * abs(dt_s) + 3)
    assert np.array_equal(px, want_px, equal_nan=True) and np.array_equal(reach, want_reach)
    windows, ball = kernels().windows_around(px, reach, ~is_robot, 780, 580)
    ok = np.isfinite(px).all(axis=1)
    lo = np.maximum((px[ok] - reach[ok, None]).astype(int), 0)
    hi = np.minimum((px[ok] + reach[ok, None]).astype(int) + 2, (780, 580))
    keep = ((hi - lo) >= 3).all(axis=1)
    assert np.array_equal(windows, np.concatenate([lo, hi], axis=1)[keep])
    assert np.array_equal(ball, (~is_robot)[ok][keep])
