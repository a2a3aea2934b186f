"""The ssl-simulation-protocol server: commands through our firmware, teleports, errors, fuzzing,
and an end-to-end client written only from the protocol's field numbers (tests/protowire.py)."""

from __future__ import annotations

import math
import select
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import protowire as pw
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support import free_port, free_udp_port

from control.config import RobotConfig
from control.kinematics import WheelLayout
from core.bus import Bus
from core.geometry import field
from core.proto import ssl_sim_common_pb2 as common_pb
from core.proto import ssl_sim_control_pb2 as control_pb
from core.proto import ssl_sim_robot_control_pb2 as robot_pb
from sim.config import SimConfig
from sim.node import SimNode
from sim.realism import load_preset
from sim.sim_protocol import SimProtocolConfig, SimProtocolServer, wheel_order
from sim.world import SimWorld

ROBOT = RobotConfig()
SMALLSIZE = Path(sys.executable).with_name("smallsize")


# --- in-process: the server's handlers on a real world -------------------------------------


@pytest.fixture
def server():
    spawns = [("blue", 0, -1.0, 0.0, 0.0), ("blue", 1, 1.0, 1.0, 0.5),
              ("yellow", 3, 2.0, -1.0, 3.0)]
    world = SimWorld(SimConfig(), field("B"), ROBOT, spawns, seed=1)
    cfg = SimProtocolConfig(enabled=True, control_port=free_udp_port(),
                            blue_port=free_udp_port(), yellow_port=free_udp_port(),
                            vision_address=f"127.0.0.1:{free_udp_port()}")
    with Bus() as bus:
        node = SimNode(bus, world, load_preset("none"))
        with SimProtocolServer(node, bus, cfg, ROBOT) as srv:
            yield srv


def control(*commands: robot_pb.RobotCommand) -> bytes:
    return robot_pb.RobotControl(robot_commands=commands).SerializeToString()


def local(robot_id: int, forward: float, left: float, angular: float,
          **kw) -> robot_pb.RobotCommand:
    cmd = robot_pb.RobotCommand(id=robot_id, **kw)
    cmd.move_command.local_velocity.forward = forward
    cmd.move_command.local_velocity.left = left
    cmd.move_command.local_velocity.angular = angular
    return cmd


def reply(data: bytes) -> robot_pb.RobotControlResponse:
    return robot_pb.RobotControlResponse.FromString(data)


def drive(srv: SimProtocolServer, team: str, cmd: robot_pb.RobotCommand, seconds: float) -> None:
    """Send ``cmd`` every 10 ms of sim time while stepping the world."""
    world = srv.world
    for _ in range(round(seconds * 100)):
        assert not reply(srv.robot_control(team, control(cmd), world.t_ns)).errors
        world.step(10)


def test_local_velocity_sets_the_firmware_wheels_and_moves_the_robot(server):
    fw = server.world.firmware()
    k = server.world.index("blue", 0)
    layout = WheelLayout.from_config(ROBOT)
    cmd = local(0, 1.0, -0.4, 2.0, kick_speed=3.0, dribbler_speed=500.0)
    response = reply(server.robot_control("blue", control(cmd), server.world.t_ns))
    assert not response.errors
    assert [(f.id.id, f.id.team) for f in response.feedback] == [(0, common_pb.BLUE)]
    want = layout.wheel_speeds(np.array([1.0, -0.4, 2.0], dtype=np.float32).astype(float))
    np.testing.assert_allclose(fw.setpoint_radps[k], want, atol=0.005)   # 0.01 rad/s steps
    assert fw.kick_armed[k] and not fw.chip[k] and fw.kick_speed_mps[k] == pytest.approx(3.0)
    assert fw.dribbler_pct[k] == pytest.approx(50.0)
    drive(server, "blue", local(0, 1.0, -0.4, 0.0), 0.6)
    vx, vy, _ = server.world.body_velocity("blue", 0)
    assert math.hypot(vx - 1.0, vy + 0.4) < 0.05 * math.hypot(1.0, 0.4)


