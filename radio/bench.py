"""``smallsize bench radio``: codec cost, and one-way latency of the radio path against raw Zenoh.

Two processes on loopback. Process A (``run``) holds one bus session with a planner stand-in and a
``RadioNode`` in real-time mode, exactly as ``smallsize radio`` runs it (each command converted and
sent on arrival, keep-alive ticks at the command rate). Process B (``python -m radio.bench robot``)
is the robot side: it decodes every wheel packet with ``core.packet.decode_wheels`` (the team key,
if configured, from the same place as the radio's).

- radio path (one ``RadioNode`` per team of 11; 22 robots are both teams of a full field): A
  publishes ``RobotCommand`` on ``{team}/planner/command/{id}`` stamped with
  ``time.monotonic_ns()``; B stamps each decoded packet on arrival (same machine, same clock). A
  command k is a pure rotation whose four wheel speeds are exactly k × 0.01 rad/s, so B tells which
  command a packet carries from its content, and keep-alive repeats are not counted twice.
- raw Zenoh: A puts 22-byte payloads (a wheel packet's size) carrying the stamp; B's callback stamps
  arrival. Same sessions, same rates, same run: the floor the radio path is measured against.

Each case (robots × rate) runs for a few seconds per path, repeated with other QoS settings
(express, congestion control) to compare them; the last case adds a camera stream (0.9 MB frames
at 30 Hz on the same session, priority data) to compare the radio's priority lanes.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import json
import os
import platform
import select
import subprocess
import sys
import tempfile
import threading
import time
import timeit
from pathlib import Path

import numpy as np

from control.config import RobotConfig
from control.kinematics import WheelLayout
from core.bus import Bus, BusConfig, Qos, free_tcp_port
from core.clock import MonotonicClock
from core.codec import encode
from core.keys import FieldKeys, TeamKeys
from core.msgs import RobotCommand
from core.packet import (
    WHEEL_SPEED_UNITS_PER_RADPS,
    PacketError,
    WheelPacket,
    decode_wheels,
    encode_wheels,
)
from radio.config import RadioConfig
from radio.node import RadioNode, load_key
from radio.packet import PacketWriter

TEAM = "blue"
TEAMS = ("blue", "yellow")
TEAM_SIZE = 11                # robots per team: 22 robots are both teams of a full field
RAW_KEYS = "bench/raw/*"
MAX_K = 14_000                # command k turns every wheel at k × 0.01 rad/s: < 150 rad/s limit
SETTLE_S = 0.3                # after each path: in-flight samples arrive before B dumps
WARMUP_S = 0.3
REPLY_TIMEOUT_S = 20.0
STAMP = 8                     # bytes of the monotonic stamp at the start of a raw payload
RAW_PAYLOAD_BYTES = 22
QOS_VARIANTS = (Qos(), Qos(express=False), Qos(congestion="drop"),
                Qos(express=False, congestion="drop"))
QUICK_S = 0.5                 # seconds per path with --quick
CAMERA_FRAME_BYTES = 640 * 480 * 3
CAMERA_RATE_HZ = 30.0


# --- codec cost ---------------------------------------------------------------------------------

def _best_us(fn, number: int) -> float:
    return round(min(timeit.repeat(fn, number=number, repeat=3)) / number * 1e6, 2)


def codec_costs(robot: RobotConfig, number: int) -> dict[str, float]:
    """µs per call (best of 3 × ``number``) of the packet codec and the radio's conversion."""
    key = bytes(range(32))
    pkt = WheelPacket(team=TEAM, robot_id=3, seq=7, host_time_ms=123456,
                      wheel_speeds_radps=(12.3, -4.5, 6.7, -8.9), kick_speed_mps=3.0,
                      dribbler_pct=40.0, dribbler=True)
    plain, tagged = encode_wheels(pkt), encode_wheels(pkt, key)
    writer = PacketWriter(TEAM)
    layout = WheelLayout.from_config(robot)
    one = np.array([[1.0, 0.5, 2.0]])
    full = np.tile(one, (22, 1))
    return {
        "encode_us": _best_us(lambda: encode_wheels(pkt), number),
        "decode_us": _best_us(lambda: decode_wheels(plain), number),
        "encode_tagged_us": _best_us(lambda: encode_wheels(pkt, key), number),
        "decode_tagged_us": _best_us(lambda: decode_wheels(tagged, key), number),
        "writer_pack_us": _best_us(lambda: writer.pack(3, (1.0, 2.0, 3.0, 4.0), 10**9), number),
        "kinematics_1_robot_us": _best_us(
            lambda: layout.wheel_speeds(layout.saturate(one)), number),
        "kinematics_22_robots_us": _best_us(
            lambda: layout.wheel_speeds(layout.saturate(full)), number),
    }


