"""``smallsize replay`` of recordings: republished at any speed, re-stamped to the replay's clock,
paused and sought through ``{field}/replay/control``, never the orders to robots unless asked;
CSV tables; league logs; bad files refused in one line."""

from __future__ import annotations

import csv
import subprocess
import threading
import time

import msgspec
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from support import SMALLSIZE, base_env, endpoint, free_port, wait_for

from core import codec, msgs
from core.bus import Bus, BusConfig
from core.clock import NS_PER_S, SimClock
from core.clocksync import EpochMap
from core.keys import FieldKeys, TeamKeys
from core.mcap_log import Recorder, bus_topics
from core.ssl_log import LogExporter, LogWriter
from host.cli import main
from host.replay_recording_cmd import McapSource, Replayer, SslLogSource, topic_selection

FIELD = FieldKeys()
TEAM = TeamKeys("blue")
MS = 1_000_000


def frame(k: int, t_ns: int) -> msgs.DetectionFrame:
    return msgs.DetectionFrame(camera_id=k % 2, frame_number=k, t_capture_ns=t_ns - 20 * MS,
                               t_sent_ns=t_ns - 5 * MS, robots=(msgs.DetectedRobot(
                                   team="blue", robot_id=1, x_m=k * 0.01, y_m=0.0,
                                   theta_rad=0.0),))


def write_recording(path) -> None:
    """1 s of log time from 10 s: a detection and a world state every 10 ms, a command, a wheel
    packet, a goal and an operator resume every 100 ms."""
    clock = SimClock(10 * NS_PER_S)
    with Recorder(path, bus_topics(FIELD, [TEAM]), clock, chunk_bytes=4000) as rec:
        for k in range(100):
            t = clock.now_ns()
            rec.sample(FIELD.detection(k % 2), codec.encode(frame(k, t)))
            rec.sample(TEAM.world, codec.encode(msgs.WorldState(t_ns=t - 20 * MS)))
            if k % 10 == 0:
                rec.sample(TEAM.command(1), codec.encode(msgs.RobotCommand(
                    t_ns=t, robot_id=1, vx_mps=1.0, vy_mps=0.0, omega_radps=0.0)))
                rec.sample(TEAM.wheels(1), bytes(22))
                rec.sample(TEAM.goal(1), codec.encode(msgs.MotionGoal(
                    t_ns=t, robot_id=1, target=msgs.StopGoal())))
                rec.sample(TEAM.operator, codec.encode(msgs.OperatorCommand(t_ns=t,
                                                                            stop=False)))
            clock.advance(10 * MS)


@pytest.fixture
def recording(tmp_path):
    path = tmp_path / "r.mcap"
    write_recording(path)
    return path


@pytest.fixture
def bus(loopback_port):
    with Bus(BusConfig(listen=(endpoint(loopback_port),))) as b:
        yield b


def test_replay_restamps_to_its_clock_at_any_speed_and_leaves_robot_orders_out(recording, bus):
    everything = bus.queue("smallsize/**", None, maxlen=100_000)
    clock = SimClock(500 * NS_PER_S)
    source = McapSource(recording)
    player = Replayer(bus, source, FIELD, clock, topic_selection(None, None), speed=2.0)
    got = []
    while not player.finished:
        clock.advance(MS)
        player.turn()
        bus.settle()
        got += [(clock.now_ns(), k, p) for k, p in everything.drain()]
    keys = {k.rsplit("/", 1)[0] if k[-1].isdigit() else k for _, k, _ in got}
    assert keys == {"smallsize/field/vision/detection", "smallsize/blue/world"}
    assert player.left_out == 40 and player.published == 200
    # 1 s of recording took 0.5 s of the replay's clock
    assert 0.49 * NS_PER_S <= got[-1][0] - 500 * NS_PER_S <= 0.5 * NS_PER_S + 2 * MS
    for now, key, payload in got:
        if "detection" in key:
            f = codec.decode(msgs.DetectionFrame, payload)
            # recorded 20 ms and 5 ms before its log time: at 2x, 10 ms and 2.5 ms before now
            assert f.t_capture_ns == now - 10 * MS and f.t_sent_ns == now - 2_500_000
            assert f.robots[0].x_m == pytest.approx(f.frame_number * 0.01)
        else:
            assert codec.decode(msgs.WorldState, payload).t_ns == now - 10 * MS


