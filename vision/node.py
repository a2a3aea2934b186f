"""Vision on the bus: the detector node (frames in, DetectionFrames out) and the tracker node
(DetectionFrames of every camera and our sent commands in, the team's WorldState out).

``VisionNode.tick(t_ns)`` reads what its source has, runs the detector of each frame's camera
and publishes ``{field}/vision/detection/{cam}`` stamped ``t_sent_ns = t_ns`` (lock-step), or,
given a clock (a process), with the clock's time as each frame goes out: the read may wait for a
frame and the detection takes its time, both after the tick began. Sources that deliver ready
detections (SSL-Vision) pass through. A frame of a camera without a calibration,
or of the wrong size for it, is rejected and counted.

``BusCameras`` follows the camera models of the VisionGeometry on ``{field}/vision/geometry``
(``smallsize sim serve`` repeats its rig's there; SSL-Vision's arrives through ``smallsize
vision --ssl-vision``), for a vision process that has no calibration file of its own.

``TrackerNode.tick(t_ns)`` checks what arrived, hands it to the ``Tracker``, processes, and, when
a frame arrived, publishes the world predicted to ``t_ns`` (the WorldState's ``t_ns`` says so).
Every message is checked before the tracker sees it: a payload that does not decode, a key whose id
disagrees with the message, a time or value no camera or planner could produce; each reject is
counted by reason and logged rate-limited (``core.udp.Rejects``).
"""

from __future__ import annotations

from collections.abc import Mapping

import msgspec

from core.bus import Bus
from core.camera import CalibrationError, CameraModel
from core.clock import NS_PER_S, Clock
from core.geometry import FieldGeometry
from core.keys import FieldKeys, TeamKeys, key_id
from core.msgs import CameraCalibration, DetectionFrame, RobotCommand, VisionGeometry
from core.ssl_vision import cameras_of
from core.udp import Rejects
from vision.colour import ColourProfile, load_profile
from vision.detector import Detector, DetectorConfig, FrameError, ObjectHeights
from vision.jit import kernels
from vision.sources import Frame, FrameSource
from vision.tracker import Tracker, TrackerConfig

#: How far a command's ``t_ns`` may lie from the tick instant (either way).
MAX_COMMAND_SKEW_NS = NS_PER_S


class VisionNode:
    """Detects in the frames of ``source`` and publishes one DetectionFrame per frame.

    ``cameras`` are the calibrated cameras by id (None: pixel mode, any camera id); each camera
    gets its own ``Detector`` (its tracking windows follow that camera's objects).
    """

    def __init__(self, bus: Bus, source: FrameSource,
                 cameras: Mapping[int, CameraModel] | None = None,
                 heights: ObjectHeights | None = None, cfg: DetectorConfig | None = None,
                 profile: ColourProfile | str | None = None,
                 geometry: FieldGeometry | None = None,
                 field_keys: FieldKeys | None = None, read_timeout_s: float = 0.0,
                 clock: Clock | None = None) -> None:
        self.bus = bus
        self.clock = clock
        self.source = source
        self.cameras = None if cameras is None else dict(cameras)
        self.heights = heights
        self.cfg = cfg or DetectorConfig()
        self.profile = profile if isinstance(profile, ColourProfile) else load_profile(profile)
        self.geometry = geometry
        self.keys = field_keys or FieldKeys()
        self.read_timeout_s = read_timeout_s
        self.detectors: dict[int, Detector] = {}
        self._detection_keys: dict[int, str] = {}
        self.rejects = Rejects("vision frames")
        self.frames_detected = 0
        kernels()  # the compiled kernels (~1 s) now: a camera's first frame must not stall

    def detector(self, camera_id: int) -> Detector | None:
        """The detector of ``camera_id`` (made on first use; None for an unknown camera)."""
        det = self.detectors.get(camera_id)
        if det is None:
            if self.cameras is not None and camera_id not in self.cameras:
                return None
            camera = None if self.cameras is None else self.cameras[camera_id]
            det = Detector(self.cfg, camera, self.heights, self.profile, self.geometry)
            det.camera_id = camera_id
            self.detectors[camera_id] = det
        return det

    def set_cameras(self, cameras: Mapping[int, CameraModel]) -> None:
        """Detect with these camera models from now on (each camera's detector starts afresh)."""
        self.cameras = dict(cameras)
        self.detectors.clear()

    def tick(self, t_ns: int) -> None:
        for item in self.source.read(self.read_timeout_s):
            if isinstance(item, DetectionFrame):
                frame = item
            else:
                frame = self.detect(item, t_ns)
                if frame is not None and self.clock is not None:
                    frame = msgspec.structs.replace(frame, t_sent_ns=max(
                        self.clock.now_ns(), frame.t_capture_ns))
            if frame is None:
                continue
            key = self._detection_keys.get(frame.camera_id)
            if key is None:
                key = self._detection_keys[frame.camera_id] = self.keys.detection(
                    frame.camera_id)
            self.bus.publish(key, frame)

    def detect(self, frame: Frame, t_ns: int) -> DetectionFrame | None:
        """The detections of one frame stamped sent at ``t_ns`` (None, counted, if refused)."""
        det = self.detector(frame.camera_id)
        if det is None:
            self.rejects("camera", f"{frame.name}: camera {frame.camera_id} has no "
                                       "calibration")
            return None
        try:
            out = det.detect(frame.image, frame.t_capture_ns, frame.frame_number,
                             t_sent_ns=max(t_ns, frame.t_capture_ns))
        except FrameError as exc:
            self.rejects("frame_size", str(exc))
            return None
        self.frames_detected += 1
        return out


