"""Latency prediction: each robot's state at the instant a new command takes effect."""

from __future__ import annotations

import numpy as np

from core.clock import NS_PER_S
from planner.jit import kernels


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
        self._t_ns = np.zeros(history_len, np.int64)  # command instants, oldest first (shared)
        self._known = np.zeros(history_len, bool)       # which of them are set
        self._u = np.zeros((history_len, n_robots, 3))          # time-major: pieces are rows
        self._b = np.zeros((history_len, n_robots, 3))
        self._valid = np.zeros((history_len, n_robots), bool)

    def predict(self, t_state_ns: int, pose, vel, t_eff_ns: int):
        """(pose (N, 3), field velocity (N, 3), body velocity (N, 3)) at ``t_eff_ns`` from the
        measured poses and field-frame velocities valid at ``t_state_ns``.

        Per held command of duration h the body velocity goes b → u + (b − u)·e^(−h/τ) and the
        body-frame displacement is u·h + (b − u)·τ·(1 − e^(−h/τ)); it is rotated into the field
        by the heading at the middle of the piece (pieces are one tick long). A robot with no
        valid command in a piece keeps its velocity there. One compiled call
        (``planner.kernels.predict``).
        """
        return kernels().predict(np.asarray(pose, dtype=float), np.asarray(vel, dtype=float),
                                 self._t_ns, self._known, self._u, self._b, self._valid,
                                 int(t_state_ns), int(t_eff_ns), self.tau_s, self.reset_mps,
                                 self.reset_radps, NS_PER_S)

    def record(self, t_eff_ns: int, u_body, b_start) -> None:
        """Remember body-frame commands (N, 3) taking effect at ``t_eff_ns`` and the model body
        velocity (N, 3) at that instant (``predict``'s: this re-anchors the model)."""
        kernels().record(self._t_ns, self._known, self._u, self._b, self._valid,
                         int(t_eff_ns), np.asarray(u_body, dtype=float),
                         np.asarray(b_start, dtype=float))

    def reset(self, which) -> None:
        """Forget the history of robots ``which`` (mask or indices)."""
        self._valid[:, which] = False
