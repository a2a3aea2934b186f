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

import numpy as np
from msgspec import Meta

from core import patterns
from core.camera import CameraModel, parse_calibration
from core.config import Section
from core.errors import UserError
from core.geometry import FieldGeometry, wrap_angle
from core.msgs import DetectedBall, DetectedRobot, DetectionFrame
from vision import ball as ballmod
from vision.blobs import EMPTY, Blobs, find_blobs
from vision.colour import (
    BLOB_CLASSES,
    ColourProfile,
    compile_table,
    load_profile,
    measure_lighting,
)
from vision.patterns import fit_patterns, read_ids, slot_positions

TEAMS = ("blue", "yellow")
Fraction = Annotated[float, Meta(gt=0.0)]


class FrameError(UserError):
    """A frame the detector cannot read: wrong size for its camera, not 8-bit BGR."""


class DetectorConfig(Section):
    """The detector (``[detector]``): blob filters, pattern tolerances, ball filters, windows.

    Sizes are relative to what the camera model (or, in pixel mode, the centre dot) predicts.
    """

    min_blob_px: Annotated[float, Meta(ge=1)] = 3.0
    max_elongation: Annotated[float, Meta(ge=1)] = 2.2
    centre_area_range: tuple[Fraction, Fraction] = (0.3, 3.0)
    dot_area_range: tuple[Fraction, Fraction] = (0.2, 3.0)
    ring_tol_m: Annotated[float, Meta(gt=0, le=0.05)] = 0.022
    slot_tol_m: Annotated[float, Meta(gt=0, le=0.05)] = 0.02
    max_rms_m: Annotated[float, Meta(gt=0)] = 0.015
    max_candidates: Annotated[int, Meta(ge=4, le=16)] = 8
    duplicate_distance_m: Annotated[float, Meta(ge=0)] = 0.12
    ball_area_range: tuple[Fraction, Fraction] = (0.3, 4.0)
    ball_max_elongation: Annotated[float, Meta(ge=1)] = 3.5
    ball_field_margin_m: Annotated[float, Meta(ge=0)] = 0.1
    max_balls: Annotated[int, Meta(ge=0)] = 4
    relight_every: Annotated[int, Meta(ge=1)] = 30
    windows: bool = True
    full_scan_every: Annotated[int, Meta(ge=1)] = 10
    window_margin_m: Annotated[float, Meta(ge=0)] = 0.06
    ball_window_m: Annotated[float, Meta(gt=0)] = 0.15
    track_timeout_s: Annotated[float, Meta(gt=0)] = 0.1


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
        if (self.cfg.windows and self._tracks
                and self._frames_since_full + 1 < self.cfg.full_scan_every):
            result = self._window_scan(image_bgr, t_capture_ns)
        if result is None:
            result = self._interpret(self._full_blobs(image_bgr), image_bgr, t_capture_ns)
            self._frames_since_full = 0
            self.full_scans += 1
        else:
            self._frames_since_full += 1
            self.window_scans += 1
        robots, balls, found = result
        self._update_tracks(found, t_capture_ns, full=self._frames_since_full == 0)
        return DetectionFrame(camera_id=self.camera_id, frame_number=int(frame_number),
                              t_capture_ns=int(t_capture_ns),
                              t_sent_ns=int(t_capture_ns if t_sent_ns is None else t_sent_ns),
                              robots=tuple(robots), balls=tuple(balls))

    # --- blobs -------------------------------------------------------------------------------

    def _full_blobs(self, image: np.ndarray) -> dict[str, tuple[Blobs, np.ndarray]]:
        table = self._table
        bits = table.classify(image)
        h, w = image.shape[:2]
        out = {}
        for name in BLOB_CLASSES:
            b = find_blobs(table.mask(bits, name), self.cfg.min_blob_px)
            edge = (b.x0 <= 0) | (b.y0 <= 0) | (b.x1 >= w - 1) | (b.y1 >= h - 1)
            out[name] = (b, edge)
        return out

    def _windows(self, shape: tuple[int, int], t_ns: int) -> list[_Window]:
        h, w = shape
        rects = []
        for key, tr in self._tracks.items():
            dt = (t_ns - tr.t_ns) / 1e9
            u, v = tr.u + tr.vu * dt, tr.v + tr.vv * dt
            reach = (patterns.PATTERN_RADIUS_M + self.cfg.window_margin_m if key[0] == "robot"
                     else self.cfg.ball_window_m) * tr.px_per_m
            reach += 0.5 * math.hypot(tr.vu, tr.vv) * abs(dt) + 3
            x0, x1 = max(0, int(u - reach)), min(w, int(u + reach) + 2)
            y0, y1 = max(0, int(v - reach)), min(h, int(v + reach) + 2)
            if x1 - x0 >= 3 and y1 - y0 >= 3:
                rects.append((x0, y0, x1, y1))
        rects.sort(key=lambda r: r[3] - r[1], reverse=True)
        width = max(w, max((r[2] - r[0] for r in rects), default=0) + 2)
        windows, x, y, row_h = [], 1, 1, 0
        for x0, y0, x1, y1 in rects:
            rw, rh = x1 - x0, y1 - y0
            if x + rw + 1 > width:
                x, y, row_h = 1, y + row_h + 1, 0
            windows.append(_Window(x0, y0, x1, y1, x, y))
            x += rw + 1
            row_h = max(row_h, rh)
        return windows

    def _window_scan(self, image: np.ndarray, t_ns: int):
        windows = self._windows(image.shape[:2], t_ns)
        if not windows:
            return None
        table = self._table
        mh = max(win.my + win.y1 - win.y0 for win in windows) + 1
        mw = max(win.mx + win.x1 - win.x0 for win in windows) + 1
        bits = np.zeros((mh, mw), table.dtype)
        for win in windows:
            patch = image[win.y0:win.y1, win.x0:win.x1]
            out = bits[win.my:win.my + win.y1 - win.y0, win.mx:win.mx + win.x1 - win.x0]
            table.classify_into(patch, table.tile_of((win.x0 + win.x1) / 2,
                                                     (win.y0 + win.y1) / 2), out)
        wx0 = np.array([win.mx for win in windows])
        wy0 = np.array([win.my for win in windows])
        wx1 = wx0 + np.array([win.x1 - win.x0 for win in windows]) - 1
        wy1 = wy0 + np.array([win.y1 - win.y0 for win in windows]) - 1
        dx = np.array([win.x0 for win in windows]) - wx0
        dy = np.array([win.y0 for win in windows]) - wy0
        h, w = image.shape[:2]
        # which window sides are the image border (a blob touching those is cut by the image)
        img_left = np.array([win.x0 == 0 for win in windows])
        img_top = np.array([win.y0 == 0 for win in windows])
        img_right = np.array([win.x1 == w for win in windows])
        img_bottom = np.array([win.y1 == h for win in windows])
        out = {}
        for name in BLOB_CLASSES:
            b = find_blobs(table.mask(bits, name), self.cfg.min_blob_px)
            if len(b) == 0:
                out[name] = (EMPTY, np.zeros(0, bool))
                continue
            k = ((b.u[:, None] >= wx0) & (b.u[:, None] <= wx1) & (b.v[:, None] >= wy0)
                 & (b.v[:, None] <= wy1)).argmax(axis=1)
            left, top = b.x0 <= wx0[k], b.y0 <= wy0[k]
            right, bottom = b.x1 >= wx1[k], b.y1 >= wy1[k]
            cut_by_window = ((left & ~img_left[k]) | (top & ~img_top[k])
                             | (right & ~img_right[k]) | (bottom & ~img_bottom[k]))
            edge = (left & img_left[k]) | (top & img_top[k]) | (right & img_right[k]) \
                | (bottom & img_bottom[k])
            b = b.shifted(dx[k], dy[k])
            keep = ~cut_by_window
            b, edge = b.select(keep), edge[keep]
            # a blob inside two overlapping windows appears twice
            key = np.round(b.u * 64) * 1e6 + np.round(b.v * 64)
            _, first = np.unique(key, return_index=True)
            out[name] = (b.select(np.sort(first)), edge[np.sort(first)])
        robots, balls, found = self._interpret(out, image, t_ns)
        if any(key not in found for key in self._tracks):
            return None  # something tracked was lost: scan the whole frame now
        return robots, balls, found

    # --- geometry helpers --------------------------------------------------------------------

    def _to_plane(self, px: np.ndarray, height_m: float, scale: np.ndarray | float | None = None,
                  centre: tuple[float, float] | None = None) -> np.ndarray:
        """Pixels (N, 2) to plane coordinates (m): camera at ``height_m``, or a top view."""
        if self.camera is not None:
            return self.camera.image_to_field(px, height_m)
        cu, cv = centre
        s = np.asarray(scale, float).reshape(-1)
        return np.stack([(px[:, 0] - cu) / s, -(px[:, 1] - cv) / s], axis=1)

    def _px_per_m(self, xy_m: np.ndarray, height_m: float) -> np.ndarray:
        """Local image scale (px per m, geometric mean of the two axes) at plane points."""
        n = len(xy_m)
        if n == 0:
            return np.zeros(0)
        d = 0.01
        pts = np.concatenate([xy_m, xy_m + np.array([d, 0.0]), xy_m + np.array([0.0, d])])
        px = self.camera.field_to_image(np.column_stack([pts, np.full(3 * n, height_m)]))
        p0, px_, py_ = px[:n], px[n:2 * n], px[2 * n:]
        jx, jy = (px_ - p0) / d, (py_ - p0) / d
        det = np.abs(jx[:, 0] * jy[:, 1] - jx[:, 1] * jy[:, 0])
        return np.sqrt(det)

    def _to_pixels(self, xy_m: np.ndarray, height_m: np.ndarray) -> np.ndarray:
        return self.camera.field_to_image(np.column_stack([xy_m, height_m]))

    # --- interpretation ----------------------------------------------------------------------

    def _sample_id_colour(self, image: np.ndarray, px: np.ndarray) -> np.ndarray:
        """Pink (0) / green (1) / unknown (-1) read at pixels (N, 2) where a dot was not found."""
        if len(px) == 0:
            return np.zeros(0, int)
        h, w = image.shape[:2]
        ok = np.isfinite(px).all(axis=1)
        u = np.clip(np.round(np.nan_to_num(px[:, 0])).astype(int), 1, w - 2)
        v = np.clip(np.round(np.nan_to_num(px[:, 1])).astype(int), 1, h - 2)
        ok &= (px[:, 0] >= 1) & (px[:, 0] <= w - 2) & (px[:, 1] >= 1) & (px[:, 1] <= h - 2)
        offs = np.array([-1, 0, 1])
        vv = v[:, None, None] + offs[None, :, None]
        uu = u[:, None, None] + offs[None, None, :]
        patch = image[vv, uu].reshape(len(px), -1, 3).astype(np.float32).mean(axis=1)
        ty = np.clip(np.searchsorted(self._table.y_edges, v, "right") - 1, 0,
                     self._gains.shape[0] - 1)
        tx = np.clip(np.searchsorted(self._table.x_edges, u, "right") - 1, 0,
                     self._gains.shape[1] - 1)
        col = patch * self._gains[ty, tx]
        g, r = col[:, 1], col[:, 2]
        level = self.profile.normalise.field_level
        pink = (r > 1.3 * g) & (r > 1.2 * level)
        green = (g > 1.3 * r) & (g > 1.4 * level)
        return np.where(ok & pink, 0, np.where(ok & green, 1, -1))

    def _interpret(self, blobs: dict[str, tuple[Blobs, np.ndarray]], image: np.ndarray,
                   t_ns: int):
        cfg = self.cfg
        h, w = image.shape[:2]
        centre_px = ((w - 1) / 2, (h - 1) / 2)
        heights = self.heights.robot_height_m
        # id dots: pink then green
        dot_parts = [(blobs[c][0], blobs[c][1], code) for code, c in enumerate(("pink", "green"))]
        dots = Blobs.concat([p[0] for p in dot_parts])
        dot_edge = np.concatenate([p[1] for p in dot_parts]) if dots else np.zeros(0, bool)
        dot_colour = np.concatenate([np.full(len(p[0]), p[2]) for p in dot_parts]) \
            if dots else np.zeros(0, int)
        round_dot = dots.elongation <= cfg.max_elongation
        dots, dot_edge, dot_colour = dots.select(round_dot), dot_edge[round_dot], \
            dot_colour[round_dot]
        cand: list[dict] = []
        for team in TEAMS:
            cb, cedge = blobs[team]
            keep = (cb.elongation <= cfg.max_elongation) & ~cedge
            cb = cb.select(keep)
            if len(cb) == 0:
                continue
            hgt = float(heights[team])
            cpx = cb.centres
            if self.camera is not None:
                cxy = self._to_plane(cpx, hgt)
                finite = np.isfinite(cxy).all(axis=1)
                cb, cpx, cxy = cb.select(finite), cpx[finite], cxy[finite]
                scale = self._px_per_m(cxy, hgt)
                expected = math.pi * (patterns.CENTER_DOT_DIAMETER_M / 2) ** 2 * scale**2
                ratio = cb.area_px / np.maximum(expected, 1e-9)
                ok = (ratio >= cfg.centre_area_range[0]) & (ratio <= cfg.centre_area_range[1])
                cb, cpx, cxy, scale = cb.select(ok), cpx[ok], cxy[ok], scale[ok]
            else:
                scale = np.sqrt(cb.area_px / math.pi) / (patterns.CENTER_DOT_DIAMETER_M / 2)
                cxy = self._to_plane(cpx, hgt, scale, centre_px)
            if len(cb) == 0 or len(dots) == 0:
                continue
            # dots relative to each centre, in metres on this team's top plane
            if self.camera is not None:
                dxy = self._to_plane(dots.centres, hgt)
                rel = dxy[None, :, :] - cxy[:, None, :]
            else:
                dpx = dots.centres[None, :, :] - cpx[:, None, :]
                rel = np.stack([dpx[..., 0], -dpx[..., 1]], axis=-1) / scale[:, None, None]
            rel = np.nan_to_num(rel, nan=1e3)
            exp_dot = math.pi * (patterns.ID_DOT_DIAMETER_M / 2) ** 2 * scale**2
            dratio = dots.area_px[None, :] / exp_dot[:, None]
            plausible = (dratio >= cfg.dot_area_range[0]) & (dratio <= cfg.dot_area_range[1])
            ring = np.abs(np.hypot(rel[..., 0], rel[..., 1]) - patterns.ID_DOT_DISTANCE_M)
            ring = np.where(plausible, ring, np.inf)
            k = min(cfg.max_candidates, len(dots))
            order = np.argsort(ring, axis=1)[:, :k]
            rows = np.arange(len(cb))[:, None]
            sel_rel = rel[rows, order]
            valid = np.isfinite(ring[rows, order])
            fit = fit_patterns(sel_rel, valid, ~dot_edge[order], cfg.ring_tol_m, cfg.slot_tol_m)
            ok = (fit.n_filled >= 3) & (fit.rms_m <= cfg.max_rms_m)
            for i in np.nonzero(ok)[0]:
                slots = fit.slot_dot[i]
                colours = np.where(slots >= 0, dot_colour[order[i, np.maximum(slots, 0)]], -1)
                reliable = (slots >= 0) & ~dot_edge[order[i, np.maximum(slots, 0)]]
                if self.camera is None:
                    s_fit = scale[i]
                    used = sel_rel[i, slots[reliable]]
                    if len(used):
                        s_fit = scale[i] * np.hypot(used[:, 0], used[:, 1]).mean() / \
                            patterns.ID_DOT_DISTANCE_M
                    origin_px = cpx[i] + scale[i] * np.array([fit.offset_m[i, 0],
                                                              -fit.offset_m[i, 1]])
                    xy = None
                else:
                    s_fit = scale[i]
                    origin_px = None
                    xy = cxy[i] + fit.offset_m[i]
                cand.append(dict(team=team, height=hgt, theta=float(fit.theta_rad[i]), xy=xy,
                                 origin_px=origin_px, scale=float(s_fit), colours=colours,
                                 n=int(fit.n_filled[i]), rms=float(fit.rms_m[i]),
                                 offset=fit.offset_m[i], centre_xy=cxy[i], centre_px=cpx[i],
                                 ratio=float(cb.area_px[i] / (math.pi * (
                                     patterns.CENTER_DOT_DIAMETER_M / 2 * scale[i]) ** 2))))
        robots = self._finish_robots(cand, image, centre_px)
        balls = self._balls(blobs["orange"], robots, blobs, centre_px)
        found = {("robot", r.team, r.robot_id): (r.pixel_x, r.pixel_y, s) for r, s in robots}
        if balls:
            found[("ball",)] = (balls[0][0].pixel_x, balls[0][0].pixel_y, balls[0][1])
        return [r for r, _ in robots], [b for b, _ in balls], found

    def _finish_robots(self, cand: list[dict], image: np.ndarray, centre_px):
        if not cand:
            return []
        global_scale = None
        if self.camera is None:
            global_scale = float(np.median([c["scale"] for c in cand]))
        # slots without a dot: read their colour in the image
        missing = [(i, j) for i, c in enumerate(cand) for j in range(4) if c["colours"][j] < 0]
        if missing:
            pts = []
            for i, j in missing:
                c = cand[i]
                origin = c["centre_xy"] + c["offset"]
                slot = slot_positions(np.array([c["theta"]]), origin[None])[0, j]
                if self.camera is not None:
                    pts.append(self._to_pixels(slot[None], np.array([c["height"]]))[0])
                else:
                    rel = slot - c["centre_xy"]
                    pts.append(c["centre_px"] + c["scale"] * np.array([rel[0], -rel[1]]))
            sampled = self._sample_id_colour(image, np.array(pts))
            for (i, j), col in zip(missing, sampled, strict=True):
                cand[i]["colours"][j] = col
        ids = read_ids(np.array([c["colours"] for c in cand]))
        out = []
        for c, rid in zip(cand, ids, strict=True):
            if rid < 0:
                continue
            if self.camera is None:
                upx = c["origin_px"]
                xy = np.array([(upx[0] - centre_px[0]) / global_scale,
                               -(upx[1] - centre_px[1]) / global_scale])
            else:
                xy = c["xy"]
            conf = (1.0 if c["n"] == 4 else 0.7) * math.exp(-0.5 * (c["rms"] / 0.008) ** 2)
            conf *= float(ballmod.size_confidence(np.array([c["ratio"]]), np.array([1.0]))[0]) \
                ** 0.25
            out.append((conf, c, int(rid), xy))
        out.sort(key=lambda item: -item[0])
        kept: list = []
        taken: set = set()
        for conf, c, rid, xy in out:
            if (c["team"], rid) in taken:
                continue
            if any(np.hypot(*(xy - k[3])) < self.cfg.duplicate_distance_m for k in kept):
                continue
            taken.add((c["team"], rid))
            kept.append((conf, c, rid, xy))
        if not kept:
            return []
        if self.camera is not None:
            pix = self._to_pixels(np.array([k[3] for k in kept]),
                                  np.array([k[1]["height"] for k in kept]))
        else:
            pix = np.array([k[1]["origin_px"] for k in kept])
        robots = []
        for (conf, c, rid, xy), p in zip(kept, pix, strict=True):
            robots.append((DetectedRobot(
                team=c["team"], robot_id=rid, x_m=float(xy[0]), y_m=float(xy[1]),
                theta_rad=float(wrap_angle(c["theta"])), confidence=float(np.clip(conf, 0, 1)),
                pixel_x=float(p[0]), pixel_y=float(p[1]), height_m=float(c["height"])),
                c["scale"] if self.camera is not None else global_scale))
        return robots

    def _balls(self, orange: tuple[Blobs, np.ndarray], robots, blobs, centre_px):
        cfg = self.cfg
        b = orange[0]
        keep = b.elongation <= cfg.ball_max_elongation
        b = b.select(keep)
        if len(b) == 0 or cfg.max_balls == 0:
            return []
        radius = patterns.BALL_RADIUS_M
        hb = self.heights.ball_height_m
        px = b.centres
        if self.camera is not None:
            xy = self._to_plane(px, hb)
            finite = np.isfinite(xy).all(axis=1)
            b, px, xy = b.select(finite), px[finite], xy[finite]
            scale = self._px_per_m(xy, hb)
        else:
            scales = [s for _, s in robots]
            if scales:
                scale = np.full(len(b), float(np.median(scales)))
            else:
                team_blobs = [blobs[t][0] for t in TEAMS if len(blobs[t][0])]
                areas = np.concatenate([t.area_px for t in team_blobs]) if team_blobs else []
                s0 = (math.sqrt(float(np.median(areas)) / math.pi)
                      / (patterns.CENTER_DOT_DIAMETER_M / 2)) if len(areas) else 0.0
                scale = np.full(len(b), s0)
            xy = self._to_plane(px, hb, np.where(scale > 0, scale, 1.0), centre_px)
        expected = math.pi * (radius * scale) ** 2
        ratio = b.area_px / np.maximum(expected, 1e-9)
        ok = (scale <= 0) | ((ratio >= cfg.ball_area_range[0]) & (ratio <= cfg.ball_area_range[1]))
        if self.camera is not None and self.geometry is not None:
            ok &= ballmod.inside_field(xy, self.geometry.outer_extent_m(), cfg.ball_field_margin_m)
        # off every robot top: project the ball pixel onto each team's top plane
        for team in TEAMS:
            mine = [r for r, _ in robots if r.team == team]
            if not mine:
                continue
            rxy = np.array([[r.x_m, r.y_m] for r in mine])
            rth = np.array([r.theta_rad for r in mine])
            if self.camera is not None:
                on_top = self._to_plane(px, float(self.heights.robot_height_m[team]))
            else:
                on_top = xy
            ok &= ~ballmod.on_robot_top(np.nan_to_num(on_top, nan=1e6), rxy, rth)
        # not on a team-colour dot that made no robot (the dot's blended rim reads as orange)
        for team in TEAMS:
            cb = blobs[team][0]
            if len(cb):
                r_px = np.sqrt(cb.area_px / math.pi) * (
                    patterns.PATTERN_RADIUS_M / (patterns.CENTER_DOT_DIAMETER_M / 2))
                d = np.hypot(px[:, None, 0] - cb.u[None], px[:, None, 1] - cb.v[None])
                ok &= ~((d < r_px[None]) & (cb.area_px[None] >= 0.5 * b.area_px[:, None])).any(1)
        conf = np.where(scale > 0, ballmod.size_confidence(b.area_px, expected), 0.5)
        idx = np.nonzero(ok)[0]
        idx = idx[np.argsort(-conf[idx], kind="stable")][:cfg.max_balls]
        return [(DetectedBall(x_m=float(xy[i, 0]), y_m=float(xy[i, 1]), z_m=0.0,
                              confidence=float(conf[i]), pixel_x=float(px[i, 0]),
                              pixel_y=float(px[i, 1])), float(scale[i])) for i in idx]

    # --- tracking ----------------------------------------------------------------------------

    def _update_tracks(self, found: dict, t_ns: int, full: bool) -> None:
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
