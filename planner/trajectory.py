"""Ruckig trajectories for omni robots: 2-D limit split, θ short way round, numpy sampling,
wheel budget, latency prediction and the feed-forward + feedback command law.

Translation (x, y) is one 2-DoF Ruckig problem with Phase synchronisation; θ is a 1-DoF problem
whose ``minimum_duration`` is the translation's duration. (Measured with ruckig 0.19.4: in a 3-DoF
problem a θ DoF with ``Synchronization.No`` still stretches x and y to θ's duration, so a slow
rotation would slow the drive; spreading θ over the drive also lowers its peak rate, which leaves
more of the wheel-speed budget to translation.)

Limits: Ruckig's are per axis. With a split angle ψ the axis limits are L·cos ψ (x) and L·sin ψ (y)
for speed, jerk, acceleration toward the goal (``max_accel``) and acceleration away from it
(``max_brake``); since cos² + sin² = 1 any motion inside that box keeps |v| ≤ V, |a| ≤ max(A, B)
and the acceleration along the box diagonal ≤ A, in every direction. ψ is the direction of the
displacement, clamped so the current velocity and acceleration fit inside the box (and the velocity
cannot overshoot it under the jerk limit); see docs/planner.md.

All functions are vectorised over robots (leading axis N); the only per-robot Python loop is the
one Ruckig call per problem.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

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

from control.kinematics import WheelLayout
from core.geometry import angle_diff, wrap_angle

_PSI_MIN = 1e-3
_C_MIN, _C_MAX = math.sin(_PSI_MIN), math.cos(_PSI_MIN)
_BIN_MIN = 8  # sorted sample times from which Segments bins segment starts instead of comparing


@dataclass(frozen=True)
class Segments:
    """M piecewise constant-jerk trajectories with D DoFs, evaluable at many times at once.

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
        """Flat index (M, D, K) into ``coef[q].reshape(-1)`` of the segment each time is in: the
        last one starting at or before it. Times (K,) sorted ascending are binned once per
        segment start (``searchsorted`` + ``bincount``) instead of comparing every pair."""
        _, m, d, s = self.coef.shape
        rows = m * d
        if t.ndim == 1 and len(t) >= _BIN_MIN and rows and (t[1:] >= t[:-1]).all():
            k = len(t)
            pos = np.searchsorted(t, self.coef[0].reshape(rows, s))
            pos += np.arange(0, rows * (k + 1), k + 1)[:, None]
            idx = np.bincount(pos.reshape(-1), minlength=rows * (k + 1)).reshape(rows, k + 1)
            idx = np.cumsum(idx[:, :k], axis=1)
            idx += np.arange(-1, rows * s - 1, s)[:, None]
            return idx.reshape(m, d, k)
        tk = t if t.ndim == 1 else t[:, None, None, :]
        idx = np.count_nonzero(self.coef[0][..., None] <= tk, axis=2)          # (M, D, K)
        idx += np.arange(-1, rows * s - 1, s).reshape(m, d, 1)
        return idx

    def _gather(self, t_s):
        """(times since segment start, p, v, a, j), each (M, D, K), for times (K,) or (M, K)."""
        t = np.asarray(t_s, dtype=float)
        seg = np.take(self.coef.reshape(5, -1), self._index(t), axis=1)      # (5, M, D, K)
        tt = t if t.ndim == 1 else t[:, None, :]
        return tt - seg[0], seg[1], seg[2], seg[3], seg[4]

    def at(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration (M, K, D) at times ``t_s`` ≥ 0 of shape (K,) or
        (M, K). After the end the final acceleration is held (0 for our targets), exactly like
        ``Trajectory.at_time``."""
        dt, p0, v0, a0, j = self._gather(t_s)
        acc = a0 + dt * j
        vel = v0 + dt * (a0 + acc) * 0.5
        pos = p0 + dt * (v0 + dt * (a0 * 0.5 + dt * j * (1.0 / 6.0)))
        return pos.transpose(0, 2, 1), vel.transpose(0, 2, 1), acc.transpose(0, 2, 1)

    def positions(self, t_s) -> np.ndarray:
        """Positions only (M, K, D) (see ``at``)."""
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
        t = np.asarray(t_s, dtype=float)
        _, m, d, s = self.coef.shape
        idx = np.count_nonzero(self.coef[0] <= t[:, None, None], axis=2)            # (M, D)
        idx += np.arange(-1, m * d * s - 1, s).reshape(m, d)
        _, p0, v0, a0, j = seg = np.take(self.coef.reshape(5, -1), idx, axis=1)
        dt = t[:, None] - seg[0]
        acc = a0 + dt * j
        vel = v0 + dt * (a0 + acc) * 0.5
        pos = p0 + dt * (v0 + dt * (a0 * 0.5 + dt * j * (1.0 / 6.0)))
        return pos, vel, acc

    def peak_speed(self) -> np.ndarray:
        """Upper bound (M,) of the speed |v| over each trajectory (per-axis peaks combined)."""
        t0, _, v, a, j = self.coef
        seg_len = np.empty_like(t0)
        np.subtract(t0[..., 1:], t0[..., :-1], out=seg_len[..., :-1])
        seg_len[..., -1] = 0.0
        jerky = j != 0.0
        tau = -a / np.where(jerky, j, 1.0)
        tau = np.where(jerky & (tau > 0.0) & (tau < seg_len), tau, 0.0)
        v_int = v + tau * (a + tau * j * 0.5)
        peak = np.maximum(np.abs(v), np.abs(v_int)).max(axis=-1)
        return np.sqrt((peak * peak).sum(axis=-1))


def concat(parts: list[Segments]) -> Segments:
    """One ``Segments`` holding all trajectories of ``parts`` in order (padded to the most
    segments)."""
    s = max(p.coef.shape[3] for p in parts)
    return Segments(np.concatenate([p.padded(s).coef for p in parts], axis=1),
                    np.concatenate([p.duration for p in parts]))


def _segments(raw: np.ndarray, brakes, duration) -> Segments:
    """``Segments`` (S = 10) from Ruckig's profiles (M, D, 38) (``RuckigSolver.solve``'s layout)
    and the brake pre-phases ``brakes`` [(flat DoF row, brake profile)]. Without a brake its two
    segments last 0 s and are never evaluated; a one-phase brake leaves Ruckig's second brake
    state unset, so that segment gets the state it ends in."""
    m, d, _ = raw.shape
    coef = np.zeros((5, m, d, 10))
    flat = coef.reshape(5, m * d, 10)
    np.cumsum(raw[..., 0:7], axis=-1, out=coef[0, ..., 3:])
    coef[1:4, ..., 2:] = raw[..., 7:31].reshape(m, d, 3, 8).transpose(2, 0, 1, 3)
    coef[4, ..., 2:9] = raw[..., 31:38]
    for row, b in brakes:
        bt = b.t
        second = bt[1] > 0.0
        flat[0, row, 1] = bt[0]
        flat[0, row, 2:] += bt[0] + bt[1]
        for q, vals in ((1, b.p), (2, b.v), (3, b.a)):
            flat[q, row, 0] = vals[0]
            flat[q, row, 1] = vals[1] if second else flat[q, row, 2]
        flat[4, row, :2] = b.j
    return Segments(coef, duration)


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

        Each DoF's profile is read once, with the states Ruckig integrated at its phase starts
        (what ``Trajectory.at_time`` evaluates from). Raises ``ValueError`` naming the row when
        Ruckig rejects an input.
        """
        rows = [np.asarray(x, dtype=float).tolist() for x in
                (p0, v0, a0, target, vmax, amax, amin, jmax)]
        m = len(rows[0])
        mins = None if min_duration is None else np.asarray(min_duration, float).tolist()
        inp, traj, otg = self._inp, self._traj, self._otg
        working = Result.Working
        buf: list[float] = []        # per DoF: Ruckig's 7 phase durations, p, v, a (8), jerk (7)
        brakes = []                  # (DoF row, brake profile) of profiles with a brake pre-phase
        dur: list[float] = []
        for i, args in enumerate(zip(*rows, strict=True)):
            (inp.current_position, inp.current_velocity, inp.current_acceleration,
             inp.target_position, inp.max_velocity, inp.max_acceleration, inp.min_acceleration,
             inp.max_jerk) = args
            if mins is not None:
                inp.minimum_duration = mins[i]
            try:
                ok = otg.calculate(inp, traj) == working
            except RuckigError:
                ok = False
            if not ok:
                self._fallback(inp, traj, i)
            dur.append(traj.duration)
            for pr in traj.profiles[0]:
                b = pr.brake
                if b.duration > 0.0:
                    brakes.append((len(buf) // 38, b))
                buf += pr.t
                buf += pr.p
                buf += pr.v
                buf += pr.a
                buf += pr.j
        self.calls += m
        return _segments(np.fromiter(buf, float, len(buf)).reshape(m, self.dofs, 38), brakes,
                         np.array(dur))


@dataclass(frozen=True)
class AxisLimits:
    """Per-axis Ruckig limits (M, 2) for x and y, and the start velocity and acceleration made to
    fit them (velocity only by rounding; acceleration as ``split_limits`` says)."""

    v0: np.ndarray
    vmax: np.ndarray
    amax: np.ndarray
    amin: np.ndarray
    jmax: np.ndarray
    a0: np.ndarray
    share: np.ndarray


def split_limits(disp, v0, a0, speed, accel, brake, jerk) -> AxisLimits:
    """Per-axis limits for 2-D motion with displacement ``disp`` (M, 2) from state (v0, a0).

    ``speed``, ``accel``, ``brake``, ``jerk`` are 2-D limits, (M,) or scalars. With c = cos ψ,
    s = sin ψ the axis limits are L·c and L·s. ψ is the displacement's direction, clamped into the
    interval where the start state fits the box: |a0| within the accelerating or braking side, and
    the velocity unable to overshoot when its acceleration is ramped to zero at the jerk limit,
    i.e. share f ≥ (σ|v| + √(v² + 2V·a²/J)) / 2V (σ = +1 if a speeds up, −1 if it slows) and
    f ≥ |v|/V. Velocity has priority: if v0 and a0 cannot both fit, only v0 is fitted and a0 is
    clipped into the box (velocity stays continuous); if |v0| exceeds ``speed``, ψ follows v0 so
    Ruckig brakes along a straight line.
    """
    disp, v0, a0 = (np.asarray(x, dtype=float) for x in (disp, v0, a0))
    spd, acc, brk, jrk = (np.asarray(x, dtype=float).reshape(-1, 1)
                          for x in (speed, accel, brake, jerk))
    toward_pos = disp >= 0.0
    up_lim = np.where(toward_pos, acc, brk)                          # toward +axis
    down_lim = np.where(toward_pos, brk, acc)                        # toward -axis
    av, aa = np.abs(v0), np.abs(a0)
    nv = av / spd
    side = np.where(a0 >= 0.0, up_lim, down_lim)
    root = np.sqrt(v0 * v0 + 2.0 * spd * a0 * a0 / jrk)
    need = np.maximum(np.maximum(aa / side, nv),
                      (np.where(a0 * v0 > 0.0, av, -av) + root) / (2.0 * spd))
    c_lo = need[:, 0]
    c_hi = np.sqrt(np.maximum(1.0 - need[:, 1] ** 2, 0.0))
    ok = (need[:, 1] <= 1.0) & (c_lo <= c_hi)
    all_ok = bool(ok.all())
    if not all_ok:
        vel_ok = nv[:, 0] ** 2 + nv[:, 1] ** 2 <= 1.0
        c_lo = np.where(ok, c_lo, nv[:, 0])
        c_hi = np.where(ok, c_hi, np.sqrt(np.maximum(1.0 - nv[:, 1] ** 2, 0.0)))
    dist = np.hypot(disp[:, 0], disp[:, 1])
    v_abs = np.hypot(v0[:, 0], v0[:, 1])
    c_vel = np.where(v_abs > 1e-9, av[:, 0] / np.maximum(v_abs, 1e-12), math.sqrt(0.5))
    c_des = np.where(dist > 1e-9, np.abs(disp[:, 0]) / np.maximum(dist, 1e-12), c_vel)
    c = np.minimum(np.maximum(c_des, c_lo), np.maximum(c_lo, c_hi))
    if not all_ok:
        over = ~ok & ~vel_ok
        c = np.where(over, c_vel, c)
    share = np.empty_like(disp)
    share[:, 0] = np.minimum(np.maximum(c, _C_MIN), _C_MAX)
    share[:, 1] = np.sqrt(1.0 - share[:, 0] * share[:, 0])
    vmax = spd * share
    jmax = jrk * share
    up = up_lim * share
    down = down_lim * share
    a_fit = np.minimum(np.maximum(a0, -down), up)
    cut = a_fit * v0 > 0.0
    if not all_ok:
        cut &= ~over[:, None]
    if cut.any():
        a_cap = np.sqrt(2.0 * jmax * np.maximum(vmax - av, 0.0))
        a_fit = np.where(cut, np.minimum(np.maximum(a_fit, -a_cap), a_cap), a_fit)
    v_fit = np.where(av <= vmax * (1.0 + 1e-9), np.minimum(np.maximum(v0, -vmax), vmax), v0)
    return AxisLimits(v0=v_fit, vmax=vmax, amax=up, amin=-down, jmax=jmax, a0=a_fit,
                      share=share)


def brake_limits(v0, a0, decel, jerk):
    """Per-axis (decel (M, 2), jerk (M, 2), a0 fitted (M, 2)) for a stop along the velocity:
    the box is aligned with v0 so braking stays on a straight line with |a| ≤ ``decel``."""
    v0 = np.asarray(v0, dtype=float)
    psi = np.clip(np.arctan2(np.abs(v0[:, 1]), np.abs(v0[:, 0])), _PSI_MIN,
                  np.pi / 2 - _PSI_MIN)
    share = np.stack([np.cos(psi), np.sin(psi)], axis=1)
    amax = decel * share
    return amax, jerk * share, np.clip(np.asarray(a0, dtype=float), -amax, amax)


def unwrap_target(theta0_rad, goal_rad):
    """Goal angle expressed next to θ0 so that θ takes the short way round (|Δ| ≤ π)."""
    return np.asarray(theta0_rad) + angle_diff(goal_rad, theta0_rad)


@lru_cache(maxsize=8)
def _wheel_rows(layout: WheelLayout) -> tuple[np.ndarray, np.ndarray]:
    """‖J_i,xy‖ and |J_i,ω| (n,) of a layout's wheels (layouts are immutable: computed once)."""
    jac = layout.jacobian
    return np.hypot(jac[:, 0], jac[:, 1]), np.abs(jac[:, 2])


def rotation_budget(layout: WheelLayout, speed_mps, headroom_frac: float, omega_cap_radps,
                    omega_floor_radps) -> np.ndarray:
    """Largest |ω| (rad/s) that, added to translation at ``speed_mps``, needs no wheel speed above
    (1 − headroom)·limit, whatever the direction of travel.

    Wheel i needs |J_i·(v, ω)| ≤ ‖J_i,xy‖·|v| + |J_i,ω|·|ω|, tight for the worst direction, so the
    budget is min_i ((1 − h)·ω_max − ‖J_i,xy‖·|v|) / |J_i,ω|, clipped to [floor, cap].
    """
    row_xy, row_w = _wheel_rows(layout)
    limit = (1.0 - headroom_frac) * layout.max_wheel_speed_radps
    v = np.asarray(speed_mps, dtype=float)[..., None]
    w = ((limit - row_xy * v) / row_w).min(axis=-1)
    return np.minimum(np.maximum(w, omega_floor_radps), omega_cap_radps)


def translation_cap(layout: WheelLayout, headroom_frac: float, omega_floor_radps: float) -> float:
    """Largest translational speed that still leaves ``omega_floor`` of rotation on the wheels."""
    jac = layout.jacobian
    row_xy = np.hypot(jac[:, 0], jac[:, 1])
    limit = (1.0 - headroom_frac) * layout.max_wheel_speed_radps
    return float(np.min((limit - np.abs(jac[:, 2]) * omega_floor_radps) / row_xy))


def wheel_demand(layout: WheelLayout, vel_field, theta_rad) -> np.ndarray:
    """Peak |wheel speed| (rad/s) needed by field-frame velocities (…, 3) of robots at θ."""
    v = np.asarray(vel_field, dtype=float)
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    body = np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1], v[..., 2]],
                    axis=-1)
    return np.max(np.abs(layout.wheel_speeds(body)), axis=-1)


