"""What a simulated run recorded, as numpy arrays, for checks, reports and plots."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.clock import NS_PER_S
from core.msgs import DetectionFrame, SimTruth


@dataclass
class Recording:
    """Truth at every physics step, detections as published, orders as given, and per order
    (by index in ``orders``) the duration the planner predicted when it first planned it."""

    t_s: list[float] = field(default_factory=list)
    robots: dict[tuple[str, int], list[tuple[float, ...]]] = field(default_factory=dict)
    ball: list[tuple[float, float, float, float]] = field(default_factory=list)
    collisions: list[int] = field(default_factory=list)
    detections: dict[tuple[str, int], list[tuple[float, ...]]] = field(default_factory=dict)
    orders: list[tuple[float, object]] = field(default_factory=list)
    referee: list[tuple[float, str]] = field(default_factory=list)
    planned_s: dict[int, float] = field(default_factory=dict)

    def add_truth(self, truth: SimTruth) -> None:
        self.t_s.append(truth.t_ns / NS_PER_S)
        for r in truth.robots:
            self.robots.setdefault((r.team, r.robot_id), []).append(
                (r.x_m, r.y_m, r.theta_rad, r.vx_mps, r.vy_mps, r.omega_radps))
        b = truth.ball
        self.ball.append((b.x_m, b.y_m, b.vx_mps, b.vy_mps))
        self.collisions.append(truth.collisions)

    def add_detection(self, frame: DetectionFrame) -> None:
        for r in frame.robots:
            self.detections.setdefault((r.team, r.robot_id), []).append(
                (frame.t_capture_ns / NS_PER_S, frame.t_sent_ns / NS_PER_S, r.x_m, r.y_m,
                 r.theta_rad))

    def truth_of(self, team: str, robot_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(t_s (T,), state (T, 6): x, y, θ, vx, vy, ω in the field frame)."""
        return np.asarray(self.t_s), np.asarray(self.robots[(team, robot_id)])

    def detections_of(self, team: str, robot_id: int) -> np.ndarray:
        """(F, 5): t_capture_s, t_sent_s, x, y, θ of every published detection of the robot."""
        rows = self.detections.get((team, robot_id), [])
        return np.asarray(rows).reshape(-1, 5)
