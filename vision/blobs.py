"""Blobs of one colour class: outer contours, sub-pixel centroids, area and shape, vectorised.

``cv2.findContours(RETR_EXTERNAL, CHAIN_APPROX_SIMPLE)`` on the class mask (measured here 9-25x
faster than ``connectedComponentsWithStats``), then every blob's moments at once from its contour
polygon (Green's theorem, one ``np.add.reduceat`` per moment for all blobs together, instead of a
``cv2.moments`` call per blob). The polygon runs through the centres of the boundary pixels, so
its centroid is the blob's, and Pick's theorem gives the pixel count from its area and the
number of boundary pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Blobs:
    """N blobs: centroid (u, v) px, pixel count, elongation (major/minor axis) and bounding box."""

    u: np.ndarray
    v: np.ndarray
    area_px: np.ndarray
    elongation: np.ndarray
    x0: np.ndarray
    y0: np.ndarray
    x1: np.ndarray
    y1: np.ndarray

    def __len__(self) -> int:
        return len(self.u)

    @property
    def centres(self) -> np.ndarray:
        return np.stack([self.u, self.v], axis=1)

    def select(self, keep) -> Blobs:
        return Blobs(*(getattr(self, f)[keep] for f in self.__dataclass_fields__))

    def shifted(self, du, dv) -> Blobs:
        """The same blobs with coordinates moved by (du, dv) (scalars or per blob)."""
        return Blobs(self.u + du, self.v + dv, self.area_px, self.elongation, self.x0 + du,
                     self.y0 + dv, self.x1 + du, self.y1 + dv)

    @staticmethod
    def concat(parts: list[Blobs]) -> Blobs:
        if not parts:
            return EMPTY
        return Blobs(*(np.concatenate([getattr(p, f) for p in parts])
                       for f in Blobs.__dataclass_fields__))


EMPTY = Blobs(*(np.zeros(0) for _ in range(8)))


def blobs_from_contours(contours, min_area_px: float = 1.0, labels=None,
                        label_min_area_px: float = 0.0):
    """Moments of outer contours (as ``findContours`` returns them); blobs under the area dropped.

    Contours of fewer than 3 pixels are dropped first (they cannot reach a useful area). With
    ``labels`` (one per contour), returns (blobs, labels) of the blobs of at least
    ``label_min_area_px``.
    """
    if labels is None:
        contours = [c for c in contours if len(c) >= 3 or min_area_px <= 2]
    if not contours:
        return EMPTY if labels is None else (EMPTY, np.zeros(0, np.int64))
    lengths = np.fromiter((len(c) for c in contours), np.int64, len(contours))
    pts = np.concatenate(contours).reshape(-1, 2).astype(np.float64)
    starts = np.zeros(len(lengths), np.int64)
    np.cumsum(lengths[:-1], out=starts[1:])
    nxt = np.arange(1, len(pts) + 1)
    nxt[starts + lengths - 1] = starts
    x, y = pts[:, 0], pts[:, 1]
    xn, yn = x[nxt], y[nxt]
    cross = x * yn - xn * y
    steps = np.maximum(np.abs(xn - x), np.abs(yn - y))
    red = np.add.reduceat
    a2 = red(cross, starts)  # twice the signed area
    boundary = red(steps, starts)
    area = np.abs(a2) / 2
    count = area + boundary / 2 + 1  # Pick: interior + boundary lattice points
    sx = red((x + xn) * cross, starts)
    sy = red((y + yn) * cross, starts)
    sxx = red((x * x + x * xn + xn * xn) * cross, starts)
    syy = red((y * y + y * yn + yn * yn) * cross, starts)
    sxy = red((x * yn + 2 * x * y + 2 * xn * yn + xn * y) * cross, starts)
    mean_x = red(x, starts) / lengths
    mean_y = red(y, starts) / lengths
    flat = np.abs(a2) < 1e-9
    safe = np.where(flat, 1.0, a2)
    cu = np.where(flat, mean_x, sx / (3 * safe))
    cv = np.where(flat, mean_y, sy / (3 * safe))
    # central second moments of the polygon, per unit area
    mu20 = np.where(flat, 0.0, sxx / (6 * safe) - cu * cu)
    mu02 = np.where(flat, 0.0, syy / (6 * safe) - cv * cv)
    mu11 = np.where(flat, 0.0, sxy / (12 * safe) - cu * cv)
    half_tr = (mu20 + mu02) / 2
    disc = np.sqrt(np.maximum(half_tr**2 - (mu20 * mu02 - mu11**2), 0.0))
    major, minor = half_tr + disc, np.maximum(half_tr - disc, 0.0)
    # a pixel-centre polygon is half a pixel thinner than the blob each side
    elong = np.sqrt((major + 1 / 12 + 0.25) / (minor + 1 / 12 + 0.25))
    x0 = np.minimum.reduceat(x, starts)
    x1 = np.maximum.reduceat(x, starts)
    y0 = np.minimum.reduceat(y, starts)
    y1 = np.maximum.reduceat(y, starts)
    blobs = Blobs(cu, cv, count, elong, x0, y0, x1, y1)
    if labels is not None:
        keep = count >= label_min_area_px
        return (blobs, labels) if keep.all() else (blobs.select(keep), labels[keep])
    keep = count >= min_area_px
    return blobs if keep.all() else blobs.select(keep)


def find_blobs(mask: np.ndarray, min_area_px: float = 1.0) -> Blobs:
    """Blobs of a uint8 mask (non-zero = in class) with at least ``min_area_px`` pixels."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return blobs_from_contours(contours, min_area_px)


def find_class_blobs(masks, min_area_px: float = 1.0) -> tuple[Blobs, np.ndarray]:
    """Blobs of several class masks in one moments pass: (blobs, class index per blob)."""
    contours: list = []
    labels: list[np.ndarray] = []
    for k, mask in enumerate(masks):
        found, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        found = [c for c in found if len(c) >= 3] if min_area_px > 2 else list(found)
        contours += found
        labels.append(np.full(len(found), k, np.int64))
    if not contours:
        return EMPTY, np.zeros(0, np.int64)
    return blobs_from_contours(contours, 0.0, np.concatenate(labels), min_area_px)
