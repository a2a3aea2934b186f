"""Fuzzing the real processes over the bus (issue 11 §3): ``smallsize sim serve``, ``radio``,
``bridge`` and the match host's goal path each get every message type and key they listen to —
non-ASCII and non-canonical key ids, junk payloads, messages with extreme finite floats — and must
keep running and still do their job afterwards: the sim still obeys wheel packets and answers
control queries, the radio still converts a command, the bridge still forwards both ways, the
match host still drives a robot to a goal. Hypothesis with fixed seeds (``derandomize``), bounded
example counts.
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import signal
import threading
import time

import msgspec
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from support import endpoint, free_port, wait_for

from control.config import RobotConfig
from control.kinematics import WheelLayout
from core import codec, packet
from core.bus import Bus, BusConfig, BusError
from core.keys import FieldKeys, TeamKeys
from core.msgs import (
    MAX_SIM_STEPS,
    GameState,
    MotionGoal,
    PoseGoal,
    RefCommand,
    RobotCommand,
    RobotStatus,
    SimControl,
    SimControlReply,
    SimTruth,
    StopGoal,
)
from radio.bridge import cobs_decode, cobs_encode

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

TEAM = TeamKeys("blue")
OTHER = TeamKeys("yellow")
FIELD = FieldKeys()
LAYOUT = WheelLayout.from_config(RobotConfig())
KEY = bytes(range(32))
#: key tails the issue saw crash a process, and near relatives (``int`` takes "٣" as 3)
ISSUE_TAILS = ("²", "٣", "03", "99")
GOOD_WHEELS = packet.encode_wheels(packet.WheelPacket(
    team="blue", robot_id=0, seq=1, host_time_ms=1, wheel_speeds_radps=(1.0, 1.0, 1.0, 1.0)))
GOOD_COMMAND = codec.encode(RobotCommand(t_ns=0, robot_id=0, vx_mps=0.1, vy_mps=0.0,
                                         omega_radps=0.0))
GOOD_TELEMETRY = packet.encode_telemetry(packet.Telemetry(
    team="blue", robot_id=0, last_seq=0, robot_time_ms=0, battery_mv=16_000,
    wheel_speeds_radps=(0.0, 0.0, 0.0, 0.0)))
GOOD_GOAL = codec.encode(MotionGoal(t_ns=0, robot_id=0, target=PoseGoal(x_m=0.0, y_m=0.0,
                                                                      theta_rad=0.0)))


def fuzz(examples: int):
    return settings(derandomize=True, max_examples=examples, deadline=None, database=None,
                    suppress_health_check=list(HealthCheck))


# --- strategies ----------------------------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False)            # 1.7e308, 5e-324, -0.0 ...
huge_ints = st.integers(-(2**63), 2**64 - 1)
#: the last chunk of a per-robot key: ids, non-ASCII digits, other spellings, wildcards, text
tails = st.one_of(
    st.sampled_from(["0", "1", "5", "15", "16", "99", "²", "٣", "３", "03", "+1", "-1", "1.0",
                     "*", "**", "0" * 30, "9" * 30, "\x00", " 1"]),
    st.text(st.characters(blacklist_characters="/$#?*", blacklist_categories=("Cs",)),
            min_size=1, max_size=6))
junk_bytes = st.binary(max_size=80)


def msgpack_of(fields: dict) -> st.SearchStrategy[bytes]:
    """Payloads shaped like a message: its field names with values of any type and size, some
    fields missing, some extra."""
    value = st.one_of(finite, huge_ints, st.text(max_size=4), st.none(), st.booleans(),
                      st.binary(max_size=4), st.lists(finite, max_size=5))
    known = st.fixed_dictionaries({}, optional={k: st.one_of(v, value) for k, v in fields.items()})
    extra = st.dictionaries(st.text(max_size=6), value, max_size=2)
    return st.tuples(known, extra).map(lambda d: msgspec.msgpack.encode({**d[1], **d[0]}))


def payloads(valid: st.SearchStrategy[bytes], fields: dict) -> st.SearchStrategy[bytes]:
    return st.one_of(valid, junk_bytes, msgpack_of(fields))


def _robot(draw) -> dict:
    """Team, id and four wheel speeds of any robot (extreme finite speeds clamp on encoding)."""
    return dict(team=draw(st.sampled_from(["blue", "yellow"])), robot_id=draw(st.integers(0, 15)),
                wheel_speeds_radps=tuple(draw(st.lists(finite, min_size=4, max_size=4))))


@st.composite
def wheel_bytes(draw) -> bytes:
    """Wheel packets: well-formed (either team, any id, keyed or not, any nonce), mutated, junk."""
    pkt = packet.WheelPacket(
        **_robot(draw), seq=draw(st.integers(0, 2**16 - 1)),
        host_time_ms=draw(st.integers(0, 2**32 - 1)), kick_speed_mps=draw(st.floats(0, 1e308)),
        dribbler_pct=draw(st.floats(0, 100)), halt=draw(st.booleans()))
    data = packet.encode_wheels(pkt, *draw(st.sampled_from([(), (KEY, 7)])))
    how = draw(st.sampled_from(["as is", "flip", "truncate", "junk"]))
    if how == "flip":
        i = draw(st.integers(0, len(data) - 1))
        data = data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1:]
    elif how == "truncate":
        data = data[:draw(st.integers(0, len(data) - 1))]
    elif how == "junk":
        data = draw(junk_bytes)
    return data


def command_bytes() -> st.SearchStrategy[bytes]:
    # |v| <= 1e300: the overflow of v·J beyond ~1e306 (vx_mps = 1.7e308 → NaN) is the planner
    # issue's (radio command conversion), fuzzed there
    speed = st.floats(-1e300, 1e300)
    valid = st.builds(RobotCommand, t_ns=huge_ints.filter(lambda t: -(2**63) <= t < 2**63),
                      robot_id=st.integers(0, 15), vx_mps=speed, vy_mps=speed, omega_radps=speed,
                      kick_speed_mps=st.floats(0, 1e308), chip=st.booleans(),
                      dribbler_pct=st.floats(0, 100)).map(codec.encode)
    return payloads(valid, {"t_ns": huge_ints, "robot_id": huge_ints, "vx_mps": finite,
                            "vy_mps": finite, "omega_radps": finite})


def referee_bytes() -> st.SearchStrategy[bytes]:
    valid = st.builds(GameState, t_ns=st.integers(0, 2**62), command=st.sampled_from(RefCommand),
                      command_counter=st.integers(0, 2**32)).map(codec.encode)
    return payloads(valid, {"t_ns": huge_ints, "command": huge_ints, "stage": huge_ints})


@st.composite
def telemetry_bytes(draw) -> bytes:
    tel = packet.Telemetry(
        **_robot(draw), last_seq=draw(st.integers(0, 2**16 - 1)),
        robot_time_ms=draw(st.integers(0, 2**32 - 1)),
        battery_mv=draw(st.integers(-(2**40), 2**40)))
    keyed = draw(st.booleans())
    if keyed:
        tel = msgspec.structs.replace(tel, boot_nonce=draw(st.integers(1, 2**32 - 1)))
    data = packet.encode_telemetry(tel, KEY if keyed else None)
    return draw(st.one_of(st.just(data), junk_bytes))


# --- sim serve -----------------------------------------------------------------------------------

def sim_control_bytes() -> st.SearchStrategy[bytes]:
    ops = st.sampled_from(["pause", "resume", "step", "speed", "teleport_robot", "teleport_ball",
                           "state"])
    fields = {"op": st.one_of(ops, st.text(max_size=8)),
              "steps": st.one_of(huge_ints, st.integers(1, 300), st.just(MAX_SIM_STEPS + 1)),
              "speed": st.one_of(finite, st.floats(0, 5)), "team": st.text(max_size=6),
              "robot_id": huge_ints, "x_m": finite, "y_m": finite, "theta_rad": finite,
              "vx_mps": finite, "vy_mps": finite}
    valid = st.fixed_dictionaries({"op": ops}, optional={k: v for k, v in fields.items()
                                                         if k != "op"})
    return st.one_of(valid.map(msgspec.msgpack.encode), junk_bytes, msgpack_of(fields))


class Client:
    """This test's bus session, connected to the process under test."""

    def __init__(self, port: int, *, listen: bool = False) -> None:
        cfg = (BusConfig(listen=(endpoint(port),)) if listen
               else BusConfig(connect=(endpoint(port),)))
        self.bus = Bus(cfg)

    def put(self, key: str, data: bytes) -> None:
        self.bus.put(key, data)

    def control(self, request: bytes, timeout_s: float = 3.0) -> SimControlReply:
        return codec.decode(SimControlReply, self.bus.query(FIELD.sim_control, request,
                                                             timeout_s=timeout_s)[0])

    def close(self) -> None:
        self.bus.close()


