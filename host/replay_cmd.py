"""``smallsize replay FILE``: recorded material through the stack, chosen by what FILE is.

A bus recording (MCAP) or a league log (SSL_LOG_FILE), recognised by their first bytes, goes
back onto the bus or into CSV tables (``host/replay_recording_cmd.py``). Anything else is
footage: a video file or a folder of images sorted by name → detector → tracker → poses
(``--out`` CSV or JSON by suffix, ``vision.poses``), with ``--annotate`` a video or PNG folder of
what was seen (``vision.annotate``). Frame k is at k / fps (the video's rate, or ``--fps``).

Bad footage input (unreadable or truncated footage, an empty folder, a missing or malformed
calibration, a frame whose size differs from it, a camera id it lacks) is one ``smallsize:
error:`` line and exit status 2; the poses of every frame read before the problem are written
all the same.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from core.errors import UserError


def replay_kind(path: Path) -> str:
    """``mcap`` or ``ssl_log`` for a recording, ``footage`` for anything else that exists."""
    from host.replay_recording_cmd import recording_kind

    if not path.exists():
        raise UserError(f"{path}: no such file or folder")
    return recording_kind(path) or "footage"


def run_replay(args: argparse.Namespace) -> int:
    from host.config import load_stack

    path = Path(args.file)
    kind = replay_kind(path)
    overrides = list(args.overrides)
    if args.colours is not None:
        overrides.append(f"vision.colours={json.dumps(args.colours)}")
    if args.fps is not None:            # checked by the schema like every vision.fps
        overrides.append(f"vision.fps={json.dumps(args.fps)}")
    cfg = load_stack(args.config, overrides)
    if kind == "footage":
        return replay_footage(path, args, cfg)
    from host.replay_recording_cmd import replay_recording
    return replay_recording(path, kind, args, cfg)


VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".webm")


def _camera(calibration, camera_id: int | None, calib: str | None):
    """(camera id, camera model or None) of the footage, checked against the calibration."""
    from core.camera import CalibrationError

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


def replay_footage(path: Path, args: argparse.Namespace, cfg) -> int:
    """Footage → detector → tracker → poses (and the annotated frames)."""
    from tqdm import tqdm

    from core.camera import load_calibration
    from core.clock import NS_PER_S
    from core.geometry import field
    from host.process import say
    from host.vision_cmd import heights_of
    from vision.annotate import Annotator
    from vision.detector import Detector, FrameError
    from vision.poses import check_poses_path, detection_records, tracked_records, write_poses
    from vision.sources import footage_source
    from vision.tracker import Tracker

    if path.is_file() and path.suffix.lower() not in VIDEO_SUFFIXES:
        raise UserError(f"{path}: neither a recording (MCAP or SSL log) nor footage (a video "
                        f"file {', '.join(VIDEO_SUFFIXES)} or a folder of images)")
    out = check_poses_path(args.out) if args.out else None
    calibration = load_calibration(args.calib) if args.calib else None
    camera_id, camera = _camera(calibration, args.camera_id, args.calib)
    heights = heights_of(calibration)
    source = footage_source(path, camera_id, cfg.vision.fps)
    records = []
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
    from host.replay_recording_cmd import add_recording_arguments

    p = sub.add_parser("replay", help="a bus recording (MCAP) or league log (SSL_LOG_FILE) back "
                                      "onto the bus or into CSV tables; footage (video or "
                                      "image folder) → detector → tracker → poses")
    common(p)
    p.add_argument("file", metavar="FILE", help="MCAP recording, SSL log (.log, .log.gz), "
                                                "video file or folder of images (by name)")
    p.add_argument("--out", default=None, metavar="DIR|POSES",
                   help="recordings: write one CSV per message type into DIR instead of "
                        "republishing; footage: the poses file, .csv or .json "
                        "(frame,t_s,kind,team,id,x_m,y_m,theta_rad,confidence)")
    add_recording_arguments(p)
    g = p.add_argument_group("footage (video, image folder)")
    g.add_argument("--calib", default=None, metavar="CAL",
                   help="calibration TOML (none: pixel mode, positions in the image's top view)")
    g.add_argument("--fps", type=float, default=None,
                   help="frame rate (vision.fps; default: the video's; needed for an image "
                        "folder)")
    g.add_argument("--annotate", default=None, metavar="OUT",
                   help="draw ids, headings, the ball and trails: a video (.mp4, .avi) or a "
                        "folder of PNGs")
    g.add_argument("--colours", default=None, metavar="PROFILE",
                   help="colour profile name or file (vision.colours)")
    g.add_argument("--camera-id", type=int, default=None, dest="camera_id",
                   help="which camera of the calibration filmed the footage")
    g.add_argument("--detections", action="store_true",
                   help="write every frame's raw detections instead of the tracked poses")
    p.set_defaults(func=run_replay)
