"""Bounded fuzzing of the robot-side decoder (``control.firmware.Firmware.receive``).

``run_fuzz(n, seed)`` offers ``n`` random and mutated wheel packets (bit flips, truncation,
extension, wrong key, missing or unexpected tag, replay, replay of a packet from before the robot's
last reboot, unbound polls, mis-addressing, re-checksummed content mutations, random bytes) to two
firmware instances, one with a team key and one without, and
predicts every outcome with an oracle that is independent of ``core.packet``'s decoder: outcomes of
constructed mutations follow from how they were built, and arbitrary bytes are judged against
the protocol spec (docs/radio-protocol.md) with this module's own table CRC and ``hmac``.
The report says whether anything raised, whether any bad packet was accepted by the keyed robot,
whether any outcome differed from the prediction, and whether the reject counters match exactly.
"""

from __future__ import annotations

import collections
import hashlib
import hmac
import random
import time
from dataclasses import dataclass, field

from control.config import RobotConfig
from control.firmware import Firmware
from core.packet import WheelPacket, encode_wheels

KEY = bytes(range(0x40, 0x60))
WRONG_KEY = bytes(range(0x41, 0x61))
ROBOT_IDS = (0, 3, 7, 15)
FIRST_SEQ = 65536 - 700          # host counters wrap within the first thousand packets per robot
STEP_NS = 20_000                 # time between candidates: 50 kHz of radio traffic
PAUSE_NS = 150_000_000           # longer than the watchdog: exercises the resync rules
RESTART_PROB = 0.5               # a pause is a host restart (counters jump) this often
WATCHDOG_NS = round(RobotConfig().watchdog_s * 1e9)

REBOOT_PROB = 2e-4               # per candidate: one robot of the side power-cycles

KINDS = ("valid", "flip", "truncate", "extend", "wrong_key", "tag_mismatch", "replay",
         "old_boot", "unbound", "misaddressed", "recrc", "random")
_WEIGHTS = (30, 15, 6, 6, 5, 5, 10, 4, 3, 5, 10, 8)


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
        table.append(crc)
    return tuple(table)


_TABLE = _crc_table()


def crc16_reference(data: bytes) -> int:
    """CRC-16/CCITT-FALSE, table-driven in Python: the oracle's own, independent of the codec."""
    crc = 0xFFFF
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ _TABLE[(crc >> 8) ^ b]
    return crc


def _newer(a: int, b: int) -> bool:
    return 0 < (a - b) % 65536 < 32768


def _host_ms(data: bytes) -> int:
    return int.from_bytes(data[6:10], "little")


@dataclass
class _Robot:
    """The oracle's model of one robot's acceptance state and of its host's counter."""

    host_seq: int = FIRST_SEQ
    have_seq: bool = False
    last_seq: int = 0
    last_host_ms: int = 0
    have_good: bool = False
    last_good_ns: int = 0
    nonce: int = 0                 # the boot nonce the oracle expects (keyed side)
    history: collections.deque = field(default_factory=lambda: collections.deque(maxlen=32))
    old_boots: collections.deque = field(default_factory=lambda: collections.deque(maxlen=32))


