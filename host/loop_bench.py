"""``smallsize bench loop``: one camera frame in → every wheel packet of that frame out.

Frames are the vision bench's (``host.vision_bench``: one camera of the default rig 4 m above
division B, 11 v 11 robots and the ball moving at match speeds, rendered before any timing), at
780x580 and 1920x1200. Our team is the 11 blue robots (division A's team size), each with a pose
goal, so every frame the planner plans all 11 and the radio packs 11 wheel packets.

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
  frame (median and p99), the glue's share: messages, bus hops, node bookkeeping.
- ``processes``: each stage in its own process on loopback (``smallsize vision --source bus``,
  ``tracker``, ``planner``, ``radio``), frames published as ``CameraFrame`` (raw BGR) on
  ``{field}/camera/0/frame`` by this process, one frame in flight at a time; latency from the
  publish to the arrival here of the last of the 11 packets sent for the first planner tick that
  had the frame's world. The planner process ticks at ``planner.tick_hz`` on its own clock, so up
  to one period of waiting is part of that figure (``planner_period_ms``).

Tracking mode: windowed frames and full-scan frames are reported apart (``windowed`` and
``full_scan``) as well as together; the goal is stated for the windowed frames with the full
scans spread (one in ``full_scan_every``), which the p99 of all frames cannot show when one
frame in ten is a full scan.
"""

from __future__ import annotations

