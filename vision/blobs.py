"""Blobs of one colour class: outer contours, sub-pixel centroids, area and shape, vectorised.

``cv2.findContours(RETR_EXTERNAL, CHAIN_APPROX_SIMPLE)`` on the class mask (measured here 9-25x
faster than ``connectedComponentsWithStats``), then every blob's moments at once from its contour
polygon (Green's theorem: the per-vertex terms of all moments in one array, summed per contour by
a single ``np.add.reduceat``, instead of a ``cv2.moments`` call per blob). The polygon runs
through the centres of the boundary pixels; Pick's theorem gives the blob's pixel count from its
area and boundary, and the same correction on the first moments gives the centroid of the blob's
pixels (within 0.05 px of ``connectedComponentsWithStats``', where the polygon's own centroid is
up to 0.3 px off for thin blobs).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Columns of ``Blobs.data``.
U, V, AREA, ELONGATION, X0, Y0, X1, Y1 = range(8)


@dataclass(frozen=True)
class Blobs:
    """N blobs as the rows of one array (N, 8): centroid (u, v) px, pixel count, elongation
    (major/minor axis) and bounding box (x0, y0, x1, y1, inclusive); one row per blob so that a
    selection or a shift is one array operation."""

    data: np.ndarray

    def __len__(self) -> int:
        return len(self.data)

    u = property(lambda self: self.data[:, U])
    v = property(lambda self: self.data[:, V])
    area_px = property(lambda self: self.data[:, AREA])
    elongation = property(lambda self: self.data[:, ELONGATION])
    x0 = property(lambda self: self.data[:, X0])
    y0 = property(lambda self: self.data[:, Y0])
    x1 = property(lambda self: self.data[:, X1])
    y1 = property(lambda self: self.data[:, Y1])

    @property
    def centres(self) -> np.ndarray:
        """(N, 2) centroids (u, v)."""
        return self.data[:, U:V + 1]

    def select(self, keep) -> Blobs:
        return Blobs(self.data[keep])

    def shifted(self, du, dv) -> Blobs:
        """The same blobs with coordinates moved by (du, dv) (scalars or per blob)."""
        shift = np.zeros_like(self.data)
        shift[:, [U, X0, X1]] = np.asarray(du, float).reshape(-1, 1)
        shift[:, [V, Y0, Y1]] = np.asarray(dv, float).reshape(-1, 1)
        return Blobs(self.data + shift)


EMPTY = Blobs(np.zeros((0, 8)))


def blobs_from_contours(contours, labels: np.ndarray,
                        min_area_px: float = 1.0) -> tuple[Blobs, np.ndarray]:
    """Moments of outer contours (as ``findContours`` returns them) and their labels (one per
    contour), for the blobs of at least ``min_area_px`` pixels."""
    if not contours:
        return EMPTY, np.zeros(0, np.int64)
    n = len(contours)
    lengths = np.fromiter(map(len, contours), np.int64, n)
    p = np.concatenate(contours).reshape(-1, 2).astype(np.float64)  # vertices (M, 2)
    starts = np.zeros(n, np.int64)
    np.cumsum(lengths[:-1], out=starts[1:])
    nxt = np.arange(1, len(p) + 1)
    nxt[starts + lengths - 1] = starts
    q = p[nxt]  # each vertex's successor
    x, y, xn, yn = p[:, 0], p[:, 1], q[:, 0], q[:, 1]
    s = p + q
    # per vertex: 2 x signed area, boundary steps, the polygon's first and second moments
    # (times 6, 6, 12), the boundary pixels' first moments (x 2), the vertices' sum
    t = np.empty((len(p), 11))
    cross = t[:, 0]
    np.subtract(x * yn, xn * y, out=cross)
    steps = np.abs(q - p).max(axis=1)
    t[:, 1] = steps
    t[:, 2:4] = s * cross[:, None]
    t[:, 4:6] = (s * s - p * q) * cross[:, None]
    t[:, 6] = (s[:, 0] * s[:, 1] + x * y + xn * yn) * cross
    t[:, 7:9] = s * steps[:, None]
    t[:, 9:11] = p
    m = np.add.reduceat(t, starts, axis=0)
    lo = np.minimum.reduceat(p, starts, axis=0)
    hi = np.maximum.reduceat(p, starts, axis=0)
    a2, boundary = m[:, 0], m[:, 1]
    count = np.abs(a2) / 2 + boundary / 2 + 1  # Pick: interior + boundary lattice points
    mean = m[:, 9:11] / lengths[:, None]
    flat = np.abs(a2) < 1e-9
    safe = np.where(flat, 1.0, a2)[:, None]
    # centroid of the blob's pixels: the polygon's first moments, plus half of the boundary
    # pixels' (and their mean once), the first-moment analogue of Pick's theorem
    b = m[:, 7:9] / 2
    centre = (np.sign(a2)[:, None] * m[:, 2:4] / 6 + b / 2
              + b / np.maximum(boundary, 1.0)[:, None]) / count[:, None]
    single = boundary == 0
    polygon = m[:, 2:4] / (3 * safe)  # the polygon's own centroid
    # central second moments of the polygon, per unit area (none for a flat polygon)
    mu = np.empty((n, 3))
    mu[:, :2] = m[:, 4:6] / (6 * safe) - polygon * polygon
    mu[:, 2] = m[:, 6] / (12 * safe[:, 0]) - polygon[:, 0] * polygon[:, 1]
    mu[flat] = 0.0
    half_tr = (mu[:, 0] + mu[:, 1]) / 2
    disc = np.sqrt(np.maximum(half_tr**2 - (mu[:, 0] * mu[:, 1] - mu[:, 2] ** 2), 0.0))
    # a pixel-centre polygon is half a pixel thinner than the blob each side
    out = np.empty((n, 8))
    out[:, U:V + 1] = np.where(single[:, None], mean, centre)
    out[:, AREA] = count
    out[:, ELONGATION] = np.sqrt((half_tr + disc + 1 / 12 + 0.25)
                                 / (np.maximum(half_tr - disc, 0.0) + 1 / 12 + 0.25))
    out[:, X0:Y0 + 1] = lo
    out[:, X1:Y1 + 1] = hi
    keep = count >= min_area_px
    return (Blobs(out), labels) if keep.all() else (Blobs(out[keep]), labels[keep])


def find_class_blobs(masks, min_area_px: float = 1.0) -> tuple[Blobs, np.ndarray]:
    """Blobs of several class masks (any iterable: a mask may be overwritten once the next is
    asked for) in one moments pass: (blobs, class index per blob)."""
    contours: list = []
    counts = []
    for mask in masks:
        found, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        contours += found
        counts.append(len(found))
    if not contours:
        return EMPTY, np.zeros(0, np.int64)
    return blobs_from_contours(contours, np.repeat(np.arange(len(counts)), counts), min_area_px)