def start_sim(procs, port: int, *extra: str):
    sim = procs(["sim", "serve", "--duration", "120", "--set", "team.robot_ids=[0,1]",
                 "--set", "realism=none", "--set", f'bus.listen=["{endpoint(port)}"]',
                 "--set", "sim_io.truth_rate_hz=200", *extra], "sim")
    client = Client(port)

    def answers() -> bool:
        try:
            return client.control(codec.encode(SimControl(op="state")), timeout_s=0.5).ok
        except BusError:
            return False

    wait_for(lambda: sim.p.poll() is not None or answers(), 30, "sim serve to answer")
    assert sim.p.poll() is None, sim.output()
    return sim, client


def spin_packets(writer_seq: list[int], t_ms: int, omega_radps: float) -> bytes:
    writer_seq[0] += 1
    wheels = LAYOUT.wheel_speeds([0.0, 0.0, omega_radps])
    return packet.encode_wheels(packet.WheelPacket(
        team="blue", robot_id=0, seq=writer_seq[0], host_time_ms=t_ms,
        wheel_speeds_radps=tuple(float(w) for w in wheels)))


def test_sim_serve_survives_fuzzed_wheels_and_control_and_still_obeys(procs):
    port = free_port()
    sim, client = start_sim(procs, port)
    replies: list[SimControlReply] = []
    sent = [0]
    try:
        @fuzz(120)
        @given(st.lists(st.tuples(st.sampled_from([TEAM, OTHER]), tails, wheel_bytes()),
                        max_size=6),
               st.lists(sim_control_bytes(), max_size=2))
        @example([(TEAM, tail, GOOD_WHEELS) for tail in ISSUE_TAILS],
                 [msgspec.msgpack.encode({"op": "step", "steps": 2**31}),
                  codec.encode(SimControl(op="teleport_ball", x_m=1e308, vx_mps=1e308))])
        def attack(wheels, controls):
            sent[0] += len(wheels) + len(controls)
            for keys, tail, data in wheels:
                client.put(f"{keys.prefix}/radio/wheels/{tail}", data)
            for request in controls:
                replies.append(client.control(request))     # every query gets an answer
            assert sim.p.poll() is None

        attack()
        assert sim.p.poll() is None, sim.output()
        assert any(not r.ok for r in replies) and any(r.ok for r in replies)

        # still works: resumes at real time, answers, teleports, and obeys good wheel packets
        assert client.control(codec.encode(SimControl(op="resume"))).ok
        assert client.control(codec.encode(SimControl(op="speed", speed=1.0))).ok
        wait_for(lambda: client.control(codec.encode(SimControl(op="state"))).pending_steps == 0,
                 30, "the requested steps to be done")
        assert client.control(codec.encode(SimControl(
            op="teleport_robot", robot_id=0, x_m=-1.0, y_m=0.0, theta_rad=0.0))).ok
        truth = client.bus.latest(FIELD.sim_truth, SimTruth)
        seq = [40_000]
        time.sleep(0.15)                                    # the watchdog trips: resync
        t_ms = 2**31

        def spinning() -> bool:
            client.put(TEAM.wheels(0), spin_packets(seq, t_ms + seq[0], 5.0))
            now = truth.get(FIELD.sim_truth)
            return now is not None and abs(now.robots[0].omega_radps - 5.0) < 0.5

        wait_for(spinning, 15, "robot 0 to spin on good packets", every_s=0.01)
    finally:
        client.close()
    assert sim.stop() == 0
    out = sim.output()
    assert "rejected (wheels key)" in out and "rejected (sim control)" in out
    # rate-limited: far fewer report lines than rejected inputs
    assert out.count("rejected (") < 30, out[-2000:]
    print(f"\nsim serve: {sent[0]} fuzzed messages and queries, survived")


