"""``smallsize vision``: the camera vision process, publishing ``{field}/vision/detection/{cam}``.

The source comes from ``[vision]`` (``vision.config.VisionConfig``); ``--source``, ``--path``,
``--calib``, ``--colours``, ``--fps`` and ``--camera-id`` are sugar for its keys. Footage (video,
folder) is played at its frame rate like a live camera and stamped on the monotonic clock. Runs
until SIGINT, SIGTERM, ``--duration`` or the end of the footage; the source and the bus are
closed on every way out.

``--calib bus`` takes the camera models from the VisionGeometry on ``{field}/vision/geometry``
instead of a file (``smallsize sim serve`` repeats its rig's there): the process waits for the
first one before it reads frames and follows later changes; objects are projected at the
profile's robot height and ball radius, as the simulator draws them.
"""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the parser is built without importing OpenCV, Zenoh or the detector
    from core.bus import Bus
    from core.camera import Calibration
    from core.keys import FieldKeys
    from host.config import StackConfig
    from vision.detector import ObjectHeights
    from vision.sources import FrameSource

#: How long one read waits for a frame before the loop checks for a stop again.
READ_TIMEOUT_S = 0.05

#: the ``vision.calibration`` value that takes the camera models from the bus's geometry
BUS_CALIBRATION = "bus"

#: command-line options that stand for ``vision.*`` keys
SUGAR = {"source": "source", "path": "path", "calib": "calibration", "colours": "colours",
         "fps": "fps", "camera_id": "camera_id"}


def vision_overrides(args: argparse.Namespace) -> list[str]:
    """``--set`` items for the options given (they override profiles and earlier ``--set``)."""
    out = []
    for option, key in SUGAR.items():
        value = getattr(args, option, None)
        if value is not None:
            out.append(f"vision.{key}={json.dumps(value)}")
    return out


def open_source(cfg: StackConfig, bus: Bus, field_keys: FieldKeys,
                cameras: dict | None) -> tuple[FrameSource, dict | None]:
    """The configured source and the cameras it is calibrated with (None: pixel mode)."""
    from core.config import ConfigError
    from core.geometry import field
    from vision.sources import BusFrameSource, PacedSource, VideoSource, footage_source

    vc = cfg.vision
    if vc.source == "bus":
        return BusFrameSource(bus, field_keys, None if cameras is None else sorted(cameras)), \
            cameras
    if vc.source == "sim":
        from sim.frames import RenderedSource

        src = RenderedSource(bus, field(cfg.field.division), cfg.sim_camera, cfg.robot,
                             field_keys, seed=cfg.sim.seed)
        return src, cameras if cameras is not None else src.cameras
    if not vc.path:
        raise ConfigError(f"vision.path: the {vc.source} source needs a path (--path)")
    if vc.source == "camera":
        try:
            device = int(vc.path)
        except ValueError:
            raise ConfigError(f"vision.path: camera device {vc.path!r} must be an index "
                              "(0, 1, ...)") from None
        return VideoSource(camera_id=vc.camera_id, device=device), cameras
    return PacedSource(footage_source(vc.path, vc.camera_id, vc.fps)), cameras


def heights_of(calibration: Calibration | None) -> ObjectHeights:
    """Object heights from the calibration file, else the file format's defaults."""
    from vision.detector import ObjectHeights, default_heights

    if calibration is None:
        return default_heights()
    return ObjectHeights(robot_height_m=calibration.robot_height_m,
                         ball_height_m=calibration.ball_height_m)


def stack_heights(cfg: StackConfig) -> ObjectHeights:
    """Where the simulator of this profile draws the patterns and the ball's centre: our robots
    at their (per-robot) configs' height, the other team's at ``robot``'s, the ball at its
    radius (as ``smallsize sim serve`` builds its robots)."""
    from core.config import ConfigError
    from vision.detector import ObjectHeights

    ours = {c.height_m for c in cfg.robot_configs(cfg.team.robot_ids).values()}
    if len(ours) > 1:
        raise ConfigError(f"robots: our robots' height_m differ ({sorted(ours)}); vision sees "
                          "a team at one height")
    other = "yellow" if cfg.team.color == "blue" else "blue"
    return ObjectHeights(robot_height_m={cfg.team.color: ours.pop() if ours else
                                         cfg.robot.height_m, other: cfg.robot.height_m},
                         ball_height_m=cfg.sim.ball.radius_m)


