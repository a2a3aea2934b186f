"""Vision on the bus: frame sources, the detector node, the tracker node (validation, counted
rejects, a hypothesis fuzz of the real node), the sim's in-process renderer source, and
``smallsize vision`` as a process that stops cleanly on SIGTERM."""

from __future__ import annotations

import contextlib
import math
import signal
import subprocess
import sys
import threading
import time

import cv2
import msgspec
import numpy as np
import pytest
from footage import BLUE_ID, FPS, YELLOW_ID, make_footage
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support import REPO, free_port, remote_ports

from control.config import RobotConfig
from core import codec
from core.bus import Bus, BusConfig
from core.clock import NS_PER_MS, NS_PER_S
from core.geometry import field
from core.keys import FieldKeys, TeamKeys
from core.msgs import (
    CameraCalibration,
    CameraFrame,
    DetectedBall,
    DetectedRobot,
    DetectionFrame,
    RobotCommand,
    SimTruth,
    WorldState,
)
from sim.camera import SimCameraConfig
from sim.frames import RenderedSource
from vision.detector import ObjectHeights
from vision.node import TrackerNode, VisionNode
from vision.sources import (
    BusFrameSource,
    FolderSource,
    FootageError,
    PacedSource,
    VideoSource,
    decode_camera_frame,
)
from vision.tracker import Tracker

FIELD = FieldKeys()
TEAM = TeamKeys("blue")


@pytest.fixture(scope="module")
def footage():
    return make_footage(4)


@pytest.fixture
def bus():
    b = Bus(BusConfig(listen=(f"tcp/127.0.0.1:{free_port()}",)))
    yield b
    b.close()


def _camera_frame(cam: int, image: np.ndarray, encoding: str, t_ns: int = 0) -> CameraFrame:
    if encoding == "bgr8":
        data = image.tobytes()
    else:
        data = cv2.imencode(f".{encoding}", image)[1].tobytes()
    h, w = image.shape[:2]
    return CameraFrame(camera_id=cam, frame_number=1, t_capture_ns=t_ns, width_px=w,
                       height_px=h, encoding=encoding, data=data)


@pytest.mark.parametrize("encoding", ["bgr8", "png", "jpeg"])
def test_camera_frames_decode_to_their_image(footage, encoding):
    image = footage.frames[0]
    out = decode_camera_frame(_camera_frame(0, image, encoding))
    assert out.shape == image.shape
    assert np.abs(out.astype(int) - image).mean() < (3 if encoding == "jpeg" else 1e-9)


def test_camera_frames_that_lie_about_themselves_are_refused(footage):
    image = footage.frames[0]
    short = msgspec.structs.replace(_camera_frame(0, image, "bgr8"), data=b"\0" * 10)
    wrong = msgspec.structs.replace(_camera_frame(0, image, "png"), width_px=100)
    junk = msgspec.structs.replace(_camera_frame(0, image, "jpeg"), data=b"\xff\xd8 no jpeg")
    for msg, words in ((short, "bytes"), (wrong, "message says"), (junk, "decodable")):
        with pytest.raises(ValueError, match=words):
            decode_camera_frame(msg)


def test_the_detector_node_publishes_each_cameras_frames_and_refuses_the_rest(footage, bus):
    cams = footage.calibration.cameras
    heights = ObjectHeights(robot_height_m=footage.calibration.robot_height_m,
                            ball_height_m=footage.calibration.ball_height_m)
    node = VisionNode(bus, BusFrameSource(bus, FIELD, sorted(cams)), cams, heights,
                      geometry=field("B"))
    out = bus.queue(FIELD.detection("*"), DetectionFrame)
    good = _camera_frame(0, footage.frames[0], "png", t_ns=5 * NS_PER_MS)
    bus.publish(FIELD.camera_frame(0), good)
    bus.publish(FIELD.camera_frame(1), good)                     # key says 1, frame says 0
    bus.publish(FIELD.camera_frame(2), msgspec.structs.replace(good, camera_id=2))  # uncalibrated
    small = cv2.resize(footage.frames[0], (320, 240))
    bus.publish(FIELD.camera_frame(0), _camera_frame(0, small, "png"))  # wrong size
    bus.put(FIELD.camera_frame(0), b"\x93not msgpack")
    bus.settle()
    node.tick(40 * NS_PER_MS)
    bus.settle()
    got = out.drain()
    assert [k for k, _ in got] == [FIELD.detection(0)]
    frame = got[0][1]
    assert (frame.t_capture_ns, frame.t_sent_ns) == (5 * NS_PER_MS, 40 * NS_PER_MS)
    assert {(r.team, r.robot_id) for r in frame.robots} == {("blue", BLUE_ID),
                                                            ("yellow", YELLOW_ID)}
    assert node.source.rejected == {"key": 1, "camera": 1}
    assert node.source.decode_errors == 1
    assert node.rejects.counts == {"frame_size": 1}