class LatencyPredictor:
    """Predicts each robot's pose and velocity at the instant a new command takes effect.

    The state is valid at ``t_state``; between then and the effect instant the robot obeys
    commands already sent. Those body-frame commands run through a first-order actuator model in
    the robot frame (ḃ = (u − b)/τ, exact per held command) while the pose integrates R(θ)·b
    (rotated by the mid-piece heading): a Smith-predictor form in which the measured pose closes
    the loop and the model supplies the motion over the latency. The model's body velocity at
    ``t_state`` replaces the (lagging, noisy) measured one unless they differ by more than
    ``reset_mps`` / ``reset_radps`` (robot bumped, or not commanded yet).
    """

    def __init__(self, n_robots: int, tau_s: float, history_len: int, reset_mps: float,
                 reset_radps: float) -> None:
        self.n = n_robots
        self.tau_s = float(tau_s)
        self.reset_mps = float(reset_mps)
        self.reset_radps = float(reset_radps)
        self._t_ns = [None] * history_len           # command instants, oldest first (shared)
        self._u = np.zeros((history_len, n_robots, 3))          # time-major: pieces are rows
        self._b = np.zeros((history_len, n_robots, 3))
        self._valid = np.zeros((history_len, n_robots), bool)

    def _decay(self, dt_s: float) -> float:
        return math.exp(-max(dt_s, 0.0) / self.tau_s) if self.tau_s > 0.0 else 0.0

    def predict(self, t_state_ns: int, pose, vel, t_eff_ns: int):
        """(pose (N, 3), field velocity (N, 3), body velocity (N, 3)) at ``t_eff_ns`` from the
        measured poses and field-frame velocities valid at ``t_state_ns``.

        Per held command of duration h the body velocity goes b → u + (b − u)·e^(−h/τ) and the
        body-frame displacement is u·h + (b − u)·τ·(1 − e^(−h/τ)); it is rotated into the field
        by the heading at the middle of the piece (pieces are one tick long).
        """
        p = np.array(pose, dtype=float)
        vel = np.asarray(vel, dtype=float)
        n = len(p)
        c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
        b_meas = np.empty((n, 3))
        b_meas[:, 0] = c * vel[:, 0] + s * vel[:, 1]
        b_meas[:, 1] = c * vel[:, 1] - s * vel[:, 0]
        b_meas[:, 2] = vel[:, 2]
        times = self._t_ns
        h = len(times)
        known = [k for k in range(h) if times[k] is not None]
        before = [k for k in known if times[k] <= t_state_ns]
        if before:
            # the model's velocity at t_state, unless the measurement disagrees
            k0 = before[-1]
            u0 = self._u[k0]
            b_model = u0 + (self._b[k0] - u0) * self._decay((t_state_ns - times[k0]) / 1e9)
            err = b_model - b_meas
            agree = (self._valid[k0] & (np.hypot(err[:, 0], err[:, 1]) <= self.reset_mps)
                     & (np.abs(err[:, 2]) <= self.reset_radps))
            b = np.where(agree[:, None], b_model, b_meas)
            t_from = t_state_ns
        else:
            # no command known at t_state: constant measured velocity until the first one
            b = b_meas
            k0 = known[0] if known else h
            t_from = min(t_eff_ns, times[k0]) if known else t_eff_ns
            p += vel * (max(t_from - t_state_ns, 0) / 1e9)
        ks, durs = [], []
        for k in range(k0, h):
            end = times[k + 1] if k + 1 < h else t_eff_ns
            dur = (min(end, t_eff_ns) - max(t_from, times[k])) / 1e9
            if dur > 0:
                ks.append(k)
                durs.append(dur)
        if ks:
            u = self._u[ks]                                                    # (L, N, 3)
            valid = self._valid[ks]
            decay = [self._decay(d) for d in durs]
            if valid.all():
                # b at each piece start and at the end, b_{i+1} = e_i·b_i + (1 − e_i)·u_i, as
                # weights on (b_0, u_0, …, u_{L−1}): one product instead of a loop
                rows = [[1.0] + [0.0] * len(ks)]
                for i, e in enumerate(decay):
                    row = [x * e for x in rows[-1]]
                    row[i + 1] = 1.0 - e
                    rows.append(row)
                x = np.concatenate([b[None], u]).reshape(len(rows), -1)
                b_all = (np.array(rows) @ x).reshape(len(rows), n, 3)
                b_k, b = b_all[:-1], b_all[-1]
            else:
                u = u.copy()
                b_k = np.empty_like(u)
                for i, e in enumerate(decay):
                    u[i] = np.where(valid[i, :, None], u[i], b)
                    b_k[i] = b
                    b = u[i] + (b - u[i]) * e
            dur_a = np.array(durs)[:, None, None]
            lag = self.tau_s * -np.expm1(-dur_a / max(self.tau_s, 1e-12))
            disp = u * dur_a + (b_k - u) * lag                                     # (L, N, 3)
            turn = disp[..., 2]
            heading = p[:, 2] + np.cumsum(turn, axis=0) - turn / 2
            c, s = np.cos(heading), np.sin(heading)
            p[:, 0] += (c * disp[..., 0] - s * disp[..., 1]).sum(axis=0)
            p[:, 1] += (s * disp[..., 0] + c * disp[..., 1]).sum(axis=0)
            p[:, 2] += turn.sum(axis=0)
        p[:, 2] = wrap_angle(p[:, 2])
        c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
        v = np.empty((n, 3))
        v[:, 0] = c * b[:, 0] - s * b[:, 1]
        v[:, 1] = s * b[:, 0] + c * b[:, 1]
        v[:, 2] = b[:, 2]
        return p, v, b

    def record(self, t_eff_ns: int, u_body, b_start) -> None:
        """Remember body-frame commands (N, 3) taking effect at ``t_eff_ns`` and the model body
        velocity (N, 3) at that instant (``predict``'s: this re-anchors the model)."""
        self._t_ns = [*self._t_ns[1:], int(t_eff_ns)]
        for arr, new in ((self._u, u_body), (self._b, b_start)):
            arr[:-1] = arr[1:]
            arr[-1] = new
        self._valid[:-1] = self._valid[1:]
        self._valid[-1] = True

    def reset(self, which) -> None:
        """Forget the history of robots ``which`` (mask or indices)."""
        self._valid[:, which] = False


