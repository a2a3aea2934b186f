"""RadioNode in-process on one bus: conversion, keep-alive, timeout, halt, saturation, status,
authentication against the robot firmware; and the plumbing of the radio processes (bus helpers,
paced loop)."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.config import RobotConfig
from control.firmware import Firmware
from control.kinematics import WheelLayout
from core import packet
from core.bus import (
    HOST_ENDPOINT,
    Bus,
    BusConfig,
    Qos,
    part_config,
    router_config,
)
from core.config import ConfigError
from core.keys import FieldKeys, TeamKeys, key_id
from core.msgs import GameState, RefCommand, RobotCommand, RobotStatus
from host.runtime import run_paced
from radio.config import RadioConfig
from radio.node import HALT_REPEATS, RadioNode

pytestmark = pytest.mark.timeout(60)

MS = 1_000_000
HALF_STEP = packet.WHEEL_SPEED_STEP_RADPS / 2 + 1e-9
KEY_HEX = "6b3f0c1d2e4a59687788990aabbccdde0f1e2d3c4b5a69788796a5b4c3d2e1f0"
KEY = bytes.fromhex(KEY_HEX)
LAYOUT = WheelLayout.from_config(RobotConfig())


class FakeClock:
    def __init__(self, t_ns: int = 0) -> None:
        self.t_ns = t_ns

    def now_ns(self) -> int:
        return self.t_ns


class Rig:
    """One bus holding the node, a planner stand-in and a listener on the wheel packets."""

    def __init__(self, robot_ids=(0, 1, 2), clock=None, cfg=None) -> None:
        self.bus = Bus()
        self.keys = TeamKeys("blue")
        self.field = FieldKeys()
        self.wheels = self.bus.queue(self.keys.wheels("*"))
        self.clock = clock
        self.status = self.bus.latest(self.keys.status("*"), RobotStatus)
        self.node = RadioNode(self.bus, "blue", dict.fromkeys(robot_ids, RobotConfig()), cfg,
                              self.field, self.keys, clock=clock)

    def command(self, robot_id, vx=0.0, vy=0.0, omega=0.0, key_id=None, t_ns=None,
                **kw) -> None:
        """A command stamped ``t_ns`` (default: the clock's now, 0 in lock-step)."""
        if t_ns is None:
            t_ns = self.clock.now_ns() if self.clock is not None else 0
        self.bus.publish(self.keys.command(robot_id if key_id is None else key_id),
                         RobotCommand(t_ns=t_ns, robot_id=robot_id, vx_mps=vx, vy_mps=vy,
                                      omega_radps=omega, **kw))
        self.bus.settle()

    def referee(self, command: RefCommand) -> None:
        self.bus.publish(self.field.referee, GameState(t_ns=0, command=command))
        self.bus.settle()

    def tick(self, t_ns: int) -> None:
        self.node.tick(t_ns)
        self.bus.settle()

    def packets(self, key=None) -> dict[int, list]:
        """Wheel packets sent since the last call, decoded, per robot id."""
        self.bus.settle()
        out: dict[int, list] = {}
        for k, data in self.wheels.drain():
            out.setdefault(key_id(k), []).append(packet.decode_wheels(data, key))
        return out

    def raw_packets(self) -> list[tuple[int, bytes]]:
        self.bus.settle()
        return [(key_id(k), d) for k, d in self.wheels.drain()]

    def report(self, fw: Firmware, t_ns: int, k: int = 0) -> None:
        """Publish robot k's telemetry as the robot (or the sim) would."""
        self.bus.put(self.keys.telemetry(fw.robot_ids[k]), fw.telemetry(k, t_ns, battery_mv=16_000))
        self.bus.settle()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.bus.close()


def expected_wheels(vx, vy, omega) -> np.ndarray:
    return LAYOUT.wheel_speeds(LAYOUT.saturate(np.array([vx, vy, omega])))


# --- conversion ----------------------------------------------------------------------------------

@settings(derandomize=True, max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-8, 8), st.floats(-8, 8), st.floats(-60, 60)),
                min_size=3, max_size=3))
