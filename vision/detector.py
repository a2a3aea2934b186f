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
from typing import Annotated, NamedTuple

import cv2
import numpy as np
from msgspec import Meta

from core import patterns
from core.camera import CameraModel, parse_calibration
from core.config import Section
from core.errors import UserError
from core.geometry import FieldGeometry, wrap_angle
from core.msgs import DetectedBall, DetectedRobot, DetectionFrame
from vision import ball as ballmod
from vision.blobs import AREA, ELONGATION, EMPTY, X0, X1, Y0, Y1, Blobs, U, V, find_class_blobs
from vision.calibration import px_per_m
from vision.colour import (
    BLOB_CLASSES,
    ColourProfile,
    ColourTable,
    Scratch,
    compile_table,
    load_profile,
    measure_lighting,
)
from vision.patterns import fit_patterns, read_ids, slot_positions

TEAMS = ("blue", "yellow")
_ORANGE, _BLUE, _YELLOW, _PINK, _GREEN = (BLOB_CLASSES.index(c) for c in (
    "orange", "blue", "yellow", "pink", "green"))
#: per blob class: 0 ball, 1 team colour (pattern centre), 2 id dot
_KIND = np.zeros(len(BLOB_CLASSES), int)
_KIND[[_BLUE, _YELLOW]] = 1
_KIND[[_PINK, _GREEN]] = 2
_R_CENTRE = patterns.CENTER_DOT_DIAMETER_M / 2
_CENTRE_AREA = math.pi * _R_CENTRE**2  # m^2: times (px per m)^2 gives the pixel area
_DOT_AREA = math.pi * (patterns.ID_DOT_DIAMETER_M / 2) ** 2
_FLIP_V = np.array([1.0, -1.0])  # pixel mode: v grows along -y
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

    def __post_init__(self) -> None:
        for name in ("centre_area_range", "dot_area_range", "ball_area_range"):
            lo, hi = getattr(self, name)
            if lo >= hi:
                raise ValueError(f"detector.{name}: {lo} is not below {hi}")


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
        self._table: ColourTable | None = None
        self._coarse_table: ColourTable | None = None
        self._gains: np.ndarray | None = None
        self._scratch = Scratch()
        self._frames_since_light = 0
        self._frames_since_full = 0
        self._tracks = _Tracks.empty()
        self._scale_grid: tuple | None = None
        robot_h = self.heights.robot_height_m
        self._planes = sorted({float(robot_h[t]) for t in TEAMS}
                              | {float(self.heights.ball_height_m)})
        team_plane = [self._planes.index(float(robot_h[t])) for t in TEAMS]
        self._team_plane = np.array(team_plane)
        self._ball_plane = self._planes.index(float(self.heights.ball_height_m))
        # the plane each blob class is measured on: the ball's for orange, the team's for the
        # team colours (id dots are measured on their centre's plane, pair by pair)
        self._class_plane = np.array([self._ball_plane, *team_plane, self._ball_plane,
                                      self._ball_plane])
        self.full_scans = 0
        self.window_scans = 0

    def reset(self) -> None:
        """Forget the lighting and the tracked objects (next frame is a full scan)."""
        self._table = None
        self._tracks = _Tracks.empty()

    # --- the frame ---------------------------------------------------------------------------

    def _check(self, image: np.ndarray) -> None:
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 \
                or image.shape[2] != 3:
            shape = getattr(image, "shape", None)
            raise FrameError(f"camera {self.camera_id}: expected an 8-bit BGR frame (H, W, 3), "
                             f"got {getattr(image, 'dtype', type(image).__name__)} {shape}")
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
            self._frames_since_light = 0
        self._frames_since_light += 1

    def detect(self, image_bgr: np.ndarray, t_capture_ns: int, frame_number: int = 0,
               t_sent_ns: int | None = None) -> DetectionFrame:
        """The robots and balls in ``image_bgr`` (taken at ``t_capture_ns``).

        ``t_sent_ns`` defaults to ``t_capture_ns``; a node stamps its publication time there.
        """
        self._check(image_bgr)
        self._lighting(image_bgr)
        found = None
        tracks = self._tracks
        if (self.cfg.windows and len(tracks)
                and self._frames_since_full + 1 < self.cfg.full_scan_every):
            windows = self._windows(image_bgr.shape[:2], *self._track_reaches(t_capture_ns))
            if len(windows):
                found = self._interpret(self._window_blobs(image_bgr, windows), image_bgr)
                if not set(tracks.keys) <= set(found.keys):
                    found = None  # something tracked was lost: scan the whole frame now
        if found is None:
            step = self.cfg.scan_step_px
            if step == 1:
                found = self._interpret(self._full_blobs(image_bgr), image_bgr)
            else:
                windows = self._windows(image_bgr.shape[:2],
                                        *self._coarse_reaches(image_bgr, step))
                found = self._interpret(self._window_blobs(image_bgr, windows)
                                        if len(windows) else _NO_BLOBS, image_bgr)
            self._frames_since_full = 0
            self.full_scans += 1
        else:
            self._frames_since_full += 1
            self.window_scans += 1
        self._tracks = tracks.updated(found, t_capture_ns, self.cfg.track_timeout_s)
        return DetectionFrame(camera_id=self.camera_id, frame_number=int(frame_number),
                              t_capture_ns=int(t_capture_ns),
                              t_sent_ns=int(t_capture_ns if t_sent_ns is None else t_sent_ns),
                              robots=found.robots, balls=found.balls)

    # --- blobs -------------------------------------------------------------------------------

    def _full_blobs(self, image: np.ndarray) -> tuple[Blobs, np.ndarray, np.ndarray]:
        """Blobs of every blob class in the whole frame: (blobs, class, cut by the border)."""
        table, scratch = self._table, self._scratch
        bits = table.classify(image, scratch)
        b, cls = find_class_blobs(table.masks(bits, scratch), self.cfg.min_blob_px)
        h, w = image.shape[:2]
        d = b.data
        edge = (d[:, X0] <= 0) | (d[:, Y0] <= 0) | (d[:, X1] >= w - 1) | (d[:, Y1] >= h - 1)
        return b, cls, edge

    def _track_reaches(self, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """Predicted pixels (n, 2) of the tracked objects and the reach (px) around each."""
        tr = self._tracks
        dt = (t_ns - tr.t_ns) / 1e9
        reach = tr.state[:, _SCALE] * np.where(tr.is_robot,
                                               patterns.PATTERN_RADIUS_M
                                               + self.cfg.window_margin_m,
                                               self.cfg.ball_window_m)
        speed = np.hypot(tr.state[:, _VU], tr.state[:, _VV])
        return (tr.state[:, _U:_V + 1] + tr.state[:, _VU:_VV + 1] * dt,
                reach + 0.5 * speed * abs(dt) + 3)

    def _coarse_reaches(self, image: np.ndarray, step: int) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (n, 2) of every team-colour and orange blob of the frame subsampled by
        ``step`` (nearest pixels: colours are not blended, small dots keep their hue) and the
        reach (px) around each."""
        h, w = image.shape[:2]
        small = cv2.resize(image, (w // step, h // step), interpolation=cv2.INTER_NEAREST)
        key = small.shape[:2]
        if self._coarse_table is None or self._coarse_table.shape != key:
            self._coarse_table = compile_table(self.profile, self._gains, key)
        table = self._coarse_table
        bits = table.classify(small)
        b, cls = find_class_blobs([table.mask(bits, n) for n in ("blue", "yellow", "orange")],
                                  1.0)
        px = b.centres * step + (step - 1) / 2
        robot = np.where(cls == 2, self.cfg.ball_window_m,
                         patterns.PATTERN_RADIUS_M + self.cfg.window_margin_m)
        if self.camera is not None:
            scale = self._scales(px, self._ball_plane)
        else:  # a blob this big is a centre dot at most
            scale = np.sqrt(b.area_px * step * step / math.pi) / _R_CENTRE * 1.5
        return px, robot * scale + 2 * step + 2

    def _windows(self, shape: tuple[int, int], px: np.ndarray, reach: np.ndarray) -> np.ndarray:
        """Windows (n, 4: x0, y0, x1, y1, ends excluded) around pixels ``px`` (n, 2) by
        ``reach`` (n,), clipped to the image; those under 3 px a side are dropped."""
        h, w = shape
        ok = np.isfinite(px).all(axis=1)
        px, reach = px[ok], reach[ok]
        lo = np.maximum((px - reach[:, None]).astype(int), 0)
        hi = np.minimum((px + reach[:, None]).astype(int) + 2, (w, h))
        win = np.concatenate([lo, hi], axis=1)
        return win[((hi - lo) >= 3).all(axis=1)]

    def _window_blobs(self, image: np.ndarray, windows: np.ndarray):
        """Blobs inside the windows only: the windows stacked in one mosaic (one column, a zero
        row between two), lit and classified like the full frame, one contour pass per class;
        blobs cut by a window side are dropped, blobs seen by two overlapping windows kept
        once."""
        table, scratch = self._table, self._scratch
        size = windows[:, 2:] - windows[:, :2]  # (w, h)
        rows = np.zeros(len(windows), int)
        np.cumsum(size[:-1, 1] + 1, out=rows[1:])
        bits = table.classify_windows(image, windows, rows, scratch)
        b, cls = find_class_blobs(table.masks(bits, scratch), self.cfg.min_blob_px)
        if len(b) == 0:
            return b, cls, np.zeros(0, bool)
        d = b.data
        k = np.searchsorted(rows, d[:, V], "right") - 1
        top = rows[k]
        right, bottom = size[k, 0] - 1, top + size[k, 1] - 1
        sides = np.stack([d[:, X0] <= 0, d[:, Y0] <= top, d[:, X1] >= right,
                          d[:, Y1] >= bottom], 1)
        h, w = image.shape[:2]
        win = windows[k]
        on_image = np.stack([win[:, 0] == 0, win[:, 1] == 0, win[:, 2] == w, win[:, 3] == h], 1)
        keep = ~(sides & ~on_image).any(axis=1)
        edge = (sides & on_image).any(axis=1)[keep]
        b = b.select(keep).shifted(win[keep, 0], win[keep, 1] - top[keep])
        cls = cls[keep]
        # a blob inside two overlapping windows appears twice
        d = b.data
        same = (cls[:, None] == cls[None, :]) & (
            (d[:, None, U] - d[None, :, U]) ** 2 + (d[:, None, V] - d[None, :, V]) ** 2 < 1.0)
        first = ~np.triu(same, 1).any(axis=0)
        if first.all():
            return b, cls, edge
        return b.select(first), cls[first], edge[first]

    # --- geometry helpers --------------------------------------------------------------------

    def _scales(self, px: np.ndarray, planes) -> np.ndarray:
        """Local image scale (px per m, geometric mean of both axes) at pixels ``px`` (..., 2)
        on the plane(s) of index ``planes`` (broadcast), from a coarse map of the camera over
        the image at each plane's height (built once per image size)."""
        h, w = self._table.shape
        if self._scale_grid is None or self._scale_grid[0] != (h, w):
            gu, gv = np.meshgrid(np.linspace(0, w - 1, 33), np.linspace(0, h - 1, 25))
            grid = np.stack([gu.ravel(), gv.ravel()], 1)
            maps = []
            for z in self._planes:
                xy = self.camera.image_to_field(grid, z)
                scale = px_per_m(self.camera, np.column_stack([xy, np.full(len(xy), z)]))
                maps.append(np.nan_to_num(scale, nan=0.0).reshape(25, 33))
            self._scale_grid = ((h, w), np.stack(maps), np.array([32 / (w - 1), 24 / (h - 1)]))
        _, maps, per_px = self._scale_grid
        # NaN pixels come in finite
        i = np.clip(px * per_px + 0.5, 0, (32, 24)).astype(int)
        return maps[planes, i[..., 1], i[..., 0]]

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
                        px_per_m: np.ndarray) -> np.ndarray:
        """Ids of patterns with one slot unreadable (two ids fit), from the robot of that team
        tracked at that place with one of those ids; -1 where no track settles it."""
        out = np.full(len(colours), -1)
        tr = self._tracks
        for n in range(len(colours)):
            options = set()
            for fill in (0, 1):
                c = colours[n].copy()
                c[c < 0] = fill
                options.add(int(read_ids(c[None])[0]))
            reach = patterns.PATTERN_RADIUS_M * px_per_m[n]
            for key, (u, v) in zip(tr.keys, tr.state[:, _U:_V + 1].tolist(), strict=True):
                if (key[0] == "robot" and key[1] == TEAMS[int(team[n])] and key[2] in options
                        and math.hypot(u - px[n, 0], v - px[n, 1]) < reach):
                    out[n] = key[2]
                    break
        return out

    # --- interpretation ----------------------------------------------------------------------

    def _interpret(self, blobs_cls_edge, image: np.ndarray) -> _Found:
        """Robots and balls from the blobs of one frame (or of its windows)."""
        blobs, cls, edge = blobs_cls_edge
        h, w = image.shape[:2]
        d = blobs.data
        plane_xy = scale = None
        if self.camera is not None and len(d):
            # every blob on every plane: one projection, one scale lookup
            n_planes, n = len(self._planes), len(d)
            pts = np.broadcast_to(d[:, U:V + 1], (n_planes, n, 2)).reshape(-1, 2)
            plane_xy = self.camera.image_to_field(pts, np.repeat(self._planes, n))
            plane_xy[~np.isfinite(plane_xy)] = 1e6  # rays that miss a plane: far off
            plane_xy = plane_xy.reshape(n_planes, n, 2)
            scale = self._scales(d[:, U:V + 1], self._class_plane[cls])
        robots = self._robots(d, cls, edge, image, plane_xy, scale, ((w - 1) / 2, (h - 1) / 2))
        return self._balls(d, cls, edge, robots, plane_xy, scale, ((w - 1) / 2, (h - 1) / 2),
                           image)

    def _robots(self, d, cls, edge, image, plane_xy, scale, centre_px) -> _Robots:
        cfg = self.cfg
        round_ = d[:, ELONGATION] <= cfg.max_elongation
        kind = _KIND[cls]
        centre_ok = (kind == 1) & round_ & ~edge
        if plane_xy is not None:
            ratio_all = d[:, AREA] / np.maximum(_CENTRE_AREA * scale**2, 1e-9)
            centre_ok &= (ratio_all >= cfg.centre_area_range[0]) & (
                ratio_all <= cfg.centre_area_range[1])
        ci = np.flatnonzero(centre_ok)
        di = np.flatnonzero((kind == 2) & round_)
        if len(ci) == 0 or len(di) < 3:
            return _NO_ROBOTS
        team = cls[ci] - _BLUE  # 0 blue, 1 yellow
        hidx = self._team_plane[team]
        cpx = d[ci, U:V + 1]
        if plane_xy is not None:
            s = scale[ci]
            ratio = ratio_all[ci]
            cxy = plane_xy[hidx, ci]
            rel = plane_xy[hidx[:, None], di[None, :]] - cxy[:, None, :]
        else:
            s = np.sqrt(d[ci, AREA] / math.pi) / _R_CENTRE
            ratio = np.ones(len(ci))
            cxy = (cpx - centre_px) * _FLIP_V / s[:, None]
            rel = (d[None, di, U:V + 1] - cpx[:, None, :]) * _FLIP_V / s[:, None, None]
        dratio = d[di, AREA] / np.maximum(_DOT_AREA * s**2, 1e-9)[:, None]
        ring = np.abs(np.sqrt(rel[..., 0] ** 2 + rel[..., 1] ** 2) - patterns.ID_DOT_DISTANCE_M)
        valid = (ring <= cfg.ring_tol_m) & (dratio >= cfg.dot_area_range[0]) & (
            dratio <= cfg.dot_area_range[1])
        # only centres with three dots on their ring can make a robot
        enough = valid.sum(axis=1) >= 3
        if not enough.any():
            return _NO_ROBOTS
        if not enough.all():
            ci, team, hidx, cpx, cxy, s, ratio, rel, ring, valid = (
                a[enough] for a in (ci, team, hidx, cpx, cxy, s, ratio, rel, ring, valid))
        k = min(cfg.max_candidates, len(di))
        order = np.argsort(np.where(valid, ring, np.inf), axis=1)[:, :k]  # into di
        rows = np.arange(len(ci))[:, None]
        sel_rel = rel[rows, order]
        dot_edge = edge[di[order]]
        fit = fit_patterns(sel_rel, valid[rows, order], ~dot_edge, cfg.ring_tol_m,
                           cfg.slot_tol_m)
        g = np.flatnonzero((fit.n_filled >= 3) & (fit.rms_m <= cfg.max_rms_m))
        if len(g) == 0:
            return _NO_ROBOTS
        slots = fit.slot_dot[g]  # (G, 4) into order columns
        has = slots >= 0
        slot_col = np.maximum(slots, 0)
        picked = order[g[:, None], slot_col]  # into di
        colours = np.where(has, cls[di[picked]] - _PINK, -1)
        theta, offset = fit.theta_rad[g], fit.offset_m[g]
        team, hidx, cpx, s, cxy = team[g], hidx[g], cpx[g], s[g], cxy[g]
        origin = cxy + offset
        if plane_xy is None:
            # refine each robot's scale from its own dot ring
            used = has & ~dot_edge[g[:, None], slot_col]
            ring_rel = sel_rel[g[:, None], slot_col]
            dist = np.sqrt(ring_rel[..., 0] ** 2 + ring_rel[..., 1] ** 2)
            mean_ring = (dist * used).sum(1) / np.maximum(used.sum(1), 1)
            fit_scale = s * np.where(used.any(1), mean_ring / patterns.ID_DOT_DISTANCE_M, 1.0)
        else:
            fit_scale = s
        miss = colours < 0
        if miss.any():
            mi, mj = np.nonzero(miss)
            slot_xy = slot_positions(theta[mi], origin[mi])[np.arange(len(mi)), mj]
            if plane_xy is not None:
                spx = self.camera.field_to_image(
                    np.column_stack([slot_xy, np.asarray(self._planes)[hidx[mi]]]))
            else:
                spx = cpx[mi] + s[mi, None] * (slot_xy - cxy[mi]) * _FLIP_V
            colours[mi, mj] = self._sample_id_colour(image, spx)
        ids = read_ids(colours)
        n_filled, rms = fit.n_filled[g], fit.rms_m[g]
        conf = np.where(n_filled == 4, 1.0, 0.7) * np.exp(-0.5 * (rms / 0.008) ** 2) \
            * ballmod.size_confidence(ratio[g], 1.0) ** 0.25
        if len(self._tracks):
            unread = np.flatnonzero((ids < 0) & ((colours < 0).sum(axis=1) == 1))
            if len(unread):
                ids[unread] = self._remembered_ids(colours[unread], team[unread], cpx[unread],
                                                   fit_scale[unread])
                conf[unread] *= np.where(ids[unread] >= 0, 0.5, 1.0)
        if plane_xy is None:
            s_all = float(np.median(fit_scale[ids >= 0])) if (ids >= 0).any() else 1.0
            origin_px = cpx + s[:, None] * offset * _FLIP_V
            xy = (origin_px - centre_px) * _FLIP_V / s_all
            fit_scale = np.full(len(g), s_all)
        else:
            xy = origin
        keep = _strongest_apart(xy, np.where(ids >= 0, team * 16 + ids, -1), conf,
                                cfg.duplicate_distance_m)
        if len(keep) == 0:
            return _NO_ROBOTS
        z = np.asarray(self._planes)[hidx[keep]]
        if plane_xy is not None:
            pix = self.camera.field_to_image(np.column_stack([xy[keep], z]))
        else:
            pix = origin_px[keep]
        return _Robots(team[keep], ids[keep], xy[keep], wrap_angle(theta[keep]).reshape(-1),
                       np.clip(conf[keep], 0.0, 1.0), pix, z, fit_scale[keep])

    def _balls(self, d, cls, edge, robots: _Robots, plane_xy, scale, centre_px,
               image) -> _Found:
        cfg = self.cfg
        oi = np.flatnonzero((cls == _ORANGE) & (d[:, ELONGATION] <= cfg.ball_max_elongation)
                            & ~edge)
        if len(oi) == 0 or cfg.max_balls == 0:
            return _Found.of(robots, None, None, None)
        px = d[oi, U:V + 1]
        area = d[oi, AREA]
        if plane_xy is not None:
            xy = plane_xy[self._ball_plane, oi]
            s = scale[oi]
        else:
            # pixel mode: the scale of the robots found, else no size prior at all
            s = np.full(len(oi), float(np.median(robots.scale)) if len(robots.scale) else 0.0)
            xy = (px - centre_px) * _FLIP_V / np.where(s > 0, s, 1.0)[:, None]
        expected = math.pi * (patterns.BALL_RADIUS_M * s) ** 2
        ratio = area / np.maximum(expected, 1e-9)
        ok = (s <= 0) | ((ratio >= cfg.ball_area_range[0]) & (ratio <= cfg.ball_area_range[1]))
        if plane_xy is not None and self.geometry is not None:
            ok &= ballmod.inside_field(xy, self.geometry.outer_extent_m(), cfg.ball_field_margin_m)
        if len(robots.team) and ok.any():
            # off every robot top: the ball pixel seen on each robot's top plane
            on_top = (plane_xy[self._team_plane[robots.team][:, None], oi[None, :]]
                      if plane_xy is not None else xy[None])
            ok &= ~ballmod.on_robot_top(on_top, robots.xy, robots.theta)
        # not on a team-colour dot that made no robot (its blended rim reads as orange): no
        # ball is seen that close to a robot's centre
        ti = np.flatnonzero((_KIND[cls] == 1) & (d[:, AREA] >= 3))
        if len(ti) and ok.any():
            if plane_xy is not None:
                reach = (patterns.PATTERN_RADIUS_M * s)[:, None]
            else:
                reach = np.sqrt(d[ti, AREA] / math.pi)[None, :] * (
                    patterns.PATTERN_RADIUS_M / _R_CENTRE)
            dd = px[:, None, :] - d[None, ti, U:V + 1]
            near = dd[..., 0] ** 2 + dd[..., 1] ** 2 < reach**2
            # a speck of team colour inside a pale ball is no robot
            big = d[ti, AREA][None, :] >= 0.25 * area[:, None]
            ok &= ~(near & big).any(axis=1)
        idx = np.flatnonzero(ok)
        if len(idx) == 0:
            return _Found.of(robots, None, None, None)
        px, area, s, xy, expected = px[idx], area[idx], s[idx], xy[idx], expected[idx]
        elong = d[oi[idx], ELONGATION]
        # no size prior: larger and rounder blobs first, and lone ones (a coloured marking has
        # other colours around it, a ball on the carpet has not)
        conf = np.where(s > 0, ballmod.size_confidence(area, expected),
                        0.5 * (1 - np.exp(-area / 20)) / elong)
        conf = conf * np.clip(self._redness(image, px) / 0.25, 0.0, 1.0)
        if not (s > 0).all():
            others = np.flatnonzero((cls != _ORANGE) & (d[:, AREA] >= 3))
            r = np.sqrt(area / math.pi)
            dist = np.hypot(px[:, None, 0] - d[None, others, U],
                            px[:, None, 1] - d[None, others, V])
            near = ((dist > r[:, None]) & (dist <= 4 * r[:, None])).sum(axis=1)
            conf = np.where(s > 0, conf, conf * 0.5 ** near)
        best = np.argsort(-conf, kind="stable")[:cfg.max_balls]
        return _Found.of(robots, xy[best], conf[best], px[best], s[best])