def feed_forward(ref_vel, ref_acc, lead_s: float) -> np.ndarray:
    """Field-frame command (N, 3) that makes a robot-frame first-order drive (time constant
    ``lead_s``) move at ``ref_vel``: u = v + τ·(a − ω·J·v), J the +90° rotation.

    With b the body velocity, ḃ = (u_b − b)/τ and v = R(θ)·b, asking v = v_ref gives
    u_b = R(−θ)(v_ref + τ·a_ref) − τ·ω·J·R(−θ)·v_ref; the ω term is the body frame turning under
    the lagging velocity (without it a turning robot drifts sideways by about ω·τ·|v|).
    """
    v = np.asarray(ref_vel, float)
    a = np.asarray(ref_acc, float)
    w = v[:, 2]
    out = v + lead_s * a
    out[:, 0] += lead_s * w * v[:, 1]
    out[:, 1] -= lead_s * w * v[:, 0]
    return out


def feedback(ref_pos, pred_pose, *, kp_pos: float, kp_theta: float, max_corr_mps: float,
             max_corr_radps: float) -> np.ndarray:
    """Clamped P correction (N, 3) on the pose error ``ref_pos`` − ``pred_pose`` (θ the short
    way round): the feedback part of ``command_law``."""
    err = np.asarray(ref_pos, float) - np.asarray(pred_pose, float)
    out = np.empty_like(err)
    err_xy = err[:, :2] * kp_pos
    norm = np.hypot(err_xy[:, 0], err_xy[:, 1])
    out[:, :2] = err_xy * np.minimum(1.0, max_corr_mps / np.maximum(norm, 1e-12))[:, None]
    out[:, 2] = np.minimum(np.maximum(kp_theta * wrap_angle(err[:, 2]), -max_corr_radps),
                           max_corr_radps)
    return out


