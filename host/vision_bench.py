"""``smallsize bench vision``: ms per frame of the detector against its library floor.

Frames come from the sim renderer (``sim.camera``, default realistic image settings): one camera
of the default rig 4 m above division B (about 7 mm per pixel at 780x580), 11 v 11 robots and the
ball spread over its view and moving at match speeds, rendered before any timing. In the same run
and on the same frames, interleaved frame by frame so background load hits all alike:

- ``floor``: the primitives alone — per-channel ``cv2.LUT`` bitmasks and ``bitwise_and`` with the
  detector's own tables, then ``findContours(RETR_EXTERNAL)`` on each blob class's mask;
- ``full``: ``Detector.detect`` scanning every frame whole;
- ``windows``: ``Detector.detect`` with tracking windows (a full scan every
  ``full_scan_every`` frames and whenever an object is lost).

Wall-clock medians (``*_ms``) and, because this machine is shared, the medians of the thread's
CPU time too (``cpu_ms``: less disturbed by other processes; both ratios are given).

This lives in ``host`` because it joins the sim renderer and vision, which may not import each
other.
"""

from __future__ import annotations

import math
import time

import cv2
import numpy as np

from control.config import RobotConfig
from core.geometry import field
from core.msgs import SimTruth, TruthBall, TruthRobot
from sim.camera import CameraRenderer, SimCameraConfig, overhead_rig
from sim.config import BallConfig
from vision.colour import BLOB_CLASSES
from vision.detector import Detector, DetectorConfig, ObjectHeights

SIZES = ((780, 580), (1920, 1200))


def moving_scene(camera, n_per_team: int, seed: int, height_m: float):
    """A function of time: robots spread over the camera's view, each driving its own circle at
    up to 1.5 m/s while turning (circles 0.55 m apart, at most 0.13 m in radius: robots never
    touch); the ball rolling to and fro. Everything stays in view.
    """
    rng = np.random.default_rng(seed)
    w, h = camera.size_px
    placed: list[np.ndarray] = []
    for _ in range(2 * n_per_team + 1):
        while True:
            uv = rng.uniform([0.15 * w, 0.15 * h], [0.85 * w, 0.85 * h])
            xy = camera.image_to_field(uv[None], height_m)[0]
            if all(np.hypot(*(xy - q)) > 0.55 for q in placed):
                break
        placed.append(xy)
    radius = rng.uniform(0.08, 0.13, len(placed))
    speed = rng.uniform(0.5, 1.5, len(placed))
    phase = rng.uniform(-math.pi, math.pi, len(placed))
    heading = rng.uniform(-math.pi, math.pi, len(placed))
    turn = rng.uniform(-3.0, 3.0, len(placed))
    teams = ["blue"] * n_per_team + ["yellow"] * n_per_team

    def at(t_ns: int) -> SimTruth:
        t = t_ns / 1e9
        robots = []
        for i, team in enumerate(teams):
            a = phase[i] + speed[i] / radius[i] * t
            robots.append(TruthRobot(
                team=team, robot_id=i % n_per_team,
                x_m=float(placed[i][0] + radius[i] * math.cos(a)),
                y_m=float(placed[i][1] + radius[i] * math.sin(a)),
                theta_rad=float(heading[i] + turn[i] * t),
                vx_mps=float(-speed[i] * math.sin(a)), vy_mps=float(speed[i] * math.cos(a)),
                omega_radps=float(turn[i])))
        s = 0.15 * math.sin(4.0 * t)
        ball = TruthBall(x_m=float(placed[-1][0] + s), y_m=float(placed[-1][1]), z_m=0.0,
                         vx_mps=float(0.6 * math.cos(4.0 * t)), vy_mps=0.0)
        return SimTruth(t_ns=t_ns, robots=tuple(robots), ball=ball)
    return at


