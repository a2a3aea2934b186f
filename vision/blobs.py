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
    """Moments of outer contours (as ``findContours`` returns them: int32 (k, 1, 2) arrays) and
    their labels (one per contour), for the blobs of at least ``min_area_px`` pixels."""
    if not contours:
        return EMPTY, np.zeros(0, np.int64)
    n = len(contours)
    lengths = np.fromiter(map(len, contours), np.int64, n)
    # one buffer of all vertices (faster than np.concatenate over many small arrays)
    xy = np.frombuffer(b"".join(contours), np.int32).astype(np.float64)
    x, y = xy[0::2], xy[1::2]
    starts = np.zeros(n, np.int64)
    np.cumsum(lengths[:-1], out=starts[1:])
    nxt = np.arange(1, len(x) + 1)
    nxt[starts + lengths - 1] = starts
    xn, yn = x[nxt], y[nxt]  # each vertex's successor
    sx, sy = x + xn, y + yn
    cross = x * yn - xn * y
    steps = np.maximum(np.abs(xn - x), np.abs(yn - y))
    red = np.add.reduceat
    a2 = red(cross, starts)  # twice the signed area
    boundary = red(steps, starts)
    count = np.abs(a2) / 2 + boundary / 2 + 1  # Pick: interior + boundary lattice points
    # the polygon's moments (Green's theorem) times 6, 6, 6, 6, 12
    mx, my = red(sx * cross, starts), red(sy * cross, starts)
    mxx = red((sx * sx - x * xn) * cross, starts)
    myy = red((sy * sy - y * yn) * cross, starts)
    mxy = red((sx * sy + x * y + xn * yn) * cross, starts)
    flat = np.abs(a2) < 1e-9
    safe = np.where(flat, 1.0, a2)
    # centroid of the blob's pixels: the polygon's first moments, plus half of the boundary
    # pixels' (and their mean once), the first-moment analogue of Pick's theorem; a single
    # pixel (no boundary) is its own vertex
    bx, by = red(steps * sx, starts) / 2, red(steps * sy, starts) / 2
    sign, nb = np.sign(a2), np.maximum(boundary, 1.0)
    out = np.empty((n, 8))
    out[:, U] = (sign * mx / 6 + bx / 2 + bx / nb) / count
    out[:, V] = (sign * my / 6 + by / 2 + by / nb) / count
    single = np.flatnonzero(boundary == 0)
    out[single, U], out[single, V] = x[starts[single]], y[starts[single]]
    out[:, AREA] = count
    # central second moments of the polygon, per unit area (none for a flat polygon)
    pu, pv = mx / (3 * safe), my / (3 * safe)  # the polygon's own centroid
    mu20 = np.where(flat, 0.0, mxx / (6 * safe) - pu * pu)
    mu02 = np.where(flat, 0.0, myy / (6 * safe) - pv * pv)
    mu11 = np.where(flat, 0.0, mxy / (12 * safe) - pu * pv)
    half_tr = (mu20 + mu02) / 2
    disc = np.sqrt(np.maximum(half_tr**2 - (mu20 * mu02 - mu11**2), 0.0))
    # a pixel-centre polygon is half a pixel thinner than the blob each side
    out[:, ELONGATION] = np.sqrt((half_tr + disc + 1 / 12 + 0.25)
                                 / (np.maximum(half_tr - disc, 0.0) + 1 / 12 + 0.25))
    out[:, X0], out[:, X1] = np.minimum.reduceat(x, starts), np.maximum.reduceat(x, starts)
    out[:, Y0], out[:, Y1] = np.minimum.reduceat(y, starts), np.maximum.reduceat(y, starts)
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