# --- process B: the robot side --------------------------------------------------------------------

def _commands_of(packets: list[tuple]) -> np.ndarray:
    """(n, 3) int64 rows (robot, k, arrival t_ns) of the packets whose four wheels all carry the
    same nonzero k (zero: keep-alive of an expired command or halt); others are dropped."""
    if not packets:
        return np.zeros((0, 3), dtype=np.int64)
    speeds = np.array([p[1:5] for p in packets], dtype=float)
    units = np.rint(speeds * WHEEL_SPEED_UNITS_PER_RADPS).astype(np.int64)
    ok = (units == units[:, :1]).all(axis=1) & (units[:, 0] != 0)
    robot = np.array([p[0] for p in packets], dtype=np.int64)
    t = np.array([p[5] for p in packets], dtype=np.int64)
    return np.column_stack((robot[ok], units[ok, 0], t[ok]))


def robot_main(endpoint: str) -> None:
    """Decode wheel packets and stamp raw samples; answer ``reset`` / ``dump PATH`` on stdin."""
    # Callbacks append to the current lists; a reset swaps in new ones (no copy, no lock).
    log: dict[str, list] = {"raw": [], "packets": [], "bad": []}

    def on_raw(_key: str, data: bytes) -> None:
        log["raw"].append(time.monotonic_ns() - int.from_bytes(data[:STAMP], "little"))

    def on_wheels(team: int, key: bytes | None):
        def on_sample(_key: str, data: bytes) -> None:
            t = time.monotonic_ns()
            try:
                pkt = decode_wheels(data, key)
            except PacketError:
                log["bad"].append(t)
                return
            log["packets"].append((team * 16 + pkt.robot_id, *pkt.wheel_speeds_radps, t))
        return on_sample

    with Bus(BusConfig(listen=("tcp/127.0.0.1:0",), connect=(endpoint,))) as bus:
        bus.subscribe(RAW_KEYS, on_raw)
        bus.subscribe("bench/camera/*", lambda _key, _data: None)
        for team, name in enumerate(TEAMS):
            bus.subscribe(f"bench/*/{name}/radio/wheels/*",
                          on_wheels(team, load_key(RadioConfig(), name)))
        print("ready", flush=True)
        for line in sys.stdin:
            cmd, _, arg = line.strip().partition(" ")
            if cmd == "count":
                print(len(log["raw"]), flush=True)
            elif cmd in ("reset", "dump"):
                old = dict(log)
                log.update(raw=[], packets=[], bad=[])
                if cmd == "dump":
                    np.savez(arg, raw=np.array(old["raw"], dtype=np.int64),
                             packets=_commands_of(old["packets"]), bad=len(old["bad"]))
                print("ok", flush=True)
            elif cmd == "quit":
                break


