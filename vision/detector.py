"""One camera frame in, one ``DetectionFrame`` out: robots (team, id, pose) and ball candidates.

Pipeline (``Detector.detect``):

1. Lighting: on the first full scan at least ``relight_every`` frames after the last measurement
   (and on the first frame) the frame's lighting is measured (per tile, from the field and the
   lines, ``vision.colour``) and folded into the colour lookup tables. Measuring reads the whole
   frame, so it waits for a frame that reads the whole frame anyway: a tracking-window frame never
   pays it.
2. Colour: per-channel ``cv2.LUT`` bitmasks and ``bitwise_and`` give every pixel's classes.
3. Blobs: ``findContours`` per blob class, centroids and shape from the contours
   (``vision.blobs``); elongated blobs (lines, streaks of glare) are dropped.
4. Patterns: each team-colour blob is a centre candidate; id dots around it are fitted to the
   standard pattern (``vision.patterns``) on the plane of that team's robot tops. Id, heading,
   position, a confidence; duplicates suppressed (one robot per team and id, none overlapping).
5. Ball: orange blobs of a ball's size, off every robot top, on the carpet
   (``vision.kernels.ball_candidates``), best by size and redness.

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
from core.camera import CameraModel, SslCamera, parse_calibration
from core.config import KeyedError, Section
from core.errors import UserError
from core.geometry import FieldGeometry
from core.msgs import DetectedBall, DetectedRobot, DetectionFrame
from vision.blobs import (
    AREA,
    EMPTY,
    Blobs,
    U,
    V,
    find_bits_blobs,
    find_class_blobs,
    work_bytes,
)
from vision.colour import (
    BLOB_CLASSES,
    SHARED,
    ColourProfile,
    ColourTable,
    Scratch,
    compile_table,
    load_profile,
    measure_lighting,
)
from vision.jit import kernels
from vision.patterns import ANCHORS, ID_OF_CODE, INV_SLOT_UNIT, MODEL_M, read_ids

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
_BALL_AREA = math.pi * patterns.BALL_RADIUS_M**2
_MODEL_Z = MODEL_M[:, 0] + 1j * MODEL_M[:, 1]  # the id-dot slots, complex x + iy
_CLASS_INDEX = np.arange(len(BLOB_CLASSES) + 1)
_NEIGHBOURS = np.array([-1, 0, 1])
_GRID_LAST = np.array([32, 24])  # the last node of the 33 x 25 grids of ``Detector._local_maps``
_GRID_STRIDE = np.array([1, 33])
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
    window_margin_m: Annotated[float, Meta(ge=0)] = 0.015
    ball_window_m: Annotated[float, Meta(gt=0)] = 0.1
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
        self._extent_m = np.array(geometry.outer_extent_m() if geometry is not None else (),
                                  float)
        self.camera_id = camera.camera_id if camera is not None else 0
        self._table: ColourTable | None = None
        self._coarse_table: ColourTable | None = None
        self._gains: np.ndarray | None = None
        self._scratch = Scratch()
        self._frames_since_light = 0
        self._frames_since_full = 0
        self._tracks = _Tracks.empty()
        self._maps: tuple | None = None
        self._mixed_outlines_wait = 0  # windowed frames left before mosaic_blobs is tried again
        robot_h = self.heights.robot_height_m
        self._planes = sorted({float(robot_h[t]) for t in TEAMS}
                              | {float(self.heights.ball_height_m)})
        self._planes_arr = np.array(self._planes)
        if camera is not None:  # a ray's point on plane k: origin + (its point on plane 0 -
            # origin) * ratio[k], with the camera centre's (x, y) as origin
            centre = camera.position_m
            self._ray_origin = complex(centre[0], centre[1])
            self._plane_ratio = (self._planes_arr - centre[2]) / (self._planes[0] - centre[2])
        self._ssl_params = None  # what ``vision.kernels.ssl_image_to_field`` needs, once
        if isinstance(camera, SslCamera):
            self._ssl_params = (camera.focal_length, *camera.principal_point.tolist(),
                                camera.distortion, camera.rotation, camera.position_m)
        team_plane = [self._planes.index(float(robot_h[t])) for t in TEAMS]
        self._team_plane = np.array(team_plane)
        self._ball_plane = self._planes.index(float(self.heights.ball_height_m))
        # the plane each blob class is measured on: the ball's for orange, the team's for the
        # team colours (id dots are measured on their centre's plane, pair by pair)
        self._class_plane = np.array([self._ball_plane, *team_plane, self._ball_plane,
                                      self._ball_plane])
        self.full_scans = 0
        self.window_scans = 0
        self.relights = 0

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

    def _lighting(self, image: np.ndarray, full_scan: bool) -> None:
        shape = image.shape[:2]
        if (self._table is None or self._table.shape != shape
                or (full_scan and self._frames_since_light >= self.cfg.relight_every)):
            self._gains = measure_lighting(image, self.profile.normalise)
            self._table = compile_table(self.profile, self._gains, shape)
            self._coarse_table = None
            self._frames_since_light = 0
            self.relights += 1
        self._frames_since_light += 1

    def detect(self, image_bgr: np.ndarray, t_capture_ns: int, frame_number: int = 0,
               t_sent_ns: int | None = None) -> DetectionFrame:
        """The robots and balls in ``image_bgr`` (taken at ``t_capture_ns``).

        ``t_sent_ns`` defaults to ``t_capture_ns``; a node stamps its publication time there.
        """
        self._check(image_bgr)
        found = None
        tracks = self._tracks
        windowed = bool(self.cfg.windows and len(tracks)
                        and self._frames_since_full + 1 < self.cfg.full_scan_every)
        self._lighting(image_bgr, full_scan=not windowed)
        if windowed:
            windows, ball = self._windows(image_bgr.shape[:2], *self._track_reaches(t_capture_ns),
                                          ~tracks.is_robot)
            if len(windows):
                found = self._interpret(self._window_blobs(image_bgr, windows, ball), image_bgr)
                if not set(tracks.codes.tolist()) <= set(found.codes.tolist()):
                    found = None  # something tracked was lost: scan the whole frame now
        if found is None:
            step = self.cfg.scan_step_px
            if step == 1:
                found = self._interpret(self._full_blobs(image_bgr), image_bgr)
            else:
                windows, ball = self._windows(image_bgr.shape[:2],
                                              *self._coarse_reaches(image_bgr, step))
                found = self._interpret(self._window_blobs(image_bgr, windows, ball)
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
        b, cls = self._class_blobs(table.classify(image, scratch))
        return b, cls, kernels().on_border(b.data, image.shape[1], image.shape[0])

    def _class_blobs(self, bits: np.ndarray, orange_rows=None) -> tuple[Blobs, np.ndarray]:
        """Blobs of every blob class of a classified image, grouped by class; orange only in
        the bands of rows ``orange_rows`` when given."""
        table = self._table
        work = self._scratch.get("contours", (work_bytes(bits.shape, bits.dtype),), np.uint8)
        return find_bits_blobs(bits, table.blob_bits(), SHARED, table.shared_class_of,
                               self.cfg.min_blob_px, work, orange_rows)

    def _track_reaches(self, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """Predicted pixels (n, 2) of the tracked objects and the reach (px) around each (the
        ball's windows: ``~self._tracks.is_robot``): the pattern radius and margin (the ball
        window for the ball) at the track's scale, plus half its predicted travel, plus 3 px
        (``vision.kernels.track_reaches``)."""
        tr = self._tracks
        return kernels().track_reaches(tr.state, tr.is_robot, (t_ns - tr.t_ns) / 1e9,
                                       patterns.PATTERN_RADIUS_M + self.cfg.window_margin_m,
                                       self.cfg.ball_window_m)

    def _coarse_reaches(self, image: np.ndarray, step: int
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels (n, 2) of every team-colour and orange blob of the frame subsampled by
        ``step`` (nearest pixels: colours are not blended, small dots keep their hue), the
        reach (px) around each, and which are orange (ball windows)."""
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
        return px, robot * scale + 2 * step + 2, cls == 2

    def _windows(self, shape: tuple[int, int], px: np.ndarray, reach: np.ndarray,
                 ball: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Windows (n, 4: x0, y0, x1, y1, ends excluded) around pixels ``px`` (n, 2) by
        ``reach`` (n,), clipped to the image, and which are the ball's (of ``ball``); those
        under 3 px a side are dropped (``vision.kernels.windows_around``)."""
        h, w = shape
        return kernels().windows_around(px, reach, ball, w, h)

    def _window_blobs(self, image: np.ndarray, windows: np.ndarray, ball: np.ndarray):
        """Blobs inside the windows only: the windows stacked in one mosaic (one column, a zero
        row between two), lit and classified like the full frame, traced like it; orange only
        in the ball's windows (``ball``: in a robot's, it is the rim of a yellow dot, or the
        ball, which has a window of its own). Blobs cut by a window side (not the image's) are
        dropped, blobs seen by two overlapping windows kept once. The tracing, moments and
        mapping back run in one compiled call (``vision.kernels.mosaic_blobs``); a mosaic with
        colours touching inside one outline takes ``find_bits_blobs``' path, and so do the
        next ``_MIXED_OUTLINES_WAIT`` windowed frames (the same blobs either way: the compiled
        call would only trace them to give up again)."""
        table, scratch = self._table, self._scratch
        h, w = image.shape[:2]
        y0, y1 = windows[:, 1], windows[:, 3]
        rows = np.zeros(len(windows), int)
        np.cumsum(y1[:-1] - y0[:-1] + 1, out=rows[1:])
        bits = table.classify_windows(image, windows, rows, scratch)
        work = scratch.get("contours", (work_bytes(bits.shape, bits.dtype),), np.uint8)
        traced = False
        if self._mixed_outlines_wait == 0:
            d, cls, border, traced = kernels().mosaic_blobs(
                bits, *table.trace_groups, ball, windows, rows, table.shared_class_of,
                float(self.cfg.min_blob_px), len(BLOB_CLASSES), w, h, work)
            if not traced:  # real images blend colours at dot edges, frame after frame
                self._mixed_outlines_wait = _MIXED_OUTLINES_WAIT
        else:
            self._mixed_outlines_wait -= 1
        if not traced:
            bands = np.column_stack([rows, rows + y1 - y0])[ball].tolist()
            b, cls = self._class_blobs(bits, bands)
            d, cls, border = kernels().window_blobs(b.data, cls, windows, rows, w, h)
        return Blobs(d), cls, border

    # --- geometry helpers --------------------------------------------------------------------

    def _local_maps(self) -> tuple:
        """Per plane, on a 33 x 25 grid of the image: the image scale (px per m, geometric mean
        of both axes) and the pixel's derivatives along field x and y (complex u + iv); built
        once per image size."""
        h, w = self._table.shape
        if self._maps is None or self._maps[0] != (h, w):
            gu, gv = np.meshgrid(np.linspace(0, w - 1, 33), np.linspace(0, h - 1, 25))
            grid = np.stack([gu.ravel(), gv.ravel()], 1)
            scales, jacobians = [], []
            for z in self._planes:
                xy = self.camera.image_to_field(grid, z)
                pts = np.column_stack([xy, np.full(len(xy), z)])
                p0, dx, dy = (self.camera.field_to_image(pts + e) for e in (
                    0.0, np.array([0.01, 0.0, 0.0]), np.array([0.0, 0.01, 0.0])))
                jx, jy = (dx - p0) / 0.01, (dy - p0) / 0.01
                scale = np.sqrt(np.abs(jx[:, 0] * jy[:, 1] - jx[:, 1] * jy[:, 0]))
                scales.append(np.nan_to_num(scale, nan=0.0).reshape(25, 33))
                jac = np.stack([jx[:, 0] + 1j * jx[:, 1], jy[:, 0] + 1j * jy[:, 1]], -1)
                jacobians.append(np.nan_to_num(jac).reshape(25, 33, 2))
            self._maps = ((h, w), np.stack(scales), np.stack(jacobians),
                          np.array([32 / (w - 1), 24 / (h - 1)]))
        return self._maps

    def _image_to_field(self, px: np.ndarray, height_m: float) -> np.ndarray:
        """``self.camera.image_to_field`` of pixels (N, 2) on one plane; compiled for an
        ``SslCamera`` (the league's model), whose few parameters a kernel takes directly."""
        if self._ssl_params is None:
            return self.camera.image_to_field(px, height_m)
        return kernels().ssl_image_to_field(px, *self._ssl_params, height_m)

    def _grid_index(self, px: np.ndarray) -> np.ndarray:
        """Flat index of the nearest node of the ``_local_maps`` grids of pixels (N, 2) (NaN
        pixels come in finite)."""
        i = np.minimum(np.maximum(px * self._local_maps()[3] + 0.5, 0), _GRID_LAST).astype(int)
        return i @ _GRID_STRIDE

    def _scales(self, px: np.ndarray, plane) -> np.ndarray:
        """Local image scale (px per m) at pixels (N, 2) on the plane of index ``plane``."""
        return self._local_maps()[1][plane].ravel()[self._grid_index(px)]

    def _colour_at(self, image: np.ndarray, px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normalised BGR (N, 3), the 3 x 3 mean at finite pixels (N, 2), and which lie inside."""
        ty, tx = self._table.tile_index
        return kernels().colour_at(image, px, self._gains, ty, tx)

    def _sample_id_colour(self, image: np.ndarray, px: np.ndarray) -> np.ndarray:
        """Pink (0) / green (1) / unknown (-1) read at pixels (N, 2) where a dot was not found."""
        col, ok = self._colour_at(image, px)
        g, r = col[:, 1], col[:, 2]
        level = self.profile.normalise.field_level
        pink = ok & (r > 1.3 * g) & (r > 1.2 * level)
        green = ok & (g > 1.3 * r) & (g > 1.4 * level)
        return np.where(pink, 0, np.where(green, 1, -1))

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
            for code, (u, v) in zip(tr.codes.tolist(), tr.state[:, _U:_V + 1].tolist(),
                                    strict=True):
                if (code < _BALL_CODE and code // 16 == team[n] and code % 16 in options
                        and math.hypot(u - px[n].real, v - px[n].imag) < reach):
                    out[n] = code % 16
                    break
        return out

    # --- interpretation ----------------------------------------------------------------------

    def _interpret(self, blobs_cls_edge, image: np.ndarray) -> _Found:
        """Robots and balls from the blobs of one frame (or of its windows), grouped by class
        (``find_class_blobs`` order): positions as complex numbers x + iy."""
        blobs, cls, edge = blobs_cls_edge
        d = blobs.data
        n = len(d)
        if n == 0:
            return _Found.of(_NO_ROBOTS, None, None, None, None)
        starts = np.searchsorted(cls, _CLASS_INDEX).tolist()  # class k: [starts[k], starts[k+1])
        pix = d[:, U:V + 1].view(complex)[:, 0]  # u + iv
        if self.camera is not None:
            # every blob on every plane: one projection onto the lowest plane, then along each
            # ray to the others (a ray that misses the planes: far off)
            uv = d[:, U:V + 1]
            maps = self._local_maps()
            plane, node, scale = kernels().blob_planes(
                uv, self._image_to_field(uv, self._planes[0]), self._ray_origin,
                self._plane_ratio, maps[3], cls, self._class_plane,
                maps[1].reshape(len(self._planes), -1))
        else:
            # pixel mode: a top view, +x along u, +y against v, origin at the image centre
            h, w = image.shape[:2]
            plane = np.conj(pix - complex((w - 1) / 2, (h - 1) / 2))
            scale = node = None
        robots = self._robots(d, cls, edge, starts, pix, plane, scale, node, image)
        return self._balls(d, edge, starts, pix, plane, scale, robots, image)

    def _robots(self, d, cls, edge, starts, pix, plane, scale, node, image) -> _Robots:
        cfg = self.cfg
        t0, t1 = starts[_BLUE], starts[_PINK]  # team colours, then id dots to the end
        area = d[:, AREA]
        # centres (with a camera: of a centre dot's size at that place) and id dots
        ci, di, s, ratio = kernels().centres_and_dots(
            d, edge, t0, t1, scale if scale is not None else _NO_SCALE, cfg.max_elongation,
            _CENTRE_AREA, *cfg.centre_area_range)
        if len(ci) == 0 or len(di) < 3:
            return _NO_ROBOTS
        team = cls[ci] - _BLUE  # 0 blue, 1 yellow
        hp = self._team_plane[team]
        if scale is not None:
            zc = plane[hp, ci]
        else:  # the scale from the centre dot's own size
            s = np.sqrt(area[ci] / math.pi) / _R_CENTRE
            ratio = None
            zc = plane[ci] / s
        # the id dots on each centre's ring, nearest the ring first, fitted to the pattern
        most, slot_blob, slot_dist, unit, offset, n_filled, rms = kernels().ring_fit(
            plane if scale is not None else plane[None], hp if scale is not None
            else np.zeros(len(ci), np.int64), ci, di, s, scale is None, area, edge,
            patterns.ID_DOT_DISTANCE_M, cfg.ring_tol_m, _DOT_AREA, *cfg.dot_area_range,
            cfg.max_candidates, cfg.slot_tol_m, _MODEL_Z, INV_SLOT_UNIT, ANCHORS)
        if most < 3:  # only centres with three dots on their ring can make a robot
            return _NO_ROBOTS
        # the fits that make robots: slot colours, ids, confidence (4 dots or 3, the fit
        # residual, the centre's size) and position
        g, colours, ids, conf, origin = kernels().fitted_robots(
            slot_blob, cls, n_filled, rms, cfg.max_rms_m, zc, offset,
            _NO_SCALE if ratio is None else ratio, _PINK, ID_OF_CODE)
        if len(g) == 0:
            return _NO_ROBOTS
        unit, team, hp, ci, s = unit[g], team[g], hp[g], ci[g], s[g]
        unread_slots = (ids < 0).any()  # a slot without a dot
        if unread_slots:
            colours = self._read_missing(image, colours, unit, origin, zc[g], hp, pix[ci], s)
            ids = read_ids(colours)
        fit_scale = s
        if scale is None:  # refine each robot's scale from its own dot ring
            slots = slot_blob[g]
            used = (slots >= 0) & ~edge[np.maximum(slots, 0)]
            mean_ring = (slot_dist[g] * used).sum(1) / np.maximum(used.sum(1), 1)
            fit_scale = s * np.where(used.any(1), mean_ring / patterns.ID_DOT_DISTANCE_M, 1.0)
        if unread_slots and len(self._tracks):
            unread = np.flatnonzero((ids < 0) & ((colours < 0).sum(axis=1) == 1))
            if len(unread):
                ids[unread] = self._remembered_ids(colours[unread], team[unread], pix[ci[unread]],
                                                   fit_scale[unread])
                conf[unread] *= np.where(ids[unread] >= 0, 0.5, 1.0)
        if scale is None:
            s_all = float(np.median(fit_scale[ids >= 0])) if (ids >= 0).any() else 1.0
            origin_px = pix[ci] + s * np.conj(offset[g])
            h, w = image.shape[:2]
            origin = np.conj(origin_px - complex((w - 1) / 2, (h - 1) / 2)) / s_all
            fit_scale = np.full(len(g), s_all)
        keep = kernels().strongest_apart(origin, np.where(ids >= 0, team * 16 + ids, -1),
                                         conf, cfg.duplicate_distance_m)
        if len(keep) == 0:
            return _NO_ROBOTS
        projected = scale is not None
        table = kernels().robot_table(
            keep, ci, hp, node if projected else _NO_INDEX, offset[g], pix,
            self._local_maps()[2].reshape(len(self._planes), -1, 2) if projected else _NO_JAC,
            unit, origin, conf, fit_scale, self._planes_arr,
            _NO_PIXELS if projected else origin_px, projected)
        return _Robots(team[keep], ids[keep], origin[keep], unit[keep], table)

    def _read_missing(self, image, colours, unit, origin, zc, hp, centre_px, s) -> np.ndarray:
        """Slot colours with the slots that had no dot read from the image at their pixel."""
        mi, mj = np.nonzero(colours < 0)
        slot = origin[mi] + unit[mi] * _MODEL_Z[mj]
        if self.camera is not None:
            spx = self.camera.field_to_image(np.column_stack(
                [slot.real, slot.imag, self._planes_arr[hp[mi]]]))
        else:
            spx = centre_px[mi] + s[mi] * np.conj(slot - zc[mi])
            spx = np.column_stack([spx.real, spx.imag])
        spx[~np.isfinite(spx)] = -10.0  # behind the camera: outside the image
        colours = colours.copy()
        colours[mi, mj] = self._sample_id_colour(image, spx)
        return colours

    def _balls(self, d, edge, starts, pix, plane, scale, robots: _Robots, image) -> _Found:
        cfg = self.cfg
        o1 = starts[_BLUE]  # orange blobs come first
        area = d[:o1, AREA]
        if scale is not None:
            s = scale[:o1]
        else:  # pixel mode: the scale of the robots found, else no size prior at all
            s = np.full(o1, float(np.median(robots.scale)) if len(robots.scale) else 0.0)
        if cfg.max_balls == 0 or o1 == 0:
            return _Found.of(robots, None, None, None, None)
        oi, xy, conf = kernels().ball_candidates(
            d, edge, o1, starts[_BLUE], starts[_PINK], s,
            plane if scale is not None else plane[None], scale is not None, self._ball_plane,
            self._team_plane[robots.team], robots.xy, robots.unit, pix, self._extent_m,
            cfg.ball_field_margin_m, _BALL_AREA, *cfg.ball_area_range,
            cfg.ball_max_elongation, patterns.PATTERN_RADIUS_M, patterns.PATTERN_FRONT_CUT_M,
            image, self._gains, *self._table.tile_index)
        if len(oi) == 0:
            return _Found.of(robots, None, None, None, None)
        so = s[oi]
        if not (so > 0).all():  # no size prior: lone blobs first too (a coloured marking has
            # other colours around it, a ball on the carpet has not)
            a = area[oi]
            others = np.flatnonzero(d[o1:, AREA] >= 3) + o1
            r = np.sqrt(a / math.pi)[:, None]
            dist = np.abs(pix[oi, None] - pix[others])
            lone = 0.5 ** ((dist > r) & (dist <= 4 * r)).sum(axis=1)
            conf = np.where(so > 0, conf, conf * lone)
        best = np.argsort(-conf, kind="stable")[:cfg.max_balls]
        return _Found.of(robots, xy[best], conf[best], pix[oi[best]], so[best])


# --- what one frame found -------------------------------------------------------------------


class _Robots(NamedTuple):
    """The robots of one frame, as arrays: team index, id, field position and heading (complex
    x + iy and unit e^(i theta)), and their message rows (``vision.kernels.robot_table``:
    x, y, theta, confidence, pattern-origin pixel u, v, height, image scale in px per m)."""

    team: np.ndarray
    ids: np.ndarray
    xy: np.ndarray
    unit: np.ndarray
    table: np.ndarray

    @property
    def scale(self) -> np.ndarray:
        return self.table[:, 7]


_NO_ROBOTS = _Robots(np.zeros(0, int), np.zeros(0, int), np.zeros(0, complex),
                     np.zeros(0, complex), np.zeros((0, 8)))
_NO_INDEX = np.zeros(0, np.int64)
_NO_SCALE = np.zeros(0)
_NO_JAC = np.zeros((1, 1, 2), complex)
_NO_PIXELS = np.zeros(0, complex)
_NO_BLOBS = (EMPTY, np.zeros(0, np.int64), np.zeros(0, bool))


@dataclass(frozen=True)
class _Found:
    """One frame's messages and, per found object (the robots, then the best ball only), its
    track code (``_robot_code``, ``_BALL_CODE``) and its row for the tracks: pixel (u, v) and
    image scale."""

    robots: tuple[DetectedRobot, ...]
    balls: tuple[DetectedBall, ...]
    codes: np.ndarray  # (n,) int64
    state: np.ndarray  # (n, 5): the tracks' rows (``_Tracks``), velocity 0

    @staticmethod
    def of(robots: _Robots, ball_xy, ball_conf, ball_px, ball_scale) -> _Found:
        """The messages, built in one pass over plain lists."""
        r = robots
        n = len(r.ids)
        msgs = tuple(DetectedRobot(team=TEAMS[t], robot_id=i, x_m=x, y_m=y, theta_rad=th,
                                   confidence=c, pixel_x=u, pixel_y=v, height_m=z)
                     for t, i, (x, y, th, c, u, v, z, _) in zip(r.team.tolist(), r.ids.tolist(),
                                                                r.table.tolist(), strict=True))
        codes = _robot_code(r.team, r.ids)
        balls: tuple[DetectedBall, ...] = ()
        state = np.zeros((n + (ball_xy is not None), 5))
        state[:n, _U:_V + 1] = r.table[:, 4:6]
        state[:n, _SCALE] = r.table[:, 7]
        if ball_xy is not None:
            balls = tuple(DetectedBall(x_m=b.real, y_m=b.imag, z_m=0.0, confidence=c,
                                       pixel_x=p.real, pixel_y=p.imag)
                          for b, c, p in zip(ball_xy.tolist(), ball_conf.tolist(),
                                             ball_px.tolist(), strict=True))
            codes = np.append(codes, _BALL_CODE)
            state[n, [_U, _V, _SCALE]] = ball_px[0].real, ball_px[0].imag, ball_scale[0]
        return _Found(msgs, balls, codes, state)


def _robot_code(team, robot_id):
    """A robot's track code: team index x 16 + id (0..31)."""
    return team * 16 + robot_id


_BALL_CODE = 32  #: the ball's track code, after every robot's
#: windowed frames that take ``find_bits_blobs``' path after one whose outlines mixed colours
_MIXED_OUTLINES_WAIT = 30


# --- tracks ---------------------------------------------------------------------------------

_U, _V, _VU, _VV, _SCALE = range(5)


@dataclass(frozen=True)
class _Tracks:
    """Objects found in the last frame (at ``t_ns``): track code (``_Found``), and per object
    u, v (px), pixel velocity (px/s) and image scale (px per m) as rows of ``state`` (n, 5)."""

    codes: np.ndarray
    state: np.ndarray
    t_ns: int

    def __len__(self) -> int:
        return len(self.codes)

    @property
    def is_robot(self) -> np.ndarray:
        return self.codes < _BALL_CODE

    @staticmethod
    def empty() -> _Tracks:
        return _Tracks(np.zeros(0, np.int64), np.zeros((0, 5)), 0)

    def updated(self, found: _Found, t_ns: int, timeout_s: float) -> _Tracks:
        """The tracks of ``found``; an object also found in this frame within ``timeout_s``
        gets the pixel velocity between the two."""
        state = found.state
        state[~(state[:, _SCALE] > 0), _SCALE] = 100.0
        dt_s = (t_ns - self.t_ns) / 1e9
        if len(self.codes) and 0 < dt_s <= timeout_s:
            kernels().track_velocities(state, found.codes, self.state, self.codes, dt_s)
        return _Tracks(found.codes, state, t_ns)
