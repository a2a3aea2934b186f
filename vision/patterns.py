"""The standard pattern from blobs: which id dots belong to a centre dot, heading, id, fit quality.

Works on dot positions relative to their centre dot, in metres on the plane of the pattern (the
caller projects pixels there, or scales them in pixel mode), vectorised over all centres of a team
at once:

1. Candidates: id dots whose distance to the centre is within ``ring_tol`` of 65 mm.
2. Hypotheses: every (candidate dot, slot) pair gives a heading, the one putting that dot in that
   slot. Each hypothesis places the four slots; a slot is filled by the nearest candidate within
   ``slot_tol_m``. The hypothesis filling the most slots, then with the least total distance, wins.
   One missing dot (or one that bled into its neighbour's colour) still leaves three slots that fix
   the heading.
3. Refinement: a weighted rigid fit (2-D Procrustes, closed form) of the pattern model (centre +
   filled slots) to the measured dots; dots cut by the image border keep their colour but take no
   part in the fit. The fit's origin is the robot's position, its rotation the heading.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core import patterns

MODEL_M = np.asarray(patterns.ID_DOT_OFFSETS_M)  # (4, 2): FL, FR, BL, BR
_MODEL_Z = MODEL_M[:, 0] + 1j * MODEL_M[:, 1]
_SLOT_UNIT = _MODEL_Z / np.abs(_MODEL_Z)
_MODEL5_Z = np.concatenate([[0.0], _MODEL_Z])
_ANCHORS = 3


@dataclass(frozen=True)
class PatternFit:
    """Per centre: heading, origin offset from the centre blob (m), dot index per slot (-1: none),
    number of filled slots and the fit's RMS residual (m)."""

    theta_rad: np.ndarray
    offset_m: np.ndarray
    slot_dot: np.ndarray
    n_filled: np.ndarray
    rms_m: np.ndarray


def fit_patterns(rel_m: np.ndarray, valid: np.ndarray, reliable: np.ndarray,
                 ring_tol_m: float, slot_tol_m: float, centre_weight: float = 1.0) -> PatternFit:
    """Fit the pattern to C centres with K candidate dots each.

    ``rel_m`` (C, K, 2): dot positions relative to the centre blob; ``valid`` (C, K): which are
    dots at all; ``reliable`` (C, K): which may enter the position/heading fit. Points are
    handled as complex numbers x + iy, rotations as unit complex factors.
    """
    c_n = valid.shape[0]
    if c_n == 0:
        z = np.zeros(0)
        return PatternFit(z, np.zeros((0, 2)), np.zeros((0, 4), int), np.zeros(0, int), z)
    z = rel_m[..., 0] + 1j * rel_m[..., 1]  # (C, K)
    r = np.abs(z)
    cand = valid & (np.abs(r - patterns.ID_DOT_DISTANCE_M) <= ring_tol_m)
    # hypothesis (k, j): anchor dot k sits in slot j -> rotation z_k / |z_k| / slot_j. The
    # anchors are the candidates nearest the ring: of four real dots, one is enough.
    n_anchor = min(_ANCHORS, z.shape[1])
    anchor = np.argsort(np.where(cand, np.abs(r - patterns.ID_DOT_DISTANCE_M), np.inf),
                        axis=1)[:, :n_anchor]
    rows = np.arange(c_n)[:, None]
    za, ra = z[rows, anchor], r[rows, anchor]
    rot = (za / np.where(ra > 0, ra, 1.0))[:, :, None] / _SLOT_UNIT[None, None, :]  # (C, A, 4)
    slots = rot[..., None] * _MODEL_Z  # (C, A, 4, 4 slots)
    dx = slots.real[..., None] - rel_m[:, None, None, None, :, 0]
    dy = slots.imag[..., None] - rel_m[:, None, None, None, :, 1]
    d2 = dx * dx + dy * dy + np.where(cand, 0.0, np.inf)[:, None, None, None, :]
    nearest = d2.argmin(axis=-1)
    dmin = np.sqrt(d2.min(axis=-1))
    filled = dmin <= slot_tol_m
    score = filled.sum(-1) * 10.0 - np.where(filled, dmin, 0.0).sum(-1) / slot_tol_m
    score[~cand[rows, anchor]] = -np.inf
    score = score.reshape(c_n, -1)
    best = score.argmax(axis=1)
    rows = np.arange(c_n)
    bk, bj = np.divmod(best, 4)
    slot_dot = np.where(filled[rows, bk, bj], nearest[rows, bk, bj], -1)
    slot_dot[~np.isfinite(score[rows, best])] = -1
    n_filled = (slot_dot >= 0).sum(axis=1)
    # weighted rigid fit of the model (centre + slots) to the measured points (0 + dots)
    idx = np.maximum(slot_dot, 0)
    meas = np.zeros((c_n, 5), complex)
    meas[:, 1:] = z[rows[:, None], idx]
    w = np.empty((c_n, 5))
    w[:, 0] = centre_weight
    w[:, 1:] = (slot_dot >= 0) & reliable[rows[:, None], idx]
    wsum = w.sum(axis=1)
    m_bar = (w * _MODEL5_Z).sum(1) / wsum
    p_bar = (w * meas).sum(1) / wsum
    corr = (w * np.conj(_MODEL5_Z[None] - m_bar[:, None]) * (meas - p_bar[:, None])).sum(1)
    fitted = w[:, 1:].sum(1) > 0
    unit = np.where(fitted, corr / np.where(np.abs(corr) > 0, np.abs(corr), 1.0),
                    rot[rows, bk, bj])
    offset = p_bar - unit * m_bar
    res = np.abs(unit[:, None] * _MODEL5_Z[None] + offset[:, None] - meas) ** 2
    rms = np.sqrt((w * res).sum(1) / wsum)
    return PatternFit(theta_rad=np.angle(unit), offset_m=np.stack([offset.real, offset.imag], 1),
                      slot_dot=slot_dot, n_filled=n_filled, rms_m=rms)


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


_ID_OF_CODE = _id_table()


def read_ids(slot_colour: np.ndarray) -> np.ndarray:
    """Robot ids (C,) from slot colours (C, 4) coded 0 pink, 1 green (-1 unknown gives -1).

    The 16 patterns are all 16 pink/green combinations, so every complete reading is an id.
    """
    known = (slot_colour >= 0).all(axis=1)
    code = (np.clip(slot_colour, 0, 1) << np.arange(4)).sum(axis=1)
    return np.where(known, _ID_OF_CODE[code], -1)