class _Robot:
    """Process B seen from A: line requests over stdin/stdout with a timeout."""

    def __init__(self, endpoint: str) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "radio.bench", "robot", endpoint],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, bufsize=0)
        self._buf = b""
        self._expect("ready")

    def _line(self) -> str:
        deadline = time.monotonic() + REPLY_TIMEOUT_S
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            ready, _, _ = select.select([self.proc.stdout], [], [], max(0.0, left))
            chunk = self.proc.stdout.read(4096) if ready else b""
            if not chunk:
                err = (self.proc.stderr.read().decode(errors="replace").strip()[-400:] if ready
                       else f"no reply within {REPLY_TIMEOUT_S} s")
                self.close()
                raise RuntimeError(f"bench robot process failed: {err}")
            self._buf += chunk
        line, _, self._buf = self._buf.partition(b"\n")
        return line.decode().strip()

    def _expect(self, want: str) -> None:
        got = self._line()
        if got != want:
            self.close()
            raise RuntimeError(f"bench robot process: expected {want!r}, got {got!r}")

    def ask(self, request: str) -> str:
        self.proc.stdin.write(request.encode() + b"\n")
        return self._line()

    def dump(self, path: Path) -> dict[str, np.ndarray]:
        if self.ask(f"dump {path}") != "ok":
            raise RuntimeError("bench robot process: dump failed")
        with np.load(path) as data:
            return {k: data[k] for k in data.files}

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write(b"quit\n")
                self.proc.wait(timeout=5)
            except (BrokenPipeError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()


# --- process A: planner, radio, raw publisher ---------------------------------------------------

def _paced(rate_hz: float, seconds: float, body) -> tuple[int, int]:
    """Run ``body(j)`` for period j at ``rate_hz`` for ``seconds``; periods more than one behind
    are skipped. Returns (periods run, periods skipped)."""
    period = 1e9 / rate_hz
    t0 = time.monotonic_ns()
    end = t0 + seconds * 1e9
    j = ran = skipped = 0
    while t0 + j * period < end:
        now = time.monotonic_ns()
        target = t0 + j * period
        if now < target:
            time.sleep((target - now) / 1e9)
            continue
        body(j)
        ran += 1
        j += 1
        behind = time.monotonic_ns() - (t0 + j * period)
        if behind >= period:
            missed = int(behind // period)
            j += missed
            skipped += missed
    return ran, skipped


def _stats_us(lat_ns: np.ndarray) -> dict[str, float | None]:
    if not len(lat_ns):
        return {"p50_us": None, "p99_us": None, "max_us": None}
    q = np.percentile(lat_ns, [50, 99]) / 1e3
    return {"p50_us": round(float(q[0]), 1), "p99_us": round(float(q[1]), 1),
            "max_us": round(float(lat_ns.max()) / 1e3, 1)}


def _raw_path(bus: Bus, robot: _Robot, n: int, rate_hz: float, seconds: float,
              tmp: Path) -> dict:
    keys = [f"bench/raw/{i}" for i in range(n)]
    pad = bytes(RAW_PAYLOAD_BYTES - STAMP)

    def body(_j: int) -> None:
        for key in keys:
            bus.put(key, time.monotonic_ns().to_bytes(STAMP, "little") + pad)

    _paced(rate_hz, WARMUP_S, body)
    time.sleep(SETTLE_S)
    robot.ask("reset")
    ran, skipped = _paced(rate_hz, seconds, body)
    time.sleep(SETTLE_S)
    got = robot.dump(tmp / "raw.npz")["raw"]
    sent = ran * n
    return {"sent": sent, "received": len(got), "lost": sent - len(got),
            "periods_skipped": skipped, **_stats_us(got)}


def _radio_path(bus: Bus, robot: _Robot, n: int, rate_hz: float, seconds: float,
                layout: WheelLayout, robot_cfg: RobotConfig, phase: int, tmp: Path) -> dict:
    cfg = RadioConfig(rate_hz=rate_hz, command_timeout_s=max(0.1, 10 / rate_hz))
    nodes, targets = [], []          # targets: (global index team·16 + id, robot id, key)
    for t, team in enumerate(TEAMS[: -(-n // TEAM_SIZE)]):
        ids = list(range(min(TEAM_SIZE, n - t * TEAM_SIZE)))
        team_keys = TeamKeys(team, f"bench/p{phase}/{team}")
        nodes.append(RadioNode(bus, team, dict.fromkeys(ids, robot_cfg), cfg,
                               FieldKeys("bench/field"), team_keys, clock=MonotonicClock()))
        targets += [(t * 16 + i, i, team_keys.command(i)) for i in ids]
    omega_per_k = robot_cfg.wheel_radius_m / robot_cfg.wheel_distance_m / \
        WHEEL_SPEED_UNITS_PER_RADPS
    stamps = np.full((16 * len(TEAMS), MAX_K + 1), -1, dtype=np.int64)
    in_a = np.zeros((16 * len(TEAMS), MAX_K + 1), dtype=np.int64)

    def body(j: int) -> None:
        k = 1 + j % MAX_K
        omega = k * omega_per_k
        for g, robot_id, key in targets:
            t = time.monotonic_ns()
            stamps[g, k] = t
            bus.put(key, encode(RobotCommand(t_ns=t, robot_id=robot_id, vx_mps=0.0, vy_mps=0.0,
                                             omega_radps=omega)))
            in_a[g, k] = time.monotonic_ns() - t
        now = time.monotonic_ns()
        for node in nodes:
            node.tick(now)

    _paced(rate_hz, WARMUP_S, body)
    time.sleep(SETTLE_S)
    robot.ask("reset")
    stamps[:] = -1
    _, skipped = _paced(rate_hz, seconds, body)
    time.sleep(SETTLE_S)
    for node in nodes:
        node.stop_all(time.monotonic_ns())
    out = robot.dump(tmp / "radio.npz")
    rec = out["packets"]
    lat = np.empty(0, dtype=np.int64)
    delivered = 0
    if len(rec):
        code = rec[:, 0] * (MAX_K + 1) + rec[:, 1]
        order = np.lexsort((rec[:, 2], code))
        _, first = np.unique(code[order], return_index=True)
        firsts = rec[order][first]
        t0 = stamps[firsts[:, 0], firsts[:, 1]]
        ok = t0 >= 0
        lat = firsts[ok, 2] - t0[ok]
        delivered = int(ok.sum())
    sent = stamps >= 0
    commands = int(sent.sum())
    a_side = _stats_us(in_a[sent])
    return {"commands": commands, "delivered": delivered, "lost": commands - delivered,
            "process_a_p50_us": a_side["p50_us"], "process_a_p99_us": a_side["p99_us"],
            "packets_received": len(rec), "packets_sent": sum(nd.packets_sent for nd in nodes),
            "bad_packets": int(out["bad"]), "periods_skipped": skipped,
            "authenticated": any(nd.writer.authenticated for nd in nodes), **_stats_us(lat)}


def _ratio(a: float | None, b: float | None) -> float | None:
    return round(a / b, 2) if a is not None and b else None


class _Camera:
    """Bulk background traffic from process A: one camera frame (640×480 RGB, 0.9 MB) every
    1/30 s on ``bench/camera/0``, priority data, congestion drop (as a video stream would go)."""

    QOS = Qos(express=False, congestion="drop", priority="data")

    def __init__(self, bus: Bus) -> None:
        self._bus = bus
        self._stop = threading.Event()
        self._frame = bytes(CAMERA_FRAME_BYTES)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.frames = 0

    def _run(self) -> None:
        while not self._stop.wait(1 / CAMERA_RATE_HZ):
            self._bus.put("bench/camera/0", self._frame, qos=self.QOS)
            self.frames += 1

    def __enter__(self) -> _Camera:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def run(quick: bool = False, robot: RobotConfig | None = None) -> dict:
    """The benchmark; returns the JSON-able report (see the module docstring)."""
    robot_cfg = robot or RobotConfig()
    layout = WheelLayout.from_config(robot_cfg)
    default = Qos()
    cases = [("11x100", 11, 100.0, 4.0, False, (default, Qos(express=False))),
             ("22x1000", 22, 1000.0, 2.0, False, QOS_VARIANTS),
             ("11x100+camera", 11, 100.0, 3.0, True, (default, Qos(priority="data")))]
    if quick:                                   # smoke test: the default QoS, no camera
        cases = [(*case[:5], (default,)) for case in cases[:2]]
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    report: dict = {
        "bench": "radio",
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "zenoh": importlib.metadata.version("eclipse-zenoh")},
        "topology": "process A: planner stand-in + RadioNode (real-time mode) on one session; "
                    "process B: robot-side decode_wheels; loopback TCP",
        "codec": codec_costs(robot_cfg, 2_000 if quick else 20_000),
        "latency": []}
    with tempfile.TemporaryDirectory() as tmp, \
            Bus(BusConfig(listen=(endpoint,))) as bus:
        robot_proc = _Robot(endpoint)
        try:
            deadline = time.monotonic() + REPLY_TIMEOUT_S
            while robot_proc.ask("count") == "0":          # B's subscriptions reached A
                if time.monotonic() > deadline:
                    raise RuntimeError("bench robot process never received a sample")
                bus.put("bench/raw/probe", bytes(RAW_PAYLOAD_BYTES))
                time.sleep(0.05)
            phase = 0
            for name, n, rate, seconds, camera, variants in cases:
                seconds = QUICK_S if quick else seconds
                for qos in variants:
                    bus.qos = qos
                    with contextlib.ExitStack() as stack:
                        if camera:
                            stack.enter_context(_Camera(bus))
                        raw = _raw_path(bus, robot_proc, n, rate, seconds, Path(tmp))
                        radio = _radio_path(bus, robot_proc, n, rate, seconds, layout,
                                            robot_cfg, phase, Path(tmp))
                    phase += 1
                    report["latency"].append({
                        "case": name, "robots": n, "rate_hz": rate, "seconds": seconds,
                        "qos": {"express": qos.express, "congestion": qos.congestion,
                                "priority": qos.priority},
                        "raw": raw, "radio": radio,
                        "ratio_p50": _ratio(radio["p50_us"], raw["p50_us"]),
                        "ratio_p99": _ratio(radio["p99_us"], raw["p99_us"])})
        finally:
            robot_proc.close()
    main = [r for r in report["latency"] if "camera" not in r["case"]
            and r["qos"] == {"express": default.express, "congestion": default.congestion,
                             "priority": default.priority}]
    small = next(r for r in main if r["case"] == "11x100")
    report["goals"] = {
        "ratio_p50_le_1_2": {r["case"]: (r["ratio_p50"] or 99) <= 1.2 for r in main},
        "p99_le_1ms": {r["case"]: (r["radio"]["p99_us"] or 1e9) <= 1000 for r in main},
        "zero_loss_11x100": small["radio"]["lost"] == 0}
    return report


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "robot":
        robot_main(sys.argv[2])
    else:
        print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
