"""The simulated overhead cameras: BGR frames of the scene, and the same scene as exact detections.

Pipeline per camera (``CameraRenderer``): once, the static background — floor, carpet, white
field lines and centre circle, boundary walls and goals — is drawn by projecting densely sampled
outlines through the camera model (``core.camera``) and filling them with ``cv2.fillPoly``
(antialiased, sub-pixel vertices), then lit by a smooth gain map (vignette and a linear gradient)
and softened by the optics' blur. Per frame: copy the background; draw the ball and the robots
(body sides, dark top plate, SSL pattern at the robot's height, ball at its centre height) in
order of height, each object's colour lit by the gain at its position (robots outside the
camera's view box are left out before any projection); objects that move more
than ``blur_step_px`` during the exposure are drawn at several sub-exposure instants inside their
bounding box and averaged there (motion blur); finally sensor noise is added from a pre-drawn
Gaussian texture at a random offset (drawing fresh full-frame noise costs 8x more), as a saturating
add of its positive part and subtract of its negative part (two uint8 passes, 8x faster than one
add of a signed texture).

Timing: a frame's ``t_capture_ns`` is the middle of its exposure; the sim extrapolates the truth
it is given to that instant with the truth's velocities. Frames fall at ``phase_s + k / fps``;
when the frame becomes available downstream is the realism preset's vision delay
(``sim.realism``), not the renderer's business.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np
from msgspec import Meta

from control.config import RobotConfig
from core import patterns
from core.camera import CameraModel, SslCamera, overhead_camera
from core.clock import NS_PER_S
from core.config import KeyedError, Section
from core.geometry import FieldGeometry, field
from core.msgs import DetectedBall, DetectedRobot, DetectionFrame, SimTruth, TruthBall, TruthRobot

_SHIFT = 4  # fractional bits of polygon vertices handed to cv2.fillPoly
_SCALE = float(1 << _SHIFT)
_FLOOR_BGR = (95, 95, 100)
_WALL_BGR = (30, 30, 30)
_GOAL_BGR = (140, 140, 140)
_SIDE_SHADE = 0.7  # robot body sides are darker than the top plate
_NOISE_PAD = 64


class SimCameraConfig(Section):
    """The simulated cameras (``[sim_camera]``): rig layout, optics, image effects and timing.

    ``grid`` cameras along (x, y) tile the carpet with ``overlap_m`` shared on each inner edge;
    each hangs ``mount_height_m`` above the centre of its tile with its long image side along the
    tile's long side. ``distortion`` is SSL-Vision's radial coefficient k. Lighting: brightness
    falls by ``vignette`` toward the image corners and changes by ``gradient`` across the image
    along ``gradient_angle_deg``. ``noise_sigma`` is the sensor noise in 8-bit counts.
    """

    width_px: Annotated[int, Meta(gt=0, le=8192)] = 780
    height_px: Annotated[int, Meta(gt=0, le=8192)] = 580
    grid: tuple[Annotated[int, Meta(ge=1, le=8)], Annotated[int, Meta(ge=1, le=8)]] = (2, 2)
    overlap_m: Annotated[float, Meta(ge=0)] = 0.4
    mount_height_m: Annotated[float, Meta(gt=0)] = 4.0
    distortion: float = 0.15
    fps: Annotated[float, Meta(gt=0)] = 60.0
    phase_s: float = 0.0
    exposure_s: Annotated[float, Meta(ge=0)] = 0.004
    blur_step_px: Annotated[float, Meta(gt=0)] = 0.5
    max_blur_samples: Annotated[int, Meta(ge=1)] = 8
    vignette: Annotated[float, Meta(ge=0, lt=1)] = 0.25
    gradient: Annotated[float, Meta(ge=0, lt=1)] = 0.15
    gradient_angle_deg: float = 30.0
    optics_blur_px: Annotated[float, Meta(ge=0)] = 0.6
    noise_sigma: Annotated[float, Meta(ge=0)] = 2.0

    def check(self) -> None:
        if self.exposure_s * self.fps >= 1:
            raise KeyedError("exposure_s", f"{self.exposure_s} s does not fit in one frame at "
                                           f"fps {self.fps}")

    def frame_period_ns(self) -> int:
        return round(NS_PER_S / self.fps)

    def capture_times_ns(self, t0_ns: int, t1_ns: int) -> np.ndarray:
        """Mid-exposure instants of the frames in [t0_ns, t1_ns)."""
        period = NS_PER_S / self.fps
        phase = self.phase_s * NS_PER_S
        k0 = math.ceil((t0_ns - phase) / period)
        k1 = math.ceil((t1_ns - phase) / period)
        return np.round(phase + period * np.arange(k0, k1)).astype(np.int64)


def overhead_rig(geometry: FieldGeometry, config: SimCameraConfig,
                 top_m: float = patterns.ROBOT_HEIGHT_M) -> list[SslCamera]:
    """The cameras of ``config.grid`` over the carpet, ids row-major from the (-x, -y) corner.

    As SSL-Vision's cameras do, the rig sees everything up to the boundary walls: each camera's
    floor view is widened where needed so that a point ``top_m`` high (a robot's top, where its
    pattern is) over its tile's edge stays in the image (by parallax a top at the wall lies
    beyond the wall on the floor; one camera fitted to the carpet lost robots beside a goal)."""
    ex, ey = geometry.outer_extent_m()
    nx, ny = config.grid
    tile_x, tile_y = 2 * ex / nx, 2 * ey / ny
    grow = config.mount_height_m / (config.mount_height_m - top_m)
    view_x = max(tile_x + (config.overlap_m if nx > 1 else 0.0), tile_x * grow)
    view_y = max(tile_y + (config.overlap_m if ny > 1 else 0.0), tile_y * grow)
    portrait = (view_y > view_x) != (config.height_px > config.width_px)
    cams = []
    for iy in range(ny):
        for ix in range(nx):
            cx = -ex + (ix + 0.5) * tile_x
            cy = -ey + (iy + 0.5) * tile_y
            yaw, view = (math.pi / 2, (view_y, view_x)) if portrait else (0.0, (view_x, view_y))
            cams.append(overhead_camera(iy * nx + ix, (cx, cy, config.mount_height_m), view,
                                        config.width_px, config.height_px,
                                        distortion=config.distortion, yaw_rad=yaw))
    return cams


@dataclass(frozen=True)
class RenderedFrame:
    """One simulated camera image (BGR uint8) and the mid-exposure instant it shows."""

    camera_id: int
    t_capture_ns: int
    image: np.ndarray


def _heights(robot_height_m: float | Mapping[str, float]) -> dict[str, float]:
    if isinstance(robot_height_m, Mapping):
        return {"blue": float(robot_height_m["blue"]), "yellow": float(robot_height_m["yellow"])}
    return {"blue": float(robot_height_m), "yellow": float(robot_height_m)}


def _ring(radius_m: float, n: int) -> np.ndarray:
    a = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    return np.stack([radius_m * np.cos(a), radius_m * np.sin(a)], axis=1)


def _body_outline(radius_m: float, front_cut_m: float, n: int) -> np.ndarray:
    """The robot's top outline in the robot frame: a circle cut flat at x = front_cut_m."""
    half = math.acos(min(front_cut_m / radius_m, 1.0))
    a = np.linspace(half, 2 * math.pi - half, n)
    return np.stack([radius_m * np.cos(a), radius_m * np.sin(a)], axis=1)


