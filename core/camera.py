"""Camera models mapping field points (m) to pixels and pixels back onto horizontal planes.

Two forms, as a calibration file may hold either (DESIGN.md "Files a user hands the stack"):

- ``SslCamera``: SSL-Vision's model, the fields of ``SSL_GeometryCameraCalibration``. A field
  point p (mm) goes to the camera frame as p_c = R(q) p + t with the unit quaternion
  (q0, q1, q2, q3) = (x, y, z, w) and t = (tx, ty, tz) mm; normalised coordinates
  p_u = (x_c / z_c, y_c / z_c); one radial coefficient k maps distorted to undistorted radius
  r_u = r_d (1 + k r_d^2); pixel = focal_length * p_d + principal point. Projection solves that
  cubic for r_d in closed form (sinh / sin forms, exact for k > 0 and k < 0; for k < 0 radii past
  the fold r_u > 2 / (3 sqrt(-3k)) have no image and give NaN). This is ssl-vision's
  ``CameraParameters::field2image`` / ``image2field`` (``camera_calibration.cpp``), except that
  ssl-vision skips distortion entirely for k <= 0 when projecting; here both directions use the
  same k so they invert each other.
- ``OpenCvCamera``: ``camera_matrix``, ``dist_coeffs`` (OpenCV order k1 k2 p1 p2 [k3 ...]),
  ``rvec``, ``tvec`` in metres, projected with ``cv2.projectPoints`` and inverted with
  ``cv2.undistortPoints`` iterated to convergence.

Pixel convention: (u, v) with u to the right and v down, pixel centres at integer coordinates
(OpenCV's and ``cv2.moments``'). Points behind the camera project to NaN; rays that never reach
the requested plane give NaN.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import cv2
import msgspec
import numpy as np

from core.config import read_toml, validation_key
from core.errors import UserError
from core.patterns import BALL_RADIUS_M, ROBOT_HEIGHT_M

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


def distort_radius(r_u, k: float):
    """Distorted radius r_d with r_d (1 + k r_d^2) = r_u (normalised units); NaN past the fold."""
    r_u = np.asarray(r_u, dtype=float)
    if k == 0.0:
        return r_u.copy()
    s = math.sqrt(3.0 * abs(k))
    arg = 1.5 * r_u * s
    if k > 0:
        return (2.0 / s) * np.sinh(np.arcsinh(arg) / 3.0)
    with np.errstate(invalid="ignore"):
        out = (2.0 / s) * np.sin(np.arcsin(arg) / 3.0)
    return np.where(np.abs(arg) <= 1.0, out, np.nan)


def undistort_radius(r_d, k: float):
    """Undistorted radius r_u = r_d (1 + k r_d^2), SSL-Vision's ``radialDistortionInv``."""
    r_d = np.asarray(r_d, dtype=float)
    return r_d * (1.0 + k * r_d * r_d)


