"""``smallsize replay RECORDING``: a bus recording (MCAP) or a league log (SSL_LOG_FILE) back onto
the bus, or into CSV tables (``--out DIR``).

Republishing: messages go out on the keys they were recorded on (a league log's on this config's
field keys) at ``--speed`` × the recording's pace, each re-stamped to the replay's clock (this
machine's monotonic clock, the one live processes use): an instant ``t`` of a message recorded at
log time ``L`` goes out as ``now + (t − L) / speed`` when it is published, so the tracker, planner
and UI see fresh data of the recorded age. Orders to robots and the radio link (``goal``,
``command``, ``operator``, ``wheels``, ``telemetry``) are left out unless ``--topics`` names them:
a replay never drives live robots by itself. ``{field}/replay/control`` (``ReplayControl`` →
``ReplayState``) pauses, resumes, seeks and changes the speed while it runs.

``--out DIR`` reads the whole recording without a bus and writes one CSV per message type
(``DetectionFrame.csv``; the robots of each frame in ``DetectionFrame.robots.csv``, joined by
``parent_row``), with a progress bar.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import msgspec
from tqdm import tqdm

from core import msgs
from core.clock import NS_PER_S, Clock, MonotonicClock
from core.codec import CodecError, decode, encode
from core.config import ConfigError
from core.keys import FieldKeys, TeamKeys
from core.mcap_log import (
    DRIVING,
    TOPIC_NAMES,
    RecordingError,
    RecordingReader,
    TopicMap,
    bus_topics,
    from_record,
    is_mcap,
)
from core.ssl_log import LogFileError, LogReader, is_ssl_log, league_messages
from host.config import StackConfig
from host.process import StopFlag, say, stack_keys

PACE_NS = 1_000_000      # the replay loop's period: control answered and messages sent this often
#: Messages sent per loop turn at most, so control queries are answered even at high speed.
MAX_BURST = 5000


def recording_kind(path: Path) -> str | None:
    """``mcap`` or ``ssl_log`` when ``path`` is a file of that kind (by its first bytes), else
    None (footage, or something we cannot replay)."""
    if not path.is_file():
        return None
    if is_mcap(path):
        return "mcap"
    if is_ssl_log(path):
        return "ssl_log"
    return None


# --- sources -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Item:
    """One message to replay: log time, key, topic name, and the message (or raw bytes)."""

    log_time_ns: int
    key: str
    topic: str
    value: msgs.Msg | bytes


class McapSource:
    """A bus recording: messages decoded from their JSON records, topics from the recording's
    metadata (its field and team prefixes), seekable by chunk."""

    def __init__(self, path: Path) -> None:
        self.reader = RecordingReader(path)
        meta = self.reader.metadata
        if self.reader.start_ns is None:
            problem = "; ".join(self.reader.warnings) or "it holds no message"
            self.reader.close()
            raise RecordingError(f"{path}: nothing to replay: {problem}")
        try:
            field_keys = FieldKeys(meta.get("field_prefix") or FieldKeys().prefix)
            team = meta.get("team", "blue")
            team = team if team in ("blue", "yellow") else "blue"
            other = "yellow" if team == "blue" else "blue"
            teams = [TeamKeys(team, meta.get("team_prefix", "")), TeamKeys(other)]
        except ValueError:
            field_keys, teams = FieldKeys(), [TeamKeys("blue"), TeamKeys("yellow")]
        self.topics = TopicMap(bus_topics(field_keys, teams))
        self.start_ns = self.reader.start_ns
        self.end_ns = self.reader.end_ns or self.start_ns
        self.count = self.reader.message_count
        self.rejected = 0

    def items(self, from_ns: int | None = None) -> Iterator[Item]:
        for rec in self.reader.messages(from_ns):
            try:
                value = from_record(rec.schema, rec.data)
            except CodecError:
                self.rejected += 1
                continue
            topic = self.topics(rec.key)
            yield Item(rec.log_time_ns, rec.key, topic.name if topic else "other", value)

    @property
    def warnings(self) -> list[str]:
        return self.reader.warnings

    def close(self) -> None:
        self.reader.close()


class SslLogSource:
    """A league log: vision detections, geometry and referee states on this config's field keys,
    timed on the log's receive clock (``core.ssl_log.league_messages``); held in memory."""

    def __init__(self, path: Path, field_keys: FieldKeys) -> None:
        rejected: dict[str, int] = {}
        self._items: list[Item] = []
        with LogReader(path) as reader:
            for t_ns, msg in league_messages(reader, rejected):
                if isinstance(msg, msgs.DetectionFrame):
                    item = Item(t_ns, field_keys.detection(msg.camera_id), "detection", msg)
                elif isinstance(msg, msgs.VisionGeometry):
                    item = Item(t_ns, field_keys.geometry, "geometry", msg)
                else:
                    item = Item(t_ns, field_keys.referee, "referee", msg)
                self._items.append(item)
            problem = reader.problem
        self.warnings = [problem] if problem else []
        if not self._items:
            raise LogFileError(f"{path}: nothing to replay: "
                               f"{problem or 'no vision or referee record'}")
        self._items.sort(key=lambda i: i.log_time_ns)
        self.start_ns = self._items[0].log_time_ns
        self.end_ns = self._items[-1].log_time_ns
        self.count = len(self._items)
        self.rejected = sum(rejected.values())

    def items(self, from_ns: int | None = None) -> Iterator[Item]:
        start = 0
        if from_ns is not None:
            import bisect
            start = bisect.bisect_left([i.log_time_ns for i in self._items], from_ns)
        yield from self._items[start:]

    def close(self) -> None:
        pass


