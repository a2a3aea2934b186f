"""Robot firmware: packet validation, sequence rules, counters, watchdog, halt, PID drive."""

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.config import RobotConfig
from control.firmware import Firmware
from control.kinematics import WheelLayout
from control.pid import Pid
from core import packet

MS = 1_000_000
KEY = b"0123456789abcdef"
NONCE = 0x5EED_0001         # the boot nonce of keyed robots built with ``keyed()``
SPEEDS = (40.0, -30.0, 20.0, -10.0)


def wheel_packet(seq, robot_id=3, team="blue", speeds=SPEEDS, key=None, nonce=NONCE,
                 **flags) -> bytes:
    return packet.encode_wheels(packet.WheelPacket(
        team=team, robot_id=robot_id, seq=seq, host_time_ms=seq, wheel_speeds_radps=speeds,
        **flags), key, nonce if key is not None else 0)


def keyed(n_robots=1, team="blue", robot_ids=(3,), key=KEY, nonces=None, **kw) -> Firmware:
    """Firmware whose keyed robots boot with ``NONCE``, or with the nonces of ``nonces`` in turn."""
    source = iter(nonces) if nonces is not None else None
    return Firmware(n_robots, team, list(robot_ids), key=key,
                    nonce_source=(lambda: next(source)) if source else (lambda: NONCE), **kw)


def recrc(data: bytearray) -> bytes:
    data[20:22] = packet.crc16_ccitt_false(data[:20]).to_bytes(2, "little")
    return bytes(data)


class Motor:
    """First-order DC wheel: ω' = (K·pwm − ω)/τ, K = 180 rad/s per unit PWM, τ = 30 ms."""

    def __init__(self, shape):
        self.omega = np.zeros(shape)

    def apply(self, pwm, dt_s=1e-3):
        self.omega += dt_s / 0.03 * (180.0 * pwm - self.omega)


def run(fw, motor, t0_ns, steps, stream=None):
    """Step firmware and motor at 1 kHz from t0_ns; ``stream(k, t_ns)`` may send packets."""
    trace = []
    for k in range(steps):
        t = t0_ns + k * MS
        if stream:
            stream(k, t)
        motor.apply(fw.step(t, motor.omega))
        trace.append(motor.omega.copy())
    return np.array(trace)


@pytest.fixture
def fw():
    return Firmware(2, "blue", [3, 5])


def corrupted(kind: str) -> bytes:
    data = bytearray(wheel_packet(10))
    if kind == "magic":
        data[0] = 0x5B
        return recrc(data)
    if kind == "version":
        data[1] = 3
        return recrc(data)
    if kind == "crc":
        data[12] ^= 0x01
        return bytes(data)
    if kind == "length":
        return bytes(data[:21])
    if kind == "tag":
        return wheel_packet(10, key=b"fedcba9876543210")
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["magic", "version", "crc", "length", "tag"])
def test_bad_packets_are_rejected_and_counted(kind):
    is_keyed = kind == "tag"
    fw = keyed(2, robot_ids=[3, 5]) if is_keyed else Firmware(2, "blue", [3, 5])
    assert fw.receive(0, corrupted(kind), 0) == (False, kind)
    assert fw.receive(0, corrupted(kind), MS) == (False, kind)
    assert fw.counts(0)[kind] == 2
    assert fw.counts(0)["accepted"] == 0
    np.testing.assert_array_equal(fw.setpoint_radps, 0.0)
    good = wheel_packet(11, key=KEY if is_keyed else None)
    assert fw.receive(0, good, 2 * MS) == (True, "accepted")
    np.testing.assert_allclose(fw.setpoint_radps[0], SPEEDS)


def test_untagged_packet_is_refused_by_a_keyed_robot():
    fw = keyed()
    assert fw.receive(0, wheel_packet(1), 0) == (False, "tag")
    assert fw.receive(0, wheel_packet(1, key=KEY), 0) == (True, "accepted")


