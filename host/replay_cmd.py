"""``smallsize replay FILE``: recorded material through the stack, chosen by what FILE is.

Footage (a video file, or a folder of images sorted by name) → detector → tracker → poses
(``--out`` CSV or JSON by suffix, ``vision.poses``), with ``--annotate`` a video or PNG folder of
what was seen (``vision.annotate``). Frame k is at k / fps (the video's rate, or ``--fps``).
Recordings of the bus (MCAP) and SSL log files will be further branches of ``replay_kind``.

Bad input (unreadable or truncated footage, an empty folder, a missing or malformed calibration,
a frame whose size differs from it, a camera id it lacks) is one ``smallsize: error:`` line and
exit status 2; the poses of every frame read before the problem are written all the same.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tqdm import tqdm

from core.camera import Calibration, CalibrationError, load_calibration
from core.clock import NS_PER_S
from core.errors import UserError
from core.geometry import field
from host.config import StackConfig, load_stack
from host.process import say
from host.vision_cmd import heights_of
from vision.annotate import Annotator
from vision.detector import Detector, FrameError
from vision.poses import (
    PoseRecord,
    check_poses_path,
    detection_records,
    tracked_records,
    write_poses,
)
from vision.sources import footage_source
from vision.tracker import Tracker


def replay_kind(path: Path) -> str:
    """What ``smallsize replay`` does with ``path``: ``footage`` for a folder or a video file."""
    return "footage"


def run_replay(args: argparse.Namespace) -> int:
    path = Path(args.file)
    kind = replay_kind(path)
    overrides = list(args.overrides)
    if args.colours is not None:
        overrides.append(f"vision.colours={json.dumps(args.colours)}")
    cfg = load_stack(args.config, overrides)
    if kind == "footage":
        return replay_footage(path, args, cfg)
    raise UserError(f"{path}: cannot replay a {kind}")


def _camera(calibration: Calibration | None, camera_id: int | None, calib: str | None):
    """(camera id, camera model or None) of the footage, checked against the calibration."""
    if calibration is None:
        return (camera_id or 0), None
    ids = sorted(calibration.cameras)
    if camera_id is None:
        if len(ids) > 1:
            raise CalibrationError(f"{calib}: has cameras {ids}; say which one filmed this "
                                   "footage with --camera-id")
        camera_id = ids[0]
    if camera_id not in calibration.cameras:
        raise CalibrationError(f"{calib}: key 'camera_id': no camera {camera_id} (it has {ids})")
    return camera_id, calibration.cameras[camera_id]


def replay_footage(path: Path, args: argparse.Namespace, cfg: StackConfig) -> int:
    out = check_poses_path(args.out) if args.out else None
    calibration = load_calibration(args.calib) if args.calib else None
    camera_id, camera = _camera(calibration, args.camera_id, args.calib)
    heights = heights_of(calibration)
    source = footage_source(path, camera_id, args.fps)
    records: list[PoseRecord] = []
    annotator = None
    frames = 0
    try:
        detector = Detector(cfg.vision.detector, camera, heights, cfg.vision.colours,
                            field(cfg.field.division))
        detector.camera_id = camera_id
        tracker = Tracker(cfg.tracker)
        if args.annotate:
            annotator = Annotator(args.annotate, source.fps, camera,
                                  dict(heights.robot_height_m))
        bar = tqdm(total=source.declared_frames, unit="frame", desc=path.name, leave=False,
                   disable=not sys.stderr.isatty())
        try:
            while not source.finished:
                for frame in source.read():
                    try:
                        det = detector.detect(frame.image, frame.t_capture_ns,
                                              frame.frame_number)
                    except FrameError as exc:
                        raise FrameError(f"{frame.name}: {exc}") from None
                    t_s = frame.t_capture_ns / NS_PER_S
                    if args.detections:
                        records += detection_records(det)
                    else:
                        tracker.queue_frame(det)
                        tracker.process(frame.t_capture_ns)
                        world = tracker.world(frame.t_capture_ns)
                        records += tracked_records(frame.frame_number, t_s, world,
                                                   tracker.last_seen())
                    if annotator is not None:
                        annotator.write(annotator.draw(frame.image, det))
                    frames += 1
                    bar.update()
        finally:
            bar.close()
    finally:
        source.close()
        if annotator is not None:
            annotator.close()
        if out is not None:
            n = write_poses(out, records)
            say("replay", f"{frames} frames read, {n} poses written to {out}")
    if out is None:
        say("replay", f"{frames} frames read, {len(records)} poses (no --out given)")
    return 0


def add_parser(sub: argparse._SubParsersAction, common) -> None:
    """The ``replay`` command's parser."""
    p = sub.add_parser("replay", help="recorded footage (video or image folder) → detector → "
                                      "tracker → poses (CSV or JSON), optional annotated video")
    common(p)
    p.add_argument("file", metavar="FOOTAGE", help="video file or folder of images (by name)")
    p.add_argument("--calib", default=None, metavar="CAL",
                   help="calibration TOML (none: pixel mode, positions in the image's top view)")
    p.add_argument("--out", default=None, metavar="POSES",
                   help="poses file: .csv or .json (frame,t_s,kind,team,id,x_m,y_m,theta_rad,"
                        "confidence)")
    p.add_argument("--fps", type=float, default=None,
                   help="frame rate (default: the video's; needed for an image folder)")
    p.add_argument("--annotate", default=None, metavar="OUT",
                   help="draw ids, headings, the ball and trails: a video (.mp4, .avi) or a "
                        "folder of PNGs")
    p.add_argument("--colours", default=None, metavar="PROFILE",
                   help="colour profile name or file (vision.colours)")
    p.add_argument("--camera-id", type=int, default=None, dest="camera_id",
                   help="which camera of the calibration filmed the footage")
    p.add_argument("--detections", action="store_true",
                   help="write every frame's raw detections instead of the tracked poses")
    p.set_defaults(func=run_replay)