def test_commands_become_saturated_wheel_speeds(body):
    r = Rig()
    try:
        for robot_id, (vx, vy, om) in enumerate(body):
            r.command(robot_id, vx, vy, om)
        r.tick(10 * MS)
        got = r.packets()
        for robot_id, (vx, vy, om) in enumerate(body):
            (pkt,) = got[robot_id]
            np.testing.assert_allclose(pkt.wheel_speeds_radps, expected_wheels(vx, vy, om),
                                       atol=HALF_STEP)
            assert pkt.team == "blue" and pkt.robot_id == robot_id and not pkt.halt
    finally:
        r.bus.close()


def test_kick_chip_and_dribbler_are_carried(rig):
    rig.command(1, 0.5, 0.0, 0.0, kick_speed_mps=3.0, chip=True, dribbler_pct=40.0)
    rig.tick(10 * MS)
    (pkt,) = rig.packets()[1]
    assert (pkt.kick_armed, pkt.chip, pkt.dribbler) == (True, True, True)
    assert pkt.kick_speed_mps == pytest.approx(3.0) and pkt.dribbler_pct == 40.0
    assert pkt.host_time_ms == 10


def test_saturation_keeps_the_direction(rig):
    vx, vy, om = 6.0, -4.0, 30.0                 # far beyond the 150 rad/s wheel limit
    raw = LAYOUT.wheel_speeds(np.array([vx, vy, om]))
    assert np.abs(raw).max() > 2 * LAYOUT.max_wheel_speed_radps
    rig.command(0, vx, vy, om)
    rig.tick(10 * MS)
    w = np.array(rig.packets()[0][0].wheel_speeds_radps)
    assert np.abs(w).max() == pytest.approx(LAYOUT.max_wheel_speed_radps, abs=HALF_STEP)
    body, _ = LAYOUT.body_velocity(w)
    np.testing.assert_allclose(body / np.linalg.norm(body),
                               np.array([vx, vy, om]) / np.linalg.norm([vx, vy, om]), atol=1e-4)


# --- keep-alive, timeout, halt -------------------------------------------------------------------

def test_keep_alive_then_zero_after_the_command_timeout(rig):
    rig.command(2, 0.4, 0.0, 1.0, t_ns=10 * MS)
    want = expected_wheels(0.4, 0.0, 1.0)
    seqs = []
    for k in range(1, 16):                       # ticks at 10 .. 150 ms; command arrived at 10
        t = 10 * k * MS
        rig.tick(t)
        (pkt,) = rig.packets()[2]
        seqs.append(pkt.seq)
        live = t - 10 * MS <= round(RadioConfig().command_timeout_s * 1e9)
        np.testing.assert_allclose(pkt.wheel_speeds_radps, want if live else 0.0,
                                   atol=HALF_STEP, err_msg=f"t = {t / MS} ms")
    assert seqs == list(range(15))               # one packet per tick, keep-alives included


def test_halt_on_referee_halt_and_back(rig):
    rig.command(0, 1.0, 0.0, 0.0, kick_speed_mps=2.0)
    rig.referee(RefCommand.HALT)
    assert rig.node.halted()
    rig.tick(10 * MS)
    for pkts in rig.packets().values():
        (pkt,) = pkts
        assert pkt.halt and pkt.wheel_speeds_radps == (0.0, 0.0, 0.0, 0.0)
        assert not pkt.kick_armed and pkt.kick_speed_mps == 0.0
    rig.referee(RefCommand.STOP)
    rig.command(0, 1.0, 0.0, 0.0)
    rig.tick(20 * MS)
    (pkt,) = rig.packets()[0]
    assert not pkt.halt
    np.testing.assert_allclose(pkt.wheel_speeds_radps, expected_wheels(1.0, 0, 0), atol=HALF_STEP)


def test_real_time_mode_sends_on_arrival_and_keeps_alive_per_period():
    clock = FakeClock(1000 * MS)
    r = Rig(robot_ids=(0, 1), clock=clock)
    try:
        r.command(0, 0.0, 0.0, 2.0)              # forwarded inside publish, stamped by the clock
        (pkt,) = r.packets()[0]
        assert pkt.seq == 0 and pkt.host_time_ms == 1000
        np.testing.assert_allclose(pkt.wheel_speeds_radps, expected_wheels(0, 0, 2.0),
                                   atol=HALF_STEP)
        clock.t_ns = 1005 * MS
        r.tick(clock.t_ns)                       # robot 0 was served 5 ms ago: only robot 1
        assert set(r.packets()) == {1}
        clock.t_ns = 1010 * MS
        r.tick(clock.t_ns)                       # a period after the command: keep-alive
        got = r.packets()
        assert got[0][0].seq == 1
        np.testing.assert_allclose(got[0][0].wheel_speeds_radps, pkt.wheel_speeds_radps)
        clock.t_ns = 1200 * MS
        r.tick(clock.t_ns)
        assert r.packets()[0][0].wheel_speeds_radps == (0.0, 0.0, 0.0, 0.0)
    finally:
        r.bus.close()


