"""The radio process: planner commands in, wheel packets out, telemetry back as robot status and
the measured command latency.

Every robot of the team gets its latest command saturated keeping the direction
(``control.kinematics.saturate``, the planner's own function, with the robot's own wheel layout)
and converted by its wheel Jacobian; a zero command once no command arrived for
``command_timeout_s`` (planner gone) or when the command's ``t_ns`` is more than
``max_command_age_s`` old (a stale or replayed command is never sent); the halt flag while the
referee says HALT or the operator has stopped the team. Telemetry's echo of the last sequence
number received gives the command round trip; the one-way estimate goes out on
``{team}/radio/latency`` at ``latency_rate_hz`` (``radio.latency``, docs/radio.md).

Two ways to run it:

- lock-step (no ``clock``; ``smallsize match`` on the simulator): ``tick(t_ns)`` at
  ``RadioConfig.rate_hz`` sends one packet to every robot, taking the commands that arrived since
  the last tick.
- real time (a ``clock``; ``smallsize radio``): each command is converted and sent the moment it
  arrives (on the bus's delivery thread, under the node's lock), so the radio adds no waiting to
  the planner's latency; ``tick`` then only re-sends the last command as keep-alive to robots that
  got no packet during the last period.

Packet host times never go back (keyed robots reject a host time older than the last one).
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Mapping

import numpy as np

from control.config import RobotConfig
from control.kinematics import TeamWheels, WheelLayout, saturate
from core.bus import Bus
from core.clock import NS_PER_S, Clock
from core.codec import CodecError, decode
from core.config import ConfigError
from core.keys import FieldKeys, TeamKeys, key_id
from core.msgs import (
    CommandLatency,
    GameState,
    OperatorCommand,
    RefCommand,
    RobotCommand,
    RobotStatus,
)
from core.packet import MAX_ROBOT_ID, PacketError, decode_telemetry
from core.rejects import Rejects
from radio.config import RadioConfig
from radio.latency import LatencyEstimator
from radio.packet import PacketWriter, TeamKey, team_key

PACKET_WHEELS = 4
HALT_REPEATS = 3     # copies of the final halt packet: at 3 % loss, 1 in 37 000 robots misses all


def load_key(cfg: RadioConfig, team: str) -> TeamKey | None:
    """The team key of ``team`` from ``cfg.key_hex`` or the environment variable ``cfg.key_env``
    names (``{TEAM}`` replaced by BLUE or YELLOW); None when neither is set."""
    return team_key(cfg.key_hex, cfg.key_env.replace("{TEAM}", team.upper()))


class RadioNode:
    """Owns the radio's bus traffic; see the module docstring for the two ways to drive it.

    ``robots``: one robot config per robot id (each robot's own wheel layout and limit).
    """

    def __init__(self, bus: Bus, team: str, robots: Mapping[int, RobotConfig],
                 cfg: RadioConfig | None = None, field_keys: FieldKeys | None = None,
                 team_keys: TeamKeys | None = None, clock: Clock | None = None) -> None:
        self.cfg = cfg or RadioConfig()
        self.bus = bus
        self.keys = team_keys or TeamKeys(team)
        self.robot_ids = sorted(robots)
        if any(not 0 <= i <= MAX_ROBOT_ID for i in self.robot_ids):
            raise ConfigError(f"team.robot_ids: ids must be 0..{MAX_ROBOT_ID}, got "
                              f"{self.robot_ids}")
        try:
            self.wheels = TeamWheels([WheelLayout.from_config(robots[i])
                                      for i in self.robot_ids])
        except ValueError as exc:
            raise ConfigError(f"robot: {exc}") from None
        self._row = {rid: k for k, rid in enumerate(self.robot_ids)}
        self._key = load_key(self.cfg, team)
        self.writer = PacketWriter(team, self._key)
        self.period_ns = round(NS_PER_S / self.cfg.rate_hz)
        self._timeout_ns = round(self.cfg.command_timeout_s * NS_PER_S)
        self._max_age_ns = round(self.cfg.max_command_age_s * NS_PER_S)
        self.latency = LatencyEstimator(self.cfg.latency_window_s, self.cfg.uplink_share_frac,
                                        self.cfg.max_round_trip_s)
        self._latency_period_ns = round(NS_PER_S / self.cfg.latency_rate_hz)
        self._next_latency_ns: int | None = None
        self.last_latency: CommandLatency | None = None
        self._clock = clock
        self._lock = threading.Lock()
        self._referee_key = (field_keys or FieldKeys()).referee
        self._referee = bus.latest(self._referee_key, GameState)
        self._operator = bus.latest(self.keys.operator, OperatorCommand)
        # telemetry with its arrival instant: the tick's time in lock-step, the clock's on arrival
        # in real time (the round trip must not include the wait for the next tick)
        self._telemetry: collections.deque[tuple[int, str, bytes]] = collections.deque(
            maxlen=4096)
        if clock is None:
            self._telemetry_queue = bus.queue(self.keys.telemetry("*"), None, maxlen=4096)
        else:
            self._telemetry_queue = None
            bus.subscribe(self.keys.telemetry("*"), self._on_telemetry)
        self._wheel_keys = {i: self.keys.wheels(i) for i in self.robot_ids}
        self._status_keys = {i: self.keys.status(i) for i in self.robot_ids}
        self._latest: dict[int, tuple[int, RobotCommand]] = {}   # id → (arrival t_ns, command)
        self._last_event_ns: dict[int, int] = {}
        self._last_stamp_ns = -(2**63)
        self._sent: dict[int, collections.deque[tuple[int, int]]] = {
            i: collections.deque() for i in self.robot_ids}
        self._acked: dict[int, collections.deque[tuple[int, int]]] = {
            i: collections.deque() for i in self.robot_ids}
        self._stopped = False
        self.packets_sent = 0
        self.rejected_commands = 0
        self.stale_commands = 0
        self.telemetry_errors = 0
        self.rejects = Rejects("smallsize.radio")   # by reason; logged at a bounded rate
        self.rebinds = 0         # keyed: boot nonces learnt from verified telemetry (boots seen)
        self._key_rejects = 0
        if clock is None:
            self._commands = bus.latest(self.keys.command("*"), RobotCommand,
                                        keys=[self.keys.command(i) for i in self.robot_ids])
        else:
            self._commands = None
            bus.subscribe(self.keys.command("*"), self._on_command)

    def halted(self) -> bool:
        """True while the referee's last command is HALT or the operator has stopped the team."""
        state = self._referee.get(self._referee_key)
        if state is not None and state.command == RefCommand.HALT:
            return True
        op = self._operator.get(self.keys.operator)
        return op is not None and op.stop

    # --- sending ----------------------------------------------------------------------

    def _accept(self, key: str, cmd: RobotCommand, t_ns: int) -> int | None:
        """Record a command that arrived at ``t_ns``; its robot id, or None (counted) if the key
        and the message disagree or the key has no numeric id."""
        robot_id = key_id(key)
        if robot_id is None or robot_id != cmd.robot_id:
            self.rejected_commands += 1
            self.rejects("command key", f"{key} for robot {cmd.robot_id}")
            return None
        if t_ns - cmd.t_ns > self._max_age_ns:
            self.stale_commands += 1
            return None
        self._latest[robot_id] = (t_ns, cmd)
        return robot_id

    def _live(self, robot_id: int, t_ns: int, halt: bool) -> RobotCommand | None:
        """The command robot ``robot_id`` should follow at ``t_ns`` (None: send zero): not while
        halted, not after the command timeout, never one older than ``max_command_age_s``."""
        entry = self._latest.get(robot_id)
        if (halt or entry is None or t_ns - entry[0] > self._timeout_ns
                or t_ns - entry[1].t_ns > self._max_age_ns):
            return None
        return entry[1]

    def _wheels(self, robot_ids: list[int], cmds: list[RobotCommand | None]) -> np.ndarray:
        """(len(cmds), 4) wheel set points, rad/s, zero for None: each robot's body velocity
        saturated with ``control.kinematics.saturate`` (one factor, direction kept; a finite
        velocity of any size gives finite wheel speeds) through its own wheel layout."""
        rows = [self._row[i] for i in robot_ids]
        body = np.array([(c.vx_mps, c.vy_mps, c.omega_radps) if c is not None else (0.0, 0.0, 0.0)
                         for c in cmds], dtype=float).reshape(-1, 3)
        jac = self.wheels.jacobian[rows]
        body = saturate(body, jac, self.wheels.max_wheel_speed_radps[rows])
        wheels = np.einsum("nij,nj->ni", jac, body)
        if wheels.shape[1] == PACKET_WHEELS:
            return wheels
        out = np.zeros((len(cmds), PACKET_WHEELS))
        out[:, : wheels.shape[1]] = wheels[:, :PACKET_WHEELS]
        return out

    def _send(self, robot_ids: list[int], wheels: np.ndarray, cmds: list[RobotCommand | None],
              halt: bool, t_ns: int) -> None:
        """Pack and publish one packet per robot of ``robot_ids``, with its row of ``wheels``
        and its command (caller holds the lock); nothing after ``stop_all``."""
        if self._stopped:
            return
        t_ns = self._last_stamp_ns = max(t_ns, self._last_stamp_ns)
        writer, put, sent = self.writer, self.bus.put, self.latency.sent
        for robot_id, speeds, cmd in zip(robot_ids, wheels.tolist(), cmds, strict=True):
            kick = cmd.kick_speed_mps if cmd is not None else 0.0
            dribble = cmd.dribbler_pct if cmd is not None else 0.0
            seq = writer.next_seq(robot_id)
            packet = writer.pack(robot_id, speeds, t_ns, kick_speed_mps=kick,
                                 kick_armed=kick > 0, chip=bool(cmd is not None and cmd.chip),
                                 dribbler_pct=dribble, dribbler=dribble > 0, halt=halt)
            self._sent[robot_id].append((t_ns, seq))
            sent(robot_id, seq, t_ns)
            put(self._wheel_keys[robot_id], packet)
            self.packets_sent += 1

    def _on_command(self, key: str, payload: bytes) -> None:
        """Real-time mode: convert and send one arriving command at once (bus delivery thread)."""
        try:
            cmd = decode(RobotCommand, payload)
        except CodecError as exc:
            self.rejected_commands += 1
            self.rejects("command payload", f"{key}: {exc}")
            return
        with self._lock:
            t_ns = self._clock.now_ns()
            robot_id = self._accept(key, cmd, t_ns)
            if robot_id not in self._wheel_keys:
                return
            halt = self.halted()
            live = None if halt else cmd
            self._send([robot_id], self._wheels([robot_id], [live]), [live], halt, t_ns)
            self._last_event_ns[robot_id] = t_ns

    def tick(self, t_ns: int, telemetry: bool = True) -> None:
        """Send the period's packets (see the module docstring) and fold in the telemetry.

        ``telemetry`` False leaves the telemetry to ``fold_telemetry``: a lock-step stack runs
        it after the tick, so that decoding the robots' replies and publishing their status
        does not come between a frame and the last of its wheel packets."""
        with self._lock:
            if self._commands is not None:
                # commands on keys of robots not on the field never reach the inbox: count them
                self.rejected_commands += self._commands.rejected_keys - self._key_rejects
                self._key_rejects = self._commands.rejected_keys
                for key, cmd in self._commands.take().items():
                    self._accept(key, cmd, t_ns)
            halt = self.halted()
            events = self._last_event_ns
            due = [i for i in self.robot_ids
                   if i not in events or t_ns - events[i] >= self.period_ns]
            cmds = [self._live(i, t_ns, halt) for i in due]
            self._send(due, self._wheels(due, cmds), cmds, halt, t_ns)
        if telemetry:
            self.fold_telemetry(t_ns)

    def stop_all(self, t_ns: int) -> None:
        """Send every robot a zero command with the halt flag (``HALT_REPEATS`` times, as radio
        links lose packets), then nothing more: a radio shutting down cleanly lets the robots
        brake now instead of when their watchdog trips."""
        with self._lock:
            none = [None] * len(self.robot_ids)
            wheels = self._wheels(self.robot_ids, none)
            for _ in range(HALT_REPEATS):
                self._send(self.robot_ids, wheels, none, True, t_ns)
            self._stopped = True

    # --- telemetry --------------------------------------------------------------------

    def _on_telemetry(self, key: str, data: bytes) -> None:
        """Real-time mode: note an arriving telemetry packet with its arrival instant."""
        self._telemetry.append((self._clock.now_ns(), key, data))

    def fold_telemetry(self, t_ns: int) -> None:
        """Take the telemetry that arrived: acknowledgements for the loss and latency figures,
        each robot's newest reply as its ``RobotStatus``; the latency estimate when due."""
        window_start = t_ns - round(self.cfg.loss_window_s * NS_PER_S)
        latest = {}
        if self._telemetry_queue is not None:
            arrived = [(t_ns, key, data) for key, data in self._telemetry_queue.drain()]
        else:
            arrived = []
            while self._telemetry:
                arrived.append(self._telemetry.popleft())
        for t_arrival, key, data in arrived:
            try:
                tel = decode_telemetry(data, self._key)
            except PacketError as exc:
                self.telemetry_errors += 1
                self.rejects(f"telemetry {exc.reason}", key)
                continue
            if (tel.team != self.writer.team or tel.robot_id not in self._acked
                    or key_id(key) != tel.robot_id):
                self.telemetry_errors += 1
                self.rejects("telemetry key", f"{key} from robot {tel.robot_id}")
                continue
            acked = self._acked[tel.robot_id]
            if not acked or acked[-1][1] != tel.last_seq:
                acked.append((t_ns, tel.last_seq))
            with self._lock:
                self.latency.echoed(tel.robot_id, tel.last_seq, t_arrival)
            latest[tel.robot_id] = tel
        self._publish_latency(t_ns)
        with self._lock:
            for robot_id in self.robot_ids:
                for window in (self._sent[robot_id], self._acked[robot_id]):
                    while window and window[0][0] < window_start:
                        window.popleft()
            sent_counts = {i: len(self._sent[i]) for i in latest}
            if self._key is not None:     # the tag verified: this is the robot's nonce now
                self.rebinds += sum(self.writer.bind(i, tel.boot_nonce)
                                    for i, tel in latest.items())
        for robot_id, tel in latest.items():
            sent, acked = sent_counts[robot_id], len(self._acked[robot_id])
            loss = 1.0 - min(1.0, acked / sent) if sent else 0.0
            self.bus.publish(self._status_keys[robot_id], RobotStatus(
                t_ns=t_ns, team=self.writer.team, robot_id=robot_id,
                battery_v=tel.battery_mv / 1000, wheel_speeds_radps=tel.wheel_speeds_radps,
                ball_in_dribbler=tel.ball_in_dribbler, kicker_charged=tel.kicker_charged,
                watchdog_tripped=tel.watchdog_tripped, halted=tel.halted, packet_loss=loss,
                last_seq=tel.last_seq))

    def _publish_latency(self, t_ns: int) -> None:
        """The latency estimate on ``{team}/radio/latency``, at ``latency_rate_hz``."""
        if self._next_latency_ns is not None and t_ns < self._next_latency_ns:
            return
        with self._lock:
            est = self.latency.estimate(t_ns)
        if est is None:
            return
        self._next_latency_ns = t_ns + self._latency_period_ns
        self.last_latency = CommandLatency(t_ns=t_ns, one_way_s=est.one_way_s,
                                           round_trip_s=est.round_trip_s, spread_s=est.spread_s,
                                           samples=est.samples)
        self.bus.publish(self.keys.latency, self.last_latency)
