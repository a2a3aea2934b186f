"""Camera calibration from field points and lines, colour profiles (files, learning), and the
``calibrate`` and ``bench vision`` commands."""

from __future__ import annotations

import contextlib
import io
import json
import math

import cv2
import numpy as np
import pytest
from other_renderer import OtherRenderer, tilted_camera

from core import patterns
from core.camera import CalibrationError, OpenCvCamera, load_calibration
from core.geometry import field
from core.msgs import SimTruth, TruthBall, TruthRobot
from host.cli import main
from sim.camera import CameraRenderer, SimCameraConfig, overhead_rig
from vision import calibration as cal
from vision.colour import CLASSES, ColourProfileError, load_profile, read_clicked_pixels
from vision.detector import Detector, DetectorConfig, ObjectHeights

GEOMETRY = field("B")
LISTED = np.array([[-4.5, -3.0, 0.0], [0.0, -3.0, 0.0], [0.0, 0.0, 0.0], [-3.5, -1.0, 0.0]])


def render_known_camera(width: int, height: int):
    cfg = SimCameraConfig(width_px=width, height_px=height)  # realistic: noise, blur, light
    true = overhead_rig(GEOMETRY, cfg)[0]
    robots = tuple(TruthRobot(team="blue", robot_id=i, x_m=x, y_m=y, theta_rad=0.3 * i,
                              vx_mps=0.0, vy_mps=0.0, omega_radps=0.0)
                   for i, (x, y) in enumerate([(-4.0, -2.9), (-1.5, -0.9), (-0.1, -2.0)]))
    truth = SimTruth(t_ns=0, robots=robots,
                     ball=TruthBall(x_m=-2.0, y_m=-2.0, z_m=0.0, vx_mps=0.0, vy_mps=0.0))
    image = CameraRenderer(true, GEOMETRY, cfg).render(truth, rng=np.random.default_rng(5)).image
    return true, image


def projection_rms(a, b, height_m: float = 0.0) -> float:
    """RMS distance (px) between two cameras' projections of field points over the view."""
    gx, gy = np.meshgrid(np.linspace(-4.9, 0.3, 53), np.linspace(-3.4, 0.3, 38))
    pts = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, height_m)])
    pa, pb = a.field_to_image(pts), b.field_to_image(pts)
    seen = a.contains(pa)
    assert seen.sum() > 1000
    return float(np.sqrt(np.mean(np.sum((pa - pb)[seen] ** 2, axis=1))))


@pytest.mark.parametrize(("width", "height"), [(780, 580), (1920, 1200)])
def test_four_points_and_the_lines_recover_the_camera(width, height):
    true, image = render_known_camera(width, height)
    clicked = true.field_to_image(LISTED) + np.random.default_rng(1).normal(0, 0.5, (4, 2))
    start = cal.fit_pose(LISTED, clicked, (width, height))
    assert projection_rms(true, start) > 2.0  # no distortion model yet: far off at the edges
    camera, report = cal.refine_on_lines(start, image, GEOMETRY, "ssl", points=(LISTED, clicked),
                                         height_m=4.0)
    truth_error = projection_rms(true, camera)
    assert truth_error <= 0.5
    # what the fit reports agrees with how far it really is
    assert report.rms_px <= 0.5 and abs(report.rms_px - truth_error) <= 0.2
    assert report.count > 150 and 0 < report.rms_mm < 3
    # with the height given, robot tops project right as well
    assert projection_rms(true, camera, 0.15) <= 0.5


def test_intrinsics_from_several_frames():
    true = OpenCvCamera(camera_id=2, camera_matrix=[[800, 0, 400], [0, 800, 300], [0, 0, 1]],
                        dist_coeffs=[-0.2, 0.05, 0.0, 0.0], rvec=[3.1, 0.05, 0.02],
                        tvec=[0.1, -0.2, 4.0], pixel_image_width=800, pixel_image_height=600)
    views = []
    rng = np.random.default_rng(2)
    for tilt in ([0.3, 0.0, 0.0], [0.0, 0.3, 0.0], [-0.2, -0.2, 0.1]):  # frames seen askew
        rot = cv2.Rodrigues(np.array(tilt))[0] @ true.rotation
        cam = OpenCvCamera(camera_id=2, camera_matrix=true.camera_matrix,
                           dist_coeffs=true.dist_coeffs, rvec=cv2.Rodrigues(rot)[0].ravel(),
                           tvec=true.translation_m)
        pts = np.column_stack([rng.uniform(-2.4, 2.4, 40), rng.uniform(-1.8, 1.8, 40),
                               np.zeros(40)])
        px = cam.field_to_image(pts)
        ok = (px[:, 0] > 0) & (px[:, 0] < 799) & (px[:, 1] > 0) & (px[:, 1] < 599)
        views.append((pts[ok], px[ok] + rng.normal(0, 0.2, (ok.sum(), 2))))
    fit = cal.fit_intrinsics(views, (800, 600), camera_id=2)
    assert fit.camera_matrix[0, 0] == pytest.approx(800, rel=0.01)
    assert fit.dist_coeffs[0] == pytest.approx(-0.2, abs=0.03)
    assert cal.point_report(fit, *views[0]).rms_px < 0.5


