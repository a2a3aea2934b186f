"""Real-time factor of the physics: 11 v 11 + ball at 1 ms with wheel dynamics and firmware PID.

Two scenes, each run on our sim and, when ``.peer-rsim`` exists at the repo root (docs/sim.md,
../shared/peers.md), on rSim in a subprocess for the peer ratio:

- ``field``: robots drive to random targets straight through each other (no avoidance);
- ``pileup``: four scrums of 5–6 robots, each chasing one point circling its centre, in which
  every robot pushes against others all run long.

Robots follow a proportional pose controller → inverse kinematics → wheel packets
(``core.packet``) delivered at ``radio_hz``, as the radio would. Rendering is off. In the same run
the time spent inside ``Space.step`` is measured (the library floor: pymunk alone on the same
bodies and contacts). Every figure is the median of ``repeats`` runs of the identical scene (ours
with both firmware arithmetics and rSim, interleaved, so background load hits all alike); as many
more runs with timers around the firmware and drive steps say where a step's time goes (the one
with the median total).
"""

from __future__ import annotations

import json
import math
import statistics
import subprocess
import time
from pathlib import Path

import msgspec
import numpy as np

from control.config import RobotConfig
from control.kinematics import WheelLayout
from core.geometry import field
from core.msgs import BallState
from core.packet import WheelPacket, encode_wheels
from sim.camera import bench_render
from sim.config import SimConfig
from sim.world import SimWorld

REPO = Path(__file__).resolve().parents[1]
PEER_PYTHON = REPO / ".peer-rsim" / "bin" / "python"
GAIN_PER_S = 3.0
MAX_SPEED_MPS = 2.5
MAX_TURN_RADPS = 4.0
MAX_ACCEL_MPS2 = 3.0       # the planner's default limits (planner/config.py LimitsConfig)
MAX_ALPHA_RADPS2 = 50.0
RETARGET_S = 2.0
SCENES = ("field", "pileup")
PILEUP_SPACING_M = 0.2     # four scrums, robots packed 2 cm apart around each centre, facing it,
PILEUP_ORBIT_M = 0.15      # chase their scrum's point circling the centre at this radius
PILEUP_ORBIT_RADPS = 1.0
PILEUP_RETARGET_S = 0.1
TOUCH_MARGIN_M = 0.01

# Runs under the peer's Python 3.10 with only robosim and numpy: the same scene on rSim.
_RSIM_SCRIPT = r"""
import json, math, sys, time
import numpy as np
import robosim
a = json.loads(sys.argv[1])
n = a["n"]
spawn = a["spawn"]
blue = [[p[0], p[1], math.degrees(p[2])] for p in spawn[:n]]
yellow = [[p[0], p[1], math.degrees(p[2])] for p in spawn[n:]]
sim = robosim.SSL(0 if a["division"] == "A" else 1, n, n, a["dt_ms"], [*a["ball"], 0.0, 0.0],
                  blue, yellow)
steps, every, retarget = a["steps"], a["every"], a["retarget"]
targets, headings = np.asarray(a["targets"]), np.asarray(a["headings"])
cmd = np.zeros((2 * n, 3))
acts = np.zeros((2 * n, 8))
t0, c0 = time.perf_counter(), time.process_time()
for k in range(steps):
    if k % every == 0:
        target, heading = targets[k // retarget], headings[k // retarget]
        st = np.asarray(sim.get_state())[5:].reshape(2 * n, 11)
        th = np.radians(st[:, 2])
        e = (target - st[:, :2]) * a["gain"]
        sp = np.hypot(e[:, 0], e[:, 1])
        e *= np.minimum(1.0, a["vmax"] / np.maximum(sp, 1e-9))[:, None]
        dth = (heading - th + math.pi) % (2 * math.pi) - math.pi
        turn = np.clip(a["gain"] * dth, -a["wmax"], a["wmax"])
        dv = e - cmd[:, :2]
        dn = np.hypot(dv[:, 0], dv[:, 1])
        cmd[:, :2] += dv * np.minimum(1.0, a["dv"] / np.maximum(dn, 1e-12))[:, None]
        cmd[:, 2] += np.clip(turn - cmd[:, 2], -a["dw"], a["dw"])
        c, s = np.cos(th), np.sin(th)
        acts[:, 1] = c * cmd[:, 0] + s * cmd[:, 1]
        acts[:, 2] = c * cmd[:, 1] - s * cmd[:, 0]
        acts[:, 3] = cmd[:, 2]
        actions = acts.tolist()
    sim.step(actions)
wall, cpu = time.perf_counter() - t0, time.process_time() - c0
print(json.dumps({"wall_s": wall, "cpu_s": cpu, "sim_s": steps * a["dt_ms"] / 1000}))
"""