def test_sources_read_footage_in_order_and_stamp_it(footage, tmp_path):
    video = VideoSource(footage.write_video(tmp_path / "v.avi"), camera_id=2, start_ns=1000)
    folder = FolderSource(footage.write_folder(tmp_path / "f"), camera_id=2, fps=FPS)
    for src in (video, folder):
        frames = []
        while not src.finished:
            frames += src.read()
        src.close()
        assert [f.frame_number for f in frames] == [0, 1, 2, 3]
        assert all(f.camera_id == 2 and f.image.shape == (580, 780, 3) for f in frames)
        start = 1000 if src is video else 0
        assert [f.t_capture_ns for f in frames] == [start + round(k * NS_PER_S / FPS)
                                                    for k in range(4)]
    with pytest.raises(FootageError, match="no such"):
        VideoSource(tmp_path / "missing.avi")
    with pytest.raises(FootageError, match="camera device 97: cannot be opened"):
        VideoSource(device=97)


def test_a_paced_source_plays_footage_at_its_rate_on_the_given_clock(footage, tmp_path):
    now = [10**12]
    slept = []

    def sleep(s):
        slept.append(s)
        now[0] += round(s * NS_PER_S)

    src = PacedSource(FolderSource(footage.write_folder(tmp_path / "f"), fps=FPS),
                      clock=lambda: now[0], sleep=sleep)
    stamps = []
    while not src.finished:
        stamps += [f.t_capture_ns for f in src.read(timeout_s=1.0)]
    assert np.allclose(np.diff(stamps), NS_PER_S / FPS, atol=2)
    assert stamps[0] == 10**12 and sum(slept) == pytest.approx(3 / FPS, abs=1e-6)


def test_the_sims_renderer_in_process_gives_the_rigs_frames(bus):
    cfg = SimCameraConfig(grid=(1, 1), width_px=390, height_px=290)
    src = RenderedSource(bus, field("B"), cfg, RobotConfig(), FIELD)
    truth = SimTruth(t_ns=0, robots=(), ball=_ball())
    for t in (0, 20 * NS_PER_MS, 40 * NS_PER_MS):
        bus.publish(FIELD.sim_truth, msgspec.structs.replace(truth, t_ns=t))
        bus.settle()
        frames = src.read()
    # 60 fps: captures at 0 (before the first truth), 16.7 and 33.3 ms, then nothing until 50
    assert [round(f.t_capture_ns / NS_PER_MS, 1) for f in frames] == [33.3]
    assert frames[0].image.shape == (290, 390, 3) and set(src.cameras) == {0}
    # a reader that fell behind gets the newest capture only: 50, 66.7 and 83.3 ms are skipped
    bus.publish(FIELD.sim_truth, msgspec.structs.replace(truth, t_ns=100 * NS_PER_MS))
    bus.settle()
    frames = src.read()
    assert [f.t_capture_ns for f in frames] == [100 * NS_PER_MS]
    assert src.frames_skipped == 3 and frames[0].frame_number == 5


def _ball():
    from core.msgs import TruthBall
    return TruthBall(x_m=0.0, y_m=0.0, z_m=0.0, vx_mps=0.0, vy_mps=0.0)


# --- the tracker node ------------------------------------------------------------------------


def _detection(cam: int, t_ns: int, x: float = 0.5) -> DetectionFrame:
    return DetectionFrame(camera_id=cam, frame_number=0, t_capture_ns=t_ns, t_sent_ns=t_ns,
                          robots=(DetectedRobot(team="blue", robot_id=2, x_m=x, y_m=-0.2,
                                                theta_rad=0.3),),
                          balls=(DetectedBall(x_m=0.1, y_m=0.1),))