def command_law(ref_pos, ref_vel, ref_acc, pred_pose, *, kp_pos: float, kp_theta: float,
                lead_s: float, max_corr_mps: float, max_corr_radps: float):
    """Field-frame velocity command (N, 3): ``feed_forward`` plus clamped P ``feedback``.

    ``ref_pos`` is the reference at the effective instant, ``ref_vel``/``ref_acc`` at the middle
    of the hold interval; the θ error is taken the short way round.
    """
    return feed_forward(ref_vel, ref_acc, lead_s) + feedback(
        ref_pos, pred_pose, kp_pos=kp_pos, kp_theta=kp_theta, max_corr_mps=max_corr_mps,
        max_corr_radps=max_corr_radps)


def to_body(u_field, theta_rad) -> np.ndarray:
    """Field-frame (vx, vy, ω) (N, 3) → robot-frame body velocity for robots facing θ."""
    u = np.asarray(u_field, float)
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    out = np.empty_like(u)
    out[:, 0] = c * u[:, 0] + s * u[:, 1]
    out[:, 1] = -s * u[:, 0] + c * u[:, 1]
    out[:, 2] = u[:, 2]
    return out


def clamp_speed(u_field, cap_mps) -> np.ndarray:
    """Scale translation (N, 3) down to |v| ≤ ``cap_mps`` (N,); rotation untouched."""
    u = np.array(u_field, float)
    speed = np.hypot(u[:, 0], u[:, 1])
    u[:, :2] *= np.minimum(1.0, np.asarray(cap_mps, float) / np.maximum(speed, 1e-12))[:, None]
    return u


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
    def two_leg(first: Segments, n_direct: int, switch_s, leg2: Segments, peak) -> Plan:
        """Plans from a solved batch ``first`` (M): its first ``n_direct`` rows direct, the
        others first legs followed until ``switch_s`` (M − n_direct,), then ``leg2`` (which
        starts from leg 1's state there); speed bounds ``peak`` (M,). Direct rows get padding
        segments that never start."""
        switch = np.asarray(switch_s, dtype=float)
        s1, s2 = first.coef.shape[3], leg2.coef.shape[3]
        coef = np.zeros((5, first.count, first.coef.shape[2], s1 + s2))
        coef[..., :s1] = first.coef
        coef[0, :n_direct, :, s1:] = np.inf
        coef[:, n_direct:, :, s1:] = leg2.coef
        sw = switch[:, None, None]
        starts = coef[0, n_direct:]
        np.minimum(starts[..., :s1], sw, out=starts[..., :s1])
        starts[..., s1:] += sw
        duration = first.duration.copy()
        duration[n_direct:] = switch + leg2.duration
        return Plan(Segments(coef, duration), peak)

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
        return Plan(self.seg.take(index), self.peak[index])

    def shifted(self, dt_s: float) -> Plan:
        """The remainder of each plan from ``dt_s`` on (``Segments.shifted``); ``peak`` is kept
        (still a bound)."""
        return Plan(self.seg.shifted(dt_s), self.peak)

    def peak_speed(self) -> np.ndarray:
        """Upper bound (M,) of the speed over the plan."""
        return self.peak


def concat_plans(parts: list[Plan]) -> Plan:
    """One ``Plan`` holding all plans of ``parts`` in order."""
    return Plan(concat([p.seg for p in parts]), np.concatenate([p.peak for p in parts]))
