"""``smallsize bench loop``: one camera frame in → every wheel packet of that frame out.

Frames are rendered at 780x580 and 1920x1200 by the vision bench's camera (one camera of the
default rig 4 m above division B) over a game scene (``GameScene``): 11 v 11 robots and the ball
in its view. Our team is the 11 blue robots (division A's team size), each with the pose goals
the scene's play gives it, so every frame the planner plans all 11 and the radio packs 11 wheel
packets. The in-process loop is closed: each frame is made and rendered after the previous
frame's packets, outside the timed span, with our robots moved by those packets (decoded as the
firmware does, wheels → body velocity, on the planner's kinematic plant with its command-latency
prior); the opponents are driven by the scene's planner.

- ``in_process``: the real nodes on one bus session, as the embedded stack runs them: the vision
  node (detector with tracking windows: a full scan every ``full_scan_every`` frames and whenever
  something is lost) → detections on the bus → tracker node → world on the bus → planner node →
  commands on the bus → radio node → 11 wheel packets put. ``loop_ms`` runs from the frame handed
  to vision to the radio's last put returning, ``Bus.settle`` between stages (each stage sees what
  the one before published, as in lock-step).
- ``floor``: the stages' own benchmark costs, measured in the same run on the same inputs: the
  detector's ``detect`` (``bench vision``), the tracker's ``queue_frame`` + ``process`` +
  ``world``, the planner's ``MotionPlanner.tick`` (``bench planner``), and the radio's wheel
  conversion and packet packing (``bench radio``'s codec). They are timed around those calls
  inside the loop's own run, so nothing is computed twice; ``over_floor`` is loop / floor per
  frame (median and p99), the glue's share: messages, bus hops, node bookkeeping; the timers
  around the stage calls are in the glue too (a match has none): ``cpu.bench_timers`` says how
  much, measured in the run.
- ``tail``: the slowest windowed frames (CPU), each with its stages' CPU, the glue and what the
  planner's tick did (new goals, detour candidates, plans kept, the avoider's escape search),
  and the windowed frames with an escape search apart from the others.
- ``processes``: each stage in its own process on loopback (``smallsize vision --source bus``,
  ``tracker``, ``planner``, ``radio``), open loop: the frames the in-process loop saw, replayed
  (the processes run on their own clocks, so their packets cannot drive the scene's time
  without a lock-step the layout does not have), published as ``CameraFrame`` (raw BGR) on
  ``{field}/camera/0/frame`` by this process, one frame in flight at a time; latency from the
  publish to the arrival here of the last of the 11 packets sent for the first planner tick that
  had the frame's world. The planner process ticks at ``planner.tick_hz`` on its own clock, so up
  to one period of waiting is part of that figure (``planner_period_ms``).

Tracking mode: windowed frames and frames with full-frame work are reported apart as well as
together (``all``): ``full_scan`` (one in ``full_scan_every`` and after a loss; the detector
measures the lighting only on a full scan, so no windowed frame carries whole-frame work) and
``windowed``. The goal is stated for the
windowed frames with the full-frame work spread, which the p99 of all frames cannot show when
one frame in ten is a full scan.

Scene (``GameScene``): both teams' 11 robots driving to goals as in open play on the kinematic
plant, inside one camera's view; see its docstring. ``start_state_cm``: how far the planner's
start state (its last plan's reference) and the tracker's prediction were from our robots' true
positions at the planner's effective instant. What the
lock-step stacks run after the radio's tick (``host.stack.after_packets``: the plans for viewers,
the tracker's intake of the commands just sent, the radio's of the telemetry) runs after the
loop's frame here too (``cpu.after_packets_ms``, not part of the loop).
"""

from __future__ import annotations

import contextlib
import gc
import inspect
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import msgspec
import numpy as np

from control.config import RobotConfig
from control.kinematics import WheelLayout
from core.bus import Bus, BusConfig, free_tcp_port
from core.camera import Calibration, SslCamera, calibration_toml
from core.clock import NS_PER_S
from core.geometry import field
from core.keys import FieldKeys, TeamKeys
from core.msgs import (
    CameraFrame,
    DetectionFrame,
    MotionGoal,
    PoseGoal,
    RefCommand,
    RobotCommand,
    SimTruth,
    TruthBall,
    TruthRobot,
)
from core.packet import decode_wheels
from host.runtime import embedded_ready
from host.stack import after_packets
from host.vision_bench import SIZES
from planner.config import PlannerConfig
from planner.motion import Goals, MotionPlanner, build_obstacles
from planner.node import PlannerNode
from planner.plant import KinematicPlant
from planner.rules import robot_rules
from radio.config import RadioConfig
from radio.node import RadioNode, load_key
from sim.camera import CameraRenderer, SimCameraConfig, overhead_rig
from sim.config import BallConfig
from sim.frames import LocalFrames, RenderedFrame
from vision.detector import DetectorConfig, ObjectHeights
from vision.node import TrackerNode, VisionNode
from vision.tracker import TrackerConfig