class _Side:
    """One firmware instance (one team, keyed or not) with its oracle model and tallies."""

    def __init__(self, team: str, key: bytes | None, rng: random.Random) -> None:
        self.team = team
        self.key = key
        self._drawn: list[int] = []

        def nonce_source() -> int:         # the oracle sees every nonce the firmware draws
            self._drawn.append(rng.randrange(1, 2**32))
            return self._drawn[-1]

        self.fw = Firmware(len(ROBOT_IDS), team, ROBOT_IDS, key=key, nonce_source=nonce_source)
        self.robots = [_Robot(nonce=self._drawn[k] if key else 0) for k in range(len(ROBOT_IDS))]
        self.expected = [collections.Counter() for _ in ROBOT_IDS]

    def reboot(self, k: int) -> None:
        """Power-cycle robot k: a new boot nonce, no sequence state; its accepted packets so far
        become a recording from an earlier boot."""
        self.fw.reboot(k)
        r = self.robots[k]
        if self.key is not None:
            r.nonce = self._drawn[-1]
        r.old_boots.extend(r.history)
        r.history.clear()
        r.have_seq = r.have_good = False

    def tripped(self, k: int, t_ns: int) -> bool:
        r = self.robots[k]
        return not r.have_good or t_ns - r.last_good_ns >= WATCHDOG_NS

    def seq_outcome(self, k: int, seq: int, host_ms: int, t_ns: int) -> str:
        """Spec: with a key the host time never goes back; a silent robot resynchronises (with a
        key only on a strictly newer host time); otherwise the sequence number must be newer."""
        r = self.robots[k]
        if not r.have_seq:
            return "accepted"
        later = (host_ms - r.last_host_ms) % 2**32
        if self.key is not None and later >= 2**31:
            return "stale"
        if self.tripped(k, t_ns) and (self.key is None or later > 0):
            return "accepted"
        if seq == r.last_seq:
            return "replay"
        return "accepted" if _newer(seq, r.last_seq) else "stale"

    def packet(self, rng: random.Random, k: int, t_ns: int, *, key: bytes | None,
               robot_id: int | None = None, team: str | None = None,
               nonce: int | None = None) -> tuple[bytes, int]:
        """A fresh well-formed packet for robot k (its host counter advances), tagged over the
        robot's boot nonce unless ``nonce`` says otherwise; (bytes, seq)."""
        r = self.robots[k]
        seq = r.host_seq
        r.host_seq = (seq + rng.randint(1, 3)) % 65536     # the host skips some: lost packets
        u = rng.random
        pkt = WheelPacket(
            team=team or self.team, robot_id=ROBOT_IDS[k] if robot_id is None else robot_id,
            seq=seq, host_time_ms=t_ns // 1_000_000,
            wheel_speeds_radps=(u() * 400 - 200, u() * 400 - 200, u() * 400 - 200,
                                u() * 400 - 200),
            kick_speed_mps=u() * 8, dribbler_pct=u() * 120, dribbler=u() < 0.5,
            kick_armed=u() < 0.5, chip=u() < 0.5, halt=u() < 0.1)
        return encode_wheels(pkt, key, r.nonce if nonce is None else nonce), seq

    def spec_outcome(self, data: bytes, k: int, t_ns: int) -> str:
        """The protocol spec's verdict on arbitrary bytes offered to robot k."""
        n = len(data)
        if n not in (22, 30):
            return "length"
        if data[0] != 0x5A:
            return "magic"
        if data[1] not in (1, 2):
            return "version"
        if crc16_reference(data[:20]) != data[20] | data[21] << 8:
            return "crc"
        if data[2] & 0xE0 or data[3] & 0xE0:
            return "reserved"
        tagged = bool(data[3] & 0x10)
        if tagged != (n == 30):
            return "length"
        if self.key is None:
            if tagged or data[1] != 1:
                return "tag"
        elif not tagged or data[1] != 2:
            return "tag"
        elif self._tag(self.robots[k].nonce, data) != data[22:]:
            return "unbound" if self._tag(0, data) == data[22:] else "tag"
        if data[19] > 100:
            return "range"
        if (data[2] & 0x10) != (0x10 if self.team == "yellow" else 0) or \
                data[2] & 0x0F != ROBOT_IDS[k]:
            return "address"
        return self.seq_outcome(k, data[4] | data[5] << 8, _host_ms(data), t_ns)

    def _tag(self, nonce: int, data: bytes) -> bytes:
        return hmac.new(self.key, nonce.to_bytes(4, "little") + data[:22],
                        hashlib.sha256).digest()[:8]

    def accept(self, k: int, data: bytes, seq: int, t_ns: int) -> None:
        r = self.robots[k]
        r.have_seq, r.last_seq, r.last_host_ms = True, seq, _host_ms(data)
        r.have_good, r.last_good_ns = True, t_ns
        r.history.append(data)