def test_sim_serve_refuses_2_31_steps_and_stops_on_sigterm_during_a_long_step(procs):
    sim, client = start_sim(procs, free_port(), "--set", "team.robot_ids=[0,1,2,3,4,5]")
    try:
        huge = msgspec.msgpack.encode({"op": "step", "steps": 2**31})
        reply = client.control(huge)
        assert not reply.ok and "steps" in reply.error
        reply = client.control(codec.encode(SimControl(op="step", steps=MAX_SIM_STEPS)))
        assert reply.ok and reply.pending_steps == MAX_SIM_STEPS    # minutes of stepping
        more = client.control(codec.encode(SimControl(op="step", steps=MAX_SIM_STEPS)))
        assert not more.ok and "pending" in more.error        # the backlog itself is bounded
        time.sleep(0.3)
        state = client.control(codec.encode(SimControl(op="state")))
        assert 0 < state.pending_steps < MAX_SIM_STEPS               # answered while stepping
    finally:
        client.close()
    t0 = time.monotonic()
    assert sim.stop(signal.SIGTERM, timeout_s=10) == 0
    assert time.monotonic() - t0 < 5.0


# --- radio ---------------------------------------------------------------------------------------

def test_radio_survives_fuzzed_commands_telemetry_and_referee_and_still_converts(procs):
    port = free_port()
    client = Client(port, listen=True)
    wheels = client.bus.queue(TEAM.wheels("*"), maxlen=100_000)
    status = client.bus.latest(TEAM.status("*"), RobotStatus)
    sent = [0]
    radio = procs(["radio", "--duration", "120", "--set", "team.robot_ids=[0,1,2]",
                   "--set", f'bus.connect=["{endpoint(port)}"]'], "radio")
    try:
        wait_for(lambda: radio.p.poll() is not None or bool(wheels.drain()), 30,
                 "the radio's keep-alive packets")
        assert radio.p.poll() is None, radio.output()

        @fuzz(150)
        @given(st.lists(st.one_of(
            st.tuples(st.just("command"), tails, command_bytes()),
            st.tuples(st.just("telemetry"), tails, telemetry_bytes()),
            st.tuples(st.just("referee"), st.just(""), referee_bytes())), max_size=8))
        @example([(kind, tail, data) for tail in ISSUE_TAILS
                  for kind, data in (("command", GOOD_COMMAND), ("telemetry", GOOD_TELEMETRY))])
        def attack(messages):
            sent[0] += len(messages)
            for kind, tail, data in messages:
                where = {"command": "planner/command", "telemetry": "radio/telemetry"}
                client.put(FIELD.referee if kind == "referee"
                           else f"{TEAM.prefix}/{where[kind]}/{tail}", data)
            assert radio.p.poll() is None

        attack()
        time.sleep(0.2)                                      # a few keep-alive ticks go by
        assert radio.p.poll() is None, radio.output()

        # still works: a good command becomes the right wheel packet, telemetry a status
        client.bus.publish(FIELD.referee, GameState(t_ns=0, command=RefCommand.FORCE_START))
        want = LAYOUT.wheel_speeds([0.5, -0.25, 1.0])
        wheels.drain()

        def converted() -> bool:
            client.bus.publish(TEAM.command(1), RobotCommand(   # stamped now: not stale
                t_ns=time.monotonic_ns(), robot_id=1, vx_mps=0.5, vy_mps=-0.25, omega_radps=1.0))
            time.sleep(0.02)
            got = [packet.decode_wheels(d) for k, d in wheels.drain() if k == TEAM.wheels(1)]
            return any(not p.halt and all(abs(a - b) <= 0.006 for a, b in
                                          zip(p.wheel_speeds_radps, want, strict=True))
                       for p in got)

        wait_for(converted, 10, "a good command to be converted")
        tel = packet.encode_telemetry(packet.Telemetry(
            team="blue", robot_id=2, last_seq=3, robot_time_ms=9, battery_mv=15_555,
            wheel_speeds_radps=(1.0, 2.0, 3.0, 4.0)))
        wait_for(lambda: client.put(TEAM.telemetry(2), tel) or (
            (s := status.get(TEAM.status(2))) is not None and s.battery_v == 15.555), 10,
            "a robot status from good telemetry")
    finally:
        code = radio.stop()
        client.close()
    assert code == 0
    out = radio.output()
    assert "callback errors" in out and "0 callback errors" in out, out[-1500:]
    assert "rejected (command key)" in out and "rejected (telemetry" in out
    assert out.count("rejected (") < 40
    print(f"\nradio: {sent[0]} fuzzed messages, survived")