def quaternion_to_matrix(q0: float, q1: float, q2: float, q3: float) -> np.ndarray:
    """Rotation matrix of the quaternion (x, y, z, w) = (q0, q1, q2, q3), normalised first."""
    # hypot: no overflow for components near the float limit (q0**2 would raise)
    x, y, z, w = np.array([q0, q1, q2, q3], dtype=float) / math.hypot(q0, q1, q2, q3)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quaternion(rot: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method), with w >= 0."""
    m = np.asarray(rot, dtype=float)
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
        q[i] = s / 4
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
    if q[3] < 0:
        q = [-c for c in q]
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def _as_points(points, ncols: int, name: str) -> np.ndarray:
    arr = np.asarray(points, dtype=float)
    if arr.ndim == 1 and arr.shape[0] == ncols:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != ncols:
        raise ValueError(f"{name} must have shape (N, {ncols}), got {np.shape(points)}")
    return arr


class CameraModel(ABC):
    """Extrinsics shared by both models: field point p (m) -> camera frame R p + t (m).

    Camera frame: z along the optical axis, x toward increasing u, y toward increasing v.
    """

    def __init__(self, camera_id: int, rotation: np.ndarray, translation_m: Sequence[float],
                 width_px: int | None, height_px: int | None) -> None:
        self.camera_id = int(camera_id)
        self.rotation = np.array(rotation, dtype=float).reshape(3, 3)
        self.translation_m = np.array(translation_m, dtype=float).reshape(3)
        self.width_px = None if width_px is None else int(width_px)
        self.height_px = None if height_px is None else int(height_px)

    @property
    def position_m(self) -> np.ndarray:
        """The camera centre in the field frame, -R^T t."""
        return -self.rotation.T @ self.translation_m

    @property
    def size_px(self) -> tuple[int, int]:
        """(width, height) of the image; a ValueError when the calibration did not give it."""
        if self.width_px is None or self.height_px is None:
            raise ValueError(f"camera {self.camera_id}: pixel_image_width/height not given")
        return self.width_px, self.height_px

    def field_to_camera(self, points_m) -> np.ndarray:
        """Field points (N, 3) in metres to the camera frame (N, 3) in metres."""
        return _as_points(points_m, 3, "points_m") @ self.rotation.T + self.translation_m

    def field_to_image(self, points_m) -> np.ndarray:
        """Project field points (N, 3) in metres to pixels (N, 2); NaN behind the camera."""
        pc = self.field_to_camera(points_m)
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = pc[:, :2] / pc[:, 2:3]
        xn[pc[:, 2] <= 0] = np.nan
        return self._normalised_to_pixels(xn)

    def image_to_field(self, pixels, height_m) -> np.ndarray:
        """Intersect the rays of pixels (N, 2) with the planes z = height_m (scalar or (N,)).

        Returns field (x, y) in metres, (N, 2); NaN where the ray points away from the plane.
        """
        px = _as_points(pixels, 2, "pixels")
        rot = self.rotation
        # a few whole-array steps: the detector calls this once a frame for ~100 blobs, where
        # each numpy call's overhead counts more than its arithmetic
        rays = self._pixels_to_normalised(px) @ rot[:2]
        rays += rot[2]
        origin = -self.translation_m @ rot  # the camera centre, -R^T t
        h = np.asarray(height_m, dtype=float)
        if h.ndim:
            h = np.broadcast_to(h, (len(px),))
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (h - origin[2]) / rays[:, 2]
        s[~(s > 0)] = np.nan
        out = rays[:, :2]
        out *= s[:, None]
        out += origin[:2]
        return out

    def contains(self, pixels, margin_px: float = 0.0) -> np.ndarray:
        """True where pixels (N, 2) lie inside the image shrunk by ``margin_px``."""
        w, h = self.size_px
        px = _as_points(pixels, 2, "pixels")
        lo = margin_px - 0.5
        with np.errstate(invalid="ignore"):
            return ((px[:, 0] >= lo) & (px[:, 0] <= w - 0.5 - margin_px)
                    & (px[:, 1] >= lo) & (px[:, 1] <= h - 0.5 - margin_px))

    @abstractmethod
    def _normalised_to_pixels(self, xn: np.ndarray) -> np.ndarray:
        """Undistorted normalised coordinates (N, 2) to pixels (N, 2)."""

    @abstractmethod
    def _pixels_to_normalised(self, px: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) to undistorted normalised coordinates (N, 2)."""