def open_source(path: Path, kind: str, field_keys: FieldKeys) -> McapSource | SslLogSource:
    return McapSource(path) if kind == "mcap" else SslLogSource(path, field_keys)


# --- republishing --------------------------------------------------------------------------------

def topic_selection(topics: str | None, skip: str | None) -> frozenset[str]:
    """The topic names to republish: ``topics`` (comma-separated) or every topic but the driving
    ones, less ``skip``. Unknown names are a ConfigError naming the option."""
    def names(text: str | None, option: str) -> set[str]:
        out = {n.strip() for n in (text or "").split(",") if n.strip()}
        unknown = out - set(TOPIC_NAMES)
        if unknown:
            raise ConfigError(f"{option}: unknown topic {', '.join(sorted(unknown))}; topics: "
                              f"{', '.join(TOPIC_NAMES)}")
        return out
    chosen = names(topics, "--topics") or (set(TOPIC_NAMES) - DRIVING)
    return frozenset(chosen - names(skip, "--skip"))


class Replayer:
    """Plays a source onto a bus on ``clock``; ``turn()`` does one loop turn.

    The replay position (log time) runs at ``speed`` × the clock while not paused; each turn sends
    every selected message whose log time the position has reached, re-stamped (module docstring),
    and answers the control queries. ``finished`` once the last message went out.
    """

    def __init__(self, bus: Any, source: McapSource | SslLogSource, field_keys: FieldKeys,
                 clock: Clock, selected: frozenset[str], speed: float = 1.0,
                 start_s: float = 0.0, paused: bool = False) -> None:
        self.bus = bus
        self.source = source
        self.clock = clock
        self.selected = selected
        self.speed = speed
        self.paused = paused
        self.published = 0
        self.left_out = 0
        self.finished = False
        self._control = bus.queryable(field_keys.replay_control)
        self.duration_ns = source.end_ns - source.start_ns
        self._seek(round(start_s * NS_PER_S))

    @property
    def position_ns(self) -> int:
        """Where the replay stands, in log time since the recording's first message."""
        if self.paused or self.finished:
            return self._pos_ns
        return min(self.duration_ns, self._pos_ns
                   + round((self.clock.now_ns() - self._anchor_ns) * self.speed))

    def _seek(self, offset_ns: int) -> None:
        self._pos_ns = max(0, min(offset_ns, self.duration_ns))
        self._anchor_ns = self.clock.now_ns()
        self._items = self.source.items(self.source.start_ns + self._pos_ns)
        self._next: Item | None = next(self._items, None)
        self.finished = self._next is None

    def _rebase(self) -> None:
        """Fix the position before a change of speed or pause state."""
        self._pos_ns = self.position_ns
        self._anchor_ns = self.clock.now_ns()

    def state(self, ok: bool = True, error: str = "") -> msgs.ReplayState:
        return msgs.ReplayState(ok=ok, t_ns=self.clock.now_ns(),
                                position_s=self.position_ns / NS_PER_S,
                                duration_s=self.duration_ns / NS_PER_S, paused=self.paused,
                                speed=self.speed, finished=self.finished, error=error)

    def apply(self, cmd: msgs.ReplayControl) -> None:
        match cmd.op:
            case "pause":
                self._rebase()
                self.paused = True
            case "resume":
                self._rebase()
                self.paused = False
            case "seek":
                self._seek(round(cmd.position_s * NS_PER_S))
            case "speed":
                self._rebase()
                self.speed = cmd.speed
            case "state":
                pass

    def serve_control(self) -> None:
        for request in self._control.drain():
            try:
                self.apply(decode(msgs.ReplayControl, request.payload))
                reply = self.state()
            except CodecError as exc:
                reply = self.state(ok=False, error=str(exc))
            request.reply(encode(reply))

    def turn(self) -> None:
        """Answer control, then send what is due."""
        self.serve_control()
        if self.paused or self.finished:
            return
        due_ns = self.source.start_ns + self.position_ns
        now = self.clock.now_ns()
        speed = self.speed
        for _ in range(MAX_BURST):
            item = self._next
            if item is None or item.log_time_ns > due_ns:
                break
            self._send(item, now, speed)
            self._next = next(self._items, None)
        if self._next is None:
            self._pos_ns = self.duration_ns
            self.finished = True

    def _send(self, item: Item, now: int, speed: float) -> None:
        if item.topic not in self.selected:
            self.left_out += 1
            return
        value = item.value
        if isinstance(value, bytes):
            self.bus.put(item.key, value)
        else:
            log_t = item.log_time_ns
            self.bus.publish(item.key, msgs.restamp(
                value, lambda t: now + round((t - log_t) / speed)))
        self.published += 1


