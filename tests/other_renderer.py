"""A second camera renderer, written apart from ``sim.camera``, so vision is not tested only on
the images of the renderer it was developed with.

Differences from ``sim.camera`` on purpose: an OpenCV lens with strong radial and tangential
distortion (k1, k2, p1, p2), projected here with ``cv2.projectPoints`` directly, a tilted and
rotated camera; supersampled drawing (no antialiasing flag: every shape is filled hard at
``SUPERSAMPLE`` x the resolution and averaged down); other paper colours, each dot shaded
(brighter in its middle, darker at its rim); two warm spotlights and ambient light instead of a
vignette; signal-dependent sensor noise; and JPEG compression (chroma subsampling smears colour
edges as real camera streams do).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from core import patterns
from core.camera import OpenCvCamera
from core.msgs import SimTruth

SUPERSAMPLE = 3
COLOURS = {  # BGR under white light, not the sim's values
    "blue": (215, 120, 35), "yellow": (55, 225, 245), "pink": (185, 85, 250),
    "green": (95, 235, 130), "orange": (35, 125, 245), "carpet": (35, 115, 55),
    "white": (240, 240, 238), "top": (22, 22, 26), "side": (15, 15, 18),
}


def tilted_camera(camera_id: int, centre_xy, view_m, width_px: int, height_px: int,
                  dist_coeffs=(-0.28, 0.09, 0.0015, -0.001), height_m: float = 4.0,
                  tilt_deg: float = 4.0, yaw_deg: float = 8.0) -> OpenCvCamera:
    """An OpenCV camera ``height_m`` above ``centre_xy``, tilted and turned a little, whose
    focal length puts the floor rectangle ``view_m`` inside the image (distortion included)."""
    yaw, tilt = math.radians(yaw_deg), math.radians(tilt_deg)
    down = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # x->u, -y->v, looking down
    rz = np.array([[math.cos(yaw), math.sin(yaw), 0], [-math.sin(yaw), math.cos(yaw), 0],
                   [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, math.cos(tilt), -math.sin(tilt)],
                   [0, math.sin(tilt), math.cos(tilt)]])
    rot = rx @ down @ rz
    pos = np.array([centre_xy[0], centre_xy[1], height_m])
    tvec = -rot @ pos
    rvec = cv2.Rodrigues(rot)[0].ravel()
    hx, hy = view_m[0] / 2, view_m[1] / 2
    t = np.linspace(-1, 1, 41)
    edge = np.concatenate([np.stack([np.full_like(t, s) * hx, t * hy], 1) for s in (-1, 1)]
                          + [np.stack([t * hx, np.full_like(t, s) * hy], 1) for s in (-1, 1)])
    pts = np.column_stack([edge + centre_xy, np.zeros(len(edge))])
    unit = np.array([[1.0, 0, (width_px - 1) / 2], [0, 1.0, (height_px - 1) / 2], [0, 0, 1]])
    px, _ = cv2.projectPoints(pts, rvec, tvec, unit, np.asarray(dist_coeffs, float))
    off = px.reshape(-1, 2) - unit[:2, 2]
    f = min((width_px / 2 - 1) / np.abs(off[:, 0]).max(), (height_px / 2 - 1) / np.abs(
        off[:, 1]).max())
    matrix = np.array([[f, 0, (width_px - 1) / 2], [0, f, (height_px - 1) / 2], [0, 0, 1]])
    return OpenCvCamera(camera_id=camera_id, camera_matrix=matrix, dist_coeffs=dist_coeffs,
                        rvec=rvec, tvec=tvec, pixel_image_width=width_px,
                        pixel_image_height=height_px)


def _circle(radius: float, n: int = 40) -> np.ndarray:
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    return np.stack([radius * np.cos(a), radius * np.sin(a)], 1)


class OtherRenderer:
    """Renders a ``SimTruth`` through an ``OpenCvCamera`` (see the module docstring)."""

    def __init__(self, camera: OpenCvCamera, robot_height_m: dict[str, float],
                 robot_radius_m: float = 0.09, front_cut_m: float = 0.055,
                 field_half_m=(4.5, 3.0), seed: int = 0, colours=None) -> None:
        self.camera = camera
        self.colours = {**COLOURS, **(colours or {})}
        self.heights = robot_height_m
        self.robot_radius_m = robot_radius_m
        self.front_cut_m = front_cut_m
        self.w, self.h = camera.size_px
        self.field_half_m = field_half_m
        self.rng = np.random.default_rng(seed)
        self.light = self._lighting()

    def _project(self, pts3: np.ndarray) -> np.ndarray:
        cam = self.camera
        px, _ = cv2.projectPoints(np.asarray(pts3, float), cam.rvec, cam.translation_m,
                                  cam.camera_matrix, cam.dist_coeffs)
        return px.reshape(-1, 2)

    def _lighting(self) -> np.ndarray:
        """Per-pixel BGR gain: ambient plus two warm spotlights."""
        u = np.arange(self.w)[None, :] / self.w
        v = np.arange(self.h)[:, None] / self.h
        spot = (0.55 * np.exp(-((u - 0.3) ** 2 + (v - 0.35) ** 2) / 0.12)
                + 0.45 * np.exp(-((u - 0.8) ** 2 + (v - 0.75) ** 2) / 0.09))
        gain = 0.62 + spot
        tint = np.array([0.92, 1.0, 1.07])  # warm light: less blue, more red
        return (gain[..., None] * tint).astype(np.float32)

    def _fill(self, img, pts3, colour) -> None:
        px = self._project(pts3) * SUPERSAMPLE + (SUPERSAMPLE - 1) / 2
        if np.isfinite(px).all():
            cv2.fillPoly(img, [np.round(px * 16).astype(np.int32)], colour, cv2.LINE_8, 4)

    def _disc(self, img, centre_xy, z, radius, colour, theta=0.0) -> None:
        """A shaded paper dot: three concentric rings, darker toward the rim."""
        for frac, shade in ((1.0, 0.82), (0.75, 0.93), (0.45, 1.04)):
            ring = _circle(radius * frac)
            pts = np.column_stack([ring + centre_xy, np.full(len(ring), z)])
            self._fill(img, pts, tuple(min(255.0, c * shade) for c in colour))

    def render(self, truth: SimTruth, jpeg_quality: int = 90) -> np.ndarray:
        s = SUPERSAMPLE
        img = np.zeros((self.h * s, self.w * s, 3), np.uint8)
        img[:] = (70, 72, 75)
        fx, fy = self.field_half_m[0] + 0.3, self.field_half_m[1] + 0.3  # the boundary
        t = np.linspace(-1, 1, 81)
        border = np.concatenate([np.stack([t * fx, np.full_like(t, -fy)], 1),
                                 np.stack([np.full_like(t, fx), t * fy], 1),
                                 np.stack([-t * fx, np.full_like(t, fy)], 1),
                                 np.stack([np.full_like(t, -fx), -t * fy], 1)])
        self._fill(img, np.column_stack([border, np.zeros(len(border))]), self.colours["carpet"])
        hx, hy = self.field_half_m
        for p0, p1 in (((-hx, -hy), (hx, -hy)), ((hx, -hy), (hx, hy)), ((hx, hy), (-hx, hy)),
                       ((-hx, hy), (-hx, -hy)), ((0, -hy), (0, hy))):
            p0, p1 = np.array(p0, float), np.array(p1, float)
            d = (p1 - p0) / np.hypot(*(p1 - p0))
            n = np.array([-d[1], d[0]]) * 0.005
            k = np.linspace(0, 1, 60)[:, None]
            a = p0 + k * (p1 - p0)
            poly = np.concatenate([a + n, (a - n)[::-1]])
            self._fill(img, np.column_stack([poly, np.zeros(len(poly))]), self.colours["white"])
        b = truth.ball
        self._disc(img, (b.x_m, b.y_m), patterns.BALL_RADIUS_M + b.z_m, patterns.BALL_RADIUS_M,
                   self.colours["orange"])
        half = math.acos(self.front_cut_m / self.robot_radius_m)
        a = np.linspace(half, 2 * math.pi - half, 60)
        body = np.stack([self.robot_radius_m * np.cos(a), self.robot_radius_m * np.sin(a)], 1)
        for r in sorted(truth.robots, key=lambda r: self.heights[r.team]):
            z = self.heights[r.team]
            c, sn = math.cos(r.theta_rad), math.sin(r.theta_rad)
            world = body @ np.array([[c, sn], [-sn, c]]) + (r.x_m, r.y_m)
            low = self._project(np.column_stack([world, np.zeros(len(world))]))
            high = self._project(np.column_stack([world, np.full(len(world), z)]))
            hull = cv2.convexHull(np.round(np.concatenate([low, high]) * s * 16).astype(
                np.int32))
            cv2.fillPoly(img, [hull], self.colours["side"], cv2.LINE_8, 4)
            self._fill(img, np.column_stack([world, np.full(len(world), z)]), self.colours["top"])
            dots = patterns.dot_positions(r.x_m, r.y_m, r.theta_rad)[0]
            self._disc(img, dots[0], z, patterns.CENTER_DOT_DIAMETER_M / 2, self.colours[r.team])
            for colour, p in zip(patterns.pattern(r.robot_id), dots[1:], strict=True):
                self._disc(img, p, z, patterns.ID_DOT_DIAMETER_M / 2, self.colours[colour])
        small = cv2.resize(img, (self.w, self.h), interpolation=cv2.INTER_AREA)
        lit = small.astype(np.float32) * self.light
        lit = cv2.GaussianBlur(lit, (0, 0), 0.7)
        lit += self.rng.normal(0, 1, lit.shape).astype(np.float32) * np.sqrt(
            np.maximum(lit, 1.0)) * 0.25
        out = np.clip(lit, 0, 255).astype(np.uint8)
        _, enc = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
        return cv2.imdecode(enc, cv2.IMREAD_COLOR)