def test_a_keyed_robot_takes_only_packets_bound_to_this_boot():
    fw = keyed(nonces=[0x1111_1111, 0x2222_2222])
    assert fw.boot_nonce == [0x1111_1111]
    tele = packet.decode_telemetry(fw.telemetry(0, 5 * MS, battery_mv=16_000), KEY)
    assert tele.boot_nonce == 0x1111_1111                 # what the host learns and echoes
    assert fw.receive(0, wheel_packet(1, key=KEY, nonce=0), 0) == (False, "unbound")  # a poll
    recording = [wheel_packet(s, key=KEY, nonce=0x1111_1111) for s in range(2, 150)]
    assert all(fw.receive(0, d, s * MS)[0] for s, d in enumerate(recording, start=2))
    fw.reboot(0)
    assert fw.boot_nonce == [0x2222_2222]
    assert packet.decode_telemetry(fw.telemetry(0, 0, battery_mv=1), KEY).boot_nonce == \
        0x2222_2222
    # the whole recording, replayed after the reboot at any pace: nothing is accepted
    results = [fw.receive(0, d, (200 + k) * MS) for k, d in enumerate(recording)]
    assert results == [(False, "tag")] * len(recording)
    assert fw.counts(0)["accepted"] == len(recording)     # only the ones before the reboot
    # the host, having read the new nonce from the telemetry, is followed at once
    assert fw.receive(0, wheel_packet(3, key=KEY, nonce=0x2222_2222), 400 * MS) == \
        (True, "accepted")


def test_unkeyed_robots_keep_version_1_and_refuse_version_2():
    fw = Firmware(1, "blue", [3], nonce_source=lambda: 7)
    assert fw.boot_nonce == [packet.NONCE_UNBOUND]        # no key: no nonce is drawn
    assert len(fw.telemetry(0, 0, battery_mv=1)) == packet.TELEMETRY_SIZE
    assert fw.receive(0, wheel_packet(1, key=KEY), 0) == (False, "tag")
    assert fw.receive(0, wheel_packet(1), 0) == (True, "accepted")


def test_default_boot_nonces_are_random_and_never_zero():
    fw = Firmware(32, ["blue"] * 16 + ["yellow"] * 16, list(range(16)) * 2, key=KEY)
    assert all(0 < n < 2**32 for n in fw.boot_nonce) and len(set(fw.boot_nonce)) == 32
    before = list(fw.boot_nonce)
    for k in range(32):
        fw.reboot(k)
    assert all(a != b for a, b in zip(before, fw.boot_nonce, strict=True))
    with pytest.raises(ValueError, match="nonce"):
        Firmware(1, "blue", [1], key=KEY, nonce_source=lambda: 0)


def test_packets_for_another_robot_are_rejected(fw):
    assert fw.receive(0, wheel_packet(1, robot_id=5), 0) == (False, "address")
    assert fw.receive(0, wheel_packet(1, team="yellow"), 0) == (False, "address")
    assert fw.receive(1, wheel_packet(1, robot_id=5), 0) == (True, "accepted")
    assert fw.counts(0)["address"] == 2 and fw.counts(1)["accepted"] == 1
    np.testing.assert_array_equal(fw.setpoint_radps[0], 0.0)


def test_replayed_and_stale_sequence_numbers_are_rejected(fw):
    assert fw.receive(0, wheel_packet(100), 0)[0]
    assert fw.receive(0, wheel_packet(100, speeds=(1, 1, 1, 1)), MS) == (False, "replay")
    assert fw.receive(0, wheel_packet(99, speeds=(1, 1, 1, 1)), 2 * MS) == (False, "stale")
    assert fw.receive(0, wheel_packet(100 - 32768 + 65536, speeds=(1, 1, 1, 1)),
                      3 * MS) == (False, "stale")  # exactly half the circle: not newer
    np.testing.assert_allclose(fw.setpoint_radps[0], SPEEDS)  # the last good set point holds
    assert fw.receive(0, wheel_packet(101, speeds=(1, 2, 3, 4)), 4 * MS)[0]
    np.testing.assert_allclose(fw.setpoint_radps[0], (1, 2, 3, 4))
    c = fw.counts(0)
    assert (c["accepted"], c["replay"], c["stale"]) == (2, 1, 2)


def test_sequence_numbers_wrap_around(fw):
    assert fw.receive(0, wheel_packet(65534), 0)[0]
    assert fw.receive(0, wheel_packet(65535), MS)[0]
    assert fw.receive(0, wheel_packet(0), 2 * MS)[0]
    assert fw.receive(0, wheel_packet(1), 3 * MS)[0]
    assert fw.receive(0, wheel_packet(65535), 4 * MS) == (False, "stale")
    assert fw.last_seq[0] == 1