def test_the_tracker_node_publishes_the_world_at_the_tick_and_counts_what_it_refuses(bus):
    node = TrackerNode(bus, TEAM, field_keys=FIELD)
    worlds = bus.queue(TEAM.world, WorldState)
    bus.publish(FIELD.detection(1), _detection(1, 10 * NS_PER_MS))
    bus.publish(FIELD.detection(2), _detection(1, 11 * NS_PER_MS))        # key 2, camera 1
    bus.publish(FIELD.detection(1), msgspec.structs.replace(_detection(1, 12 * NS_PER_MS),
                                                            t_sent_ns=0))  # sent before capture
    bus.publish(TEAM.command(2), RobotCommand(t_ns=30 * NS_PER_MS, robot_id=2, vx_mps=0.5,
                                              vy_mps=0.0, omega_radps=0.0))
    bus.publish(TEAM.command(3), RobotCommand(t_ns=30 * NS_PER_MS, robot_id=2, vx_mps=0.5,
                                              vy_mps=0.0, omega_radps=0.0))  # key 3, robot 2
    bus.publish(TEAM.command(2), RobotCommand(t_ns=30 * NS_PER_MS, robot_id=2, vx_mps=400.0,
                                              vy_mps=0.0, omega_radps=0.0))  # no robot does
    bus.publish(TEAM.command(2), RobotCommand(t_ns=10**15, robot_id=2, vx_mps=0.1,
                                              vy_mps=0.0, omega_radps=0.0))  # far future
    bus.put(FIELD.detection(1), b"\x00\x01")
    bus.settle()
    node.tick(45 * NS_PER_MS)
    bus.settle()
    (_, world), = worlds.drain()
    assert world.t_ns == 45 * NS_PER_MS
    assert [(r.team, r.robot_id) for r in world.robots] == [("blue", 2)]
    counts = node.counts()
    assert counts["frame_key"] == counts["frame_time"] == 1
    assert counts["command_key"] == counts["commands_refused"] == counts["command_time"] == 1
    assert counts["frame_undecodable"] == 1
    assert counts["commands"] == 1 and counts["frames"] == 1


def test_a_tracker_tick_without_commands_leaves_them_to_take_commands(bus):
    """The lock-step stacks' order: the world goes out first, the commands the planner sent
    are queued after the packets, before the next fusion."""
    node = TrackerNode(bus, TEAM, field_keys=FIELD)
    bus.publish(FIELD.detection(1), _detection(1, 10 * NS_PER_MS))
    bus.publish(TEAM.command(2), RobotCommand(t_ns=30 * NS_PER_MS, robot_id=2, vx_mps=0.5,
                                              vy_mps=0.0, omega_radps=0.0))
    bus.settle()
    node.tick(20 * NS_PER_MS, commands=False)
    assert node.published == 1 and node.counts()["commands"] == 0
    node.take_commands(20 * NS_PER_MS)
    assert node.counts()["commands"] == 1
    node.take_commands(20 * NS_PER_MS)                      # each command once
    assert node.counts()["commands"] == 1


KEY_TAILS = st.one_of(st.integers(0, 20).map(str), st.text(
    alphabet=st.characters(categories=("L", "N")), min_size=1, max_size=6))
FLOATS = st.one_of(st.floats(allow_nan=False, allow_infinity=False),
                   st.sampled_from([1e308, -1e308, 5e-324, 0.0, math.pi]))


@st.composite
def detection_messages(draw):
    n = draw(st.integers(0, 3))
    robots = tuple(DetectedRobot(team=draw(st.sampled_from(["blue", "yellow"])),
                                 robot_id=draw(st.integers(0, 15)), x_m=draw(FLOATS),
                                 y_m=draw(FLOATS), theta_rad=draw(FLOATS),
                                 confidence=draw(st.floats(0, 1)),
                                 pixel_x=draw(FLOATS), pixel_y=draw(FLOATS)) for _ in range(n))
    balls = tuple(DetectedBall(x_m=draw(FLOATS), y_m=draw(FLOATS), z_m=draw(FLOATS),
                               confidence=draw(st.floats(0, 1)))
                  for _ in range(draw(st.integers(0, 2))))
    t = draw(st.integers(-(2**62), 2**62))
    return DetectionFrame(camera_id=draw(st.integers(0, 10**6)), frame_number=0,
                          t_capture_ns=t, t_sent_ns=draw(st.integers(-(2**62), 2**62)),
                          robots=robots, balls=balls)