ROBOTS = 11
TEAM = "blue"
ROBOT_HEIGHT_M = RobotConfig().height_m
BALL_HEIGHT_M = BallConfig().radius_m     # the ball's centre, one radius above the carpet
GOAL = {"780x580": {"p99_ms": 5.0}, "1920x1200": {"p99_ms": 12.0}, "over_floor_max": 1.5}
REPO = Path(__file__).resolve().parents[1]


class _Timer:
    """Sums the wall and CPU time (``total[0]``, ``total[1]``) of calls to chosen methods of an
    object it stands in for; ``calls`` counts the timed calls of every ``_Timer``."""

    calls = 0

    def __init__(self, target: object, methods: tuple[str, ...], total: list[int]) -> None:
        self._target = target
        self._total = total
        for name in methods:
            setattr(self, name, self._timed(getattr(target, name)))

    def _timed(self, fn: Callable) -> Callable:
        def run(*args, **kwargs):
            _Timer.calls += 1
            c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
            try:
                return fn(*args, **kwargs)
            finally:
                self._total[0] += time.perf_counter_ns() - t0
                self._total[1] += time.thread_time_ns() - c0
        return run

    def __getattr__(self, name: str):
        value = getattr(self._target, name)
        if inspect.ismethod(value):     # kept: later calls skip this lookup (the bench's own cost)
            setattr(self, name, value)
        return value


class _Collections:
    """The garbage collections that fall inside timed frames (``frame`` set): how many of each
    generation, in how many frames, and their CPU time (``gc.callbacks``)."""

    def __init__(self) -> None:
        self.frame: int | None = None
        self.count = [0, 0, 0]
        self.frames: set[int] = set()
        self.cpu_ns = 0
        self._start = 0
        gc.callbacks.append(self._note)

    def _note(self, phase: str, info: dict) -> None:
        if self.frame is None:
            return
        if phase == "start":
            self._start = time.thread_time_ns()
            return
        self.count[info["generation"]] += 1
        self.frames.add(self.frame)
        self.cpu_ns += time.thread_time_ns() - self._start

    def close(self) -> None:
        gc.callbacks.remove(self._note)

    def summary(self) -> dict:
        return {"by_generation": list(self.count), "frames_hit": len(self.frames),
                "cpu_ms": self.cpu_ns / 1e6}


def _timer_cost_us(calls: int = 2000) -> float:
    """CPU µs that one timed call adds to the loop beyond the call itself (the bench's own
    instrumentation, measured on a method that does nothing)."""
    class Nothing:
        def call(self) -> None:
            pass

    bare, timed = Nothing(), _Timer(Nothing(), ("call",), [0, 0])
    out = []
    for target in (bare, timed):
        c0 = time.process_time_ns()
        for _ in range(calls):
            target.call()
        out.append(time.process_time_ns() - c0)
    return max(0.0, (out[1] - out[0]) / calls / 1e3)


def _view_box(camera, height_m: float, margin: float) -> np.ndarray:
    """(x0, x1, y0, y1) m: the field at ``height_m`` that the image shows with ``margin`` of its
    width and height left off each side (the camera looks straight down)."""
    w, h = camera.size_px
    uv = np.array([[margin * w, margin * h], [(1 - margin) * w, (1 - margin) * h]])
    xy = camera.image_to_field(uv, height_m)
    return np.array([xy[:, 0].min(), xy[:, 0].max(), xy[:, 1].min(), xy[:, 1].max()])


