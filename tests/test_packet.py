"""Radio packet v1/v2 codec (core.packet), host helpers (radio.packet), the documented vectors."""

from __future__ import annotations

import logging
import math
import re
from pathlib import Path

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core import packet as P
from core.config import ConfigError
from radio.packet import PacketWriter, TeamKey, team_key

DOC = Path(__file__).resolve().parents[1] / "docs" / "radio-protocol.md"
KEY = bytes(range(100, 132))
SETTINGS = settings(derandomize=True, max_examples=300, deadline=None)

teams = st.sampled_from(["blue", "yellow"])
robot_ids = st.integers(0, 15)
wheel_in = st.floats(P.MIN_WHEEL_SPEED_RADPS, P.MAX_WHEEL_SPEED_RADPS)
wheel_any = st.floats(allow_nan=False)


def _crc_bitwise(data: bytes) -> int:
    """Independent reference: the CRC-16/CCITT-FALSE definition, one bit at a time."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


@st.composite
def wheel_packets(draw, wheels=wheel_in):
    return P.WheelPacket(
        team=draw(teams), robot_id=draw(robot_ids), seq=draw(st.integers(0, 2**16 - 1)),
        host_time_ms=draw(st.integers(0, 2**32 - 1)),
        wheel_speeds_radps=tuple(draw(st.lists(wheels, min_size=4, max_size=4))),
        kick_speed_mps=draw(st.floats(0, P.MAX_KICK_SPEED_MPS)),
        dribbler_pct=draw(st.floats(0, 100)), dribbler=draw(st.booleans()),
        kick_armed=draw(st.booleans()), chip=draw(st.booleans()), halt=draw(st.booleans()))


@st.composite
def telemetries(draw):
    return P.Telemetry(
        team=draw(teams), robot_id=draw(robot_ids), last_seq=draw(st.integers(0, 2**16 - 1)),
        robot_time_ms=draw(st.integers(0, 2**32 - 1)),
        wheel_speeds_radps=tuple(draw(st.lists(wheel_in, min_size=4, max_size=4))),
        battery_mv=draw(st.integers(0, 65535)), ball_in_dribbler=draw(st.booleans()),
        kicker_charged=draw(st.booleans()), watchdog_tripped=draw(st.booleans()),
        halted=draw(st.booleans()))


def _reason(data, key=None, decode=P.decode_wheels, **kw) -> str:
    with pytest.raises(P.PacketError) as info:
        decode(data, key, **kw)
    return info.value.reason


def _recrc(body: bytes) -> bytes:
    """Bytes 0-19 with a freshly computed CRC: passes the CRC check, tests the checks after it."""
    return body[:20] + P.crc16_ccitt_false(body[:20]).to_bytes(2, "little")


# --- CRC ---------------------------------------------------------------------------------------

def test_crc_check_value():
    assert P.crc16_ccitt_false(b"123456789") == 0x29B1


@SETTINGS
@given(st.binary(max_size=64))
def test_crc_matches_bitwise_definition(data):
    assert P.crc16_ccitt_false(data) == _crc_bitwise(data)


# --- documented vectors ------------------------------------------------------------------------

def _doc_rows(prefix: str) -> list[list[str]]:
    rows = []
    for line in DOC.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| ") and re.fullmatch(prefix + r"[0-9A-Z]*\d", cells[0]):
            rows.append(cells)
    return rows


def _doc_key() -> bytes:
    m = re.search(r"Test key \(hex, 16 bytes\): `([0-9a-f]+)`", DOC.read_text())
    assert m, "test key line missing from radio-protocol.md"
    return bytes.fromhex(m.group(1))


def test_doc_wheel_vectors_reproduce_byte_for_byte():
    rows = _doc_rows("W")
    key = _doc_key()
    untagged_flags = set()
    tagged = 0
    for name, team, rid, seq, ms, wheels, kick, drib, flags, keycol, noncecol, hexcell in rows:
        bits = int(flags, 16)
        pkt = P.WheelPacket(
            team=team, robot_id=int(rid), seq=int(seq), host_time_ms=int(ms),
            wheel_speeds_radps=tuple(float(w) for w in wheels.split()),
            kick_speed_mps=float(kick), dribbler_pct=float(drib), dribbler=bool(bits & 1),
            kick_armed=bool(bits & 2), chip=bool(bits & 4), halt=bool(bits & 8))
        k = key if keycol == "test" else None
        nonce = int(noncecol, 16) if k is not None else P.NONCE_UNBOUND
        want = bytes.fromhex(hexcell.strip("`"))
        assert P.encode_wheels(pkt, k, nonce) == want, name
        assert P.encode_wheels(P.decode_wheels(want, k, nonce), k, nonce) == want, name
        if k is None:
            untagged_flags.add(bits)
            assert want[1] == P.VERSION and len(want) == P.WHEEL_SIZE
        else:
            tagged += 1
            assert want[1] == P.VERSION_BOUND
            assert want[3] & P.FLAG_AUTH_TAG and len(want) == P.WHEEL_TAGGED_SIZE
            # the tag is over the nonce: the same bytes under any other nonce are refused
            with pytest.raises(P.PacketError) as err:
                P.decode_wheels(want, k, nonce ^ 0x8000_0000)
            assert err.value.reason == ("unbound" if nonce == P.NONCE_UNBOUND else "tag"), name
    assert untagged_flags == set(range(16))
    assert tagged >= 5


def test_doc_telemetry_vectors_reproduce_byte_for_byte():
    rows = _doc_rows("T")
    key = _doc_key()
    status = set()
    keyed = 0
    for name, team, rid, last_seq, ms, wheels, battery, bits, keycol, noncecol, hexcell in rows:
        b = int(bits, 16)
        k = key if keycol == "test" else None
        t = P.Telemetry(
            team=team, robot_id=int(rid), last_seq=int(last_seq), robot_time_ms=int(ms),
            wheel_speeds_radps=tuple(float(w) for w in wheels.split()), battery_mv=int(battery),
            ball_in_dribbler=bool(b & 1), kicker_charged=bool(b & 2),
            watchdog_tripped=bool(b & 4), halted=bool(b & 8),
            boot_nonce=int(noncecol, 16) if k is not None else P.NONCE_UNBOUND)
        want = bytes.fromhex(hexcell.strip("`"))
        assert P.encode_telemetry(t, k) == want, name
        decoded = P.decode_telemetry(want, k)
        assert decoded.boot_nonce == t.boot_nonce
        assert P.encode_telemetry(decoded, k) == want, name
        if k is None:
            status.add(b)
            assert want[1] == P.VERSION and len(want) == P.TELEMETRY_SIZE
        else:
            keyed += 1
            assert want[1] == P.VERSION_BOUND and len(want) == P.TELEMETRY_BOUND_SIZE
            assert int.from_bytes(want[20:24], "little") == t.boot_nonce
            assert P.decode_telemetry(want, authenticate=False) == decoded   # the bridge's view
            for other in (None, bytes(16)):                                # no key, wrong key
                with pytest.raises(P.PacketError) as err:
                    P.decode_telemetry(want, other)
                assert err.value.reason == "tag"
    assert status == set(range(16))
    assert keyed >= 3


# --- round trip, clamping, wrapping ------------------------------------------------------------

def _close(a: float, b: float, step: float) -> bool:
    return abs(a - b) <= step / 2 + 1e-9


@SETTINGS
@given(wheel_packets(), st.booleans())
def test_wheels_round_trip_within_one_step(pkt, keyed):
    key = KEY if keyed else None
    data = P.encode_wheels(pkt, key)
    assert len(data) == (P.WHEEL_TAGGED_SIZE if keyed else P.WHEEL_SIZE)
    out = P.decode_wheels(data, key)
    assert (out.team, out.robot_id, out.seq, out.host_time_ms) == (
        pkt.team, pkt.robot_id, pkt.seq, pkt.host_time_ms)
    assert (out.dribbler, out.kick_armed, out.chip, out.halt) == (
        pkt.dribbler, pkt.kick_armed, pkt.chip, pkt.halt)
    for got, sent in zip(out.wheel_speeds_radps, pkt.wheel_speeds_radps, strict=True):
        assert _close(got, sent, P.WHEEL_SPEED_STEP_RADPS)
    assert _close(out.kick_speed_mps, pkt.kick_speed_mps, P.KICK_SPEED_STEP_MPS)
    assert _close(out.dribbler_pct, pkt.dribbler_pct, P.DRIBBLER_STEP_PCT)


@SETTINGS
@given(telemetries())
def test_telemetry_round_trip_within_one_step(t):
    out = P.decode_telemetry(P.encode_telemetry(t))
    assert (out.team, out.robot_id, out.last_seq, out.robot_time_ms, out.battery_mv) == (
        t.team, t.robot_id, t.last_seq, t.robot_time_ms, t.battery_mv)
    assert (out.ball_in_dribbler, out.kicker_charged, out.watchdog_tripped, out.halted) == (
        t.ball_in_dribbler, t.kicker_charged, t.watchdog_tripped, t.halted)
    for got, sent in zip(out.wheel_speeds_radps, t.wheel_speeds_radps, strict=True):
        assert _close(got, sent, P.WHEEL_SPEED_STEP_RADPS)


@SETTINGS
@given(wheel_packets(wheels=wheel_any),
       st.floats(allow_nan=False), st.floats(allow_nan=False))
def test_out_of_range_values_clamp_never_wrap(pkt, kick, drib):
    pkt = msgspec.structs.replace(pkt, kick_speed_mps=kick, dribbler_pct=drib)
    out = P.decode_wheels(P.encode_wheels(pkt))
    for got, sent in zip(out.wheel_speeds_radps, pkt.wheel_speeds_radps, strict=True):
        clamped = min(max(sent, P.MIN_WHEEL_SPEED_RADPS), P.MAX_WHEEL_SPEED_RADPS)
        assert _close(got, clamped, P.WHEEL_SPEED_STEP_RADPS)
        assert got * sent >= 0 or abs(sent) < P.WHEEL_SPEED_STEP_RADPS  # sign never flips
    assert _close(out.kick_speed_mps, min(max(kick, 0.0), P.MAX_KICK_SPEED_MPS),
                  P.KICK_SPEED_STEP_MPS)
    assert _close(out.dribbler_pct, min(max(drib, 0.0), 100.0), P.DRIBBLER_STEP_PCT)


def test_extreme_values_clamp_exactly():
    pkt = P.WheelPacket(team="blue", robot_id=1, seq=0, host_time_ms=0,
                        wheel_speeds_radps=(math.inf, -math.inf, 1e300, -327.685),
                        kick_speed_mps=-3.0, dribbler_pct=1e9)
    out = P.decode_wheels(P.encode_wheels(pkt))
    assert out.wheel_speeds_radps == (327.67, -327.68, 327.67, -327.68)
    assert (out.kick_speed_mps, out.dribbler_pct) == (0.0, 100.0)
    t = P.Telemetry(team="blue", robot_id=1, last_seq=0, robot_time_ms=0,
                    wheel_speeds_radps=(0, 0, 0, 0), battery_mv=-5)
    assert P.decode_telemetry(P.encode_telemetry(t)).battery_mv == 0


@SETTINGS
@given(st.integers(-(2**40), 2**40), st.integers(-(2**70), 2**70))
def test_counters_wrap_modulo_their_width(seq, ms):
    pkt = P.WheelPacket(team="yellow", robot_id=2, seq=seq, host_time_ms=ms,
                        wheel_speeds_radps=(0, 0, 0, 0))
    out = P.decode_wheels(P.encode_wheels(pkt))
    assert (out.seq, out.host_time_ms) == (seq % 2**16, ms % 2**32)
    t = P.decode_telemetry(P.encode_telemetry(P.Telemetry(
        team="blue", robot_id=0, last_seq=seq, robot_time_ms=ms, wheel_speeds_radps=(0, 0, 0, 0),
        battery_mv=0)))
    assert (t.last_seq, t.robot_time_ms) == (seq % 2**16, ms % 2**32)


@SETTINGS
@given(st.integers(0, 2**16 - 1), st.integers(1, 2**15 - 1))
def test_seq_is_newer_is_rfc1982(b, d):
    a = (b + d) % 2**16
    assert P.seq_is_newer(a, b)
    assert not P.seq_is_newer(b, a)
    assert not P.seq_is_newer(b, b)
    half = (b + 2**15) % 2**16
    assert not P.seq_is_newer(half, b) and not P.seq_is_newer(b, half)


def test_seq_is_newer_across_wrap():
    assert P.seq_is_newer(0, 65535)
    assert P.seq_is_newer(5, 65530)
    assert not P.seq_is_newer(65535, 0)


# --- rejection ---------------------------------------------------------------------------------

@settings(derandomize=True, max_examples=40, deadline=None)
@given(wheel_packets(), st.booleans())
def test_every_single_bit_flip_is_rejected(pkt, keyed):
    key = KEY if keyed else None
    data = P.encode_wheels(pkt, key)
    for bit in range(len(data) * 8):
        bad = bytearray(data)
        bad[bit // 8] ^= 1 << (bit % 8)
        byte = bit // 8
        want = {0: "magic", 1: "version"}.get(byte, "tag" if byte >= P.WHEEL_SIZE else "crc")
        assert _reason(bytes(bad), key) == want, bit


@settings(derandomize=True, max_examples=40, deadline=None)
@given(telemetries(), st.integers(1, 2**32 - 1), st.booleans())
def test_every_single_bit_flip_of_telemetry_is_rejected(t, nonce, keyed):
    key = KEY if keyed else None
    if keyed:
        t = msgspec.structs.replace(t, boot_nonce=nonce)
    data = P.encode_telemetry(t, key)
    for bit in range(len(data) * 8):
        bad = bytearray(data)
        bad[bit // 8] ^= 1 << (bit % 8)
        byte = bit // 8
        want = {0: "magic", 1: "version"}.get(
            byte, "tag" if byte >= P.TELEMETRY_BOUND_BODY_SIZE else "crc")
        assert _reason(bytes(bad), key, decode=P.decode_telemetry) == want, bit


@settings(derandomize=True, max_examples=50, deadline=None)
@given(wheel_packets(), st.booleans(), st.binary(min_size=1, max_size=12))
def test_truncation_and_extension_are_rejected(pkt, keyed, extra):
    key = KEY if keyed else None
    data = P.encode_wheels(pkt, key)
    for n in range(len(data)):
        assert _reason(data[:n], key) == "length"
    assert _reason(data + extra, key) == "length"
    tele = P.Telemetry(team=pkt.team, robot_id=pkt.robot_id, last_seq=0, robot_time_ms=0,
                       wheel_speeds_radps=(0, 0, 0, 0), battery_mv=0, boot_nonce=7 if keyed else 0)
    data = P.encode_telemetry(tele, key)
    for n in range(len(data)):
        assert _reason(data[:n], key, decode=P.decode_telemetry) == "length"
    assert _reason(data + extra, key, decode=P.decode_telemetry) == "length"


@SETTINGS
@given(wheel_packets(), st.binary(min_size=16, max_size=64))
def test_wrong_missing_or_unexpected_tag_is_rejected(pkt, other):
    if other == KEY:
        other = bytes(b ^ 1 for b in other)
    tagged = P.encode_wheels(pkt, KEY)
    assert _reason(tagged, other) == "tag"           # wrong key
    assert _reason(P.encode_wheels(pkt), KEY) == "tag"  # keyed robot, untagged packet
    assert _reason(tagged, None) == "tag"           # keyless robot, tagged packet
    stripped = _recrc(bytes([*tagged[:3], tagged[3] & ~P.FLAG_AUTH_TAG, *tagged[4:20]]))
    assert _reason(stripped, KEY) == "tag"          # tag removed, flag cleared, CRC fixed
    # the retired v1-with-tag form (HMAC over bytes 0-21 only) is refused by a keyed robot
    v1 = _recrc(bytes([*tagged[:1], P.VERSION, *tagged[2:20]]))
    assert _reason(v1 + P.tag8(KEY, v1), KEY) == "tag"


@SETTINGS
@given(wheel_packets(), st.integers(1, 2**32 - 1), st.integers(1, 2**32 - 1))
def test_a_wheel_packet_verifies_only_under_its_boot_nonce(pkt, nonce, other):
    data = P.encode_wheels(pkt, KEY, nonce)
    assert P.decode_wheels(data, KEY, nonce) == P.decode_wheels(P.encode_wheels(pkt, KEY), KEY)
    if other != nonce:
        assert _reason(data, KEY, nonce=other) == "tag"          # e.g. recorded before a reboot
    assert _reason(P.encode_wheels(pkt, KEY), KEY, nonce=nonce) == "unbound"   # a poll
    assert data[:P.WHEEL_SIZE] == P.encode_wheels(pkt, KEY, other)[:P.WHEEL_SIZE]  # tag only


@pytest.mark.parametrize("nonce", [-1, 2**32, 1.5, "1"])
def test_out_of_range_nonces_are_refused(nonce):
    pkt = P.WheelPacket(team="blue", robot_id=1, seq=0, host_time_ms=0, wheel_speeds_radps=(0,) * 4)
    with pytest.raises(P.PacketError) as info:
        P.encode_wheels(pkt, KEY, nonce)
    assert info.value.reason == "value"
    tel = P.Telemetry(team="blue", robot_id=1, last_seq=0, robot_time_ms=0,
                      wheel_speeds_radps=(0,) * 4, battery_mv=0, boot_nonce=nonce)
    with pytest.raises(P.PacketError) as info:
        P.encode_telemetry(tel, KEY)
    assert info.value.reason == "value" and "boot_nonce" in str(info.value)
    with pytest.raises(P.PacketError):                  # a nonce needs a key (version 2)
        P.encode_telemetry(msgspec.structs.replace(tel, boot_nonce=5))
    # a version-2 telemetry claiming nonce 0 (forged or broken: no robot draws it) is refused
    good = P.encode_telemetry(msgspec.structs.replace(tel, boot_nonce=5), KEY)
    zero = good[:20] + bytes(4)
    zero += P.crc16_ccitt_false(zero).to_bytes(2, "little")
    assert _reason(zero + P.tag8(KEY, zero), KEY, decode=P.decode_telemetry) == "range"


def test_header_checks_name_their_reason():
    good = P.encode_wheels(P.WheelPacket(team="blue", robot_id=3, seq=1, host_time_ms=2,
                                         wheel_speeds_radps=(1, 2, 3, 4)))
    assert _reason(b"\x5b" + good[1:]) == "magic"
    assert _reason(_recrc(good[:1] + b"\x03" + good[2:])) == "version"
    assert _reason(_recrc(good[:1] + b"\x02" + good[2:])) == "tag"   # v2 needs the key and tag
    assert _reason(_recrc(good[:2] + b"\x23" + good[3:])) == "reserved"
    assert _reason(_recrc(good[:3] + b"\x20" + good[4:])) == "reserved"
    assert _reason(_recrc(good[:19] + bytes([101]))) == "range"
    assert _reason(_recrc(good[:3] + b"\x10" + good[4:])) == "length"  # tag flag, 22 bytes
    assert _reason("not bytes") == "type"
    assert _reason(good, b"short") == "key"
    tele = P.encode_telemetry(P.Telemetry(team="blue", robot_id=3, last_seq=1, robot_time_ms=2,
                                          wheel_speeds_radps=(0, 0, 0, 0), battery_mv=1))
    assert _reason(good, decode=P.decode_telemetry) == "magic"
    assert _reason(tele) == "magic"
    assert _reason(_recrc(tele[:3] + b"\x10" + tele[4:]), decode=P.decode_telemetry) == \
        "reserved"
    # the accepted forms stay accepted: the checks above fail for their stated reason only
    assert P.decode_wheels(bytearray(good)).robot_id == 3
    assert P.decode_wheels(memoryview(good)).seq == 1


@pytest.mark.parametrize(("field", "value", "reason"), [
    ("team", "green", "team"), ("robot_id", 16, "robot_id"), ("robot_id", -1, "robot_id"),
    ("robot_id", 1.5, "robot_id"), ("wheel_speeds_radps", (0.0, math.nan, 0.0, 0.0), "value"),
    ("wheel_speeds_radps", (0.0, 0.0, 0.0), "value"), ("kick_speed_mps", "fast", "value"),
    ("kick_speed_mps", None, "value"),
    ("dribbler_pct", math.nan, "value")])
def test_encode_errors_name_the_field(field, value, reason):
    fields = dict(team="blue", robot_id=1, seq=0, host_time_ms=0, wheel_speeds_radps=(0,) * 4)
    fields[field] = value
    with pytest.raises(P.PacketError) as info:
        P.encode_wheels(P.WheelPacket(**fields))
    assert info.value.reason == reason
    assert field in str(info.value)


# --- host side: sequence counters, key handling ------------------------------------------------

def test_writer_counts_per_robot_and_wraps():
    w = PacketWriter("yellow", first_seq=65534)
    seqs = [P.decode_wheels(w.pack(4, (0, 0, 0, 0), 0)).seq for _ in range(3)]
    assert seqs == [65534, 65535, 0]
    assert P.decode_wheels(w.pack(5, (0, 0, 0, 0), 0)).seq == 65534  # independent counter
    with pytest.raises(P.PacketError, match="robot_id"):
        w.pack(16, (0, 0, 0, 0), 0)
    assert w.next_seq(4) == 1


def test_writer_host_time_from_t_ns_wraps():
    w = PacketWriter("blue")
    t_ns = (2**32 + 1234) * 1_000_000 + 999_999
    out = P.decode_wheels(w.pack(0, (1.0, -1.0, 0.5, 0.0), t_ns, halt=True, dribbler_pct=30))
    assert (out.host_time_ms, out.halt, out.dribbler_pct, out.team) == (1234, True, 30.0, "blue")
    assert out.wheel_speeds_radps == (1.0, -1.0, 0.5, 0.0)


def test_writer_with_key_is_authenticated():
    w = PacketWriter("blue", key=KEY)
    data = w.pack(7, (0, 0, 0, 0), 0)
    assert P.decode_wheels(data, KEY).robot_id == 7
    assert _reason(data, None) == "tag"


def test_team_key_sources(monkeypatch):
    env = "SMALLSIZE_TEST_KEY"
    monkeypatch.delenv(env, raising=False)
    assert team_key(None, env) is None
    assert team_key("", env) is None
    assert team_key(KEY.hex(), env) == KEY
    monkeypatch.setenv(env, KEY.hex().upper())
    assert team_key(None, env) == KEY
    with pytest.raises(ConfigError, match="both"):
        team_key(KEY.hex(), env)


@pytest.mark.parametrize("bad", ["zz" * 16, "abc", "00" * 15])
def test_team_key_errors_never_show_the_value(monkeypatch, bad):
    env = "SMALLSIZE_TEST_KEY"
    monkeypatch.setenv(env, bad)
    with pytest.raises(ConfigError) as info:
        team_key(None, env)
    assert env in str(info.value)
    assert bad not in str(info.value) and bad[:6] not in str(info.value)


def test_key_never_appears_in_repr_str_logs_or_errors(monkeypatch, caplog):
    secret = "c0ffee" * 6
    monkeypatch.setenv("SMALLSIZE_TEST_KEY", secret)
    key = team_key(None, "SMALLSIZE_TEST_KEY")
    assert isinstance(key, TeamKey) and key == bytes.fromhex(secret)
    writer = PacketWriter("blue", key=key)
    shown = [repr(key), str(key), f"{key}", f"{key!r}", repr([key]), repr(writer), str(writer)]
    with caplog.at_level(logging.DEBUG):
        logging.getLogger("test").info("key %s writer %r %s", key, writer, [key])
    shown.append(caplog.text)
    data = writer.pack(1, (0, 0, 0, 0), 0)
    for bad in (data[:-1] + bytes([data[-1] ^ 1]), P.encode_wheels(
            P.decode_wheels(data, key))[:22]):
        with pytest.raises(P.PacketError) as info:
            P.decode_wheels(bad, key)
        shown.append(str(info.value))
    expected_tag = P.tag8(key, bytes(4) + data[:22]).hex()   # over the unbound nonce
    for text in shown:
        low = text.lower()
        assert secret not in low and key.hex() not in low and expected_tag not in low, text
        assert "\\xc0\\xff" not in low, text