# --- bridge --------------------------------------------------------------------------------------

def test_bridge_survives_fuzzed_wheels_and_line_noise_and_still_forwards(procs, tmp_path):
    master, slave = os.openpty()
    port = free_port()
    client = Client(port, listen=True)
    telemetry = client.bus.queue(TEAM.telemetry("*"), maxlen=100_000)
    bridge = procs(["bridge", "--serial", os.ttyname(slave), "--duration", "120",
                    "--set", f'bus.connect=["{endpoint(port)}"]'], "bridge")
    rx = bytearray()
    stop = threading.Event()
    sent = [0]

    def modem_reader() -> None:                  # the modem side drains what the bridge writes
        while not stop.is_set():
            ready, _, _ = select.select([master], [], [], 0.05)
            if ready:
                try:
                    rx.extend(os.read(master, 65536))
                except OSError:
                    return

    reader = threading.Thread(target=modem_reader, daemon=True)
    reader.start()
    good = packet.encode_wheels(packet.WheelPacket(team="blue", robot_id=3, seq=1,
                                                   host_time_ms=2,
                                                   wheel_speeds_radps=(1.0, 2.0, 3.0, 4.0)))
    try:
        wait_for(lambda: bridge.p.poll() is not None or (
            client.put(TEAM.wheels(3), good) or good in _frames(rx)), 30,
            "the bridge to forward a packet")
        assert bridge.p.poll() is None, bridge.output()

        @fuzz(120)
        @given(st.lists(st.tuples(tails, wheel_bytes()), max_size=6),
               st.lists(st.one_of(junk_bytes, telemetry_bytes().map(
                   lambda d: b"\x00" + cobs_encode(d) + b"\x00")), max_size=4))
        @example([(tail, GOOD_WHEELS) for tail in ISSUE_TAILS], [])
        def attack(wheels, serial_in):
            sent[0] += len(wheels) + len(serial_in)
            for tail, data in wheels:
                client.put(f"{TEAM.prefix}/radio/wheels/{tail}", data)
            for chunk in serial_in:
                os.write(master, chunk)
            assert bridge.p.poll() is None

        attack()
        os.write(master, b"\x00")                    # end whatever noise frame is still open
        assert bridge.p.poll() is None, bridge.output()

        # still works: a good packet goes out, good telemetry (v1 and v2) comes in
        rx.clear()
        wait_for(lambda: client.put(TEAM.wheels(3), good) or good in _frames(rx), 10,
                 "a good packet after the fuzz")
        telemetry.drain()
        v1 = packet.encode_telemetry(packet.Telemetry(
            team="blue", robot_id=4, last_seq=1, robot_time_ms=1, battery_mv=16_000,
            wheel_speeds_radps=(0.0, 0.0, 0.0, 0.0)))
        v2 = packet.encode_telemetry(packet.Telemetry(
            team="blue", robot_id=5, last_seq=1, robot_time_ms=1, battery_mv=16_000,
            wheel_speeds_radps=(0.0, 0.0, 0.0, 0.0), boot_nonce=99), KEY)
        got: list = []

        def arrived() -> bool:
            for data in (v1, v2):
                os.write(master, b"\x00" + cobs_encode(data) + b"\x00")
            time.sleep(0.05)
            got.extend(telemetry.drain())
            return (TEAM.telemetry(4), v1) in got and (TEAM.telemetry(5), v2) in got

        wait_for(arrived, 10, "good telemetry after the fuzz")
    finally:
        code = bridge.stop(signal.SIGINT)
        stop.set()
        reader.join()
        client.close()
        os.close(master)
        os.close(slave)
    assert code == 0
    counters = msgspec.json.decode(bridge.out.read_text().strip().splitlines()[-1])
    assert counters["callback_errors"] == 0
    assert counters["tx_rejected"].get("address", 0) > 0     # wheels on a key of another id
    assert sum(counters["tx_rejected"].values()) > 0 and sum(counters["rx_rejected"].values()) > 0
    print(f"\nbridge: {sent[0]} fuzzed packets and serial chunks, survived")