class GameScene:
    """Both teams' 11 robots playing in one camera's view; our team closes the loop.

    Every robot drives to goals as a match's play layer gives them: a new one every 1–3 s
    (``hold_s``, drawn per goal), a random point of the view outside the defense areas at least
    ``spacing_m`` from every other robot's goal, a random heading. Both teams are
    ``planner.plant.KinematicPlant`` robots (the planner's actuator lag and command-latency
    prior, ``feedback.actuator_tau_s`` and ``latency.radio_latency_s``). Our (blue) robots move
    by the commands the caller sends (``command``: the loop's own wheel packets), so the loop
    plans from states its own plans led to, as in a match. The opponents are driven by the
    stack's own ``MotionPlanner`` (avoidance on, avoiding everyone), ticked at every frame. The
    camera looks down at the field's centre; ``view`` is a field whose lines are its view
    (``view_margin`` of the image left off each side), the field both teams' planners are
    given, so that their boundary keeps every robot in the image. The ball rolls across the
    view and back at 1 m/s.

    ``advance`` makes the next frame: ``truths[k]`` is the state at frame ``k``, ``goals[k]``
    the blue goals given just before it (all 11 at frame 0). The goals depend on time alone, so
    a seed gives the same goals whatever our robots do.
    """

    def __init__(self, camera, period_ns: int, seed: int, spacing_m: float = 0.5,
                 hold_s: tuple[float, float] = (1.0, 3.0), view_margin: float = 0.08) -> None:
        self.cfg = cfg = PlannerConfig()
        self.period_ns = period_ns
        self.spacing_m, self.hold_s = spacing_m, hold_s
        self._rng = rng = np.random.default_rng(seed)
        box = _view_box(camera, ROBOT_HEIGHT_M, view_margin)
        self.half = half = np.minimum(-box[[0, 2]], box[[1, 3]])   # the view about the centre
        if not (half > 0).all():
            raise ValueError("GameScene: the camera does not look at the field's centre")
        self.box = np.array([-half[0], half[0], -half[1], half[1]])
        # the planners' field: the view (no boundary beyond it, goals and defense areas marks)
        self.view = msgspec.structs.replace(field("A"), length_m=2 * half[0],
                                            width_m=2 * half[1], boundary_m=0.0,
                                            boundary_behind_goal_m=0.0, goal_width_m=0.01,
                                            goal_depth_m=0.01, defense_width_m=0.01,
                                            defense_depth_m=0.01)
        self._inner = RobotConfig().radius_m + cfg.avoid.boundary_margin_m + 0.1
        n = ROBOTS
        start: list[np.ndarray] = []
        for _ in range(2 * n):
            start.append(self._draw(start))
        goal_xy: list[np.ndarray] = []
        for _ in range(2 * n):
            goal_xy.append(self._draw(goal_xy))
        self._goal = np.column_stack([goal_xy, rng.uniform(-math.pi, math.pi, 2 * n)])
        self._due_ns = np.zeros(2 * n, np.int64)
        self._opponents = MotionPlanner(cfg, dict.fromkeys(range(n), RobotConfig()))
        self._plants = [KinematicPlant(np.column_stack([start[k * n:(k + 1) * n],
                                                        rng.uniform(-math.pi, math.pi, n)]),
                                       tau_s=cfg.feedback.actuator_tau_s,
                                       cmd_delay_s=cfg.latency.radio_latency_s,
                                       vision_delay_s=0.0, dt_s=0.002) for k in range(2)]
        self._rules = robot_rules(RefCommand.FORCE_START, "yellow", list(range(n)), 0,
                                  rules=cfg.rules, limits=cfg.limits,
                                  defense_margin_m=cfg.avoid.defense_margin_m)
        self.truths: list[SimTruth] = []
        self.goals: list[list[MotionGoal]] = []
        self.goal_changes = 0                   # new blue goals after frame 0

    def _draw(self, others) -> np.ndarray:
        """A point of the view at least ``spacing_m`` from each of ``others``."""
        for _ in range(100_000):
            p = self._rng.uniform(self._inner - self.half, self.half - self._inner)
            if all(math.hypot(*(p - q)) >= self.spacing_m for q in others):
                return p
        raise ValueError(f"GameScene: no room in the {2 * self.half[0]:.1f} x "
                         f"{2 * self.half[1]:.1f} m view for {len(others) + 1} goals "
                         f"{self.spacing_m} m apart")

    def command(self, t_ns: int, body) -> None:
        """Our robots' body velocities (11, 3), robot frame, sent at ``t_ns``; each applies one
        command latency later and holds until the next."""
        self._plants[0].send(t_ns, body)

    def advance(self) -> SimTruth:
        """The next frame's state: both plants run to its instant, the play layer's new goals
        are drawn (``goals``), the opponents' planner ticks on the true state."""
        k, n, goal = len(self.truths), ROBOTS, self._goal
        t = (k + 1) * self.period_ns
        for p in self._plants:
            p.run_until(t)
        pose = [p.pose.copy() for p in self._plants]
        vel = [p.field_velocity() for p in self._plants]
        given = []
        for i in np.flatnonzero(self._due_ns <= t):
            if k:
                goal[i, :2] = self._draw([q for j, q in enumerate(goal[:, :2]) if j != i])
                goal[i, 2] = self._rng.uniform(-math.pi, math.pi)
            self._due_ns[i] = t + int(self._rng.uniform(*self.hold_s) * NS_PER_S)
            if i < n:
                self.goal_changes += k > 0
                given.append(MotionGoal(t_ns=t, robot_id=int(i), target=PoseGoal(
                    x_m=float(goal[i, 0]), y_m=float(goal[i, 1]), theta_rad=float(goal[i, 2]))))
        self.goals.append(given)
        obstacles = build_obstacles(self.cfg, self.view, 1, self._rules, pose[1], vel[1],
                                    np.ones(n, bool), pose[0][:, :2], vel[0][:, :2])
        res = self._opponents.tick(t, t, pose[1], vel[1], np.ones(n, bool),
                                   Goals.poses(goal[n:]), self._rules, obstacles)
        self._plants[1].send(t, res.body)
        robots = []
        for team, name in enumerate(("blue", "yellow")):
            xy = pose[team]
            robots += [TruthRobot(team=name, robot_id=r, x_m=float(xy[r, 0]),
                                  y_m=float(xy[r, 1]), theta_rad=float(xy[r, 2]),
                                  vx_mps=float(vel[team][r, 0]), vy_mps=float(vel[team][r, 1]),
                                  omega_radps=float(vel[team][r, 2])) for r in range(n)]
        span = 2 * self.half[0] - 2 * self._inner
        s = (t / NS_PER_S) % (2 * span)
        x0 = self._inner - self.half[0]
        truth = SimTruth(t_ns=t, robots=tuple(robots), ball=TruthBall(
            x_m=float(x0 + (s if s <= span else 2 * span - s)), y_m=0.0,
            z_m=0.0, vx_mps=1.0 if s <= span else -1.0, vy_mps=0.0))
        self.truths.append(truth)
        return truth

    def describe(self) -> dict:
        """What the scene is, with its measured speeds and crowding (for the bench's JSON)."""
        xy = np.array([[(r.x_m, r.y_m) for r in t.robots] for t in self.truths])
        v = np.array([[(r.vx_mps, r.vy_mps) for r in t.robots] for t in self.truths])
        speed = np.hypot(v[..., 0], v[..., 1])
        gap = np.hypot(*np.moveaxis(xy[:, :, None] - xy[:, None], -1, 0))
        gap[:, np.arange(gap.shape[1]), np.arange(gap.shape[1])] = np.inf
        x0, x1, y0, y1 = self.box
        return {"name": "game: 11 v 11 driving to goals in one camera's view (GameScene)",
                "view_m": [round(x1 - x0, 2), round(y1 - y0, 2)],
                "speed_p50_mps": float(np.median(speed)),
                "speed_p90_mps": float(np.percentile(speed, 90)),
                "nearest_robot_p50_m": float(np.median(gap.min(axis=2)))}


