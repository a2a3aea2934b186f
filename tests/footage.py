"""Rendered footage for replay and vision-process tests: a camera over part of the field, a blue
robot driving across it, a yellow robot standing, a rolling ball; as video, PNG folder and the
calibration file of the camera that filmed it."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from control.config import RobotConfig
from core.camera import Calibration, calibration_toml, overhead_camera
from core.clock import NS_PER_S
from core.geometry import field
from core.msgs import SimTruth, TruthBall, TruthRobot
from sim.camera import CameraRenderer, SimCameraConfig
from sim.config import BallConfig

FPS = 30.0
WIDTH, HEIGHT = 780, 580
BLUE_ID, YELLOW_ID = 3, 8


@dataclass(frozen=True)
class Footage:
    frames: list[np.ndarray]
    truths: list[SimTruth]
    calibration: Calibration

    def write_video(self, path: Path, fourcc: str = "MJPG") -> Path:
        w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), FPS, (WIDTH, HEIGHT))
        assert w.isOpened()
        for image in self.frames:
            w.write(image)
        w.release()
        return path

    def write_folder(self, folder: Path) -> Path:
        folder.mkdir(parents=True, exist_ok=True)
        for k, image in enumerate(self.frames):
            cv2.imwrite(str(folder / f"img_{k:04d}.png"), image)
        return folder

    def write_calibration(self, path: Path) -> Path:
        path.write_text(calibration_toml(self.calibration))
        return path


def truth_at(t_s: float) -> SimTruth:
    """The scene at ``t_s``: blue 3 drives +x at 0.8 m/s turning slowly, the ball rolls."""
    return SimTruth(
        t_ns=round(t_s * NS_PER_S),
        robots=(TruthRobot(team="blue", robot_id=BLUE_ID, x_m=-2.2 + 0.8 * t_s, y_m=-1.2,
                           theta_rad=math.remainder(0.4 + 0.5 * t_s, math.tau), vx_mps=0.8,
                           vy_mps=0.0, omega_radps=0.5),
                TruthRobot(team="yellow", robot_id=YELLOW_ID, x_m=-1.0, y_m=-0.6, theta_rad=2.0,
                           vx_mps=0.0, vy_mps=0.0, omega_radps=0.0)),
        ball=TruthBall(x_m=-1.8, y_m=-0.4 - 0.3 * t_s, z_m=0.0, vx_mps=0.0, vy_mps=-0.3))


def make_footage(n: int = 10, seed: int = 0) -> Footage:
    geometry = field("B")
    cam = overhead_camera(0, (-1.6, -0.9, 4.0), (2.6, 1.9), WIDTH, HEIGHT, distortion=0.1)
    cfg = SimCameraConfig(width_px=WIDTH, height_px=HEIGHT)
    robot = RobotConfig()
    renderer = CameraRenderer(cam, geometry, cfg, robot.height_m, robot, seed=seed)
    rng = np.random.default_rng(seed)
    truths = [truth_at(k / FPS) for k in range(n)]
    frames = [renderer.render(t, t.t_ns, rng).image for t in truths]
    calibration = Calibration(cameras={0: cam},
                              robot_height_m={"blue": robot.height_m, "yellow": robot.height_m},
                              ball_height_m=BallConfig().radius_m)
    return Footage(frames, truths, calibration)
