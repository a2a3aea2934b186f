"""One camera frame in, one ``DetectionFrame`` out: robots (team, id, pose) and ball candidates.

Pipeline (``Detector.detect``):

1. Lighting: every ``relight_every`` frames the frame's lighting is measured (per tile, from the
   field and the lines, ``vision.colour``) and folded into the colour lookup tables.
2. Colour: per-channel ``cv2.LUT`` bitmasks and ``bitwise_and`` give every pixel's classes.
3. Blobs: ``findContours`` per blob class, centroids and shape from the contours
   (``vision.blobs``); elongated blobs (lines, streaks of glare) are dropped.
4. Patterns: each team-colour blob is a centre candidate; id dots around it are fitted to the
   standard pattern (``vision.patterns``) on the plane of that team's robot tops. Id, heading,
   position, a confidence; duplicates suppressed (one robot per team and id, none overlapping).
5. Ball: orange blobs of a ball's size, off every robot top, on the carpet (``vision.ball``).

With a ``CameraModel`` positions are field coordinates at the right heights: robot tops at their
team's height, the ball at its centre's height. Without one (pixel mode) the image is taken as a
top view (u along +x, v along -y, origin at the image centre) whose scale comes from the size of
the centre dots, so a pattern sheet or uncalibrated footage can be read.

Tracking windows: once objects are found, the following frames search only windows around their
predicted pixels (last position plus pixel velocity), packed into one mosaic so the colour and
contour passes run once per frame. A full scan runs every ``full_scan_every`` frames (new objects
appear there), and at once on a frame where a tracked object is not found in its window.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import cv2
import numpy as np
from msgspec import Meta

from core import patterns
from core.camera import CameraModel, parse_calibration
from core.config import KeyedError, Section
from core.errors import UserError
from core.geometry import FieldGeometry, wrap_angle
from core.msgs import DetectedBall, DetectedRobot, DetectionFrame
from vision import ball as ballmod
from vision.blobs import Blobs, find_class_blobs
from vision.calibration import px_per_m
from vision.colour import (
    BLOB_CLASSES,
    ColourProfile,
    box_tables,
    compile_table,
    load_profile,
    measure_lighting,
)
from vision.patterns import fit_patterns, read_ids, slot_positions

TEAMS = ("blue", "yellow")
_GAIN_STEP = math.log(1.05)  # windows lit within 5 % share tables
_ORANGE, _BLUE, _YELLOW, _PINK, _GREEN = (BLOB_CLASSES.index(c) for c in (
    "orange", "blue", "yellow", "pink", "green"))
Fraction = Annotated[float, Meta(gt=0.0)]


class FrameError(UserError):
    """A frame the detector cannot read: wrong size for its camera, not 8-bit BGR."""


class DetectorConfig(Section):
    """The detector (``[detector]``): blob filters, pattern tolerances, ball filters, windows.

    Sizes are relative to what the camera model (or, in pixel mode, the centre dot) predicts.
    """

    min_blob_px: Annotated[float, Meta(ge=1)] = 2.0
    max_elongation: Annotated[float, Meta(ge=1)] = 2.2
    centre_area_range: tuple[Fraction, Fraction] = (0.3, 3.0)
    dot_area_range: tuple[Fraction, Fraction] = (0.12, 3.0)
    ring_tol_m: Annotated[float, Meta(gt=0, le=0.05)] = 0.022
    slot_tol_m: Annotated[float, Meta(gt=0, le=0.05)] = 0.02
    max_rms_m: Annotated[float, Meta(gt=0)] = 0.015
    max_candidates: Annotated[int, Meta(ge=4, le=16)] = 6
    duplicate_distance_m: Annotated[float, Meta(ge=0)] = 0.12
    ball_area_range: tuple[Fraction, Fraction] = (0.3, 4.0)
    ball_max_elongation: Annotated[float, Meta(ge=1)] = 3.5
    ball_field_margin_m: Annotated[float, Meta(ge=0)] = 0.1
    max_balls: Annotated[int, Meta(ge=0)] = 4
    relight_every: Annotated[int, Meta(ge=1)] = 30
    scan_step_px: Annotated[int, Meta(ge=1, le=4)] = 1
    windows: bool = True
    full_scan_every: Annotated[int, Meta(ge=1)] = 10
    window_margin_m: Annotated[float, Meta(ge=0)] = 0.03
    ball_window_m: Annotated[float, Meta(gt=0)] = 0.15
    track_timeout_s: Annotated[float, Meta(gt=0)] = 0.1

    def check(self) -> None:
        for name in ("centre_area_range", "dot_area_range", "ball_area_range"):
            lo, hi = getattr(self, name)
            if lo >= hi:
                raise KeyedError(name, f"{lo} is not below {hi}")


@dataclass(frozen=True)
class ObjectHeights:
    """Heights the detector projects at: robot tops per team and the ball's centre (m).

    A ``core.camera.Calibration`` has the same two attributes and may be passed instead.
    """

    robot_height_m: Mapping[str, float]
    ball_height_m: float


def default_heights() -> ObjectHeights:
    """The calibration file's defaults (``core.camera``), so they have one home."""
    doc = parse_calibration({"camera": [{"camera_id": 0, "camera_matrix": np.eye(3).tolist(),
                                         "dist_coeffs": [], "rvec": [0, 0, 0],
                                         "tvec": [0, 0, 1]}]}, "defaults")
    return ObjectHeights(robot_height_m=dict(doc.robot_height_m), ball_height_m=doc.ball_height_m)