def _over_centre(camera: SslCamera) -> SslCamera:
    """``camera`` moved over the field's centre: same height, lens and yaw."""
    t = -camera.rotation @ np.array([0.0, 0.0, camera.position_m[2]]) * 1000.0
    return SslCamera(**{**camera.to_ssl(), **dict(zip(("tx", "ty", "tz"), t.tolist(),
                                                      strict=True))})


def _scene(width_px: int, height_px: int, seed: int, **scene_args):
    """Camera 0 of the rig at this size moved over the field's centre, its frame period, a
    ``GameScene`` in its view and the scene's renderer (``render(truth) -> image``, noise drawn
    from ``seed``)."""
    geometry = field("B")
    cfg = SimCameraConfig(width_px=width_px, height_px=height_px)
    camera = _over_centre(overhead_rig(geometry, cfg)[0])
    renderer = CameraRenderer(camera, geometry, cfg, robot_height_m=ROBOT_HEIGHT_M, seed=seed)
    period = cfg.frame_period_ns()
    rng = np.random.default_rng(seed)
    scene = GameScene(camera, period, seed, **scene_args)
    return camera, period, scene, lambda truth: renderer.render(truth, rng=rng).image


def _pct(values, q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def _summary(ms: np.ndarray) -> dict:
    return {"frames": len(ms), "p50_ms": _pct(ms, 50), "p99_ms": _pct(ms, 99),
            "max_ms": float(ms.max()) if len(ms) else None}


def bench_in_process(camera, period_ns: int, scene: GameScene, render: Callable,
                     frames_n: int, full_scan_every: int) -> tuple[dict, list[np.ndarray]]:
    """The in-process chain closed over ``scene`` for ``frames_n`` frames, the floor timed
    inside it (see the module doc); returns the figures and the frames it saw."""
    field_keys, team_keys = FieldKeys(), TeamKeys(TEAM)
    robots = dict.fromkeys(range(ROBOTS), RobotConfig())
    heights = ObjectHeights({"blue": ROBOT_HEIGHT_M, "yellow": ROBOT_HEIGHT_M}, BALL_HEIGHT_M)
    costs = {name: [0, 0] for name in ("vision", "tracker", "planner", "radio")}
    with Bus(BusConfig(), identity="bench") as bus:
        frames = LocalFrames()
        vision = VisionNode(bus, frames, {0: camera}, heights,
                            DetectorConfig(windows=True, full_scan_every=full_scan_every),
                            "default", field("B"), field_keys)
        detector = vision.detector(0)
        vision.detectors[0] = _Timer(detector, ("detect",), costs["vision"])
        tracker = TrackerNode(bus, team_keys, TrackerConfig(), field_keys)
        tracker.tracker = _Timer(tracker.tracker, ("queue_frame", "process", "world"),
                                 costs["tracker"])
        planner = PlannerNode(bus, PlannerConfig(), robots, TEAM, scene.view, field_keys,
                              team_keys)
        planner.motion = _Timer(planner.motion, ("tick",), costs["planner"])
        escape_ns = [0, 0]          # inside the planner's tick: the avoider's escape search
        avoider = planner.motion.avoider
        if hasattr(avoider, "_escapes"):
            avoider._escapes = _Timer(avoider, ("_escapes",), escape_ns)._escapes
        radio = RadioNode(bus, TEAM, robots, RadioConfig(), field_keys, team_keys)
        radio.writer = _Timer(radio.writer, ("pack",), costs["radio"])
        sent: list[tuple[int, bytes]] = []      # this frame's packets, for our robots' motion
        pack = radio.writer.pack

        def keep(robot_id: int, *args, **kwargs) -> bytes:
            packet = pack(robot_id, *args, **kwargs)
            sent.append((robot_id, packet))
            return packet

        radio.writer.pack = keep
        key = load_key(RadioConfig(), TEAM)
        layout = WheelLayout.from_config(RobotConfig())
        body = np.zeros((ROBOTS, 3))            # what each robot's firmware is following
        images: list[np.ndarray] = []
        wheels = _Timer(radio, ("_wheels",), costs["radio"])
        radio._wheels = wheels._wheels
        embedded_ready()        # as the embedded stack does before its loop
        collections = _Collections()
        try:
            loop_ns, floor_ns, stage_ns, full = [], [], {k: [] for k in costs}, []
            loop_cpu, floor_cpu, stage_cpu = [], [], {k: [] for k in costs}
            after_cpu = []
            starts: list[tuple[int, np.ndarray, np.ndarray]] = []   # planner: t_eff, ref, pred
            ticks: list[dict] = []          # what the planner's tick did, frame by frame
            timed_calls = []                # the bench's timed calls inside each frame
            sent0 = radio.packets_sent
            for k in range(frames_n):
                truth = scene.advance()             # after the last frame's packets, untimed
                image = render(truth)
                images.append(image)
                t = truth.t_ns
                for goal in scene.goals[k]:         # the play layer's goals, before the frame
                    bus.publish(team_keys.goal(goal.robot_id), goal)
                bus.settle()
                scans = detector.full_scans
                for c in (*costs.values(), escape_ns):
                    c[:] = (0, 0)
                frames.push(RenderedFrame(0, k, t, image, f"frame {k}"))
                collections.frame = k or None      # frame 0 is left out of the figures
                calls0 = _Timer.calls
                c0, t0 = time.process_time_ns(), time.perf_counter_ns()
                vision.tick(t)
                bus.settle()
                tracker.tick(t, commands=False)
                bus.settle()
                planner.tick(t, plans=False)
                bus.settle()
                radio.tick(t, telemetry=False)
                loop_ns.append(time.perf_counter_ns() - t0)
                loop_cpu.append(time.process_time_ns() - c0)
                timed_calls.append(_Timer.calls - calls0)
                collections.frame = None
                c0 = time.thread_time_ns()
                for task in after_packets(tracker, planner, radio, period_ns, period_ns,
                                          period_ns):   # after the packets, as the stacks do
                    task.tick(t)
                bus.settle()
                after_cpu.append(time.thread_time_ns() - c0)
                for robot_id, packet in sent:       # the firmware: wheels → body velocity
                    wheels = decode_wheels(packet, key).wheel_speeds_radps
                    body[robot_id] = layout.body_velocity(wheels[:layout.n_wheels])[0]
                sent.clear()
                scene.command(t, body)
                floor_ns.append(sum(c[0] for c in costs.values()))
                floor_cpu.append(sum(c[1] for c in costs.values()))
                for name, c in costs.items():
                    stage_ns[name].append(c[0])
                    stage_cpu[name].append(c[1])
                full.append(detector.full_scans != scans)
                res = planner.last
                if res is not None:
                    starts.append((res.t_eff_ns, res.ref_pose[:, :2].copy(),
                                   res.pred_pose[:, :2].copy()))
                ticks.append({"goals_given": len(scene.goals[k]),
                              "candidates": 0 if res is None else int(res.candidates),
                              "plans_kept": 0 if res is None else int(res.held.sum()),
                              "detours": 0 if res is None else int(res.detour.sum()),
                              "escape_search_ms": escape_ns[1] / 1e6,
                              "gc": k in collections.frames})
        finally:
            collections.close()
        timer_us = _timer_cost_us()
        packets = radio.packets_sent - sent0
        planned = 0 if planner.last is None else int(np.sum(planner.last.body.any(axis=1)))
        seen = len(tracker.tracker.world().robots)
    loop = np.array(loop_ns[1:]) / 1e6      # the first frame builds tables and plans afresh
    floor = np.array(floor_ns[1:]) / 1e6
    full_scan = np.array(full[1:])          # full-frame work: reported apart from windowed
    ratio = loop / floor
    cpu_loop, cpu_floor = np.array(loop_cpu[1:]) / 1e6, np.array(floor_cpu[1:]) / 1e6
    out = {"scene": "closed loop: our robots move by this loop's wheel packets",
           "all": _summary(loop), "windowed": _summary(loop[~full_scan]),
           "full_scan": _summary(loop[full_scan]), "relights": detector.relights,
           "floor": {"all": _summary(floor), "windowed": _summary(floor[~full_scan]),
                     "full_scan": _summary(floor[full_scan])},
           "stages_p50_ms": {k: float(np.median(np.array(v[1:]) / 1e6))
                             for k, v in stage_ns.items()},
           "over_floor_p50": float(np.median(ratio)), "over_floor_p99": _pct(ratio, 99),
           "over_floor_windowed_p50": float(np.median(ratio[~full_scan])),
           "cpu": {"note": "loop: process CPU time (Zenoh's delivery threads included); floor: "
                           "the stage calls' thread CPU time",
                   "all": _summary(cpu_loop), "windowed": _summary(cpu_loop[~full_scan]),
                   "floor_windowed": _summary(cpu_floor[~full_scan]),
                   "stages_p50_ms": {k: float(np.median(np.array(v[1:]) / 1e6))
                                     for k, v in stage_cpu.items()},
                   "stages_windowed_p99_ms": {
                       k: _pct(np.array(v[1:])[~full_scan] / 1e6, 99)
                       for k, v in stage_cpu.items()},
                   "glue_windowed_ms": _summary((cpu_loop - cpu_floor)[~full_scan]),
                   "after_packets_ms": _summary(np.array(after_cpu[1:]) / 1e6),
                   "bench_timers": {
                       "note": "the bench's own timers around the stage calls, counted in the "
                               "loop and the glue (a match has none)",
                       "calls_per_frame_p50": float(np.median(timed_calls[1:])),
                       "us_per_call": timer_us,
                       "ms_per_frame_p50": float(np.median(timed_calls[1:])) * timer_us / 1e3},
                   "over_floor_p50": float(np.median(cpu_loop / cpu_floor))},
           "gc_in_loop": collections.summary(),
           "tail": _tail(cpu_loop, cpu_floor, full_scan,
                         {k: np.array(v[1:]) / 1e6 for k, v in stage_cpu.items()}, ticks[1:]),
           "start_state_cm": _start_errors(scene.truths, starts),
           "packets_per_frame": packets / len(images), "robots_tracked": seen,
           "robots_moving_in_last_plan": planned}
    return out, images


def _start_errors(truths: list[SimTruth], starts: list) -> dict:
    """How far (cm, p50/p90/p99 over robots and ticks) the planner's start state (its last
    plan's reference at the effective instant) and the tracker's prediction for that instant
    were from where our robots really were then (the truth between the two frames around it)."""
    t = np.array([tr.t_ns for tr in truths], float)
    xy = np.array([[(r.x_m, r.y_m) for r in tr.robots if r.team == TEAM] for tr in truths])
    ref, pred = [], []
    for t_eff, r, p in starts:
        if not t[0] <= t_eff <= t[-1]:
            continue
        true = np.array([[np.interp(t_eff, t, xy[:, i, d]) for d in (0, 1)]
                         for i in range(ROBOTS)])
        ref.append(np.hypot(*(r - true).T))
        pred.append(np.hypot(*(p - true).T))
    out = {}
    for name, err in (("reference", ref), ("prediction", pred)):
        cm = 100 * np.concatenate(err) if err else np.zeros(0)
        out[name] = {f"p{q}": _pct(cm, q) for q in (50, 90, 99)}
    return out


def _tail(loop, floor, full_scan, stages: dict, ticks: list[dict], slowest: int = 5) -> dict:
    """Where the windowed tail comes from: the ``slowest`` windowed frames (CPU) with each
    stage's CPU, the glue, and what the planner's tick did (new goals given before the frame,
    detour candidates solved, plans kept from the last tick, robots on a detour, the CPU of the
    avoider's escape search for robots starting inside an obstacle, a collection); and the
    windowed frames with and without an escape search."""
    win = np.flatnonzero(~full_scan)
    order = win[np.argsort(loop[win])[::-1][:slowest]]
    frames = [{"frame": int(i) + 1, "loop_ms": float(loop[i]),
               **{f"{k}_ms": float(v[i]) for k, v in stages.items()},
               "glue_ms": float(loop[i] - floor[i]), **ticks[i]} for i in order]
    escaped = np.array([t["escape_search_ms"] > 0 for t in ticks], bool)
    out = {"slowest_windowed_cpu": frames}
    for name, sel in (("with_escape_search", escaped), ("without_escape_search", ~escaped)):
        ms = loop[win][sel[win]]
        out[name] = {**_summary(ms), "planner_p50_ms": _pct(stages["planner"][win][sel[win]], 50)}
    return out


# --- each stage in its own process ------------------------------------------------------------

class _Arrivals:
    """What reaches this process from the stage processes, stamped on arrival (monotonic ns)."""

    def __init__(self, bus: Bus, field_keys: FieldKeys, team_keys: TeamKeys) -> None:
        self.lock = threading.Lock()
        self.detections: list[tuple[int, int]] = []        # (arrival, frame number)
        self.worlds: list[int] = []
        self.commands: list[tuple[int, int, int]] = []     # (arrival, robot id, t_ns)
        self.packets: list[tuple[int, int]] = []           # (arrival, robot id)
        bus.subscribe(field_keys.detection("*"), self._detection)
        bus.subscribe(team_keys.world, lambda k, p: self._add(self.worlds, time.monotonic_ns()))
        bus.subscribe(team_keys.command("*"), self._command)
        bus.subscribe(team_keys.wheels("*"), self._packet)

    def _add(self, where: list, item) -> None:
        with self.lock:
            where.append(item)

    def _detection(self, key: str, payload: bytes) -> None:
        t = time.monotonic_ns()
        frame = msgspec.msgpack.decode(payload, type=DetectionFrame)
        self._add(self.detections, (t, frame.frame_number))

    def _command(self, key: str, payload: bytes) -> None:
        t = time.monotonic_ns()
        cmd = msgspec.msgpack.decode(payload, type=RobotCommand)
        self._add(self.commands, (t, cmd.robot_id, cmd.t_ns))

    def _packet(self, key: str, payload: bytes) -> None:
        t = time.monotonic_ns()
        self._add(self.packets, (t, int(key.rsplit("/", 1)[-1])))

    def frame_out(self, t_sent: int, k: int, radio_ns: int) -> int | None:
        """When the last of the 11 packets of frame ``k`` (sent at ``t_sent``) arrived, or None
        while it has not: detection k, then the world after it, then the first planner tick at
        or after that world's arrival (a command's ``t_ns`` is its tick + ``radio_ns``), then
        each robot's first packet after its command of that tick."""
        with self.lock:
            det = next((t for t, n in self.detections if n == k and t >= t_sent), None)
            if det is None:
                return None
            world = next((t for t in self.worlds if t >= det), None)
            if world is None:
                return None
            ticks = sorted({c[2] - radio_ns for c in self.commands if c[2] - radio_ns >= world})
            if not ticks:
                return None
            cmd_rx = {rid: t for t, rid, t_ns in self.commands if t_ns - radio_ns == ticks[0]}
            if len(cmd_rx) < ROBOTS:
                return None
            last = 0
            for rid, t_cmd in cmd_rx.items():
                t_pkt = next((t for t, r in self.packets if r == rid and t >= t_cmd), None)
                if t_pkt is None:
                    return None
                last = max(last, t_pkt)
            return last


def _start(args: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    with open(log, "w") as fh:
        return subprocess.Popen([sys.executable, "-m", "host.cli", *args], stdout=fh,
                                stderr=subprocess.STDOUT, cwd=REPO, env=env)


def bench_processes(camera, period_ns: int, scene: GameScene, images,
                    timeout_s: float = 60.0) -> dict:
    """The four stages as processes on loopback, one frame in flight (see the module doc)."""
    field_keys, team_keys = FieldKeys(), TeamKeys(TEAM)
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    planner_cfg = PlannerConfig()
    radio_ns = round(planner_cfg.latency.radio_latency_s * 1e9)
    sets = ["--set", f'bus.connect=["{endpoint}"]', "--set", 'bus.listen=["tcp/127.0.0.1:0"]',
            "--set", "field.division=A", "--set",
            f"team.robot_ids=[{','.join(map(str, range(ROBOTS)))}]"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OPENCV_NUM_THREADS": "1"}
    latencies: list[float] = []
    lost = 0
    with tempfile.TemporaryDirectory(prefix="smallsize-bench-loop-") as tmp, \
            Bus(BusConfig(listen=(endpoint,)), identity="bench") as bus, \
            contextlib.ExitStack() as procs:
        cal = Path(tmp) / "camera.toml"
        cal.write_text(calibration_toml(Calibration({0: camera},
                                                    {"blue": ROBOT_HEIGHT_M,
                                                     "yellow": ROBOT_HEIGHT_M}, BALL_HEIGHT_M)))
        arrivals = _Arrivals(bus, field_keys, team_keys)
        started = []
        for name, args in (("vision", ["vision", "--source", "bus", "--calib", str(cal)]),
                           ("tracker", ["tracker"]), ("planner", ["planner"]),
                           ("radio", ["radio"])):
            p = _start([*args, *sets], env, Path(tmp) / f"{name}.log")
            started.append((name, p))
            procs.callback(_stop, p)
        width, height = camera.size_px

        def send(k: int) -> int:
            for goal in scene.goals[k % len(images)]:
                bus.publish(team_keys.goal(goal.robot_id), goal)
            t = time.monotonic_ns()
            bus.publish(field_keys.camera_frame(0), CameraFrame(
                camera_id=0, frame_number=k, t_capture_ns=t, width_px=width, height_px=height,
                encoding="bgr8", data=images[k % len(images)].tobytes()))
            return t

        # warm up: until a frame goes all the way (every process up and joined)
        deadline = time.monotonic() + timeout_s
        k = 0
        while True:
            for goal in scene.goals[0]:
                bus.publish(team_keys.goal(goal.robot_id), goal)
            t_sent = send(k)
            until = time.monotonic() + 1.0
            while time.monotonic() < until and arrivals.frame_out(t_sent, k, radio_ns) is None:
                time.sleep(0.002)
            if arrivals.frame_out(t_sent, k, radio_ns) is not None:
                break
            dead = [(n, p.returncode) for n, p in started if p.poll() is not None]
            if dead or time.monotonic() > deadline:
                logs = {n: (Path(tmp) / f"{n}.log").read_text()[-400:] for n, _ in started}
                raise RuntimeError(f"bench loop: the stage processes never passed a frame "
                                   f"(exited: {dead}); logs: {logs}")
            k += 1
        rng = np.random.default_rng(1)
        for _ in range(len(images)):
            k += 1
            time.sleep(float(rng.uniform(0.0, 0.02)))     # any phase of the planner's tick
            t_sent = send(k)
            until = time.monotonic() + 1.0
            done = None
            while time.monotonic() < until:
                done = arrivals.frame_out(t_sent, k, radio_ns)
                if done is not None:
                    break
                time.sleep(0.0005)
            if done is None:
                lost += 1
            else:
                latencies.append((done - t_sent) / 1e6)
    ms = np.array(latencies)
    return {**_summary(ms), "lost": lost,
            "planner_period_ms": 1000.0 / planner_cfg.tick_hz,
            "frame_transport": "CameraFrame bgr8 over Zenoh loopback",
            "scene": "open loop: the in-process run's frames replayed; these packets move "
                     "nothing"}


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def run(frames: int = 200, full_scan_every: int = 10, processes: bool = True,
        quick: bool = False, seed: int = 0) -> dict:
    """Frame-to-packets figures at both sizes, in-process against its floor and as processes."""
    if quick:
        frames = 12
    cv2.setNumThreads(1)
    out: dict = {"bench": "loop", "robots": ROBOTS, "full_scan_every": full_scan_every,
                 "opencv_threads": 1, "goal": GOAL}
    for w, h in SIZES:
        name = f"{w}x{h}"
        print(f"bench loop: {frames} frames at {name}, in-process", file=sys.stderr, flush=True)
        camera, period, scene, render = _scene(w, h, seed)
        in_process, images = bench_in_process(camera, period, scene, render, frames,
                                              full_scan_every)
        res = {"scene": {"goal_changes": scene.goal_changes, **scene.describe()},
               "in_process": in_process}
        if processes:
            print(f"bench loop: {name} with each stage in its own process", file=sys.stderr,
                  flush=True)
            res["processes"] = bench_processes(camera, period, scene, images)
        ip = res["in_process"]
        p99 = ip["windowed"]["p99_ms"]
        res["goal_p99_met"] = p99 is not None and p99 <= GOAL[name]["p99_ms"]
        res["goal_over_floor_met"] = ip["over_floor_p50"] <= GOAL["over_floor_max"]
        out[name] = res
    out["goal_met"] = all(out[f"{w}x{h}"][k] for w, h in SIZES
                          for k in ("goal_p99_met", "goal_over_floor_met"))
    return out
