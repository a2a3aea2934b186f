"""The ssl-simulation-protocol server: other teams' software drives our simulator over UDP.

- Robot control (``RobotControl``) on ``blue_port`` (10301) and ``yellow_port`` (10302). Each
  command becomes what our own radio would send: the body velocity (local, or global turned into
  the robot frame at its current heading) goes through the wheel Jacobian and is scaled down
  together when a wheel would exceed the limit; a wheel-velocity move is taken per wheel (surface
  speed in m/s divided by the wheel radius). The result is packed as a wheel packet v1 (signed
  with the team key when the robots need one) and handed to the robot's firmware, which runs the
  same PID and drive as for our stack. The answer (``RobotControlResponse``) goes back to the
  sender: an error per unusable command and each commanded robot's ball contact.
- Simulator control (``SimulatorCommand``) on ``control_port`` (10300): teleport the ball and
  robots (an unset coordinate stays as it is), simulation speed. Answered with a
  ``SimulatorResponse`` holding the errors.
- SSL-Vision packets of the simulated cameras (the detections the sim publishes, with its
  realism preset) and the geometry go to ``vision_address`` (10020).

The firmware holds a command for ``robot.watchdog_s`` (100 ms), so a client must repeat its
commands faster than that, as with real robots. Error codes and what is not supported are listed
in docs/interop.md. Nothing a client sends can stop the server: every datagram is validated, and
what is refused is answered, counted and logged (rate-limited).
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable
from typing import Annotated

import numpy as np
from msgspec import Meta

from control.config import RobotConfig
from control.kinematics import WheelLayout, world_to_body
from core.bus import Bus
from core.clock import NS_PER_MS
from core.clocksync import EpochMap
from core.codec import CodecError
from core.config import Section
from core.keys import FieldKeys
from core.packet import NONCE_UNBOUND, U16_MOD, WheelPacket, decode_telemetry, encode_wheels
from core.proto import parse
from core.proto import ssl_sim_common_pb2 as common_pb
from core.proto import ssl_sim_control_pb2 as control_pb
from core.proto import ssl_sim_robot_control_pb2 as robot_pb
from core.rejects import Rejects
from core.ssl_vision_out import SslVisionSender
from core.udp import Address, drain, open_receiver, open_sender, parse_address, send

Port = Annotated[int, Meta(gt=0, lt=65_536)]
TEAM_OF = {common_pb.BLUE: "blue", common_pb.YELLOW: "yellow"}
PB_TEAM = {v: k for k, v in TEAM_OF.items()}
_QUADRANTS = ("front_left", "back_left", "back_right", "front_right")   # 0–90°, 90–180°, …


class SimProtocolConfig(Section, kw_only=True):
    """``[sim_protocol]``: the ssl-simulation-protocol server of ``smallsize sim serve``.

    ``host`` is where the three control ports listen (loopback by default; the league's tools
    on other machines need a LAN address). ``vision_address`` receives the SSL-Vision packets
    (league simulators: 224.5.23.2:10020). ``dribbler_full_rpm``: the dribbler speed that is
    100 % of ours.
    """

    enabled: bool = False
    host: str = "127.0.0.1"
    control_port: Port = 10300
    blue_port: Port = 10301
    yellow_port: Port = 10302
    vision_address: str = "127.0.0.1:10020"
    dribbler_full_rpm: Annotated[float, Meta(gt=0)] = 1000.0


def wheel_order(robot: RobotConfig) -> dict[str, int] | None:
    """Index of our wheel for each protocol wheel name, by the quadrant its angle lies in; None
    when the robot does not have exactly one wheel in each quadrant."""
    found: dict[str, int] = {}
    for i, deg in enumerate(robot.wheel_angles_deg):
        a = deg % 360.0
        if a % 90.0 == 0.0:
            return None
        found.setdefault(_QUADRANTS[int(a // 90.0)], i)
    return found if len(found) == 4 and len(robot.wheel_angles_deg) == 4 else None


def _error(response, code: str, message: str) -> None:
    err = response.errors.add()
    err.code = code
    err.message = message


class SimProtocolServer:
    """Serves the protocol for one ``SimNode`` (its world, speed and pause); call ``poll``.

    ``keys``: the auth key each team's robots need (None: none). ``sockets``: control, blue and
    yellow receive sockets (default: opened from ``cfg``); ``vision_socket`` sends to
    ``cfg.vision_address``.
    """

    def __init__(self, node, bus: Bus, cfg: SimProtocolConfig, robot: RobotConfig,
                 keys: dict[str, bytes | None] | None = None,
                 field_keys: FieldKeys | None = None,
                 now_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self.node = node
        self.world = node.world
        self.cfg = cfg
        self.layout = WheelLayout.from_config(robot)
        self._wheel_index = wheel_order(robot)
        self._radius_m = robot.wheel_radius_m
        self._limit = robot.max_wheel_speed_radps
        self._n_wheels = len(robot.wheel_angles_deg)
        self._keys = dict(keys or {})
        self._nonce: dict[tuple[str, int], int] = {}   # keyed robots' boot nonces, as learnt
        self._seq: dict[tuple[str, int], int] = {}
        self.rejects = Rejects("sim protocol")
        self.commands = 0
        self._last: dict[tuple[str, int], np.ndarray] = {}
        self.now_ns = now_ns
        self.sockets: list[socket.socket] = []
        try:
            host = parse_address(cfg.host, "sim_protocol.host", default_port=cfg.control_port)
            self.control = self._listen(Address(host.host, cfg.control_port), "control_port")
            self.team_sockets = {
                "blue": self._listen(Address(host.host, cfg.blue_port), "blue_port"),
                "yellow": self._listen(Address(host.host, cfg.yellow_port), "yellow_port")}
            vision_to = parse_address(cfg.vision_address, "sim_protocol.vision_address")
            vision_sock = open_sender("sim_protocol.vision_address")
            self.sockets.append(vision_sock)
        except Exception:
            self.close()
            raise
        self.vision = SslVisionSender(bus, vision_sock, vision_to, EpochMap.now(node.t_ns),
                                      field_keys, node.geometry)

    def _listen(self, addr: Address, name: str) -> socket.socket:
        sock = open_receiver(addr, f"sim_protocol.{name}")
        self.sockets.append(sock)
        return sock

    def close(self) -> None:
        for sock in self.sockets:
            sock.close()
        self.sockets.clear()

    def __enter__(self) -> SimProtocolServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- serving --------------------------------------------------------------------------

    def poll(self, t_ns: int) -> None:
        """Answer every datagram waiting, then send the SSL-Vision packets due (sim ``t_ns``)."""
        for data, sender, _ in drain(self.control, self.now_ns):
            send(self.control, self.simulator_command(data), sender)
        for team, sock in self.team_sockets.items():
            for data, sender, _ in drain(sock, self.now_ns):
                send(sock, self.robot_control(team, data, t_ns), sender)
        self.vision.tick(t_ns)

    def robot_control(self, team: str, data: bytes, t_ns: int) -> bytes:
        """Apply one RobotControl datagram for ``team``; the serialized RobotControlResponse."""
        response = robot_pb.RobotControlResponse()
        try:
            msg = parse(robot_pb.RobotControl, data)
        except CodecError as exc:
            self.rejects("malformed", f"{team} robot control: {exc}")
            _error(response, "MALFORMED", str(exc))
            return response.SerializeToString()
        on_field = set(self.world.robot_keys())
        for cmd in msg.robot_commands:
            if (team, cmd.id) not in on_field:
                self.rejects("unknown_robot", f"{team} robot control: no robot {cmd.id}")
                _error(response, "UNKNOWN_ROBOT", f"no {team} robot {cmd.id} on the field")
                continue
            problem = self._apply(team, cmd, t_ns)
            if problem:
                self.rejects("invalid", f"{team} robot {cmd.id}: {problem}")
                _error(response, problem.split(":", 1)[0], problem)
                continue
            self.commands += 1
            fb = response.feedback.add()
            fb.id.id, fb.id.team = cmd.id, PB_TEAM[team]
            fb.dribbler_ball_contact = self.world.ball_in_dribbler(team, cmd.id)
        return response.SerializeToString()

    def _wheels(self, team: str, cmd) -> np.ndarray | str:
        """Wheel set points (rad/s, our wheel order) of one command, or an error text."""
        move = cmd.move_command
        kind = move.WhichOneof("command") if cmd.HasField("move_command") else None
        if kind is None:
            return self._last.get((team, cmd.id), np.zeros(self._n_wheels))
        if kind == "wheel_velocity":
            if self._wheel_index is None:
                return ("UNSUPPORTED_WHEEL_LAYOUT: wheel_velocity needs four wheels, one in each "
                        "quadrant of the robot")
            w = move.wheel_velocity
            wheels = np.zeros(self._n_wheels)
            for name, i in self._wheel_index.items():
                wheels[i] = getattr(w, name) / self._radius_m
        else:
            v = move.local_velocity if kind == "local_velocity" else move.global_velocity
            body = np.array((v.forward, v.left, v.angular) if kind == "local_velocity"
                            else (v.x, v.y, v.angular), dtype=float)
            if kind == "global_velocity":
                theta = self.world.robot_poses()[self.world.index(team, cmd.id), 2]
                body = world_to_body(body, theta)
            wheels = self.layout.wheel_speeds(body)
        if not np.isfinite(wheels).all():
            return f"INVALID_COMMAND: {kind} has a non-finite value"
        peak = float(np.abs(wheels).max())
        if peak > self._limit:
            wheels = wheels * (self._limit / peak)
        return wheels

    def _apply(self, team: str, cmd, t_ns: int) -> str:
        """Hand one robot command to the firmware; '' or 'CODE: why'."""
        wheels = self._wheels(team, cmd)
        if isinstance(wheels, str):
            return wheels
        kick = cmd.kick_speed if cmd.HasField("kick_speed") else 0.0
        rpm = cmd.dribbler_speed if cmd.HasField("dribbler_speed") else 0.0
        if not (math.isfinite(kick) and math.isfinite(rpm) and math.isfinite(cmd.kick_angle)):
            return "INVALID_COMMAND: kick_speed, kick_angle or dribbler_speed is not finite"
        kick = max(0.0, kick)
        dribbler_pct = min(100.0, max(0.0, rpm) / self.cfg.dribbler_full_rpm * 100.0)
        self._last[(team, cmd.id)] = wheels
        robot = (team, cmd.id)
        key = self._keys.get(team)
        for attempt in range(2):
            seq = self._seq.get(robot, 0)
            self._seq[robot] = (seq + 1) % U16_MOD
            data = encode_wheels(WheelPacket(
                team=team, robot_id=cmd.id, seq=seq, host_time_ms=t_ns // NS_PER_MS,
                wheel_speeds_radps=tuple(wheels.tolist() + [0.0] * (4 - len(wheels))),
                kick_speed_mps=kick, kick_armed=kick > 0, chip=cmd.kick_angle > 0,
                dribbler_pct=dribbler_pct, dribbler=dribbler_pct > 0), key,
                self._nonce.get(robot, NONCE_UNBOUND))
            accepted, reason = self.world.deliver_packet(team, cmd.id, data)
            if accepted or key is None or reason not in ("unbound", "tag") or attempt:
                break
            # a keyed robot binds its packets to its boot nonce: learn it the way the radio
            # does, from the robot's tagged telemetry, and send again
            self._nonce[robot] = decode_telemetry(self.world.telemetry(team, cmd.id),
                                                  key).boot_nonce
        return "" if accepted else f"FIRMWARE_REJECTED: the robot's firmware refused it ({reason})"

    def simulator_command(self, data: bytes) -> bytes:
        """Apply one SimulatorCommand datagram; the serialized SimulatorResponse."""
        response = control_pb.SimulatorResponse()
        try:
            msg = parse(control_pb.SimulatorCommand, data)
        except CodecError as exc:
            self.rejects("malformed", f"simulator control: {exc}")
            _error(response, "MALFORMED", str(exc))
            return response.SerializeToString()
        if msg.HasField("config"):
            self.rejects("unsupported", "simulator control: config is not supported")
            _error(response, "UNSUPPORTED_CONFIG", "this simulator takes its configuration from "
                   "its own config files, not from SimulatorConfig")
        if msg.HasField("control"):
            ctl = msg.control
            if ctl.HasField("teleport_ball"):
                self._teleport_ball(ctl.teleport_ball, response)
            for tr in ctl.teleport_robot:
                self._teleport_robot(tr, response)
            if ctl.HasField("simulation_speed"):
                speed = ctl.simulation_speed
                if not (math.isfinite(speed) and speed >= 0):
                    _error(response, "INVALID_COMMAND", f"simulation_speed {speed} must be >= 0")
                elif speed == 0:
                    self.node.paused = True
                else:
                    self.node.paused = False
                    self.node.speed = float(speed)
        for err in response.errors:
            self.rejects("control", f"simulator control: {err.message}")
        return response.SerializeToString()

    def _teleport_ball(self, tb, response) -> None:
        truth = self.world.truth().ball
        x = tb.x if tb.HasField("x") else truth.x_m
        y = tb.y if tb.HasField("y") else truth.y_m
        vx = tb.vx if tb.HasField("vx") else 0.0
        vy = tb.vy if tb.HasField("vy") else 0.0
        if (tb.HasField("z") and tb.z != 0) or (tb.HasField("vz") and tb.vz != 0):
            _error(response, "UNSUPPORTED_BALL_HEIGHT", "the ball is teleported onto the ground "
                   "(z and vz are not supported)")
        if tb.roll:
            _error(response, "UNSUPPORTED_ROLL", "the ball starts sliding (roll is not supported)")
        try:
            self.world.teleport_ball(float(x), float(y), float(vx), float(vy))
        except ValueError as exc:
            _error(response, "INVALID_COMMAND", f"teleport_ball: {exc}")

    def _teleport_robot(self, tr, response) -> None:
        team = TEAM_OF.get(tr.id.team)
        if team is None or (team, tr.id.id) not in set(self.world.robot_keys()):
            _error(response, "UNKNOWN_ROBOT", f"teleport_robot: no robot {tr.id.id} of team "
                   f"{common_pb.Team.Name(tr.id.team) if tr.id.team in TEAM_OF else tr.id.team}"
                   " on the field")
            return
        if tr.HasField("present") and not tr.present:
            _error(response, "UNSUPPORTED_PRESENT", f"teleport_robot {team} {tr.id.id}: robots "
                   "cannot be taken off the field (present = false)")
            return
        if any(tr.HasField(f) and getattr(tr, f) != 0 for f in ("v_x", "v_y", "v_angular")):
            _error(response, "UNSUPPORTED_ROBOT_VELOCITY", f"teleport_robot {team} {tr.id.id}: "
                   "the robot is put down at rest (v_x, v_y, v_angular are not supported)")
        x0, y0, th0 = self.world.robot_poses()[self.world.index(team, tr.id.id)]
        x = tr.x if tr.HasField("x") else x0
        y = tr.y if tr.HasField("y") else y0
        theta = tr.orientation if tr.HasField("orientation") else th0
        try:
            self.world.teleport_robot(team, tr.id.id, float(x), float(y), float(theta))
        except ValueError as exc:
            _error(response, "INVALID_COMMAND", f"teleport_robot: {exc}")
        self._last.pop((team, tr.id.id), None)