def test_keyed_robots_are_driven_once_the_server_has_their_boot_nonce():
    key = bytes(range(16))
    world = SimWorld(SimConfig(), field("B"), ROBOT, [("blue", 0, -1.0, 0.0, 0.0)], seed=1,
                     team_keys={"blue": key})
    cfg = SimProtocolConfig(enabled=True, control_port=free_udp_port(),
                            blue_port=free_udp_port(), yellow_port=free_udp_port(),
                            vision_address=f"127.0.0.1:{free_udp_port()}")
    with Bus() as bus, SimProtocolServer(SimNode(bus, world, load_preset("none")), bus, cfg,
                                         ROBOT, {"blue": key}) as srv:
        drive(srv, "blue", local(0, 0.5, 0.0, 0.0), 0.3)
        fw = world.firmware()
        assert fw.counts(0)["accepted"] == 30 and fw.counts(0)["unbound"] == 1
        fw.reboot(0)                               # a new boot nonce: learnt again at once
        drive(srv, "blue", local(0, 0.5, 0.0, 0.0), 0.1)
        assert fw.counts(0)["accepted"] == 40 and fw.counts(0)["tag"] == 1


def test_global_velocity_is_turned_into_the_robot_frame(server):
    fw = server.world.firmware()
    k = server.world.index("blue", 1)        # facing 0.5 rad
    cmd = robot_pb.RobotCommand(id=1)
    cmd.move_command.global_velocity.x = 1.0
    cmd.move_command.global_velocity.y = 0.0
    cmd.move_command.global_velocity.angular = 0.0
    server.robot_control("blue", control(cmd), server.world.t_ns)
    body = (math.cos(0.5), -math.sin(0.5), 0.0)
    np.testing.assert_allclose(fw.setpoint_radps[k],
                               WheelLayout.from_config(ROBOT).wheel_speeds(body), atol=0.005)


def test_wheel_velocity_maps_each_named_wheel_by_its_quadrant(server):
    order = wheel_order(ROBOT)            # angles 60, 135, 225, 300
    assert order == {"front_left": 0, "back_left": 1, "back_right": 2, "front_right": 3}
    cmd = robot_pb.RobotCommand(id=0)
    w = cmd.move_command.wheel_velocity
    w.front_right, w.back_right, w.back_left, w.front_left = 0.5, -0.25, 1.0, -1.0
    server.robot_control("blue", control(cmd), server.world.t_ns)
    r = ROBOT.wheel_radius_m
    np.testing.assert_allclose(server.world.firmware().setpoint_radps[0],
                               [-1.0 / r, 1.0 / r, -0.25 / r, 0.5 / r], atol=0.005)
    assert wheel_order(RobotConfig(wheel_angles_deg=(90.0, 210.0, 330.0))) is None


def test_unknown_robots_and_garbage_are_answered_with_errors(server):
    response = reply(server.robot_control("yellow", control(local(0, 1, 0, 0), local(3, 0, 0, 1)),
                                          server.world.t_ns))
    assert [e.code for e in response.errors] == ["UNKNOWN_ROBOT"]
    assert "yellow robot 0" in response.errors[0].message
    assert [f.id.id for f in response.feedback] == [3]
    bad = reply(server.robot_control("blue", b"\xff\xff\xff", server.world.t_ns))
    assert [e.code for e in bad.errors] == ["MALFORMED"]
    nan = reply(server.robot_control("blue", control(local(0, math.nan, 0, 0)), 0))
    assert [e.code for e in nan.errors] == ["INVALID_COMMAND"]
    assert server.rejects.counts == {"unknown_robot": 1, "malformed": 1, "invalid": 1}


def test_teleport_partial_fields_keep_the_rest(server):
    cmd = control_pb.SimulatorCommand()
    tr = cmd.control.teleport_robot.add(orientation=-1.25)
    tr.id.id, tr.id.team = 1, common_pb.BLUE
    cmd.control.teleport_ball.x = 0.5
    response = control_pb.SimulatorResponse.FromString(
        server.simulator_command(cmd.SerializeToString()))
    assert not response.errors
    x, y, theta = server.world.robot_poses()[server.world.index("blue", 1)]
    assert (x, y) == pytest.approx((1.0, 1.0), abs=1e-9)
    assert theta == pytest.approx(np.float32(-1.25), abs=1e-9)
    ball = server.world.truth().ball
    assert (ball.x_m, ball.y_m) == pytest.approx((0.5, 0.0), abs=1e-9)