def _frames(rx: bytearray) -> list[bytes]:
    out = []
    for part in bytes(rx).split(b"\x00"):
        if part:
            with contextlib.suppress(ValueError):
                out.append(cobs_decode(part))
    return out


# --- the match host's goal path ------------------------------------------------------------------

def goal_bytes() -> st.SearchStrategy[bytes]:
    # max_speed_mps is kept >= 1e-3 here: speeds like 1e-300 are the planner issue's degenerate
    # goals (fuzzed there); so are line, circle and waypoint goals
    pose = st.builds(PoseGoal, x_m=finite, y_m=finite, theta_rad=finite)
    valid = st.builds(MotionGoal, t_ns=st.integers(-(2**63), 2**63 - 1),
                      robot_id=st.integers(0, 15), target=st.one_of(pose, st.builds(StopGoal)),
                      avoid_ball=st.booleans(),
                      max_speed_mps=st.one_of(st.none(), st.floats(1e-3, 1e308))
                      ).map(codec.encode)
    return payloads(valid, {"t_ns": huge_ints, "robot_id": huge_ints,
                            "target": st.dictionaries(st.sampled_from(["type", "x_m", "laps"]),
                                                      st.one_of(finite, st.text(max_size=5)),
                                                      max_size=3)})


@pytest.mark.alone
def test_match_host_goal_path_survives_fuzzed_goals_and_still_follows_a_goal(procs):
    port = free_port()
    match = procs(["match", "--headless", "--realtime", "--duration", "150",
                   "--set", f'bus.listen=["{endpoint(port)}"]', "--set", "team.robot_ids=[0,1]",
                   "--set", "realism=none"], "match")
    client = Client(port)
    truth = client.bus.latest(FIELD.sim_truth, SimTruth)
    sent = [0]
    try:
        wait_for(lambda: match.p.poll() is not None or truth.get(FIELD.sim_truth) is not None,
                 40, "the match host's sim truth")
        assert match.p.poll() is None, match.output()

        @fuzz(150)
        @given(st.lists(st.tuples(st.sampled_from([TEAM, OTHER]), tails, goal_bytes()),
                        max_size=6))
        @example([(TEAM, tail, GOOD_GOAL) for tail in ISSUE_TAILS])
        def attack(goals):
            sent[0] += len(goals)
            for keys, tail, data in goals:
                client.put(f"{keys.prefix}/planner/goal/{tail}", data)
            assert match.p.poll() is None

        attack()
        time.sleep(0.5)                            # the planner ticks over what arrived
        assert match.p.poll() is None, match.output()

        # still works: robot 0 is driven to a valid goal
        target = (-0.5, 0.8, math.pi / 2)
        goal = MotionGoal(t_ns=0, robot_id=0, target=PoseGoal(x_m=target[0], y_m=target[1],
                                                              theta_rad=target[2]))

        def arrived() -> bool:
            client.bus.publish(TEAM.goal(0), goal)
            now = truth.get(FIELD.sim_truth)
            r = next(r for r in now.robots if (r.team, r.robot_id) == ("blue", 0))
            return math.hypot(r.x_m - target[0], r.y_m - target[1]) < 0.03

        wait_for(arrived, 40, "robot 0 to reach the goal after the fuzz", every_s=0.1)
    finally:
        client.close()
    match.stop(signal.SIGINT)
    print(f"\nmatch host: {sent[0]} fuzzed goals, survived and followed a goal")