def test_point_file_errors_name_the_file_and_line(tmp_path):
    bad = tmp_path / "pts.txt"
    bad.write_text("# u v x y\n10, 20, 0, 0\n10, twenty, 0, 0\n")
    with pytest.raises(CalibrationError, match=r"pts.txt: line 3"):
        cal.read_points(bad)
    bad.write_text("10 20 0 0\n30 20 1 0\n30 40 1 1\n")
    with pytest.raises(CalibrationError, match=r"3 points; a pose needs at least 4"):
        cal.read_points(bad)


def test_calibrate_command_writes_a_calibration_that_loads(tmp_path):
    true, image = render_known_camera(780, 580)
    cv2.imwrite(str(tmp_path / "frame.png"), image)
    lines = [f"{u:.2f}, {v:.2f}, {x}, {y}" for (u, v), (x, y, _) in
             zip(true.field_to_image(LISTED), LISTED, strict=True)]
    (tmp_path / "points.txt").write_text("\n".join(lines) + "\n")
    out = tmp_path / "cal.toml"
    assert main(["calibrate", "camera", str(tmp_path / "frame.png"), "--points",
                 str(tmp_path / "points.txt"), "--out", str(out), "--camera-height-m", "4",
                 "--camera-id", "3", "--overlay", str(tmp_path / "check.png")]) == 0
    calib = load_calibration(out)
    assert list(calib.cameras) == [3]
    assert projection_rms(true, calib.cameras[3]) <= 0.5
    assert cv2.imread(str(tmp_path / "check.png")) is not None