def test_stop_all_halts_every_robot_and_then_sends_nothing():
    clock = FakeClock(50 * MS)
    r = Rig(robot_ids=(0, 3), clock=clock)
    try:
        r.node.stop_all(clock.t_ns)
        got = r.packets()
        assert set(got) == {0, 3}
        for pkts in got.values():              # repeated: one lost packet must not matter
            assert len(pkts) == HALT_REPEATS and all(p.halt for p in pkts)
            assert [p.seq for p in pkts] == list(range(HALT_REPEATS))
        r.command(0, 1.0, 0.0, 0.0)
        r.tick(60 * MS)
        assert r.packets() == {}
    finally:
        r.bus.close()


# --- telemetry and bad input ---------------------------------------------------------------------

def test_telemetry_becomes_robot_status(rig):
    tel = packet.encode_telemetry(packet.Telemetry(
        team="blue", robot_id=1, last_seq=41, robot_time_ms=777,
        wheel_speeds_radps=(1.5, -2.0, 3.25, 0.0), battery_mv=15800, ball_in_dribbler=True,
        kicker_charged=True))
    rig.bus.put(rig.keys.telemetry(1), tel)
    rig.bus.settle()
    rig.tick(10 * MS)
    status = rig.status.get(rig.keys.status(1))
    assert status is not None
    assert (status.robot_id, status.team, status.last_seq) == (1, "blue", 41)
    assert status.battery_v == pytest.approx(15.8)
    assert status.wheel_speeds_radps == (1.5, -2.0, 3.25, 0.0)
    assert status.ball_in_dribbler and status.kicker_charged and not status.watchdog_tripped
    assert 0.0 <= status.packet_loss <= 1.0


def test_a_tick_without_telemetry_sends_first_and_leaves_the_replies_to_fold_telemetry(rig):
    """The lock-step stacks' order: packets out, then the telemetry (after the packets)."""
    rig.command(1, vx=0.5)
    rig.bus.put(rig.keys.telemetry(1), packet.encode_telemetry(packet.Telemetry(
        team="blue", robot_id=1, last_seq=7, robot_time_ms=1,
        wheel_speeds_radps=(0.0, 0.0, 0.0, 0.0), battery_mv=16000)))
    rig.bus.settle()
    rig.node.tick(10 * MS, telemetry=False)
    rig.bus.settle()
    assert len(rig.wheels.drain()) == 3                      # every robot's packet went out
    assert rig.status.get(rig.keys.status(1)) is None        # the reply is not taken yet
    rig.node.fold_telemetry(10 * MS)
    rig.bus.settle()
    assert rig.status.get(rig.keys.status(1)).last_seq == 7


def test_bad_commands_and_telemetry_are_counted_not_fatal(rig):
    rig.command(1, 1.0, 0.0, 0.0, key_id="one")        # non-numeric id in the key
    rig.command(1, 1.0, 0.0, 0.0, key_id=2)            # key and message disagree
    rig.bus.put(rig.keys.telemetry(0), b"\x5b\x01garbage")
    rig.bus.put(rig.keys.telemetry("x"), bytes(22))
    rig.bus.put(rig.keys.telemetry("²"), packet.encode_telemetry(packet.Telemetry(
        team="blue", robot_id=2, last_seq=0, robot_time_ms=0, battery_mv=1,
        wheel_speeds_radps=(0.0, 0.0, 0.0, 0.0))))      # int("²") raises: once a crash
    rig.bus.put(rig.keys.telemetry(1), packet.encode_telemetry(packet.Telemetry(
        team="yellow", robot_id=1, last_seq=0, robot_time_ms=0, battery_mv=1,
        wheel_speeds_radps=(0.0, 0.0, 0.0, 0.0))))      # the other team's robot 1
    rig.bus.settle()
    rig.tick(10 * MS)
    assert rig.node.rejected_commands == 2
    assert rig.node.telemetry_errors == 4
    assert rig.status.get(rig.keys.status(1)) is None
    assert rig.node.rejects.counts["telemetry key"] == 2
    for pkts in rig.packets().values():                # nobody moves on a rejected command
        assert pkts[0].wheel_speeds_radps == (0.0, 0.0, 0.0, 0.0)