def test_resync_after_watchdog_only_without_key():
    plain = Firmware(1, "blue", [3])
    bound = keyed(nonces=[NONCE, NONCE + 1])
    for f, key in ((plain, None), (bound, KEY)):
        assert f.receive(0, wheel_packet(5000, key=key), 0)[0]
        assert f.receive(0, wheel_packet(10, key=key), 50 * MS) == (False, "stale")
    # after 100 ms of silence the host may have restarted its counter
    assert plain.receive(0, wheel_packet(10), 100 * MS) == (True, "accepted")
    assert bound.receive(0, wheel_packet(10, key=KEY), 100 * MS) == (False, "stale")
    bound.reboot(0)                   # a new boot nonce: the old binding is gone too
    assert bound.receive(0, wheel_packet(10, key=KEY), 101 * MS) == (False, "tag")
    assert bound.receive(0, wheel_packet(10, key=KEY, nonce=NONCE + 1), 102 * MS) == \
        (True, "accepted")


@pytest.mark.parametrize("arithmetic", ["fixed", "float"])
def test_good_stream_drives_the_wheels_to_the_set_point(arithmetic):
    fw = Firmware(2, "blue", [3, 5], arithmetic=arithmetic)
    motor = Motor((2, 4))

    def stream(k, t):
        if k % 10 == 0:  # 100 Hz commands
            fw.receive(0, wheel_packet(k // 10 + 1), t)
            fw.receive(1, wheel_packet(k // 10 + 1, robot_id=5, speeds=(-5.0, 5.0, 0.0, 80.0)),
                       t)

    trace = run(fw, motor, 0, 300, stream)
    np.testing.assert_allclose(trace[-1, 0], SPEEDS, atol=0.2)
    np.testing.assert_allclose(trace[-1, 1], (-5.0, 5.0, 0.0, 80.0), atol=0.2)
    assert not fw.watchdog_tripped.any()
    assert np.abs(trace[:40, 0] - SPEEDS).max() > 10  # it starts from rest


def test_watchdog_trips_exactly_100ms_after_the_last_good_packet():
    fw = Firmware(1, "blue", [3])
    fw.receive(0, wheel_packet(1), 190 * MS)
    fw.step(190 * MS + 100 * MS - 1, np.zeros((1, 4)))
    assert not fw.watchdog_tripped[0]
    fw.step(190 * MS + 100 * MS, np.zeros((1, 4)))
    assert fw.watchdog_tripped[0]


def test_watchdog_stops_the_wheels_after_the_last_good_packet():
    fw = Firmware(2, "blue", [3, 5])
    motor = Motor((2, 4))

    kick_before = []

    def stream(k, t):
        if k % 10 == 0:
            if k <= 190:  # robot 0 hears its last packet at 190 ms
                fw.receive(0, wheel_packet(k + 1, kick_speed_mps=2.0), t)
            fw.receive(1, wheel_packet(k + 1, robot_id=5), t)
        if k == 289:
            kick_before.append(float(fw.kick_speed_mps[0]))

    trace = run(fw, motor, 0, 500, stream)
    last_ms = 190
    # robot 0 keeps its set point until the watchdog, then brakes to a stop
    np.testing.assert_allclose(trace[last_ms + 99, 0], SPEEDS, atol=0.2)
    assert np.abs(trace[last_ms + 100 + 60, 0]).max() < 0.5
    assert np.abs(trace[-1, 0]).max() < 0.01
    assert fw.watchdog_tripped.tolist() == [True, False]
    assert kick_before == [2.0] and fw.kick_speed_mps[0] == 0.0  # kicker disarmed too
    # robot 1 kept receiving and kept driving
    np.testing.assert_allclose(trace[-1, 1], SPEEDS, atol=0.2)
    tele = packet.decode_telemetry(fw.telemetry(0, 500 * MS, battery_mv=15_800))
    assert tele.watchdog_tripped and not tele.halted


def test_watchdog_holds_at_boot():
    fw = Firmware(1, "blue", [3])
    motor = Motor((1, 4))
    motor.omega[:] = 50.0  # pushed by hand before any command arrived
    trace = run(fw, motor, 0, 200)
    assert fw.watchdog_tripped[0]
    assert np.abs(trace[-1]).max() < 0.1


@pytest.mark.parametrize("arithmetic", ["fixed", "float"])
def test_halt_brakes_to_zero(arithmetic):
    fw = Firmware(1, "blue", [3], arithmetic=arithmetic)
    motor = Motor((1, 4))
    seq = iter(range(1, 10_000))

    def stream(k, t):
        if k % 10 == 0:
            halt = k >= 200
            fw.receive(0, wheel_packet(next(seq), kick_speed_mps=3.0, dribbler_pct=50.0,
                                       kick_armed=True, halt=halt), t)

    trace = run(fw, motor, 0, 400, stream)
    np.testing.assert_allclose(trace[199, 0], SPEEDS, atol=0.2)
    assert np.abs(trace[-1, 0]).max() < 0.05
    assert np.abs(trace[300, 0]).max() < 1.0  # braked within 100 ms
    assert fw.halted[0] and not fw.watchdog_tripped[0]
    assert fw.kick_speed_mps[0] == 0.0 and fw.dribbler_pct[0] == 0.0 and not fw.kick_armed[0]
    np.testing.assert_allclose(fw.setpoint_radps[0], SPEEDS)  # held for when halt lifts
    tele = packet.decode_telemetry(fw.telemetry(0, 400 * MS, battery_mv=16_000))
    assert tele.halted and not tele.watchdog_tripped


def test_telemetry_reports_state(fw):
    fw.receive(1, wheel_packet(77, robot_id=5), 3 * MS)
    fw.step(4 * MS, np.array([[0.0] * 4, [1.5, -2.25, 3.0, 4.0]]))
    tele = packet.decode_telemetry(fw.telemetry(1, 123_456 * MS, battery_mv=15_432,
                                                kicker_charged=True))
    assert (tele.team, tele.robot_id, tele.last_seq) == ("blue", 5, 77)
    assert tele.robot_time_ms == 123_456 and tele.battery_mv == 15_432
    assert tele.kicker_charged and not tele.watchdog_tripped and not tele.halted
    assert tele.wheel_speeds_radps == pytest.approx((1.5, -2.25, 3.0, 4.0))


def test_three_wheel_robot_uses_three_set_points():
    cfg = msgspec.structs.replace(RobotConfig(), wheel_angles_deg=(60.0, 180.0, 300.0))
    fw = Firmware(1, "yellow", [0], cfg)
    assert fw.receive(0, wheel_packet(1, robot_id=0, team="yellow"), 0)[0]
    np.testing.assert_allclose(fw.setpoint_radps[0], SPEEDS[:3])
    assert fw.step(MS, np.zeros((1, 3))).shape == (1, 3)
    with pytest.raises(ValueError, match="shape"):
        fw.step(2 * MS, np.zeros((1, 4)))


def test_set_points_are_limited_to_the_wheel_limit(fw):
    fw.receive(0, wheel_packet(1, speeds=(300.0, -300.0, 0.0, 1.0)), 0)
    limit = RobotConfig().max_wheel_speed_radps
    np.testing.assert_allclose(fw.setpoint_radps[0], (limit, -limit, 0.0, 1.0))


@settings(derandomize=True, max_examples=30, deadline=None)
@given(body=st.tuples(*[st.floats(-1e3, 1e3, allow_subnormal=False)] * 3))
def test_safety_clamp_leaves_saturated_commands_alone(body):
    """The host's commands, scaled by ``WheelLayout.saturate``, reach the PID exactly as sent:
    the firmware's per-wheel clamp acts only on packets no host of ours sends."""
    layout = WheelLayout.from_config(RobotConfig())
    wheels = layout.wheel_speeds(layout.saturate(np.array(body)))
    fw = Firmware(1, "blue", [3])
    data = wheel_packet(1, speeds=tuple(wheels.tolist()))
    assert fw.receive(0, data, 0)[0]
    sent = packet.decode_wheels(data).wheel_speeds_radps
    assert fw.setpoint_radps[0].tolist() == list(sent)
    raw = tuple((3.0 * wheels).tolist())        # the same direction, 3× too fast
    fw.receive(0, wheel_packet(2, speeds=raw), MS)
    limit = layout.max_wheel_speed_radps
    clipped = np.clip(packet.decode_wheels(wheel_packet(2, speeds=raw)).wheel_speeds_radps,
                      -limit, limit)
    np.testing.assert_array_equal(fw.setpoint_radps[0], clipped)


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"robot_ids": [1, 1]}, "distinct"),
    ({"robot_ids": [1]}, "n_robots"),
    ({"team": "red"}, "team"),
    ({"key": b"short"}, "key"),
])
def test_bad_construction_is_named(kwargs, words):
    args = {"n_robots": 2, "team": "blue", "robot_ids": [1, 2]} | kwargs
    with pytest.raises(ValueError, match=words):
        Firmware(**args)


