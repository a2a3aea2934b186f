"""Camera models against real SSL-Vision calibrations, and the laws of projection/inversion."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support import REFERENCE

from core import camera as cm

REF = REFERENCE
SSL_KEYS = ("focal_length", "principal_point_x", "principal_point_y", "distortion",
            "q0", "q1", "q2", "q3", "tx", "ty", "tz")


def reference_cameras() -> list[dict]:
    return json.loads((REF / "calibration" / "extracted_camera_calibrations.json").read_text())


def ssl_camera(entry: dict, **changes) -> cm.SslCamera:
    params = {k: entry[k] for k in SSL_KEYS} | changes
    return cm.SslCamera(camera_id=entry["camera_index"], pixel_image_width=1920,
                        pixel_image_height=1080, **params)


def control_points(entry: dict) -> tuple[np.ndarray, np.ndarray]:
    field = np.array([[*p["field_mm"], 0.0] for p in entry["control_points"]]) / 1000.0
    pixels = np.array([p["image_px"] for p in entry["control_points"]])
    return field, pixels


def ssl_vision_radial_distortion(r_u: float, a: float) -> float:
    """ssl-vision's CameraParameters::radialDistortion (Cardano), the independent oracle."""
    if a <= 0:
        return r_u
    b = -9.0 * a * a * r_u + a * math.sqrt(a * (12.0 + 81.0 * a * r_u * r_u))
    b = -((-b) ** (1 / 3)) if b < 0 else b ** (1 / 3)
    return (2.0 / 3.0) ** (1 / 3) / b - b / ((2.0 * 3.0 * 3.0) ** (1 / 3) * a)


@pytest.mark.parametrize("index", range(3))
def test_reference_control_points_project_onto_their_clicks(index):
    entry = reference_cameras()[index]
    field, pixels = control_points(entry)
    err = np.hypot(*(ssl_camera(entry).field_to_image(field) - pixels).T)
    assert err.max() < 35.0, f"control point errors {err} px"


def test_wrong_quaternion_order_misses_by_hundreds():
    """The known-answer test discriminates: reading q0 as w instead of q3 fails it."""
    for entry in reference_cameras():
        field, pixels = control_points(entry)
        wrong = ssl_camera(entry, q0=entry["q3"], q1=entry["q0"], q2=entry["q1"], q3=entry["q2"])
        err = np.hypot(*(wrong.field_to_image(field) - pixels).T)
        assert not np.all(err < 100.0)


@pytest.mark.parametrize("index", range(3))
def test_reference_round_trip_image_field_image(index):
    cam = ssl_camera(reference_cameras()[index])
    u, v = np.meshgrid(np.linspace(0, 1919, 25), np.linspace(0, 1079, 15))
    px = np.stack([u.ravel(), v.ravel()], axis=1)
    for height in (0.0, 0.15):
        field = cam.image_to_field(px, height)
        back = cam.field_to_image(np.column_stack([field, np.full(len(field), height)]))
        np.testing.assert_allclose(back, px, atol=1e-6)


def test_reference_camera_sits_above_the_field():
    for entry in reference_cameras():
        pos = ssl_camera(entry).position_m
        assert 1.5 < pos[2] < 6.5  # SSL-Vision's tz range, mm -> m
        assert abs(pos[0]) < 3.5 and abs(pos[1]) < 2.5


def test_matches_ssl_vision_cardano_distortion():
    for k in (0.05, 0.28, 0.38, 1.7):
        for r_u in (0.0, 0.01, 0.3, 0.8, 1.5, 3.0):
            assert cm.distort_radius(r_u, k) == pytest.approx(
                ssl_vision_radial_distortion(r_u, k), abs=1e-9)


@settings(derandomize=True, max_examples=200, deadline=None)
@given(st.floats(-0.6, 2.0), st.floats(0.0, 1.0))
def test_distortion_inverts_both_ways(k, frac):
    # r_d on the monotone branch: for k < 0 below the fold at 1/sqrt(-3k), else up to 2.5.
    r_max = 0.999 / math.sqrt(-3 * k) if k < 0 else 2.5
    r_d = frac * r_max
    r_u = float(cm.undistort_radius(r_d, k))
    assert float(cm.distort_radius(r_u, k)) == pytest.approx(r_d, rel=1e-9, abs=1e-12)


def test_distortion_past_the_fold_is_nan():
    k = -0.3
    fold = 2.0 / (3.0 * math.sqrt(3.0 * -k))
    assert np.isnan(cm.distort_radius(fold * 1.01, k))
    assert np.isfinite(cm.distort_radius(fold * 0.99, k))