def test_bad_config_is_a_config_error():
    bus = Bus()
    try:
        with pytest.raises(ConfigError, match=r"'rate_hz'"):      # refused by RadioConfig itself
            RadioNode(bus, "blue", {0: RobotConfig()}, RadioConfig(rate_hz=0.0))
        with pytest.raises(ConfigError, match=r"team\.robot_ids"):
            RadioNode(bus, "blue", {16: RobotConfig()})
    finally:
        bus.close()


# --- authentication against the robot firmware ---------------------------------------------------

def test_keyed_packets_verify_and_every_bad_one_is_rejected(monkeypatch):
    monkeypatch.setenv("SMALLSIZE_BLUE_KEY", KEY_HEX)
    r = Rig(robot_ids=(0,))
    plain_env = None
    keyed = Firmware(1, "blue", [0], key=KEY)
    try:
        r.tick(0)                        # the radio does not know the robot's boot nonce yet
        (_, poll), = r.raw_packets()
        assert keyed.receive(0, poll, 0) == (False, "unbound")
        r.report(keyed, MS)              # its telemetry tells it; the next packets are bound
        r.tick(5 * MS)
        assert r.node.writer.bound(0) and r.node.rebinds == 1
        r.raw_packets()
        recorded = []
        for k in range(1, 21):
            r.command(0, 0.3, 0.0, 0.0)
            r.tick(10 * k * MS)
            recorded += [d for _, d in r.raw_packets()]
        assert all(len(d) == packet.WHEEL_TAGGED_SIZE and d[1] == packet.VERSION_BOUND
                   for d in recorded)
        for k, data in enumerate(recorded, start=1):
            assert keyed.receive(0, data, 10 * k * MS) == (True, "accepted")
        # the same packets at a robot without the key, or with another key: all rejected
        wrong = Firmware(1, "blue", [0], key=bytes(32))
        keyless = Firmware(1, "blue", [0])
        for data in recorded:
            assert wrong.receive(0, data, MS) == (False, "tag")
            assert keyless.receive(0, data, MS) == (False, "tag")
        # replayed, now and after the robot's watchdog tripped
        t = 210 * MS
        for data in recorded:
            assert not keyed.receive(0, data, t)[0]
        t += 500 * MS
        for data in recorded:
            assert not keyed.receive(0, data, t)[0]
        # untagged packets from a radio without the key
        monkeypatch.delenv("SMALLSIZE_BLUE_KEY")
        plain_env = Rig(robot_ids=(0,))
        plain_env.tick(t)
        (_, untagged), = plain_env.raw_packets()
        assert keyed.receive(0, untagged, t) == (False, "tag")
        c = keyed.counts(0)
        assert c["accepted"] == len(recorded)
        assert c["replay"] + c["stale"] == 2 * len(recorded) and c["tag"] == 1
        assert c["unbound"] == 1
    finally:
        r.bus.close()
        if plain_env is not None:
            plain_env.bus.close()


