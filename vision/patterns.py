"""The standard pattern from blobs: which id dots belong to a centre dot, heading, id, fit quality.

Works on dot positions relative to their centre dot, in metres on the plane of the pattern (the
caller projects pixels there, or scales them in pixel mode), vectorised over all centres of a team
at once:

1. Candidates: id dots whose distance to the centre is within ``ring_tol`` of 65 mm.
2. Hypotheses: every (candidate dot, slot) pair gives a heading, the one putting that dot in that
   slot. Each hypothesis places the four slots; a slot is filled by the nearest candidate within
   ``slot_tol_m``. The hypothesis filling the most slots, then with the least total distance, wins.
   One missing dot (or one that bled into its neighbour's colour) still leaves three slots that fix
   the heading. The anchors are the three candidates nearest the ring: of four real dots, one
   is enough.
3. Refinement: a weighted rigid fit (2-D Procrustes, closed form) of the pattern model (centre +
   filled slots) to the measured dots; dots cut by the image border keep their colour but take no
   part in the fit. The fit's origin is the robot's position, its rotation the heading.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core import patterns
from vision.jit import kernels

MODEL_M = np.asarray(patterns.ID_DOT_OFFSETS_M)  # (4, 2): FL, FR, BL, BR
_MODEL_Z = MODEL_M[:, 0] + 1j * MODEL_M[:, 1]
_SLOT_UNIT = _MODEL_Z / np.abs(_MODEL_Z)
INV_SLOT_UNIT = 1 / _SLOT_UNIT
ANCHORS = 3


@dataclass(frozen=True)
class PatternFit:
    """Per centre: the heading as a unit complex factor, the origin's offset from the centre
    blob (complex, m), the dot index per slot (-1: none), the number of filled slots and the
    fit's RMS residual (m)."""

    unit: np.ndarray
    offset: np.ndarray
    slot_dot: np.ndarray
    n_filled: np.ndarray
    rms_m: np.ndarray

    @property
    def theta_rad(self) -> np.ndarray:
        return np.angle(self.unit)

    @property
    def offset_m(self) -> np.ndarray:
        """The offsets as (C, 2) x, y."""
        return np.stack([self.offset.real, self.offset.imag], 1)


def fit_patterns(rel_m: np.ndarray, valid: np.ndarray, reliable: np.ndarray,
                 ring_tol_m: float, slot_tol_m: float, centre_weight: float = 1.0) -> PatternFit:
    """Fit the pattern to C centres with K candidate dots each.

    ``rel_m`` (C, K, 2): dot positions relative to the centre blob; ``valid`` (C, K): which are
    dots at all; ``reliable`` (C, K): which may enter the position/heading fit. Points are
    handled as complex numbers x + iy, rotations as unit complex factors.
    """
    z = rel_m[..., 0] + 1j * rel_m[..., 1]
    dev = np.abs(np.abs(z) - patterns.ID_DOT_DISTANCE_M)
    cand = valid & (dev <= ring_tol_m)
    order = np.argsort(np.where(cand, dev, np.inf), axis=1, kind="stable")
    rows = np.arange(len(z))[:, None]
    fit = fit_sorted(z[rows, order], cand[rows, order], reliable[rows, order], slot_tol_m,
                     centre_weight)
    dots = np.where(fit.slot_dot >= 0, order[rows, np.maximum(fit.slot_dot, 0)], -1)
    return PatternFit(fit.unit, fit.offset, dots, fit.n_filled, fit.rms_m)


def fit_sorted(z: np.ndarray, valid: np.ndarray, reliable: np.ndarray, slot_tol_m: float,
               centre_weight: float = 1.0) -> PatternFit:
    """``fit_patterns`` for candidates already on the ring and sorted nearest the ring first
    (complex ``z`` (C, K) relative to the centre, the valid ones first in each row): the first
    three are the anchors, of four real dots one is enough."""
    if len(z) == 0:
        e = np.zeros(0, complex)
        return PatternFit(e, e, np.zeros((0, 4), int), np.zeros(0, int), np.zeros(0))
    return PatternFit(*kernels().fit_sorted(np.asarray(z, complex), valid, reliable,
                                            float(slot_tol_m), float(centre_weight), _MODEL_Z,
                                            INV_SLOT_UNIT, ANCHORS))


def slot_positions(theta_rad: np.ndarray, origin_m: np.ndarray) -> np.ndarray:
    """Plane positions (C, 4, 2) of the four id-dot slots of patterns at ``origin_m`` (C, 2)."""
    c, s = np.cos(theta_rad)[:, None], np.sin(theta_rad)[:, None]
    x = origin_m[:, 0:1] + c * MODEL_M[None, :, 0] - s * MODEL_M[None, :, 1]
    y = origin_m[:, 1:2] + s * MODEL_M[None, :, 0] + c * MODEL_M[None, :, 1]
    return np.stack([x, y], axis=-1)


def _id_table() -> np.ndarray:
    table = np.full(16, -1)
    for robot_id, colours in enumerate(patterns.PATTERNS):
        table[sum(1 << j for j, col in enumerate(colours) if col == "green")] = robot_id
    return table


#: robot id of each slot code (bit k set: slot k green), for the compiled reader too
ID_OF_CODE = _id_table()
_SLOT_BITS = 1 << np.arange(4)


def read_ids(slot_colour: np.ndarray) -> np.ndarray:
    """Robot ids (C,) from slot colours (C, 4) coded 0 pink, 1 green (-1 unknown gives -1).

    The 16 patterns are all 16 pink/green combinations, so every complete reading is an id.
    """
    code = np.maximum(slot_colour, 0) @ _SLOT_BITS
    return np.where((slot_colour >= 0).all(axis=1), ID_OF_CODE[code], -1)
