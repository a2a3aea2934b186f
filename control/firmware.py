"""The robot-side program (DESIGN.md "Robot side"), for many robots at once.

Per robot: validate each wheel packet (``core.packet.decode_wheels``: length, magic, version, CRC,
reserved bits, auth tag — for a keyed robot over its boot nonce, drawn at every boot and reported in
its telemetry v2, so nothing recorded before a reboot is accepted), check it is addressed to this
robot, reject stale and replayed sequence
numbers (u16 serial-number arithmetic), hold the last good set point and flags, and count every
reject by reason. Every sample (1 kHz) ``step`` runs the wheel PID of every robot in one vectorised
call; the set point is forced to zero (active braking) while the robot is halted by its last packet
or its watchdog has tripped (no good packet for ``RobotConfig.watchdog_s``, and at boot).
Time is given by the caller (``t_ns``); nothing here reads a clock. See docs/control.md.

One instance may serve the robots of both teams (the simulator runs all 22 in one bank: the cost
of a step is mostly per call, not per robot); each robot then has its own team and key.
"""

from __future__ import annotations

import secrets
from array import array
from collections.abc import Callable, Mapping, Sequence
from typing import Literal

import numpy as np

from control.config import RobotConfig
from control.pid import SIGNAL_FRAC_BITS, FixedPid, Pid, to_q
from core import packet
from core.clock import NS_PER_MS, NS_PER_S
from core.jit import kernels

Arithmetic = Literal["fixed", "float"]

#: Reject reasons counted per robot: the codec's PacketError reasons, then the firmware's own.
REASONS: tuple[str, ...] = ("type", "length", "magic", "version", "crc", "reserved", "tag",
                            "unbound", "range", "address", "stale", "replay")
PACKET_WHEELS = 4
TEAMS = ("blue", "yellow")
_Q_LSB = 2.0 ** -SIGNAL_FRAC_BITS   # Q16.16 → float, exactly (power of two)
_NEVER_NS = np.iinfo(np.int64).min  # watchdog deadline of a robot without a good packet


_HALF_U32 = packet.U32_MOD // 2     # host times this far apart or more count as going back
_BYTES = (bytes, bytearray)
_REPLAY, _STALE = 1 + REASONS.index("replay"), 1 + REASONS.index("stale")   # counter rows
#: ``receive``'s result for each row of the counter table (the last, -1: not yet received).
_OUTCOMES = ((True, "accepted"), *((False, r) for r in REASONS), None)


def _int64s(n: int, value: int = 0) -> array:
    """``n`` int64 values in an ``array`` (fixed size: numpy views share its memory)."""
    return array("q", [value]) * n


def safety_clamp(wheels_radps: Sequence[float], limit_radps: float) -> Sequence[float]:
    """Each wheel set point limited to ±``limit_radps`` on its own: the robot's last line of
    defence, not a feasibility step. The host already sends feasible commands (the planner and
    the radio scale each robot's velocity with ``control.kinematics.WheelLayout.saturate``, which
    keeps the direction), so for them this is the identity; it acts only on a packet from a host
    that skipped that step, and then protects the motors rather than the direction of motion.
    Plain Python: ``np.clip`` on four values costs more than the rest of ``receive``."""
    hi = limit_radps
    lo = -hi
    if lo <= min(wheels_radps) and max(wheels_radps) <= hi:
        return wheels_radps
    return [lo if x < lo else hi if x > hi else x for x in wheels_radps]


def draw_boot_nonce() -> int:
    """A boot nonce from the OS's random source: 1..2^32-1 (0 means "unbound" on the wire)."""
    return 1 + secrets.randbelow(packet.U32_MOD - 1)


