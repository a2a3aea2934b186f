"""Radio packet codec: wheel packets (host -> robot) and telemetry (robot -> host), v1 and v2.

Byte layouts are fixed by DESIGN.md (little-endian, fixed size) and documented with test vectors in
``docs/radio-protocol.md``. Version 1 is the unkeyed link (no tag). Version 2 is the boot-bound
keyed link: a keyed robot draws a random u32 boot nonce at each boot and reports it in tagged
telemetry v2 (34 bytes); the host tags wheel packets v2 (v1 layout, 30 bytes) over
``nonce ‖ bytes 0-21``, so packets recorded before a reboot never verify after it.

This module lives in ``core`` because both sides use it: the host (``radio``) encodes wheel
packets and the robot firmware (``control.firmware``) decodes them. Pure functions, no clock, no
I/O.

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
VERSION = 1            # unkeyed link
VERSION_BOUND = 2      # keyed link, bound to the robot's boot nonce

WHEEL_SIZE = 22
TAG_SIZE = 8
WHEEL_TAGGED_SIZE = WHEEL_SIZE + TAG_SIZE
TELEMETRY_SIZE = 22
CRC_OFFSET = 20
NONCE_SIZE = 4
TELEMETRY_BOUND_CRC_OFFSET = CRC_OFFSET + NONCE_SIZE                  # 24
TELEMETRY_BOUND_BODY_SIZE = TELEMETRY_BOUND_CRC_OFFSET + 2            # 26, the tagged bytes
TELEMETRY_BOUND_SIZE = TELEMETRY_BOUND_BODY_SIZE + TAG_SIZE           # 34
#: The nonce a host tags with while it has not yet learnt the robot's: no robot draws it, so such
#: a packet (a poll that lets the robot answer with its telemetry) is never accepted.
NONCE_UNBOUND = 0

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
_NONCE = struct.Struct("<I")
_TEAM_BITS = {"blue": 0, "yellow": TEAM_BIT}


class PacketError(ValueError):
    """A packet that cannot be encoded or must not be accepted; ``reason`` is a stable short tag.

    Reasons: "type", "length", "magic", "version", "crc", "reserved", "tag", "unbound", "key",
    "range", "team", "robot_id", "value". Messages never contain key material or expected tags.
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
    """One status report from one robot, in SI units (before quantisation / after decoding).

    ``boot_nonce``: the keyed robot's nonce of this boot (1..2^32-1, carried by version 2 only);
    0 for an unkeyed robot (version 1).
    """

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
    boot_nonce: int = NONCE_UNBOUND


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


def _nonce_bytes(nonce: int, name: str, allow_unbound: bool) -> bytes:
    """``nonce`` as 4 bytes little-endian; PacketError("value") outside 0 (if allowed)..2^32-1."""
    try:
        n = operator.index(nonce)
    except TypeError:
        n = -1
    if not (0 if allow_unbound else 1) <= n < U32_MOD:
        lo = 0 if allow_unbound else 1
        raise PacketError("value", f"{name}: expected an integer {lo}..{U32_MOD - 1}, "
                                   f"got {nonce!r}")
    return _NONCE.pack(n)


def encode_wheels(pkt: WheelPacket, key: bytes | None = None,
                  nonce: int = NONCE_UNBOUND) -> bytes:
    """Pack a wheel packet: version 1, 22 bytes, without ``key``; with ``key`` version 2, 30
    bytes, tagged over ``nonce`` (the robot's boot nonce; ``NONCE_UNBOUND`` while the host has not
    learnt it, which no robot accepts)."""
    flags = ((FLAG_DRIBBLER if pkt.dribbler else 0) | (FLAG_KICK_ARMED if pkt.kick_armed else 0)
             | (FLAG_CHIP if pkt.chip else 0) | (FLAG_HALT if pkt.halt else 0))
    if key is not None:
        _check_key(key)
        prefix = _nonce_bytes(nonce, "nonce", True)
        flags |= FLAG_AUTH_TAG
    w = _wheels(pkt.wheel_speeds_radps)
    body = _WHEEL_BODY.pack(
        WHEEL_MAGIC, VERSION if key is None else VERSION_BOUND,
        _team_id_byte(pkt.team, pkt.robot_id), flags,
        pkt.seq % U16_MOD, pkt.host_time_ms % U32_MOD, w[0], w[1], w[2], w[3],
        _quantise(pkt.kick_speed_mps, KICK_SPEED_UNITS_PER_MPS, 0, U8_MAX, "kick_speed_mps"),
        _quantise(pkt.dribbler_pct, 1, 0, DRIBBLER_MAX_PCT, "dribbler_pct"))
    out = body + _CRC.pack(crc16_ccitt_false(body))
    return out + tag8(key, prefix + out) if key is not None else out


