"""Radio packet v1 codec: wheel packets (host -> robot) and telemetry (robot -> host).

Byte layouts are fixed by DESIGN.md (little-endian, fixed size, one nRF24 payload) and documented
with test vectors in ``docs/radio-protocol.md``. This module lives in ``core`` because both sides
use it: the host (``radio``) encodes wheel packets and the robot firmware (``control.firmware``)
decodes them. Pure functions, no clock, no I/O.

Encoding quantises with round-to-nearest (ties to even) and clamps to the field's range; it never
wraps a quantity. Counters (sequence number, millisecond timers) wrap modulo their width by design.
Decoding checks length, magic, version, CRC, reserved bits, the auth tag and value ranges, and
raises ``PacketError`` with a stable ``reason`` on the first failure.
"""

from __future__ import annotations

import binascii
import hmac
import operator
import struct

import msgspec

from core.msgs import Team

WHEEL_MAGIC = 0x5A
TELEMETRY_MAGIC = 0x5B
VERSION = 1

WHEEL_SIZE = 22
TAG_SIZE = 8
WHEEL_TAGGED_SIZE = WHEEL_SIZE + TAG_SIZE
TELEMETRY_SIZE = 22
CRC_OFFSET = 20

# Byte 2: team and robot id.
TEAM_BIT = 0x10
ROBOT_ID_MASK = 0x0F
MAX_ROBOT_ID = 15

# Byte 3 of a wheel packet.
FLAG_DRIBBLER = 0x01
FLAG_KICK_ARMED = 0x02
FLAG_CHIP = 0x04
FLAG_HALT = 0x08
FLAG_AUTH_TAG = 0x10
WHEEL_FLAGS_KNOWN = FLAG_DRIBBLER | FLAG_KICK_ARMED | FLAG_CHIP | FLAG_HALT | FLAG_AUTH_TAG

# Byte 3 of a telemetry packet.
STATUS_BALL_IN_DRIBBLER = 0x01
STATUS_KICKER_CHARGED = 0x02
STATUS_WATCHDOG_TRIPPED = 0x04
STATUS_HALTED = 0x08
STATUS_FLAGS_KNOWN = (STATUS_BALL_IN_DRIBBLER | STATUS_KICKER_CHARGED | STATUS_WATCHDOG_TRIPPED
                      | STATUS_HALTED)

# Quantisation: integer wire units per SI unit, and the step (one wire unit) in SI units.
WHEEL_SPEED_UNITS_PER_RADPS = 100
KICK_SPEED_UNITS_PER_MPS = 10
WHEEL_SPEED_STEP_RADPS = 1 / WHEEL_SPEED_UNITS_PER_RADPS
KICK_SPEED_STEP_MPS = 1 / KICK_SPEED_UNITS_PER_MPS
DRIBBLER_STEP_PCT = 1.0
BATTERY_STEP_MV = 1
TIME_STEP_MS = 1

I16_MIN = -0x8000
I16_MAX = 0x7FFF
U8_MAX = 0xFF
U16_MAX = 0xFFFF
U16_MOD = 0x1_0000
U32_MOD = 0x1_0000_0000
DRIBBLER_MAX_PCT = 100
MAX_WHEEL_SPEED_RADPS = I16_MAX / WHEEL_SPEED_UNITS_PER_RADPS
MIN_WHEEL_SPEED_RADPS = I16_MIN / WHEEL_SPEED_UNITS_PER_RADPS
MAX_KICK_SPEED_MPS = U8_MAX / KICK_SPEED_UNITS_PER_MPS
MIN_KEY_BYTES = 16

_WHEEL_BODY = struct.Struct("<BBBBHIhhhhBB")      # bytes 0-19
_TELEMETRY_BODY = struct.Struct("<BBBBHIhhhhH")   # bytes 0-19
_CRC = struct.Struct("<H")
_TEAM_BITS = {"blue": 0, "yellow": TEAM_BIT}


