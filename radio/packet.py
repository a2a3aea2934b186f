"""Host side of the radio packets: per-robot sequence counters and boot nonces, team-key loading.

The byte codec itself is ``core.packet`` (shared with the robot firmware). The team key is secret:
it is held in a ``TeamKey`` whose ``repr``/``str`` are redacted, and no message here contains it.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

from core.clock import NS_PER_MS
from core.config import ConfigError
from core.msgs import Team
from core.packet import (
    MAX_ROBOT_ID,
    MIN_KEY_BYTES,
    NONCE_UNBOUND,
    U16_MOD,
    U32_MOD,
    PacketError,
    WheelPacket,
    check_robot_id,
    encode_wheels,
)


class TeamKey(bytes):
    """Key bytes that never show themselves: ``repr``, ``str`` and ``format`` are redacted."""

    def __repr__(self) -> str:
        return "TeamKey(<redacted>)"

    __str__ = __repr__

    def __format__(self, spec: str) -> str:
        return repr(self)


def team_key(config_value: str | None, env_var: str) -> TeamKey | None:
    """The team key from a hex string in config or in environment variable ``env_var``.

    Returns None when neither is set (or both are empty): packets then go without a tag. Setting
    both is an error, so it is never ambiguous which key is live. Errors name the source, never
    the value.
    """
    from_config = (config_value or "").strip()
    from_env = os.environ.get(env_var, "").strip()
    if from_config and from_env:
        raise ConfigError(f"team key: set both in config and in ${env_var}; set it in one place")
    text, source = (from_config, "config") if from_config else (from_env, f"${env_var}")
    if not text:
        return None
    try:
        key = bytes.fromhex(text.removeprefix("0x"))
    except ValueError:
        raise ConfigError(f"team key from {source}: not a hex string "
                          "(expected an even number of digits 0-9, a-f)") from None
    if len(key) < MIN_KEY_BYTES:
        raise ConfigError(f"team key from {source}: {len(key)} bytes, need at least "
                          f"{MIN_KEY_BYTES} ({2 * MIN_KEY_BYTES} hex digits)")
    return TeamKey(key)


class PacketWriter:
    """Builds one team's wheel packets, holding each robot's sequence counter and boot nonce.

    Each robot's counter starts at ``first_seq`` and advances by one per packet (wrapping at
    2^16), so the robot can reject stale and replayed packets. Host time is ``t_ns`` in ms,
    wrapping at 2^32. With a key, packets are version 2, tagged over the robot's boot nonce as
    last learnt from its verified telemetry (``bind``); until then over ``NONCE_UNBOUND``, which
    the robot refuses (such a packet only polls it for its telemetry).
    """

    __slots__ = ("_key", "_nonce", "_seq", "team")

    def __init__(self, team: Team, key: bytes | None = None, first_seq: int = 0) -> None:
        if team not in ("blue", "yellow"):
            raise PacketError("team", f"team: expected 'blue' or 'yellow', got {team!r}")
        self.team: Team = team
        self._key = TeamKey(key) if key is not None else None
        self._seq = [first_seq % U16_MOD] * (MAX_ROBOT_ID + 1)
        self._nonce = [NONCE_UNBOUND] * (MAX_ROBOT_ID + 1)

    def __repr__(self) -> str:
        return f"PacketWriter(team={self.team!r}, authenticated={self.authenticated})"

    @property
    def authenticated(self) -> bool:
        """True when packets carry the HMAC tag."""
        return self._key is not None

    def bind(self, robot_id: int, nonce: int) -> bool:
        """Tag ``robot_id``'s packets over ``nonce`` from now on (a keyed writer only; the nonce
        must come from telemetry whose tag verified). True when it changed (a boot)."""
        i = check_robot_id(robot_id)
        if self._key is None or not 0 < nonce < U32_MOD:
            raise PacketError("value", f"bind: robot {i}: a keyed writer and a nonce "
                                       f"1..2^32-1 are needed, got {nonce!r}")
        changed = self._nonce[i] != nonce
        self._nonce[i] = nonce
        return changed

    def bound(self, robot_id: int) -> bool:
        """True when packets to ``robot_id`` will be accepted as far as the nonce goes: no key,
        or its boot nonce is known."""
        return self._key is None or self._nonce[check_robot_id(robot_id)] != NONCE_UNBOUND

    def next_seq(self, robot_id: int) -> int:
        """The sequence number the next packet to ``robot_id`` will carry."""
        return self._seq[check_robot_id(robot_id)]

    def pack(self, robot_id: int, wheel_speeds_radps: Sequence[float], t_ns: int, *,
             kick_speed_mps: float = 0.0, dribbler_pct: float = 0.0, dribbler: bool = False,
             kick_armed: bool = False, chip: bool = False, halt: bool = False) -> bytes:
        """Encode one wheel packet for ``robot_id`` valid at ``t_ns`` and advance its counter."""
        i = check_robot_id(robot_id)
        seq = self._seq[i]
        data = encode_wheels(WheelPacket(
            team=self.team, robot_id=i, seq=seq, host_time_ms=t_ns // NS_PER_MS,
            wheel_speeds_radps=tuple(wheel_speeds_radps), kick_speed_mps=kick_speed_mps,
            dribbler_pct=dribbler_pct, dribbler=dribbler, kick_armed=kick_armed, chip=chip,
            halt=halt), self._key, self._nonce[i])
        self._seq[i] = (seq + 1) % U16_MOD
        return data
