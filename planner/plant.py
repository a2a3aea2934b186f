"""A kinematic stand-in for the robots, used by the planner's tests and benchmark.

N omni robots: a body-velocity command takes effect ``cmd_delay_s`` after it is sent, the body
velocity follows it as a first-order lag (time constant ``tau_s``, in the robot frame, so a turning
robot's field velocity turns with it), the pose integrates the velocity, and the world state is
seen ``vision_delay_s`` late, stamped with the instant it is valid for. This is the plant the
stability argument of docs/planner.md is made for; the pymunk simulator is the full model.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from core.clock import NS_PER_S
from core.geometry import wrap_angle


class KinematicPlant:
    """N robots integrated with fixed sub-steps of ``dt_s``; time in integer ns. ``body`` is the
    initial robot-frame velocity (N, 3), held until the first command arrives."""

    def __init__(self, pose, tau_s: float = 0.015, cmd_delay_s: float = 0.01,
                 vision_delay_s: float = 0.04, dt_s: float = 0.001, t0_ns: int = 0,
                 body=None) -> None:
        self.pose = np.array(pose, dtype=float).reshape(-1, 3)
        self.n = len(self.pose)
        self.body = np.zeros((self.n, 3)) if body is None else np.array(body, float).reshape(-1, 3)
        self.tau_s = tau_s
        self.cmd_delay_ns = round(cmd_delay_s * NS_PER_S)
        self.vision_delay_ns = round(vision_delay_s * NS_PER_S)
        self.dt_ns = round(dt_s * NS_PER_S)
        self.t_ns = int(t0_ns)
        self._cmds: deque[tuple[int, np.ndarray]] = deque([(self.t_ns, self.body.copy())])
        keep = self.vision_delay_ns // self.dt_ns + 4
        self._seen: deque[tuple[int, np.ndarray, np.ndarray]] = deque(maxlen=keep)
        self._seen.append((self.t_ns, self.pose.copy(), self.field_velocity()))

    def field_velocity(self) -> np.ndarray:
        """Current (vx, vy, ω) (N, 3) in the field frame."""
        c, s = np.cos(self.pose[:, 2]), np.sin(self.pose[:, 2])
        b = self.body
        return np.column_stack([c * b[:, 0] - s * b[:, 1], s * b[:, 0] + c * b[:, 1], b[:, 2]])

    def send(self, t_sent_ns: int, body_cmd) -> None:
        """A body-velocity command (N, 3) sent at ``t_sent_ns``; applies after the delay."""
        self._cmds.append((t_sent_ns + self.cmd_delay_ns, np.array(body_cmd, dtype=float)))

    def run_until(self, t_ns: int) -> None:
        """Integrate up to ``t_ns``."""
        alpha = 1.0 if self.tau_s <= 0 else -np.expm1(-self.dt_ns / NS_PER_S / self.tau_s)
        dt = self.dt_ns / NS_PER_S
        while self.t_ns + self.dt_ns <= t_ns:
            while len(self._cmds) > 1 and self._cmds[1][0] <= self.t_ns:
                self._cmds.popleft()
            cmd = self._cmds[0][1]
            self.body += (cmd - self.body) * alpha
            v = self.field_velocity()
            self.pose += v * dt
            self.pose[:, 2] = wrap_angle(self.pose[:, 2])
            self.t_ns += self.dt_ns
            self._seen.append((self.t_ns, self.pose.copy(), v))

    def observe(self) -> tuple[int, np.ndarray, np.ndarray]:
        """(t_ns valid for, pose (N, 3), field velocity (N, 3)) as vision reports it now."""
        want = self.t_ns - self.vision_delay_ns
        for t, pose, vel in reversed(self._seen):
            if t <= want:
                return t, pose.copy(), vel.copy()
        t, pose, vel = self._seen[0]
        return t, pose.copy(), vel.copy()


def simulate(planner, plant: KinematicPlant, ticks: int, goals, rules, obstacles=None,
             tick_ns: int | None = None, rules_at=None, sense=None) -> dict[str, np.ndarray]:
    """Run ``planner`` (a ``MotionPlanner``) against ``plant`` for ``ticks`` ticks.

    ``goals`` and ``rules`` are fixed, or ``rules_at(t_ns)`` gives the rules per tick;
    ``obstacles(t_ns, pose, vel)`` builds the obstacles from what vision sees (or None);
    ``sense(pose, vel)`` may return a perturbed (pose, vel) (vision noise). Returns
    the true state after every tick: ``t_ns`` (T,), ``pose`` (T, N, 3), ``vel`` (T, N, 3) field
    frame, the commands ``body`` (T, N, 3) and the planner's ``eta_s`` (T, N).
    """
    step = tick_ns if tick_ns is not None else round(planner.cfg.tick_s * NS_PER_S)
    visible = np.ones(plant.n, bool)
    log: dict[str, list] = {"t_ns": [], "pose": [], "vel": [], "body": [], "eta_s": []}
    for _ in range(ticks):
        t = plant.t_ns
        t_state, pose, vel = plant.observe()
        if sense is not None:
            pose, vel = sense(pose, vel)
        r = rules if rules_at is None else rules_at(t)
        obs = None if obstacles is None else obstacles(t, pose, vel)
        out = planner.tick(t, t_state, pose, vel, visible, goals, r, obs)
        plant.send(t, out.body)
        plant.run_until(t + step)
        log["t_ns"].append(plant.t_ns)
        log["pose"].append(plant.pose.copy())
        log["vel"].append(plant.field_velocity())
        log["body"].append(out.body)
        log["eta_s"].append(out.eta_s)
    return {k: np.asarray(v) for k, v in log.items()}