# --- smallsize vision --calib bus ----------------------------------------------------------------

_CALIBRATION_FIELDS = ("focal_length", "principal_point_x", "principal_point_y", "distortion",
                       "q0", "q1", "q2", "q3", "tx", "ty", "tz")


def camera_frame_bytes() -> st.SearchStrategy[bytes]:
    """CameraFrames of any camera, size and encoding whose bytes may or may not fit; junk."""
    size = st.integers(1, 6)
    frames = st.builds(
        lambda cam, w, h, enc, fill, n, t: msgspec.msgpack.encode({
            "camera_id": cam, "frame_number": n, "t_capture_ns": t, "width_px": w,
            "height_px": h, "encoding": enc,
            "data": bytes([fill]) * (w * h * 3 if enc == "bgr8" else 7)}),
        st.one_of(st.integers(0, 3), huge_ints), size, size,
        st.sampled_from(["bgr8", "jpeg", "png", "gif"]), st.integers(0, 255), huge_ints,
        huge_ints)
    fields = {"camera_id": huge_ints, "width_px": huge_ints, "encoding": st.text(max_size=5)}
    return st.one_of(frames, junk_bytes, msgpack_of(fields))


def geometry_bytes(good: dict) -> st.SearchStrategy[bytes]:
    """The good rig's geometry with its cameras replaced by any finite calibrations; junk."""
    camera = st.fixed_dictionaries({"camera_id": st.one_of(st.integers(0, 3), huge_ints),
                                    **{k: finite for k in _CALIBRATION_FIELDS}},
                                   optional={"pixel_image_width": st.integers(1, 8),
                                             "pixel_image_height": st.integers(1, 8)})
    geometries = st.lists(camera, max_size=3).map(
        lambda cams: msgspec.msgpack.encode({**good, "cameras": cams}))
    return st.one_of(geometries, junk_bytes, msgpack_of({"t_ns": huge_ints, "cameras": finite}))


