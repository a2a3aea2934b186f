"""Piecewise constant-jerk trajectories sampled with numpy: ``Segments`` (any number of
trajectories and DoFs at any number of times in one call) and ``Plan`` (translation plans, direct
or two legs end to end).

Each trajectory is read once from Ruckig's profile (``planner.solver``); sampling never calls
``Trajectory.at_time`` (equal to it to 1e-14, tested).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.jit import kernels


@dataclass(frozen=True)
class Segments:
    """M piecewise constant-jerk trajectories with D DoFs, evaluable at many times at once
    (float64 arrays, as the compiled kernels take them).

    ``coef`` (5, M, D, S) holds per segment its start time (s), and position, velocity and
    acceleration at that start and the jerk within it, start times non-decreasing along S. A
    solved problem has S = 10: 2 brake segments, Ruckig's 7 profile segments and a tail that holds
    the end state's acceleration; a two-leg plan lays its legs end to end (S = 20, ``Plan``);
    padding segments start at +inf. ``duration`` (M,) is Ruckig's (or the plan's).
    """

    coef: np.ndarray
    duration: np.ndarray

    @property
    def count(self) -> int:
        return self.coef.shape[1]

    def _index(self, t):
        """Flat index (M, D, K) into ``coef[q].reshape(-1)`` of the segment each time (K,) or
        (M, K) is in: the last one starting at or before it, and the first for a time before
        every start (as the compiled kernels do; without it the index fell into the previous
        row's +inf padding and the state came out NaN)."""
        _, m, d, s = self.coef.shape
        tk = t if t.ndim == 1 else t[:, None, None, :]
        idx = np.maximum(np.count_nonzero(self.coef[0][..., None] <= tk, axis=2), 1)
        idx += np.arange(-1, m * d * s - 1, s).reshape(m, d, 1)                # (M, D, K)
        return idx

    def _gather(self, t_s):
        """(times since segment start, p, v, a, j), each (M, D, K), for times (K,) or (M, K)."""
        t = np.asarray(t_s, dtype=float)
        seg = self.coef.reshape(5, -1).take(self._index(t), axis=1)          # (5, M, D, K)
        tt = t if t.ndim == 1 else t[:, None, :]
        return tt - seg[0], seg[1], seg[2], seg[3], seg[4]

    def at(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration (M, K, D) at times ``t_s`` ≥ 0 of shape (K,) or
        (M, K). After the end the final acceleration is held (0 for our targets), exactly like
        ``Trajectory.at_time``. Sorted times (K,) are sampled by the compiled kernel."""
        t = _sorted_times(t_s)
        if t is not None:
            pos, vel, acc = kernels().sample(self.coef, t, True)
            return pos, vel, acc
        dt, p0, v0, a0, j = self._gather(t_s)
        acc = a0 + dt * j
        vel = v0 + dt * (a0 + acc) * 0.5
        pos = p0 + dt * (v0 + dt * (a0 * 0.5 + dt * j * (1.0 / 6.0)))
        return pos.transpose(0, 2, 1), vel.transpose(0, 2, 1), acc.transpose(0, 2, 1)

    def positions(self, t_s) -> np.ndarray:
        """Positions only (M, K, D) (see ``at``)."""
        t = _sorted_times(t_s)
        if t is not None:
            return kernels().sample(self.coef, t, False)[0]
        dt, p0, v0, a0, j = self._gather(t_s)
        pos = p0 + dt * (v0 + dt * (a0 * 0.5 + dt * j * (1.0 / 6.0)))
        return pos.transpose(0, 2, 1)

    def take(self, index) -> Segments:
        """The trajectories at ``index`` (array of indices, mask or slice)."""
        return Segments(self.coef[:, index], self.duration[index])

    def shifted(self, dt_s: float) -> Segments:
        """The same trajectories started ``dt_s`` ≥ 0 later into them: evaluating the result at
        t equals evaluating these at t + ``dt_s`` (segment starts moved back, duration left
        over, never below 0)."""
        coef = self.coef.copy()
        coef[0] -= dt_s
        return Segments(coef, np.maximum(self.duration - dt_s, 0.0))

    def replaced(self, rows, other: Segments, shift_s: float = 0.0) -> Segments:
        """These trajectories shifted ``shift_s`` ≥ 0 into them (``shifted``), with rows
        ``rows`` (indices) replaced by ``other``'s (one row each): one compiled copy
        (``planner.kernels.replace_rows``, as ``Plan.replaced``)."""
        duration, other_duration = self.duration, other.duration
        coef, bounds = kernels().replace_rows(
            self.coef, duration, duration, np.asarray(rows, np.int64).reshape(-1), other.coef,
            other_duration, other_duration, _NO_ROWS, _NO_ROW, _NO_ROW, float(shift_s))
        return Segments(coef, bounds[1])

    def padded(self, s: int) -> Segments:
        """The same trajectories with ``s`` ≥ S segments (the extra ones start at +inf)."""
        have = self.coef.shape[3]
        if have == s:
            return self
        coef = np.zeros((*self.coef.shape[:3], s))
        coef[..., :have] = self.coef
        coef[0, ..., have:] = np.inf
        return Segments(coef, self.duration)

    def state_at(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration (M, D) of each trajectory at its own time ``t_s``
        (M,) ≥ 0 (see ``at``)."""
        return kernels().state_at(self.coef, np.asarray(t_s, dtype=float))

    def peak_speed(self) -> np.ndarray:
        """Upper bound (M,) of the speed |v| over each trajectory (per-axis peaks combined)."""
        return kernels().peak_speed(self.coef)


def _sorted_times(t_s) -> np.ndarray | None:
    """``t_s`` as a float array if it is one sorted row of times (K,) (what the kernel
    samples), else None."""
    t = np.asarray(t_s, dtype=float)
    if t.ndim == 1 and (len(t) < 2 or (t[1:] >= t[:-1]).all()):
        return t
    return None


def concat(parts: list[Segments]) -> Segments:
    """One ``Segments`` holding all trajectories of ``parts`` in order (padded to the most
    segments)."""
    s = max(p.coef.shape[3] for p in parts)
    return Segments(np.concatenate([p.padded(s).coef for p in parts], axis=1),
                    np.concatenate([p.duration for p in parts]))


@dataclass(frozen=True)
class Plan:
    """M translation plans, each one piecewise constant-jerk trajectory (``seg``, D = 2): a
    direct plan, or two legs laid end to end (``two_leg``), so every plan is sampled in one
    call. ``peak`` (M,) bounds each plan's speed: ``Segments.peak_speed`` of each whole leg, the
    larger of the two."""

    seg: Segments
    peak: np.ndarray

    @staticmethod
    def direct(seg: Segments) -> Plan:
        return Plan(seg, seg.peak_speed())

    @staticmethod
    def two_leg(first: Segments, n_direct: int, switch_s, leg2: Segments) -> Plan:
        """Plans from a solved batch ``first`` (M): its first ``n_direct`` rows direct, the
        others first legs followed until ``switch_s`` (M − n_direct,), then ``leg2`` (which
        starts from leg 1's state there). Direct rows get padding segments that never start.
        One compiled call (``planner.kernels.two_leg``)."""
        coef, bounds = kernels().two_leg(first.coef, first.duration, n_direct,
                                         np.asarray(switch_s, dtype=float), leg2.coef,
                                         leg2.duration)
        return Plan(Segments(coef, bounds[0]), bounds[1])

    @property
    def count(self) -> int:
        return self.seg.coef.shape[1]

    @property
    def duration(self) -> np.ndarray:
        return self.seg.duration

    def at(self, t_s):
        """Position, velocity, acceleration (M, K, 2) at times (K,) or (M, K), all ≥ 0."""
        return self.seg.at(t_s)

    def positions(self, t_s) -> np.ndarray:
        """Positions only (M, K, 2) (see ``at``)."""
        return self.seg.positions(t_s)

    def take(self, index) -> Plan:
        """The plans at ``index`` (array of indices, mask or slice); indices (int64) in one
        compiled copy (``planner.kernels.take_rows``: numpy's fancy indexing of the 4-D
        coefficients costs several times more)."""
        if isinstance(index, np.ndarray) and index.dtype == np.int64 and index.ndim == 1:
            coef, bounds = kernels().take_rows(self.seg.coef, self.peak, self.seg.duration,
                                               index)
            return Plan(Segments(coef, bounds[1]), bounds[0])
        return Plan(self.seg.take(index), self.peak[index])

    def shifted(self, dt_s: float) -> Plan:
        """The remainder of each plan from ``dt_s`` on (``Segments.shifted``); ``peak`` is kept
        (still a bound)."""
        return Plan(self.seg.shifted(dt_s), self.peak)

    def peak_speed(self) -> np.ndarray:
        """Upper bound (M,) of the speed over the plan."""
        return self.peak

    def replaced(self, rows, other: Plan, extra: Plan | None = None,
                 shift_s: float = 0.0) -> Plan:
        """These plans, shifted ``shift_s`` ≥ 0 into them (``shifted``), with rows ``rows``
        (indices) replaced by ``other``'s (one row each), followed by ``extra``'s plans (if
        any): one copy into a buffer of the most segments (one compiled call,
        ``planner.kernels.replace_rows``)."""
        x = _NO_PLAN if extra is None else extra
        coef, bounds = kernels().replace_rows(
            self.seg.coef, self.peak, self.seg.duration, np.asarray(rows, np.int64).reshape(-1),
            other.seg.coef, other.peak, other.seg.duration, x.seg.coef, x.peak, x.seg.duration,
            float(shift_s))
        return Plan(Segments(coef, bounds[1]), bounds[0])

    def replaced_split(self, rows, other: Plan, split: int, shift_s: float = 0.0) -> Plan:
        """``replaced(rows, other.take(slice(0, split)), other.take(slice(split, None)),
        shift_s)`` without building the two parts (views into ``other``'s arrays)."""
        coef, peak, duration = other.seg.coef, other.peak, other.seg.duration
        out, bounds = kernels().replace_rows(
            self.seg.coef, self.peak, self.seg.duration, np.asarray(rows, np.int64).reshape(-1),
            coef[:, :split], peak[:split], duration[:split], coef[:, split:], peak[split:],
            duration[split:], float(shift_s))
        return Plan(Segments(out, bounds[1]), bounds[0])


def concat_plans(parts: list[Plan]) -> Plan:
    """One ``Plan`` holding all plans of ``parts`` in order (two parts in one compiled copy,
    ``Plan.replaced`` with no row replaced: the same padding as ``Segments.padded``)."""
    if len(parts) == 2:
        return parts[0].replaced(_NO_INDEX, _NO_PLAN, parts[1])
    return Plan(concat([p.seg for p in parts]), np.concatenate([p.peak for p in parts]))


_NO_ROWS, _NO_ROW, _NO_INDEX = np.zeros((5, 0, 1, 1)), np.zeros(0), np.zeros(0, np.int64)
_NO_PLAN = Plan(Segments(np.zeros((5, 0, 2, 1)), np.zeros(0)), np.zeros(0))
