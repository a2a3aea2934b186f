"""The detector on rendered frames of two independent renderers, on the league's real images, and
its filters, tracking windows and errors."""

from __future__ import annotations

import math

import cv2
import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from other_renderer import OtherRenderer, tilted_camera
from support import REFERENCE

from core import patterns
from core.geometry import field, wrap_angle
from core.msgs import DetectionFrame, SimTruth, TruthBall, TruthRobot
from sim.camera import CameraRenderer, SimCameraConfig, overhead_rig
from vision.detector import Detector, DetectorConfig, FrameError, ObjectHeights

GEOMETRY = field("B")
HEIGHTS = {"blue": 0.15, "yellow": 0.14}
OBJECTS = ObjectHeights(HEIGHTS, patterns.BALL_RADIUS_M)
FULL = DetectorConfig(windows=False)


def spread_scene(camera, n: int, seed: int) -> SimTruth:
    """``n`` robots of both teams (distinct ids) anywhere in the image, edges included, on the
    carpet and 0.2 m apart; the ball free on the carpet."""
    rng = np.random.default_rng(seed)
    w, h = camera.size_px
    ex, ey = GEOMETRY.outer_extent_m()
    ids = {"blue": list(range(16)), "yellow": list(range(16))}
    placed, robots = [], []
    for _ in range(5000):
        if len(robots) == n:
            break
        team = ("blue", "yellow")[len(robots) % 2]
        u, v = rng.uniform(-0.02 * w, 1.02 * w), rng.uniform(-0.02 * h, 1.02 * h)
        x, y = camera.image_to_field([[u, v]], HEIGHTS[team])[0]
        if abs(x) > ex - 0.1 or abs(y) > ey - 0.1 or any(
                math.hypot(x - a, y - b) < 0.2 for a, b in placed):
            continue
        placed.append((x, y))
        rid = ids[team].pop(int(rng.integers(len(ids[team]))))
        robots.append(TruthRobot(team=team, robot_id=rid, x_m=float(x), y_m=float(y),
                                 theta_rad=float(rng.uniform(-math.pi, math.pi)),
                                 vx_mps=0.0, vy_mps=0.0, omega_radps=0.0))
    while True:
        bx, by = camera.image_to_field([rng.uniform([0.05 * w, 0.05 * h],
                                                    [0.95 * w, 0.95 * h])], 0.0215)[0]
        if abs(bx) < ex - 0.1 and abs(by) < ey - 0.1 and all(
                math.hypot(bx - a, by - b) > 0.15 for a, b in placed):
            break
    return SimTruth(t_ns=0, robots=tuple(robots),
                    ball=TruthBall(x_m=float(bx), y_m=float(by), z_m=0.0, vx_mps=0.0, vy_mps=0.0))


def fully_visible(camera, robot: TruthRobot) -> bool:
    a = np.linspace(0, 2 * math.pi, 24, endpoint=False)
    rim = np.stack([robot.x_m + patterns.PATTERN_RADIUS_M * np.cos(a),
                    robot.y_m + patterns.PATTERN_RADIUS_M * np.sin(a),
                    np.full(24, HEIGHTS[robot.team])], 1)
    return bool(camera.contains(camera.field_to_image(rim)).all())


def sim_frames(width: int, height: int, frames: int):
    cfg = SimCameraConfig(width_px=width, height_px=height)  # realistic image defaults
    cam = overhead_rig(GEOMETRY, cfg)[3]
    renderer = CameraRenderer(cam, GEOMETRY, cfg, robot_height_m=HEIGHTS, seed=width)
    for k in range(frames):
        truth = spread_scene(cam, 24, 1000 * width + k)
        yield cam, truth, renderer.render(truth, rng=np.random.default_rng(k)).image


def other_frames(width: int, height: int, frames: int):
    cam = tilted_camera(1, (2.2, 1.5), (4.6, 3.4), width, height)
    renderer = OtherRenderer(cam, HEIGHTS, seed=width)
    for k in range(frames):
        truth = spread_scene(cam, 24, 7 * width + k)
        yield cam, truth, renderer.render(truth)