def test_vision_survives_fuzzed_geometry_and_frames_and_still_detects(procs):
    from footage import make_footage

    from core.geometry import field
    from core.msgs import CameraFrame, DetectionFrame
    from core.ssl_vision import geometry_of
    foot = make_footage(1)
    geom = geometry_of(field("B"), foot.calibration.cameras.values())
    image = foot.frames[0]
    frame = CameraFrame(camera_id=0, frame_number=1, t_capture_ns=time.monotonic_ns(),
                        width_px=image.shape[1], height_px=image.shape[0], encoding="bgr8",
                        data=image.tobytes())
    port = free_port()
    sent = [0]
    with Bus(BusConfig(listen=(endpoint(port),), connect=())) as bus:
        vision = procs(["vision", "--calib", "bus", "--set", f'bus.connect=["{endpoint(port)}"]'],
                       "vision")
        got = bus.queue(FIELD.detection("*"), DetectionFrame)

        def detects() -> bool:
            bus.publish(FIELD.geometry, geom)
            bus.publish(FIELD.camera_frame(0), frame)
            return any(f.robots for _, f in got.drain())

        wait_for(detects, 30, "detections of the good rig", every_s=0.1)

        @fuzz(80)
        @given(st.lists(st.tuples(tails, camera_frame_bytes()), max_size=4),
               st.lists(geometry_bytes(msgspec.to_builtins(geom)), max_size=2))
        def attack(frames, geometries):
            sent[0] += len(frames) + len(geometries)
            for tail, data in frames:
                bus.put(f"{FIELD.prefix}/camera/{tail}/frame", data)
            for data in geometries:
                bus.put(FIELD.geometry, data)
            assert vision.p.poll() is None

        attack()
        assert vision.p.poll() is None, vision.output()
        got.drain()
        wait_for(detects, 30, "detections after the fuzz", every_s=0.1)
    assert vision.stop() == 0
    out = vision.output()
    assert "Traceback" not in out and "rejected (" in out, out[-2000:]
    assert out.count("rejected (") < 40, out[-2000:]
    print(f"\nvision: {sent[0]} fuzzed frames and geometries, survived")