class SslCamera(CameraModel):
    """SSL-Vision's camera model under the SSL_GeometryCameraCalibration field names (mm)."""

    def __init__(self, *, camera_id: int, focal_length: float, principal_point_x: float,
                 principal_point_y: float, distortion: float, q0: float, q1: float, q2: float,
                 q3: float, tx: float, ty: float, tz: float,
                 pixel_image_width: int | None = None,
                 pixel_image_height: int | None = None) -> None:
        if not focal_length > 0:
            raise ValueError(f"camera {camera_id}: focal_length must be > 0, got {focal_length}")
        if not math.hypot(q0, q1, q2, q3) > 0:
            raise ValueError(f"camera {camera_id}: quaternion q0..q3 is all zero")
        super().__init__(camera_id, quaternion_to_matrix(q0, q1, q2, q3),
                         np.array([tx, ty, tz]) / 1000.0, pixel_image_width, pixel_image_height)
        self.focal_length = float(focal_length)
        self.principal_point = np.array([principal_point_x, principal_point_y], dtype=float)
        self.distortion = float(distortion)
        self.quaternion = (float(q0), float(q1), float(q2), float(q3))

    def _normalised_to_pixels(self, xn: np.ndarray) -> np.ndarray:
        r_u = np.hypot(xn[:, 0], xn[:, 1])
        r_d = distort_radius(r_u, self.distortion)
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(r_u > 0, r_d / r_u, 1.0)
        return self.focal_length * xn * scale[:, None] + self.principal_point

    def _pixels_to_normalised(self, px: np.ndarray) -> np.ndarray:
        xd = (px - self.principal_point) / self.focal_length
        x, y = xd[:, 0], xd[:, 1]
        xd *= (1.0 + self.distortion * (x * x + y * y))[:, None]
        return xd

    def to_ssl(self) -> dict[str, float | int]:
        """The SSL_GeometryCameraCalibration fields (mm) of this camera."""
        out: dict[str, float | int] = {
            "camera_id": self.camera_id, "focal_length": self.focal_length,
            "principal_point_x": float(self.principal_point[0]),
            "principal_point_y": float(self.principal_point[1]),
            "distortion": self.distortion,
            **{f"q{i}": q for i, q in enumerate(self.quaternion)},
            **dict(zip(("tx", "ty", "tz"), (self.translation_m * 1000.0).tolist(), strict=True)),
        }
        if self.width_px is not None and self.height_px is not None:
            out["pixel_image_width"] = self.width_px
            out["pixel_image_height"] = self.height_px
        return out


class OpenCvCamera(CameraModel):
    """OpenCV's pinhole model: camera matrix, distortion coefficients, rvec and tvec (m)."""

    def __init__(self, *, camera_id: int, camera_matrix, dist_coeffs, rvec, tvec,
                 pixel_image_width: int | None = None,
                 pixel_image_height: int | None = None) -> None:
        self.camera_matrix = np.array(camera_matrix, dtype=float).reshape(3, 3)
        self.dist_coeffs = np.array(dist_coeffs, dtype=float).reshape(-1)
        self.rvec = np.array(rvec, dtype=float).reshape(3)
        rot, _ = cv2.Rodrigues(self.rvec)
        super().__init__(camera_id, rot, tvec, pixel_image_width, pixel_image_height)

    def _normalised_to_pixels(self, xn: np.ndarray) -> np.ndarray:
        out = np.full_like(xn, np.nan)
        ok = np.isfinite(xn).all(axis=1)
        if ok.any():
            obj = np.concatenate([xn[ok], np.ones((int(ok.sum()), 1))], axis=1)
            img, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), self.camera_matrix,
                                       self.dist_coeffs)
            out[ok] = img.reshape(-1, 2)
        return out

    def _pixels_to_normalised(self, px: np.ndarray) -> np.ndarray:
        if len(px) == 0:
            return np.empty((0, 2))
        und = cv2.undistortPoints(px.reshape(-1, 1, 2), self.camera_matrix, self.dist_coeffs,
                                  criteria=_UNDISTORT_CRITERIA)
        return und.reshape(-1, 2)

    def to_opencv(self) -> dict[str, Any]:
        """The OpenCV-model keys of a calibration file (lists, metres)."""
        out: dict[str, Any] = {
            "camera_id": self.camera_id, "camera_matrix": self.camera_matrix.tolist(),
            "dist_coeffs": self.dist_coeffs.tolist(), "rvec": self.rvec.tolist(),
            "tvec": self.translation_m.tolist(),
        }
        if self.width_px is not None and self.height_px is not None:
            out["pixel_image_width"] = self.width_px
            out["pixel_image_height"] = self.height_px
        return out