def score(frames) -> dict:
    """Misses of fully visible robots, extras, and the pose and ball errors over the frames."""
    out = {"missed": [], "extra": [], "pos": [], "heading": [], "ball": [], "balls": []}
    for cam, truth, image in frames:
        det = Detector(FULL, camera=cam, heights=OBJECTS, geometry=GEOMETRY)
        frame = det.detect(image, truth.t_ns)
        found = {(r.team, r.robot_id): r for r in frame.robots}
        for r in truth.robots:
            d = found.pop((r.team, r.robot_id), None)
            if d is None:
                if fully_visible(cam, r):
                    out["missed"].append((r.team, r.robot_id))
                continue
            err = math.hypot(d.x_m - r.x_m, d.y_m - r.y_m)
            if err > 0.05:
                out["extra"].append((r.team, r.robot_id, err))
                continue
            out["pos"].append(err)
            out["heading"].append(float(wrap_angle(d.theta_rad - r.theta_rad)))
        out["extra"] += list(found)
        out["balls"].append(len(frame.balls))
        if frame.balls:
            b = frame.balls[0]
            out["ball"].append(math.hypot(b.x_m - truth.ball.x_m, b.y_m - truth.ball.y_m))
    return out


def rms(values) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


@pytest.fixture(scope="module", params=[
    ("sim", 780, 580), ("sim", 1920, 1200), ("other", 780, 580), ("other", 1920, 1200)],
    ids=["sim-780x580", "sim-1920x1200", "other-780x580", "other-1920x1200"])
def scored(request):
    kind, w, h = request.param
    frames = sim_frames(w, h, 3) if kind == "sim" else other_frames(w, h, 2)
    return score(frames)


def test_every_fully_visible_robot_found_with_its_id_and_nothing_extra(scored):
    assert scored["missed"] == []
    assert scored["extra"] == []
    assert len(scored["pos"]) >= 30


def test_pose_accuracy(scored):
    assert rms(scored["pos"]) <= 0.002, f"position RMS {rms(scored['pos']) * 1e3:.2f} mm"
    assert math.degrees(rms(scored["heading"])) <= 1.0


def test_ball_accuracy_and_no_false_ball(scored):
    assert scored["balls"] == [1] * len(scored["balls"])
    assert rms(scored["ball"]) <= 0.003, f"ball RMS {rms(scored['ball']) * 1e3:.2f} mm"


# --- the league's real images ---------------------------------------------------------------

def read(name: str) -> np.ndarray:
    image = cv2.imread(str(REFERENCE / name), cv2.IMREAD_COLOR)
    assert image is not None, name
    return image


