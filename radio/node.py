"""The radio process: planner commands in, wheel packets out, telemetry back as robot status.

Every robot of the team gets its latest command converted by the wheel Jacobian and saturated
keeping the direction; a zero command once no command arrived for ``command_timeout_s`` (planner
gone); the halt flag while the referee says HALT.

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

import numpy as np

from control.kinematics import WheelLayout
from core.bus import Bus
from core.clock import NS_PER_S, Clock
from core.codec import CodecError, decode
from core.config import ConfigError
from core.keys import FieldKeys, TeamKeys, key_id
from core.msgs import GameState, RefCommand, RobotCommand, RobotStatus
from core.packet import MAX_ROBOT_ID, PacketError, decode_telemetry
from core.rejects import Rejects
from radio.config import RadioConfig
from radio.packet import PacketWriter, TeamKey, team_key

PACKET_WHEELS = 4
HALT_REPEATS = 3     # copies of the final halt packet: at 3 % loss, 1 in 37 000 robots misses all


def load_key(cfg: RadioConfig, team: str) -> TeamKey | None:
    """The team key of ``team`` from ``cfg.key_hex`` or the environment variable ``cfg.key_env``
    names (``{TEAM}`` replaced by BLUE or YELLOW); None when neither is set."""
    return team_key(cfg.key_hex, cfg.key_env.replace("{TEAM}", team.upper()))


class RadioNode:
    """Owns the radio's bus traffic; see the module docstring for the two ways to drive it."""

    def __init__(self, bus: Bus, team: str, robot_ids: list[int], layout: WheelLayout,
                 cfg: RadioConfig | None = None, field_keys: FieldKeys | None = None,
                 team_keys: TeamKeys | None = None, clock: Clock | None = None) -> None:
        self.cfg = cfg or RadioConfig()
        self.bus = bus
        self.keys = team_keys or TeamKeys(team)
        self.layout = layout
        self._jac_t = layout.jacobian.T
        self._limit = layout.max_wheel_speed_radps
        self.robot_ids = sorted(robot_ids)
        if any(not 0 <= i <= MAX_ROBOT_ID for i in self.robot_ids):
            raise ConfigError(f"team.robot_ids: ids must be 0..{MAX_ROBOT_ID}, got "
                              f"{self.robot_ids}")
        self._key = load_key(self.cfg, team)
        self.writer = PacketWriter(team, self._key)
        self.period_ns = round(NS_PER_S / self.cfg.rate_hz)
        self._timeout_ns = round(self.cfg.command_timeout_s * NS_PER_S)
        self._clock = clock
        self._lock = threading.Lock()
        self._referee_key = (field_keys or FieldKeys()).referee
        self._referee = bus.latest(self._referee_key, GameState)
        self._telemetry = bus.queue(self.keys.telemetry("*"), None, maxlen=4096)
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
        self._key_rejects = 0
        self.telemetry_errors = 0
        self.rejects = Rejects("smallsize.radio")   # by reason; logged at a bounded rate
        self.rebinds = 0         # keyed: boot nonces learnt from verified telemetry (boots seen)
        if clock is None:
            self._commands = bus.latest(self.keys.command("*"), RobotCommand,
                                        keys=[self.keys.command(i) for i in self.robot_ids])
        else:
            self._commands = None
            bus.subscribe(self.keys.command("*"), self._on_command)

    def halted(self) -> bool:
        """True while the referee's last command is HALT."""
        state = self._referee.get(self._referee_key)
        return state is not None and state.command == RefCommand.HALT

    # --- sending ----------------------------------------------------------------------

    def _accept(self, key: str, cmd: RobotCommand, t_ns: int) -> int | None:
        """Record a command that arrived at ``t_ns``; its robot id, or None (counted) if the key
        and the message disagree or the key has no numeric id."""
        robot_id = key_id(key)
        if robot_id is None or robot_id != cmd.robot_id:
            self.rejected_commands += 1
            self.rejects("command key", f"{key} for robot {cmd.robot_id}")
            return None
        self._latest[robot_id] = (t_ns, cmd)
        return robot_id

    def _live(self, robot_id: int, t_ns: int, halt: bool) -> RobotCommand | None:
        """The command robot ``robot_id`` should follow at ``t_ns`` (None: send zero)."""
        entry = self._latest.get(robot_id)
        if halt or entry is None or t_ns - entry[0] > self._timeout_ns:
            return None
        return entry[1]

    def _wheels(self, cmds: list[RobotCommand | None]) -> np.ndarray:
        """(len(cmds), 4) wheel set points, rad/s, zero for None: inverse kinematics, each robot
        scaled by one factor so no wheel exceeds the limit (direction kept).

        The wheel speeds are linear in the body velocity, so scaling them equals
        ``layout.wheel_speeds(layout.saturate(body))``; done in wheel space it takes one matrix
        product instead of two, which is most of the per-command cost of real-time forwarding.
        """
        body = np.array([(c.vx_mps, c.vy_mps, c.omega_radps) if c is not None else (0.0, 0.0, 0.0)
                         for c in cmds], dtype=float).reshape(-1, 3)
        wheels = body @ self._jac_t
        peak = np.abs(wheels).max(axis=1)
        if peak.max(initial=0.0) > self._limit:
            over = peak > self._limit
            wheels[over] *= (self._limit / peak[over])[:, None]
        if wheels.shape[1] == PACKET_WHEELS:
            return wheels
        out = np.zeros((len(cmds), PACKET_WHEELS))
        out[:, : wheels.shape[1]] = wheels[:, :PACKET_WHEELS]
        return out

    def _send(self, robot_id: int, wheels: np.ndarray, cmd: RobotCommand | None, halt: bool,
              t_ns: int) -> None:
        """Pack and publish one packet (caller holds the lock); nothing after ``stop_all``."""
        if self._stopped:
            return
        t_ns = self._last_stamp_ns = max(t_ns, self._last_stamp_ns)
        kick = cmd.kick_speed_mps if cmd is not None else 0.0
        dribble = cmd.dribbler_pct if cmd is not None else 0.0
        seq = self.writer.next_seq(robot_id)
        packet = self.writer.pack(robot_id, wheels.tolist(), t_ns, kick_speed_mps=kick,
                                  kick_armed=kick > 0, chip=bool(cmd is not None and cmd.chip),
                                  dribbler_pct=dribble, dribbler=dribble > 0, halt=halt)
        self._sent[robot_id].append((t_ns, seq))
        self.bus.put(self._wheel_keys[robot_id], packet)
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
            self._send(robot_id, self._wheels([live])[0], live, halt, t_ns)
            self._last_event_ns[robot_id] = t_ns

    def tick(self, t_ns: int) -> None:
        """Send the period's packets (see the module docstring) and fold in the telemetry."""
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
            wheels = self._wheels(cmds)
            for row, robot_id in enumerate(due):
                self._send(robot_id, wheels[row], cmds[row], halt, t_ns)
        self._fold_telemetry(t_ns)

    def stop_all(self, t_ns: int) -> None:
        """Send every robot a zero command with the halt flag (``HALT_REPEATS`` times, as radio
        links lose packets), then nothing more: a radio shutting down cleanly lets the robots
        brake now instead of when their watchdog trips."""
        with self._lock:
            wheels = self._wheels([None] * len(self.robot_ids))
            for _ in range(HALT_REPEATS):
                for row, robot_id in enumerate(self.robot_ids):
                    self._send(robot_id, wheels[row], None, True, t_ns)
            self._stopped = True

    # --- telemetry --------------------------------------------------------------------

    def _fold_telemetry(self, t_ns: int) -> None:
        window_start = t_ns - round(self.cfg.loss_window_s * NS_PER_S)
        latest = {}
        for key, data in self._telemetry.drain():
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
            latest[tel.robot_id] = tel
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
