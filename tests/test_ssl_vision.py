"""SSL-Vision in and out: packet ↔ message conversion, the UDP receiver and sender, fuzzing,
and ``smallsize vision --ssl-vision`` as a process."""

from __future__ import annotations

import json
import math
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import protowire as pw
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support import REFERENCE, free_port, free_udp_port

from core.bus import Bus, BusConfig
from core.camera import SslCamera
from core.clocksync import EpochMap
from core.geometry import angle_diff, field
from core.keys import FieldKeys
from core.msgs import DetectedBall, DetectedRobot, DetectionFrame, VisionGeometry
from core.ssl_vision import (
    cameras_of,
    decode_wrapper,
    detection_frame,
    detection_proto,
    field_geometry,
    geometry_of,
    geometry_proto,
    vision_geometry,
    wrapper_bytes,
)
from core.ssl_vision_out import SslVisionSender
from core.udp import Address, open_receiver, open_sender
from vision.ssl_vision import SslVisionReceiver

VECTORS = REFERENCE / "vectors"
SMALLSIZE = Path(sys.executable).with_name("smallsize")


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def vector(name: str) -> bytes:
    return (VECTORS / f"{name}.bin").read_bytes()


def test_the_detection_vector_becomes_our_frame_in_metres():
    pkt = decode_wrapper(vector("vision_detection"))
    frame, dropped = detection_frame(pkt.detection, 111, 222, "ssl-vision")
    assert dropped == 0
    assert (frame.camera_id, frame.frame_number, frame.t_capture_ns, frame.t_sent_ns) == \
        (2, 4711, 111, 222)
    robots = {(r.team, r.robot_id): r for r in frame.robots}
    assert set(robots) == {("yellow", 0), ("blue", 3), ("blue", 11)}
    b3 = robots[("blue", 3)]
    assert (b3.x_m, b3.y_m, b3.theta_rad) == (-1.0, 0.25, f32(1.5707))
    assert b3.height_m == 0.15 and b3.confidence == f32(0.99)
    assert (b3.pixel_x, b3.pixel_y) == (100.0, 200.0)
    b11 = robots[("blue", 11)]
    assert (b11.x_m, b11.y_m, b11.theta_rad) == (f32(2000.5) / 1000, -1.5, f32(-3.0))
    assert b11.height_m == DetectedRobot.__struct_defaults__[-1]   # absent: our default
    (ball,) = frame.balls
    assert (ball.x_m, ball.y_m, ball.z_m, ball.confidence) == (1.2345, -0.56725, 0.0, f32(0.93))


def test_our_frame_goes_out_and_comes_back():
    frame = DetectionFrame(
        camera_id=3, frame_number=77, t_capture_ns=5, t_sent_ns=6, source="ssl",
        robots=(DetectedRobot(team="yellow", robot_id=9, x_m=-4.4, y_m=2.9, theta_rad=-2.5,
                              confidence=0.5, pixel_x=10.25, pixel_y=700.5, height_m=0.14),
                DetectedRobot(team="blue", robot_id=15, x_m=0.0, y_m=0.0, theta_rad=math.pi)),
        balls=(DetectedBall(x_m=1.0, y_m=-2.0, z_m=0.1, confidence=0.25),))
    det = detection_proto(frame, 1765700000.5, 1765700000.51)
    back, dropped = detection_frame(decode_wrapper(wrapper_bytes(det)).detection, 5, 6, "ssl")
    assert dropped == 0 and back.camera_id == 3 and back.frame_number == 77
    for ours, theirs in zip(frame.robots, sorted(back.robots, key=lambda r: r.team != "yellow"),
                            strict=True):
        assert (theirs.team, theirs.robot_id) == (ours.team, ours.robot_id)
        for name in ("x_m", "y_m", "height_m", "confidence", "pixel_x"):
            assert getattr(theirs, name) == pytest.approx(getattr(ours, name), abs=1e-6), name
        assert abs(angle_diff(theirs.theta_rad, ours.theta_rad)) < 1e-6   # float32(π) > π
    assert back.balls[0].z_m == pytest.approx(0.1, abs=1e-6)
    assert det.t_capture == 1765700000.5     # double: exact


def test_unusable_objects_are_left_out_and_counted():
    det = decode_wrapper(vector("vision_detection")).detection
    det.robots_blue[0].ClearField("orientation")
    det.robots_blue[1].robot_id = 16
    det.balls[0].x = float("nan")
    frame, dropped = detection_frame(det, 0, 0)
    assert dropped == 3 and [r.robot_id for r in frame.robots] == [0] and frame.balls == ()


