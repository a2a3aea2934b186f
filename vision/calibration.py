"""Camera calibration: pose from a few field points, intrinsics from many, refinement on the lines.

1. ``fit_pose``: at least 4 field points with their pixels (clicked, or listed in a file) and
   intrinsics that are given or assumed. Assumed intrinsics are the principal point at the image
   centre, square pixels, no distortion, and the focal length that makes the points' homography
   a rotation (Zhang's two constraints of one planar view); then ``cv2.solvePnP``.
2. ``fit_intrinsics``: with more points, or several frames, ``cv2.calibrateCamera`` fits focal
   length, principal point and distortion too.
3. ``refine_on_lines``: every parameter of the chosen model (OpenCV: fx, fy, cx, cy, k1, k2, p1,
   p2, rvec, tvec; SSL-Vision: focal length, principal point, distortion, rotation, translation)
   is refined on the field lines seen in the image. Each field line and the centre circle is
   sampled every few centimetres; at each sample's projection the image is searched along the
   projected normal for the white line's centre (peak of min(B, G, R), sub-pixel by a parabola);
   the residual is that peak's distance to the projected line, in pixels. Damped Gauss-Newton
   (numeric Jacobian) minimises them, with robust (Huber) weights, searching again with a
   narrower window as the fit converges.

Errors are reported in pixels (RMS over the points or line samples) and in mm (each residual
divided by the image scale on the field there).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from core.camera import (
    CalibrationError,
    CameraModel,
    OpenCvCamera,
    SslCamera,
    matrix_to_quaternion,
)
from core.geometry import FieldGeometry


@dataclass(frozen=True)
class FitReport:
    """How well a camera fits what it was fitted to: RMS residual in px and mm, and how many."""

    rms_px: float
    rms_mm: float
    count: int


def read_points(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Field points and their pixels from a text file of lines ``u, v, x_m, y_m[, z_m]``.

    ``#`` starts a comment. Returns (field (N, 3) m, pixels (N, 2)).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (FileNotFoundError, IsADirectoryError):
        raise CalibrationError(f"{path}: no such point file") from None
    field, pixels = [], []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise CalibrationError(f"{path}: line {n}: expected numbers 'u, v, x_m, y_m[, z_m]',"
                                   f" got {line!r}") from None
        if len(values) not in (4, 5) or not all(math.isfinite(v) for v in values):
            raise CalibrationError(f"{path}: line {n}: expected 'u, v, x_m, y_m[, z_m]', "
                                   f"got {line!r}")
        pixels.append(values[:2])
        field.append(values[2:] + [0.0] * (5 - len(values)))
    if len(field) < 4:
        raise CalibrationError(f"{path}: {len(field)} points; a pose needs at least 4")
    return np.array(field), np.array(pixels)


def _as_field(points_m) -> np.ndarray:
    pts = np.asarray(points_m, float)
    if pts.ndim == 2 and pts.shape[1] == 2:
        pts = np.column_stack([pts, np.zeros(len(pts))])
    return pts


def assumed_intrinsics(field_m, pixels, size_px: tuple[int, int]) -> np.ndarray:
    """Camera matrix with the principal point at the image centre and the focal length from the
    homography of coplanar points (or a 60 degree view when the points cannot tell)."""
    w, h = size_px
    cx, cy = (w - 1) / 2, (h - 1) / 2
    fallback = np.array([[w / (2 * math.tan(math.radians(30))), 0, cx],
                         [0, w / (2 * math.tan(math.radians(30))), cy], [0, 0, 1.0]])
    pts = _as_field(field_m)
    if np.ptp(pts[:, 2]) > 1e-9:
        return fallback
    hom, _ = cv2.findHomography(pts[:, :2], np.asarray(pixels, float) - (cx, cy), 0)
    if hom is None:
        return fallback
    h1, h2 = hom[:, 0], hom[:, 1]
    # r1.r2 = 0 and |r1| = |r2| with K = diag(f, f, 1)
    f2 = []
    den = h1[2] * h2[2]
    if abs(den) > 1e-12:
        f2.append(-(h1[0] * h2[0] + h1[1] * h2[1]) / den)
    den = h1[2] ** 2 - h2[2] ** 2
    if abs(den) > 1e-12:
        f2.append(-(h1[0] ** 2 + h1[1] ** 2 - h2[0] ** 2 - h2[1] ** 2) / den)
    f2 = [v for v in f2 if v > 0]
    if not f2:
        return fallback
    f = math.sqrt(float(np.median(f2)))
    return np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])


def fit_pose(field_m, pixels, size_px: tuple[int, int], camera_matrix=None, dist_coeffs=None,
             camera_id: int = 0) -> OpenCvCamera:
    """The camera's pose from >= 4 field points (m) and their pixels, intrinsics given or
    assumed (``assumed_intrinsics``)."""
    pts = _as_field(field_m)
    px = np.asarray(pixels, float).reshape(-1, 2)
    if len(pts) < 4 or len(pts) != len(px):
        raise CalibrationError(f"camera {camera_id}: a pose needs at least 4 field points with "
                               f"their pixels, got {len(pts)} and {len(px)}")
    matrix = (assumed_intrinsics(pts, px, size_px) if camera_matrix is None
              else np.asarray(camera_matrix, float))
    dist = np.zeros(4) if dist_coeffs is None else np.asarray(dist_coeffs, float)
    planar = np.ptp(pts[:, 2]) < 1e-9
    flag = cv2.SOLVEPNP_IPPE if planar else cv2.SOLVEPNP_ITERATIVE
    ok, rvec, tvec = cv2.solvePnP(pts, px, matrix, dist, flags=flag)
    if not ok:
        raise CalibrationError(f"camera {camera_id}: solvePnP found no pose for these points")
    rvec, tvec = cv2.solvePnPRefineLM(pts, px, matrix, dist, rvec, tvec)
    return OpenCvCamera(camera_id=camera_id, camera_matrix=matrix, dist_coeffs=dist,
                        rvec=rvec.ravel(), tvec=tvec.ravel(), pixel_image_width=size_px[0],
                        pixel_image_height=size_px[1])


def fit_intrinsics(views: Sequence[tuple[np.ndarray, np.ndarray]], size_px: tuple[int, int],
                   camera_id: int = 0, view: int = 0) -> OpenCvCamera:
    """Focal length, principal point, k1 k2 p1 p2 and the pose of ``view`` from several sets of
    (field points, pixels), each of one frame (``cv2.calibrateCamera``)."""
    obj = [_as_field(f).astype(np.float32) for f, _ in views]
    img = [np.asarray(p, np.float32).reshape(-1, 1, 2) for _, p in views]
    if sum(len(o) for o in obj) < 8:
        raise CalibrationError(f"camera {camera_id}: intrinsics need at least 8 points")
    guess = assumed_intrinsics(obj[0], img[0].reshape(-1, 2), size_px)
    flags = cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K3 | cv2.CALIB_FIX_ASPECT_RATIO
    if len(views) == 1:
        flags |= cv2.CALIB_FIX_PRINCIPAL_POINT | cv2.CALIB_ZERO_TANGENT_DIST
    _, matrix, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, size_px, guess, np.zeros(5),
                                                        flags=flags)
    return OpenCvCamera(camera_id=camera_id, camera_matrix=matrix, dist_coeffs=dist.ravel()[:4],
                        rvec=rvecs[view].ravel(), tvec=tvecs[view].ravel(),
                        pixel_image_width=size_px[0], pixel_image_height=size_px[1])


def point_report(camera: CameraModel, field_m, pixels) -> FitReport:
    """RMS distance between the points' projections and their pixels (px), and in mm on the
    field (each pixel error divided by the local scale)."""
    pts = _as_field(field_m)
    px = np.asarray(pixels, float).reshape(-1, 2)
    err = np.hypot(*(camera.field_to_image(pts) - px).T)
    scale = px_per_m(camera, pts)
    return FitReport(rms_px=float(np.sqrt(np.mean(err**2))),
                     rms_mm=float(np.sqrt(np.mean((err / scale * 1000) ** 2))), count=len(pts))


def px_per_m(camera: CameraModel, pts: np.ndarray) -> np.ndarray:
    """The camera's local image scale at field points (N, 3): px per m, the geometric mean of
    both floor axes (square root of the projection's Jacobian determinant)."""
    d = 0.01
    p0 = camera.field_to_image(pts)
    px = camera.field_to_image(pts + np.array([d, 0.0, 0.0]))
    py = camera.field_to_image(pts + np.array([0.0, d, 0.0]))
    jx, jy = (px - p0) / d, (py - p0) / d
    return np.sqrt(np.abs(jx[:, 0] * jy[:, 1] - jx[:, 1] * jy[:, 0]))


# --- field lines ------------------------------------------------------------------------------

def line_samples(geometry: FieldGeometry, step_m: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 2) along every field line and the centre circle, and their unit tangents."""
    pts, tangents = [], []
    for _, p0, p1 in geometry.line_segments():
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        length = float(np.hypot(*(p1 - p0)))
        n = max(2, int(length / step_m))
        t = (np.arange(n) + 0.5) / n
        pts.append(p0 + t[:, None] * (p1 - p0))
        tangents.append(np.repeat(((p1 - p0) / length)[None], n, axis=0))
    r = geometry.center_circle_radius_m
    n = max(16, int(2 * math.pi * r / step_m))
    a = np.arange(n) * 2 * math.pi / n
    pts.append(np.stack([r * np.cos(a), r * np.sin(a)], 1))
    tangents.append(np.stack([-np.sin(a), np.cos(a)], 1))
    return np.concatenate(pts), np.concatenate(tangents)


def _whiteness(image_bgr: np.ndarray) -> np.ndarray:
    """min(B, G, R) minus its local median: high on white lines, ~0 on the carpet."""
    low = image_bgr.min(axis=2).astype(np.float32)
    background = cv2.blur(cv2.medianBlur(low.astype(np.uint8), 5), (31, 31)).astype(np.float32)
    return low - background


def _project_local(camera: CameraModel, pts: np.ndarray, tangents: np.ndarray, d: float = 0.02):
    """Pixels of points and their image-space unit tangents and normals (via +-d m)."""
    z = np.zeros((len(pts), 1))
    a = camera.field_to_image(np.hstack([pts - tangents * d, z]))
    b = camera.field_to_image(np.hstack([pts + tangents * d, z]))
    c = camera.field_to_image(np.hstack([pts, z]))
    t = b - a
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return c, t, np.stack([-t[:, 1], t[:, 0]], 1)


def find_line_points(camera: CameraModel, white: np.ndarray, pts: np.ndarray,
                     tangents: np.ndarray, reach_px: float, min_contrast: float = 25.0):
    """Where the white line is, searched along the projected normal of each field sample.

    Returns (index of the sample, pixel of the line centre) for the samples with a clear peak.
    """
    h, w = white.shape
    c, _, nrm = _project_local(camera, pts, tangents)
    inside = np.isfinite(c).all(1) & (c[:, 0] > reach_px + 1) & (c[:, 0] < w - reach_px - 2) \
        & (c[:, 1] > reach_px + 1) & (c[:, 1] < h - reach_px - 2)
    idx = np.nonzero(inside)[0]
    if len(idx) == 0:
        return idx, np.zeros((0, 2))
    offs = np.arange(-math.ceil(reach_px), math.ceil(reach_px) + 1, dtype=np.float32)
    grid = c[idx, None, :] + offs[None, :, None] * nrm[idx, None, :]
    prof = cv2.remap(white, grid[..., 0].astype(np.float32), grid[..., 1].astype(np.float32),
                     cv2.INTER_LINEAR)
    k = prof.argmax(axis=1)
    rows = np.arange(len(idx))
    peak = prof[rows, k]
    ok = (peak >= min_contrast) & (k > 0) & (k < len(offs) - 1)
    km, kp = np.maximum(k - 1, 0), np.minimum(k + 1, len(offs) - 1)
    y0, y1, y2 = prof[rows, km], peak, prof[rows, kp]
    den = y0 - 2 * y1 + y2
    frac = np.where(np.abs(den) > 1e-6, 0.5 * (y0 - y2) / np.where(den == 0, 1, den), 0.0)
    where = offs[k] + np.clip(frac, -0.5, 0.5)
    found = c[idx] + where[:, None] * nrm[idx]
    return idx[ok], found[ok]


# --- parameterised models -------------------------------------------------------------------

def _params(camera: CameraModel, model: str) -> np.ndarray:
    rvec = cv2.Rodrigues(camera.rotation)[0].ravel()
    if model == "ssl":
        if isinstance(camera, SslCamera):
            f, (cx, cy), k = camera.focal_length, camera.principal_point, camera.distortion
        else:
            m = camera.camera_matrix
            f, cx, cy, k = (m[0, 0] + m[1, 1]) / 2, m[0, 2], m[1, 2], 0.0
            if len(camera.dist_coeffs):
                k = -float(camera.dist_coeffs[0])  # r_u = r_d (1 + k r_d^2): about -k1
        return np.array([f, cx, cy, k, *rvec, *camera.translation_m])
    if isinstance(camera, OpenCvCamera):
        m, dist = camera.camera_matrix, np.zeros(4)
        dist[:min(4, len(camera.dist_coeffs))] = camera.dist_coeffs[:4]
        fx, fy, cx, cy = m[0, 0], m[1, 1], m[0, 2], m[1, 2]
    else:
        fx = fy = camera.focal_length
        cx, cy = camera.principal_point
        dist = np.array([-camera.distortion, 0.0, 0.0, 0.0])
    return np.array([fx, fy, cx, cy, *dist, *rvec, *camera.translation_m])


def _camera(p: np.ndarray, model: str, like: CameraModel) -> CameraModel:
    size = {"pixel_image_width": like.width_px, "pixel_image_height": like.height_px}
    if model == "ssl":
        rot = cv2.Rodrigues(p[4:7])[0]
        q = matrix_to_quaternion(rot)
        tx, ty, tz = (p[7:10] * 1000.0).tolist()
        return SslCamera(camera_id=like.camera_id, focal_length=float(p[0]),
                         principal_point_x=float(p[1]), principal_point_y=float(p[2]),
                         distortion=float(p[3]), q0=q[0], q1=q[1], q2=q[2], q3=q[3],
                         tx=tx, ty=ty, tz=tz, **size)
    matrix = np.array([[p[0], 0, p[2]], [0, p[1], p[3]], [0, 0, 1.0]])
    return OpenCvCamera(camera_id=like.camera_id, camera_matrix=matrix, dist_coeffs=p[4:8],
                        rvec=p[8:11], tvec=p[11:14], **size)


def _line_residuals(camera: CameraModel, pts, tangents, found) -> np.ndarray:
    """Signed distances (px) of found line pixels to the locally projected field line."""
    c, _, nrm = _project_local(camera, pts, tangents)
    return ((found - c) * nrm).sum(axis=1)


def refine_on_lines(camera: CameraModel, image_bgr: np.ndarray, geometry: FieldGeometry,
                    model: str = "ssl", points=None, iterations: int = 8,
                    reaches_px: Sequence[float] = (14.0, 6.0, 3.0), step_m: float = 0.08,
                    height_m: float | None = None) -> tuple[CameraModel, FitReport]:
    """Every parameter of ``model`` ("ssl" or "opencv") refined on the field lines in the image.

    ``points`` = (field (N, 3), pixels (N, 2)) keeps the given points in the fit as well
    (weighted like 10 line samples each). Lines on the floor alone hardly tell the focal length
    from the distance of a camera looking straight down (only their ratio shows), but objects
    above the floor need both: ``height_m``, the camera's measured height above the field (as
    SSL-Vision asks for), pins it. Returns the camera and the line fit's report.
    """
    if model not in ("ssl", "opencv"):
        raise CalibrationError(f"camera {camera.camera_id}: model must be 'ssl' or 'opencv', "
                               f"got {model!r}")
    h, w = image_bgr.shape[:2]
    if camera.width_px and (camera.width_px, camera.height_px) != (w, h):
        raise CalibrationError(f"camera {camera.camera_id}: image is {w}x{h}, the camera "
                               f"{camera.width_px}x{camera.height_px}")
    white = _whiteness(image_bgr)
    samples, tangents = line_samples(geometry, step_m)
    p = _params(camera, model)
    scale = np.maximum(np.abs(p), 1.0) * 1e-6
    cam = _camera(p, model, camera)
    if points is not None:
        fpts, fpx = _as_field(points[0]), np.asarray(points[1], float)
    idx = np.zeros(0, int)
    for reach in reaches_px:
        idx, found = find_line_points(cam, white, samples, tangents, reach)
        if len(idx) < len(p) * 3:
            raise CalibrationError(f"camera {camera.camera_id}: only {len(idx)} line points "
                                   f"found near the projected field lines; the start is too "
                                   f"far off or the lines are not visible")
        sp, st = samples[idx], tangents[idx]

        def residuals(q, sp=sp, st=st, found=found):
            c = _camera(q, model, camera)
            r = _line_residuals(c, sp, st, found)
            if points is not None:
                r = np.concatenate([r, 3.0 * (c.field_to_image(fpts) - fpx).ravel()])
            if height_m is not None:  # 1 mm off the measured height weighs like 1 px
                r = np.append(r, 1000.0 * (c.position_m[2] - height_m))
            return r
        lam = 1e-3
        r = residuals(p)
        for _ in range(iterations):
            sigma = 1.4826 * np.median(np.abs(r)) + 1e-9
            wgt = np.where(np.abs(r) <= 2 * sigma, 1.0, 2 * sigma / np.maximum(np.abs(r), 1e-12))
            jac = np.empty((len(r), len(p)))
            for j in range(len(p)):
                dq = p.copy()
                dq[j] += scale[j] * 100
                jac[:, j] = (residuals(dq) - r) / (scale[j] * 100)
            jw = jac * wgt[:, None]
            a = jac.T @ jw
            g = jw.T @ r
            improved = False
            for _ in range(8):
                step = np.linalg.solve(a + lam * np.diag(np.diag(a) + 1e-12), -g)
                q = p + step
                try:
                    rq = residuals(q)
                except ValueError:
                    rq = None
                if rq is not None and np.isfinite(rq).all() and (wgt * rq**2).sum() < (
                        wgt * r**2).sum():
                    p, r, lam, improved = q, rq, max(lam / 3, 1e-9), True
                    break
                lam *= 10
            if not improved or np.abs(step).max() < 1e-10:
                break
        cam = _camera(p, model, camera)
    final = _line_residuals(cam, samples[idx], tangents[idx], found)
    inl = np.abs(final) <= 3 * 1.4826 * np.median(np.abs(final)) + 1e-9
    pts3 = np.column_stack([samples[idx], np.zeros(len(idx))])
    mm = final / px_per_m(cam, pts3) * 1000
    return cam, FitReport(rms_px=float(np.sqrt(np.mean(final[inl] ** 2))),
                          rms_mm=float(np.sqrt(np.mean(mm[inl] ** 2))), count=int(inl.sum()))


def calibration_document(cameras: Sequence[CameraModel], robot_height_m: dict[str, float],
                         ball_height_m: float) -> dict:
    """The calibration TOML of DESIGN.md as a document for ``tomli_w`` (``load_calibration``
    reads it back)."""
    tables = []
    for cam in cameras:
        table = cam.to_ssl() if isinstance(cam, SslCamera) else cam.to_opencv()
        tables.append(table)
    return {"ball_height_mm": ball_height_m * 1000.0,
            "robot_height_mm": {t: h * 1000.0 for t, h in sorted(robot_height_m.items())},
            "camera": tables}