def _floor(table, image: np.ndarray) -> int:
    """The primitives alone: LUT bitmasks, AND, and outer contours of every blob class."""
    b, g, r = cv2.split(image)
    t = table.tables
    bits = cv2.bitwise_and(cv2.LUT(b, t[0]), cv2.LUT(g, t[1]))
    cv2.bitwise_and(bits, cv2.LUT(r, t[2]), dst=bits)
    n = 0
    for name in BLOB_CLASSES:
        contours, _ = cv2.findContours(table.mask(bits, name), cv2.RETR_EXTERNAL,
                                       cv2.CHAIN_APPROX_SIMPLE)
        n += len(contours)
    return n


def _median_ms(times: list[float]) -> float:
    return float(np.median(times) * 1e3)


def bench_size(width_px: int, height_px: int, frames: int, full_scan_every: int,
               seed: int = 0) -> dict:
    geometry = field("B")
    cfg = SimCameraConfig(width_px=width_px, height_px=height_px)
    camera = overhead_rig(geometry, cfg)[0]
    height = RobotConfig().height_m
    renderer = CameraRenderer(camera, geometry, cfg, robot_height_m=height, seed=seed)
    scene = moving_scene(camera, 11, seed, height)
    period = cfg.frame_period_ns()
    rng = np.random.default_rng(seed)
    images = [renderer.render(scene(k * period), rng=rng).image for k in range(frames)]
    heights = ObjectHeights({"blue": height, "yellow": height}, BallConfig().radius_m)
    full = Detector(DetectorConfig(windows=False), camera, heights, geometry=geometry)
    win = Detector(DetectorConfig(windows=True, full_scan_every=full_scan_every), camera,
                   heights, geometry=geometry)
    full.detect(images[0], 0)  # lighting and tables built before timing
    floor_t, full_t, win_t, found_full, found_win, balls = [], [], [], [], [], []
    cpu = {"floor": [], "full": [], "windows": []}
    for k, img in enumerate(images):
        c0, t0 = time.thread_time(), time.perf_counter()
        _floor(full._table, img)
        c1, t1 = time.thread_time(), time.perf_counter()
        out_full = full.detect(img, k * period, k)
        c2, t2 = time.thread_time(), time.perf_counter()
        out_win = win.detect(img, k * period, k)
        c3, t3 = time.thread_time(), time.perf_counter()
        floor_t.append(t1 - t0)
        full_t.append(t2 - t1)
        win_t.append(t3 - t2)
        for key, dt in (("floor", c1 - c0), ("full", c2 - c1), ("windows", c3 - c2)):
            cpu[key].append(dt)
        found_full.append(len(out_full.robots))
        found_win.append(len(out_win.robots))
        balls.append(len(out_win.balls))
    floor_ms, full_ms, win_ms = _median_ms(floor_t), _median_ms(full_t), _median_ms(win_t)
    return {
        "frames": frames, "robots": 22,
        "floor_ms": floor_ms, "full_ms": full_ms, "windows_ms": win_ms,
        "full_over_floor": full_ms / floor_ms, "full_over_windows": full_ms / win_ms,
        "cpu_ms": {key: _median_ms(v) for key, v in cpu.items()},
        "cpu_full_over_floor": _median_ms(cpu["full"]) / _median_ms(cpu["floor"]),
        "cpu_full_over_windows": _median_ms(cpu["full"]) / _median_ms(cpu["windows"]),
        "full_p90_ms": float(np.percentile(full_t, 90) * 1e3),
        "windows_p90_ms": float(np.percentile(win_t, 90) * 1e3),
        "robots_found_full": float(np.mean(found_full)),
        "robots_found_windows": float(np.mean(found_win)),
        "balls_found_windows": float(np.mean(balls)),
        "full_scans_in_windows_mode": win.full_scans,
    }


def run(frames: int = 60, full_scan_every: int = 10, quick: bool = False) -> dict:
    """ms per frame at both sizes: floor, full-frame and tracking windows, and their ratios."""
    if quick:
        frames = 6
    cv2.setNumThreads(1)
    out: dict = {"bench": "vision", "full_scan_every": full_scan_every,
                 "opencv_threads": 1, "goal": {"full_over_floor_max": 1.3,
                                               "full_over_windows_min_1920x1200": 3.0}}
    for w, h in SIZES:
        out[f"{w}x{h}"] = bench_size(w, h, frames, full_scan_every)
    return out