class BusCameras:
    """The camera models of the newest VisionGeometry on ``{field}/vision/geometry``.

    ``poll`` takes what arrived; a geometry without cameras or with one that does not make a
    camera model is rejected (counted, logged) and the models in use stay.
    """

    def __init__(self, bus: Bus, field_keys: FieldKeys | None = None) -> None:
        self.key = (field_keys or FieldKeys()).geometry
        self._latest = bus.latest(self.key, VisionGeometry)
        self.cameras: dict[int, CameraModel] | None = None
        self._calibrations: tuple[CameraCalibration, ...] | None = None
        self.rejects = Rejects("vision geometry")
        self.updates = 0

    @property
    def decode_errors(self) -> int:
        return self._latest.decode_errors

    def poll(self) -> bool:
        """Take a geometry that arrived; True when it changed the camera models."""
        geom = self._latest.take().get(self.key)
        if geom is None or geom.cameras == self._calibrations:
            return False
        if not geom.cameras:
            self.rejects("no_cameras", f"{geom.source} geometry has no camera calibration")
            return False
        ids = [c.camera_id for c in geom.cameras]
        if len(set(ids)) != len(ids):
            self.rejects("camera_ids", f"{geom.source} geometry repeats camera ids {ids}")
            return False
        try:
            cameras = cameras_of(geom)
        except CalibrationError as exc:
            self.rejects("camera", str(exc))
            return False
        self.cameras, self._calibrations = cameras, geom.cameras
        self.updates += 1
        return True


class TrackerNode:
    """``tick`` fuses what arrived and publishes a WorldState when a frame did."""

    def __init__(self, bus: Bus, team_keys: TeamKeys, cfg: TrackerConfig | None = None,
                 field_keys: FieldKeys | None = None) -> None:
        self.bus = bus
        self.cfg = cfg or TrackerConfig()
        self.tracker = Tracker(self.cfg)
        self.team = team_keys.team
        self._frames = bus.queue((field_keys or FieldKeys()).detection("*"), DetectionFrame,
                                 maxlen=256)
        self._commands = (bus.queue(team_keys.command("*"), RobotCommand, maxlen=1024)
                          if self.cfg.use_commands else None)
        self._world_key = team_keys.world
        self.rejects = Rejects("tracker input")
        self.frames_in = 0
        self.published = 0

    def tick(self, t_ns: int, commands: bool = True) -> None:
        """Fuse the frames that arrived (with the commands sent since the last tick) and
        publish the world when a frame did.

        ``commands`` False leaves the sent commands to ``take_commands``: a lock-step stack
        runs it after the radio's tick, so that queueing the commands the planner has just sent
        (for the next frame's prediction; the same ones, before the same fusion) is not on the
        path from a frame to its wheel packets."""
        frames = self._frames.drain()
        for key, frame in frames:
            if key_id(key) != frame.camera_id:
                self.rejects("frame_key", f"{key} carries camera {frame.camera_id}")
            elif frame.t_capture_ns < 0 or frame.t_sent_ns < frame.t_capture_ns:
                self.rejects("frame_time", f"{key}: capture {frame.t_capture_ns} ns, "
                                               f"sent {frame.t_sent_ns} ns")
            else:
                self.tracker.queue_frame(frame)
                self.frames_in += 1
        if commands:
            self.take_commands(t_ns)
        self.tracker.process(t_ns)
        if frames:
            self.bus.publish(self._world_key, self.tracker.world(t_ns))
            self.published += 1

    def take_commands(self, t_ns: int) -> None:
        """Queue the commands our planner sent since the last call (``tracker.use_commands``);
        one stamped more than ``MAX_COMMAND_SKEW_NS`` from ``t_ns`` is refused."""
        if self._commands is None:
            return
        for key, cmd in self._commands.drain():
            reason = self._bad_command(key, cmd, t_ns)
            if reason:
                self.rejects(reason, f"{key}: {reason}")
            else:
                self.tracker.queue_command(self.team, cmd)

    @staticmethod
    def _bad_command(key: str, cmd: RobotCommand, t_ns: int) -> str:
        if key_id(key) != cmd.robot_id:
            return "command_key"
        if abs(cmd.t_ns - t_ns) > MAX_COMMAND_SKEW_NS:
            return "command_time"
        return ""  # speeds no robot could follow the tracker refuses itself

    def counts(self) -> dict[str, int]:
        """Rejects of this node by reason, bus decode errors and overflows, and the tracker's
        own counts (``vision.tracker.COUNTS``)."""
        out = dict(self.rejects.counts)
        inboxes = [("frame", self._frames)]
        if self._commands is not None:
            inboxes.append(("command", self._commands))
        for name, inbox in inboxes:
            out[f"{name}_undecodable"] = inbox.decode_errors
            out[f"{name}_overflow"] = inbox.overflowed
        out.update(self.tracker.counts)
        return out