def test_calibrate_command_bad_input_is_one_line(tmp_path, capsys):
    assert main(["calibrate", "camera", str(tmp_path / "none.png"), "--points", "x",
                 "--out", str(tmp_path / "c.toml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"smallsize: error: {tmp_path / 'none.png'}: not a readable image"]


# --- colour profiles ------------------------------------------------------------------------

def test_profile_errors_name_the_file_and_key(tmp_path):
    path = tmp_path / "p.toml"
    for text, key in [("[[classes.purple]]\nmin_bgr = [0, 0, 0]\nmax_bgr = [1, 1, 1]\n",
                       "unknown colour class 'purple'"),
                      ("[normalise]\ntile = [2, 2]\n[classes]\n", "normalise.tile"),
                      ("[[classes.blue]]\nmin_bgr = [0, 0, 300]\nmax_bgr = [1, 1, 1]\n",
                       "classes.blue"),
                      ("[[classes.blue]]\nmin_bgr = [9, 0, 0]\nmax_bgr = [1, 1, 1]\n",
                       "exceeds max_bgr")]:
        path.write_text(text)
        with pytest.raises(ColourProfileError, match=str(path)) as err:
            load_profile(path)
        assert key in str(err.value)
    with pytest.raises(ColourProfileError, match="no such colour profile"):
        load_profile(tmp_path / "missing.toml")
    assert set(load_profile().classes) == set(CLASSES)


PURPLE = (150, 55, 118)  # a pink that the default profile does not take for pink


def purple_scene(seed: int):
    cam = tilted_camera(4, (2.2, 1.5), (4.6, 3.4), 780, 580)
    heights = {"blue": 0.15, "yellow": 0.15}
    renderer = OtherRenderer(cam, heights, seed=seed, colours={"pink": PURPLE})
    rng = np.random.default_rng(seed)
    robots = []
    for i, (u, v) in enumerate([(150, 120), (400, 150), (620, 140), (200, 420), (450, 330),
                                (640, 430)]):
        x, y = cam.image_to_field([[u, v]], 0.15)[0]
        robots.append(TruthRobot(team=("blue", "yellow")[i % 2], robot_id=int(rng.integers(16)),
                                 x_m=float(x), y_m=float(y), theta_rad=float(rng.uniform(-3, 3)),
                                 vx_mps=0.0, vy_mps=0.0, omega_radps=0.0))
    truth = SimTruth(t_ns=0, robots=tuple(robots),
                     ball=TruthBall(x_m=3.5, y_m=2.5, z_m=0.0, vx_mps=0.0, vy_mps=0.0))
    return cam, heights, truth, renderer.render(truth)


def label_mask(cam, heights, truth, shape) -> np.ndarray:
    """Label image from the truth: each dot painted over with its class, as a user would."""
    mask = np.zeros(shape, np.uint8)
    for r in truth.robots:
        dots = patterns.dot_positions(r.x_m, r.y_m, r.theta_rad)[0]
        z = heights[r.team]
        px = cam.field_to_image(np.column_stack([dots, np.full(5, z)]))
        rim = cam.field_to_image([[dots[0, 0] + patterns.ID_DOT_DIAMETER_M / 2, dots[0, 1], z]])
        radius = round(0.7 * float(np.hypot(*(rim[0] - px[0]))))
        for (u, v), name in zip(px, (r.team, *patterns.pattern(r.robot_id)), strict=True):
            cv2.circle(mask, (round(u), round(v)), radius, CLASSES.index(name) + 1, -1)
    return mask


def reads_every_robot(profile) -> bool:
    """Whether ``profile`` reads every robot of a purple scene no sample came from."""
    cam, heights, truth, image = purple_scene(2)
    det = Detector(DetectorConfig(windows=False), camera=cam,
                   heights=ObjectHeights(heights, patterns.BALL_RADIUS_M), profile=profile)
    return sorted((r.team, r.robot_id) for r in det.detect(image, 0).robots) == sorted(
        (r.team, r.robot_id) for r in truth.robots)


def test_learned_profile_reads_colours_the_default_misses(tmp_path):
    cam, heights, truth, image = purple_scene(1)
    objects = ObjectHeights(heights, patterns.BALL_RADIUS_M)
    default = Detector(DetectorConfig(windows=False), camera=cam, heights=objects)
    has_pink = [r for r in truth.robots if "pink" in patterns.pattern(r.robot_id)]
    assert has_pink
    got = {(r.team, r.robot_id) for r in default.detect(image, 0).robots}
    assert not {(r.team, r.robot_id) for r in has_pink} <= got
    # label one frame, learn, and read another frame of other robots
    cv2.imwrite(str(tmp_path / "frame.png"), image)
    cv2.imwrite(str(tmp_path / "labels.png"), label_mask(cam, heights, truth, image.shape[:2]))
    out = tmp_path / "learned.toml"
    assert main(["calibrate", "colours", str(tmp_path / "frame.png"), "--mask",
                 str(tmp_path / "labels.png"), "--out", str(out)]) == 0
    assert not reads_every_robot(None)
    assert reads_every_robot(out)


def test_clicked_pixels_file_learns_too(tmp_path):
    cam, heights, truth, image = purple_scene(3)
    mask = label_mask(cam, heights, truth, image.shape[:2])
    v, u = np.nonzero(mask)
    rows = [f"{a}, {b}, {CLASSES[mask[b, a] - 1]}" for a, b in zip(u[::2], v[::2], strict=True)]
    (tmp_path / "clicks.txt").write_text("# u, v, class\n" + "\n".join(rows) + "\n")
    cv2.imwrite(str(tmp_path / "frame.png"), image)
    out = tmp_path / "clicked.toml"
    assert main(["calibrate", "colours", str(tmp_path / "frame.png"), "--clicks",
                 str(tmp_path / "clicks.txt"), "--radius", "0", "--out", str(out)]) == 0
    assert reads_every_robot(out)
    (tmp_path / "bad.txt").write_text("10, 20, purple\n")
    with pytest.raises(ColourProfileError, match=r"bad.txt: line 1"):
        read_clicked_pixels(tmp_path / "bad.txt")


# --- the benchmark command ------------------------------------------------------------------

def test_bench_vision_quick_prints_one_json_object():
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["bench", "vision", "--json", "--quick"]) == 0
    result = json.loads(buf.getvalue())
    for size in ("780x580", "1920x1200"):
        r = result[size]
        assert {"floor_ms", "full_ms", "windows_ms", "full_over_floor",
                "full_over_windows"} <= set(r)
        assert r["robots_found_full"] == 22 and r["robots_found_windows"] == 22
        assert math.isclose(r["full_over_floor"], r["full_ms"] / r["floor_ms"])
