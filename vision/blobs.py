"""Blobs of one colour class: outer contours, sub-pixel centroids, area and shape, vectorised.

``cv2.findContours(RETR_EXTERNAL, CHAIN_APPROX_SIMPLE)`` on the class mask (measured here 9-25x
faster than ``connectedComponentsWithStats``), then every blob's moments at once from its contour
polygon (Green's theorem, summed vertex by vertex in one compiled loop over all contours,
``vision.kernels.contour_moments``, instead of a ``cv2.moments`` call per blob). The polygon runs
through the centres of the boundary pixels; Pick's theorem gives the blob's pixel count from its
area and boundary, and the same correction on the first moments gives the centroid of the blob's
pixels (within 0.05 px of ``connectedComponentsWithStats``', where the polygon's own centroid is
up to 0.3 px off for thin blobs).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vision.jit import kernels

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
    # one buffer of all vertices (faster than np.concatenate over many small arrays)
    return blobs_from_vertices(np.frombuffer(b"".join(contours), np.int32),
                               np.fromiter(map(len, contours), np.int64, len(contours)),
                               labels, min_area_px)


def blobs_from_vertices(vertices: np.ndarray, lengths: np.ndarray, labels: np.ndarray,
                        min_area_px: float = 1.0) -> tuple[Blobs, np.ndarray]:
    """``blobs_from_contours`` for contours given as one flat int32 buffer of their vertices
    (x0, y0, x1, y1, ...; contour after contour) and the vertex count of each."""
    if len(lengths) == 0:
        return EMPTY, np.zeros(0, np.int64)
    out = kernels().contour_moments(vertices, lengths)
    keep = out[:, AREA] >= min_area_px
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


def find_bits_blobs(bits: np.ndarray, class_bits, shared, class_of: np.ndarray,
                    min_area_px: float = 1.0, work: np.ndarray | None = None,
                    alone_rows=None) -> tuple[Blobs, np.ndarray]:
    """Blobs of every class of a classified image (class k: the pixels with ``bits &
    class_bits[k]``), ordered by class like ``find_class_blobs`` over the class masks.

    The classes flagged in ``shared`` are traced in one mask (their union) rather than one each:
    a contour pass costs a scan of the whole image, most of it empty. ``class_of[value]`` is the
    shared class of a bits value (-1: several). A traced outline whose every pixel (all of them:
    ``CHAIN_APPROX_NONE``) is of one class k is exactly the outline that class k's own mask gives
    (border following reads only the outline's pixels and the background around them); an
    outline mixing classes (colours touching) is traced again per class inside it. The one
    difference from a mask per class: a blob lying wholly inside an outline of another class
    (a speck of one colour in a dot of another) is part of that dot, not a blob of its own.
    ``alone_rows``: the bands of rows ``(start, end)`` where the classes not shared are traced
    (None: the whole image).

    The outlines are ``findContours``' (``RETR_EXTERNAL``), traced by
    ``vision.kernels.outer_contours``: the same vertices in the same order, in one buffer
    (``findContours`` costs ~1 us a contour in building one array each). ``work`` is its
    scratch (uint8, at least ``work_bytes(bits.shape, bits.dtype)``; None: allocated here).
    """
    h, w = bits.shape
    if work is None or len(work) < work_bytes(bits.shape, bits.dtype):
        work = np.empty(work_bytes(bits.shape, bits.dtype), np.uint8)
    k_ = kernels()
    vertices, lengths, labels = [], [], []  # the classes traced alone, then the shared outlines
    shared_bits = 0
    for k, (cb, sh) in enumerate(zip(class_bits, shared, strict=True)):
        if sh:
            shared_bits |= cb
            continue
        for r0, r1 in [(0, h)] if alone_rows is None else alone_rows:
            xy, n_pts = _outer_contours(bits[r0:r1], cb, work, int(r0))
            vertices.append(xy)
            lengths.append(n_pts)
            labels.append(np.full(len(n_pts), k, np.int64))
    xy, n_pts = _outer_contours(bits, shared_bits, work, 0)
    if len(n_pts):
        lo = k_.outline_class(xy, n_pts, bits.ravel(), w, class_of)
        pure = lo >= 0
        if not pure.all():  # the impure outlines, per class inside them
            more, more_labels = [], []
            ends = np.cumsum(n_pts)
            for i in np.flatnonzero(~pure).tolist():
                outline = xy[2 * (ends[i] - n_pts[i]):2 * ends[i]].reshape(-1, 1, 2)
                parts, part_labels = _split_outline(bits, outline, class_bits, shared)
                more += parts
                more_labels.append(part_labels)
            keep = np.repeat(pure, n_pts * 2)
            xy, n_pts, lo = xy[keep], n_pts[pure], lo[pure]
            vertices += [xy, np.frombuffer(b"".join(more), np.int32)]
            lengths += [n_pts, np.fromiter(map(len, more), np.int64, len(more))]
            labels += [lo, *more_labels]
        else:
            vertices.append(xy)
            lengths.append(n_pts)
            labels.append(lo)
    if not labels:
        return EMPTY, np.zeros(0, np.int64)
    blobs, label = k_.blobs_by_class(
        k_.contour_moments(np.concatenate(vertices), np.concatenate(lengths)),
        np.concatenate(labels), float(min_area_px), len(class_bits))
    return Blobs(blobs), label


def _outer_contours(bits: np.ndarray, class_bits: int, work: np.ndarray, y_offset: int):
    """``vision.kernels.outer_contours`` of the pixels of ``bits`` in ``class_bits``: the 0/1
    mask made by numpy inside ``work``'s frame (two vectorised passes through a contiguous
    buffer after the frame; OpenCV's scalar ops read an (n, 1) array as one n-channel pixel)."""
    h, w = bits.shape
    n = (h + 2) * (w + 2)
    inner = work[:n].reshape(h + 2, w + 2)[1:-1, 1:-1].view(np.bool_)
    start = -(-(n + 8) // 8) * 8
    tmp = work[start:start + bits.nbytes].view(bits.dtype).reshape(h, w)
    np.not_equal(np.bitwise_and(bits, class_bits, out=tmp), 0, out=inner)
    return kernels().outer_contours(work, h, w, y_offset)


def work_bytes(shape: tuple[int, int], dtype) -> int:
    """The size of ``find_bits_blobs``' scratch for classified images of ``shape``."""
    h, w = shape
    return -(-((h + 2) * (w + 2) + 8) // 8) * 8 + h * w * np.dtype(dtype).itemsize


def _mask(bits: np.ndarray, class_bits: int, out: np.ndarray | None) -> np.ndarray:
    if bits.dtype == np.uint8:
        return cv2.bitwise_and(bits, class_bits, dst=out)
    return cv2.compare(cv2.bitwise_and(bits, class_bits), 0, cv2.CMP_NE, dst=out)


def _split_outline(bits: np.ndarray, outline: np.ndarray, class_bits, shared):
    """The per-class outer contours (image coordinates) of the shared classes inside one traced
    outline whose pixels mix classes."""
    h, w = bits.shape
    x0, y0 = np.maximum(outline.min(axis=(0, 1)) - 1, 0)
    x1, y1 = np.minimum(outline.max(axis=(0, 1)) + 2, (w, h))
    inside = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.drawContours(inside, [outline], 0, 255, cv2.FILLED, offset=(-int(x0), -int(y0)))
    crop = bits[y0:y1, x0:x1]
    found, labels = [], []
    for k, (cb, sh) in enumerate(zip(class_bits, shared, strict=True)):
        if not sh:
            continue
        mask = cv2.bitwise_and(_mask(crop, cb, None), inside)
        more, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE,
                                   offset=(int(x0), int(y0)))
        found += more
        labels += [k] * len(more)
    return found, np.array(labels, np.int64)