def test_one_bank_serves_both_teams_with_their_own_keys():
    yellow_key = b"fedcba9876543210"
    fw = Firmware(3, ["blue", "yellow", "yellow"], [3, 3, 4], key={"yellow": yellow_key},
                  nonce_source=lambda: NONCE)
    assert fw.boot_nonce == [packet.NONCE_UNBOUND, NONCE, NONCE]
    assert fw.receive(0, wheel_packet(1), 0) == (True, "accepted")               # blue: no key
    assert fw.receive(1, wheel_packet(1, team="yellow"), 0) == (False, "tag")
    assert fw.receive(1, wheel_packet(1, team="yellow", key=yellow_key), 0) == (True, "accepted")
    assert fw.receive(2, wheel_packet(1, team="yellow", robot_id=3, key=yellow_key),
                      0) == (False, "address")                                   # not yellow 4
    assert fw.receive(0, wheel_packet(2, team="yellow", key=yellow_key), MS) == (False, "tag")
    motor = Motor((3, 4))
    trace = run(fw, motor, MS, 95)
    np.testing.assert_allclose(trace[-1, :2], [SPEEDS, SPEEDS], atol=1.0)
    np.testing.assert_array_equal(trace[:, 2], 0.0)               # yellow 4 never heard a packet
    assert fw.watchdog_tripped.tolist() == [False, False, True]
    trace = run(fw, motor, 96 * MS, 200)
    assert fw.watchdog_tripped.tolist() == [True, True, True]     # 100 ms without a packet
    assert np.abs(trace[-1]).max() < 0.05
    tele = packet.decode_telemetry(fw.telemetry(1, 0, battery_mv=16_000), yellow_key)
    assert (tele.team, tele.robot_id, tele.boot_nonce) == ("yellow", 3, NONCE)
    with pytest.raises(ValueError, match="distinct"):
        Firmware(2, ["blue", "blue"], [1, 1])
    with pytest.raises(ValueError, match="key"):
        Firmware(2, ["blue", "yellow"], [1, 1], key={"blue": b"short"})