def overhead_camera(camera_id: int, position_m: Sequence[float], view_m: Sequence[float],
                    width_px: int, height_px: int, distortion: float = 0.0,
                    yaw_rad: float = 0.0) -> SslCamera:
    """An SSL-model camera at ``position_m`` (x, y, z) looking straight down.

    At yaw 0, u grows with field +x and v with field -y (a top view with +y up). The focal length
    is the largest for which the floor rectangle ``view_m`` (width along u, height along v) centred
    under the camera fits inside the image, distortion included; principal point at the centre.
    """
    x, y, z = (float(c) for c in position_m)
    if not z > 0:
        raise ValueError(f"camera {camera_id}: mount height must be > 0, got {z}")
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    rot = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    half_w, half_h = float(view_m[0]) / 2, float(view_m[1]) / 2
    t = np.linspace(-1.0, 1.0, 201)
    edge = np.concatenate([np.stack([np.full_like(t, sx), t], 1) for sx in (-1, 1)]
                          + [np.stack([t, np.full_like(t, sy)], 1) for sy in (-1, 1)])
    xn = edge * np.array([half_w, half_h]) / z
    r_u = np.hypot(xn[:, 0], xn[:, 1])
    r_d = distort_radius(r_u, distortion)
    if not np.isfinite(r_d).all():
        raise ValueError(f"camera {camera_id}: view {tuple(view_m)} m lies past the fold of "
                         f"distortion {distortion}")
    xd = xn * np.where(r_u > 0, r_d / np.where(r_u > 0, r_u, 1.0), 1.0)[:, None]
    cx, cy = (width_px - 1) / 2, (height_px - 1) / 2
    focal = min((width_px / 2 - 0.5) / np.abs(xd[:, 0]).max(),
                (height_px / 2 - 0.5) / np.abs(xd[:, 1]).max())
    q0, q1, q2, q3 = matrix_to_quaternion(rot)
    tx, ty, tz = (-rot @ np.array([x, y, z]) * 1000.0).tolist()
    return SslCamera(camera_id=camera_id, focal_length=float(focal), principal_point_x=cx,
                     principal_point_y=cy, distortion=distortion, q0=q0, q1=q1, q2=q2, q3=q3,
                     tx=tx, ty=ty, tz=tz, pixel_image_width=width_px,
                     pixel_image_height=height_px)


# --- calibration files ----------------------------------------------------------------------

_SSL_KEYS = ("focal_length", "principal_point_x", "principal_point_y", "distortion",
             "q0", "q1", "q2", "q3", "tx", "ty", "tz")
_CV_KEYS = ("camera_matrix", "dist_coeffs", "rvec", "tvec")