def test_the_geometry_vector_becomes_field_and_cameras():
    pkt = decode_wrapper(vector("vision_geometry"))
    geom = vision_geometry(pkt.geometry, 42, "ssl")
    f = geom.field
    assert (f.length_m, f.width_m, f.goal_width_m, f.boundary_m) == (9.0, 6.0, 1.0, 0.3)
    assert (f.penalty_area_depth_m, f.goal_height_m, f.ball_radius_m) == (1.0, 0.16, 0.0215)
    assert [ln.name for ln in f.lines] == ["TopTouchLine", "HalfwayLine"]
    assert (f.arcs[0].radius_m, f.arcs[0].a2_rad) == (0.5, f32(6.2831853))
    (cam,) = cameras_of(geom).values()
    spec = json.loads((VECTORS / "vision_geometry.json").read_text())
    calib = spec["fields"]["geometry"]["calib"][0]
    same = SslCamera(**{k: f32(v) if isinstance(v, float) else v for k, v in calib.items()})
    points = np.array([[0.0, 0.0, 0.0], [1.5, -1.0, 0.15], [-2.0, 2.5, 0.0]])
    np.testing.assert_allclose(cam.field_to_image(points), same.field_to_image(points), atol=1e-9)
    assert cam.size_px == (1920, 1080)
    b = field_geometry(f, field("A"))         # the venue's measures over the rule book's
    assert (b.length_m, b.defense_width_m, b.division) == (9.0, 2.0, "A")


def test_our_geometry_goes_out_and_comes_back():
    cams = [SslCamera(camera_id=1, focal_length=600.0, principal_point_x=390.0,
                      principal_point_y=290.0, distortion=0.1, q0=1.0, q1=0.0, q2=0.0, q3=0.0,
                      tx=100.0, ty=-200.0, tz=4000.0, pixel_image_width=780,
                      pixel_image_height=580)]
    geom = geometry_of(field("B"), cams, t_ns=9, ball_radius_m=0.0215, max_robot_radius_m=0.09)
    back = vision_geometry(decode_wrapper(wrapper_bytes(geometry=geometry_proto(geom))).geometry,
                           9, geom.source)
    assert back.field.length_m == 9.0 and len(back.field.lines) == len(geom.field.lines) == 12
    assert back.field.penalty_area_width_m == 2.0
    assert back.cameras[0].tz == 4000.0 and back.cameras[0].pixel_image_height == 580
    for ours, theirs in zip(geom.field.lines, back.field.lines, strict=True):
        assert ours.name == theirs.name
        assert (theirs.x1_m, theirs.y2_m) == pytest.approx((ours.x1_m, ours.y2_m), abs=1e-6)


# --- receiver and sender on loopback ----------------------------------------------------------


@pytest.fixture
def receiver():
    port = free_udp_port()
    sock = open_receiver(Address("127.0.0.1", port), "test")
    with Bus() as bus, sock:
        rx = SslVisionReceiver(bus, sock)
        frames = bus.queue(FieldKeys().detection("*"), DetectionFrame)
        geometry = bus.latest(FieldKeys().geometry, VisionGeometry)
        yield rx, port, frames, geometry


def wait_for(rx: SslVisionReceiver, n: int) -> None:
    deadline = time.monotonic() + 2
    while rx.frames + rx.geometries + rx.rejects.total < n and time.monotonic() < deadline:
        rx.poll()
        time.sleep(0.002)


def test_receiver_publishes_frames_with_times_on_our_clock(receiver):
    rx, port, frames, geometry = receiver
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    pkt = decode_wrapper(vector("vision_detection"))
    with out:
        for k in range(5):
            pkt.detection.t_capture = 1765700000.125 + k / 60
            pkt.detection.t_sent = pkt.detection.t_capture + 0.005
            sent_ns = time.monotonic_ns()
            out.sendto(pkt.SerializeToString(), ("127.0.0.1", port))
            wait_for(rx, k + 1)
        out.sendto(vector("vision_geometry"), ("127.0.0.1", port))
        out.sendto(b"\x0a\x05junk", ("127.0.0.1", port))
        wait_for(rx, 7)
    rx.bus.settle()
    got = frames.drain()
    assert [k for k, _ in got] == [FieldKeys().detection(2)] * 5
    last = got[-1][1]
    # t_sent was stamped just before sending: mapped, it lands between our send and receive
    assert sent_ns - 2_000_000 < last.t_sent_ns <= time.monotonic_ns()
    assert last.t_sent_ns - last.t_capture_ns == pytest.approx(5_000_000, abs=1000)
    assert geometry.get(FieldKeys().geometry).field.length_m == 9.0
    assert 0 in rx.cameras and rx.rejects.counts == {"malformed": 1}