class Firmware:
    """Firmware state of ``n_robots`` robots sharing one ``RobotConfig``.

    Robot k is robot ``robot_ids[k]`` of ``team`` (one team for all, or a sequence of one team per
    robot); arrays are indexed by k. ``key``: the auth key of every robot, or a mapping team →
    key (a team missing from it: no key). ``arithmetic`` picks the fixed-point PID (the paper's,
    default) or the float one.
    """

    def __init__(self, n_robots: int, team: str | Sequence[str], robot_ids: Sequence[int],
                 config: RobotConfig | None = None,
                 key: bytes | Mapping[str, bytes | None] | None = None,
                 arithmetic: Arithmetic = "fixed",
                 nonce_source: Callable[[], int] = draw_boot_nonce) -> None:
        self.config = config or RobotConfig()
        ids = [int(i) for i in robot_ids]
        if n_robots < 1 or len(ids) != n_robots:
            raise ValueError(f"firmware: robot_ids must list n_robots={n_robots} ids, got {ids}")
        teams = (team,) * n_robots if isinstance(team, str) else tuple(team)
        if len(teams) != n_robots or any(t not in TEAMS for t in teams):
            raise ValueError(f"firmware: team must be 'blue' or 'yellow' or one of them per "
                             f"robot, got {team!r}")
        robots = list(zip(teams, ids, strict=True))
        if any(not 0 <= i <= packet.MAX_ROBOT_ID for i in ids) or len(set(robots)) != len(ids):
            raise ValueError(f"firmware: robot_ids must be distinct integers 0..."
                             f"{packet.MAX_ROBOT_ID} within a team, got {ids}")
        keys = tuple(key.get(t) for t in teams) if isinstance(key, Mapping) else (key,) * n_robots
        for k in keys:
            if k is not None and len(k) < packet.MIN_KEY_BYTES:
                raise ValueError(f"firmware: key must be at least {packet.MIN_KEY_BYTES} bytes, "
                                 f"got {len(k)}")
        n_wheels = len(self.config.wheel_angles_deg)
        if not 3 <= n_wheels <= PACKET_WHEELS:
            raise ValueError(f"firmware: wheel_angles_deg must name 3 or 4 wheels (the packet "
                             f"carries {PACKET_WHEELS}), got {n_wheels}")
        if not self.config.watchdog_s > 0:
            raise ValueError(f"firmware: watchdog_s must be > 0, got {self.config.watchdog_s}")
        if arithmetic not in ("fixed", "float"):
            raise ValueError(f"firmware: arithmetic must be 'fixed' or 'float', got {arithmetic!r}")
        self.n_robots = n_robots
        self.n_wheels = n_wheels
        self.teams = teams
        self.robot_ids = tuple(ids)
        self.keys = keys
        self.arithmetic = arithmetic
        self._fixed = arithmetic == "fixed"
        self.watchdog_ns = round(self.config.watchdog_s * NS_PER_S)
        shape = (n_robots, n_wheels)
        pid_cls = FixedPid if arithmetic == "fixed" else Pid
        self.pid: Pid | FixedPid = pid_cls(shape, self.config.pid)
        # One row per outcome ("accepted", then REASONS), one column per robot; ``counters``
        # names the rows (a reason the codec adds later gets an array of its own).
        # One row per outcome ("accepted", then REASONS), one column per robot; ``counters``
        # names the rows (a reason the codec adds later gets a row of its own).
        table = _int64s((1 + len(REASONS)) * n_robots)
        self._counter_table = np.frombuffer(table, dtype=np.int64).reshape(-1, n_robots)
        rows = memoryview(table)
        self.counters: dict[str, memoryview] = {
            r: rows[i * n_robots:(i + 1) * n_robots] for i, r in enumerate(("accepted", *REASONS))}
        self._accepted = self.counters["accepted"]
        self._team_id_byte = np.array([(packet.TEAM_BIT if t == "yellow" else 0) | i
                                       for t, i in robots], dtype=np.uint8)
        self._wheel_limit_radps = float(self.config.max_wheel_speed_radps)
        # What each robot's last good packet commands, one row per robot: the wheel set points,
        # kick speed, dribbler percent, then the kick_armed, chip, dribbler and halt flags as
        # 0/1, so that ``receive`` stores a packet with one assignment.
        self._command = np.zeros((n_robots, n_wheels + 6))
        self._actuators = slice(n_wheels, n_wheels + 5)
        self._halt_col = n_wheels + 5
        self.setpoint_radps = self._command[:, :n_wheels]
        self.kick_speed_mps = self._command[:, n_wheels]
        self.dribbler_pct = self._command[:, n_wheels + 1]
        self._measured_radps = np.zeros(shape)     # kept here by the fixed-point path only
        self.watchdog_tripped = np.ones(n_robots, dtype=bool)
        # Per-robot sequence state: ``array`` objects, whose items ``receive`` reads and writes
        # about as fast as a list's (a numpy scalar costs several times that), with numpy views
        # of the same memory (``_np``) for the compiled loop of ``receive_all`` and the watchdog.
        self.last_seq = _int64s(n_robots)
        self.last_host_ms = _int64s(n_robots)
        self._have_seq = array("b", bytes(n_robots))
        self._nonce_source = nonce_source
        self.boot_nonce = [self._draw_nonce(k) for k in range(n_robots)]
        self._deadline_ns = _int64s(n_robots, _NEVER_NS)    # last good packet + watchdog_s
        self._np = tuple(np.frombuffer(a, dtype=d) for a, d in (
            (self.last_seq, np.int64), (self.last_host_ms, np.int64), (self._have_seq, np.bool_),
            (self._deadline_ns, np.int64)))
        self._unkeyed = all(k is None for k in keys)
        self._kernels = kernels("control.kernels")   # loaded now, not at the first radio tick
        # What the PID tracks (the set point, or 0 while tripped or halted; for the float PID kept
        # in its own set-point row, so its step copies nothing) and the time window in which it
        # stays valid: from the last evaluation to the earliest watchdog deadline, unless a packet
        # is accepted or a robot rebooted (``_changed``: the PID's reset also writes that row).
        self._tracked_radps = np.zeros(shape) if self._fixed else self.pid.setpoint
        self._tracked_q = np.zeros(shape, dtype=np.int64)
        self._changed = True
        self._checked_input: np.ndarray | None = None    # float64 input of the right shape
        self._valid_from_ns = 0
        self._valid_until_ns = 0

    def _draw_nonce(self, k: int) -> int:
        """A new boot nonce for robot k if it is keyed (``NONCE_UNBOUND`` for an unkeyed one)."""
        if self.keys[k] is None:
            return packet.NONCE_UNBOUND
        nonce = int(self._nonce_source())
        if not 0 < nonce < packet.U32_MOD:
            raise ValueError(f"firmware: a boot nonce must be 1..{packet.U32_MOD - 1}, got {nonce}")
        return nonce

    def reboot(self, robot_index: int) -> None:
        """Power-cycle one robot: forget its sequence number, set point and controller state, and
        (keyed) draw a new boot nonce, so no packet tagged for the previous boot is accepted."""
        k = robot_index
        self.boot_nonce[k] = self._draw_nonce(k)
        self._have_seq[k] = False
        self._deadline_ns[k] = _NEVER_NS
        self.watchdog_tripped[k] = True
        self._command[k] = 0.0                 # no set point, actuators off, not halted
        self.pid.reset(np.arange(self.n_robots)[:, None] == k)
        self._changed = True

    @property
    def kick_armed(self) -> np.ndarray:
        """Per robot: the kicker is armed (a new array)."""
        return self._command[:, self._halt_col - 3] != 0.0

    @property
    def chip(self) -> np.ndarray:
        """Per robot: the armed kick is a chip (a new array)."""
        return self._command[:, self._halt_col - 2] != 0.0

    @property
    def dribbler(self) -> np.ndarray:
        """Per robot: the dribbler is on (a new array)."""
        return self._command[:, self._halt_col - 1] != 0.0

    @property
    def halted(self) -> np.ndarray:
        """Per robot: its last good packet halts it (a new array)."""
        return self._command[:, self._halt_col] != 0.0

    def receive(self, robot_index: int, packet_bytes: bytes, t_ns: int) -> tuple[bool, str]:
        """Offer one radio payload to robot ``robot_index`` at ``t_ns``.

        Returns (True, "accepted") or (False, reason); every outcome is counted in
        ``counters[reason][robot_index]``.
        """
        k = robot_index
        key = self.keys[k]
        try:
            pkt = packet.decode_wheels(packet_bytes, key, self.boot_nonce[k])
        except packet.PacketError as exc:
            return self._count(k, exc.reason)
        if pkt.team != self.teams[k] or pkt.robot_id != self.robot_ids[k]:
            return self._count(k, "address")
        refused = self._sequence(k, pkt.seq, pkt.host_time_ms, t_ns)
        if refused:
            return self._count(k, refused)
        wheels = safety_clamp(pkt.wheel_speeds_radps[: self.n_wheels], self._wheel_limit_radps)
        self._changed = True
        if pkt.halt:                           # halted: actuators off
            self._command[k] = (*wheels, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
        else:
            self._command[k] = (*wheels, pkt.kick_speed_mps, pkt.dribbler_pct, pkt.kick_armed,
                                pkt.chip, pkt.dribbler, 0.0)
        self._accepted[k] += 1
        return True, "accepted"

    def _sequence(self, k: int, seq: int, host_ms: int, t_ns: int) -> str:
        """Robot k's check of a packet's sequence number and host time: "stale" or "replay", or
        "" after taking them as the newest (and restarting its watchdog)."""
        key = self.keys[k]
        if self._have_seq[k]:
            # Without a key a silent robot (watchdog tripped) resynchronises on any good packet:
            # the host may have restarted its counter. With a key the host time (monotonic on
            # the host) must never go back, which rejects recordings whatever their sequence
            # number, and a silent robot resynchronises only on a strictly newer host time.
            later_ms = (host_ms - self.last_host_ms[k]) % packet.U32_MOD
            if key is not None and later_ms >= _HALF_U32:
                return "stale"
            resync = t_ns >= self._deadline_ns[k] and (key is None or later_ms > 0)
            if not resync:
                last = self.last_seq[k]
                if seq == last:
                    return "replay"
                if not packet.seq_is_newer(seq, last):
                    return "stale"
        self.last_seq[k] = seq
        self.last_host_ms[k] = host_ms
        self._have_seq[k] = True
        self._deadline_ns[k] = t_ns + self.watchdog_ns
        return ""

    def receive_all(self, robot_indices: Sequence[int], packets: Sequence[bytes],
                    t_ns: int) -> list[tuple[bool, str]]:
        """Offer several payloads at ``t_ns``, ``packets[i]`` to robot ``robot_indices[i]``:
        the outcomes, counts and state of ``receive`` on each in turn.

        The radio delivers one packet per robot per tick. When the robots are distinct and
        unkeyed and every payload is a ``bytes`` of the wheel-packet size, one compiled call
        (``control.kernels.receive_plain``) checks, sequences and stores them all; a packet it
        does not pass goes through ``receive``, which names the reason. Anything else (a keyed
        bank, a robot twice, another size or type) is received packet by packet.
        """
        if len(robot_indices) != len(packets):
            raise ValueError(f"firmware.receive_all: {len(robot_indices)} robot indices for "
                             f"{len(packets)} packets")
        if (not self._unkeyed or not packets or len(set(robot_indices)) != len(packets)
                or min(robot_indices) < 0 or max(robot_indices) >= self.n_robots):
            return [self.receive(k, d, t_ns) for k, d in zip(robot_indices, packets, strict=True)]
        size = packet.WHEEL_SIZE
        if not all(type(d) in _BYTES for d in packets) or set(map(len, packets)) != {size}:
            return [self.receive(k, d, t_ns) for k, d in zip(robot_indices, packets, strict=True)]
        raw = np.frombuffer(b"".join(packets), dtype=np.uint8).reshape(len(packets), size)
        crc = np.fromiter([packet.crc16_ccitt_false(d[:packet.CRC_OFFSET]) for d in packets],
                          np.uint16, len(packets))
        codes = np.empty(len(packets), dtype=np.int64)
        if self._kernels.receive_plain(
                raw, crc, np.array(robot_indices, dtype=np.intp), t_ns, self._team_id_byte,
                *self._np, self.watchdog_ns, self._command, self._wheel_limit_radps,
                self._counter_table, 0, _REPLAY, _STALE, codes):
            self._changed = True
        out = [_OUTCOMES[c] for c in codes.tolist()]
        for i in np.flatnonzero(codes < 0).tolist():      # failed a header check: its reason
            out[i] = self.receive(robot_indices[i], packets[i], t_ns)
        return out

    def _count(self, k: int, reason: str) -> tuple[bool, str]:
        if reason not in self.counters:
            self.counters[reason] = memoryview(_int64s(self.n_robots))
        self.counters[reason][k] += 1
        return reason == "accepted", reason

    def counts(self, robot_index: int | None = None) -> dict[str, int]:
        """Counter values of one robot, or summed over all robots."""
        if robot_index is None:
            return {r: sum(c) for r, c in self.counters.items()}
        return {r: c[robot_index] for r, c in self.counters.items()}

    def step(self, t_ns: int, measured_wheel_speeds, out: np.ndarray | None = None) -> np.ndarray:
        """One 1 ms sample: measured wheel speeds (n_robots, n_wheels) rad/s → PWM in
        [−output_limit, output_limit] of the same shape (written into ``out`` when given)."""
        y = measured_wheel_speeds
        if y is not self._checked_input:       # the simulator passes one array every sample
            if type(y) is not np.ndarray or y.dtype != np.float64:
                y = np.asarray(y, dtype=float)
            if y.shape != self.setpoint_radps.shape:
                raise ValueError(f"firmware.step: measured_wheel_speeds must have shape "
                                 f"{self.setpoint_radps.shape}, got {y.shape}")
            if y is measured_wheel_speeds:
                self._checked_input = y
        if self._changed or not self._valid_from_ns <= t_ns < self._valid_until_ns:
            self._evaluate(t_ns)
        if self._fixed:
            np.copyto(self._measured_radps, y)
            return np.multiply(self.pid.step_q_in_range(self._tracked_q, to_q(y)), _Q_LSB,
                               out=out)
        return self.pid.step(self._tracked_radps, y, out=out)

    @property
    def measured_radps(self) -> np.ndarray:
        """The wheel speeds (n_robots, n_wheels) last given to ``step``, in rad/s (the float
        PID's own copy of them)."""
        return self._measured_radps if self._fixed else self.pid.measurement

    def _evaluate(self, t_ns: int) -> None:
        """Watchdog and halt at ``t_ns``: trip flags, kicker and dribbler off where tripped, the
        set point the PID tracks, and until when all of it holds (the next watchdog deadline)."""
        deadline_ns = self._np[3]
        tripped = t_ns >= deadline_ns
        self.watchdog_tripped = tripped
        if np.count_nonzero(tripped):
            self._command[tripped, self._actuators] = 0.0
            np.copyto(self._tracked_radps, np.where((tripped | self.halted)[:, None], 0.0,
                                                    self.setpoint_radps))
            running = deadline_ns[~tripped]
            until = int(running.min()) if running.size else float("inf")
        else:
            if np.count_nonzero(self.halted):
                np.copyto(self._tracked_radps, np.where(self.halted[:, None], 0.0,
                                                        self.setpoint_radps))
            else:
                np.copyto(self._tracked_radps, self.setpoint_radps)
            until = int(deadline_ns.min())
        if self._fixed:
            self._tracked_q = to_q(self._tracked_radps)
        self._valid_from_ns = t_ns
        self._valid_until_ns = until
        self._changed = False

    def telemetry(self, robot_index: int, t_ns: int, *, battery_mv: int,
                  ball_in_dribbler: bool = False, kicker_charged: bool = False) -> bytes:
        """Telemetry packet of robot ``robot_index``: status, last sequence number, robot time
        (ms of ``t_ns``), the wheel speeds last given to ``step``, battery; a keyed robot's is
        version 2, with its boot nonce and tagged."""
        k = robot_index
        w = self.measured_radps[k].tolist()
        if len(w) < PACKET_WHEELS:
            w += [0.0] * (PACKET_WHEELS - len(w))
        return packet.encode_telemetry(packet.Telemetry(
            team=self.teams[k], robot_id=self.robot_ids[k], last_seq=self.last_seq[k],
            robot_time_ms=t_ns // NS_PER_MS, wheel_speeds_radps=tuple(w),
            battery_mv=battery_mv, ball_in_dribbler=ball_in_dribbler,
            kicker_charged=kicker_charged, watchdog_tripped=self.watchdog_tripped[k].item(),
            halted=bool(self._command[k, self._halt_col]), boot_nonce=self.boot_nonce[k]),
            self.keys[k])