# --- CSV tables ----------------------------------------------------------------------------------

@dataclass
class _Layout:
    columns: list[tuple[str, tuple[str, ...]]]      # column name, attribute path
    children: list[tuple[str, type]]                 # tuple-of-Struct field, element type


def _layout(kind: type) -> _Layout:
    layout = _Layout([], [])

    def walk(info: Any, path: tuple[str, ...]) -> None:
        for f in info.fields:
            t = f.type
            p = (*path, f.name)
            name = ".".join(p)
            if isinstance(t, msgspec.inspect.UnionType):
                structs = [u for u in t.types if isinstance(u, msgspec.inspect.StructType)]
                others = [u for u in t.types if not isinstance(u, (msgspec.inspect.StructType,
                                                                   msgspec.inspect.NoneType))]
                if len(structs) == 1 and not others:
                    t = structs[0]
            if isinstance(t, msgspec.inspect.StructType) and t.cls.__struct_fields__:
                walk(t, p)
            elif (not path and isinstance(t, msgspec.inspect.VarTupleType)
                  and isinstance(t.item_type, msgspec.inspect.StructType)):
                layout.children.append((f.name, t.item_type.cls))
            else:
                layout.columns.append((name, p))

    walk(msgspec.inspect.type_info(kind), ())
    return layout


def _cell(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, Enum):
        return value.name
    if isinstance(value, bytes):
        return f"{len(value)} bytes"
    if isinstance(value, (tuple, list, msgspec.Struct)):
        return json.dumps(msgspec.to_builtins(value))
    return value


def _get(obj: Any, path: tuple[str, ...]) -> Any:
    for name in path:
        if obj is None:
            return None
        obj = getattr(obj, name)
    return obj


class CsvTables:
    """One CSV per message type under ``out``; children of tuple-of-Struct fields in
    ``{Type}.{field}.csv`` with the parent's row number. Raw packets get their hex bytes and,
    when they decode, their fields (``core.packet``)."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self._files: dict[str, Any] = {}
        self._writers: dict[str, Any] = {}
        self._rows: dict[str, int] = {}
        self._layouts: dict[type, _Layout] = {}

    def _writer(self, name: str, header: list[str]) -> tuple[Any, int]:
        w = self._writers.get(name)
        if w is None:
            fh = open(self.out / f"{name}.csv", "w", newline="")  # noqa: SIM115
            self._files[name] = fh
            w = self._writers[name] = csv.writer(fh)
            w.writerow(header)
            self._rows[name] = 0
        row = self._rows[name]
        self._rows[name] = row + 1
        return w, row

    def _struct_row(self, name: str, obj: Any, lead: list[str], lead_values: list[Any]) -> int:
        kind = type(obj)
        layout = self._layouts.get(kind)
        if layout is None:
            layout = self._layouts[kind] = _layout(kind)
        w, row = self._writer(name, [*lead, *(c for c, _ in layout.columns)])
        w.writerow([*lead_values, *(_cell(_get(obj, p)) for _, p in layout.columns)])
        for field_name, _ in layout.children:
            for index, child in enumerate(getattr(obj, field_name)):
                self._struct_row(f"{name}.{field_name}", child,
                                 ["log_time_s", "key", "parent_row", "index"],
                                 [*lead_values[:2], row, index])
        return row

    def add(self, item: Item) -> None:
        lead = ["log_time_s", "key"]
        values = [f"{item.log_time_ns / NS_PER_S:.9f}", item.key]
        value = item.value
        if isinstance(value, bytes):
            from core import packet
            decoded: Any = None
            try:
                decoded = (packet.decode_wheels(value) if item.topic == "wheels"
                           else packet.decode_telemetry(value) if item.topic == "telemetry"
                           else None)
            except packet.PacketError:
                decoded = None
            name = {"wheels": "WheelPacket", "telemetry": "TelemetryPacket"}.get(item.topic,
                                                                                  "Bytes")
            if decoded is not None:
                self._struct_row(name, decoded, [*lead, "hex"], [*values, value.hex()])
            else:
                w, _ = self._writer(name, [*lead, "hex"])
                w.writerow([*values, value.hex()])
            return
        self._struct_row(type(value).__name__, value, lead, values)

    def close(self) -> dict[str, int]:
        for fh in self._files.values():
            fh.close()
        return dict(self._rows)


def export_csv(source: McapSource | SslLogSource, out: Path, name: str) -> dict[str, int]:
    """Every message of ``source`` into CSV tables under ``out``; rows per table."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot create the folder: {exc.strerror}") from None
    tables = CsvTables(out)
    bar = tqdm(total=source.count, unit="msg", desc=name, leave=False,
               disable=not sys.stderr.isatty())
    try:
        for item in source.items():
            tables.add(item)
            bar.update()
    finally:
        bar.close()
        rows = tables.close()
    return rows