finite32 = st.floats(width=32)
robots = st.lists(st.tuples(st.integers(0, 40), finite32, finite32, finite32 | st.none(),
                            finite32), max_size=4)


@settings(max_examples=150, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(raw=st.binary(max_size=200),
       times=st.tuples(st.floats(), st.floats()), camera=st.integers(0, 2**32 - 1),
       blue=robots, yellow=robots, geometry=st.booleans())
def test_fuzzed_packets_never_break_the_receiver(receiver, raw, times, camera, blue, yellow,
                                                 geometry):
    rx, _, frames, _ = receiver
    rx.handle(raw, time.monotonic_ns())
    pkt = decode_wrapper(vector("vision_detection"))
    det = pkt.detection
    det.t_capture, det.t_sent = times
    det.camera_id = camera
    for team, rows in ((det.robots_blue, blue), (det.robots_yellow, yellow)):
        del team[:]
        for rid, x, y, th, conf in rows:
            r = team.add(robot_id=rid, x=x, y=y, confidence=conf, pixel_x=x, pixel_y=y)
            if th is not None:
                r.orientation = th
    if geometry:
        pkt.geometry.CopyFrom(decode_wrapper(vector("vision_geometry")).geometry)
        pkt.geometry.calib[0].focal_length = times[0] if math.isfinite(times[0]) else -1.0
    rx.handle(pkt.SerializeToString(), time.monotonic_ns())
    frames.drain()
    before = rx.frames
    rx.handle(vector("vision_detection"), time.monotonic_ns())     # still serving
    assert rx.frames == before + 1


def test_sender_emits_our_frames_and_the_geometry_as_league_packets():
    port = free_udp_port()
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", port))
    listener.settimeout(2.0)
    epoch = EpochMap(1_765_700_000 * 10**9)
    with listener, Bus() as bus, open_sender("test") as sock:
        tx = SslVisionSender(bus, sock, Address("127.0.0.1", port), epoch,
                             geometry=geometry_of(field("B")))
        bus.publish(FieldKeys().detection(1), DetectionFrame(
            camera_id=1, frame_number=3, t_capture_ns=250_000_000, t_sent_ns=260_000_000,
            robots=(DetectedRobot(team="blue", robot_id=4, x_m=1.25, y_m=-0.5,
                                  theta_rad=0.5),)))
        bus.settle()
        tx.tick(0)
        packets = [pw.parse(listener.recv(65_535)) for _ in range(2)]
    # read back with the wire codec of the tests, from the field numbers alone
    det = pw.parse(next(p for p in packets if 1 in p)[1][0])
    assert pw.one(det, 1) == 3 and pw.one(det, 4) == 1
    assert pw.one(det, 2) == 1_765_700_000.25
    robot = pw.parse(pw.one(det, 7))
    assert (pw.one(robot, 2), pw.one(robot, 3), pw.one(robot, 4)) == (4, 1250.0, -500.0)
    size = pw.parse(pw.one(pw.parse(next(p for p in packets if 2 in p)[2][0]), 1))
    assert (pw.one(size, 1), pw.one(size, 2)) == (9000, 6000)


@pytest.mark.slow
def test_vision_process_takes_league_packets_onto_the_bus():
    bus_port, udp_port = free_port(), free_udp_port()
    proc = subprocess.Popen(
        [str(SMALLSIZE), "vision", "--ssl-vision", f"127.0.0.1:{udp_port}", "--duration", "20",
         "--set", f'bus.listen=["tcp/127.0.0.1:{bus_port}"]'],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        with Bus(BusConfig(connect=(f"tcp/127.0.0.1:{bus_port}",))) as bus, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
            frames = bus.queue(FieldKeys().detection("*"), DetectionFrame)
            deadline = time.monotonic() + 15
            got = []
            while not got and time.monotonic() < deadline and proc.poll() is None:
                out.sendto(vector("vision_detection"), ("127.0.0.1", udp_port))
                time.sleep(0.1)
                got = frames.drain()
        assert got, proc.stderr.read() if proc.poll() is not None else "no frame arrived"
        assert {(r.team, r.robot_id) for r in got[0][1].robots} == {("blue", 3), ("blue", 11),
                                                                     ("yellow", 0)}
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert proc.returncode == 0


def test_a_flood_of_camera_ids_is_bounded(receiver):
    rx = receiver[0]
    pkt = decode_wrapper(vector("vision_detection"))
    for cam in range(200):
        pkt.detection.camera_id = cam
        rx.handle(pkt.SerializeToString(), time.monotonic_ns())
    assert len(rx.clocks) == 64 and rx.rejects.counts["camera"] == 136