def _sample_segment(p0, p1, step_m: float) -> np.ndarray:
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    n = max(2, math.ceil(np.hypot(*(p1 - p0)) / step_m) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return p0 + t * (p1 - p0)


def _rect_outline(p0, p1, half_width_m: float, step_m: float) -> np.ndarray:
    """Closed outline (N, 2) of the strip of half-width ``half_width_m`` around segment p0-p1."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    d = d / np.hypot(*d)
    n = np.array([-d[1], d[0]]) * half_width_m
    a0, a1 = p0 - d * half_width_m, p1 + d * half_width_m
    left = _sample_segment(a0 + n, a1 + n, step_m)
    right = _sample_segment(a1 - n, a0 - n, step_m)
    return np.concatenate([left, right])


class CameraRenderer:
    """Renders BGR frames of a ``SimTruth`` as seen by one camera (see the module docstring)."""

    def __init__(self, camera: CameraModel, geometry: FieldGeometry,
                 config: SimCameraConfig | None = None,
                 robot_height_m: float | Mapping[str, float] = patterns.ROBOT_HEIGHT_M,
                 robot: RobotConfig | None = None, ball_radius_m: float = patterns.BALL_RADIUS_M,
                 seed: int = 0) -> None:
        self.camera = camera
        self.geometry = geometry
        self.config = config or SimCameraConfig()
        self.robot_height_m = _heights(robot_height_m)
        self.robot = robot or RobotConfig()
        self.ball_radius_m = float(ball_radius_m)
        self.width_px, self.height_px = camera.size_px
        self.gain = self._gain_map()
        self.background = self._background()
        rng = np.random.default_rng(seed)
        self._noise = None
        if self.config.noise_sigma > 0:
            shape = (self.height_px + _NOISE_PAD, self.width_px + _NOISE_PAD, 3)
            noise = np.round(rng.normal(0.0, self.config.noise_sigma, shape)).clip(-127, 127)
            # a saturating add of the positive part then a saturating subtract of the negative
            # part is the signed add, in two fast uint8 passes instead of one mixed-type one
            self._noise = (np.maximum(noise, 0).astype(np.uint8),
                           np.maximum(-noise, 0).astype(np.uint8))
        self._robot_template = self._make_robot_template()
        self._ball_ring = _ring(self.ball_radius_m, 24)
        self._view_box = self._floor_view_box(max(self.robot_height_m.values()))

    # --- static parts ----------------------------------------------------------------------

    def _floor_view_box(self, top_m: float, samples: int = 64) -> tuple[float, ...]:
        """(x0, y0, x1, y1): a field box holding every point from the floor to ``top_m`` that
        the image can show (infinite when a boundary ray misses either plane).

        The image border is traced into the planes z = 0 and z = ``top_m``; a ray's points
        between them lie between its two hits, so the box of both traces holds them all.
        """
        w, h = self.width_px - 0.5, self.height_px - 0.5
        s = np.linspace(0.0, 1.0, samples)
        u, v = -0.5 + s * (w + 0.5), -0.5 + s * (h + 0.5)
        border = np.concatenate([np.column_stack([u, np.full(samples, -0.5)]),
                                 np.column_stack([u, np.full(samples, h)]),
                                 np.column_stack([np.full(samples, -0.5), v]),
                                 np.column_stack([np.full(samples, w), v])])
        hits = np.concatenate([self.camera.image_to_field(border, z) for z in (0.0, top_m)])
        if not np.isfinite(hits).all():
            return (-math.inf, -math.inf, math.inf, math.inf)
        lo, hi = hits.min(axis=0), hits.max(axis=0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    def _robot_out_of_view(self, robot: TruthRobot, dt: float) -> bool:
        """True when no part of ``robot`` during the exposure around ``dt`` can reach the image.

        The reach is the robot's radius, its travel over half the exposure and a 5 cm margin for
        the box's sampling and the antialiased edge, so a skipped robot would have drawn nothing.
        """
        x0, y0, x1, y1 = self._view_box
        reach = (self.robot.radius_m + 0.05 + math.hypot(robot.vx_mps, robot.vy_mps)
                 * self.config.exposure_s / 2)
        x = robot.x_m + robot.vx_mps * dt
        y = robot.y_m + robot.vy_mps * dt
        return x + reach < x0 or x - reach > x1 or y + reach < y0 or y - reach > y1

    def _gain_map(self) -> np.ndarray:
        cfg = self.config
        w, h = self.width_px, self.height_px
        u = (np.arange(w, dtype=np.float32) - (w - 1) / 2)[None, :]
        v = (np.arange(h, dtype=np.float32) - (h - 1) / 2)[:, None]
        r_corner = math.hypot((w - 1) / 2, (h - 1) / 2)
        a = math.radians(cfg.gradient_angle_deg)
        radial = 1.0 - cfg.vignette * (u * u + v * v) / r_corner**2
        linear = 1.0 + cfg.gradient * (math.cos(a) * u + math.sin(a) * v) / r_corner
        return (radial * linear).astype(np.float32)

    def _fill(self, img: np.ndarray, polygons: Sequence[np.ndarray], colour,
              z_m: float | None = None) -> None:
        """Project world polygons ((N, 3), or (N, 2) at height ``z_m``); fill them in one call."""
        pts = []
        for poly in polygons:
            if poly.shape[1] == 2:
                poly = np.column_stack([poly, np.full(len(poly), z_m)])
            px = self.camera.field_to_image(poly)
            if np.isfinite(px).all():
                pts.append(np.round(px * _SCALE).astype(np.int32))
        if pts:
            cv2.fillPoly(img, pts, colour, lineType=cv2.LINE_AA, shift=_SHIFT)

    def _box_faces(self, p0, p1, half_width_m: float, height_m: float) -> list[np.ndarray]:
        """Top face and both long vertical faces of a wall along p0-p1, as sampled 3-D polygons."""
        outline = _rect_outline(p0, p1, half_width_m, 0.05)
        k = len(outline) // 2
        edge_a, edge_b = outline[:k], outline[k:][::-1]
        faces = []
        for edge in (edge_a, edge_b):
            low = np.column_stack([edge, np.zeros(len(edge))])
            high = np.column_stack([edge, np.full(len(edge), height_m)])
            faces.append(np.concatenate([low, high[::-1]]))
        faces.append(np.column_stack([outline, np.full(len(outline), height_m)]))
        return faces

    def _background(self) -> np.ndarray:
        g = self.geometry
        img = np.empty((self.height_px, self.width_px, 3), np.uint8)
        img[:] = _FLOOR_BGR
        ex, ey = g.outer_extent_m()
        carpet = np.concatenate([_sample_segment(a, b, 0.05)[:-1] for a, b in (
            ((-ex, -ey), (ex, -ey)), ((ex, -ey), (ex, ey)), ((ex, ey), (-ex, ey)),
            ((-ex, ey), (-ex, -ey)))])
        self._fill(img, [carpet], patterns.COLOURS_BGR["carpet"], 0.0)
        white = patterns.COLOURS_BGR["white"]
        lw = g.line_thickness_m / 2
        r = g.center_circle_radius_m
        n_circle = max(64, math.ceil(2 * math.pi * r / 0.02))
        self._fill(img, [_ring(r + lw, n_circle), _ring(r - lw, n_circle)], white, 0.0)
        self._fill(img, [_rect_outline(p0, p1, lw, 0.05) for _, p0, p1 in g.line_segments()],
                   white, 0.0)
        for side in (-1, 1):
            x_line = side * g.half_length_m
            x_back = x_line + side * (g.goal_depth_m + g.goal_wall_thickness_m / 2)
            hw = g.goal_width_m / 2 + g.goal_wall_thickness_m / 2
            walls = [((x_back, -hw), (x_back, hw)), ((x_line, hw), (x_back, hw)),
                     ((x_line, -hw), (x_back, -hw))]
            for p0, p1 in walls:
                self._fill_faces(img, self._box_faces(p0, p1, g.goal_wall_thickness_m / 2,
                                                      g.goal_height_m), _GOAL_BGR)
        corners = ((-ex, -ey), (ex, -ey), (ex, ey), (-ex, ey))
        for i in range(4):
            self._fill_faces(img, self._box_faces(corners[i], corners[(i + 1) % 4], 0.02, 0.1),
                             _WALL_BGR)
        lit = cv2.multiply(img.astype(np.float32), cv2.merge([self.gain] * 3))
        if self.config.optics_blur_px > 0:
            lit = cv2.GaussianBlur(lit, (0, 0), self.config.optics_blur_px)
        return np.clip(lit, 0, 255).astype(np.uint8)

    def _fill_faces(self, img, faces, colour) -> None:
        for face in faces:
            self._fill(img, [face], colour)

    # --- dynamic objects -------------------------------------------------------------------

    def _make_robot_template(self) -> dict[str, np.ndarray]:
        body = _body_outline(self.robot.radius_m, self.robot.front_cut_m, 48)
        centre = _ring(patterns.CENTER_DOT_DIAMETER_M / 2, 32)
        dot = _ring(patterns.ID_DOT_DIAMETER_M / 2, 24)
        return {"body": body, "centre": centre,
                "dots": np.stack([dot + off for off in patterns.ID_DOT_OFFSETS_M])}

    def _gain_at(self, px: np.ndarray) -> float:
        """The lighting gain at the mean of the finite pixels ``px`` (..., 2)."""
        pts = px.reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts) == 0:
            return 1.0
        u, v = pts.mean(axis=0)
        u = min(max(round(float(u)), 0), self.width_px - 1)
        v = min(max(round(float(v)), 0), self.height_px - 1)
        return float(self.gain[v, u])

    @staticmethod
    def _lit(colour, gain: float) -> tuple[float, float, float]:
        return tuple(min(255.0, c * gain) for c in colour)

    def _robot_polygons(self, poses: np.ndarray, height_m: float) -> np.ndarray:
        """Projected outlines of robots at poses (M, 3): (M, P, 2) pixels.

        Point order: body at the floor, body at the top, centre dot, then the four id dots.
        """
        t = self._robot_template
        local = np.concatenate([t["body"], t["body"], t["centre"], t["dots"].reshape(-1, 2)])
        z = np.concatenate([np.zeros(len(t["body"])), np.full(len(local) - len(t["body"]),
                                                               height_m)])
        c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
        wx = poses[:, 0:1] + c * local[None, :, 0] - s * local[None, :, 1]
        wy = poses[:, 1:2] + s * local[None, :, 0] + c * local[None, :, 1]
        pts = np.stack([wx, wy, np.broadcast_to(z, wx.shape)], axis=2).reshape(-1, 3)
        return self.camera.field_to_image(pts).reshape(len(poses), len(local), 2)

    def _draw_robot(self, img, px: np.ndarray, gain: float, origin, team: str,
                    robot_id: int) -> None:
        nb = len(self._robot_template["body"])
        nc = len(self._robot_template["centre"])
        nd = self._robot_template["dots"].shape[1]
        if not np.isfinite(px).all():
            return
        q = np.round((px - origin) * _SCALE).astype(np.int32)
        dark = patterns.COLOURS_BGR["dark"]
        hull = cv2.convexHull(q[:2 * nb])
        aa = cv2.LINE_AA
        cv2.fillPoly(img, [hull], self._lit(dark, gain * _SIDE_SHADE), lineType=aa, shift=_SHIFT)
        cv2.fillPoly(img, [q[nb:2 * nb]], self._lit(dark, gain), lineType=aa, shift=_SHIFT)
        cv2.fillPoly(img, [q[2 * nb:2 * nb + nc]], self._lit(patterns.COLOURS_BGR[team], gain),
                     lineType=aa, shift=_SHIFT)
        dots = q[2 * nb + nc:].reshape(4, nd, 2)
        for colour, ring in zip(patterns.pattern(robot_id), dots, strict=True):
            cv2.fillPoly(img, [ring], self._lit(patterns.COLOURS_BGR[colour], gain),
                         lineType=aa, shift=_SHIFT)

    def _ball_polygons(self, centres: np.ndarray) -> np.ndarray:
        ring = self._ball_ring
        pts = np.concatenate([centres[:, None, :2] + ring[None], np.broadcast_to(
            centres[:, None, 2:3], (len(centres), len(ring), 1))], axis=2)
        return self.camera.field_to_image(pts.reshape(-1, 3)).reshape(len(centres), len(ring), 2)

    def _draw_ball(self, img, px: np.ndarray, gain: float, origin) -> None:
        if np.isfinite(px).all():
            q = np.round((px - origin) * _SCALE).astype(np.int32)
            cv2.fillPoly(img, [q], self._lit(patterns.COLOURS_BGR["orange"], gain),
                         lineType=cv2.LINE_AA, shift=_SHIFT)

    def _sample_offsets_s(self, px_start: np.ndarray, px_end: np.ndarray) -> np.ndarray:
        """Sub-exposure instants (s, relative to mid-exposure) for an object moving this far."""
        cfg = self.config
        with np.errstate(invalid="ignore"):
            travel = np.nanmax(np.hypot(*(px_end - px_start).T)) if len(px_start) else 0.0
        if not np.isfinite(travel) or cfg.exposure_s == 0:
            return np.zeros(1)
        n = int(np.clip(math.ceil(travel / cfg.blur_step_px), 1, cfg.max_blur_samples))
        return ((np.arange(n) + 0.5) / n - 0.5) * cfg.exposure_s

    def _draw_object(self, img, polygons_at, draw) -> None:
        """Draw one object, averaged over sub-exposure instants when it moves (motion blur).

        ``polygons_at(offsets_s)`` gives its projected outline points at those instants;
        ``draw(img, points, gain, origin)`` paints one instant.
        """
        half = self.config.exposure_s / 2
        ends = polygons_at(np.array([-half, half]))
        gain = self._gain_at(ends)
        offsets = self._sample_offsets_s(ends[0], ends[1])
        if len(offsets) == 1:
            draw(img, polygons_at(offsets)[0], gain, (0.0, 0.0))
            return
        polys = polygons_at(offsets)
        finite = polys[np.isfinite(polys).all(axis=2)]
        if len(finite) == 0:
            return
        x0 = int(max(0, math.floor(finite[:, 0].min()) - 2))
        y0 = int(max(0, math.floor(finite[:, 1].min()) - 2))
        x1 = int(min(self.width_px, math.ceil(finite[:, 0].max()) + 3))
        y1 = int(min(self.height_px, math.ceil(finite[:, 1].max()) + 3))
        if x1 <= x0 or y1 <= y0:
            return
        crop = img[y0:y1, x0:x1]
        acc = np.zeros(crop.shape, np.uint16)
        for poly in polys:
            layer = crop.copy()
            draw(layer, poly, gain, (x0, y0))
            acc += layer
        crop[:] = ((acc + len(polys) // 2) // len(polys)).astype(np.uint8)

    def render(self, truth: SimTruth, t_ns: int | None = None,
               rng: np.random.Generator | None = None) -> RenderedFrame:
        """The frame whose exposure is centred on ``t_ns`` (default: the truth's instant).

        Poses are extrapolated from ``truth`` with its velocities; ``rng`` picks the noise
        offset (a fresh seeded Generator when omitted, so frames are reproducible).
        """
        t_ns = truth.t_ns if t_ns is None else int(t_ns)
        dt = (t_ns - truth.t_ns) / NS_PER_S
        rng = rng or np.random.default_rng(t_ns % (1 << 63))
        img = self.background.copy()
        objects: list[tuple[float, object]] = [
            (self.ball_radius_m + truth.ball.z_m, truth.ball)]
        objects += [(self.robot_height_m[r.team], r) for r in truth.robots
                    if not self._robot_out_of_view(r, dt)]
        for _, obj in sorted(objects, key=lambda item: item[0]):
            if isinstance(obj, TruthBall):
                self._draw_object(img, self._ball_at(obj, dt), self._draw_ball)
            elif isinstance(obj, TruthRobot):
                self._draw_object(img, self._robot_at(obj, dt), functools.partial(
                    self._draw_robot, team=obj.team, robot_id=obj.robot_id))
        if self._noise is not None:
            dy, dx = rng.integers(0, _NOISE_PAD, size=2)
            up, down = (n[dy:dy + self.height_px, dx:dx + self.width_px] for n in self._noise)
            cv2.add(img, up, dst=img)
            cv2.subtract(img, down, dst=img)
        return RenderedFrame(camera_id=self.camera.camera_id, t_capture_ns=t_ns, image=img)

    def _ball_at(self, ball: TruthBall, dt: float):
        zc = self.ball_radius_m + ball.z_m

        def polygons_at(offsets: np.ndarray) -> np.ndarray:
            tau = dt + offsets
            centres = np.stack([ball.x_m + ball.vx_mps * tau, ball.y_m + ball.vy_mps * tau,
                                np.full(len(tau), zc)], axis=1)
            return self._ball_polygons(centres)
        return polygons_at

    def _robot_at(self, robot: TruthRobot, dt: float):
        h = self.robot_height_m[robot.team]

        def polygons_at(offsets: np.ndarray) -> np.ndarray:
            tau = dt + offsets
            poses = np.stack([robot.x_m + robot.vx_mps * tau, robot.y_m + robot.vy_mps * tau,
                              robot.theta_rad + robot.omega_radps * tau], axis=1)
            return self._robot_polygons(poses, h)
        return polygons_at


# --- exact detections -----------------------------------------------------------------------

def ground_truth_detections(truth: SimTruth, camera: CameraModel, frame_number: int = 0,
                            t_sent_ns: int | None = None,
                            robot_height_m: float | Mapping[str, float] = patterns.ROBOT_HEIGHT_M,
                            ball_radius_m: float = patterns.BALL_RADIUS_M,
                            robot_radius_m: float = patterns.ROBOT_RADIUS_M) -> DetectionFrame:
    """What ``camera`` sees of ``truth``, exactly: true poses and their true pixel positions.

    A robot is seen when its centre and all four id dots project inside the image (at its
    height); the ball when its centre does (at its centre height) and no robot top covers that
    pixel. Robots of the same team share a height.
    """
    heights = _heights(robot_height_m)
    robots = truth.robots
    seen_robots: list[DetectedRobot] = []
    # the robots' tops, which hide the ball: centres (K, 2) and radii (K,) in pixels
    top_px, top_radius_px = np.zeros((0, 2)), np.zeros(0)
    if robots:
        x = np.array([r.x_m for r in robots])
        y = np.array([r.y_m for r in robots])
        th = np.array([r.theta_rad for r in robots])
        h = np.array([heights[r.team] for r in robots])
        dots = patterns.dot_positions(x, y, th)
        pts = np.concatenate([dots, np.broadcast_to(h[:, None, None], (len(robots), 5, 1))],
                             axis=2)
        rim = np.stack([x + robot_radius_m, y, h], axis=1)
        px = camera.field_to_image(np.concatenate([pts.reshape(-1, 3), rim])).reshape(-1, 2)
        dot_px, rim_px = px[:5 * len(robots)].reshape(-1, 5, 2), px[5 * len(robots):]
        inside = camera.contains(dot_px.reshape(-1, 2)).reshape(-1, 5).all(axis=1)
        centre_px = dot_px[:, 0]
        top = np.isfinite(rim_px).all(axis=1)
        top_px, top_radius_px = centre_px[top], np.hypot(*(rim_px[top] - centre_px[top]).T)
        for r, ok, (px_x, px_y), h_m in zip(robots, inside.tolist(), centre_px.tolist(),
                                             h.tolist(), strict=True):
            if ok:
                seen_robots.append(DetectedRobot(
                    team=r.team, robot_id=r.robot_id, x_m=r.x_m, y_m=r.y_m,
                    theta_rad=r.theta_rad, pixel_x=px_x, pixel_y=px_y, height_m=h_m))
    b = truth.ball
    ball_px = camera.field_to_image([[b.x_m, b.y_m, ball_radius_m + b.z_m]])[0]
    balls: tuple[DetectedBall, ...] = ()
    covered = bool((np.hypot(*(ball_px - top_px).T) < top_radius_px).any())
    if camera.contains(ball_px[None])[0] and not covered:
        balls = (DetectedBall(x_m=b.x_m, y_m=b.y_m, z_m=b.z_m, pixel_x=float(ball_px[0]),
                              pixel_y=float(ball_px[1])),)
    return DetectionFrame(camera_id=camera.camera_id, frame_number=frame_number,
                          t_capture_ns=truth.t_ns,
                          t_sent_ns=truth.t_ns if t_sent_ns is None else t_sent_ns,
                          robots=tuple(seen_robots), balls=balls, source="sim")


# --- benchmark ------------------------------------------------------------------------------

def bench_scene(geometry: FieldGeometry, n_per_team: int, moving: bool,
                seed: int = 0) -> SimTruth:
    """A match-like scene: ``n_per_team`` robots a side spread over the field, and the ball."""
    rng = np.random.default_rng(seed)
    robots = []
    for team in ("blue", "yellow"):
        for rid in range(n_per_team):
            v = rng.uniform(-2.5, 2.5, 3) if moving else np.zeros(3)
            robots.append(TruthRobot(
                team=team, robot_id=rid,
                x_m=float(rng.uniform(-geometry.half_length_m, geometry.half_length_m) * 0.9),
                y_m=float(rng.uniform(-geometry.half_width_m, geometry.half_width_m) * 0.9),
                theta_rad=float(rng.uniform(-math.pi, math.pi)), vx_mps=float(v[0]),
                vy_mps=float(v[1]), omega_radps=float(v[2] * 3)))
    vb = rng.uniform(-4, 4, 2) if moving else np.zeros(2)
    ball = TruthBall(x_m=0.3, y_m=-0.2, z_m=0.0, vx_mps=float(vb[0]), vy_mps=float(vb[1]))
    return SimTruth(t_ns=0, robots=tuple(robots), ball=ball)


def bench_render(resolutions: Sequence[tuple[int, int]] = ((780, 580), (1920, 1200)),
                 frames: int = 30, division: str = "A", n_per_team: int = 11,
                 moving: bool = True) -> dict[str, dict[str, float]]:
    """Render cost per frame of one camera of the default rig (``"WxH"`` -> ms statistics).

    The scene is 11 v 11 + ball moving at match speeds (motion blur on), the camera the rig's
    first; the static background is built before timing. Times are wall-clock per frame.
    """
    geometry = field(division)
    truth = bench_scene(geometry, n_per_team, moving)
    out: dict[str, dict[str, float]] = {}
    for w, h in resolutions:
        cfg = SimCameraConfig(width_px=w, height_px=h, grid=(1, 1))
        t0 = time.perf_counter()
        renderer = CameraRenderer(overhead_rig(geometry, cfg)[0], geometry, cfg)
        setup_ms = (time.perf_counter() - t0) * 1e3
        rng = np.random.default_rng(0)
        times = []
        for k in range(frames):
            t0 = time.perf_counter()
            renderer.render(truth, truth.t_ns + k * cfg.frame_period_ns() // 8, rng)
            times.append((time.perf_counter() - t0) * 1e3)
        arr = np.array(times)
        out[f"{w}x{h}"] = {"median_ms": float(np.median(arr)),
                           "p90_ms": float(np.percentile(arr, 90)),
                           "setup_ms": setup_ms, "frames": frames}
    return out