import contextlib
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
from core.bus import Bus, BusConfig, free_tcp_port
from core.camera import Calibration, calibration_toml
from core.geometry import field
from core.keys import FieldKeys, TeamKeys
from core.msgs import CameraFrame, DetectionFrame, MotionGoal, PoseGoal, RobotCommand
from host.runtime import embedded_ready
from host.vision_bench import SIZES, moving_scene
from planner.config import PlannerConfig
from planner.node import PlannerNode
from radio.config import RadioConfig
from radio.node import RadioNode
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
    object it stands in for."""

    def __init__(self, target: object, methods: tuple[str, ...], total: list[int]) -> None:
        self._target = target
        self._total = total
        for name in methods:
            setattr(self, name, self._timed(getattr(target, name)))

    def _timed(self, fn: Callable) -> Callable:
        def run(*args, **kwargs):
            c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
            try:
                return fn(*args, **kwargs)
            finally:
                self._total[0] += time.perf_counter_ns() - t0
                self._total[1] += time.thread_time_ns() - c0
        return run

    def __getattr__(self, name: str):
        return getattr(self._target, name)


def _scene(width_px: int, height_px: int, frames: int, seed: int):
    geometry = field("B")
    cfg = SimCameraConfig(width_px=width_px, height_px=height_px)
    camera = overhead_rig(geometry, cfg)[0]
    renderer = CameraRenderer(camera, geometry, cfg, robot_height_m=ROBOT_HEIGHT_M, seed=seed)
    scene = moving_scene(camera, ROBOTS, seed, ROBOT_HEIGHT_M)
    period = cfg.frame_period_ns()
    rng = np.random.default_rng(seed)
    truths = [scene((k + 1) * period) for k in range(frames)]
    images = [renderer.render(t, rng=rng).image for t in truths]
    return camera, period, truths, images


def _goals(truth) -> list[MotionGoal]:
    """A pose goal 0.5 m ahead of each of our robots (so each is planned every tick)."""
    out = []
    for r in truth.robots:
        if r.team == TEAM:
            out.append(MotionGoal(t_ns=0, robot_id=r.robot_id, target=PoseGoal(
                x_m=r.x_m + 0.5, y_m=r.y_m, theta_rad=0.0)))
    return out


def _pct(values, q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def _summary(ms: np.ndarray) -> dict:
    return {"frames": len(ms), "p50_ms": _pct(ms, 50), "p99_ms": _pct(ms, 99),
            "max_ms": float(ms.max()) if len(ms) else None}


def bench_in_process(camera, period_ns: int, truths, images, full_scan_every: int) -> dict:
    """The in-process chain on the frames, the floor timed inside it (see the module doc)."""
    geometry_a = field("A")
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
        planner = PlannerNode(bus, PlannerConfig(), robots, TEAM, geometry_a, field_keys,
                              team_keys)
        planner.motion = _Timer(planner.motion, ("tick",), costs["planner"])
        radio = RadioNode(bus, TEAM, robots, RadioConfig(), field_keys, team_keys)
        radio.writer = _Timer(radio.writer, ("pack",), costs["radio"])
        wheels = _Timer(radio, ("_wheels",), costs["radio"])
        radio._wheels = wheels._wheels
        for goal in _goals(truths[0]):
            bus.publish(team_keys.goal(goal.robot_id), goal)
        bus.settle()
        embedded_ready()        # as the embedded stack does before its loop
        loop_ns, floor_ns, stage_ns, full = [], [], {k: [] for k in costs}, []
        loop_cpu, floor_cpu, stage_cpu = [], [], {k: [] for k in costs}
        sent0 = radio.packets_sent
        for k, (truth, image) in enumerate(zip(truths, images, strict=True)):
            t = truth.t_ns
            scans = detector.full_scans
            for c in costs.values():
                c[:] = (0, 0)
            frames.push(RenderedFrame(0, k, t, image, f"frame {k}"))
            c0, t0 = time.process_time_ns(), time.perf_counter_ns()
            vision.tick(t)
            bus.settle()
            tracker.tick(t)
            bus.settle()
            planner.tick(t)
            bus.settle()
            radio.tick(t)
            loop_ns.append(time.perf_counter_ns() - t0)
            loop_cpu.append(time.process_time_ns() - c0)
            floor_ns.append(sum(c[0] for c in costs.values()))
            floor_cpu.append(sum(c[1] for c in costs.values()))
            for name, c in costs.items():
                stage_ns[name].append(c[0])
                stage_cpu[name].append(c[1])
            full.append(detector.full_scans != scans)
        packets = radio.packets_sent - sent0
        planned = 0 if planner.last is None else int(np.sum(planner.last.body.any(axis=1)))
        seen = len(tracker.tracker.world().robots)
    loop = np.array(loop_ns[1:]) / 1e6      # the first frame builds tables and plans afresh
    floor = np.array(floor_ns[1:]) / 1e6
    full_scan = np.array(full[1:])
    ratio = loop / floor
    cpu_loop, cpu_floor = np.array(loop_cpu[1:]) / 1e6, np.array(floor_cpu[1:]) / 1e6
    out = {"all": _summary(loop), "windowed": _summary(loop[~full_scan]),
           "full_scan": _summary(loop[full_scan]),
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
                   "over_floor_p50": float(np.median(cpu_loop / cpu_floor))},
           "packets_per_frame": packets / len(truths), "robots_tracked": seen,
           "robots_moving_in_last_plan": planned}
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


def bench_processes(camera, period_ns: int, truths, images, timeout_s: float = 60.0) -> dict:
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
        goals = _goals(truths[0])
        width, height = camera.size_px

        def send(k: int) -> int:
            t = time.monotonic_ns()
            bus.publish(field_keys.camera_frame(0), CameraFrame(
                camera_id=0, frame_number=k, t_capture_ns=t, width_px=width, height_px=height,
                encoding="bgr8", data=images[k % len(images)].tobytes()))
            return t

        # warm up: until a frame goes all the way (every process up and joined)
        deadline = time.monotonic() + timeout_s
        k = 0
        while True:
            for goal in goals:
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
            "frame_transport": "CameraFrame bgr8 over Zenoh loopback"}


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
        print(f"bench loop: rendering {frames} frames at {name}", file=sys.stderr, flush=True)
        camera, period, truths, images = _scene(w, h, frames, seed)
        res = {"in_process": bench_in_process(camera, period, truths, images, full_scan_every)}
        if processes:
            print(f"bench loop: {name} with each stage in its own process", file=sys.stderr,
                  flush=True)
            res["processes"] = bench_processes(camera, period, truths, images)
        ip = res["in_process"]
        p99 = ip["windowed"]["p99_ms"]
        res["goal_p99_met"] = p99 is not None and p99 <= GOAL[name]["p99_ms"]
        res["goal_over_floor_met"] = ip["over_floor_p50"] <= GOAL["over_floor_max"]
        out[name] = res
    out["goal_met"] = all(out[f"{w}x{h}"][k] for w, h in SIZES
                          for k in ("goal_p99_met", "goal_over_floor_met"))
    return out