def test_watchdog_is_evaluated_for_the_time_of_each_step():
    """The firmware caches its watchdog evaluation until the next deadline; steps at any times,
    in any order, must still track 0 exactly where t_ns − t_last_good ≥ watchdog_s."""
    fw = Firmware(2, "blue", [3, 5], arithmetic="float")
    ref = Pid((2, 4), fw.config.pid)
    fw.receive(0, wheel_packet(1), 10 * MS)
    fw.receive(1, wheel_packet(1, robot_id=5), 60 * MS)
    y = np.full((2, 4), 5.0)
    for t_ms, tripped in ((70, [False, False]), (109, [False, False]), (110, [True, False]),
                          (80, [False, False]), (300, [True, True]), (65, [False, False]),
                          (159, [True, False]), (160, [True, True])):
        u = fw.step(t_ms * MS, y)
        assert fw.watchdog_tripped.tolist() == tripped, t_ms
        want = ref.step(np.where(np.array(tripped)[:, None], 0.0, SPEEDS), y)
        np.testing.assert_array_equal(u, want)


@pytest.mark.parametrize("arithmetic", ["fixed", "float"])
def test_each_accepted_packet_acts_at_the_next_step(arithmetic):
    fw = Firmware(1, "blue", [3], arithmetic=arithmetic)
    ref = Firmware(1, "blue", [3], arithmetic=arithmetic).pid   # a PID fed what must be tracked
    orders = [(SPEEDS, {}), ((5.0, 6.0, 7.0, 8.0), {}), ((5.0, 6.0, 7.0, 8.0), {"halt": True}),
              ((-9.0, 0.0, 9.0, 1.0), {})]
    y = np.full((1, 4), 2.0)
    for seq, (speeds, flags) in enumerate(orders, start=1):
        t = seq * 2 * MS
        assert fw.receive(0, wheel_packet(seq, speeds=speeds, **flags), t)[0]
        want = np.zeros((1, 4)) if flags.get("halt") else np.array([speeds])
        u = fw.step(t + MS, y)
        np.testing.assert_array_equal(u, ref.step(want, y))