class PacketError(ValueError):
    """A packet that cannot be encoded or must not be accepted; ``reason`` is a stable short tag.

    Reasons: "type", "length", "magic", "version", "crc", "reserved", "tag", "key", "range",
    "team", "robot_id", "value". Messages never contain key material or expected tags.
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


class WheelPacket(msgspec.Struct, frozen=True, kw_only=True):
    """One wheel-speed command for one robot, in SI units (before quantisation / after decoding).

    A frozen msgspec Struct rather than a dataclass: construction is ~10x cheaper, which is most
    of the decode cost.
    """

    team: Team
    robot_id: int
    seq: int
    host_time_ms: int
    wheel_speeds_radps: tuple[float, float, float, float]
    kick_speed_mps: float = 0.0
    dribbler_pct: float = 0.0
    dribbler: bool = False
    kick_armed: bool = False
    chip: bool = False
    halt: bool = False


class Telemetry(msgspec.Struct, frozen=True, kw_only=True):
    """One status report from one robot, in SI units (before quantisation / after decoding)."""

    team: Team
    robot_id: int
    last_seq: int
    robot_time_ms: int
    wheel_speeds_radps: tuple[float, float, float, float]
    battery_mv: int
    ball_in_dribbler: bool = False
    kicker_charged: bool = False
    watchdog_tripped: bool = False
    halted: bool = False


def crc16_ccitt_false(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0 (check 0x29B1).

    ``binascii.crc_hqx`` is exactly this polynomial, unreflected, with a caller-given initial
    value; it is CPython's table-driven C implementation.
    """
    return binascii.crc_hqx(data, 0xFFFF)


def seq_is_newer(a: int, b: int) -> bool:
    """RFC 1982 serial-number comparison on u16: True when ``a`` is strictly newer than ``b``.

    ``a`` is newer when it is ahead of ``b`` by 1..32767 modulo 2^16; exactly half the circle apart
    (32768) is undefined by RFC 1982 and counts as not newer, so it is rejected.
    """
    d = (a - b) % U16_MOD
    return 0 < d < 0x8000


def tag8(key: bytes, message: bytes | bytearray | memoryview) -> bytes:
    """HMAC-SHA256(key, message) truncated to its first 8 bytes."""
    return hmac.digest(key, message, "sha256")[:TAG_SIZE]


def _check_key(key: bytes) -> None:
    if len(key) < MIN_KEY_BYTES:
        raise PacketError("key", f"team key: too short ({len(key)} bytes, need >= {MIN_KEY_BYTES})")


def check_robot_id(robot_id: int) -> int:
    """``robot_id`` as an int in 0..MAX_ROBOT_ID, or PacketError("robot_id")."""
    try:
        rid = operator.index(robot_id)
    except TypeError:
        rid = -1
    if not 0 <= rid <= MAX_ROBOT_ID:
        raise PacketError("robot_id", f"robot_id: expected an integer 0..{MAX_ROBOT_ID}, "
                                      f"got {robot_id!r}")
    return rid


def _team_id_byte(team: str, robot_id: int) -> int:
    bits = _TEAM_BITS.get(team)
    if bits is None:
        raise PacketError("team", f"team: expected 'blue' or 'yellow', got {team!r}")
    return bits | check_robot_id(robot_id)


def _quantise(value: float, scale: int, lo: int, hi: int, name: str) -> int:
    """round(value * scale) clamped to [lo, hi]; infinities clamp, NaN is an error."""
    try:
        x = value * scale
        if x >= hi:
            return hi
        if x <= lo:
            return lo
        return round(x)
    except (TypeError, ValueError):  # not a number; NaN fails both comparisons and round()
        pass
    if value != value:
        raise PacketError("value", f"{name}: NaN cannot be sent")
    raise PacketError("value", f"{name}: expected a number, got {value!r}")