@dataclass
class _Track:
    u: float
    v: float
    vu: float
    vv: float
    t_ns: int
    px_per_m: float


@dataclass(frozen=True)
class _Window:
    x0: int
    y0: int
    x1: int
    y1: int
    mx: int  # where it sits in the mosaic
    my: int
    tables: np.ndarray  # (3, 256) channel tables of its light


class Detector:
    """Finds the robots and the ball in frames of one camera (see the module docstring)."""

    def __init__(self, cfg: DetectorConfig | None = None, camera: CameraModel | None = None,
                 heights: ObjectHeights | None = None,
                 profile: ColourProfile | str | Path | None = None,
                 geometry: FieldGeometry | None = None) -> None:
        self.cfg = cfg or DetectorConfig()
        self.camera = camera
        self.heights = heights or default_heights()
        self.profile = profile if isinstance(profile, ColourProfile) else load_profile(profile)
        self.geometry = geometry
        self.camera_id = camera.camera_id if camera is not None else 0
        self._table = None
        self._gains: np.ndarray | None = None
        self._frames_since_light = 0
        self._frames_since_full = 0
        self._tracks: dict[tuple, _Track] = {}
        self._scale_maps: dict[tuple, tuple] = {}
        self._shape: tuple[int, int] = (0, 0)
        self._coarse_table = None
        self._band_tables: dict[tuple, np.ndarray] = {}
        robot_h = self.heights.robot_height_m
        self._heights_list = sorted({float(robot_h[t]) for t in TEAMS}
                                    | {float(self.heights.ball_height_m)})
        self._team_plane = np.array([self._heights_list.index(float(robot_h[t])) for t in TEAMS])
        self._ball_plane = self._heights_list.index(float(self.heights.ball_height_m))
        self.full_scans = 0
        self.window_scans = 0

    def reset(self) -> None:
        """Forget the lighting and the tracked objects (next frame is a full scan)."""
        self._table = None
        self._tracks.clear()

    # --- the frame ---------------------------------------------------------------------------

    def _check(self, image: np.ndarray) -> None:
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 \
                or image.shape[2] != 3:
            shape = getattr(image, "shape", None)
            raise FrameError(f"camera {self.camera_id}: expected an 8-bit BGR frame (H, W, 3), "
                             f"got {getattr(image, 'dtype', type(image).__name__)} {shape}")
        self._shape = image.shape[:2]
        cam = self.camera
        if cam is not None and cam.width_px is not None and cam.height_px is not None:
            h, w = image.shape[:2]
            if (w, h) != (cam.width_px, cam.height_px):
                raise FrameError(f"camera {cam.camera_id}: frame is {w}x{h} but the calibration "
                                 f"says {cam.width_px}x{cam.height_px}")

    def _lighting(self, image: np.ndarray) -> None:
        shape = image.shape[:2]
        if (self._table is None or self._table.shape != shape
                or self._frames_since_light >= self.cfg.relight_every):
            self._gains = measure_lighting(image, self.profile.normalise)
            self._table = compile_table(self.profile, self._gains, shape)
            self._coarse_table = None
            self._band_tables.clear()
            self._frames_since_light = 0
        self._frames_since_light += 1

    def detect(self, image_bgr: np.ndarray, t_capture_ns: int, frame_number: int = 0,
               t_sent_ns: int | None = None) -> DetectionFrame:
        """The robots and balls in ``image_bgr`` (taken at ``t_capture_ns``).

        ``t_sent_ns`` defaults to ``t_capture_ns``; a node stamps its publication time there.
        """
        self._check(image_bgr)
        self._lighting(image_bgr)
        result = None
        shape = image_bgr.shape[:2]
        if (self.cfg.windows and self._tracks
                and self._frames_since_full + 1 < self.cfg.full_scan_every):
            windows = self._windows(shape, self._track_reaches(t_capture_ns))
            if windows:
                result = self._interpret(*self._window_blobs(image_bgr, windows), image_bgr)
                if any(key not in result[2] for key in self._tracks):
                    result = None  # something tracked was lost: scan the whole frame now
        if result is None:
            step = self.cfg.scan_step_px
            if step == 1:
                result = self._interpret(*self._full_blobs(image_bgr), image_bgr)
            else:
                windows = self._windows(shape, self._coarse_reaches(image_bgr, step))
                result = (self._interpret(*self._window_blobs(image_bgr, windows), image_bgr)
                          if windows else ([], [], {}))
            self._frames_since_full = 0
            self.full_scans += 1
        else:
            self._frames_since_full += 1
            self.window_scans += 1
        robots, balls, found = result
        self._update_tracks(found, t_capture_ns)
        return DetectionFrame(camera_id=self.camera_id, frame_number=int(frame_number),
                              t_capture_ns=int(t_capture_ns),
                              t_sent_ns=int(t_capture_ns if t_sent_ns is None else t_sent_ns),
                              robots=tuple(robots), balls=tuple(balls))

    # --- blobs -------------------------------------------------------------------------------

    def _full_blobs(self, image: np.ndarray) -> tuple[Blobs, np.ndarray, np.ndarray]:
        """Blobs of every blob class in the whole frame: (blobs, class, cut by the border)."""
        table = self._table
        bits = table.classify(image)
        b, cls = find_class_blobs([table.mask(bits, n) for n in BLOB_CLASSES],
                                  self.cfg.min_blob_px)
        h, w = image.shape[:2]
        edge = (b.x0 <= 0) | (b.y0 <= 0) | (b.x1 >= w - 1) | (b.y1 >= h - 1)
        return b, cls, edge

    def _track_reaches(self, t_ns: int) -> list[tuple[float, float, float]]:
        """(u, v, reach px) around the predicted pixel of every tracked object."""
        out = []
        for key, tr in self._tracks.items():
            dt = (t_ns - tr.t_ns) / 1e9
            reach = (patterns.PATTERN_RADIUS_M + self.cfg.window_margin_m if key[0] == "robot"
                     else self.cfg.ball_window_m) * tr.px_per_m
            reach += 0.5 * math.hypot(tr.vu, tr.vv) * abs(dt) + 3
            out.append((tr.u + tr.vu * dt, tr.v + tr.vv * dt, reach))
        return out

    def _coarse_reaches(self, image: np.ndarray, step: int) -> list[tuple[float, float, float]]:
        """(u, v, reach px) around every team-colour and orange blob of the frame subsampled by
        ``step`` (nearest pixels: colours are not blended, small dots keep their hue)."""
        h, w = image.shape[:2]
        small = cv2.resize(image, (w // step, h // step), interpolation=cv2.INTER_NEAREST)
        key = small.shape[:2]
        if self._coarse_table is None or self._coarse_table.shape != key:
            self._coarse_table = compile_table(self.profile, self._gains, key)
        table = self._coarse_table
        bits = table.classify(small)
        b, cls = find_class_blobs([table.mask(bits, n) for n in ("blue", "yellow", "orange")],
                                  1.0)
        if len(b) == 0:
            return []
        u, v = b.u * step + (step - 1) / 2, b.v * step + (step - 1) / 2
        px = np.stack([u, v], 1)
        robot = np.full(len(b), patterns.PATTERN_RADIUS_M + self.cfg.window_margin_m)
        robot[cls == 2] = self.cfg.ball_window_m
        if self.camera is not None:
            scale = self._scale_at(px, self.heights.ball_height_m)
        else:  # a blob this big is a centre dot at most
            scale = np.sqrt(b.area_px * step * step / math.pi) / (
                patterns.CENTER_DOT_DIAMETER_M / 2) * 1.5
        reach = robot * scale + 2 * step + 2
        return list(zip(u.tolist(), v.tolist(), reach.tolist(), strict=True))

    def _windows(self, shape: tuple[int, int], reaches) -> list[_Window]:
        """Windows around (u, v, reach) clipped to the image, packed in rows of a near-square
        mosaic (the contour passes scan its whole area), each with the tables of its light."""
        h, w = shape
        table = self._table
        rects = []
        for u, v, reach in reaches:
            x0, x1 = max(0, int(u - reach)), min(w, int(u + reach) + 2)
            y0, y1 = max(0, int(v - reach)), min(h, int(v + reach) + 2)
            if x1 - x0 >= 3 and y1 - y0 >= 3:
                rects.append((x0, y0, x1, y1))
        if not rects:
            return []
        rects.sort(key=lambda r: r[3] - r[1], reverse=True)
        area = sum((r[2] - r[0] + 1) * (r[3] - r[1] + 1) for r in rects)
        width = max(int(1.2 * math.sqrt(area)), max(r[2] - r[0] for r in rects)) + 2
        windows, x, y, row_h = [], 1, 1, 0
        for x0, y0, x1, y1 in rects:
            if x + (x1 - x0) + 1 > width:
                x, y, row_h = 1, y + row_h + 1, 0
            ty, tx = table.tile_of((x0 + x1) / 2, (y0 + y1) / 2)
            key = tuple(np.round(np.log(self._gains[ty, tx]) / _GAIN_STEP).astype(int))
            windows.append(_Window(x0, y0, x1, y1, x, y, self._band_table(key)))
            x += x1 - x0 + 1
            row_h = max(row_h, y1 - y0)
        return windows

    def _band_table(self, key: tuple) -> np.ndarray:
        """The three channel tables for gains quantised to 5 % (cached until the next relight:
        the windows of a frame need a few)."""
        tables = self._band_tables.get(key)
        if tables is None:
            tables = box_tables(self.profile, np.exp(np.array(key) * _GAIN_STEP))[0]
            self._band_tables[key] = tables
        return tables

    def _window_blobs(self, image: np.ndarray, windows: list[_Window]):
        """Blobs inside the windows only: the windows copied into one mosaic, each classified
        with its tables, then one contour pass per class over the mosaic; blobs cut by a window
        side are dropped, blobs seen by two overlapping windows kept once."""
        table = self._table
        mh = max(win.my + win.y1 - win.y0 for win in windows) + 1
        mw = max(win.mx + win.x1 - win.x0 for win in windows) + 1
        mosaic = np.zeros((mh, mw, 3), np.uint8)
        for win in windows:
            mosaic[win.my:win.my + win.y1 - win.y0, win.mx:win.mx + win.x1 - win.x0] = \
                image[win.y0:win.y1, win.x0:win.x1]
        bits = table.classify_mosaic(mosaic, [(win.mx, win.my, win.x1 - win.x0, win.y1 - win.y0,
                                               win.tables) for win in windows])
        b, cls = find_class_blobs([table.mask(bits, n) for n in BLOB_CLASSES],
                                  self.cfg.min_blob_px)
        if len(b) == 0:
            return b, cls, np.zeros(0, bool)
        h, w = image.shape[:2]
        r = np.array([(win.mx, win.my, win.x1 - win.x0, win.y1 - win.y0, win.x0, win.y0)
                      for win in windows])
        wx0, wy0 = r[:, 0], r[:, 1]
        wx1, wy1 = wx0 + r[:, 2] - 1, wy0 + r[:, 3] - 1
        k = ((b.u[:, None] >= wx0) & (b.u[:, None] <= wx1) & (b.v[:, None] >= wy0)
             & (b.v[:, None] <= wy1)).argmax(axis=1)
        sides = np.stack([b.x0 <= wx0[k], b.y0 <= wy0[k], b.x1 >= wx1[k], b.y1 >= wy1[k]], 1)
        on_image = np.stack([r[k, 4] == 0, r[k, 5] == 0, r[k, 4] + r[k, 2] == w,
                             r[k, 5] + r[k, 3] == h], 1)
        keep = ~(sides & ~on_image).any(axis=1)
        edge = (sides & on_image).any(axis=1)
        b = b.shifted(r[k, 4] - wx0[k], r[k, 5] - wy0[k])
        # a blob inside two overlapping windows appears twice (lit by either window's tile)
        b, cls, edge = b.select(keep), cls[keep], edge[keep]
        same = (cls[:, None] == cls[None, :]) & (np.hypot(b.u[:, None] - b.u[None, :],
                                                          b.v[:, None] - b.v[None, :]) < 1.0)
        first = np.nonzero(~np.triu(same, 1).any(axis=0))[0]
        return b.select(first), cls[first], edge[first]

    # --- geometry helpers --------------------------------------------------------------------

    def _scale_at(self, px: np.ndarray, height_m: float) -> np.ndarray:
        """Local image scale (px per m, geometric mean of both axes) at pixels, from a coarse
        map of the camera at that height (built once)."""
        grid = self._scale_maps.get((height_m, self._shape))
        if grid is None:
            h, w = self._shape
            gu, gv = np.meshgrid(np.linspace(0, w - 1, 33), np.linspace(0, h - 1, 25))
            xy = self.camera.image_to_field(np.stack([gu.ravel(), gv.ravel()], 1), height_m)
            scale = px_per_m(self.camera, np.column_stack([xy, np.full(len(xy), height_m)]))
            grid = (np.nan_to_num(scale, nan=0.0).reshape(25, 33), (w - 1) / 32, (h - 1) / 24)
            self._scale_maps[(height_m, self._shape)] = grid
        table, su, sv = grid
        iu = np.clip(px[:, 0] / su + 0.5, 0, 32).astype(int)  # NaN pixels come in finite
        iv = np.clip(px[:, 1] / sv + 0.5, 0, 24).astype(int)
        return table[iv, iu]

    def _colour_at(self, image: np.ndarray, px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normalised BGR (N, 3), the 3 x 3 mean at pixels (N, 2), and which lie inside."""
        h, w = image.shape[:2]
        ok = np.isfinite(px).all(axis=1)
        px = np.where(np.isfinite(px), px, -10.0)
        ok &= (px[:, 0] >= 1) & (px[:, 0] <= w - 2) & (px[:, 1] >= 1) & (px[:, 1] <= h - 2)
        u = np.clip(np.round(px[:, 0]).astype(int), 1, w - 2)
        v = np.clip(np.round(px[:, 1]).astype(int), 1, h - 2)
        offs = np.array([-1, 0, 1])
        patch = image[v[:, None, None] + offs[None, :, None],
                      u[:, None, None] + offs[None, None, :]]
        mean = patch.reshape(len(px), -1, 3).astype(np.float32).mean(axis=1)
        table = self._table
        ty = np.clip(np.searchsorted(table.y_edges, v, "right") - 1, 0, self._gains.shape[0] - 1)
        tx = np.clip(np.searchsorted(table.x_edges, u, "right") - 1, 0, self._gains.shape[1] - 1)
        return mean * self._gains[ty, tx], ok

    def _sample_id_colour(self, image: np.ndarray, px: np.ndarray) -> np.ndarray:
        """Pink (0) / green (1) / unknown (-1) read at pixels (N, 2) where a dot was not found."""
        col, ok = self._colour_at(image, px)
        g, r = col[:, 1], col[:, 2]
        level = self.profile.normalise.field_level
        pink = ok & (r > 1.3 * g) & (r > 1.2 * level)
        green = ok & (g > 1.3 * r) & (g > 1.4 * level)
        return np.where(pink, 0, np.where(green, 1, -1))

    def _redness(self, image: np.ndarray, px: np.ndarray) -> np.ndarray:
        """(R - max(G, B)) / R at pixels: about 0.4-0.6 on a ball, little on smeared edges."""
        col, _ = self._colour_at(image, px)
        return (col[:, 2] - col[:, :2].max(axis=1)) / np.maximum(col[:, 2], 1.0)

    def _remembered_ids(self, colours: np.ndarray, team: np.ndarray, px: np.ndarray,
                        px_per_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ids of patterns with one slot unreadable (two ids fit), from the robot of that team
        tracked at that place with one of those ids; -1 where no track settles it."""
        out = np.full(len(colours), -1)
        for n in range(len(colours)):
            options = set()
            for fill in (0, 1):
                c = colours[n].copy()
                c[c < 0] = fill
                options.add(int(read_ids(c[None])[0]))
            reach = patterns.PATTERN_RADIUS_M * px_per_m[n]
            for key, tr in self._tracks.items():
                if (key[0] == "robot" and key[1] == TEAMS[int(team[n])] and key[2] in options
                        and math.hypot(tr.u - px[n, 0], tr.v - px[n, 1]) < reach):
                    out[n] = key[2]
                    break
        return out, out >= 0

    # --- interpretation ----------------------------------------------------------------------

    def _interpret(self, blobs: Blobs, cls: np.ndarray, edge: np.ndarray, image: np.ndarray):
        """Robots and balls from the blobs of one frame (or of its windows)."""
        h, w = image.shape[:2]
        centre_px = ((w - 1) / 2, (h - 1) / 2)
        planes = self._heights_list
        plane_xy = None
        if self.camera is not None and len(blobs):
            plane_xy = np.stack([self.camera.image_to_field(blobs.centres, z) for z in planes])
            plane_xy[~np.isfinite(plane_xy)] = 1e6  # rays that miss a plane: far off
        centres = blobs.centres
        robots, scales = self._robots(blobs, centres, cls, edge, image, plane_xy, centre_px)
        balls = self._balls(blobs, centres, cls, edge, robots, scales, plane_xy, centre_px,
                            image)
        found = {("robot", r.team, r.robot_id): (r.pixel_x, r.pixel_y, s)
                 for r, s in zip(robots, scales, strict=True)}
        if balls:
            found[("ball",)] = (balls[0][0].pixel_x, balls[0][0].pixel_y, balls[0][1])
        return robots, [b for b, _ in balls], found

    def _robots(self, blobs: Blobs, centres, cls, edge, image, plane_xy, centre_px):
        cfg = self.cfg
        round_ = blobs.elongation <= cfg.max_elongation
        ci = np.nonzero(((cls == _BLUE) | (cls == _YELLOW)) & round_ & ~edge)[0]
        di = np.nonzero(((cls == _PINK) | (cls == _GREEN)) & round_)[0]
        if len(ci) == 0 or len(di) < 3:
            return [], []
        team = cls[ci] - _BLUE  # 0 blue, 1 yellow
        hidx = self._team_plane[team]
        cpx = centres[ci]
        dpx = centres[di]
        r_centre = patterns.CENTER_DOT_DIAMETER_M / 2
        if plane_xy is not None:
            cxy = plane_xy[hidx, ci]
            scale = np.zeros(len(ci))
            for k in np.unique(hidx):
                sel = hidx == k
                scale[sel] = self._scale_at(cpx[sel], self._heights_list[k])
            ratio = blobs.area_px[ci] / np.maximum(math.pi * (r_centre * scale) ** 2, 1e-9)
            ok = (ratio >= cfg.centre_area_range[0]) & (ratio <= cfg.centre_area_range[1])
            ci, team, hidx, cpx, cxy, scale, ratio = (a[ok] for a in (ci, team, hidx, cpx, cxy,
                                                                      scale, ratio))
            if len(ci) == 0:
                return [], []
            rel = plane_xy[hidx[:, None], di[None, :]] - cxy[:, None, :]
        else:
            scale = np.sqrt(blobs.area_px[ci] / math.pi) / r_centre
            ratio = np.ones(len(ci))
            cxy = np.stack([(cpx[:, 0] - centre_px[0]), -(cpx[:, 1] - centre_px[1])], 1) \
                / scale[:, None]
            d = dpx[None, :, :] - cpx[:, None, :]
            rel = np.stack([d[..., 0], -d[..., 1]], axis=-1) / scale[:, None, None]
        exp_dot = math.pi * (patterns.ID_DOT_DIAMETER_M / 2) ** 2 * scale**2
        dratio = blobs.area_px[di][None, :] / np.maximum(exp_dot[:, None], 1e-9)
        ring = np.abs(np.hypot(rel[..., 0], rel[..., 1]) - patterns.ID_DOT_DISTANCE_M)
        ring = np.where((dratio >= cfg.dot_area_range[0]) & (dratio <= cfg.dot_area_range[1]),
                        ring, np.inf)
        # only centres with three dots on their ring can make a robot
        ring = np.where(ring <= cfg.ring_tol_m, ring, np.inf)
        enough = np.isfinite(ring).sum(axis=1) >= 3
        if not enough.any():
            return [], []
        if not enough.all():
            ci, team, hidx, cpx, cxy, scale, ratio, rel, ring = (
                a[enough] for a in (ci, team, hidx, cpx, cxy, scale, ratio, rel, ring))
        k = min(cfg.max_candidates, len(di))
        order = np.argsort(ring, axis=1)[:, :k]  # (C, k) indices into di
        rows = np.arange(len(ci))[:, None]
        sel_rel = rel[rows, order]
        dot_edge = edge[di][order]
        fit = fit_patterns(sel_rel, np.isfinite(ring[rows, order]), ~dot_edge, cfg.ring_tol_m,
                           cfg.slot_tol_m)
        good = (fit.n_filled >= 3) & (fit.rms_m <= cfg.max_rms_m)
        if not good.any():
            return [], []
        g = np.nonzero(good)[0]
        slots = fit.slot_dot[g]  # (G, 4) into order columns
        has = slots >= 0
        picked = order[g[:, None], np.maximum(slots, 0)]  # into di
        colours = np.where(has, cls[di][picked] - _PINK, -1)
        theta, offset = fit.theta_rad[g], fit.offset_m[g]
        origin = cxy[g] + offset
        if self.camera is None:
            # refine each robot's scale from its own dot ring
            used = has & ~dot_edge[g[:, None], np.maximum(slots, 0)]
            dist = np.hypot(sel_rel[g[:, None], np.maximum(slots, 0), 0],
                            sel_rel[g[:, None], np.maximum(slots, 0), 1])
            mean_ring = (dist * used).sum(1) / np.maximum(used.sum(1), 1)
            fit_scale = scale[g] * np.where(used.any(1), mean_ring / patterns.ID_DOT_DISTANCE_M,
                                            1.0)
        else:
            fit_scale = scale[g]
        miss = colours < 0
        if miss.any():
            mi, mj = np.nonzero(miss)
            slot_xy = slot_positions(theta[mi], origin[mi])[np.arange(len(mi)), mj]
            if self.camera is not None:
                hts = np.asarray(self._heights_list)[hidx[g][mi]]
                spx = self.camera.field_to_image(np.column_stack([slot_xy, hts]))
            else:
                d = slot_xy - cxy[g][mi]
                spx = cpx[g][mi] + scale[g][mi, None] * np.stack([d[:, 0], -d[:, 1]], 1)
            colours[mi, mj] = self._sample_id_colour(image, spx)
        ids = read_ids(colours)
        conf = np.where(fit.n_filled[g] == 4, 1.0, 0.7) * np.exp(
            -0.5 * (fit.rms_m[g] / 0.008) ** 2) * ballmod.size_confidence(
                ratio[g], np.ones(len(g))) ** 0.25
        unread = np.nonzero((ids < 0) & ((colours < 0).sum(axis=1) == 1))[0]
        if len(unread) and self._tracks:
            ids[unread], known = self._remembered_ids(colours[unread], team[g][unread],
                                                      cpx[g][unread], fit_scale[unread])
            conf[unread] *= np.where(known, 0.5, 1.0)
        if self.camera is None:
            s_all = float(np.median(fit_scale[ids >= 0])) if (ids >= 0).any() else 1.0
            origin_px = cpx[g] + scale[g][:, None] * np.stack([offset[:, 0], -offset[:, 1]], 1)
            xy = np.stack([(origin_px[:, 0] - centre_px[0]) / s_all,
                           -(origin_px[:, 1] - centre_px[1]) / s_all], 1)
            fit_scale = np.full(len(g), s_all)
        else:
            xy = origin
        # duplicates: best first; one robot per team and id, none overlapping another
        cand = np.nonzero(ids >= 0)[0]
        cand = cand[np.argsort(-conf[cand], kind="stable")]
        tg = team[g]
        pts = xy[cand]
        close = np.hypot(pts[:, None, 0] - pts[None, :, 0], pts[:, None, 1] - pts[None, :, 1]) \
            < cfg.duplicate_distance_m
        same = (tg[cand, None] == tg[None, cand]) & (ids[cand, None] == ids[None, cand])
        clash = (close | same).tolist()
        kept: list[int] = []
        blocked = [False] * len(cand)
        for a in range(len(cand)):
            if not blocked[a]:
                kept.append(a)
                blocked = [x or y for x, y in zip(blocked, clash[a], strict=True)]
        keep = cand[kept]
        if len(keep) == 0:
            return [], []
        hts = np.asarray(self._heights_list)[hidx[g][keep]]
        if self.camera is not None:
            pix = self.camera.field_to_image(np.column_stack([xy[keep], hts]))
        else:
            pix = origin_px[keep]
        rows_out = zip(tg[keep].tolist(), ids[keep].tolist(), xy[keep].tolist(),
                       wrap_angle(theta[keep]).reshape(-1).tolist(),
                       np.clip(conf[keep], 0.0, 1.0).tolist(), pix.tolist(), hts.tolist(),
                       strict=True)
        robots = [DetectedRobot(team=TEAMS[t], robot_id=i, x_m=p[0], y_m=p[1], theta_rad=th,
                                confidence=c, pixel_x=q[0], pixel_y=q[1], height_m=z)
                  for t, i, p, th, c, q, z in rows_out]
        return robots, fit_scale[keep].tolist()

    def _balls(self, blobs: Blobs, centres, cls, edge, robots, scales, plane_xy, centre_px,
               image):
        cfg = self.cfg
        oi = np.nonzero((cls == _ORANGE) & (blobs.elongation <= cfg.ball_max_elongation)
                        & ~edge)[0]
        if len(oi) == 0 or cfg.max_balls == 0:
            return []
        px = centres[oi]
        area = blobs.area_px[oi]
        if plane_xy is not None:
            xy = plane_xy[self._ball_plane, oi]
            scale = self._scale_at(px, self.heights.ball_height_m)
        else:
            # pixel mode: the scale of the robots found, else no size prior at all
            scale = np.full(len(oi), float(np.median(scales)) if scales else 0.0)
            s = np.where(scale > 0, scale, 1.0)
            xy = np.stack([(px[:, 0] - centre_px[0]) / s, -(px[:, 1] - centre_px[1]) / s], 1)
        expected = math.pi * (patterns.BALL_RADIUS_M * scale) ** 2
        ratio = area / np.maximum(expected, 1e-9)
        ok = (scale <= 0) | ((ratio >= cfg.ball_area_range[0]) & (ratio <= cfg.ball_area_range[1]))
        if plane_xy is not None and self.geometry is not None:
            ok &= ballmod.inside_field(np.where(ok[:, None], xy, 1e6),
                                       self.geometry.outer_extent_m(), cfg.ball_field_margin_m)
        # off every robot top: the ball pixel seen on each team's top plane
        for t, name in enumerate(TEAMS):
            mine = [r for r in robots if r.team == name]
            if mine and ok.any():
                on_top = plane_xy[self._team_plane[t], oi] if plane_xy is not None else xy
                ok &= ~ballmod.on_robot_top(on_top,
                                            np.array([[r.x_m, r.y_m] for r in mine]),
                                            np.array([r.theta_rad for r in mine]))
        # not on a team-colour dot that made no robot (its blended rim reads as orange): no
        # ball is seen that close to a robot's centre
        ti = np.nonzero(((cls == _BLUE) | (cls == _YELLOW)) & (blobs.area_px >= 3))[0]
        if len(ti) and ok.any():
            if plane_xy is not None:
                reach = np.broadcast_to((patterns.PATTERN_RADIUS_M * scale)[:, None],
                                        (len(oi), len(ti)))
            else:
                reach = np.sqrt(blobs.area_px[ti] / math.pi)[None, :] * (
                    patterns.PATTERN_RADIUS_M / (patterns.CENTER_DOT_DIAMETER_M / 2))
            d = np.hypot(px[:, None, 0] - blobs.u[ti][None], px[:, None, 1] - blobs.v[ti][None])
            # a speck of team colour inside a pale ball is no robot
            big = blobs.area_px[ti][None, :] >= 0.25 * area[:, None]
            ok &= ~((d < reach) & big).any(axis=1)
        # no size prior: larger and rounder blobs first, and lone ones (a coloured marking has
        # other colours around it, a ball on the carpet has not)
        conf = np.where(scale > 0, ballmod.size_confidence(area, expected),
                        0.5 * (1 - np.exp(-area / 20)) / blobs.elongation[oi])
        conf = conf * np.clip(self._redness(image, px) / 0.25, 0.0, 1.0)
        if not (scale > 0).all():
            others = np.nonzero((cls != _ORANGE) & (blobs.area_px >= 3))[0]
            r = np.sqrt(area / math.pi)
            d = np.hypot(px[:, None, 0] - blobs.u[others][None], px[:, None, 1]
                         - blobs.v[others][None])
            near = ((d > r[:, None]) & (d <= 4 * r[:, None])).sum(axis=1)
            conf = np.where(scale > 0, conf, conf * 0.5 ** near)
        idx = np.nonzero(ok)[0]
        if len(idx) > 1:
            idx = idx[np.argsort(-conf[idx], kind="stable")][:cfg.max_balls]
        return [(DetectedBall(x_m=float(xy[i, 0]), y_m=float(xy[i, 1]), z_m=0.0,
                              confidence=float(conf[i]), pixel_x=float(px[i, 0]),
                              pixel_y=float(px[i, 1])), float(scale[i])) for i in idx]

    # --- tracking ----------------------------------------------------------------------------

    def _update_tracks(self, found: dict, t_ns: int) -> None:
        timeout_ns = self.cfg.track_timeout_s * 1e9
        new: dict[tuple, _Track] = {}
        for key, (u, v, s) in found.items():
            old = self._tracks.get(key)
            vu = vv = 0.0
            if old is not None and 0 < t_ns - old.t_ns <= timeout_ns:
                dt = (t_ns - old.t_ns) / 1e9
                vu, vv = (u - old.u) / dt, (v - old.v) / dt
            new[key] = _Track(u, v, vu, vv, t_ns, s if s and s > 0 else 100.0)
        self._tracks = new
