"""SSL-Vision packets (``SSL_WrapperPacket``) ↔ smallsize messages: the SSL-Vision edge's codec.

On the wire: mm, rad, float32, times in seconds of the sender's clock; inside: m, rad and ``t_ns``
on our clock. Mapping the sender's times onto ours is the caller's (``core.clocksync``): decoding
takes the local times of capture and sending, encoding the sender-clock seconds to write.

Decoding never trusts the packet: a payload that does not parse raises ``CodecError``; an object
that cannot be used (no robot id or an id above 15, no heading, a non-finite coordinate) is left
out and counted in the returned number; confidences are clamped to [0, 1].
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import msgspec

from core.camera import CameraModel, SslCamera, camera_from_mapping
from core.codec import CodecError
from core.geometry import FieldGeometry
from core.msgs import (
    CameraCalibration,
    DetectedBall,
    DetectedRobot,
    DetectionFrame,
    FieldArc,
    FieldLine,
    FieldSize,
    VisionGeometry,
)
from core.proto import parse
from core.proto import ssl_vision_detection_pb2 as det_pb
from core.proto import ssl_vision_geometry_pb2 as geo_pb
from core.proto import ssl_vision_wrapper_pb2 as wrapper_pb

MM_PER_M = 1000.0
MAX_ROBOT_ID = 15
MAX_ABS_TIME_S = 4e9           # the year 2096: a vision time beyond it is not a clock reading
SSL_Source = wrapper_pb.SSL_Source
SSL_WrapperPacket = wrapper_pb.SSL_WrapperPacket
_SOURCE_PREFIX = "SSL_SOURCE_"
_CALIB_FLOATS = ("focal_length", "principal_point_x", "principal_point_y", "distortion",
                 "q0", "q1", "q2", "q3", "tx", "ty", "tz")


def decode_wrapper(data: bytes) -> wrapper_pb.SSL_WrapperPacket:
    """Parse one datagram; CodecError when it is not a complete SSL_WrapperPacket."""
    return parse(wrapper_pb.SSL_WrapperPacket, data)


def source_name(pkt: wrapper_pb.SSL_WrapperPacket) -> str:
    """The packet's source as a DetectionFrame's ``source``: ``ssl-vision``, ``grsim``, …"""
    if not pkt.HasField("source"):
        return "ssl"
    name = wrapper_pb.SSL_Source.Name(pkt.source).removeprefix(_SOURCE_PREFIX)
    return name.lower().replace("_", "-")


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _clamp01(x: float) -> float:
    return min(1.0, max(0.0, x)) if math.isfinite(x) else 0.0


def detection_frame(det: det_pb.SSL_DetectionFrame, t_capture_ns: int, t_sent_ns: int,
                    source: str = "ssl") -> tuple[DetectionFrame, int]:
    """A league detection frame → (DetectionFrame, number of objects left out)."""
    dropped = 0
    robots = []
    for team, robots_pb in (("yellow", det.robots_yellow), ("blue", det.robots_blue)):
        for r in robots_pb:
            if (not r.HasField("robot_id") or r.robot_id > MAX_ROBOT_ID
                    or not r.HasField("orientation")
                    or not _finite(r.x, r.y, r.orientation, r.pixel_x, r.pixel_y)):
                dropped += 1
                continue
            extra = ({"height_m": r.height / MM_PER_M}
                     if r.HasField("height") and math.isfinite(r.height) and r.height >= 0 else {})
            robots.append(DetectedRobot(
                team=team, robot_id=r.robot_id, x_m=r.x / MM_PER_M, y_m=r.y / MM_PER_M,
                theta_rad=math.remainder(r.orientation, math.tau),
                confidence=_clamp01(r.confidence), pixel_x=r.pixel_x, pixel_y=r.pixel_y, **extra))
    balls = []
    for b in det.balls:
        z = b.z if b.HasField("z") else 0.0
        if not _finite(b.x, b.y, z, b.pixel_x, b.pixel_y):
            dropped += 1
            continue
        balls.append(DetectedBall(x_m=b.x / MM_PER_M, y_m=b.y / MM_PER_M, z_m=z / MM_PER_M,
                                  confidence=_clamp01(b.confidence), pixel_x=b.pixel_x,
                                  pixel_y=b.pixel_y))
    frame = DetectionFrame(camera_id=det.camera_id, frame_number=det.frame_number,
                           t_capture_ns=int(t_capture_ns), t_sent_ns=int(t_sent_ns),
                           robots=tuple(robots), balls=tuple(balls), source=source)
    return frame, dropped


def detection_proto(frame: DetectionFrame, t_capture_s: float,
                    t_sent_s: float) -> det_pb.SSL_DetectionFrame:
    """Our DetectionFrame as a league detection frame stamped with the given sender times."""
    det = det_pb.SSL_DetectionFrame(frame_number=frame.frame_number % 2**32, t_capture=t_capture_s,
                                    t_sent=t_sent_s, camera_id=frame.camera_id)
    for r in frame.robots:
        robots = det.robots_blue if r.team == "blue" else det.robots_yellow
        robots.add(confidence=r.confidence, robot_id=r.robot_id, x=r.x_m * MM_PER_M,
                   y=r.y_m * MM_PER_M, orientation=r.theta_rad, pixel_x=r.pixel_x,
                   pixel_y=r.pixel_y, height=r.height_m * MM_PER_M)
    for b in frame.balls:
        ball = det.balls.add(confidence=b.confidence, x=b.x_m * MM_PER_M, y=b.y_m * MM_PER_M,
                             pixel_x=b.pixel_x, pixel_y=b.pixel_y)
        if b.z_m:
            ball.z = b.z_m * MM_PER_M
    return det


# --- geometry -------------------------------------------------------------------------------

def _opt_m(msg, name: str) -> float | None:
    return getattr(msg, name) / MM_PER_M if msg.HasField(name) else None


def vision_geometry(geo: geo_pb.SSL_GeometryData, t_ns: int, source: str = "ssl") -> VisionGeometry:
    """A league geometry packet → VisionGeometry; CodecError names the first unusable value."""
    f = geo.field
    try:
        lines = tuple(FieldLine(name=ln.name, x1_m=ln.p1.x / MM_PER_M, y1_m=ln.p1.y / MM_PER_M,
                                x2_m=ln.p2.x / MM_PER_M, y2_m=ln.p2.y / MM_PER_M,
                                thickness_m=ln.thickness / MM_PER_M) for ln in f.field_lines)
        arcs = tuple(FieldArc(name=a.name, cx_m=a.center.x / MM_PER_M, cy_m=a.center.y / MM_PER_M,
                              radius_m=a.radius / MM_PER_M, a1_rad=a.a1, a2_rad=a.a2,
                              thickness_m=a.thickness / MM_PER_M) for a in f.field_arcs)
        size = FieldSize(
            length_m=f.field_length / MM_PER_M, width_m=f.field_width / MM_PER_M,
            goal_width_m=f.goal_width / MM_PER_M, goal_depth_m=f.goal_depth / MM_PER_M,
            boundary_m=f.boundary_width / MM_PER_M,
            penalty_area_depth_m=_opt_m(f, "penalty_area_depth"),
            penalty_area_width_m=_opt_m(f, "penalty_area_width"),
            center_circle_radius_m=_opt_m(f, "center_circle_radius"),
            line_thickness_m=_opt_m(f, "line_thickness"),
            goal_center_to_penalty_mark_m=_opt_m(f, "goal_center_to_penalty_mark"),
            goal_height_m=_opt_m(f, "goal_height"), ball_radius_m=_opt_m(f, "ball_radius"),
            max_robot_radius_m=_opt_m(f, "max_robot_radius"), lines=lines, arcs=arcs)
        cams = tuple(CameraCalibration(
            camera_id=c.camera_id, **{k: getattr(c, k) for k in _CALIB_FLOATS},
            pixel_image_width=c.pixel_image_width if c.HasField("pixel_image_width") else None,
            pixel_image_height=c.pixel_image_height if c.HasField("pixel_image_height") else None)
            for c in geo.calib)
    except (ValueError, msgspec.ValidationError) as exc:
        raise CodecError(f"SSL geometry: {exc}") from None
    ids = [c.camera_id for c in cams]
    if len(set(ids)) != len(ids):
        raise CodecError(f"SSL geometry: camera ids repeat: {ids}")
    return VisionGeometry(t_ns=int(t_ns), field=size, cameras=cams, source=source)


def _shape_type(name: str) -> int | None:
    try:
        return geo_pb.SSL_FieldShapeType.Value(name)
    except ValueError:
        return None


def geometry_proto(geom: VisionGeometry) -> geo_pb.SSL_GeometryData:
    """Our VisionGeometry as a league geometry packet (mm, int32 lengths rounded)."""
    f = geom.field
    size = geo_pb.SSL_GeometryFieldSize(
        field_length=round(f.length_m * MM_PER_M), field_width=round(f.width_m * MM_PER_M),
        goal_width=round(f.goal_width_m * MM_PER_M), goal_depth=round(f.goal_depth_m * MM_PER_M),
        boundary_width=round(f.boundary_m * MM_PER_M))
    for name in ("penalty_area_depth", "penalty_area_width", "center_circle_radius",
                 "line_thickness", "goal_center_to_penalty_mark", "goal_height"):
        value = getattr(f, f"{name}_m")
        if value is not None:
            setattr(size, name, round(value * MM_PER_M))
    for name in ("ball_radius", "max_robot_radius"):
        value = getattr(f, f"{name}_m")
        if value is not None:
            setattr(size, name, value * MM_PER_M)
    for ln in f.lines:
        seg = size.field_lines.add(name=ln.name, thickness=ln.thickness_m * MM_PER_M)
        seg.p1.x, seg.p1.y = ln.x1_m * MM_PER_M, ln.y1_m * MM_PER_M
        seg.p2.x, seg.p2.y = ln.x2_m * MM_PER_M, ln.y2_m * MM_PER_M
        if (kind := _shape_type(ln.name)) is not None:
            seg.type = kind
    for a in f.arcs:
        arc = size.field_arcs.add(name=a.name, radius=a.radius_m * MM_PER_M, a1=a.a1_rad,
                                  a2=a.a2_rad, thickness=a.thickness_m * MM_PER_M)
        arc.center.x, arc.center.y = a.cx_m * MM_PER_M, a.cy_m * MM_PER_M
        if (kind := _shape_type(a.name)) is not None:
            arc.type = kind
    out = geo_pb.SSL_GeometryData(field=size)
    for c in geom.cameras:
        cal = out.calib.add(camera_id=c.camera_id, **{k: getattr(c, k) for k in _CALIB_FLOATS})
        if c.pixel_image_width is not None and c.pixel_image_height is not None:
            cal.pixel_image_width = c.pixel_image_width
            cal.pixel_image_height = c.pixel_image_height
    return out


def wrapper_bytes(detection: det_pb.SSL_DetectionFrame | None = None,
                  geometry: geo_pb.SSL_GeometryData | None = None,
                  source: int | None = SSL_Source.SSL_SOURCE_OTHER) -> bytes:
    """One serialized SSL_WrapperPacket with the given parts."""
    pkt = wrapper_pb.SSL_WrapperPacket()
    if detection is not None:
        pkt.detection.CopyFrom(detection)
    if geometry is not None:
        pkt.geometry.CopyFrom(geometry)
    if source is not None:
        pkt.source = source
    return pkt.SerializeToString()


def cameras_of(geom: VisionGeometry) -> dict[int, CameraModel]:
    """The camera models of a geometry message (``CalibrationError`` names a bad one)."""
    return {c.camera_id: camera_from_mapping(msgspec.structs.asdict(c),
                                             f"{geom.source} geometry camera {c.camera_id}")
            for c in geom.cameras}


def calibration_of(cam: SslCamera) -> CameraCalibration:
    """The CameraCalibration message of an SSL-model camera."""
    return CameraCalibration(**cam.to_ssl())


def geometry_of(geometry: FieldGeometry, cameras: Iterable[SslCamera] = (), t_ns: int = 0,
                ball_radius_m: float | None = None, max_robot_radius_m: float | None = None,
                source: str = "smallsize") -> VisionGeometry:
    """Our field (and camera rig) as the VisionGeometry an SSL-Vision would send for it."""
    g = geometry
    lines = tuple(FieldLine(name=name, x1_m=p1[0], y1_m=p1[1], x2_m=p2[0], y2_m=p2[1],
                            thickness_m=g.line_thickness_m) for name, p1, p2 in g.line_segments())
    arcs = (FieldArc(name="CenterCircle", cx_m=0.0, cy_m=0.0, radius_m=g.center_circle_radius_m,
                     a1_rad=0.0, a2_rad=math.tau, thickness_m=g.line_thickness_m),)
    size = FieldSize(length_m=g.length_m, width_m=g.width_m, goal_width_m=g.goal_width_m,
                     goal_depth_m=g.goal_depth_m, boundary_m=g.boundary_m,
                     penalty_area_depth_m=g.defense_depth_m,
                     penalty_area_width_m=g.defense_width_m,
                     center_circle_radius_m=g.center_circle_radius_m,
                     line_thickness_m=g.line_thickness_m, goal_height_m=g.goal_height_m,
                     ball_radius_m=ball_radius_m, max_robot_radius_m=max_robot_radius_m,
                     lines=lines, arcs=arcs)
    return VisionGeometry(t_ns=t_ns, field=size, cameras=tuple(calibration_of(c) for c in cameras),
                          source=source)


def field_geometry(size: FieldSize, base: FieldGeometry) -> FieldGeometry:
    """``base`` (the rule book's division) with every dimension the vision system measured."""
    changes: Mapping[str, float] = {
        "length_m": size.length_m, "width_m": size.width_m, "goal_width_m": size.goal_width_m,
        "goal_depth_m": size.goal_depth_m, "boundary_m": size.boundary_m,
        "defense_depth_m": size.penalty_area_depth_m, "defense_width_m": size.penalty_area_width_m,
        "center_circle_radius_m": size.center_circle_radius_m,
        "line_thickness_m": size.line_thickness_m, "goal_height_m": size.goal_height_m}
    return msgspec.structs.replace(base, **{k: v for k, v in changes.items() if v is not None})
