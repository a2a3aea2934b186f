"""Blobs of one colour class: outer contours, sub-pixel centroids, area and shape, vectorised.

``cv2.findContours(RETR_EXTERNAL, CHAIN_APPROX_SIMPLE)`` on the class mask (measured here 9-25x
faster than ``connectedComponentsWithStats``), then every blob's moments at once from its contour
polygon (Green's theorem, one ``np.add.reduceat`` per moment for all blobs together, instead of a
``cv2.moments`` call per blob). The polygon runs through the centres of the boundary pixels;
Pick's theorem gives the blob's pixel count from its area and boundary, and the same correction
on the first moments gives the centroid of the blob's pixels (within 0.05 px of
``connectedComponentsWithStats``', where the polygon's own centroid is up to 0.3 px off for
thin blobs).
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


EMPTY = Blobs(*(np.zeros(0) for _ in range(8)))


def blobs_from_contours(contours, labels: np.ndarray,
                        min_area_px: float = 1.0) -> tuple[Blobs, np.ndarray]:
    """Moments of outer contours (as ``findContours`` returns them) and their labels (one per
    contour), for the blobs of at least ``min_area_px`` pixels."""
    if not contours:
        return EMPTY, np.zeros(0, np.int64)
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
    # centroid of the blob's pixels: the polygon's first moments, plus half of the boundary
    # pixels' (and their mean once), the first-moment analogue of Pick's theorem
    bx = red(steps * (x + xn), starts) / 2
    by = red(steps * (y + yn), starts) / 2
    sign = np.sign(a2)
    nb = np.maximum(boundary, 1.0)
    single = boundary == 0
    cu = np.where(single, mean_x, (sign * sx / 6 + bx / 2 + bx / nb) / count)
    cv = np.where(single, mean_y, (sign * sy / 6 + by / 2 + by / nb) / count)
    pu = np.where(flat, mean_x, sx / (3 * safe))  # the polygon's own centroid
    pv = np.where(flat, mean_y, sy / (3 * safe))
    # central second moments of the polygon, per unit area
    mu20 = np.where(flat, 0.0, sxx / (6 * safe) - pu * pu)
    mu02 = np.where(flat, 0.0, syy / (6 * safe) - pv * pv)
    mu11 = np.where(flat, 0.0, sxy / (12 * safe) - pu * pv)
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
    keep = count >= min_area_px
    return (blobs, labels) if keep.all() else (blobs.select(keep), labels[keep])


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
    return blobs_from_contours(contours, np.concatenate(labels), min_area_px)
