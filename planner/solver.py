"""Offline Ruckig problems solved one after another and read out as ``Segments``."""

from __future__ import annotations

import numpy as np
from ruckig import (
    ControlInterface,
    InputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
    Trajectory,
)

from planner.jit import kernels
from planner.segments import Segments


def _segments(raw: np.ndarray, inputs: np.ndarray, profiles, exact: np.ndarray) -> Segments:
    """``Segments`` (S = 10) from Ruckig's profiles: phase durations, jerks and durations
    ``raw`` (M, D·14 + 1) (``RuckigSolver.solve_rows``' layout) of the problems ``inputs``
    (8, M, D), laid out by the compiled ``profile_segments``, which integrates the states at
    the phase starts from the input state. For the DoFs it marks in ``exact`` (a scratch
    buffer of ≥ M·D) the states come from their Ruckig profiles ``profiles`` (M lists of D),
    with the brake pre-phase where the profile does not start from the input state (reading
    ``pr.brake`` costs more than the rest of the read-out). Without a brake its two segments
    last 0 s and are never evaluated; a one-phase brake leaves Ruckig's second brake state
    unset, so that segment gets the state it ends in."""
    d = inputs.shape[2]
    m = raw.shape[0]
    coef, n_exact = kernels().profile_segments(raw, d, inputs, exact)
    if not n_exact:
        return Segments(coef, raw[:, -1])
    flat = coef.reshape(5, -1, 10)
    for row in exact[:m * d].nonzero()[0].tolist():
        i, q = divmod(row, d)
        pr = profiles[i][q]
        pp, pv, pa = pr.p, pr.v, pr.a
        flat[1, row, 2:] = pp
        flat[2, row, 2:] = pv
        flat[3, row, 2:] = pa
        if pp[0] == inputs[0, i, q] and pv[0] == inputs[1, i, q] and pa[0] == inputs[2, i, q]:
            continue
        b = pr.brake
        bt = b.t
        second = bt[1] > 0.0
        flat[0, row, 1] = bt[0]
        flat[0, row, 2:] += bt[0] + bt[1]
        for k, vals in ((1, b.p), (2, b.v), (3, b.a)):
            flat[k, row, 0] = vals[0]
            flat[k, row, 1] = vals[1] if second else flat[k, row, 2]
        flat[4, row, :2] = b.j
    return Segments(coef, raw[:, -1])


_WORKING = Result.Working


class RuckigSolver:
    """Offline Ruckig problems of a fixed number of DoFs, solved one after another, returned as
    ``Segments``. Holds one Ruckig instance and one scratch trajectory (no state between calls).

    With ``brake=True`` the problems use Ruckig's velocity interface with target velocity 0: a
    time-optimal stop (``target`` and ``vmax`` are then ignored).
    """

    def __init__(self, dofs: int, brake: bool = False) -> None:
        self.dofs = dofs
        self._otg = Ruckig(dofs)
        self._traj = Trajectory(dofs)
        self._inp = InputParameter(dofs)
        self._inp.synchronization = Synchronization.Phase
        if brake:
            self._inp.control_interface = ControlInterface.Velocity
            self._inp.target_velocity = [0.0] * dofs
        self.brake = brake
        self._exact = np.zeros(64, bool)   # which DoFs' states are read from Ruckig (scratch)
        self.calls = 0
        self.fallbacks = 0

    def _fallback(self, inp, traj, row: int) -> None:
        """Retry a problem Ruckig could not synchronise in phase with Time synchronisation, then
        with none (numerical corner cases; the per-axis limits still hold)."""
        error = "no synchronisation found"
        for sync in (Synchronization.Time, Synchronization.No):
            inp.synchronization = sync
            try:
                result = self._otg.calculate(inp, traj)
            except RuckigError as exc:
                error = str(exc).strip().splitlines()[0]
                continue
            if result == Result.Working:
                inp.synchronization = Synchronization.Phase
                self.fallbacks += 1
                return
            error = str(result)
        inp.synchronization = Synchronization.Phase
        raise ValueError(f"trajectory problem {row} rejected by Ruckig: {error}")

    def solve(self, p0, v0, a0, target, vmax, amax, amin, jmax,
              min_duration=None) -> Segments:
        """Rest-to-target problems, one per row: every argument (M, D) (``min_duration`` (M,)).

        Each DoF's profile is read once: its phase durations and jerks, the states at the
        phase starts integrated from the input state (Ruckig's own, what
        ``Trajectory.at_time`` evaluates from, agree to 1e-13; those of a DoF with a brake
        pre-phase are read from Ruckig). Raises ``ValueError`` naming the row when Ruckig
        rejects an input.
        """
        m = len(p0)
        return self.solve_rows(np.concatenate((p0, v0, a0, target, vmax, amax, amin, jmax),
                                              dtype=float).reshape(8, m, self.dofs),
                               min_duration)

    def solve_rows(self, inputs: np.ndarray, min_duration=None) -> Segments:
        """``solve`` with its eight arguments stacked in ``inputs`` (8, M, D)."""
        m = inputs.shape[1]
        d = self.dofs
        rows = inputs.transpose(1, 0, 2).tolist()     # per problem its 8 input vectors
        mins = None if min_duration is None else np.asarray(min_duration, float).tolist()
        inp, traj, otg = self._inp, self._traj, self._otg
        # per problem: per DoF Ruckig's 7 phase durations and 7 jerks, then the duration; and
        # its profiles (copies), read only for a DoF with a brake pre-phase (``_segments``)
        buf: list[float] = []
        profiles = []
        for i, args in enumerate(rows):
            (inp.current_position, inp.current_velocity, inp.current_acceleration,
             inp.target_position, inp.max_velocity, inp.max_acceleration, inp.min_acceleration,
             inp.max_jerk) = args
            if mins is not None:
                inp.minimum_duration = mins[i]
            try:
                ok = otg.calculate(inp, traj) == _WORKING
            except RuckigError:
                ok = False
            if not ok:
                self._fallback(inp, traj, i)
            dof_profiles = traj.profiles[0]
            for pr in dof_profiles:
                buf += pr.t
                buf += pr.j
            buf.append(traj.duration)
            profiles.append(dof_profiles)
        self.calls += m
        if len(self._exact) < m * d:
            self._exact = np.zeros(2 * m * d, bool)
        return _segments(np.fromiter(buf, float, len(buf)).reshape(m, 14 * d + 1), inputs,
                         profiles, self._exact)
