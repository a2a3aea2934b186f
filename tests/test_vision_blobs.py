"""Blob moments from contours against OpenCV's own pixel counts, and the pattern fit's laws."""

from __future__ import annotations

import math

import cv2
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from core import patterns
from vision.blobs import find_class_blobs
from vision.patterns import fit_patterns, read_ids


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