_BANK = (("blue", 3), ("blue", 5), ("yellow", 3), ("yellow", 9))
_MUTATIONS = ("good",) * 6 + ("crc", "magic", "version", "reserved", "tag_flag", "range",
                              "address", "halt", "kick", "length", "long", "text")


def _mutated(kind: str, team: str, rid: int, seq: int, ms: int, speed: float) -> bytes:
    """A wheel packet to (team, rid), good or broken in one way."""
    flags = {"halt": {"halt": True}, "kick": {"kick_armed": True, "chip": True,
                                              "kick_speed_mps": 3.2, "dribbler": True,
                                              "dribbler_pct": 55.0}}.get(kind, {})
    good = packet.encode_wheels(packet.WheelPacket(
        team=team, robot_id=(rid + 1) % 16 if kind == "address" else rid, seq=seq,
        host_time_ms=ms, wheel_speeds_radps=(speed, -speed / 2, 300.0, -0.01), **flags))
    data = bytearray(good)
    if kind == "crc":
        data[11] ^= 0x40
        return bytes(data)
    if kind == "length":
        return bytes(data[:-1])
    if kind == "long":
        return bytes(data) + b"\0"
    if kind == "text":
        return bytearray(good)           # bytes-like, not bytes: received one by one
    changes = {"magic": (0, 0x5B), "version": (1, 7), "reserved": (2, data[2] | 0x40),
               "tag_flag": (3, data[3] | packet.FLAG_AUTH_TAG), "range": (19, 101)}
    if kind in changes:
        at, value = changes[kind]
        data[at] = value
        return recrc(data)
    return good


_TICK = st.lists(st.tuples(st.integers(0, len(_BANK) - 1), st.sampled_from(_MUTATIONS),
                           st.sampled_from((1, 1, 1, 0, -1, 40000, 3)),
                           st.floats(-400.0, 400.0, allow_nan=False)),
                 min_size=0, max_size=5)


@settings(max_examples=80, deadline=None, derandomize=True)
@given(ticks=st.lists(st.tuples(_TICK, st.sampled_from((1, 10, 150))), min_size=1, max_size=8),
       arithmetic=st.sampled_from(("float", "fixed")))
def test_receive_all_is_receive_on_each_packet_in_turn(ticks, arithmetic):
    """The batch path (one compiled call for a tick's packets) gives every packet the outcome,
    count and stored state that ``receive`` gives it, whatever is broken, repeated or late."""
    teams, ids = [t for t, _ in _BANK], [i for _, i in _BANK]
    one, batch = (Firmware(len(_BANK), teams, ids, arithmetic=arithmetic) for _ in range(2))
    seq = [65530] * len(_BANK)
    t_ns = 0
    for tick, gap_ms in ticks:
        t_ns += gap_ms * MS
        rows, packets = [], []
        for k, kind, step, speed in tick:
            seq[k] = (seq[k] + step) % 65536
            team, rid = _BANK[k]
            rows.append(k)
            packets.append(_mutated(kind, team, rid, seq[k], t_ns // MS, speed))
        want = [one.receive(k, data, t_ns) for k, data in zip(rows, packets, strict=True)]
        assert batch.receive_all(rows, packets, t_ns) == want
        assert batch.counts(None) == one.counts(None)
        for name in ("_command", "last_seq", "last_host_ms", "_have_seq", "_deadline_ns"):
            np.testing.assert_array_equal(getattr(batch, name), getattr(one, name), err_msg=name)
        np.testing.assert_array_equal(batch.step(t_ns, np.zeros((4, 4))),
                                      one.step(t_ns, np.zeros((4, 4))))


def test_receive_all_takes_a_keyed_bank_and_odd_payloads_packet_by_packet():
    fw = keyed()
    good = wheel_packet(7, key=KEY)
    assert fw.receive_all([0, 0], [good, good], 0) == [(True, "accepted"), (False, "replay")]
    plain = Firmware(2, "blue", [3, 5])
    assert plain.receive_all([0, 1], [None, 5], 0) == [(False, "type")] * 2
    assert plain.receive_all([1, 0], [wheel_packet(1, robot_id=5), wheel_packet(1)], 0) == [
        (True, "accepted")] * 2
    with pytest.raises(ValueError, match="2 robot indices for 1 packets"):
        fw.receive_all([0, 0], [good], 0)