# --- the command ---------------------------------------------------------------------------------

def add_recording_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``replay`` for recordings (``--out`` is shared with footage replay)."""
    g = p.add_argument_group("recordings (MCAP, SSL log)")
    g.add_argument("--speed", type=float, default=1.0,
                   help=f"× the recording's pace (default 1; from {msgs.REPLAY_SPEEDS[0]:g} to "
                        f"{msgs.REPLAY_SPEEDS[1]:g})")
    g.add_argument("--topics", default=None, metavar="NAMES",
                   help="republish only these topics, comma-separated (naming goal, command, "
                        f"operator, wheels or telemetry is the only way to republish them); "
                        f"topics: {', '.join(TOPIC_NAMES)}")
    g.add_argument("--skip", default=None, metavar="NAMES",
                   help="leave these topics out, comma-separated (e.g. world, to let a live "
                        "tracker publish its own)")
    g.add_argument("--start", type=float, default=0.0, metavar="SECONDS",
                   help="begin this far into the recording")
    g.add_argument("--paused", action="store_true",
                   help="start paused (resume through {field}/replay/control)")
    g.add_argument("--hold", action="store_true",
                   help="at the end stay for seeks until Ctrl-C or SIGTERM")
    g.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="stop after this much wall time")


def replay_recording(path: Path, kind: str, args: argparse.Namespace,
                     cfg: StackConfig) -> int:
    field_keys, _ = stack_keys(cfg)
    lo, hi = msgs.REPLAY_SPEEDS
    if not lo <= args.speed <= hi:
        raise ConfigError(f"--speed: must be from {lo:g} to {hi:g}, got {args.speed}")
    if not args.start >= 0:
        raise ConfigError(f"--start: must be ≥ 0 seconds, got {args.start}")
    selected = topic_selection(args.topics, args.skip)
    source = open_source(path, kind, field_keys)
    try:
        for warning in source.warnings:
            say("replay", f"warning: {path}: {warning}")
        if args.out:
            rows = export_csv(source, Path(args.out), path.name)
            say("replay", f"{source.count} messages of {path} into {len(rows)} tables in "
                          f"{args.out}: " + ", ".join(f"{k} {v}" for k, v in sorted(rows.items())))
            return 0
        return _republish(source, path, field_keys, cfg, args, selected)
    finally:
        source.close()


def _republish(source: McapSource | SslLogSource, path: Path, field_keys: FieldKeys,
               cfg: StackConfig, args: argparse.Namespace, selected: frozenset[str]) -> int:
    from core.bus import Bus, part_config
    from host.runtime import run_paced

    bus_cfg = part_config(cfg.bus)
    clock = MonotonicClock()
    with StopFlag(args.duration) as stop, Bus(bus_cfg, identity="replay") as bus:
        player = Replayer(bus, source, field_keys, clock, selected, args.speed, args.start,
                          args.paused)
        left = sorted(set(TOPIC_NAMES) - selected)
        say("replay", f"{path}: {source.count} messages over {player.duration_ns / NS_PER_S:.1f} "
                      f"s at {args.speed:g}×, control on {field_keys.replay_control}; leaving "
                      f"out {', '.join(left) or 'nothing'}; bus {bus_cfg.mode}, connect "
                      f"{', '.join(bus_cfg.connect) or '-'}")

        def done() -> bool:
            return stop() or (player.finished and not args.hold)

        run_paced(lambda _t: player.turn(), PACE_NS, clock, done)
    say("replay", f"stopped ({stop.signal_name or ('end' if player.finished else 'duration')}): "
                  f"{player.published} messages republished, {player.left_out} left out, "
                  f"{source.rejected} unreadable")
    return 0