def test_simulator_control_speed_pause_and_unsupported_requests(server):
    def ask(cmd: control_pb.SimulatorCommand) -> list[str]:
        out = control_pb.SimulatorResponse.FromString(
            server.simulator_command(cmd.SerializeToString()))
        return [e.code for e in out.errors]

    assert ask(control_pb.SimulatorCommand(control=control_pb.SimulatorControl(
        simulation_speed=2.0))) == []
    assert server.node.speed == 2.0 and not server.node.paused
    assert ask(control_pb.SimulatorCommand(control=control_pb.SimulatorControl(
        simulation_speed=0.0))) == []
    assert server.node.paused
    cmd = control_pb.SimulatorCommand(config=control_pb.SimulatorConfig())
    tr = cmd.control.teleport_robot.add(present=False)
    tr.id.id, tr.id.team = 0, common_pb.BLUE
    ghost = cmd.control.teleport_robot.add(x=1.0)
    ghost.id.id, ghost.id.team = 9, common_pb.YELLOW
    cmd.control.teleport_ball.z = 0.3
    assert ask(cmd) == ["UNSUPPORTED_CONFIG", "UNSUPPORTED_BALL_HEIGHT", "UNSUPPORTED_PRESENT",
                        "UNKNOWN_ROBOT"]


def test_datagrams_on_the_sockets_are_answered_to_their_sender(server):
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.settimeout(2.0)
    with client:
        client.sendto(control(local(1, 0.5, 0, 0)), ("127.0.0.1", server.cfg.blue_port))
        client.sendto(b"\x08", ("127.0.0.1", server.cfg.control_port))   # truncated varint
        deadline = time.monotonic() + 2
        answers = []
        while len(answers) < 2 and time.monotonic() < deadline:
            server.poll(server.world.t_ns)
            try:
                answers.append(client.recvfrom(65_535))
            except TimeoutError:
                break
            except BlockingIOError:
                time.sleep(0.01)
    by_port = {sender[1]: data for data, sender in answers}
    assert [f.id.id for f in reply(by_port[server.cfg.blue_port]).feedback] == [1]
    errors = control_pb.SimulatorResponse.FromString(by_port[server.cfg.control_port]).errors
    assert [e.code for e in errors] == ["MALFORMED"]


finite = st.floats(allow_nan=False, allow_infinity=False, width=32)
anyfloat = st.floats(width=32)
robot_commands = st.builds(
    lambda rid, kind, a, b, c, d, kick, angle, rpm: _fuzz_command(rid, kind, (a, b, c, d), kick,
                                                                  angle, rpm),
    st.integers(0, 2**32 - 1) | st.integers(0, 20), st.sampled_from(["local", "global", "wheel",
                                                                     None]),
    anyfloat, anyfloat, anyfloat, anyfloat, anyfloat | st.none(), anyfloat, anyfloat | st.none())


def _fuzz_command(rid, kind, v, kick, angle, rpm) -> robot_pb.RobotCommand:
    cmd = robot_pb.RobotCommand(id=rid, kick_angle=angle)
    if kick is not None:
        cmd.kick_speed = kick
    if rpm is not None:
        cmd.dribbler_speed = rpm
    if kind == "local":
        m = cmd.move_command.local_velocity
        m.forward, m.left, m.angular = v[:3]
    elif kind == "global":
        m = cmd.move_command.global_velocity
        m.x, m.y, m.angular = v[:3]
    elif kind == "wheel":
        m = cmd.move_command.wheel_velocity
        m.front_right, m.back_right, m.back_left, m.front_left = v
    return cmd


