"""Annotated footage: ids, headings, the ball and trails drawn on the frames that were read.

Objects are drawn where the detector found them (each find's ``pixel_x``/``pixel_y``), so the
picture shows what vision saw, calibrated or not. The heading is drawn toward the robot's front:
through the camera model when there is one, else in the pixel-mode top view (+x right, +y up).
Out: a video (``.mp4``, ``.avi``, ``.mkv``, ``.mov``) or, for any other path, a folder of PNGs.
"""

from __future__ import annotations

import collections
import math
from pathlib import Path

import cv2
import numpy as np

from core.camera import CameraModel
from core.errors import UserError
from core.msgs import DetectionFrame
from vision.detector import default_heights

VIDEO_SUFFIXES = {".mp4": "mp4v", ".avi": "MJPG", ".mkv": "mp4v", ".mov": "mp4v"}
TEAM_BGR = {"blue": (255, 140, 0), "yellow": (0, 215, 255)}
BALL_BGR = (0, 120, 255)
HEADING_M = 0.12


def _pt(xy: np.ndarray) -> tuple[int, int]:
    """A pixel position as OpenCV's integer point (kept on a drawable range)."""
    u, v = np.clip(np.rint(xy), -1e5, 1e5)
    return int(u), int(v)


class AnnotateError(UserError):
    """The annotated output cannot be written."""


class Annotator:
    """Draws each frame's detections (and their trails) and writes the frames out."""

    def __init__(self, out: str | Path, fps: float, camera: CameraModel | None = None,
                 robot_height_m: dict[str, float] | None = None, trail: int = 45) -> None:
        self.out = Path(out)
        self.fps = fps
        self.camera = camera
        self.robot_height_m = robot_height_m or dict(default_heights().robot_height_m)
        self.trails: dict[tuple, collections.deque] = {}
        self.trail = trail
        self._writer: cv2.VideoWriter | None = None
        self.frames_written = 0
        self.video = self.out.suffix.lower() in VIDEO_SUFFIXES
        if not self.video:
            try:
                self.out.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise AnnotateError(f"--annotate {self.out}: cannot make the folder: "
                                    f"{exc.strerror}") from None
        elif not self.out.parent.is_dir():
            raise AnnotateError(f"--annotate {self.out}: no such folder {self.out.parent}")

    def _heading_px(self, x: float, y: float, theta: float, h: float, px: np.ndarray,
                    scale_px: float) -> np.ndarray:
        if self.camera is not None:
            tip = self.camera.field_to_image(np.array([[x + HEADING_M * math.cos(theta),
                                                        y + HEADING_M * math.sin(theta), h]]))
            return tip[0]
        return px + scale_px * np.array([math.cos(theta), -math.sin(theta)])

    def draw(self, image: np.ndarray, frame: DetectionFrame) -> np.ndarray:
        """A copy of ``image`` with the frame's robots, balls and everyone's trail."""
        out = image.copy()
        scale = max(image.shape[:2]) / 60
        seen = set()
        for r in frame.robots:
            key = (r.team, r.robot_id)
            seen.add(key)
            px = np.array([r.pixel_x, r.pixel_y])
            self._trail(key).append(px)
            colour = TEAM_BGR[r.team]
            tip = self._heading_px(r.x_m, r.y_m, r.theta_rad, self.robot_height_m[r.team], px,
                                   scale)
            c = _pt(px)
            cv2.circle(out, c, int(scale * 0.9), colour, 2, cv2.LINE_AA)
            cv2.line(out, c, _pt(tip), colour, 2, cv2.LINE_AA)
            cv2.putText(out, f"{r.team[0].upper()}{r.robot_id}", (c[0] + int(scale), c[1]),
                        cv2.FONT_HERSHEY_SIMPLEX, max(scale / 25, 0.4), colour, 1, cv2.LINE_AA)
        if frame.balls:
            best = max(frame.balls, key=lambda b: b.confidence)
            px = np.array([best.pixel_x, best.pixel_y])
            self._trail(("ball",)).append(px)
            seen.add(("ball",))
            cv2.circle(out, _pt(px), int(scale * 0.5), BALL_BGR, 2, cv2.LINE_AA)
        for key, points in self.trails.items():
            if len(points) > 1:
                colour = BALL_BGR if key == ("ball",) else TEAM_BGR[key[0]]
                pts = np.round(np.array(points)).astype(np.int32).reshape(-1, 1, 2)
                cv2.polylines(out, [pts], False, colour, 1, cv2.LINE_AA)
            if key not in seen and points:
                points.popleft()  # a trail fades while its object is not seen
        return out

    def _trail(self, key: tuple) -> collections.deque:
        if key not in self.trails:
            self.trails[key] = collections.deque(maxlen=self.trail)
        return self.trails[key]

    def write(self, image: np.ndarray) -> None:
        if self.video:
            if self._writer is None:
                h, w = image.shape[:2]
                fourcc = cv2.VideoWriter_fourcc(*VIDEO_SUFFIXES[self.out.suffix.lower()])
                self._writer = cv2.VideoWriter(str(self.out), fourcc, self.fps, (w, h))
                if not self._writer.isOpened():
                    raise AnnotateError(f"--annotate {self.out}: OpenCV cannot write this "
                                        "video format here")
            self._writer.write(image)
        elif not cv2.imwrite(str(self.out / f"frame_{self.frames_written:06d}.png"), image):
            raise AnnotateError(f"--annotate {self.out}: cannot write PNG files there")
        self.frames_written += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
