"""Ball candidates from orange blobs: the false-positive filters and a confidence.

A blob is kept as a ball when its size fits a ball at that place in the image (motion blur may
stretch it), it does not lie on a robot's top (orange on a robot, or the rim of a yellow dot
blended into the dark top), and, with a field geometry, its field position is on the carpet.
"""

from __future__ import annotations

import numpy as np

from core import patterns


def on_robot_top(points_m: np.ndarray, robots_xy_m: np.ndarray,
                 robots_theta_rad: np.ndarray) -> np.ndarray:
    """True for points (N,) inside any of R robots' top outline (pattern circle cut at the
    front). ``points_m`` is (N, 2), or (R, N, 2): the points seen on each robot's own top plane.
    """
    pts = np.asarray(points_m, float)
    if pts.shape[-2] == 0 or len(robots_xy_m) == 0:
        return np.zeros(pts.shape[-2], bool)
    d = pts - robots_xy_m[:, None, :]  # (R, N, 2)
    c, s = np.cos(robots_theta_rad)[:, None], np.sin(robots_theta_rad)[:, None]
    inside = (d[..., 0] ** 2 + d[..., 1] ** 2 < patterns.PATTERN_RADIUS_M**2) & (
        c * d[..., 0] + s * d[..., 1] < patterns.PATTERN_FRONT_CUT_M)
    return inside.any(axis=0)


def size_confidence(area_px: np.ndarray, expected_px: np.ndarray) -> np.ndarray:
    """1 at the expected area, falling off with the log of the ratio (0.5 at 2x or 0.5x)."""
    ratio = np.log(np.maximum(area_px, 1e-9) / np.maximum(expected_px, 1e-9))
    return np.exp(-np.log(2.0) * (ratio / np.log(2.0)) ** 2)


def inside_field(xy_m: np.ndarray, extent_m: tuple[float, float], margin_m: float) -> np.ndarray:
    """True for field points within the carpet's half extents grown by ``margin_m``."""
    return ((np.abs(xy_m[:, 0]) <= extent_m[0] + margin_m)
            & (np.abs(xy_m[:, 1]) <= extent_m[1] + margin_m))