def _wheels(speeds: tuple[float, float, float, float]) -> tuple[int, int, int, int]:
    try:
        w0, w1, w2, w3 = speeds
    except (TypeError, ValueError):
        raise PacketError("value", f"wheel_speeds_radps: expected 4 numbers, got {speeds!r}"
                          ) from None
    s = WHEEL_SPEED_UNITS_PER_RADPS
    return (_quantise(w0, s, I16_MIN, I16_MAX, "wheel_speeds_radps[0]"),
            _quantise(w1, s, I16_MIN, I16_MAX, "wheel_speeds_radps[1]"),
            _quantise(w2, s, I16_MIN, I16_MAX, "wheel_speeds_radps[2]"),
            _quantise(w3, s, I16_MIN, I16_MAX, "wheel_speeds_radps[3]"))


def encode_wheels(pkt: WheelPacket, key: bytes | None = None) -> bytes:
    """Pack a wheel packet: 22 bytes, or 30 with the auth tag (flag bit 4) when ``key`` is given."""
    flags = ((FLAG_DRIBBLER if pkt.dribbler else 0) | (FLAG_KICK_ARMED if pkt.kick_armed else 0)
             | (FLAG_CHIP if pkt.chip else 0) | (FLAG_HALT if pkt.halt else 0))
    if key is not None:
        _check_key(key)
        flags |= FLAG_AUTH_TAG
    w = _wheels(pkt.wheel_speeds_radps)
    body = _WHEEL_BODY.pack(
        WHEEL_MAGIC, VERSION, _team_id_byte(pkt.team, pkt.robot_id), flags,
        pkt.seq % U16_MOD, pkt.host_time_ms % U32_MOD, w[0], w[1], w[2], w[3],
        _quantise(pkt.kick_speed_mps, KICK_SPEED_UNITS_PER_MPS, 0, U8_MAX, "kick_speed_mps"),
        _quantise(pkt.dribbler_pct, 1, 0, DRIBBLER_MAX_PCT, "dribbler_pct"))
    out = body + _CRC.pack(crc16_ccitt_false(body))
    return out + tag8(key, out) if key is not None else out


def _check_frame(data: bytes | bytearray | memoryview, what: str, magic: int,
                 sizes: tuple[int, ...]) -> None:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise PacketError("type", f"{what}: expected bytes, got {type(data).__name__}")
    n = len(data)
    if n not in sizes:
        want = " or ".join(str(s) for s in sizes)
        raise PacketError("length", f"{what}: length {n} bytes, expected {want}")
    if data[0] != magic:
        raise PacketError("magic", f"{what}: magic 0x{data[0]:02X}, expected 0x{magic:02X}")
    if data[1] != VERSION:
        raise PacketError("version", f"{what}: version {data[1]}, expected {VERSION}")
    got = data[CRC_OFFSET] | (data[CRC_OFFSET + 1] << 8)
    want_crc = crc16_ccitt_false(data[:CRC_OFFSET])
    if got != want_crc:
        raise PacketError("crc", f"{what}: CRC 0x{got:04X} does not match the content "
                                 f"(0x{want_crc:04X})")
    if data[2] & ~(TEAM_BIT | ROBOT_ID_MASK):
        raise PacketError("reserved", f"{what}: reserved bits set in team/id byte "
                                      f"0x{data[2]:02X}")


