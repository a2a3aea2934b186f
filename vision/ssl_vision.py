"""The league's SSL-Vision as our vision source: UDP packets in, DetectionFrames on the bus.

Each ``SSL_WrapperPacket`` detection becomes a DetectionFrame on ``{field}/vision/detection/{cam}``
with its capture and send times mapped onto our ``t_ns`` by one ``RemoteClock`` per camera (SSL-
Vision's clock is another computer's; each camera may even run on its own PC), so the tracker's
latency compensation works as with our own cameras. A geometry packet becomes a VisionGeometry on
``{field}/vision/geometry`` (the field for every stage: venue fields differ from the rule book)
and its calibrations the camera models in ``cameras``.

A datagram that is not a usable packet is counted and logged (``rejects``), never raised: the
receiver keeps serving whatever arrives.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable

from core.bus import Bus
from core.camera import CalibrationError, CameraModel
from core.clocksync import RemoteClock, fits_t_ns, seconds_to_ns
from core.codec import CodecError
from core.keys import FieldKeys
from core.msgs import VisionGeometry
from core.ssl_vision import (
    MAX_ABS_TIME_S,
    cameras_of,
    decode_wrapper,
    detection_frame,
    source_name,
    vision_geometry,
)
from core.udp import DatagramReceiver

MAX_CAMERAS = 64             # camera ids tracked at once (SSL-Vision fields use up to 8 or so)


class SslVisionReceiver(DatagramReceiver):
    """Turns SSL-Vision datagrams into bus messages; ``poll`` drains the socket."""

    def __init__(self, bus: Bus, sock: socket.socket | None = None,
                 field_keys: FieldKeys | None = None,
                 now_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self.bus = bus
        self.keys = field_keys or FieldKeys()
        super().__init__(sock, now_ns, "ssl-vision in")
        self.clocks: dict[int, RemoteClock] = {}
        self.frames = 0
        self.geometries = 0
        self.objects_dropped = 0
        self.geometry: VisionGeometry | None = None
        self.cameras: dict[int, CameraModel] = {}
        self._detection_keys: dict[int, str] = {}

    def handle(self, data: bytes, received_ns: int) -> None:
        """One datagram received at our ``received_ns``."""
        try:
            pkt = decode_wrapper(data)
        except CodecError as exc:
            self.rejects("malformed", str(exc))
            return
        source = source_name(pkt)
        if not (pkt.HasField("detection") or pkt.HasField("geometry")):
            self.rejects("empty", "SSL_WrapperPacket with neither detection nor geometry")
        if pkt.HasField("detection"):
            self._detection(pkt.detection, received_ns, source)
        if pkt.HasField("geometry"):
            self._geometry(pkt.geometry, received_ns, source)

    def _detection(self, det, received_ns: int, source: str) -> None:
        if not all(math.isfinite(t) and abs(t) < MAX_ABS_TIME_S
                   for t in (det.t_capture, det.t_sent)):
            self.rejects("time", f"camera {det.camera_id}: t_capture {det.t_capture} / t_sent "
                                 f"{det.t_sent} is not a clock reading")
            return
        clock = self.clocks.get(det.camera_id)
        if clock is None:
            if len(self.clocks) >= MAX_CAMERAS:
                self.rejects("camera", f"camera {det.camera_id}: more than {MAX_CAMERAS} camera "
                                       "ids seen; ignored")
                return
            clock = self.clocks[det.camera_id] = RemoteClock()
        t_sent = seconds_to_ns(det.t_sent)
        clock.observe(t_sent, received_ns)
        t_capture_ns = clock.to_local(seconds_to_ns(det.t_capture))
        t_sent_ns = clock.to_local(t_sent)
        if not fits_t_ns(t_capture_ns, t_sent_ns):
            self.rejects("time", f"camera {det.camera_id}: times do not map onto our clock")
            return
        frame, dropped = detection_frame(det, t_capture_ns, t_sent_ns, source)
        if dropped:
            self.objects_dropped += dropped
            self.rejects("object", f"camera {det.camera_id} frame {det.frame_number}: {dropped} "
                                   "objects without id, heading or finite position left out")
        key = self._detection_keys.get(det.camera_id)
        if key is None:
            key = self._detection_keys[det.camera_id] = self.keys.detection(det.camera_id)
        self.bus.publish(key, frame)
        self.frames += 1

    def _geometry(self, geo, received_ns: int, source: str) -> None:
        try:
            geom = vision_geometry(geo, received_ns, source)
            cameras = cameras_of(geom)
        except (CodecError, CalibrationError) as exc:
            self.rejects("geometry", str(exc))
            return
        self.geometry, self.cameras = geom, cameras
        self.bus.publish(self.keys.geometry, geom)
        self.geometries += 1
