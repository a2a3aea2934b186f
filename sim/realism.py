"""Realism presets: what stands between the simulated world and the stack's inputs.

A ``RealismConfig`` says how late and how noisy the detections are, how often a detection or a
whole frame goes missing, and how often and how late a radio command is lost. Presets are data
files in ``sim/presets/`` (``none``: perfect; ``realistic``: the ER-Force simulator's "Realistic"
numbers, plus our own frame-drop and radio-latency assumptions). Every preset names every key,
so a preset means the same whatever the code defaults are.

Timing: a frame captured (mid-exposure) at ``t_capture_ns`` reaches vision ``vision_delay_s``
later; the direct detection path (no rendering) adds ``processing_delay_s`` for the vision stage
it replaces, so its DetectionFrame is published at ``t_sent_ns = t_capture + both``. When frames
are rendered, only ``vision_delay_s`` applies and the real vision stage takes its own time.

All functions are pure given their numpy ``Generator``; nothing here reads a clock.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Annotated

import msgspec
import numpy as np

from core import patterns
from core.camera import CameraModel
from core.clock import NS_PER_S
from core.config import ConfigError, Section, load
from core.geometry import wrap_angle
from core.msgs import DetectedBall, DetectedRobot, DetectionFrame, SimTruth
from sim.camera import ground_truth_detections

PRESETS_DIR = Path(__file__).resolve().parent / "presets"

Probability = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]


class RealismConfig(Section):
    """Detection noise, misses, frame drops, delays and radio loss (defaults: perfect)."""

    vision_delay_s: NonNegative = 0.0
    processing_delay_s: NonNegative = 0.0
    robot_position_sigma_m: NonNegative = 0.0
    robot_heading_sigma_rad: NonNegative = 0.0
    ball_position_sigma_m: NonNegative = 0.0
    robot_miss_prob: Probability = 0.0
    ball_miss_prob: Probability = 0.0
    frame_drop_prob: Probability = 0.0
    command_loss_prob: Probability = 0.0
    command_latency_s: NonNegative = 0.0


def preset_names() -> list[str]:
    """The presets shipped in ``sim/presets``."""
    return sorted(p.stem for p in PRESETS_DIR.glob("*.toml"))


def load_preset(name_or_path: str | Path, overrides: Iterable[str] = ()) -> RealismConfig:
    """A preset by name (``none``, ``realistic``) or TOML path, strictly, then ``--set`` items."""
    path = PRESETS_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        path = Path(name_or_path)
        if not path.is_file():
            raise ConfigError(f"realism preset {str(name_or_path)!r}: not a preset "
                              f"({', '.join(preset_names())}) nor a file")
    return load(RealismConfig, [path], overrides)


def detection_delay_ns(config: RealismConfig) -> int:
    """Capture to publication of a directly generated DetectionFrame."""
    return round((config.vision_delay_s + config.processing_delay_s) * NS_PER_S)


def frame_delay_ns(config: RealismConfig) -> int:
    """Capture to arrival at vision of a rendered frame."""
    return round(config.vision_delay_s * NS_PER_S)


def drop_command(config: RealismConfig, rng: np.random.Generator) -> bool:
    """True when this radio command is lost (probability ``command_loss_prob``)."""
    return config.command_loss_prob > 0 and bool(rng.random() < config.command_loss_prob)


def command_latency_ns(config: RealismConfig) -> int:
    """Host send to robot receipt of a radio command."""
    return round(config.command_latency_s * NS_PER_S)


def _all_seen(truth: SimTruth, camera_id: int, frame_number: int,
              heights: Mapping[str, float]) -> DetectionFrame:
    """Every robot and the ball, as one all-seeing camera would report them."""
    b = truth.ball
    robots = tuple(DetectedRobot(team=r.team, robot_id=r.robot_id, x_m=r.x_m, y_m=r.y_m,
                                 theta_rad=r.theta_rad, height_m=heights[r.team])
                   for r in truth.robots)
    return DetectionFrame(camera_id=camera_id, frame_number=frame_number,
                          t_capture_ns=truth.t_ns, t_sent_ns=truth.t_ns, robots=robots,
                          balls=(DetectedBall(x_m=b.x_m, y_m=b.y_m, z_m=b.z_m),), source="sim")


def noisy_detections(truth: SimTruth, camera_id: int, frame_number: int, t_ns: int,
                     config: RealismConfig, rng: np.random.Generator, *,
                     camera: CameraModel | None = None,
                     robot_height_m: float | Mapping[str, float] = patterns.ROBOT_HEIGHT_M
                     ) -> DetectionFrame | None:
    """The DetectionFrame camera ``camera_id`` publishes for the frame captured at ``t_ns``.

    ``truth`` is the state at the capture instant. With ``camera`` only what it sees is reported
    (``sim.camera.ground_truth_detections``) with pixels of the noisy positions; without, every
    object. Gaussian noise on positions and headings, independent misses per object; None when
    the whole frame is dropped. ``t_sent_ns`` is ``t_ns + detection_delay_ns(config)``.
    """
    if config.frame_drop_prob > 0 and rng.random() < config.frame_drop_prob:
        return None
    heights = ({"blue": robot_height_m, "yellow": robot_height_m}
               if not isinstance(robot_height_m, Mapping) else dict(robot_height_m))
    if camera is not None:
        exact = ground_truth_detections(truth, camera, frame_number, robot_height_m=heights)
    else:
        exact = _all_seen(truth, camera_id, frame_number, heights)
    n = len(exact.robots)
    noise = rng.normal(size=(n, 3)) * (config.robot_position_sigma_m,
                                       config.robot_position_sigma_m,
                                       config.robot_heading_sigma_rad)
    keep = rng.random(n) >= config.robot_miss_prob
    x = np.array([r.x_m for r in exact.robots]) + noise[:, 0]
    y = np.array([r.y_m for r in exact.robots]) + noise[:, 1]
    th = wrap_angle(np.array([r.theta_rad for r in exact.robots]) + noise[:, 2])
    b_noise = rng.normal(size=(len(exact.balls), 2)) * config.ball_position_sigma_m
    b_keep = rng.random(len(exact.balls)) >= config.ball_miss_prob
    bx = np.array([b.x_m for b in exact.balls]) + b_noise[:, 0]
    by = np.array([b.y_m for b in exact.balls]) + b_noise[:, 1]
    if camera is not None:
        h = np.array([r.height_m for r in exact.robots])
        bz = np.array([patterns.BALL_RADIUS_M + b.z_m for b in exact.balls])
        px = camera.field_to_image(np.column_stack([np.concatenate([x, bx]),
                                                    np.concatenate([y, by]),
                                                    np.concatenate([h, bz])]))
    else:
        px = np.zeros((n + len(exact.balls), 2))
    robots = tuple(
        msgspec.structs.replace(r, x_m=float(x[i]), y_m=float(y[i]), theta_rad=float(th[i]),
                                pixel_x=float(px[i, 0]), pixel_y=float(px[i, 1]))
        for i, r in enumerate(exact.robots) if keep[i])
    balls = tuple(
        msgspec.structs.replace(b, x_m=float(bx[i]), y_m=float(by[i]),
                                pixel_x=float(px[n + i, 0]), pixel_y=float(px[n + i, 1]))
        for i, b in enumerate(exact.balls) if b_keep[i])
    return DetectionFrame(camera_id=camera_id, frame_number=frame_number, t_capture_ns=t_ns,
                          t_sent_ns=t_ns + detection_delay_ns(config), robots=robots,
                          balls=balls, source="sim")
