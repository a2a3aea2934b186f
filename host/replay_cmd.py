"""``smallsize replay FILE``: recorded material through the stack, chosen by what FILE is.

A bus recording (MCAP) or a league log (SSL_LOG_FILE), recognised by their first bytes, goes
back onto the bus or into CSV tables (``host/replay_recording_cmd.py``). Anything else is
footage (a video file or a folder of images), the vision issue's branch.
"""

from __future__ import annotations

import argparse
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
    cfg = load_stack(args.config, args.overrides)
    if kind == "footage":
        return replay_footage(path, args, cfg)
    from host.replay_recording_cmd import replay_recording
    return replay_recording(path, kind, args, cfg)


VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".webm")


def replay_footage(path: Path, args: argparse.Namespace, cfg) -> int:
    if path.is_file() and path.suffix.lower() not in VIDEO_SUFFIXES:
        raise UserError(f"{path}: neither a recording (MCAP or SSL log) nor footage (a video "
                        "file or a folder of images)")
    print("smallsize replay: footage replay comes with the vision issue; recordings (MCAP, "
          "SSL log) replay here.", file=sys.stderr)
    return 3


def add_parser(sub: argparse._SubParsersAction, common) -> None:
    """The ``replay`` command's parser."""
    from host.replay_recording_cmd import add_recording_arguments

    p = sub.add_parser("replay", help="a bus recording (MCAP) or league log (SSL_LOG_FILE) back "
                                      "onto the bus or into CSV tables; footage → tracker")
    common(p)
    p.add_argument("file", metavar="FILE", help="MCAP recording, SSL log (.log, .log.gz), "
                                                "video file or folder of images")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="recordings: write one CSV per message type into DIR instead of "
                        "republishing")
    add_recording_arguments(p)
    p.set_defaults(func=run_replay)
