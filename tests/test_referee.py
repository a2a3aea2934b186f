"""The game controller edge: Referee ↔ GameState, command counters, the UDP receiver (fuzzed),
``smallsize referee send``, and a HALT sent on loopback stopping a whole team in the sim."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support import REFERENCE, free_udp_port

from core.bus import Bus
from core.clock import NS_PER_S
from core.codec import CodecError
from core.keys import FieldKeys
from core.msgs import GameState, RefCommand, RefStage, TeamInfo
from core.referee import CommandTracker, decode_referee, game_state, referee_proto
from core.udp import Address, open_receiver
from host.config import StackConfig
from host.runtime import Task
from host.scenario_cmd import prepare
from host.stack import build_embedded
from planner.referee import RefereeReceiver
from sim import scenario as sc
from sim.checks import evaluate
from sim.director import Director
from sim.realism import load_preset
from sim.recording import Recording

VECTORS = REFERENCE / "vectors"
SMALLSIZE = Path(sys.executable).with_name("smallsize")


def vector(name: str) -> bytes:
    return (VECTORS / f"{name}.bin").read_bytes()


def test_the_stop_vector_carries_everything_into_game_state():
    s = game_state(decode_referee(vector("referee_stop")), t_ns=7, command_t_ns=3)
    assert (s.t_ns, s.command, s.command_counter, s.command_t_ns) == (7, RefCommand.STOP, 17, 3)
    assert s.stage == RefStage.NORMAL_FIRST_HALF and s.stage_time_left_s == 250.0
    assert (s.designated_x_m, s.designated_y_m) == (1.5, -0.2)
    assert s.blue_on_positive_half and s.next_command == RefCommand.DIRECT_FREE_BLUE
    assert (s.goalkeeper_blue, s.goalkeeper_yellow) == (5, 0)
    assert s.yellow == TeamInfo(name="Yellow Team", score=1, red_cards=0, yellow_cards=1,
                                yellow_card_times_s=(90.0,), timeouts=4, timeout_time_s=300.0,
                                goalkeeper=0, max_allowed_bots=6)
    assert s.blue.score == 2 and s.blue.goalkeeper == 5 and s.blue.yellow_card_times_s == ()
    assert s.source == "gc-test"
    halt = game_state(decode_referee(vector("referee_halt")), 0)
    assert halt.command == RefCommand.HALT and halt.designated_x_m is None
    assert halt.next_command is None


@pytest.mark.parametrize("name", ["referee_stop", "referee_halt"])
def test_game_state_goes_out_as_the_same_referee_packet(name):
    ref = decode_referee(vector(name))
    state = game_state(ref, 0)
    again = referee_proto(state, ref.packet_timestamp, ref.command_timestamp)
    assert again.SerializeToString() == vector(name)


def test_deprecated_and_unknown_commands():
    ref = decode_referee(vector("referee_stop"))
    for number, meaning in ((10, RefCommand.STOP), (15, RefCommand.DIRECT_FREE_BLUE)):
        ref.command = number
        assert game_state(ref, 0).command == meaning
    ref.blue.goalkeeper = 99
    with pytest.raises(CodecError, match="goalkeeper 99"):
        game_state(ref, 0)
    with pytest.raises(CodecError, match="missing packet_timestamp"):
        decode_referee(vector("vision_detection"))   # not this message: required fields missing


def test_the_counter_decides_what_is_a_new_command():
    tracker = CommandTracker()
    stop = game_state(decode_referee(vector("referee_stop")), 1)
    assert tracker.update(stop)[1]
    same = msgspec.structs.replace(stop, t_ns=2, command=RefCommand.FORCE_START,
                                   stage_time_left_s=249.9)
    state, fresh = tracker.update(same)
    assert not fresh and state.command == RefCommand.STOP and state.stage_time_left_s == 249.9
    halt = game_state(decode_referee(vector("referee_halt")), 3)
    assert tracker.update(halt) == (halt, True) and tracker.commands == 2


@pytest.fixture
def receiver():
    port = free_udp_port()
    with Bus() as bus, open_receiver(Address("127.0.0.1", port), "test") as sock:
        yield RefereeReceiver(bus, sock), port


def test_receiver_maps_the_gc_clock_and_counts_garbage(receiver):
    rx, port = receiver
    states = rx.bus.queue(FieldKeys().referee, GameState)
    ref = decode_referee(vector("referee_stop"))
    t0 = time.monotonic_ns()
    sent = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
        for _ in range(3):     # the GC's clock: 1000 s ahead of the epoch reading
            sent.append(time.monotonic_ns())
            ref.packet_timestamp = 1766700000000000 + (sent[-1] - t0) // 1000
            out.sendto(ref.SerializeToString(), ("127.0.0.1", port))
            rx.poll()            # as the receiving loop does: stamped on arrival
            time.sleep(0.02)
        out.sendto(b"\x08\x96\x01", ("127.0.0.1", port))
        deadline = time.monotonic() + 2
        while rx.packets + rx.rejects.total < 4 and time.monotonic() < deadline:
            rx.poll()
            time.sleep(0.002)
    rx.bus.settle()
    got = [s for _, s in states.drain()]
    assert [s.command for s in got] == [RefCommand.STOP] * 3 and rx.tracker.commands == 1
    for state, t in zip(got, sent, strict=True):    # stamped at sending, mapped onto our clock
        assert abs(state.t_ns - t) < 2_000_000
    assert rx.rejects.counts == {"malformed": 1}


@settings(max_examples=150, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(raw=st.binary(max_size=150), command=st.integers(0, 20), counter=st.integers(0, 2**32 - 1),
       stamp=st.integers(0, 2**64 - 1), stage=st.integers(0, 13), keeper=st.integers(0, 40),
       name=st.text(max_size=20), pos=st.tuples(st.floats(width=32), st.floats(width=32)))
def test_fuzzed_packets_never_break_the_receiver(receiver, raw, command, counter, stamp, stage,
                                                 keeper, name, pos):
    rx = receiver[0]
    rx.handle(raw, time.monotonic_ns())
    ref = decode_referee(vector("referee_stop"))
    ref.packet_timestamp, ref.command_counter, ref.stage = stamp, counter, stage
    if command not in (18, 19, 20):
        ref.command = command
    ref.blue.goalkeeper, ref.yellow.name = keeper, name
    ref.designated_position.x, ref.designated_position.y = pos
    rx.handle(ref.SerializeToString(), time.monotonic_ns())
    before = rx.packets
    rx.handle(vector("referee_halt"), time.monotonic_ns())          # still serving
    assert rx.packets == before + 1, rx.rejects.last_error
    assert rx.state.command == RefCommand.HALT


def test_referee_send_puts_a_gc_packet_on_the_wire():
    port = free_udp_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", port))
        sock.settimeout(10)
        done = subprocess.run(
            [str(SMALLSIZE), "referee", "send", "ball-placement-blue", "--to",
             f"127.0.0.1:{port}", "--counter", "41", "--designated", "1.5,-0.5", "--repeat", "2",
             "--interval", "0"], capture_output=True, text=True, timeout=30)
        assert done.returncode == 0, done.stderr
        packets = [decode_referee(sock.recv(65_535)) for _ in range(2)]
    state = game_state(packets[1], 0)
    assert (state.command, state.command_counter) == (RefCommand.BALL_PLACEMENT_BLUE, 41)
    assert (state.designated_x_m, state.designated_y_m) == pytest.approx((1.5, -0.5))
    assert packets[0].command_timestamp == packets[1].command_timestamp
    bad = subprocess.run([str(SMALLSIZE), "referee", "send", "stop", "--to", "127.0.0.1:0"],
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "--to" in bad.stderr


class GameController:
    """Sends a scenario's referee commands as a game controller would: each with a new counter,
    every packet again every 100 ms, stamped by a clock 1000 s ahead running 100 ppm fast."""

    def __init__(self, events, port: int, rec: Recording) -> None:
        self.events = sorted(events, key=lambda e: e.at_s)
        self.out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.port = port
        self.rec = rec
        self.ref = decode_referee(vector("referee_halt"))
        self.counter = 100
        self.last_ns = -1
        self.spoof_at_ns: int | None = None

    def gc_us(self, t_ns: int) -> int:
        return 1_765_700_000_000_000 + 1000 * 10**6 + round(t_ns * (1 + 100e-6) / 1000)

    def send(self, t_ns: int) -> None:
        self.ref.packet_timestamp = self.gc_us(t_ns)
        self.out.sendto(self.ref.SerializeToString(), ("127.0.0.1", self.port))
        self.last_ns = t_ns

    def tick(self, t_ns: int) -> None:
        if self.events and self.events[0].at_s * 1e9 <= t_ns:
            event = self.events.pop(0)
            self.counter += 1
            self.ref.command, self.ref.command_counter = int(event.ref_command()), self.counter
            self.ref.command_timestamp = self.gc_us(t_ns)
            self.rec.referee.append((t_ns / 1e9, event.command))
            if event.command == "HALT":
                self.spoof_at_ns = t_ns + 500_000_000
            self.send(t_ns)
        elif self.spoof_at_ns is not None and t_ns >= self.spoof_at_ns:
            # a packet repeating the HALT's counter with another command is no new command
            self.ref.command = int(RefCommand.FORCE_START)
            self.send(t_ns)
            self.spoof_at_ns = None
        elif t_ns - self.last_ns >= 100_000_000:
            self.send(t_ns)


@pytest.mark.slow
@pytest.mark.alone
def test_halt_on_loopback_stops_every_robot_within_the_referee_halt_bar():
    scenario = sc.load_scenario("referee_halt")
    quiet = msgspec.structs.replace(scenario, referee=())        # commands come over UDP instead
    run = prepare(quiet, StackConfig())
    cfg = run.cfg
    rec = Recording()
    port = free_udp_port()
    step_ns = round(cfg.sim.physics.dt_s * NS_PER_S)
    parts: dict[str, object] = {}

    def referee_task(t_ns: int) -> None:
        parts["gc"].tick(t_ns)
        parts["rx"].poll()

    with open_receiver(Address("127.0.0.1", port), "test") as sock, Bus(cfg.bus) as bus:
        emb = build_embedded(cfg, quiet.spawns(), bus, run.robots,
                             realism=load_preset(cfg.realism), seed=quiet.seed,
                             extra_tasks=[Task("referee", step_ns, referee_task),
                                          Task("director", step_ns,
                                               lambda t: parts["director"].tick(t))])
        parts["gc"] = GameController(scenario.referee, port, rec)
        parts["rx"] = RefereeReceiver(emb.bus, sock, emb.field_keys, now_ns=emb.clock.now_ns)
        parts["director"] = Director(bus, quiet, emb.world, emb.team_keys, emb.field_keys,
                                     emb.radio.period_ns, lambda _: None, rec)
        try:
            emb.loop.run(round(quiet.duration_s * NS_PER_S))
            planner_view = emb.planner._referee.get(emb.field_keys.referee)
        finally:
            parts["gc"].out.close()
    results = evaluate(rec, quiet.checks)
    for r in results:
        print(r.line())
    assert all(r.passed for r in results), [r.line() for r in results]
    rx = parts["rx"]
    assert [name for _, name in rec.referee] == ["FORCE_START", "HALT"]
    assert parts["gc"].spoof_at_ns is None            # the same-counter FORCE_START went out
    assert rx.tracker.commands == 2 and rx.packets >= 30 and rx.rejects.total == 0
    assert planner_view.command == RefCommand.HALT and planner_view.command_counter == 102
    # the GC's clock (1000 s ahead, 100 ppm fast) is mapped onto the sim's
    assert abs(planner_view.t_ns - emb.clock.now_ns()) < 150_000_000