@settings(max_examples=150, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(team=st.sampled_from(["blue", "yellow"]),
       payload=st.binary(max_size=64) | st.lists(robot_commands, max_size=4).map(
           lambda cmds: control(*cmds)),
       teleport=st.tuples(st.integers(0, 20), st.sampled_from([0, 1, 2]), anyfloat, anyfloat,
                          anyfloat | st.none(), anyfloat | st.none()))
def test_fuzzed_packets_never_break_the_server(server, team, payload, teleport):
    world = server.world
    reply(server.robot_control(team, payload, world.t_ns))   # always a parseable answer
    rid, pb_team, x, y, theta, speed = teleport
    cmd = control_pb.SimulatorCommand()
    tr = cmd.control.teleport_robot.add(x=x, y=y)
    tr.id.id, tr.id.team = rid, pb_team
    if theta is not None:
        tr.orientation = theta
    if speed is not None:
        cmd.control.simulation_speed = speed
    control_pb.SimulatorResponse.FromString(server.simulator_command(cmd.SerializeToString()))
    control_pb.SimulatorResponse.FromString(server.simulator_command(payload))
    world.step(2)
    assert np.isfinite(world.robot_poses()).all()
    for team_, rid_ in world.robot_keys():          # still serving: a good command is taken
        world.teleport_robot(team_, rid_, 0.0 if team_ == "blue" else 1.0, 0.5 * rid_, 0.0)
    ok = reply(server.robot_control("blue", control(local(0, 0.2, 0, 0)), world.t_ns))
    assert [f.id.id for f in ok.feedback] == [0]


# --- end to end: `smallsize sim serve` driven by a client built from the field numbers -------


class Client:
    """An ssl-simulation-protocol client that knows only the wire format of the league's
    messages (field numbers from shared/reference/ssl-protocols.md)."""

    BLUE = 2

    def __init__(self, control_port: int, blue_port: int, vision_port: int) -> None:
        self.control = ("127.0.0.1", control_port)
        self.blue = ("127.0.0.1", blue_port)
        self.vision = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vision.bind(("127.0.0.1", vision_port))
        self.out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.seen: dict[int, list[tuple[float, float, float, float]]] = {}   # id → (t, x, y, θ)
        self.geometry = False
        self.replies: list[bytes] = []

    def close(self) -> None:
        self.vision.close()
        self.out.close()

    def teleport(self, robot_id: int, x: float, y: float, theta: float) -> None:
        robot = [pw.field(1, [pw.field(1, robot_id), pw.field(2, self.BLUE)]),
                 pw.field(2, pw.F32(x)), pw.field(3, pw.F32(y)), pw.field(4, pw.F32(theta))]
        self.out.sendto(pw.field(1, [pw.field(2, robot)]), self.control)

    def local_velocity(self, robot_id: int, forward: float, left: float, angular: float) -> bytes:
        move = pw.field(2, [pw.field(1, pw.F32(forward)), pw.field(2, pw.F32(left)),
                            pw.field(3, pw.F32(angular))])
        return pw.field(1, [pw.field(1, robot_id), pw.field(2, [move])])

    def wheel_velocity(self, robot_id: int, fr: float, br: float, bl: float, fl: float) -> bytes:
        move = pw.field(1, [pw.field(1, pw.F32(fr)), pw.field(2, pw.F32(br)),
                            pw.field(3, pw.F32(bl)), pw.field(4, pw.F32(fl))])
        return pw.field(1, [pw.field(1, robot_id), pw.field(2, [move])])

    def pump(self, seconds: float, command: bytes | None = None,
             until: tuple[int, float] | None = None) -> None:
        """Read vision (and replies) for ``seconds`` of wall time, or until robot ``until[0]``
        was seen captured at ``until[1]`` or later, sending ``command`` every 10 ms."""
        end = time.monotonic() + seconds
        next_send = 0.0
        while (now := time.monotonic()) < end:
            if until is not None and self.seen.get(until[0], [(-1.0,)])[-1][0] >= until[1]:
                return
            if command is not None and now >= next_send:
                self.out.sendto(command, self.blue)
                next_send = now + 0.01
            ready, _, _ = select.select([self.vision, self.out], [], [], 0.005)
            for sock in ready:
                data = sock.recv(65_535)
                if sock is self.out:
                    self.replies.append(data)
                    continue
                wrapper = pw.parse(data)
                self.geometry |= 2 in wrapper
                for det in wrapper.get(1, []):
                    frame = pw.parse(det)
                    t = pw.one(frame, 2)
                    for raw in frame.get(7, []):           # robots_blue
                        r = pw.parse(raw)
                        rows = self.seen.setdefault(pw.one(r, 2), [])
                        if not rows or rows[-1][0] < t:
                            rows.append((t, pw.one(r, 3) / 1000, pw.one(r, 4) / 1000,
                                         pw.one(r, 5)))

    def body_velocity(self, robot_id: int, t0: float, t1: float) -> tuple[float, float, float]:
        """Robot-frame (forward, left, ω) from straight-line fits of the poses captured in
        [t0, t1], rotated by the mean heading seen."""
        rows = np.array([r for r in self.seen[robot_id] if t0 <= r[0] <= t1])
        assert len(rows) >= 10, f"only {len(rows)} frames of robot {robot_id} in the window"
        t = rows[:, 0] - rows[0, 0]
        theta = np.unwrap(rows[:, 3])
        vx, vy, omega = (float(np.polyfit(t, col, 1)[0]) for col in (rows[:, 1], rows[:, 2],
                                                                      theta))
        c, s = math.cos(theta.mean()), math.sin(theta.mean())
        return c * vx + s * vy, -s * vx + c * vy, omega


@pytest.mark.slow
def test_a_client_from_the_field_numbers_drives_sim_serve():
    ports = {name: free_udp_port() for name in ("control", "blue", "yellow", "vision")}
    client = Client(ports["control"], ports["blue"], ports["vision"])
    args = [str(SMALLSIZE), "sim", "serve", "--duration", "30",
            "--set", f'bus.listen=["tcp/127.0.0.1:{free_port()}"]', "--set", "realism=none",
            "--set", "team.robot_ids=[0,1,2]", "--set", "sim_protocol.enabled=true",
            *[a for name in ("control", "blue", "yellow")
              for a in ("--set", f"sim_protocol.{name}_port={ports[name]}")],
            "--set", f'sim_protocol.vision_address="127.0.0.1:{ports["vision"]}"']
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 20
        while not client.geometry and time.monotonic() < deadline and proc.poll() is None:
            client.pump(0.1)
        assert client.geometry, f"no SSL-Vision geometry from sim serve: {proc.stderr.read()}"

        placed = {1: (-2.0, 1.0, 0.785), 2: (-1.0, -1.5, 0.3), 0: (1.0, 1.5, -0.5)}
        for rid, pose in placed.items():
            client.teleport(rid, *pose)

        def seen_there() -> bool:
            return all(client.seen.get(rid) and math.hypot(client.seen[rid][-1][1] - x,
                                                           client.seen[rid][-1][2] - y) <= 0.001
                       for rid, (x, y, _) in placed.items())
        deadline = time.monotonic() + 5       # a loaded machine may deliver late; not a bar
        client.pump(0.4)
        while not seen_there() and time.monotonic() < deadline and proc.poll() is None:
            client.pump(0.1)
        for rid, (x, y, th) in placed.items():
            _, mx, my, mth = client.seen[rid][-1]
            print(f"teleport robot {rid}: error {math.hypot(mx - x, my - y) * 1000:.4f} mm")
            assert math.hypot(mx - x, my - y) <= 0.001, (rid, mx, my)
            assert abs(mth - th) < 1e-3

        # local velocity: 1.0 m/s forward, 0.5 m/s left, 1 rad/s counter-clockwise
        want = (1.0, 0.5, 1.0)
        start = client.seen[2][-1][0]
        client.pump(5.0, client.local_velocity(2, *want), until=(2, start + 0.85))
        measured = client.body_velocity(2, start + 0.5, start + 0.85)
        error = math.hypot(measured[0] - want[0], measured[1] - want[1]) / math.hypot(*want[:2])
        print(f"local velocity: error {error:.2%}, measured {measured}")
        assert error < 0.05, f"local velocity off by {error:.1%}: {measured} vs {want}"
        assert abs(measured[2] - want[2]) < 0.05 * want[2], measured

        # wheel velocity: the surface speeds for (0.6, -0.3) m/s in the robot frame, from the
        # wheel angles and distance the robot is built with (60°, 135°, 225°, 300°); a wrong
        # wheel order would drive it another way
        body = (0.6, -0.3, 0.0)
        surface = {a: -math.sin(math.radians(a)) * body[0] + math.cos(math.radians(a)) * body[1]
                   + ROBOT.wheel_distance_m * body[2] for a in (60, 135, 225, 300)}
        start = client.seen[0][-1][0]
        client.pump(5.0, client.wheel_velocity(0, surface[300], surface[225], surface[135],
                                               surface[60]), until=(0, start + 0.85))
        measured = client.body_velocity(0, start + 0.5, start + 0.85)
        error = math.hypot(measured[0] - body[0], measured[1] - body[1]) / math.hypot(*body[:2])
        print(f"wheel velocity: error {error:.2%}, measured {measured}")
        assert error < 0.05, f"wheel velocity off by {error:.1%}: {measured} vs {body}"
        feedback = [pw.parse(r) for r in client.replies]
        assert feedback and all(2 in r and 1 not in r for r in feedback[-5:]), \
            "replies must carry feedback and no errors"
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        client.close()
    assert proc.returncode == 0