def run_vision(args: argparse.Namespace) -> int:
    from core.bus import Bus, part_config
    from core.camera import load_calibration
    from core.clock import MonotonicClock
    from core.geometry import field
    from host.config import load_stack
    from host.process import StopFlag, say, stack_keys
    from host.runtime import freeze_heap
    from vision.node import BusCameras, VisionNode
    from vision.sources import BusFrameSource

    cfg = load_stack(args.config, [*args.overrides, *vision_overrides(args)])
    field_keys, _ = stack_keys(cfg)
    vc = cfg.vision
    from_bus = vc.calibration == BUS_CALIBRATION
    calibration = load_calibration(vc.calibration) if vc.calibration and not from_bus else None
    cameras = None if calibration is None else dict(calibration.cameras)
    heights = stack_heights(cfg) if from_bus else heights_of(calibration)
    geometry = field(cfg.field.division)
    clock = MonotonicClock()
    node = source = None
    rejects: dict[str, int] = {}
    with StopFlag(args.duration) as stop, Bus(part_config(cfg.bus)) as bus:
        follow = BusCameras(bus, field_keys) if from_bus else None
        if follow is not None:
            say("vision", f"waiting for the cameras' calibrations on {follow.key}")
            while not follow.poll() and not stop.wait(READ_TIMEOUT_S):
                pass
            cameras = follow.cameras
        if not stop():
            source, cameras = open_source(cfg, bus, field_keys, cameras)
            try:
                node = VisionNode(bus, source, cameras, heights, vc.detector, vc.colours,
                                  geometry, field_keys, read_timeout_s=READ_TIMEOUT_S,
                                  clock=clock)
                mode = (f"cameras {sorted(cameras)}" if cameras is not None
                        else "pixel mode (no calibration)")
                say("vision", f"source {vc.source}{' ' + vc.path if vc.path else ''}, {mode}"
                              f"{' from ' + follow.key if follow else ''}, publishing "
                              f"{field_keys.detection('*')}")
                freeze_heap()
                while not stop() and not source.finished:
                    if follow is not None and follow.poll():
                        node.set_cameras(follow.cameras)
                        if isinstance(source, BusFrameSource):
                            source.cameras = set(follow.cameras)
                        say("vision", f"new calibrations from {follow.key}: cameras "
                                      f"{sorted(follow.cameras)}")
                    node.tick(clock.now_ns())
            finally:
                source.close()
            rejects.update(node.rejects.counts)
            rejects.update({f"source_{k}": v
                            for k, v in getattr(source, "rejected", {}).items()})
        if follow is not None:
            rejects.update({f"geometry_{k}": v for k, v in follow.rejects.counts.items()})
        finished = source is not None and source.finished
        why = stop.signal_name or ("end of footage" if finished else "duration")
        detected = node.frames_detected if node is not None else 0
        say("vision", f"stopped ({why}): {detected} frames detected, rejected "
                      f"{rejects or 'none'}, {bus.callback_errors} callback errors")
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Our own vision's options of ``smallsize vision`` (sugar for ``vision.*`` keys)."""
    p.add_argument("--source", choices=["bus", "camera", "video", "folder", "sim"],
                   default=None, help="where frames come from (vision.source, default bus)")
    p.add_argument("--path", default=None, metavar="PATH",
                   help="video file, image folder or camera device index (vision.path)")
    p.add_argument("--calib", default=None, metavar="CAL",
                   help="calibration TOML, or 'bus' for the cameras of the geometry on "
                        "{field}/vision/geometry (vision.calibration; none: pixel mode)")
    p.add_argument("--colours", default=None, metavar="PROFILE",
                   help="colour profile name or file (vision.colours)")
    p.add_argument("--fps", type=float, default=None,
                   help="frame rate of the footage (vision.fps; default: the video's)")
    p.add_argument("--camera-id", type=int, default=None, dest="camera_id",
                   help="camera id of a one-camera source (vision.camera_id)")