@settings(derandomize=True, max_examples=100, deadline=None)
@given(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
def test_quaternion_matrix_round_trip(a, b, c, d):
    n = math.sqrt(a * a + b * b + c * c + d * d)
    if n < 1e-3:
        return
    q = np.array([a, b, c, d]) / n
    rot = cm.quaternion_to_matrix(*q)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    back = np.array(cm.matrix_to_quaternion(rot))
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-9


@pytest.mark.parametrize("scale", [1.7976931348623157e308, 1e-300, 2.0**-1070])
def test_quaternions_at_the_float_limits_are_normalised_not_an_overflow(scale):
    # a geometry packet may carry any float: q**2 overflowed (OverflowError) or underflowed
    rot = cm.quaternion_to_matrix(0.5 * scale, -0.5 * scale, 0.5 * scale, 0.5 * scale)
    np.testing.assert_allclose(rot, cm.quaternion_to_matrix(0.5, -0.5, 0.5, 0.5), atol=1e-12)


@settings(derandomize=True, max_examples=60, deadline=None)
@given(st.floats(-2, 2), st.floats(-1.5, 1.5), st.floats(3.0, 5.0), st.floats(0.0, 0.4),
       st.floats(-3.2, 3.2), st.floats(0.0, 0.2))
def test_overhead_camera_laws(x, y, z, k, yaw, h):
    cam = cm.overhead_camera(3, (x, y, z), (4.0, 3.0), 780, 580, distortion=k, yaw_rad=yaw)
    np.testing.assert_allclose(cam.position_m, (x, y, z), atol=1e-9)
    below = cam.field_to_image([[x, y, h]])[0]
    np.testing.assert_allclose(below, cam.principal_point, atol=1e-9)
    # The view rectangle fits the image and touches its border.
    c, s = math.cos(yaw), math.sin(yaw)
    t = np.linspace(-1, 1, 41)
    edge = np.concatenate([np.stack([np.full_like(t, e), t], 1) for e in (-1, 1)]
                          + [np.stack([t, np.full_like(t, e)], 1) for e in (-1, 1)])
    local = edge * (2.0, 1.5)
    world = np.column_stack([x + c * local[:, 0] + s * local[:, 1],
                             y + s * local[:, 0] - c * local[:, 1], np.zeros(len(local))])
    px = cam.field_to_image(world)
    assert cam.contains(px, margin_px=-1e-6).all()
    assert not cam.contains(px, margin_px=0.51).all()
    # Round trip at height h.
    back = cam.image_to_field(px, 0.0)
    np.testing.assert_allclose(back, world[:, :2], atol=1e-8)


def test_overhead_axes_are_a_top_view():
    cam = cm.overhead_camera(0, (0.0, 0.0, 4.0), (4.0, 3.0), 780, 580)
    p = cam.field_to_image([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    assert p[1, 0] > p[0, 0] and p[1, 1] == pytest.approx(p[0, 1])
    assert p[2, 1] < p[0, 1] and p[2, 0] == pytest.approx(p[0, 0])


def test_point_behind_camera_is_nan_and_ray_away_from_plane_is_nan():
    cam = cm.overhead_camera(0, (0.0, 0.0, 4.0), (4.0, 3.0), 780, 580)
    assert np.isnan(cam.field_to_image([[0.0, 0.0, 5.0]])).all()
    assert np.isnan(cam.image_to_field([[390.0, 290.0]], 4.5)).all()


def opencv_camera(k1: float = -0.2) -> cm.OpenCvCamera:
    ssl = cm.overhead_camera(1, (0.5, -0.3, 4.0), (4.0, 3.0), 780, 580, yaw_rad=0.3)
    rvec, _ = cv2.Rodrigues(ssl.rotation)
    k = np.array([[ssl.focal_length, 0, ssl.principal_point[0]],
                  [0, ssl.focal_length, ssl.principal_point[1]], [0, 0, 1]])
    return cm.OpenCvCamera(camera_id=1, camera_matrix=k, dist_coeffs=[k1, 0.03, 1e-4, -2e-4, 0],
                           rvec=rvec.ravel(), tvec=ssl.translation_m, pixel_image_width=780,
                           pixel_image_height=580)


def test_opencv_model_matches_project_points_and_round_trips():
    cam = opencv_camera()
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(-1.2, 2.2, 200), rng.uniform(-1.6, 1.0, 200),
                           rng.uniform(0, 0.2, 200)])
    direct, _ = cv2.projectPoints(pts, cam.rvec, cam.translation_m, cam.camera_matrix,
                                  cam.dist_coeffs)
    px = cam.field_to_image(pts)
    np.testing.assert_allclose(px, direct.reshape(-1, 2), atol=1e-9)
    back = cam.image_to_field(px, pts[:, 2])
    np.testing.assert_allclose(back, pts[:, :2], atol=1e-7)


def test_opencv_without_distortion_equals_ssl_without_distortion():
    ssl = cm.overhead_camera(1, (0.5, -0.3, 4.0), (4.0, 3.0), 780, 580, yaw_rad=0.3)
    cv = opencv_camera(k1=0.0)
    cv.dist_coeffs[:] = 0.0
    pts = np.array([[0.1, 0.2, 0.0], [1.5, -1.0, 0.15], [-1.0, 0.4, 0.02]])
    np.testing.assert_allclose(cv.field_to_image(pts), ssl.field_to_image(pts), atol=1e-9)


# --- calibration files ------------------------------------------------------------------------

def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "calib.toml"
    path.write_text(text)
    return path


def reference_toml() -> str:
    entry = reference_cameras()[0]
    body = "\n".join(f"{k} = {entry[k]!r}" for k in SSL_KEYS)
    return ("ball_height_mm = 30.0\n[robot_height_mm]\nblue = 140.0\nyellow = 150.0\n"
            f"[[camera]]\ncamera_id = 0\n{body}\npixel_image_width = 1920\n"
            "pixel_image_height = 1080\n"
            "[[camera]]\ncamera_id = 1\ncamera_matrix = [[800.0, 0.0, 390.0], [0.0, 800.0, 290.0],"
            " [0.0, 0.0, 1.0]]\ndist_coeffs = [-0.1, 0.01, 0.0, 0.0]\nrvec = [3.14159, 0.0, 0.0]\n"
            "tvec = [0.0, 0.0, 4.0]\n")


def test_load_calibration_both_models(tmp_path):
    calib = cm.load_calibration(write(tmp_path, reference_toml()))
    assert calib.robot_height_m == {"blue": 0.14, "yellow": 0.15}
    assert calib.ball_height_m == pytest.approx(0.03)
    assert isinstance(calib.cameras[0], cm.SslCamera)
    assert isinstance(calib.cameras[1], cm.OpenCvCamera)
    field, pixels = control_points(reference_cameras()[0])
    err = np.hypot(*(calib.cameras[0].field_to_image(field) - pixels).T)
    assert err.max() < 35.0


def test_calibration_toml_round_trip(tmp_path):
    calib = cm.load_calibration(write(tmp_path, reference_toml()))
    again = cm.load_calibration(write(tmp_path, cm.calibration_toml(calib)))
    assert again.robot_height_m == calib.robot_height_m
    assert again.ball_height_m == calib.ball_height_m
    pts = np.array([[0.1, 0.2, 0.0], [-1.0, 1.0, 0.15]])
    for cam_id, cam in calib.cameras.items():
        np.testing.assert_allclose(again.cameras[cam_id].field_to_image(pts),
                                   cam.field_to_image(pts), atol=1e-6)


@pytest.mark.parametrize(("mutate", "key"), [
    (lambda t: t.replace("focal_length", "focal_lenght"), "focal_lenght"),
    (lambda t: t.replace("ball_height_mm", "ball_height"), "ball_height"),
    (lambda t: t.replace("yellow = 150.0", "yellow = 150.0\ngreen = 1.0"), "robot_height_mm.green"),
    (lambda t: t.replace("tz = 2604.0", "tz = 'high'"), "camera[0].tz"),
    (lambda t: t.replace("q3 = 0.074525\n", ""), "q3"),
    (lambda t: t.replace("rvec = [3.14159, 0.0, 0.0]", "rvec = [3.1, 0.0]"), "rvec"),
    (lambda t: t.replace("camera_id = 1", "camera_id = 0"), "camera_id"),
    (lambda t: t.replace("dist_coeffs", "focal_length = 3.0\ndist_coeffs"), "mixes"),
])
def test_calibration_errors_name_file_and_key(tmp_path, mutate, key):
    path = write(tmp_path, mutate(reference_toml()))
    with pytest.raises(cm.CalibrationError) as info:
        cm.load_calibration(path)
    assert str(path) in str(info.value) and key in str(info.value)


def test_missing_calibration_file(tmp_path):
    with pytest.raises(cm.CalibrationError, match="no such file"):
        cm.load_calibration(tmp_path / "nope.toml")


def test_camera_from_an_ssl_vision_geometry_packet():
    """The calibration in the official geometry vector builds a camera that hits camera 0's
    hand-clicked control points like the extracted calibration does; a bad key is named."""
    vector = json.loads((REF / "vectors" / "vision_geometry.json").read_text())
    calib = vector["fields"]["geometry"]["calib"][0]
    camera = cm.camera_from_mapping(calib, "vision_geometry.bin")
    field, pixels = control_points(reference_cameras()[0])
    err = np.hypot(*(camera.field_to_image(field) - pixels).T)
    assert err.max() < 35.0, f"control point errors {err} px"
    with pytest.raises(cm.CalibrationError, match=r"vision_geometry\.bin: key 'focal_length'"):
        cm.camera_from_mapping(calib | {"focal_length": "long"}, "vision_geometry.bin")
