"""The simulator on the bus: sim/control queries, per-camera detections and rendered frames."""

from __future__ import annotations

import contextlib
import threading
import time

import cv2
import numpy as np
import pytest

from control.config import RobotConfig
from core import codec
from core.bus import Bus, BusConfig, BusError
from core.geometry import field
from core.keys import FieldKeys
from core.msgs import CameraFrame, DetectionFrame, SimControl, SimControlReply
from sim.config import SimConfig
from sim.node import SimIoConfig, SimNode
from sim.realism import load_preset
from sim.world import SimWorld


def make_node(bus: Bus, render: bool = False) -> SimNode:
    spawns = [("blue", 0, -1.0, 0.0, 0.0), ("blue", 1, 1.0, 1.0, 0.0),
              ("yellow", 3, 2.0, -1.0, 3.0)]
    world = SimWorld(SimConfig(), field("B"), RobotConfig(), spawns, seed=1)
    io = SimIoConfig(camera_path="both" if render else "detections")
    return SimNode(bus, world, load_preset("none"), io)


def ask(node: SimNode, client: Bus, request: SimControl) -> SimControlReply:
    """Send ``request`` from another session while the node's loop answers queries (asking again
    while the queryable's declaration has not yet reached the client)."""
    answers: list[bytes] = []

    def query() -> None:
        deadline = time.monotonic() + 5
        while not answers and time.monotonic() < deadline:
            with contextlib.suppress(BusError):
                answers.extend(client.query(FieldKeys().sim_control, codec.encode(request),
                                            timeout_s=1.0))

    t = threading.Thread(target=query)
    t.start()
    while t.is_alive():
        node.serve_control()
        time.sleep(0.002)
    t.join()
    assert len(answers) == 1
    return codec.decode(SimControlReply, answers[0])


@pytest.fixture
def pair(loopback_port):
    server = Bus(BusConfig(listen=(f"tcp/127.0.0.1:{loopback_port}",)))
    client = Bus(BusConfig(connect=(f"tcp/127.0.0.1:{loopback_port}",)))
    time.sleep(0.3)
    yield server, client
    client.close()
    server.close()


def test_control_queries_teleport_pause_step_and_speed(pair):
    server, client = pair
    node = make_node(server)
    reply = ask(node, client, SimControl(op="teleport_robot", team="yellow", robot_id=3, x_m=-2.0,
                                         y_m=0.5, theta_rad=1.0))
    assert reply.ok and reply.error == ""
    r = next(r for r in node.world.truth().robots if (r.team, r.robot_id) == ("yellow", 3))
    assert (r.x_m, r.y_m, r.theta_rad) == pytest.approx((-2.0, 0.5, 1.0), abs=1e-9)
    assert ask(node, client, SimControl(op="teleport_ball", x_m=1.5, y_m=-0.5, vx_mps=0.5)).ok
    ball = node.world.truth().ball
    assert (ball.x_m, ball.y_m, ball.vx_mps) == pytest.approx((1.5, -0.5, 0.5), abs=1e-9)
    assert ask(node, client, SimControl(op="pause")).paused
    assert ask(node, client, SimControl(op="step", steps=7)).ok and node.pending_steps == 7
    reply = ask(node, client, SimControl(op="speed", speed=4.0))
    assert reply.speed == 4.0 and reply.paused
    assert not ask(node, client, SimControl(op="resume")).paused


def test_bad_requests_get_an_error_reply_not_a_crash(pair):
    server, client = pair
    node = make_node(server)
    bad = ask(node, client, SimControl(op="teleport_robot", team="blue", robot_id=9))
    assert not bad.ok and "9" in bad.error
    answers: list[bytes] = []
    t = threading.Thread(target=lambda: answers.extend(
        client.query(FieldKeys().sim_control, b"\x81\xa2op\xa3fly", timeout_s=3.0)))
    t.start()
    while t.is_alive():
        node.serve_control()
        time.sleep(0.002)
    reply = codec.decode(SimControlReply, answers[0])
    assert not reply.ok and "op" in reply.error


def test_each_camera_reports_what_it_sees_and_renders_frames():
    with Bus() as bus:
        node = make_node(bus, render=True)
        detections = bus.queue(FieldKeys().detection("*"), DetectionFrame)
        frames = bus.queue(FieldKeys().camera_frame("*"), CameraFrame)
        for _ in range(60):
            node.tick(node.t_ns + node.world.dt_ns)
        bus.settle()
        got = [f for _, f in detections.drain()]
        cams = {f.camera_id for f in got}
        assert cams == {c.camera_id for c in node.cameras} and len(cams) == 4
        for f in got:
            cam = node.cameras[f.camera_id]
            for r in f.robots:  # a camera reports only robots inside its own image
                px = cam.field_to_image(np.array([[r.x_m, r.y_m, 0.15]]))[0]
                assert 0 <= px[0] < cam.size_px[0] and 0 <= px[1] < cam.size_px[1]
                assert (r.pixel_x, r.pixel_y) == pytest.approx(tuple(px), abs=1e-3)
        seen = {(r.team, r.robot_id) for f in got for r in f.robots}
        assert seen == {("blue", 0), ("blue", 1), ("yellow", 3)}
        images = [f for _, f in frames.drain()]
        assert {f.camera_id for f in images} == cams
        img = cv2.imdecode(np.frombuffer(images[0].data, np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (images[0].height_px, images[0].width_px, 3) == (580, 780, 3)
        assert img.std() > 10  # a real picture, not a blank


class _QosBus:
    """A bus that records the QoS each key was published with."""

    def __init__(self, bus: Bus) -> None:
        self._bus = bus
        self.qos: dict[str, object] = {}

    def publish(self, key: str, msg, qos=None) -> None:
        self.qos[key] = qos
        self._bus.publish(key, msg, qos)

    def __getattr__(self, name: str):
        return getattr(self._bus, name)


def test_the_sim_repeats_its_rigs_geometry_and_sends_images_in_the_droppable_data_lane():
    from core.bus import IMAGE_QOS
    from core.msgs import VisionGeometry
    from core.ssl_vision import cameras_of

    keys = FieldKeys()
    with Bus() as bus:
        spy = _QosBus(bus)
        world = SimWorld(SimConfig(), field("B"), RobotConfig(), [("blue", 0, -1.0, 0.0, 0.0)])
        node = SimNode(spy, world, load_preset("none"),
                       SimIoConfig(camera_path="frames", geometry_period_s=0.02))
        geometries = bus.queue(keys.geometry, VisionGeometry)
        for _ in range(45):
            node.tick(node.t_ns + node.world.dt_ns)
        bus.settle()
        got = [g for _, g in geometries.drain()]
    # at the first step, then every 20 ms of sim time
    assert [g.t_ns for g in got] == [1_000_000, 21_000_000, 41_000_000]
    cams = cameras_of(got[0])
    assert sorted(cams) == [c.camera_id for c in node.cameras]
    pts = np.array([[-4.0, -2.5, 0.0], [0.3, 0.2, 0.15], [4.1, 2.9, 0.0]])
    for rig in node.cameras:   # the very camera models the renderer draws with
        assert cams[rig.camera_id].size_px == rig.size_px
        assert np.allclose(cams[rig.camera_id].field_to_image(pts), rig.field_to_image(pts),
                           equal_nan=True)
    assert got[0].field.length_m == field("B").length_m
    assert spy.qos[keys.camera_frame(0)] == IMAGE_QOS
    assert spy.qos[keys.geometry] is None and spy.qos[keys.sim_truth] is None
