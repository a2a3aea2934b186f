"""Our detections and field geometry out as SSL-Vision packets, so league tools can read them.

``SslVisionSender`` takes the DetectionFrames of ``{field}/vision/detection/*`` and the
VisionGeometry of ``{field}/vision/geometry`` from the bus and sends each as one
``SSL_WrapperPacket`` datagram, as SSL-Vision does: one packet per camera frame, the geometry
again every ``geometry_period_s`` (SSL-Vision: 3 s) so a tool started late still gets it. Times
go out as seconds since the epoch through an ``EpochMap`` (our ``t_ns`` is monotonic or sim time).
Used by ``smallsize vision --ssl-vision-out`` and by the simulation-protocol server (port 10020).
"""

from __future__ import annotations

import socket

from core.bus import Bus
from core.clock import NS_PER_S
from core.clocksync import EpochMap
from core.keys import FieldKeys
from core.msgs import DetectionFrame, VisionGeometry
from core.ssl_vision import SSL_Source, detection_proto, geometry_proto, wrapper_bytes
from core.udp import Address, send

GEOMETRY_PERIOD_S = 3.0


class SslVisionSender:
    """Bus detections and geometry → SSL_WrapperPacket datagrams to ``target``; call ``tick``.

    ``geometry`` is sent until one arrives on the bus (e.g. the configured field).
    """

    def __init__(self, bus: Bus, sock: socket.socket, target: Address, epoch: EpochMap,
                 field_keys: FieldKeys | None = None, geometry: VisionGeometry | None = None,
                 geometry_period_s: float = GEOMETRY_PERIOD_S,
                 source: int = SSL_Source.SSL_SOURCE_OTHER) -> None:
        keys = field_keys or FieldKeys()
        self.sock = sock
        self.target = target
        self.epoch = epoch
        self.source = source
        self.geometry = geometry
        self._geometry_key = keys.geometry
        self._frames = bus.queue(keys.detection("*"), DetectionFrame, maxlen=1024)
        self._geometries = bus.latest(keys.geometry, VisionGeometry)
        self._period_ns = round(geometry_period_s * NS_PER_S)
        self._next_geometry_ns: int | None = None
        self.sent = 0
        self.send_failures = 0

    def _send(self, data: bytes) -> None:
        if send(self.sock, data, self.target):
            self.sent += 1
        else:
            self.send_failures += 1

    def send_frame(self, frame: DetectionFrame) -> None:
        det = detection_proto(frame, self.epoch.epoch_s(frame.t_capture_ns),
                              self.epoch.epoch_s(frame.t_sent_ns))
        self._send(wrapper_bytes(detection=det, source=self.source))

    def send_geometry(self, geom: VisionGeometry) -> None:
        self._send(wrapper_bytes(geometry=geometry_proto(geom), source=self.source))

    def tick(self, t_ns: int) -> None:
        """Send the frames that arrived, and the geometry when it changed or is due."""
        fresh = self._geometries.take().get(self._geometry_key)
        if fresh is not None:
            self.geometry = fresh
            self._next_geometry_ns = None
        for _, frame in self._frames.drain():
            self.send_frame(frame)
        if self.geometry is not None and (self._next_geometry_ns is None
                                          or t_ns >= self._next_geometry_ns):
            self.send_geometry(self.geometry)
            self._next_geometry_ns = t_ns + self._period_ns