# --- what one frame found -------------------------------------------------------------------


class _Robots(NamedTuple):
    """The robots of one frame, as arrays: team index, id, field (x, y), heading, confidence,
    pattern-origin pixel (u, v), height and image scale (px per m)."""

    team: np.ndarray
    ids: np.ndarray
    xy: np.ndarray
    theta: np.ndarray
    conf: np.ndarray
    pixel: np.ndarray
    z: np.ndarray
    scale: np.ndarray


_NO_ROBOTS = _Robots(*(np.zeros(0, int) for _ in range(2)), np.zeros((0, 2)), np.zeros(0),
                     np.zeros(0), np.zeros((0, 2)), np.zeros(0), np.zeros(0))
_NO_BLOBS = (EMPTY, np.zeros(0, np.int64), np.zeros(0, bool))


@dataclass(frozen=True)
class _Found:
    """One frame's messages and, per found object (``("robot", team, id)`` or ``("ball",)``,
    the best ball only), its pixel (u, v) and image scale for the tracks."""

    robots: tuple[DetectedRobot, ...]
    balls: tuple[DetectedBall, ...]
    keys: list[tuple]
    state: np.ndarray  # (n, 3): u, v, px per m

    @staticmethod
    def of(robots: _Robots, ball_xy, ball_conf, ball_px, ball_scale=None) -> _Found:
        """Messages built in one pass over plain lists (values checked finite at once)."""
        rows = np.column_stack([robots.xy, robots.theta, robots.conf, robots.pixel, robots.z])
        teams = [TEAMS[t] for t in robots.team.tolist()]
        ids = robots.ids.tolist()
        msgs = tuple(DetectedRobot(team=t, robot_id=i, x_m=x, y_m=y, theta_rad=th, confidence=c,
                                   pixel_x=u, pixel_y=v, height_m=z)
                     for t, i, (x, y, th, c, u, v, z) in zip(teams, ids, rows.tolist(),
                                                             strict=True))
        keys = [("robot", t, i) for t, i in zip(teams, ids, strict=True)]
        state = [np.column_stack([robots.pixel, robots.scale])]
        balls: tuple[DetectedBall, ...] = ()
        if ball_xy is not None:
            balls = tuple(DetectedBall(x_m=x, y_m=y, z_m=0.0, confidence=c, pixel_x=u,
                                       pixel_y=v)
                          for (x, y), c, (u, v) in zip(ball_xy.tolist(), ball_conf.tolist(),
                                                       ball_px.tolist(), strict=True))
            keys.append(("ball",))
            state.append(np.array([[*ball_px[0], ball_scale[0]]]))
        return _Found(msgs, balls, keys, np.concatenate(state))


