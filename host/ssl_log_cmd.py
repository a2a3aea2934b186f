"""``smallsize ssl-log record OUT`` (bus vision and referee → a league log file that ssl-go-tools,
TIGERs' and ER-Force's log players read) and ``smallsize ssl-log show FILE`` (what a league log
holds, ours or theirs)."""

from __future__ import annotations

import argparse
import json
import time

PERIOD_S = 0.005


def run_record(args: argparse.Namespace) -> int:
    from core.bus import Bus, part_config
    from core.clocksync import EpochMap
    from core.msgs import DetectionFrame, GameState, VisionGeometry
    from core.ssl_log import LogExporter, LogWriter
    from host.config import load_stack
    from host.process import StopFlag, say, stack_keys

    cfg = load_stack(args.config, args.overrides)
    field_keys, _ = stack_keys(cfg)
    with StopFlag(args.duration) as stop, Bus(part_config(cfg.bus), identity="operator") as bus, \
            LogWriter(args.out) as writer:
        frames = bus.queue(field_keys.detection("*"), DetectionFrame, maxlen=100_000)
        geometry = bus.queue(field_keys.geometry, VisionGeometry, maxlen=1000)
        referee = bus.queue(field_keys.referee, GameState, maxlen=10_000)
        exporter = LogExporter(writer, EpochMap.now())
        say("ssl-log", f"recording {field_keys.detection('*')}, {field_keys.geometry} and "
                       f"{field_keys.referee} into {args.out}")
        while True:
            done = stop.wait(PERIOD_S)
            now = time.monotonic_ns()
            for _, frame in frames.drain():
                exporter.detection(frame, now)
            for _, geom in geometry.drain():
                exporter.geometry(geom, now)
            for _, state in referee.drain():
                exporter.game_state(state, now)
            if done:
                break
    say("ssl-log", f"stopped ({stop.signal_name or 'duration'}): {writer.records} records in "
                   f"{args.out}")
    return 0


def run_show(args: argparse.Namespace) -> int:
    from core.msgs import DetectionFrame, GameState, VisionGeometry
    from core.ssl_log import LogReader, MessageType, league_messages

    counts: dict[str, int] = {}
    rejected: dict[str, int] = {}
    first = last = None
    with LogReader(args.file) as reader:
        def stamped():
            nonlocal first, last
            for rec in reader:
                name = (MessageType(rec.message_type).name
                        if rec.message_type in MessageType._value2member_map_
                        else f"type {rec.message_type}")
                counts[name] = counts.get(name, 0) + 1
                first = rec.timestamp_ns if first is None else first
                last = rec.timestamp_ns
                yield rec

        kinds = {DetectionFrame: "detections", VisionGeometry: "geometry", GameState: "referee"}
        messages: dict[str, int] = {}
        for _, msg in league_messages(stamped(), rejected):
            kind = kinds[type(msg)]
            messages[kind] = messages.get(kind, 0) + 1
        summary = {"file": str(args.file), "version": reader.version,
                   "records": reader.records, "types": counts, "messages": messages,
                   "rejected": rejected,
                   "duration_s": (last - first) / 1e9 if first is not None else 0.0,
                   "truncated": reader.problem or None}
    print(json.dumps(summary, indent=None if args.json else 2))
    return 0


def add_parsers(sub, common) -> None:
    """The ``ssl-log`` command (``common`` adds --config / --set)."""
    p = sub.add_parser("ssl-log", help="league log files (SSL_LOG_FILE): record ours, show any")
    log_sub = p.add_subparsers(dest="ssl_log_command", metavar="LOGCOMMAND", required=True)
    q = log_sub.add_parser("record", help="bus detections, geometry and referee → SSL log file "
                                          "(gzip when OUT ends in .gz)")
    common(q)
    q.add_argument("out", metavar="OUT")
    q.add_argument("--duration", type=float, default=None, metavar="SECONDS")
    q.set_defaults(func=run_record)
    q = log_sub.add_parser("show", help="summary of an SSL log file (plain or gzip) as JSON")
    q.add_argument("file", metavar="FILE")
    q.add_argument("--json", action="store_true", help="one line of JSON")
    q.set_defaults(func=run_show)