def decode_wheels(data: bytes | bytearray | memoryview, key: bytes | None = None) -> WheelPacket:
    """Validate and unpack a wheel packet.

    With ``key`` the packet must carry a tag that matches (constant-time compare), else reason
    "tag". Without a key a tagged packet is also rejected with reason "tag": host and robot
    disagree on the team key, and failing loudly beats silently dropping authentication.
    """
    _check_frame(data, "wheel packet", WHEEL_MAGIC, (WHEEL_SIZE, WHEEL_TAGGED_SIZE))
    flags = data[3]
    if flags & ~WHEEL_FLAGS_KNOWN:
        raise PacketError("reserved", f"wheel packet: reserved flag bits set in 0x{flags:02X}")
    tagged = bool(flags & FLAG_AUTH_TAG)
    if tagged != (len(data) == WHEEL_TAGGED_SIZE):
        raise PacketError("length", f"wheel packet: auth-tag flag is {int(tagged)} but length is "
                                    f"{len(data)} bytes")
    if key is not None:
        _check_key(key)
        if not tagged:
            raise PacketError("tag", "wheel packet: no auth tag, but a team key is configured")
        if not hmac.compare_digest(tag8(key, data[:WHEEL_SIZE]), bytes(data[WHEEL_SIZE:])):
            raise PacketError("tag", "wheel packet: auth tag does not match the team key")
    elif tagged:
        raise PacketError("tag", "wheel packet: carries an auth tag, but no team key is configured")
    (_, _, team_id, _, seq, host_ms, w0, w1, w2, w3, kick, dribbler_pct
     ) = _WHEEL_BODY.unpack_from(data)
    if dribbler_pct > DRIBBLER_MAX_PCT:
        raise PacketError("range", f"wheel packet: dribbler_pct {dribbler_pct} > "
                                   f"{DRIBBLER_MAX_PCT}")
    s = WHEEL_SPEED_UNITS_PER_RADPS
    return WheelPacket(
        team="yellow" if team_id & TEAM_BIT else "blue", robot_id=team_id & ROBOT_ID_MASK,
        seq=seq, host_time_ms=host_ms, wheel_speeds_radps=(w0 / s, w1 / s, w2 / s, w3 / s),
        kick_speed_mps=kick / KICK_SPEED_UNITS_PER_MPS, dribbler_pct=float(dribbler_pct),
        dribbler=bool(flags & FLAG_DRIBBLER), kick_armed=bool(flags & FLAG_KICK_ARMED),
        chip=bool(flags & FLAG_CHIP), halt=bool(flags & FLAG_HALT))


def encode_telemetry(t: Telemetry) -> bytes:
    """Pack a telemetry packet (22 bytes); battery clamps to 0..65535 mV."""
    flags = ((STATUS_BALL_IN_DRIBBLER if t.ball_in_dribbler else 0)
             | (STATUS_KICKER_CHARGED if t.kicker_charged else 0)
             | (STATUS_WATCHDOG_TRIPPED if t.watchdog_tripped else 0)
             | (STATUS_HALTED if t.halted else 0))
    w = _wheels(t.wheel_speeds_radps)
    body = _TELEMETRY_BODY.pack(
        TELEMETRY_MAGIC, VERSION, _team_id_byte(t.team, t.robot_id), flags,
        t.last_seq % U16_MOD, t.robot_time_ms % U32_MOD, w[0], w[1], w[2], w[3],
        _quantise(t.battery_mv, 1, 0, U16_MAX, "battery_mv"))
    return body + _CRC.pack(crc16_ccitt_false(body))


def decode_telemetry(data: bytes | bytearray | memoryview) -> Telemetry:
    """Validate and unpack a telemetry packet."""
    _check_frame(data, "telemetry", TELEMETRY_MAGIC, (TELEMETRY_SIZE,))
    flags = data[3]
    if flags & ~STATUS_FLAGS_KNOWN:
        raise PacketError("reserved", f"telemetry: reserved status bits set in 0x{flags:02X}")
    (_, _, team_id, _, last_seq, robot_ms, w0, w1, w2, w3, battery_mv
     ) = _TELEMETRY_BODY.unpack_from(data)
    s = WHEEL_SPEED_UNITS_PER_RADPS
    return Telemetry(
        team="yellow" if team_id & TEAM_BIT else "blue", robot_id=team_id & ROBOT_ID_MASK,
        last_seq=last_seq, robot_time_ms=robot_ms,
        wheel_speeds_radps=(w0 / s, w1 / s, w2 / s, w3 / s), battery_mv=battery_mv,
        ball_in_dribbler=bool(flags & STATUS_BALL_IN_DRIBBLER),
        kicker_charged=bool(flags & STATUS_KICKER_CHARGED),
        watchdog_tripped=bool(flags & STATUS_WATCHDOG_TRIPPED),
        halted=bool(flags & STATUS_HALTED))
