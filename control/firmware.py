"""The robot-side program (DESIGN.md "Robot side"), for many robots at once.

Per robot: validate each wheel packet (``core.packet.decode_wheels``: length, magic, version, CRC,
reserved bits, auth tag), check it is addressed to this robot, reject stale and replayed sequence
numbers (u16 serial-number arithmetic), hold the last good set point and flags, and count every
reject by reason. Every sample (1 kHz) ``step`` runs the wheel PID of every robot in one vectorised
call; the set point is forced to zero (active braking) while the robot is halted by its last packet
or its watchdog has tripped (no good packet for ``RobotConfig.watchdog_s``, and at boot).
Time is given by the caller (``t_ns``); nothing here reads a clock. See docs/control.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np

from control.config import RobotConfig
from control.pid import FixedPid, Pid, from_q, to_q
from core import packet

Arithmetic = Literal["fixed", "float"]

#: Reject reasons counted per robot: the codec's PacketError reasons, then the firmware's own.
REASONS: tuple[str, ...] = ("type", "length", "magic", "version", "crc", "reserved", "tag",
                            "range", "address", "stale", "replay")
PACKET_WHEELS = 4


class Firmware:
    """Firmware state of ``n_robots`` robots of one ``team`` sharing one ``RobotConfig``.

    Robot k answers to ``robot_ids[k]``; arrays are indexed by k. ``arithmetic`` picks the
    fixed-point PID (the paper's, default) or the float one.
    """

    def __init__(self, n_robots: int, team: str, robot_ids: Sequence[int],
                 config: RobotConfig | None = None, key: bytes | None = None,
                 arithmetic: Arithmetic = "fixed") -> None:
        self.config = config or RobotConfig()
        ids = [int(i) for i in robot_ids]
        if n_robots < 1 or len(ids) != n_robots:
            raise ValueError(f"firmware: robot_ids must list n_robots={n_robots} ids, got {ids}")
        if team not in ("blue", "yellow"):
            raise ValueError(f"firmware: team must be 'blue' or 'yellow', got {team!r}")
        if any(not 0 <= i <= packet.MAX_ROBOT_ID for i in ids) or len(set(ids)) != len(ids):
            raise ValueError(f"firmware: robot_ids must be distinct integers 0..."
                             f"{packet.MAX_ROBOT_ID}, got {ids}")
        if key is not None and len(key) < packet.MIN_KEY_BYTES:
            raise ValueError(f"firmware: key must be at least {packet.MIN_KEY_BYTES} bytes, got "
                             f"{len(key)}")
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
        self.team = team
        self.robot_ids = tuple(ids)
        self.key = key
        self.arithmetic = arithmetic
        self.watchdog_ns = round(self.config.watchdog_s * 1e9)
        shape = (n_robots, n_wheels)
        pid_cls = FixedPid if arithmetic == "fixed" else Pid
        self.pid: Pid | FixedPid = pid_cls(shape, self.config.pid)
        self.counters: dict[str, np.ndarray] = {r: np.zeros(n_robots, dtype=np.int64)
                                                for r in ("accepted", *REASONS)}
        self.setpoint_radps = np.zeros(shape)
        self.measured_radps = np.zeros(shape)
        self.halted = np.zeros(n_robots, dtype=bool)
        self.watchdog_tripped = np.ones(n_robots, dtype=bool)
        self.kick_speed_mps = np.zeros(n_robots)
        self.dribbler_pct = np.zeros(n_robots)
        self.kick_armed = np.zeros(n_robots, dtype=bool)
        self.chip = np.zeros(n_robots, dtype=bool)
        self.dribbler = np.zeros(n_robots, dtype=bool)
        self.last_seq = np.zeros(n_robots, dtype=np.int64)
        self._have_seq = np.zeros(n_robots, dtype=bool)
        self._last_good_ns = np.zeros(n_robots, dtype=np.int64)
        self._have_good = np.zeros(n_robots, dtype=bool)

    def reboot(self, robot_index: int) -> None:
        """Power-cycle one robot: forget its sequence number, set point and controller state."""
        k = robot_index
        self._have_seq[k] = False
        self._have_good[k] = False
        self.watchdog_tripped[k] = True
        self.halted[k] = False
        self.setpoint_radps[k] = 0.0
        self._set_actuators(k, 0.0, 0.0, False, False, False)
        self.pid.reset(np.arange(self.n_robots)[:, None] == k)

    def _set_actuators(self, k: int, kick: float, dribbler_pct: float, kick_armed: bool,
                       chip: bool, dribbler: bool) -> None:
        self.kick_speed_mps[k] = kick
        self.dribbler_pct[k] = dribbler_pct
        self.kick_armed[k] = kick_armed
        self.chip[k] = chip
        self.dribbler[k] = dribbler

    def receive(self, robot_index: int, packet_bytes: bytes, t_ns: int) -> tuple[bool, str]:
        """Offer one radio payload to robot ``robot_index`` at ``t_ns``.

        Returns (True, "accepted") or (False, reason); every outcome is counted in
        ``counters[reason][robot_index]``.
        """
        k = robot_index
        try:
            pkt = packet.decode_wheels(packet_bytes, self.key)
        except packet.PacketError as exc:
            return self._count(k, exc.reason)
        if pkt.team != self.team or pkt.robot_id != self.robot_ids[k]:
            return self._count(k, "address")
        # Sequence numbers restart with the host; without a key a silent robot (watchdog tripped)
        # resynchronises on the next good packet. With a key, ordering is strict: replay defence.
        resync = not self._have_seq[k] or (self.key is None and self._tripped(k, t_ns))
        if not resync:
            last = int(self.last_seq[k])
            if pkt.seq == last:
                return self._count(k, "replay")
            if not packet.seq_is_newer(pkt.seq, last):
                return self._count(k, "stale")
        self.last_seq[k] = pkt.seq
        self._have_seq[k] = True
        self._last_good_ns[k] = t_ns
        self._have_good[k] = True
        limit = self.config.max_wheel_speed_radps
        self.setpoint_radps[k] = np.clip(pkt.wheel_speeds_radps[: self.n_wheels], -limit, limit)
        self.halted[k] = pkt.halt
        if pkt.halt:
            self._set_actuators(k, 0.0, 0.0, False, False, False)
        else:
            self._set_actuators(k, pkt.kick_speed_mps, pkt.dribbler_pct, pkt.kick_armed,
                                pkt.chip, pkt.dribbler)
        return self._count(k, "accepted")

    def _count(self, k: int, reason: str) -> tuple[bool, str]:
        if reason not in self.counters:
            self.counters[reason] = np.zeros(self.n_robots, dtype=np.int64)
        self.counters[reason][k] += 1
        return reason == "accepted", reason

    def _tripped(self, k: int, t_ns: int) -> bool:
        return not self._have_good[k] or t_ns - int(self._last_good_ns[k]) >= self.watchdog_ns

    def counts(self, robot_index: int | None = None) -> dict[str, int]:
        """Counter values of one robot, or summed over all robots."""
        if robot_index is None:
            return {r: int(c.sum()) for r, c in self.counters.items()}
        return {r: int(c[robot_index]) for r, c in self.counters.items()}

    def step(self, t_ns: int, measured_wheel_speeds) -> np.ndarray:
        """One 1 ms sample: measured wheel speeds (n_robots, n_wheels) rad/s → PWM in
        [−output_limit, output_limit] of the same shape."""
        y = np.asarray(measured_wheel_speeds, dtype=float)
        if y.shape != self.setpoint_radps.shape:
            raise ValueError(f"firmware.step: measured_wheel_speeds must have shape "
                             f"{self.setpoint_radps.shape}, got {y.shape}")
        self.measured_radps = y.copy()
        self.watchdog_tripped = ~self._have_good | (t_ns - self._last_good_ns >= self.watchdog_ns)
        tripped = self.watchdog_tripped
        if tripped.any():
            self.kick_speed_mps[tripped] = 0.0
            self.dribbler_pct[tripped] = 0.0
            self.kick_armed[tripped] = False
            self.chip[tripped] = False
            self.dribbler[tripped] = False
        sp = np.where((tripped | self.halted)[:, None], 0.0, self.setpoint_radps)
        if isinstance(self.pid, FixedPid):
            return from_q(self.pid.step_q(to_q(sp), to_q(y)))
        return self.pid.step(sp, y)

    def telemetry(self, robot_index: int, t_ns: int, *, battery_mv: int,
                  ball_in_dribbler: bool = False, kicker_charged: bool = False) -> bytes:
        """Telemetry packet v1 of robot ``robot_index``: status, last sequence number, robot time
        (ms of ``t_ns``), the wheel speeds last given to ``step``, battery."""
        k = robot_index
        w = [0.0] * PACKET_WHEELS
        w[: self.n_wheels] = (float(x) for x in self.measured_radps[k])
        return packet.encode_telemetry(packet.Telemetry(
            team=self.team, robot_id=self.robot_ids[k], last_seq=int(self.last_seq[k]),
            robot_time_ms=t_ns // 1_000_000, wheel_speeds_radps=tuple(w),
            battery_mv=battery_mv, ball_in_dribbler=ball_in_dribbler,
            kicker_charged=kicker_charged, watchdog_tripped=bool(self.watchdog_tripped[k]),
            halted=bool(self.halted[k])))