@st.composite
def bus_events(draw):
    kind = draw(st.sampled_from(["detection", "command", "bytes"]))
    tail = draw(KEY_TAILS)
    if kind == "detection":
        return FIELD.detection(tail), codec.encode(draw(detection_messages()))
    if kind == "command":
        return TEAM.command(tail), codec.encode(RobotCommand(
            t_ns=draw(st.integers(-(2**62), 2**62)), robot_id=draw(st.integers(0, 15)),
            vx_mps=draw(FLOATS), vy_mps=draw(FLOATS), omega_radps=draw(FLOATS)))
    key = draw(st.sampled_from([FIELD.detection(tail), TEAM.command(tail)]))
    return key, draw(st.binary(max_size=64))


@pytest.fixture(scope="module")
def fuzz_node():
    """One bus and one real node for all examples (each example gets a fresh tracker)."""
    b = Bus(BusConfig(listen=(f"tcp/127.0.0.1:{free_port()}",)))
    node = TrackerNode(b, TEAM, field_keys=FIELD)
    worlds = b.queue(TEAM.world, None)
    yield b, node, worlds
    b.close()


@settings(max_examples=100, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(st.lists(bus_events(), min_size=1, max_size=12), st.integers(0, 2**40))
def test_fuzz_the_tracker_node_then_it_still_tracks(fuzz_node, events, now_ns):
    """Whatever arrives on its keys (any message, any bytes, non-ASCII ids, extreme floats,
    any time), the real node neither raises nor publishes a bad world, and afterwards tracks a
    robot as well as ever."""
    bus, node, worlds = fuzz_node
    node.tracker = Tracker(node.cfg)
    for key, payload in events:
        bus.put(key, payload)
    bus.settle()
    node.tick(now_ns)
    t = now_ns + NS_PER_S
    for k in range(8):
        bus.publish(FIELD.detection(7), _detection(7, t + k * NS_PER_S // 60, x=0.5 + 0.01 * k))
    bus.settle()
    node.tick(t + 7 * NS_PER_S // 60 + NS_PER_MS)
    bus.settle()
    published = [codec.decode(WorldState, p) for _, p in worlds.drain()]
    assert published  # all decode: every float finite, every field in range
    final = {(r.team, r.robot_id): r for r in published[-1].robots}[("blue", 2)]
    assert final.x_m == pytest.approx(0.57 + 0.6 * NS_PER_MS / NS_PER_S, abs=0.01)
    assert all(v >= 0 for v in node.counts().values())


# --- smallsize vision as a process -----------------------------------------------------------


@contextlib.contextmanager
def _vision_process(port: int, *args: str):
    """``smallsize vision ARGS`` connected to the test's bus on ``port``; killed if still up."""
    proc = subprocess.Popen([sys.executable, "-m", "host.cli", "vision", *args, "--set",
                             f'bus.connect=["tcp/127.0.0.1:{port}"]'],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _sigterm(proc: subprocess.Popen) -> str:
    """Stop with SIGTERM (within 5 s); its stderr."""
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=5)
    assert time.monotonic() - t0 < 5
    return err


def test_smallsize_vision_reads_a_folder_publishes_and_stops_on_sigterm(footage, tmp_path):
    folder = footage.write_folder(tmp_path / "imgs")
    calib = footage.write_calibration(tmp_path / "cal.toml")
    port = free_port()
    with Bus(BusConfig(listen=(f"tcp/127.0.0.1:{port}",))) as bus:
        got = bus.queue(FIELD.detection("*"), DetectionFrame)
        with _vision_process(port, "--source", "folder", "--path", str(folder), "--fps", "2",
                             "--calib", str(calib)) as proc:
            deadline = time.monotonic() + 30
            frames = []
            while len(frames) < 2 and time.monotonic() < deadline:
                frames += [f for _, f in got.drain()]
                time.sleep(0.05)
            assert len(frames) >= 2, proc.stderr.read() if proc.poll() is not None else ""
            err = _sigterm(proc)
    assert proc.returncode == 0, err
    assert "stopped (SIGTERM)" in err and "Traceback" not in err
    assert {(r.team, r.robot_id) for r in frames[0].robots} == {("blue", BLUE_ID),
                                                                ("yellow", YELLOW_ID)}
    # paced at 2 fps on the monotonic clock
    assert (frames[1].t_capture_ns - frames[0].t_capture_ns) == pytest.approx(NS_PER_S / 2,
                                                                               rel=0.01)


def test_smallsize_vision_bad_options_are_one_error_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "host.cli", "vision", "--source", "video",
                           "--set", f'bus.listen=["tcp/127.0.0.1:{free_port()}"]'],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1] == (
        "smallsize: error: vision.path: the video source needs a path (--path)")


# --- camera models from the bus, frame timing ------------------------------------------------


def _rig_geometry(grid=(2, 1)):
    from core.ssl_vision import geometry_of
    from sim.camera import overhead_rig
    rig = overhead_rig(field("B"), SimCameraConfig(grid=grid))
    return rig, geometry_of(field("B"), rig, source="test rig")


def test_bus_cameras_follow_the_geometry_and_keep_theirs_when_one_makes_no_camera(bus):
    from vision.node import BusCameras
    follow = BusCameras(bus, FIELD)
    assert not follow.poll() and follow.cameras is None
    rig, geom = _rig_geometry()

    def send(g) -> bool:
        bus.publish(FIELD.geometry, g)
        bus.settle()
        return follow.poll()

    assert send(geom)
    pts = np.array([[-2.0, -1.0, 0.15], [2.5, 1.0, 0.0]])
    assert sorted(follow.cameras) == [0, 1]
    for cam in rig:
        assert np.allclose(follow.cameras[cam.camera_id].field_to_image(pts),
                           cam.field_to_image(pts))
    assert not send(msgspec.structs.replace(geom, t_ns=5))      # the same rig again
    flat = msgspec.structs.replace(geom.cameras[0], q0=0.0, q1=0.0, q2=0.0, q3=0.0)
    twice = (geom.cameras[0], msgspec.structs.replace(geom.cameras[1], camera_id=0))
    for bad in ((), (flat,), twice):
        assert not send(msgspec.structs.replace(geom, cameras=bad))
    bus.put(FIELD.geometry, b"\x93not msgpack")
    bus.settle()
    assert not follow.poll()
    assert follow.rejects.counts == {"no_cameras": 1, "camera": 1, "camera_ids": 1}
    assert follow.decode_errors == 1 and sorted(follow.cameras) == [0, 1]
    _, four = _rig_geometry((2, 2))
    assert send(four) and sorted(follow.cameras) == [0, 1, 2, 3] and follow.updates == 2
    assert isinstance(four.cameras[0], CameraCalibration)


def test_a_bus_frame_source_returns_as_soon_as_a_frame_arrives(footage, bus):
    source = BusFrameSource(bus, FIELD)
    frame = _camera_frame(0, footage.frames[0], "bgr8")
    timer = threading.Timer(0.1, bus.publish, (FIELD.camera_frame(0), frame))
    t0 = time.monotonic()
    timer.start()
    try:
        got = source.read(timeout_s=3.0)
    finally:
        timer.join()
    assert len(got) == 1 and time.monotonic() - t0 < 1.5    # not the whole timeout
    t0 = time.monotonic()
    assert source.read(timeout_s=0.2) == [] and time.monotonic() - t0 >= 0.2


def test_a_vision_process_stamps_each_frame_sent_when_it_goes_out(footage, bus):
    cams = footage.calibration.cameras
    heights = ObjectHeights(robot_height_m=footage.calibration.robot_height_m,
                            ball_height_m=footage.calibration.ball_height_m)
    out = bus.queue(FIELD.detection("*"), DetectionFrame)
    sent = {}
    for name, clock in (("lock-step", None), ("clock", _StepClock(70 * NS_PER_MS))):
        node = VisionNode(bus, BusFrameSource(bus, FIELD), cams, heights, geometry=field("B"),
                          clock=clock)
        bus.publish(FIELD.camera_frame(0), _camera_frame(0, footage.frames[0], "bgr8",
                                                         t_ns=5 * NS_PER_MS))
        bus.settle()
        node.tick(40 * NS_PER_MS)     # the tick began at 40 ms; the clock reads 70 ms by then
        bus.settle()
        sent[name] = [f.t_sent_ns for _, f in out.drain()]
    assert sent == {"lock-step": [40 * NS_PER_MS], "clock": [70 * NS_PER_MS]}


class _StepClock:
    def __init__(self, t_ns: int) -> None:
        self.t_ns = t_ns

    def now_ns(self) -> int:
        return self.t_ns


def test_smallsize_vision_takes_its_cameras_from_the_bus_and_detects_frames_from_it(footage):
    from core.ssl_vision import geometry_of
    port = free_port()
    geom = geometry_of(field("B"), footage.calibration.cameras.values())
    frame = _camera_frame(0, footage.frames[0], "bgr8", t_ns=time.monotonic_ns())
    with Bus(BusConfig(listen=(f"tcp/127.0.0.1:{port}",))) as bus:
        got = bus.queue(FIELD.detection("*"), DetectionFrame)
        with _vision_process(port, "--calib", "bus") as proc:
            deadline = time.monotonic() + 30
            frames = []
            while not frames and time.monotonic() < deadline and proc.poll() is None:
                bus.publish(FIELD.geometry, geom)
                bus.publish(FIELD.camera_frame(0), frame)
                time.sleep(0.1)
                frames = [f for _, f in got.drain()]
            assert frames, proc.stderr.read() if proc.poll() is not None else "no detections"
            err = _sigterm(proc)
    assert proc.returncode == 0, err
    assert "waiting for the cameras' calibrations" in err and "cameras [0] from" in err
    assert {(r.team, r.robot_id) for r in frames[0].robots} == {("blue", BLUE_ID),
                                                                ("yellow", YELLOW_ID)}
    truth = footage.truths[0].robots
    for r in frames[0].robots:
        t = next(x for x in truth if (x.team, x.robot_id) == (r.team, r.robot_id))
        assert math.hypot(r.x_m - t.x_m, r.y_m - t.y_m) < 0.01


def test_smallsize_vision_waiting_for_the_bus_cameras_stops_on_sigterm():
    port = free_port()
    with Bus(BusConfig(listen=(f"tcp/127.0.0.1:{port}",))), \
            _vision_process(port, "--calib", "bus") as proc:
        deadline = time.monotonic() + 30
        while proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
            if port in remote_ports(proc.pid):
                break
        time.sleep(0.3)
        err = _sigterm(proc)
    assert proc.returncode == 0, err
    assert err.strip().splitlines()[-1] == (
        "smallsize vision: stopped (SIGTERM): 0 frames detected, rejected none, "
        "0 callback errors")


_finite = st.floats(allow_nan=False, allow_infinity=False)
_calibrations = st.builds(
    lambda cam_id, f, vals, size: CameraCalibration(camera_id=cam_id, focal_length=f, **dict(zip(
        ("principal_point_x", "principal_point_y", "distortion", "q0", "q1", "q2", "q3", "tx",
         "ty", "tz"), vals, strict=True)), pixel_image_width=size, pixel_image_height=size),
    st.integers(0, 3), st.floats(min_value=1e-300, max_value=1e300),
    st.lists(_finite, min_size=10, max_size=10), st.sampled_from([None, 48]))


@settings(max_examples=40, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cameras=st.lists(_calibrations, min_size=0, max_size=3))
def test_fuzz_bus_cameras_and_the_detector_on_them_then_the_rig_still_works(bus, cameras):
    from core.msgs import VisionGeometry
    from vision.node import BusCameras
    follow = BusCameras(bus, FIELD)
    _, good = _rig_geometry((1, 1))
    node = VisionNode(bus, BusFrameSource(bus, FIELD), {}, geometry=field("B"))
    bus.publish(FIELD.geometry, VisionGeometry(t_ns=1, field=good.field, cameras=tuple(cameras),
                                               source="fuzz ünïcode"))
    bus.settle()
    if follow.poll():            # a model that made a camera: detecting with it must not crash
        node.set_cameras(follow.cameras)
        for cam_id in follow.cameras:
            frame = _frame_of(cam_id, np.full((48, 48, 3), 90, np.uint8))
            node.detect(frame, 10)
    bus.publish(FIELD.geometry, good)
    bus.settle()
    assert follow.poll() and sorted(follow.cameras) == [0]


def _frame_of(cam: int, image: np.ndarray):
    from vision.sources import Frame
    return Frame(cam, 0, 5, image, "fuzz")