def test_pattern_sheet_cell_k_reads_id_k_in_pixel_mode():
    sheet = read("patterns/sslvision_standard2010_16.png")
    frame = Detector(FULL).detect(sheet, 0)
    cell = {(int(r.pixel_y // 200), int(r.pixel_x // 200)): r for r in frame.robots}
    assert len(frame.robots) == 16
    for k in range(16):
        r = cell[divmod(k, 4)]
        assert (r.team, r.robot_id) == ("blue", k)
        # the sheet draws every robot facing up: +90 deg in the top view of pixel mode
        assert abs(math.degrees(wrap_angle(r.theta_rad - math.pi / 2))) < 1.0
    assert frame.camera_id == 0
    assert frame.balls == ()


def test_real_frame_ball_at_its_pixel():
    frame = Detector(FULL).detect(read("frames/sslvision_ssl-field-2008.jpg"), 0)
    best = frame.balls[0]
    assert math.hypot(best.pixel_x - 487, best.pixel_y - 456) < 3


@pytest.mark.parametrize("step", range(1, 6))
def test_real_frames_yellow_robots_8_and_9(step):
    image = read(f"frames/sslvision_wiki_calibration_step{step}.png")
    frame = Detector(FULL).detect(image, 0)
    ids = sorted(r.robot_id for r in frame.robots if r.team == "yellow")
    assert 8 in ids and 9 in ids
    assert not [r for r in frame.robots if r.team == "blue"]


# --- robustness -----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def camera_and_renderer():
    cfg = SimCameraConfig()
    cam = overhead_rig(GEOMETRY, cfg)[0]
    return cam, CameraRenderer(cam, GEOMETRY, cfg, robot_height_m=HEIGHTS)


def robot_at(cam, team, rid, u, v, theta=0.4) -> TruthRobot:
    x, y = cam.image_to_field([[u, v]], HEIGHTS[team])[0]
    return TruthRobot(team=team, robot_id=rid, x_m=float(x), y_m=float(y), theta_rad=theta,
                      vx_mps=0.0, vy_mps=0.0, omega_radps=0.0)


def ball_at(cam, u, v) -> TruthBall:
    x, y = cam.image_to_field([[u, v]], patterns.BALL_RADIUS_M)[0]
    return TruthBall(x_m=float(x), y_m=float(y), z_m=0.0, vx_mps=0.0, vy_mps=0.0)


def dot_pixel(cam, robot: TruthRobot, slot: int) -> np.ndarray:
    dots = patterns.dot_positions(robot.x_m, robot.y_m, robot.theta_rad)[0]
    return cam.field_to_image([[*dots[slot], HEIGHTS[robot.team]]])[0]


def paint(image, centre_px, radius_px, bgr) -> np.ndarray:
    out = image.copy()
    cv2.circle(out, (round(centre_px[0] * 16), round(centre_px[1] * 16)), round(radius_px * 16),
               bgr, -1, cv2.LINE_AA, 4)
    return out


def test_missing_dot_read_from_the_slot_colour_or_from_the_track(camera_and_renderer):
    cam, renderer = camera_and_renderer
    robot = robot_at(cam, "blue", 5, 400, 300)
    truth = SimTruth(t_ns=0, robots=(robot,), ball=ball_at(cam, 100, 100))
    image = renderer.render(truth, rng=np.random.default_rng(0)).image
    fl = dot_pixel(cam, robot, 1)
    det = Detector(DetectorConfig(windows=False), camera=cam, heights=OBJECTS)
    first = det.detect(image, 0)
    assert [(r.team, r.robot_id) for r in first.robots] == [("blue", 5)]
    # a faded front-left dot: too small to be a blob, its colour still readable at the slot
    faded = paint(image, fl, 1.4, patterns.COLOURS_BGR[patterns.pattern(5)[0]])
    faded = paint(faded, fl, 2.6, patterns.COLOURS_BGR["dark"])
    faded = paint(faded, fl, 1.2, patterns.COLOURS_BGR[patterns.pattern(5)[0]])
    fresh = Detector(DetectorConfig(windows=False), camera=cam, heights=OBJECTS)
    got = fresh.detect(faded, 0).robots
    assert [(r.team, r.robot_id) for r in got] == [("blue", 5)]
    assert abs(wrap_angle(got[0].theta_rad - robot.theta_rad)) < math.radians(2)
    assert got[0].confidence < first.robots[0].confidence
    # the dot gone altogether: two ids fit; a fresh detector cannot tell, the tracking one can
    gone = paint(image, fl, 4.0, patterns.COLOURS_BGR["dark"])
    assert Detector(FULL, camera=cam, heights=OBJECTS).detect(gone, 0).robots == ()
    again = det.detect(gone, 16_000_000).robots
    assert [(r.team, r.robot_id) for r in again] == [("blue", 5)]
    assert math.hypot(again[0].x_m - robot.x_m, again[0].y_m - robot.y_m) < 0.003


def test_touching_robots_and_a_duplicate(camera_and_renderer):
    cam, renderer = camera_and_renderer
    a = robot_at(cam, "yellow", 3, 300, 300, 0.0)
    b = TruthRobot(team="blue", robot_id=12, x_m=a.x_m + 0.182, y_m=a.y_m, theta_rad=math.pi,
                   vx_mps=0.0, vy_mps=0.0, omega_radps=0.0)
    c = TruthRobot(team="blue", robot_id=7, x_m=a.x_m, y_m=a.y_m + 0.182, theta_rad=-2.0,
                   vx_mps=0.0, vy_mps=0.0, omega_radps=0.0)
    twin = robot_at(cam, "yellow", 3, 600, 200, 1.0)
    truth = SimTruth(t_ns=0, robots=(a, b, c, twin), ball=ball_at(cam, 100, 500))
    frame = Detector(FULL, camera=cam, heights=OBJECTS).detect(
        renderer.render(truth, rng=np.random.default_rng(1)).image, 0)
    got = sorted((r.team, r.robot_id) for r in frame.robots)
    assert got == [("blue", 7), ("blue", 12), ("yellow", 3)]  # one yellow 3, not two
    for r in frame.robots:
        if r.team == "blue":
            true = b if r.robot_id == 12 else c
            assert math.hypot(r.x_m - true.x_m, r.y_m - true.y_m) < 0.003


def test_ball_false_positive_filters(camera_and_renderer):
    cam, renderer = camera_and_renderer
    robot = robot_at(cam, "blue", 1, 400, 300)
    truth = SimTruth(t_ns=0, robots=(robot,), ball=ball_at(cam, 150, 450))
    image = renderer.render(truth, rng=np.random.default_rng(2)).image
    orange = patterns.COLOURS_BGR["orange"]
    # a field without boundary strips, so the camera sees floor beyond it
    bare = msgspec.structs.replace(GEOMETRY, boundary_m=0.0, boundary_behind_goal_m=0.0)
    det = Detector(FULL, camera=cam, heights=OBJECTS, geometry=bare)
    balls = det.detect(image, 0).balls
    assert len(balls) == 1
    real = balls[0]
    ball_px = np.array([real.pixel_x, real.pixel_y])
    scale = 1 / np.hypot(*(cam.image_to_field([ball_px + np.array([1.0, 0.0])], 0.0215)[0]
                           - cam.image_to_field([ball_px], 0.0215)[0]))
    r_px = patterns.BALL_RADIUS_M * scale
    # an orange mark on a robot's top, a ball-sized orange spot off the carpet, an orange area
    # far too large: none is a ball
    top = cam.field_to_image([[robot.x_m - 0.03, robot.y_m + 0.03, HEIGHTS["blue"]]])[0]
    marked = paint(image, top, r_px * 0.8, orange)
    off = cam.field_to_image([[-bare.half_length_m - 0.25, -1.0, 0.0215]])[0]
    assert cam.contains(off[None])[0]
    marked = paint(marked, off, r_px, orange)
    marked = paint(marked, (600, 450), r_px * 3, orange)
    got = det.detect(marked, 1).balls
    assert [(round(b.pixel_x, 2), round(b.pixel_y, 2)) for b in got] == [
        (round(real.pixel_x, 2), round(real.pixel_y, 2))]


def test_tracking_windows_give_the_full_scans_answer(camera_and_renderer):
    cam, renderer = camera_and_renderer
    rng = np.random.default_rng(3)
    robots = tuple(TruthRobot(team=t, robot_id=i, x_m=float(x), y_m=float(y),
                              theta_rad=float(th), vx_mps=float(vx), vy_mps=float(vy),
                              omega_radps=2.0)
                   for (t, i), (x, y), th, (vx, vy) in zip(
                       [("blue", 1), ("blue", 2), ("yellow", 4), ("yellow", 9)],
                       cam.image_to_field([[200, 150], [550, 180], [250, 420], [560, 400]],
                                          0.15),
                       rng.uniform(-3, 3, 4), rng.uniform(-1.5, 1.5, (4, 2)), strict=True))
    ball = TruthBall(x_m=float(cam.position_m[0]), y_m=float(cam.position_m[1]), z_m=0.0,
                     vx_mps=2.0, vy_mps=-1.0)
    truth = SimTruth(t_ns=0, robots=robots, ball=ball)
    full = Detector(FULL, camera=cam, heights=OBJECTS)
    windowed = Detector(DetectorConfig(full_scan_every=5), camera=cam, heights=OBJECTS)
    period = 16_666_667
    for k in range(10):
        image = renderer.render(truth, k * period, rng).image
        a, b = full.detect(image, k * period, k), windowed.detect(image, k * period, k)
        ra_, rb_ = (sorted(f.robots, key=lambda r: (r.team, r.robot_id)) for f in (a, b))
        assert [(r.team, r.robot_id) for r in ra_] == [(r.team, r.robot_id) for r in rb_]
        # a window is lit as the tile of its centre: the same blobs up to a pixel at tile seams
        for ra, rb in zip(ra_, rb_, strict=True):
            assert math.hypot(ra.x_m - rb.x_m, ra.y_m - rb.y_m) < 1e-3
        assert len(a.balls) == len(b.balls) == 1
    assert windowed.full_scans == 2 and windowed.window_scans == 8
    # a robot taken away is lost from its window: that frame is scanned whole at once
    before = windowed.full_scans
    gone = SimTruth(t_ns=0, robots=robots[1:], ball=ball)
    frame = windowed.detect(renderer.render(gone, 10 * period, rng).image, 10 * period, 10)
    assert windowed.full_scans == before + 1
    assert len(frame.robots) == 3


# --- errors and odd input -------------------------------------------------------------------

def test_frame_of_the_wrong_size_or_kind_names_the_camera(camera_and_renderer):
    cam, _ = camera_and_renderer
    det = Detector(camera=cam)
    with pytest.raises(FrameError, match=r"camera 0: frame is 640x480 but the calibration says "
                                         r"780x580"):
        det.detect(np.zeros((480, 640, 3), np.uint8), 0)
    with pytest.raises(FrameError, match="camera 0: expected an 8-bit BGR frame"):
        det.detect(np.zeros((580, 780), np.uint8), 0)


@settings(derandomize=True, max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(8, 120), st.integers(8, 120), st.integers(0, 2**32 - 1),
       st.sampled_from(["noise", "flat", "stripes"]))
def test_any_image_gives_a_valid_frame(w, h, seed, kind):
    rng = np.random.default_rng(seed)
    if kind == "noise":
        image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    elif kind == "flat":
        image = np.full((h, w, 3), rng.integers(0, 256, 3), np.uint8)
    else:
        image = np.zeros((h, w, 3), np.uint8)
        image[::2] = rng.integers(0, 256, 3)
    frame = Detector().detect(image, 5, 3)
    assert isinstance(frame, DetectionFrame)
    assert (frame.t_capture_ns, frame.frame_number, frame.camera_id) == (5, 3, 0)


def test_coarse_full_scan_finds_what_the_full_resolution_scan_finds():
    cam, _, image = next(sim_frames(1920, 1200, 1))
    fine = Detector(FULL, camera=cam, heights=OBJECTS, geometry=GEOMETRY).detect(image, 0)
    coarse = Detector(DetectorConfig(windows=False, scan_step_px=2), camera=cam,
                      heights=OBJECTS, geometry=GEOMETRY).detect(image, 0)
    assert len(fine.robots) >= 20
    assert sorted((r.team, r.robot_id) for r in coarse.robots) == sorted(
        (r.team, r.robot_id) for r in fine.robots)
    by_id = {(r.team, r.robot_id): r for r in fine.robots}
    for r in coarse.robots:
        f = by_id[(r.team, r.robot_id)]
        assert math.hypot(r.x_m - f.x_m, r.y_m - f.y_m) < 1e-3
    assert [(round(b.pixel_x), round(b.pixel_y)) for b in coarse.balls] == [
        (round(b.pixel_x), round(b.pixel_y)) for b in fine.balls]


@pytest.mark.parametrize(("item", "text"), [("full_scan_every=0", "full_scan_every"),
                                            ("ball_area_range=[3.0, 1.0]", "ball_area_range"),
                                            ("scan_step_px=9", "scan_step_px"),
                                            ("min_blob_px=-1", "min_blob_px")])
def test_detector_config_bounds_name_the_key(item, text):
    from core.config import ConfigError, load
    with pytest.raises(ConfigError, match=text):
        load(DetectorConfig, [], [item])


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.floats(-0.3, 0.3), st.floats(-0.6, 0.6), st.floats(-3.2, 3.2),
       st.floats(-2e-6, 2e-6), st.floats(-0.1, 0.4))
def test_compiled_ssl_projection_is_the_camera_models(tilt_x, tilt_y, yaw, distortion, height_m):
    """``vision.kernels.ssl_image_to_field`` (the detector's path for an ``SslCamera``) gives
    ``SslCamera.image_to_field``: same points, same NaN for rays that miss the plane (a camera
    tilted up to 0.6 rad sees the horizon in a wide image; k < 0 folds the outer pixels)."""
    from core.camera import SslCamera, matrix_to_quaternion
    from vision.jit import kernels

    rot = cv2.Rodrigues(np.array([math.pi + tilt_x, tilt_y, 0.0]))[0] @ cv2.Rodrigues(
        np.array([0.0, 0.0, yaw]))[0]
    t_mm = -rot @ np.array([0.3, -0.2, 4.0]) * 1000
    cam = SslCamera(camera_id=0, focal_length=300.0, principal_point_x=390.0,
                    principal_point_y=290.0, distortion=distortion,
                    **dict(zip(("q0", "q1", "q2", "q3"), matrix_to_quaternion(rot), strict=True)),
                    **dict(zip(("tx", "ty", "tz"), t_mm.tolist(), strict=True)))
    uv = np.random.default_rng(0).uniform(-400, 1200, (300, 2))
    want = cam.image_to_field(uv, height_m)
    got = kernels().ssl_image_to_field(uv, cam.focal_length, *cam.principal_point.tolist(),
                                       cam.distortion, cam.rotation, cam.position_m, height_m)
    assert np.array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