def _flip(rng: random.Random, data: bytes, lo: int, hi: int) -> tuple[bytes, set[int]]:
    """Flip 1-3 distinct bits within bytes lo..hi-1; returns the result and the bytes touched."""
    bits = rng.sample(range(lo * 8, hi * 8), rng.randint(1, 3))
    out = bytearray(data)
    for b in bits:
        out[b // 8] ^= 1 << (b % 8)
    return bytes(out), {b // 8 for b in bits}


@dataclass
class FuzzReport:
    """Outcome of one fuzz run; ``ok`` is the pass verdict."""

    n: int
    seed: int
    elapsed_s: float
    by_kind: dict[str, int]
    exceptions: int
    first_exception: str
    mismatches: int
    first_mismatch: str
    bad_accepted_keyed: int
    counters_match: bool
    counts: dict[str, dict[str, int]]

    @property
    def ok(self) -> bool:
        return (self.exceptions == 0 and self.mismatches == 0 and self.bad_accepted_keyed == 0
                and self.counters_match)


def run_fuzz(n: int, seed: int = 1) -> FuzzReport:
    """Offer ``n`` fuzzed packets to a keyed and a keyless firmware; see the module docstring."""
    rng = random.Random(seed)
    sides = (_Side("yellow", KEY, rng), _Side("blue", None, rng))
    by_kind: collections.Counter[str] = collections.Counter()
    exceptions = mismatches = bad_accepted = 0
    first_exception = first_mismatch = ""
    t_ns = 1_000_000_000
    t0 = time.perf_counter()
    kinds = rng.choices(KINDS, _WEIGHTS, k=n)
    for i in range(n):
        if rng.random() < 2e-4:
            t_ns += PAUSE_NS
            if rng.random() < RESTART_PROB:          # the host restarted: counters start anew
                for s in sides:
                    for r in s.robots:
                        r.host_seq = rng.randrange(65536)
        else:
            t_ns += STEP_NS
        side = sides[i & 1]
        k = rng.randrange(len(ROBOT_IDS))
        if rng.random() < REBOOT_PROB:
            side.reboot(k)
        kind = kinds[i]
        key = side.key
        legit = False
        seq = -1
        if ((kind == "replay" and not side.robots[k].history)
                or (kind == "old_boot" and not side.robots[k].old_boots)
                or (kind == "unbound" and key is None)):
            kind = "valid"
        if kind == "valid":
            data, seq = side.packet(rng, k, t_ns, key=key)
            want = side.seq_outcome(k, seq, _host_ms(data), t_ns)
            legit = True
        elif kind == "flip":
            data, _ = side.packet(rng, k, t_ns, key=key)
            data, touched = _flip(rng, data, 0, len(data))
            want = ("magic" if 0 in touched else "version" if 1 in touched and data[1] not in (1, 2)
                    else "crc" if min(touched) < 22 else "tag")
        elif kind == "truncate":
            data, _ = side.packet(rng, k, t_ns, key=key)
            data = data[:rng.randrange(len(data))]
            want = "length"
        elif kind == "extend":
            data, _ = side.packet(rng, k, t_ns, key=key)
            data += rng.randbytes(rng.randint(1, 16))
            want = "length"
        elif kind == "wrong_key":
            data, _ = side.packet(rng, k, t_ns, key=WRONG_KEY)
            want = "tag"
        elif kind == "tag_mismatch":       # untagged to the keyed robot, tagged to the keyless
            data, _ = side.packet(rng, k, t_ns, key=None if key else KEY)
            want = "tag"
        elif kind == "replay":
            r = side.robots[k]
            data = rng.choice(r.history)
            seq = data[4] | data[5] << 8
            want = side.seq_outcome(k, seq, _host_ms(data), t_ns)
        elif kind == "old_boot":           # recorded before the robot's last reboot
            data = rng.choice(side.robots[k].old_boots)
            want = "tag" if key is not None else side.seq_outcome(
                k, data[4] | data[5] << 8, _host_ms(data), t_ns)
            seq = data[4] | data[5] << 8
        elif kind == "unbound":            # a host that has not learnt the nonce yet polls
            data, _ = side.packet(rng, k, t_ns, key=key, nonce=0)
            want = "unbound"
        elif kind == "misaddressed":
            other = rng.choice([i for i in range(16) if i != ROBOT_IDS[k]])
            wrong_team = rng.random() < 0.3
            data, _ = side.packet(rng, k, t_ns, key=key,
                                  robot_id=ROBOT_IDS[k] if wrong_team else other,
                                  team=("blue" if side.team == "yellow" else "yellow")
                                  if wrong_team else None)
            want = "address"
        elif kind == "recrc":              # content changed, CRC made valid again
            data, _ = side.packet(rng, k, t_ns, key=key)
            body, _ = _flip(rng, data, 2, 20)
            crc = crc16_reference(body[:20])
            data = body[:20] + bytes((crc & 0xFF, crc >> 8)) + data[22:]
            want = side.spec_outcome(data, k, t_ns)
            seq = data[4] | data[5] << 8
        else:                              # random bytes, half of them with a valid header
            size = rng.choice((0, 1, 5, 21, 22, 22, 23, 29, 30, 30, 31, 40))
            data = rng.randbytes(size)
            if size >= 2 and rng.random() < 0.5:
                data = b"\x5a\x01" + data[2:]
            want = side.spec_outcome(data, k, t_ns)
            seq = data[4] | data[5] << 8 if size >= 6 else -1
        by_kind[kind] += 1
        try:
            accepted, reason = side.fw.receive(k, data, t_ns)
        except Exception as exc:  # counting every escape is the point
            exceptions += 1
            if not first_exception:
                first_exception = f"{kind}: {type(exc).__name__}: {exc} for {data.hex()}"
            continue
        side.expected[k][want] += 1
        if reason != want or accepted != (want == "accepted"):
            mismatches += 1
            if not first_mismatch:
                first_mismatch = f"{kind} to {side.team}: got {reason}, want {want}: {data.hex()}"
        if accepted:
            if key is not None and not legit:
                bad_accepted += 1
            if want == "accepted":
                side.accept(k, data, seq, t_ns)
    counts = {}
    match = True
    for side in sides:
        label = "keyed" if side.key else "keyless"
        total: collections.Counter[str] = collections.Counter()
        for k in range(len(ROBOT_IDS)):
            got = {r: c for r, c in side.fw.counts(k).items() if c}
            match &= got == dict(side.expected[k])
            total.update(got)
        counts[label] = dict(sorted(total.items()))
    return FuzzReport(n=n, seed=seed, elapsed_s=time.perf_counter() - t0, by_kind=dict(by_kind),
                      exceptions=exceptions, first_exception=first_exception,
                      mismatches=mismatches, first_mismatch=first_mismatch,
                      bad_accepted_keyed=bad_accepted, counters_match=match, counts=counts)
