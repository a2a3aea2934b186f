"""The simulator on the bus: wheel packets in, detections, truth and telemetry out.

``SimNode.tick(t_ns)`` is one physics step. Around the pure ``SimWorld`` it models what lies
between the stack and real robots: radio latency and command loss on the way in, camera frame
rate, detection noise, misses and delay on the way out (``sim.realism``). The ``{field}/sim/control``
queryable (pause, step, speed, teleport, state) is answered from the owning loop.
"""

from __future__ import annotations

import collections

import numpy as np

from core import codec
from core.bus import Bus
from core.config import Section
from core.keys import FieldKeys, TeamKeys, id_of
from core.msgs import DetectionFrame, SimControl, SimControlReply
from sim.realism import RealismConfig, drop_command, noisy_detections
from sim.world import SimWorld

NS_PER_S = 1_000_000_000


class SimIoConfig(Section, kw_only=True):
    """Rates of what the simulator publishes."""

    camera_rate_hz: float = 60.0
    truth_rate_hz: float = 100.0
    telemetry_rate_hz: float = 100.0
    camera_id: int = 0


class SimNode:
    """Drives one ``SimWorld`` from the bus; ``tick`` advances it by one physics step."""

    def __init__(self, bus: Bus, world: SimWorld, realism: RealismConfig,
                 io: SimIoConfig | None = None, field_keys: FieldKeys | None = None,
                 team_keys: dict[str, TeamKeys] | None = None, seed: int = 0) -> None:
        self.bus = bus
        self.world = world
        self.realism = realism
        self.io = io or SimIoConfig()
        self.field_keys = field_keys or FieldKeys()
        self.team_keys = team_keys or {t: TeamKeys(t) for t in ("blue", "yellow")}
        self.rng = np.random.default_rng(seed)
        self._wheels = {team: bus.queue(keys.wheels("*"), None, maxlen=4096)
                        for team, keys in self.team_keys.items()}
        self._control = bus.queryable(self.field_keys.sim_control)
        self._radio_line: collections.deque[tuple[int, str, int, bytes]] = collections.deque()
        self._camera_line: collections.deque[tuple[int, DetectionFrame]] = collections.deque()
        self._next_camera_ns = 0
        self._next_truth_ns = 0
        self._next_telemetry_ns = 0
        self.frame_number = 0
        self.commands_dropped = 0
        self.paused = False
        self.speed = 1.0
        self.pending_steps = 0
        self._detection_key = self.field_keys.detection(self.io.camera_id)
        self._telemetry_keys = {(team, rid): keys.telemetry(rid)
                                for team, keys in self.team_keys.items() for rid in range(16)}

    @property
    def t_ns(self) -> int:
        return self.world.t_ns

    def tick(self, t_ns: int) -> None:
        """One physics step ending at ``t_ns``: deliver due packets, step, publish what is due."""
        self._take_packets()
        self.world.step()
        if self.world.t_ns != t_ns:
            raise RuntimeError(f"sim clock {self.world.t_ns} ns out of step with loop {t_ns} ns")
        self._publish_due()

    def _take_packets(self) -> None:
        now = self.world.t_ns
        latency_ns = round(self.realism.command_latency_s * NS_PER_S)
        for team, inbox in self._wheels.items():
            for key, data in inbox.drain():
                if drop_command(self.realism, self.rng):
                    self.commands_dropped += 1
                    continue
                self._radio_line.append((now + latency_ns, team, id_of(key), data))
        while self._radio_line and self._radio_line[0][0] <= now:
            _, team, robot_id, data = self._radio_line.popleft()
            self.world.deliver_packet(team, robot_id, data)

    def _publish_due(self) -> None:
        now = self.world.t_ns
        if now >= self._next_camera_ns:
            self._next_camera_ns += round(NS_PER_S / self.io.camera_rate_hz)
            frame = noisy_detections(self.world.truth(), self.io.camera_id, self.frame_number,
                                     now, self.realism, self.rng)
            self.frame_number += 1
            if frame is not None:
                self._camera_line.append((frame.t_sent_ns, frame))
        while self._camera_line and self._camera_line[0][0] <= now:
            self.bus.publish(self._detection_key, self._camera_line.popleft()[1])
        if now >= self._next_truth_ns:
            self._next_truth_ns += round(NS_PER_S / self.io.truth_rate_hz)
            self.bus.publish(self.field_keys.sim_truth, self.world.truth())
        if now >= self._next_telemetry_ns:
            self._next_telemetry_ns += round(NS_PER_S / self.io.telemetry_rate_hz)
            for team, robot_id in self.world.robot_keys():
                self.bus.put(self._telemetry_keys[(team, robot_id)],
                             self.world.telemetry(team, robot_id))

    def serve_control(self) -> None:
        """Answer pending ``sim/control`` queries (call from the owning loop)."""
        for request in self._control.drain():
            try:
                cmd = codec.decode(SimControl, request.payload)
                error = self._apply(cmd)
            except (codec.CodecError, KeyError, ValueError) as exc:
                error = str(exc)
            request.reply(codec.encode(SimControlReply(
                ok=not error, t_ns=self.world.t_ns, paused=self.paused, speed=self.speed,
                error=error)))

    def _apply(self, cmd: SimControl) -> str:
        match cmd.op:
            case "pause":
                self.paused = True
            case "resume":
                self.paused = False
            case "step":
                self.pending_steps += cmd.steps
            case "speed":
                self.speed = cmd.speed
            case "teleport_robot":
                self.world.teleport_robot(cmd.team, cmd.robot_id, cmd.x_m, cmd.y_m, cmd.theta_rad)
            case "teleport_ball":
                self.world.teleport_ball(cmd.x_m, cmd.y_m, cmd.vx_mps, cmd.vy_mps)
            case "state":
                pass
        return ""