class Scene:
    """Spawns and the target schedule of one bench run, shared by our sim and the peer.

    ``kind`` "field": a jittered grid per half, random targets and headings every
    ``RETARGET_S``. "pileup": four scrums (one per quarter of the field, 5–6 robots of both
    teams each, packed 2 cm apart), every robot driving at its scrum's point, which circles the
    scrum's centre (new target every ``PILEUP_RETARGET_S``), each keeping its heading to the
    centre: they push each other from the start. Four scrums rather than one of 22: a match's
    pile-ups are a few robots at the ball or in front of a goal.
    """

    def __init__(self, seconds: float, n: int, division: str, radio_hz: float, seed: int,
                 dt_s: float, kind: str = "field") -> None:
        if kind not in SCENES:
            raise ValueError(f"sim bench: scene must be one of {SCENES}, got {kind!r}")
        geo = field(division)
        rng = np.random.default_rng(seed)
        self.kind = kind
        self.n, self.division, self.dt_s, self.seed = n, division, dt_s, seed
        self.steps = round(seconds / dt_s)
        self.every = max(1, round(1.0 / (radio_hz * dt_s)))
        self.retarget = round(RETARGET_S / dt_s)
        periods = self.steps // self.retarget + 1
        hx, hy = geo.half_length_m, geo.half_width_m
        self.spawns = []
        self.ball_xy = (0.0, 0.0)
        if kind == "pileup":
            self.ball_xy = (0.0, 0.0)                          # between the scrums
            self.retarget = round(PILEUP_RETARGET_S / dt_s)
            periods = self.steps // self.retarget + 1
            centres = [(sx * hx / 2, sy * hy / 2) for sx in (-1, 1) for sy in (-1, 1)]
            size = math.ceil(2 * n / len(centres))
            side = math.ceil(math.sqrt(size))                  # each scrum a packed square
            cells = sorted(((i - (side - 1) / 2, j - (side - 1) / 2) for i in range(side)
                            for j in range(side)), key=lambda c: (math.hypot(*c), c))
            scrum = [j % len(centres) for j in range(2 * n)]   # blue first, teams mixed
            t = np.arange(periods) * PILEUP_RETARGET_S
            self.targets = np.zeros((periods, 2 * n, 2))
            for j in range(2 * n):
                team, i = ("blue", j) if j < n else ("yellow", j - n)
                cx, cy = cells[scrum[:j].count(scrum[j])]
                (x0, y0), phase = centres[scrum[j]], scrum[j] * math.pi / 2
                self.spawns.append((team, i, x0 + cx * PILEUP_SPACING_M,
                                    y0 + cy * PILEUP_SPACING_M,
                                    math.atan2(-cy, -cx) if cx or cy else 0.0))
                self.targets[:, j, 0] = x0 + PILEUP_ORBIT_M * np.cos(PILEUP_ORBIT_RADPS * t
                                                                      + phase)
                self.targets[:, j, 1] = y0 + PILEUP_ORBIT_M * np.sin(PILEUP_ORBIT_RADPS * t
                                                                      + phase)
            self.headings = np.broadcast_to([sp[4] for sp in self.spawns],
                                            (periods, 2 * n)).copy()
            return
        cols = math.ceil(math.sqrt(n))
        rows = math.ceil(n / cols)
        for team, side in (("blue", -1), ("yellow", 1)):       # jittered grid, no overlaps
            for i in range(n):
                x = side * (0.3 + (i % cols + 0.5) / cols * (hx - 0.6))
                y = ((i // cols + 0.5) / rows - 0.5) * 2 * (hy - 0.3)
                self.spawns.append((team, i, x + rng.uniform(-0.05, 0.05),
                                    y + rng.uniform(-0.05, 0.05),
                                    float(rng.uniform(-math.pi, math.pi))))
        self.targets = rng.uniform((-hx, -hy), (hx, hy), (periods, 2 * n, 2))
        self.headings = rng.uniform(-math.pi, math.pi, (periods, 2 * n))


def _commands(poses: np.ndarray, target: np.ndarray, heading: np.ndarray, cmd: np.ndarray,
              dt_s: float) -> np.ndarray:
    """Proportional pose control toward the targets, acceleration-limited like the planner:
    updates the field-frame command ``cmd`` (n, 3) in place, returns it in the robot frame."""
    th = poses[:, 2]
    e = (target - poses[:, :2]) * GAIN_PER_S
    sp = np.hypot(e[:, 0], e[:, 1])
    e *= np.minimum(1.0, MAX_SPEED_MPS / np.maximum(sp, 1e-9))[:, None]
    dth = (heading - th + math.pi) % (2 * math.pi) - math.pi
    turn = np.clip(GAIN_PER_S * dth, -MAX_TURN_RADPS, MAX_TURN_RADPS)
    dv = e - cmd[:, :2]
    dn = np.hypot(dv[:, 0], dv[:, 1])
    cmd[:, :2] += dv * np.minimum(1.0, MAX_ACCEL_MPS2 * dt_s / np.maximum(dn, 1e-12))[:, None]
    cmd[:, 2] += np.clip(turn - cmd[:, 2], -MAX_ALPHA_RADPS2 * dt_s, MAX_ALPHA_RADPS2 * dt_s)
    c, s = np.cos(th), np.sin(th)
    return np.column_stack([c * cmd[:, 0] + s * cmd[:, 1], c * cmd[:, 1] - s * cmd[:, 0],
                            cmd[:, 2]])


def _timed(fn, total: list[float]):
    """``fn`` adding its wall time to ``total[0]``."""
    def timed(*args, **kwargs):
        t0 = time.perf_counter()
        result = fn(*args, **kwargs)
        total[0] += time.perf_counter() - t0
        return result
    return timed


def _ours(scene: Scene, config: SimConfig, parts: bool = False) -> dict:
    """One run of the scene on our sim; with ``parts`` the firmware and drive steps are timed
    too (their timers then add to the wall time)."""
    rc = RobotConfig()
    layout = WheelLayout.from_config(rc)
    world = SimWorld(config, field(scene.division), rc, scene.spawns,
                     ball=BallState(x_m=scene.ball_xy[0], y_m=scene.ball_xy[1]), seed=scene.seed)
    floor, firmware, drive = [0.0], [0.0], [0.0]
    world._batch.step = _timed(world._batch.step, floor)
    if parts:
        fw = world.firmware()
        fw.step = _timed(fw.step, firmware)
        world.drive.step_bodies = _timed(world.drive.step_bodies, drive)
    keys = world.robot_keys()
    cmd = np.zeros((2 * scene.n, 3))
    host = radio = host_cpu = 0.0
    seq = 0
    t0, c0 = time.perf_counter(), time.thread_time()
    for k in range(scene.steps):
        if k % scene.every == 0:
            h0, hc0 = time.perf_counter(), time.thread_time()
            period = k // scene.retarget
            body = _commands(world.robot_poses(), scene.targets[period], scene.headings[period],
                             cmd, scene.every * scene.dt_s)
            wheels = layout.wheel_speeds(body)
            seq += 1
            ms = world.t_ns // 1_000_000
            packets = [encode_wheels(WheelPacket(team=t, robot_id=i, seq=seq, host_time_ms=ms,
                                                 wheel_speeds_radps=tuple(wheels[j].tolist())))
                       for j, (t, i) in enumerate(keys)]
            h1 = time.perf_counter()
            host_cpu += time.thread_time() - hc0
            world.deliver_packets([(t, i, data) for (t, i), data in zip(keys, packets,
                                                                         strict=True)])
            radio += time.perf_counter() - h1
            host += h1 - h0
        world.step()
    wall = time.perf_counter() - t0 - host
    cpu = time.thread_time() - c0 - host_cpu
    sim_s = scene.steps * scene.dt_s
    us = 1e6 / scene.steps
    if parts:
        return {"total": wall * us, "packet_delivery": radio * us,
                "firmware_step": firmware[0] * us, "drive_step": drive[0] * us,
                "space_step": floor[0] * us,
                "rest_of_world_step": (wall - radio - firmware[0] - drive[0] - floor[0]) * us}
    return {"sim_s": sim_s, "wall_s": wall, "real_time_factor": sim_s / wall, "cpu_s": cpu,
            "step_us": (wall - radio) * us, "packet_delivery_us_per_step": radio * us,
            "space_step_us": floor[0] * us, "ratio_to_bare_space_step": wall / floor[0],
            "robot_robot_contacts": world.robot_robot_contacts,
            "robot_wall_contacts": world.robot_wall_contacts,
            "robots_touching_at_end": _touching(world.robot_poses(), rc.radius_m)}


def _touching(poses: np.ndarray, radius_m: float) -> int:
    """Robots whose centre lies within two radii + 1 cm of another robot's (bodies touching or
    nearly: the flat fronts make some pressed pairs a little farther apart)."""
    xy = poses[:, :2]
    d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    return int(np.count_nonzero(d.min(axis=1) <= 2 * radius_m + TOUCH_MARGIN_M))


def _median(runs: list[dict]) -> dict:
    """Median of each timing over repeated runs of the same scene; the factors and ratios from
    the median times. Contacts are the same in every run (the sim is deterministic)."""
    med = {k: statistics.median(r[k] for r in runs)
           for k in ("wall_s", "cpu_s", "step_us", "packet_delivery_us_per_step",
                     "space_step_us")}
    sim_s = runs[0]["sim_s"]
    return {"sim_s": sim_s, "wall_s": med["wall_s"], "real_time_factor": sim_s / med["wall_s"],
            "cpu_s": med["cpu_s"],
            "real_time_factor_runs": [r["real_time_factor"] for r in runs],
            "step_us": med["step_us"], "packet_delivery_us_per_step":
            med["packet_delivery_us_per_step"], "space_step_us": med["space_step_us"],
            "ratio_to_bare_space_step": statistics.median(r["ratio_to_bare_space_step"]
                                                          for r in runs),
            "robot_robot_contacts": runs[0]["robot_robot_contacts"],
            "robot_wall_contacts": runs[0]["robot_wall_contacts"],
            "robots_touching_at_end": runs[0]["robots_touching_at_end"]}


def _rsim(scene: Scene) -> dict:
    if not PEER_PYTHON.exists():
        return {"absent": f"{PEER_PYTHON.parent.parent} not found"}
    if round(scene.dt_s * 1000) != scene.dt_s * 1000:
        return {"absent": f"rSim takes whole-millisecond steps, not {scene.dt_s} s"}
    dt = scene.every * scene.dt_s
    args = {"n": scene.n, "division": scene.division, "dt_ms": round(scene.dt_s * 1000),
            "spawn": [sp[2:] for sp in scene.spawns], "ball": list(scene.ball_xy),
            "steps": scene.steps,
            "every": scene.every, "retarget": scene.retarget,
            "targets": scene.targets.tolist(), "headings": scene.headings.tolist(),
            "gain": GAIN_PER_S, "vmax": MAX_SPEED_MPS, "wmax": MAX_TURN_RADPS,
            "dv": MAX_ACCEL_MPS2 * dt, "dw": MAX_ALPHA_RADPS2 * dt}
    try:
        out = subprocess.run([str(PEER_PYTHON), "-c", _RSIM_SCRIPT, json.dumps(args)],
                             capture_output=True, text=True, timeout=600, check=True)
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired, OSError) as exc:
        detail = getattr(exc, "stderr", "") or str(exc)
        return {"absent": f"rSim run failed: {detail.strip()[-300:]}"}
    r = json.loads(out.stdout.strip().splitlines()[-1])
    return {"sim_s": r["sim_s"], "wall_s": r["wall_s"], "cpu_s": r["cpu_s"],
            "real_time_factor": r["sim_s"] / r["wall_s"]}


def _peer(runs: list[dict], ours: dict) -> dict:
    """rSim's medians over ``runs`` and our ratio to it, merged into ``ours``."""
    if not runs:
        return {**ours, "rsim": {"absent": "not requested"}}
    absent = next((r for r in runs if "absent" in r), None)
    if absent:
        return {**ours, "rsim": absent}
    wall = statistics.median(r["wall_s"] for r in runs)
    cpu = statistics.median(r["cpu_s"] for r in runs)
    rsim = {"sim_s": runs[0]["sim_s"], "wall_s": wall, "cpu_s": cpu,
            "real_time_factor": runs[0]["sim_s"] / wall,
            "real_time_factor_runs": [r["real_time_factor"] for r in runs]}
    return {**ours, "rsim": rsim,
            "ratio_to_rsim": ours["real_time_factor"] / rsim["real_time_factor"],
            "ratio_to_rsim_cpu": cpu / ours["cpu_s"]}


def run(seconds: float = 5.0, *, robots_per_team: int = 11, division: str = "A",
        radio_hz: float = 100.0, seed: int = 0, config: SimConfig | None = None,
        peer: bool = True, repeats: int = 3, render: bool = True,
        render_frames: int = 30, pileup_seconds: float | None = None) -> dict:
    """Run the field scene ``repeats`` times for ``seconds`` of sim time with the configured
    firmware arithmetic, with the other one, with part timers and on the rSim peer, and the
    pile-up scene for ``pileup_seconds`` (default ``seconds`` / 10: rSim is 20× slower there)
    on ours and on rSim; one JSON-ready dict of medians, real-time factors and ratios (the pile-up
    under ``"pileup"``), plus the camera renderer's cost per frame at 780×580 and 1920×1200
    (``render``)."""
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"sim bench: seconds must be a finite value > 0, got {seconds}")
    pileup_s = seconds / 10 if pileup_seconds is None else pileup_seconds
    if not (math.isfinite(pileup_s) and pileup_s > 0):
        raise ValueError(f"sim bench: pileup_seconds must be a finite value > 0, got {pileup_s}")
    if not 1 <= robots_per_team <= 16:
        raise ValueError(f"sim bench: robots_per_team must be 1..16, got {robots_per_team}")
    if not (math.isfinite(radio_hz) and radio_hz > 0):
        raise ValueError(f"sim bench: radio_hz must be a finite value > 0, got {radio_hz}")
    if not (isinstance(repeats, int) and repeats >= 1):
        raise ValueError(f"sim bench: repeats must be an integer >= 1, got {repeats!r}")
    cfg = config or SimConfig()
    scene = Scene(seconds, robots_per_team, division, radio_hz, seed, cfg.physics.dt_s)
    pile = Scene(pileup_s, robots_per_team, division, radio_hz, seed, cfg.physics.dt_s,
                 kind="pileup")
    other = "fixed" if cfg.firmware_arithmetic == "float" else "float"
    other_cfg = msgspec.structs.replace(cfg, firmware_arithmetic=other)
    ours, theirs, parts, peers, pile_ours, pile_peers = [], [], [], [], [], []
    for _ in range(repeats):
        ours.append(_ours(scene, cfg))
        theirs.append(_ours(scene, other_cfg))
        parts.append(_ours(scene, cfg, parts=True))
        pile_ours.append(_ours(pile, cfg))
        if peer:
            peers.append(_rsim(scene))
            pile_peers.append(_rsim(pile))
    head = f"{robots_per_team} v {robots_per_team}"
    tail = f"division {division}, dt {cfg.physics.dt_s * 1000:g} ms, wheel packets at " \
           f"{radio_hz:g} Hz"
    out = _peer(peers, {
        "scene": f"{head} + ball, {tail}", "repeats": repeats,
        "firmware_arithmetic": cfg.firmware_arithmetic, **_median(ours),
        f"with_{other}_firmware": _median(theirs),
        "parts_us_per_step": sorted(parts, key=lambda p: p["total"])[len(parts) // 2]})
    out["pileup"] = _peer(pile_peers, {
        "scene": f"{head} pile-up: four scrums pushing, {tail}",
        **_median(pile_ours)})
    if render:
        out["render_ms_per_frame"] = bench_render(frames=render_frames)
    return out


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