def test_robot_orders_are_replayed_only_when_named(recording, bus):
    inbox = bus.queue("smallsize/blue/**", None, maxlen=10_000)
    clock = SimClock(0)
    player = Replayer(bus, McapSource(recording), FIELD, clock,
                      topic_selection("command,wheels,goal", None), speed=1000.0)
    while not player.finished:
        clock.advance(MS)
        player.turn()
    bus.settle()
    keys = sorted({k for k, _ in inbox.drain()})
    assert keys == sorted([TEAM.goal(1), TEAM.command(1), TEAM.wheels(1)])
    assert topic_selection(None, "world") == topic_selection(None, None) - {"world"}
    assert "command" not in topic_selection(None, None)
    with pytest.raises(ValueError, match="--topics: unknown topic bogus"):
        topic_selection("detection,bogus", None)


def test_pause_resume_seek_and_speed_through_the_control_key(recording, bus, loopback_port):
    frames = bus.queue(FIELD.detection("*"), msgs.DetectionFrame, maxlen=10_000)
    clock = SimClock(0)
    player = Replayer(bus, McapSource(recording), FIELD, clock, topic_selection(None, None),
                      paused=True)
    stop = threading.Event()

    def pump():
        while not stop.is_set():
            player.serve_control()
            time.sleep(0.001)

    thread = threading.Thread(target=pump, daemon=True)
    thread.start()
    try:
        with Bus(BusConfig(listen=(endpoint(free_port()),),
                           connect=(endpoint(loopback_port),))) as ui:
            def ask(**kw) -> msgs.ReplayState:
                return codec.decode(msgs.ReplayState, ui.query(
                    FIELD.replay_control, codec.encode(msgs.ReplayControl(**kw)),
                    timeout_s=5)[0])

            wait_for(lambda: bool(ui.peers()), 10, "the ui session")
            state = ask(op="state")
            assert state.paused and state.position_s == 0 and state.duration_s == 0.99
            clock.advance(300 * MS)
            stop.set()
            thread.join()
            player.turn()
            assert frames.drain() == []                       # paused: nothing goes out
            stop.clear()
            thread = threading.Thread(target=pump, daemon=True)
            thread.start()
            state = ask(op="seek", position_s=0.5)
            assert state.position_s == 0.5
            state = ask(op="speed", speed=4.0)
            assert state.speed == 4.0
            state = ask(op="resume")
            assert not state.paused
            bad = ui.query(FIELD.replay_control, b"\x91\x01", timeout_s=5)[0]
            assert not codec.decode(msgs.ReplayState, bad).ok
    finally:
        stop.set()
        thread.join()
    clock.advance(100 * MS)                       # 0.1 s at 4x: log time 0.5 .. 0.9 s
    player.turn()
    bus.settle()
    numbers = [f.frame_number for _, f in frames.drain()]
    assert numbers == list(range(50, 91))


def test_a_league_log_replays_its_vision_and_referee(reference, bus):
    source = SslLogSource(reference / "vectors" / "log_file.bin", FIELD)
    inbox = bus.queue("smallsize/field/**", None, maxlen=10_000)
    clock = SimClock(0)
    player = Replayer(bus, source, FIELD, clock, topic_selection(None, None), speed=1000.0)
    while not player.finished:
        clock.advance(10 * MS)
        player.turn()
    bus.settle()
    got = inbox.drain()
    assert len(got) == source.count == player.published > 0
    assert {k.split("/")[2] for k, _ in got} <= {"vision", "referee"}


def test_our_own_league_log_replays_every_frame(tmp_path, bus):
    path = tmp_path / "ours.log.gz"
    with LogWriter(path) as writer:
        exporter = LogExporter(writer, EpochMap.now())
        for k in range(30):
            exporter.detection(frame(k, (k + 1) * 16 * MS), (k + 1) * 16 * MS)
    source = SslLogSource(path, FIELD)
    assert source.count == 30
    got = [item.value.frame_number for item in source.items()]
    assert got == list(range(30))