def _check_frame(data: bytes | bytearray | memoryview, what: str, magic: int,
                 sizes: tuple[int, ...], size_of_version: dict[int, int] | None = None) -> int:
    """Length, magic, version (and, given ``size_of_version``, that the length is the
    version's), CRC and the team/id byte; returns the version."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise PacketError("type", f"{what}: expected bytes, got {type(data).__name__}")
    n = len(data)
    if n not in sizes:
        want = " or ".join(str(s) for s in sizes)
        raise PacketError("length", f"{what}: length {n} bytes, expected {want}")
    if data[0] != magic:
        raise PacketError("magic", f"{what}: magic 0x{data[0]:02X}, expected 0x{magic:02X}")
    version = data[1]
    if version not in (VERSION, VERSION_BOUND):
        raise PacketError("version", f"{what}: version {version}, expected {VERSION} or "
                                     f"{VERSION_BOUND}")
    if size_of_version is not None and n != size_of_version[version]:
        raise PacketError("length", f"{what}: version {version} is {size_of_version[version]} "
                                    f"bytes, got {n}")
    crc_at = TELEMETRY_BOUND_CRC_OFFSET if n == TELEMETRY_BOUND_SIZE else CRC_OFFSET
    got = data[crc_at] | (data[crc_at + 1] << 8)
    want_crc = crc16_ccitt_false(data[:crc_at])
    if got != want_crc:
        raise PacketError("crc", f"{what}: CRC 0x{got:04X} does not match the content "
                                 f"(0x{want_crc:04X})")
    if data[2] & ~(TEAM_BIT | ROBOT_ID_MASK):
        raise PacketError("reserved", f"{what}: reserved bits set in team/id byte "
                                      f"0x{data[2]:02X}")
    return version


_WHEEL_SIZES = (WHEEL_SIZE, WHEEL_TAGGED_SIZE)
_TELEMETRY_SIZES = (TELEMETRY_SIZE, TELEMETRY_BOUND_SIZE)
_TELEMETRY_SIZE_OF = {VERSION: TELEMETRY_SIZE, VERSION_BOUND: TELEMETRY_BOUND_SIZE}


def decode_wheels(data: bytes | bytearray | memoryview, key: bytes | None = None,
                  nonce: int = NONCE_UNBOUND) -> WheelPacket:
    """Validate and unpack a wheel packet.

    With ``key`` the packet must be version 2 with a tag over ``nonce`` that matches (constant-time
    compare), else reason "tag" — or "unbound" when the tag is one over ``NONCE_UNBOUND`` (a host
    that has not learnt this boot's nonce yet). Without a key the packet must be version 1 without
    a tag, else "tag": host and robot disagree about authentication, and failing loudly beats
    silently running unauthenticated.
    """
    version = _check_frame(data, "wheel packet", WHEEL_MAGIC, _WHEEL_SIZES)
    flags = data[3]
    if flags & ~WHEEL_FLAGS_KNOWN:
        raise PacketError("reserved", f"wheel packet: reserved flag bits set in 0x{flags:02X}")
    tagged = bool(flags & FLAG_AUTH_TAG)
    if tagged != (len(data) == WHEEL_TAGGED_SIZE):
        raise PacketError("length", f"wheel packet: auth-tag flag is {int(tagged)} but length is "
                                    f"{len(data)} bytes")
    if key is not None:
        _check_key(key)
        if not tagged or version != VERSION_BOUND:
            raise PacketError("tag", f"wheel packet: version {version}"
                                     f"{'' if tagged else ' without auth tag'}, but a team key "
                                     f"is configured (version {VERSION_BOUND}, tagged, expected)")
        body, tag = bytes(data[:WHEEL_SIZE]), bytes(data[WHEEL_SIZE:])
        if not hmac.compare_digest(tag8(key, _nonce_bytes(nonce, "nonce", True) + body), tag):
            if nonce != NONCE_UNBOUND and hmac.compare_digest(
                    tag8(key, _NONCE.pack(NONCE_UNBOUND) + body), tag):
                raise PacketError("unbound", "wheel packet: tagged without this robot's boot "
                                             "nonce (the host has not learnt it yet)")
            raise PacketError("tag", "wheel packet: auth tag does not match the team key and "
                                     "boot nonce")
    elif tagged or version != VERSION:
        raise PacketError("tag", f"wheel packet: version {version}"
                                 f"{' with auth tag' if tagged else ''}, but no team key is "
                                 "configured")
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


def encode_telemetry(t: Telemetry, key: bytes | None = None) -> bytes:
    """Pack a telemetry packet: version 1, 22 bytes, without ``key`` (``boot_nonce`` must be 0);
    with ``key`` version 2, 34 bytes: the v1 fields, ``boot_nonce`` (1..2^32-1), the CRC over
    bytes 0-23 and the tag over bytes 0-25. Battery clamps to 0..65535 mV."""
    flags = ((STATUS_BALL_IN_DRIBBLER if t.ball_in_dribbler else 0)
             | (STATUS_KICKER_CHARGED if t.kicker_charged else 0)
             | (STATUS_WATCHDOG_TRIPPED if t.watchdog_tripped else 0)
             | (STATUS_HALTED if t.halted else 0))
    if key is None:
        if t.boot_nonce != NONCE_UNBOUND:
            raise PacketError("value", "boot_nonce: only a keyed robot (telemetry version 2) "
                                       "has one")
    else:
        _check_key(key)
        nonce = _nonce_bytes(t.boot_nonce, "boot_nonce", False)
    w = _wheels(t.wheel_speeds_radps)
    body = _TELEMETRY_BODY.pack(
        TELEMETRY_MAGIC, VERSION if key is None else VERSION_BOUND,
        _team_id_byte(t.team, t.robot_id), flags,
        t.last_seq % U16_MOD, t.robot_time_ms % U32_MOD, w[0], w[1], w[2], w[3],
        _quantise(t.battery_mv, 1, 0, U16_MAX, "battery_mv"))
    if key is None:
        return body + _CRC.pack(crc16_ccitt_false(body))
    body += nonce
    body += _CRC.pack(crc16_ccitt_false(body))
    return body + tag8(key, body)


def decode_telemetry(data: bytes | bytearray | memoryview, key: bytes | None = None, *,
                     authenticate: bool = True) -> Telemetry:
    """Validate and unpack a telemetry packet.

    With ``key`` it must be version 2 with a matching tag (else "tag"); without a key version 1
    (a version 2 packet: "tag", the robot is keyed and this host is not). ``authenticate=False``
    accepts version 2 without checking its tag: for relays that hold no key (the serial bridge);
    the nonce of such a packet must not be trusted.
    """
    version = _check_frame(data, "telemetry", TELEMETRY_MAGIC, _TELEMETRY_SIZES,
                           _TELEMETRY_SIZE_OF)
    flags = data[3]
    if flags & ~STATUS_FLAGS_KNOWN:
        raise PacketError("reserved", f"telemetry: reserved status bits set in 0x{flags:02X}")
    nonce = NONCE_UNBOUND
    if version == VERSION_BOUND:
        (nonce,) = _NONCE.unpack_from(data, CRC_OFFSET)
        if nonce == NONCE_UNBOUND:
            raise PacketError("range", "telemetry: boot nonce 0 (no robot draws it)")
        if key is not None:
            _check_key(key)
            body = bytes(data[:TELEMETRY_BOUND_BODY_SIZE])
            if not hmac.compare_digest(tag8(key, body), bytes(data[TELEMETRY_BOUND_BODY_SIZE:])):
                raise PacketError("tag", "telemetry: auth tag does not match the team key")
        elif authenticate:
            raise PacketError("tag", "telemetry: version 2 (tagged), but no team key is "
                                     "configured")
    elif key is not None:
        raise PacketError("tag", "telemetry: version 1 (no tag), but a team key is configured")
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
        halted=bool(flags & STATUS_HALTED), boot_nonce=nonce)
