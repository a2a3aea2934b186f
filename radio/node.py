"""The radio process: planner commands in, wheel packets out, telemetry back as robot status.

Each tick (``RadioConfig.rate_hz``) every robot of the team gets one packet: its latest command
converted by the wheel Jacobian and saturated keeping the direction, re-sent as keep-alive while it
is fresh, a zero command once it is older than ``command_timeout_s`` (planner gone), and the halt
flag while the referee says HALT.
"""

from __future__ import annotations

import collections

import numpy as np

from control.kinematics import WheelLayout
from core.bus import Bus
from core.keys import FieldKeys, TeamKeys, id_of
from core.msgs import GameState, RefCommand, RobotCommand, RobotStatus
from core.packet import PacketError, decode_telemetry
from radio.config import RadioConfig
from radio.packet import PacketWriter, team_key

NS_PER_S = 1_000_000_000


class RadioNode:
    """Owns the radio's bus traffic; ``tick(t_ns)`` is called by a loop at ``rate_hz``."""

    def __init__(self, bus: Bus, team: str, robot_ids: list[int], layout: WheelLayout,
                 cfg: RadioConfig | None = None, field_keys: FieldKeys | None = None,
                 team_keys: TeamKeys | None = None) -> None:
        self.cfg = cfg or RadioConfig()
        self.bus = bus
        self.keys = team_keys or TeamKeys(team)
        self.layout = layout
        self.robot_ids = sorted(robot_ids)
        key = team_key(self.cfg.key_hex, self.cfg.key_env.replace("{TEAM}", team.upper()))
        self.writer = PacketWriter(team, key)
        self.period_ns = round(NS_PER_S / self.cfg.rate_hz)
        self._commands = bus.latest(self.keys.command("*"), RobotCommand)
        self._referee_key = (field_keys or FieldKeys()).referee
        self._referee = bus.latest(self._referee_key, GameState)
        self._telemetry = bus.queue(self.keys.telemetry("*"), None, maxlen=4096)
        self._wheel_keys = {i: self.keys.wheels(i) for i in self.robot_ids}
        self._status_keys = {i: self.keys.status(i) for i in self.robot_ids}
        self._latest: dict[int, RobotCommand] = {}
        self._sent: dict[int, collections.deque[tuple[int, int]]] = {
            i: collections.deque() for i in self.robot_ids}
        self._acked: dict[int, collections.deque[tuple[int, int]]] = {
            i: collections.deque() for i in self.robot_ids}
        self.telemetry_errors = 0

    def halted(self) -> bool:
        """True while the referee's last command is HALT."""
        state = self._referee.get(self._referee_key)
        return state is not None and state.command == RefCommand.HALT

    def tick(self, t_ns: int) -> None:
        """Send one packet to every robot and fold in the telemetry that arrived."""
        for key, cmd in self._commands.take().items():
            self._latest[id_of(key)] = cmd
        halt = self.halted()
        ids = self.robot_ids
        body = np.zeros((len(ids), 3))
        fresh_after = t_ns - round(self.cfg.command_timeout_s * NS_PER_S)
        cmds = [self._latest.get(i) for i in ids]
        for row, cmd in enumerate(cmds):
            if cmd is not None and cmd.t_ns >= fresh_after and not halt:
                body[row] = (cmd.vx_mps, cmd.vy_mps, cmd.omega_radps)
        wheels = self.layout.wheel_speeds(self.layout.saturate(body))
        wheels4 = np.zeros((len(ids), 4))
        wheels4[:, : min(4, wheels.shape[1])] = wheels[:, :4]
        for row, robot_id in enumerate(ids):
            cmd = cmds[row]
            live = cmd is not None and cmd.t_ns >= fresh_after and not halt
            kick = cmd.kick_speed_mps if live else 0.0
            dribble = cmd.dribbler_pct if live else 0.0
            seq = self.writer.next_seq(robot_id)
            packet = self.writer.pack(robot_id, wheels4[row].tolist(), t_ns,
                                      kick_speed_mps=kick, kick_armed=kick > 0,
                                      chip=bool(live and cmd.chip), dribbler_pct=dribble,
                                      dribbler=dribble > 0, halt=halt)
            self._sent[robot_id].append((t_ns, seq))
            self.bus.put(self._wheel_keys[robot_id], packet)
        self._fold_telemetry(t_ns)

    def _fold_telemetry(self, t_ns: int) -> None:
        window_start = t_ns - round(self.cfg.loss_window_s * NS_PER_S)
        latest = {}
        for key, data in self._telemetry.drain():
            try:
                tel = decode_telemetry(data)
            except PacketError:
                self.telemetry_errors += 1
                continue
            if tel.robot_id not in self._acked or id_of(key) != tel.robot_id:
                self.telemetry_errors += 1
                continue
            acked = self._acked[tel.robot_id]
            if not acked or acked[-1][1] != tel.last_seq:
                acked.append((t_ns, tel.last_seq))
            latest[tel.robot_id] = tel
        for robot_id, tel in latest.items():
            sent, acked = self._sent[robot_id], self._acked[robot_id]
            while sent and sent[0][0] < window_start:
                sent.popleft()
            while acked and acked[0][0] < window_start:
                acked.popleft()
            loss = 1.0 - min(1.0, len(acked) / len(sent)) if sent else 0.0
            self.bus.publish(self._status_keys[robot_id], RobotStatus(
                t_ns=t_ns, team=self.writer.team, robot_id=robot_id,
                battery_v=tel.battery_mv / 1000, wheel_speeds_radps=tel.wheel_speeds_radps,
                ball_in_dribbler=tel.ball_in_dribbler, kicker_charged=tel.kicker_charged,
                watchdog_tripped=tel.watchdog_tripped, halted=tel.halted, packet_loss=loss,
                last_seq=tel.last_seq))