def _strongest_apart(xy: np.ndarray, identity: np.ndarray, conf: np.ndarray,
                     distance_m: float) -> np.ndarray:
    """Indices of the candidates kept, best first: a candidate with a valid identity (>= 0) is
    dropped when a better one kept has the same identity or lies within ``distance_m``."""
    cand = np.flatnonzero(identity >= 0)
    cand = cand[np.argsort(-conf[cand], kind="stable")]
    p = xy[cand]
    dx, dy = p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1]
    clash = (dx * dx + dy * dy < distance_m**2) | (identity[cand, None] == identity[None, cand])
    np.fill_diagonal(clash, False)
    if not clash.any():
        return cand
    blocked = np.zeros(len(cand), bool)
    kept = []
    for a in range(len(cand)):  # greedy, best first; only where some pair clashes
        if not blocked[a]:
            kept.append(a)
            blocked |= clash[a]
    return cand[kept]


# --- tracks ---------------------------------------------------------------------------------

_U, _V, _VU, _VV, _SCALE = range(5)


@dataclass(frozen=True)
class _Tracks:
    """Objects found in the last frame (at ``t_ns``): key, and per key u, v (px), pixel
    velocity (px/s) and image scale (px per m) as rows of ``state`` (n, 5)."""

    keys: list[tuple]
    state: np.ndarray
    t_ns: int
    is_robot: np.ndarray

    def __len__(self) -> int:
        return len(self.keys)

    @staticmethod
    def empty() -> _Tracks:
        return _Tracks([], np.zeros((0, 5)), 0, np.zeros(0, bool))

    def updated(self, found: _Found, t_ns: int, timeout_s: float) -> _Tracks:
        """The tracks of ``found``; a key also found in this frame within ``timeout_s`` gets
        the pixel velocity between the two."""
        n = len(found.keys)
        state = np.zeros((n, 5))
        state[:, [_U, _V, _SCALE]] = found.state
        bad = ~(state[:, _SCALE] > 0)
        state[bad, _SCALE] = 100.0
        dt_s = (t_ns - self.t_ns) / 1e9
        if len(self.keys) and 0 < dt_s <= timeout_s:
            index = {k: i for i, k in enumerate(self.keys)}
            old = np.array([index.get(k, -1) for k in found.keys], int)
            seen = old >= 0
            state[seen, _VU:_VV + 1] = (state[seen, _U:_V + 1]
                                        - self.state[old[seen], _U:_V + 1]) / dt_s
        return _Tracks(found.keys, state, t_ns,
                       np.array([k[0] == "robot" for k in found.keys], bool))