def test_restarted_keyed_radio_is_followed_and_old_recordings_stay_rejected(monkeypatch):
    """A restarted radio starts its sequence numbers at 0 again; the keyed robot takes it once
    its watchdog has tripped because the host time moved on, and still refuses every packet
    recorded from the first radio (their sequence numbers now look newer)."""
    monkeypatch.setenv("SMALLSIZE_BLUE_KEY", KEY_HEX)
    fw = Firmware(1, "blue", [0], key=KEY)
    nonce = fw.boot_nonce[0]
    first = Rig(robot_ids=(0,))
    recorded = []
    try:
        first.report(fw, 0)
        first.tick(0)                            # an unbound poll, then bound from here on
        first.raw_packets()
        for k in range(1, 301):
            first.tick(10 * k * MS)
            for _, data in first.raw_packets():
                recorded.append(data)
                assert fw.receive(0, data, 10 * k * MS)[0]
    finally:
        first.bus.close()
    assert packet.decode_wheels(recorded[-1], KEY, nonce).seq == 300
    second = Rig(robot_ids=(0,))
    try:
        t = 3000 * MS + 40 * MS                  # 40 ms after the last packet: not yet tripped
        second.report(fw, t)
        second.tick(t)                           # a new radio learns the nonce again
        (_, poll), = second.raw_packets()
        assert fw.receive(0, poll, t) == (False, "unbound")
        t += 10 * MS
        second.tick(t)
        (_, early), = second.raw_packets()
        assert fw.receive(0, early, t) == (False, "stale")
        t += 100 * MS                            # watchdog tripped
        second.tick(t)
        (_, data), = second.raw_packets()
        assert packet.decode_wheels(data, KEY, nonce).seq == 2
        assert fw.receive(0, data, t) == (True, "accepted")
        outcomes = {fw.receive(0, old, t + MS)[1] for old in recorded[2:]}
        assert outcomes == {"stale"}             # seqs 3..300 are "newer" than 2, yet refused
        t += 500 * MS                            # and after another silence too
        assert {fw.receive(0, old, t)[1] for old in recorded} == {"stale"}
    finally:
        second.bus.close()


# --- bus helpers ---------------------------------------------------------------------------------

def test_part_config_joins_the_host_only_when_nothing_is_configured():
    assert part_config(BusConfig()).connect == (HOST_ENDPOINT,)
    assert HOST_ENDPOINT == "tcp/127.0.0.1:7447"
    fixed = BusConfig(listen=("tcp/127.0.0.1:7600",))
    assert part_config(fixed) == fixed
    given_connect = BusConfig(connect=("tcp/127.0.0.1:7601",))
    assert part_config(given_connect) == given_connect


def test_router_config_is_a_loopback_router_without_multicast():
    cfg = router_config(BusConfig())
    assert (cfg.mode, cfg.listen, cfg.multicast_scouting) == ("router", (HOST_ENDPOINT,), False)
    assert router_config(BusConfig(listen=("tcp/127.0.0.1:7602",))).listen == (
        "tcp/127.0.0.1:7602",)


def test_subscribe_hands_own_samples_over_inside_put_and_counts_errors():
    bus = Bus(qos=Qos(express=False))
    seen = []
    try:
        bus.subscribe("t/cb/*", lambda key, data: seen.append((key, data, threading.get_ident())))
        bus.subscribe("t/cb/bad", lambda key, data: 1 / 0)
        bus.put("t/cb/1", b"one")
        assert seen == [("t/cb/1", b"one", threading.get_ident())]   # synchronous, this thread
        bus.put("t/cb/bad", b"x")
        assert bus.callback_errors == 1 and "ZeroDivisionError" in bus.last_callback_error
        assert len(seen) == 2
    finally:
        bus.close()


def test_qos_names_are_checked():
    from core.bus import BusError
    with pytest.raises(BusError, match="congestion"):
        Qos(congestion="maybe")
    with pytest.raises(BusError, match="priority"):
        Qos(priority="urgent")


# --- paced loop ----------------------------------------------------------------------------------

class SleepClock(FakeClock):
    """A clock whose sleep advances it, with a hook that makes some ticks slow."""

    def __init__(self) -> None:
        super().__init__(0)
        self.slept = 0

    def sleep(self, s: float) -> None:
        self.t_ns += round(s * 1e9)
        self.slept += 1


def test_run_paced_keeps_absolute_deadlines_and_skips_when_late():
    clock = SleepClock()
    ticks = []

    def tick(t):
        ticks.append(t)
        clock.t_ns += 1 * MS if len(ticks) != 5 else 35 * MS   # the fifth tick overruns

    stats = run_paced(tick, 10 * MS, clock, lambda: len(ticks) >= 10, sleep=clock.sleep)
    assert ticks[:5] == [0, 10 * MS, 20 * MS, 30 * MS, 40 * MS]
    assert ticks[5] == 75 * MS                   # deadline 70 ran at once; 50 and 60 were dropped
    assert ticks[6:] == [80 * MS, 90 * MS, 100 * MS, 110 * MS]
    assert (stats.ticks, stats.skipped) == (10, 2)
    with pytest.raises(ValueError, match="period_ns"):
        run_paced(tick, 0, clock, lambda: True)
