"""Latency prediction: each robot's state at the instant a new command takes effect."""

from __future__ import annotations

import math

import numpy as np

from control.kinematics import body_to_world, world_to_body
from core.clock import NS_PER_S
from core.geometry import wrap_angle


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
        self._cache: dict[tuple[float, ...], tuple[np.ndarray, np.ndarray]] = {}

    def _decay(self, dt_s: float) -> float:
        return math.exp(-max(dt_s, 0.0) / self.tau_s) if self.tau_s > 0.0 else 0.0

    def _weights(self, durs: tuple[float, ...]):
        """For pieces of durations ``durs`` (s): the weights (L + 1, L + 1) of the body velocity
        at each piece start and at the end on (b_0, u_0, …, u_{L−1}), from
        b_{i+1} = e_i·b_i + (1 − e_i)·u_i (one product instead of a loop), and each piece's lag
        τ·(1 − e_i) (L, 1, 1). Cached: with regular ticks the durations repeat."""
        hit = self._cache.get(durs)
        if hit is not None:
            return hit
        decay = [self._decay(d) for d in durs]
        rows = [[1.0] + [0.0] * len(durs)]
        for i, e in enumerate(decay):
            row = [x * e for x in rows[-1]]
            row[i + 1] = 1.0 - e
            rows.append(row)
        lag = self.tau_s * -np.expm1(-np.array(durs)[:, None, None] / max(self.tau_s, 1e-12))
        if len(self._cache) > 64:
            self._cache.clear()
        self._cache[durs] = out = (np.array(rows), lag)
        return out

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
        b_meas = world_to_body(vel, p[:, 2])
        times = self._t_ns
        h = len(times)
        known = [k for k in range(h) if times[k] is not None]
        before = [k for k in known if times[k] <= t_state_ns]
        if before:
            # the model's velocity at t_state, unless the measurement disagrees
            k0 = before[-1]
            u0 = self._u[k0]
            b_model = u0 + (self._b[k0] - u0) * self._decay((t_state_ns - times[k0]) / NS_PER_S)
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
            p += vel * (max(t_from - t_state_ns, 0) / NS_PER_S)
        ks, durs = [], []
        for k in range(k0, h):
            end = times[k + 1] if k + 1 < h and times[k + 1] < t_eff_ns else t_eff_ns
            begin = times[k] if times[k] > t_from else t_from
            if end > begin:
                ks.append(k)
                durs.append((end - begin) / NS_PER_S)
        if ks:
            u = self._u[ks]                                                    # (L, N, 3)
            valid = self._valid[ks]
            if valid.all():
                weights, lag = self._weights(tuple(durs))
                x = np.concatenate([b[None], u]).reshape(len(weights), -1)
                b_all = (weights @ x).reshape(len(weights), n, 3)
                b_k, b = b_all[:-1], b_all[-1]
            else:
                _, lag = self._weights(tuple(durs))
                u = u.copy()
                b_k = np.empty_like(u)
                for i, d in enumerate(durs):
                    u[i] = np.where(valid[i, :, None], u[i], b)
                    b_k[i] = b
                    b = u[i] + (b - u[i]) * self._decay(d)
            dur_a = np.array(durs)[:, None, None]
            disp = u * dur_a + (b_k - u) * lag                                     # (L, N, 3)
            turn = disp[..., 2]
            heading = p[:, 2] + np.add.accumulate(turn, axis=0) - turn / 2
            p += np.add.reduce(body_to_world(disp, heading), axis=0)
        p[:, 2] = wrap_angle(p[:, 2])
        return p, body_to_world(b, p[:, 2]), b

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