class _CameraEntry(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    camera_id: Annotated[int, msgspec.Meta(ge=0)]
    focal_length: float | None = None
    principal_point_x: float | None = None
    principal_point_y: float | None = None
    distortion: float | None = None
    q0: float | None = None
    q1: float | None = None
    q2: float | None = None
    q3: float | None = None
    tx: float | None = None
    ty: float | None = None
    tz: float | None = None
    camera_matrix: list[list[float]] | None = None
    dist_coeffs: list[float] | None = None
    rvec: list[float] | None = None
    tvec: list[float] | None = None
    pixel_image_width: Annotated[int, msgspec.Meta(gt=0)] | None = None
    pixel_image_height: Annotated[int, msgspec.Meta(gt=0)] | None = None


class _RobotHeights(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    blue: Annotated[float, msgspec.Meta(ge=0)] = ROBOT_HEIGHT_M * 1000.0
    yellow: Annotated[float, msgspec.Meta(ge=0)] = ROBOT_HEIGHT_M * 1000.0


class _CalibrationFile(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    camera: list[_CameraEntry]
    robot_height_mm: _RobotHeights = msgspec.field(default_factory=_RobotHeights)
    ball_height_mm: Annotated[float, msgspec.Meta(ge=0)] = BALL_RADIUS_M * 1000.0


@dataclass(frozen=True)
class Calibration:
    """A calibration file's content: cameras by id and the heights objects are projected at."""

    cameras: dict[int, CameraModel]
    robot_height_m: dict[str, float]
    ball_height_m: float


class CalibrationError(UserError):
    """A calibration file problem, naming the file and the key."""


def _validation_message(exc: msgspec.ValidationError) -> tuple[str, str]:
    key, reason = validation_key(exc)
    return key or "(top level)", reason


def camera_from_mapping(entry: Mapping[str, Any], source: str = "camera") -> CameraModel:
    """Build one camera from a ``[[camera]]`` table's keys (either model, not both)."""
    try:
        e = msgspec.convert(dict(entry), _CameraEntry, strict=False)
    except msgspec.ValidationError as exc:
        key, reason = _validation_message(exc)
        raise CalibrationError(f"{source}: key '{key}': {reason}") from None
    return _camera_from_entry(e, source)


def _camera_from_entry(e: _CameraEntry, where: str) -> CameraModel:
    has_ssl = [k for k in _SSL_KEYS if getattr(e, k) is not None]
    has_cv = [k for k in _CV_KEYS if getattr(e, k) is not None]
    size = {"pixel_image_width": e.pixel_image_width, "pixel_image_height": e.pixel_image_height}
    if has_ssl and has_cv:
        raise CalibrationError(f"{where}: mixes SSL-Vision keys ({has_ssl[0]}) and OpenCV keys "
                               f"({has_cv[0]}); give one model")
    if has_ssl:
        missing = [k for k in _SSL_KEYS if getattr(e, k) is None]
        if missing:
            raise CalibrationError(f"{where}: key '{missing[0]}': missing (SSL-Vision model)")
        try:
            return SslCamera(camera_id=e.camera_id, **{k: getattr(e, k) for k in _SSL_KEYS},
                             **size)
        except ValueError as exc:
            raise CalibrationError(f"{where}: {exc}") from None
    if has_cv:
        missing = [k for k in _CV_KEYS if getattr(e, k) is None]
        if missing:
            raise CalibrationError(f"{where}: key '{missing[0]}': missing (OpenCV model)")
        if np.shape(e.camera_matrix) != (3, 3):
            raise CalibrationError(f"{where}: key 'camera_matrix': must be 3x3")
        if len(e.dist_coeffs) not in (0, 4, 5, 8, 12, 14):
            raise CalibrationError(f"{where}: key 'dist_coeffs': needs 4, 5, 8, 12 or 14 values")
        for key in ("rvec", "tvec"):
            if len(getattr(e, key)) != 3:
                raise CalibrationError(f"{where}: key '{key}': needs 3 values")
        return OpenCvCamera(camera_id=e.camera_id, camera_matrix=e.camera_matrix,
                            dist_coeffs=e.dist_coeffs, rvec=e.rvec, tvec=e.tvec, **size)
    raise CalibrationError(f"{where}: no camera model: give the SSL-Vision keys (focal_length, "
                           "...) or the OpenCV keys (camera_matrix, dist_coeffs, rvec, tvec)")


def parse_calibration(data: Mapping[str, Any], source: str) -> Calibration:
    """Validate a parsed calibration document; errors name ``source`` and the key."""
    try:
        doc = msgspec.convert(dict(data), _CalibrationFile, strict=False)
    except msgspec.ValidationError as exc:
        key, reason = _validation_message(exc)
        raise CalibrationError(f"{source}: key '{key}': {reason}") from None
    if not doc.camera:
        raise CalibrationError(f"{source}: key 'camera': no [[camera]] table")
    cameras: dict[int, CameraModel] = {}
    for i, entry in enumerate(doc.camera):
        where = f"{source}: camera[{i}]"
        if entry.camera_id in cameras:
            raise CalibrationError(f"{where}: key 'camera_id': duplicate id {entry.camera_id}")
        cameras[entry.camera_id] = _camera_from_entry(entry, where)
    return Calibration(cameras=cameras,
                       robot_height_m={"blue": doc.robot_height_mm.blue / 1000.0,
                                       "yellow": doc.robot_height_mm.yellow / 1000.0},
                       ball_height_m=doc.ball_height_mm / 1000.0)


def load_calibration(path: str | Path) -> Calibration:
    """Read a calibration TOML (``[[camera]]`` tables, object heights) strictly."""
    path = Path(path)
    return parse_calibration(read_toml(path, CalibrationError), str(path))


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to a calibration file")


def calibration_toml(calibration: Calibration) -> str:
    """The calibration as TOML text that ``load_calibration`` reads back to the same cameras."""
    lines = [f"ball_height_mm = {calibration.ball_height_m * 1000.0!r}", "",
             "[robot_height_mm]"]
    lines += [f"{team} = {h * 1000.0!r}" for team, h in sorted(calibration.robot_height_m.items())]
    for cam_id in sorted(calibration.cameras):
        cam = calibration.cameras[cam_id]
        if isinstance(cam, SslCamera):
            fields = cam.to_ssl()
        elif isinstance(cam, OpenCvCamera):
            fields = cam.to_opencv()
        else:
            raise TypeError(f"camera {cam_id}: cannot write a {type(cam).__name__}")
        lines += ["", "[[camera]]"] + [f"{k} = {_toml_value(v)}" for k, v in fields.items()]
    return "\n".join(lines) + "\n"
