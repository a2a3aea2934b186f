"""Turns DetectionFrames from one or more cameras into a WorldState.

Each robot axis (x, y, θ) and each ball axis (x, y) runs a constant-velocity Kalman filter
(state: position, velocity). All tracked objects are updated in one numpy step per frame. θ is
filtered on the unwrapped innovation so a heading crossing ±π does not jump. Objects not seen for
``lost_after_s`` are dropped.
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
from msgspec import Meta

from core.clock import NS_PER_S
from core.config import Section
from core.geometry import wrap_angle
from core.msgs import BallState, DetectionFrame, RobotState, WorldState

Positive = Annotated[float, Meta(gt=0.0)]


class TrackerConfig(Section):
    """Noise model of the filters (SI units; defaults fit SSL-Vision's typical noise)."""

    robot_pos_sigma_m: Positive = 0.002
    robot_theta_sigma_rad: Positive = 0.02
    robot_accel_sigma_mps2: Positive = 8.0
    robot_alpha_sigma_radps2: Positive = 60.0
    ball_pos_sigma_m: Positive = 0.003
    ball_accel_sigma_mps2: Positive = 20.0
    lost_after_s: Positive = 0.5


class _CvBank:
    """Constant-velocity Kalman filters for many objects with ``axes`` independent axes each."""

    def __init__(self, axes: int, meas_sigma: np.ndarray, accel_sigma: np.ndarray) -> None:
        self.axes = axes
        self.r = np.asarray(meas_sigma, float) ** 2
        self.q = np.asarray(accel_sigma, float) ** 2
        self.keys: list[tuple] = []
        self.index: dict[tuple, int] = {}
        self.x = np.zeros((0, axes, 2))
        self.p = np.zeros((0, axes, 2, 2))
        self.t_ns = np.zeros(0, dtype=np.int64)

    def _add(self, key: tuple, z: np.ndarray, t_ns: int) -> None:
        self.index[key] = len(self.keys)
        self.keys.append(key)
        x = np.zeros((1, self.axes, 2))
        x[0, :, 0] = z
        p = np.zeros((1, self.axes, 2, 2))
        p[0, :, 0, 0] = self.r
        p[0, :, 1, 1] = 10.0
        self.x = np.concatenate([self.x, x])
        self.p = np.concatenate([self.p, p])
        self.t_ns = np.append(self.t_ns, t_ns)

    def update(self, keys: list[tuple], z: np.ndarray, t_ns: int, wrap_axes: tuple = ()) -> None:
        """Fuse measurements ``z`` (len(keys), axes) taken at ``t_ns``."""
        idx = []
        rows = []
        for k, key in enumerate(keys):
            if key in self.index:
                idx.append(self.index[key])
                rows.append(k)
            else:
                self._add(key, z[k], t_ns)
        if not idx:
            return
        i = np.asarray(idx)
        zz = z[np.asarray(rows)]
        dt = np.maximum((t_ns - self.t_ns[i]) / NS_PER_S, 0.0)[:, None]
        x = self.x[i]
        p = self.p[i]
        # predict: x' = F x, P' = F P Fᵀ + Q (white-noise acceleration)
        pos = x[..., 0] + dt * x[..., 1]
        vel = x[..., 1]
        p00, p01, p11 = p[..., 0, 0], p[..., 0, 1], p[..., 1, 1]
        q = self.q
        n00 = p00 + 2 * dt * p01 + dt * dt * p11 + q * dt**4 / 4
        n01 = p01 + dt * p11 + q * dt**3 / 2
        n11 = p11 + q * dt * dt
        innov = zz - pos
        for a in wrap_axes:
            innov[:, a] = wrap_angle(innov[:, a])
        s = n00 + self.r
        k0, k1 = n00 / s, n01 / s
        x[..., 0] = pos + k0 * innov
        x[..., 1] = vel + k1 * innov
        for a in wrap_axes:
            x[:, a, 0] = wrap_angle(x[:, a, 0])
        p[..., 0, 0] = (1 - k0) * n00
        p[..., 0, 1] = p[..., 1, 0] = (1 - k0) * n01
        p[..., 1, 1] = n11 - k1 * n01
        self.x[i] = x
        self.p[i] = p
        self.t_ns[i] = t_ns

    def drop_older_than(self, t_ns: int) -> None:
        keep = self.t_ns >= t_ns
        if keep.all():
            return
        self.keys = [k for k, kk in zip(self.keys, keep, strict=True) if kk]
        self.index = {k: j for j, k in enumerate(self.keys)}
        self.x, self.p, self.t_ns = self.x[keep], self.p[keep], self.t_ns[keep]


class Tracker:
    """Fuses detection frames into tracked robots and the ball."""

    def __init__(self, cfg: TrackerConfig | None = None) -> None:
        self.cfg = cfg or TrackerConfig()
        c = self.cfg
        self.robots = _CvBank(3, np.array([c.robot_pos_sigma_m, c.robot_pos_sigma_m,
                                           c.robot_theta_sigma_rad]),
                              np.array([c.robot_accel_sigma_mps2, c.robot_accel_sigma_mps2,
                                        c.robot_alpha_sigma_radps2]))
        self.ball = _CvBank(2, np.full(2, c.ball_pos_sigma_m), np.full(2, c.ball_accel_sigma_mps2))
        self.t_ns = 0

    def update(self, frame: DetectionFrame) -> None:
        """Fuse one camera frame."""
        t = frame.t_capture_ns
        if frame.robots:
            keys = [(r.team, r.robot_id) for r in frame.robots]
            z = np.array([[r.x_m, r.y_m, r.theta_rad] for r in frame.robots])
            self.robots.update(keys, z, t, wrap_axes=(2,))
        if frame.balls:
            best = max(frame.balls, key=lambda b: b.confidence)
            self.ball.update([("ball",)], np.array([[best.x_m, best.y_m]]), t)
        self.t_ns = max(self.t_ns, t)
        lost = self.t_ns - int(self.cfg.lost_after_s * NS_PER_S)
        self.robots.drop_older_than(lost)
        self.ball.drop_older_than(lost)

    def world(self) -> WorldState:
        """The current estimate, valid at the newest capture instant fused."""
        bank = self.robots
        robots = tuple(
            RobotState(team=key[0], robot_id=key[1], x_m=float(x[0, 0]), y_m=float(x[1, 0]),
                       theta_rad=float(x[2, 0]), vx_mps=float(x[0, 1]), vy_mps=float(x[1, 1]),
                       omega_radps=float(x[2, 1]))
            for key, x in zip(bank.keys, bank.x, strict=True))
        ball = None
        if self.ball.keys:
            b = self.ball.x[0]
            ball = BallState(x_m=float(b[0, 0]), y_m=float(b[1, 0]), vx_mps=float(b[0, 1]),
                             vy_mps=float(b[1, 1]))
        return WorldState(t_ns=self.t_ns, robots=robots, ball=ball)