def run_cli(args: list[str], timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([*SMALLSIZE, *args], env=base_env(), capture_output=True, text=True,
                          timeout=timeout)


def test_replay_command_csv_tables_and_bad_files(recording, tmp_path, capsys):
    out = tmp_path / "tables"
    assert main(["replay", str(recording), "--out", str(out)]) == 0
    with open(out / "DetectionFrame.robots.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 100 and rows[3]["parent_row"] == "3" and float(rows[3]["x_m"]) == 0.03
    with open(out / "WheelPacket.csv") as fh:
        assert len(list(csv.DictReader(fh))) == 10
    capsys.readouterr()

    data = recording.read_bytes()
    bad = {"cut.mcap": data[:40], "foreign.mcap": b"PK\x03\x04 a zip, not a recording",
           "notes.txt": b"hello\n", "cut.log": b"SSL_LOG_FI"}
    for name, content in bad.items():
        path = tmp_path / name
        path.write_bytes(content)
        code = main(["replay", str(path), "--set", f'bus.connect=["{endpoint(free_port())}"]'])
        err = capsys.readouterr().err
        assert code == 2, (name, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("smallsize: error: "), (name, err)
        assert str(path) in lines[0]


@pytest.mark.slow
def test_replay_command_republishes_on_a_live_bus(recording, loopback_port):
    with Bus(BusConfig(listen=(endpoint(loopback_port),))) as live:
        frames = live.queue(FIELD.detection("*"), msgs.DetectionFrame, maxlen=10_000)
        commands = live.queue(TEAM.command("*"), None, maxlen=10_000)
        r = run_cli(["replay", str(recording), "--speed", "2",
                     "--set", f'bus.connect=["{endpoint(loopback_port)}"]'])
        assert r.returncode == 0, r.stderr
        time.sleep(0.2)
        got = frames.drain()
        assert commands.drain() == []
    assert len(got) >= 90                               # a few may go out before the link is up
    now = time.monotonic_ns()
    assert all(0 < now - f.t_capture_ns < 30 * NS_PER_S for _, f in got)
    assert "leaving out command, goal, operator, telemetry, wheels" in r.stderr


class _Requests:
    """Stands in for the bus's queryable: queued payloads, replies kept."""

    def __init__(self) -> None:
        self.items: list = []
        self.replies: list[bytes] = []

    def drain(self):
        items, self.items = self.items, []
        return items


class _Request:
    def __init__(self, payload: bytes, replies: list[bytes]) -> None:
        self.payload = payload
        self._replies = replies

    def reply(self, payload: bytes) -> None:
        self._replies.append(payload)


control_payloads = st.one_of(
    st.binary(max_size=64),
    st.builds(msgs.ReplayControl, op=st.sampled_from(["pause", "resume", "seek", "speed",
                                                      "state"]),
              position_s=st.floats(0, 1e12),
              speed=st.floats(*msgs.REPLAY_SPEEDS)).map(codec.encode),
    st.dictionaries(st.text(max_size=8), st.one_of(st.floats(allow_nan=False), st.text(),
                                                   st.integers(-2**63, 2**64 - 1)),
                    max_size=4).map(lambda d: msgspec.msgpack.encode(d)))


@settings(max_examples=60, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(payloads=st.lists(control_payloads, min_size=1, max_size=8))
# a speed of 141 × ran the position past the end; a subnormal speed (5e-324 up) made every
# re-stamped time infinite
@example(payloads=[b"\x83\xa2op\xa5speed\xaaposition_s\xcb\x00\x00\x00\x00\x00\x00\x00\x00"
                   b"\xa5speed\xcb@a\xa0\x00\x00\x00\x00\x00", b""])
@example(payloads=[b"\x83\xa2op\xa5speed\xaaposition_s\xcb\x00\x00\x00\x00\x00\x00\x00\x00"
                   b"\xa5speed\xcb\x00\x00\x00\x00\x00@a\xa0"])
def test_control_fuzz_never_breaks_the_replay(recording, payloads):
    requests = _Requests()
    fake_bus = type("FakeBus", (), {"queryable": lambda self, key: requests,
                                    "put": lambda self, k, p: None,
                                    "publish": lambda self, k, m: None})()
    clock = SimClock(0)
    player = Replayer(fake_bus, McapSource(recording), FIELD, clock, topic_selection(None, None))
    for payload in payloads:
        requests.items.append(_Request(payload, requests.replies))
        clock.advance(7 * MS)
        player.turn()
    assert len(requests.replies) == len(payloads)
    for reply in requests.replies:
        state = codec.decode(msgs.ReplayState, reply)
        assert 0 <= state.position_s <= state.duration_s
    player.apply(msgs.ReplayControl(op="resume"))
    player.apply(msgs.ReplayControl(op="speed", speed=1000.0))
    for _ in range(100):                        # still plays to the end afterwards
        clock.advance(100 * MS)
        player.turn()
    assert player.finished
