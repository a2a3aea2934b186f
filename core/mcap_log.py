"""Bus recordings as MCAP files: every message with its key, time and schema.

MCAP is the robotics log container that Foxglove and the ROS 2 tools read. One channel per bus key
(its topic is the key), one schema per message type. Messages are stored as JSON (``core.codec``'s
JSON form of the ``core.msgs`` Struct) under a JSON Schema generated from the Struct with
``msgspec.json.schema`` (references inlined, so a viewer needs nothing else), named
``smallsize.<Type>``. Radio packets are stored as they travelled, ``{"data": <base64>}`` under
``smallsize.WheelPacket`` / ``smallsize.TelemetryPacket`` (layout in docs/radio-protocol.md).
Rendered camera frames (JPEG or PNG) are ``foxglove.CompressedImage`` messages, which a viewer
shows as images, with our frame fields beside Foxglove's. Keys no topic names are kept as raw
bytes (``smallsize.Bytes``), and so are payloads that do not decode as their topic's type
(``smallsize.Undecodable``): a recording loses nothing the bus carried.

Chunks are compressed (zstd by default, or lz4) and indexed; a chunk is closed and written to the
OS when it holds ``chunk_bytes`` or is ``chunk_s`` old, so a crash loses at most the chunk being
written. ``Recorder`` takes samples from a bus callback (a deque append) and does the encoding and
writing on its own thread, off the caller's loop.

``RecordingReader`` reads complete and cut files alike: it walks the records itself, so a file
cut anywhere yields every complete chunk before the cut (``truncated`` is set, one warning), and a
chunk whose bytes fail its CRC (or its decompression) is skipped with a warning and the rest is
read. A file that is not MCAP raises ``RecordingError`` at once.
"""

from __future__ import annotations

import collections
import io
import json
import struct
import threading
import time
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any, BinaryIO

import msgspec
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, breakup_chunk
from mcap.writer import CompressionType, Writer

from core import msgs
from core.clock import NS_PER_S, Clock
from core.codec import CodecError, decode, encode
from core.errors import UserError
from core.keys import FieldKeys, TeamKeys

MAGIC = b"\x89MCAP0\r\n"
PROFILE = ""                     # no ROS profile: our own JSON schemas
LIBRARY = "smallsize"
METADATA_NAME = "smallsize"
#: Longest record a reader accepts (a larger length field is corruption, not data).
MAX_RECORD_BYTES = 256 * 1024 * 1024


class RecordingError(UserError):
    """A file that is not a recording, or one damaged before its first message."""


# --- what is on the bus -----------------------------------------------------------------------

@dataclass(frozen=True)
class Topic:
    """One kind of bus traffic: its name, key expression (``*`` chunks), message type (None:
    raw bytes) and whether it orders robots about (a replay leaves those out unless asked)."""

    name: str
    pattern: str
    kind: type[msgs.Msg] | None
    schema: str
    drives: bool = False


def _msg_topic(name: str, pattern: str, kind: type[msgs.Msg], drives: bool = False) -> Topic:
    return Topic(name, pattern, kind, f"smallsize.{kind.__name__}", drives)


def bus_topics(field_keys: FieldKeys, team_keys: Iterable[TeamKeys]) -> tuple[Topic, ...]:
    """The topics of a field and its team stacks (keys built by ``core.keys``)."""
    topics = [
        Topic("frame", field_keys.camera_frame("*"), msgs.CameraFrame, FRAME_SCHEMA),
        _msg_topic("detection", field_keys.detection("*"), msgs.DetectionFrame),
        _msg_topic("geometry", field_keys.geometry, msgs.VisionGeometry),
        _msg_topic("referee", field_keys.referee, msgs.GameState),
        _msg_topic("truth", field_keys.sim_truth, msgs.SimTruth),
    ]
    for keys in team_keys:
        topics += [
            _msg_topic("world", keys.world, msgs.WorldState),
            _msg_topic("goal", keys.goal("*"), msgs.MotionGoal, drives=True),
            _msg_topic("command", keys.command("*"), msgs.RobotCommand, drives=True),
            _msg_topic("plan", keys.plan("*"), msgs.RobotPlan),
            _msg_topic("operator", keys.operator, msgs.OperatorCommand, drives=True),
            _msg_topic("status", keys.status("*"), msgs.RobotStatus),
            Topic("wheels", keys.wheels("*"), None, "smallsize.WheelPacket", drives=True),
            Topic("telemetry", keys.telemetry("*"), None, "smallsize.TelemetryPacket",
                  drives=True),
        ]
    return tuple(topics)


#: Topics left out of a replay unless asked for by name: orders to robots and the radio link.
DRIVING = frozenset({"goal", "command", "operator", "wheels", "telemetry"})
#: Every topic name ``bus_topics`` gives, plus ``other`` (keys no topic names).
TOPIC_NAMES = ("frame", "detection", "geometry", "referee", "truth", "world", "goal", "command",
               "plan", "operator", "status", "wheels", "telemetry", "other")


def _chunks_match(pattern: list[str], key: list[str]) -> bool:
    return len(pattern) == len(key) and all(p in ("*", k) for p, k in zip(pattern, key,
                                                                           strict=True))


class TopicMap:
    """Which topic a concrete key belongs to (cached per key; None for keys no topic names)."""

    def __init__(self, topics: Iterable[Topic]) -> None:
        self.topics = tuple(topics)
        self._split = [(t, t.pattern.split("/")) for t in self.topics]
        self._cache: dict[str, Topic | None] = {}

    def __call__(self, key: str) -> Topic | None:
        try:
            return self._cache[key]
        except KeyError:
            pass
        chunks = key.split("/")
        hit = next((t for t, p in self._split if _chunks_match(p, chunks)), None)
        if len(self._cache) < 100_000:
            self._cache[key] = hit
        return hit


# --- schemas and record forms -----------------------------------------------------------------

class Bytes(msgspec.Struct, frozen=True):
    """Payload bytes as they travelled (a radio packet, or a payload no type describes)."""

    data: bytes


class FoxgloveTime(msgspec.Struct, frozen=True):
    sec: int
    nsec: int


class FrameRecord(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A rendered camera frame as ``foxglove.CompressedImage`` (timestamp, frame_id, data, format)
    plus the ``CameraFrame`` fields Foxglove's schema has no place for."""

    timestamp: FoxgloveTime
    frame_id: str
    data: bytes
    format: str
    camera_id: int
    frame_number: int
    t_capture_ns: int
    width_px: int
    height_px: int


FRAME_SCHEMA = "foxglove.CompressedImage"
RAW_SCHEMAS = {
    "smallsize.WheelPacket": "A wheel packet (host → robot) as sent: v1 22 bytes, 30 with the "
                             "auth tag; layout in docs/radio-protocol.md.",
    "smallsize.TelemetryPacket": "A telemetry packet (robot → host) as received: v1 22 bytes, "
                                 "v2 34 bytes; layout in docs/radio-protocol.md.",
    "smallsize.Bytes": "Bytes on a bus key that no smallsize topic names.",
    "smallsize.Undecodable": "A payload that did not decode as its topic's message type, kept "
                             "as it travelled.",
}


def _inline(node: Any, defs: dict[str, Any]) -> Any:
    """``node`` with every ``{"$ref": "#/$defs/X"}`` replaced by X (our messages nest, never
    recurse), so a viewer that resolves no references reads the schema."""
    if isinstance(node, dict):
        ref = node.get("$ref")
        if isinstance(ref, str) and ref.startswith("#/$defs/"):
            return _inline(defs[ref.rsplit("/", 1)[1]], defs)
        return {k: _inline(v, defs) for k, v in node.items()}
    if isinstance(node, list):
        return [_inline(v, defs) for v in node]
    return node


def json_schema(kind: type, title: str, description: str | None = None) -> dict[str, Any]:
    """The self-contained JSON Schema (2020-12) of a Struct, titled ``title``."""
    raw = msgspec.json.schema(kind)
    schema = _inline(raw, raw.get("$defs", {}))
    schema.pop("$defs", None)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = title
    if description:
        schema["description"] = description
    return schema


@cache
def schema_of(name: str) -> dict[str, Any]:
    """The JSON Schema stored under schema ``name`` (raises KeyError for names we never write)."""
    if name == FRAME_SCHEMA:
        return json_schema(FrameRecord, FRAME_SCHEMA, FrameRecord.__doc__)
    if name in RAW_SCHEMAS:
        return json_schema(Bytes, name, RAW_SCHEMAS[name])
    kind = MESSAGE_KINDS[name]
    return json_schema(kind, name, kind.__doc__)


MESSAGE_KINDS: dict[str, type[msgs.Msg]] = {
    f"smallsize.{k.__name__}": k for k in (
        msgs.DetectionFrame, msgs.CameraFrame, msgs.VisionGeometry, msgs.GameState,
        msgs.SimTruth, msgs.WorldState, msgs.MotionGoal, msgs.RobotCommand, msgs.RobotPlan,
        msgs.OperatorCommand, msgs.RobotStatus)}

_json = msgspec.json.Encoder()


def frame_record(frame: msgs.CameraFrame) -> FrameRecord:
    sec, nsec = divmod(frame.t_capture_ns, NS_PER_S)
    return FrameRecord(timestamp=FoxgloveTime(sec=sec, nsec=nsec),
                       frame_id=f"camera_{frame.camera_id}", data=frame.data,
                       format=frame.encoding, camera_id=frame.camera_id,
                       frame_number=frame.frame_number, t_capture_ns=frame.t_capture_ns,
                       width_px=frame.width_px, height_px=frame.height_px)


def to_record(topic: Topic | None, payload: bytes) -> tuple[str, bytes]:
    """(schema name, JSON record) of one bus payload on ``topic`` (None: a key no topic names)."""
    if topic is None:
        return "smallsize.Bytes", _json.encode(Bytes(payload))
    if topic.kind is None:
        return topic.schema, _json.encode(Bytes(payload))
    try:
        msg = decode(topic.kind, payload)
    except CodecError:
        return "smallsize.Undecodable", _json.encode(Bytes(payload))
    if isinstance(msg, msgs.CameraFrame):
        if msg.encoding == "bgr8":   # not a compressed image: kept as our own message
            return "smallsize.CameraFrame", _json.encode(msg)
        return FRAME_SCHEMA, _json.encode(frame_record(msg))
    return topic.schema, _json.encode(msg)


@cache
def _decoder(kind: type) -> msgspec.json.Decoder:
    return msgspec.json.Decoder(kind)


def from_record(schema: str, data: bytes) -> msgs.Msg | bytes:
    """The message (or, for raw schemas, the payload bytes) a JSON record holds.

    Raises CodecError for a record that does not match its schema's type."""
    try:
        if schema == FRAME_SCHEMA:
            r = _decoder(FrameRecord).decode(data)
            return msgs.CameraFrame(camera_id=r.camera_id, frame_number=r.frame_number,
                                    t_capture_ns=r.t_capture_ns, width_px=r.width_px,
                                    height_px=r.height_px, encoding=r.format, data=r.data)
        if schema in RAW_SCHEMAS:
            return _decoder(Bytes).decode(data).data
        kind = MESSAGE_KINDS.get(schema)
        if kind is None:
            raise CodecError(f"unknown schema {schema!r}")
        return _decoder(kind).decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError, ValueError) as exc:
        raise CodecError(f"record of {schema}: {exc}") from None


def bus_payload(value: msgs.Msg | bytes) -> bytes:
    """What goes back on the bus for a decoded record: msgpack of a message, raw bytes as is."""
    return value if isinstance(value, bytes) else encode(value)


# --- writing ----------------------------------------------------------------------------------

class _Stream:
    """The output file as the mcap writer sees it: every write goes straight to the OS (no
    user-space buffer a crash would lose); ``tell`` counts what was written. (Not an
    ``io.RawIOBase``: the writer would put a buffer in front of that.)"""

    def __init__(self, path: Path) -> None:
        self._fh = open(path, "wb", buffering=0)   # noqa: SIM115 (closed in close())
        self._pos = 0
        self.closed = False

    def write(self, data: Any) -> int:
        view = memoryview(data)
        while view:
            n = self._fh.write(view)
            view = view[n:]
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self._fh.close()
        self.closed = True


@dataclass
class RecorderStats:
    messages: int = 0
    bytes_in: int = 0
    chunks: int = 0
    undecodable: int = 0
    dropped: int = 0
    by_topic: dict[str, int] = field(default_factory=dict)


class Recorder:
    """Writes bus samples into an MCAP file on its own thread.

    ``sample(key, payload)`` is the bus callback (``Bus.subscribe``): it stamps the sample with
    ``clock`` and queues it. The thread encodes and writes; a chunk is closed after
    ``chunk_bytes`` of records or ``chunk_s`` of wall time. At most ``max_pending`` samples wait
    (more are dropped and counted, never blocking the bus). ``close`` writes the rest, the index
    and the summary. ``metadata`` (strings) goes into the file's ``smallsize`` metadata record.
    """

    def __init__(self, path: str | Path, topics: Iterable[Topic], clock: Clock, *,
                 compression: str = "zstd", chunk_bytes: int = 1 << 20, chunk_s: float = 1.0,
                 frames: bool = True, metadata: dict[str, str] | None = None,
                 max_pending: int = 1_000_000) -> None:
        if compression not in ("zstd", "lz4", "none"):
            raise RecordingError(f"compression must be zstd, lz4 or none, got {compression!r}")
        self.path = Path(path)
        self.topics = TopicMap(topics)
        self.clock = clock
        self.frames = frames
        self.chunk_bytes = chunk_bytes
        self.chunk_s = chunk_s
        self.stats = RecorderStats()
        try:
            self._stream = _Stream(self.path)
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot write the recording: "
                                 f"{exc.strerror or exc}") from None
        kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[compression]
        # chunks are closed by this class (size or age), never by the writer's own size check
        self._writer = Writer(self._stream, chunk_size=1 << 62, compression=kind)
        self._writer.start(PROFILE, LIBRARY)
        self._writer.add_metadata(METADATA_NAME, dict(metadata or {}))
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._pending: collections.deque[tuple[int, str, bytes]] = collections.deque()
        self._max_pending = max_pending
        self._wake = threading.Event()
        self._stop = False
        self._error: BaseException | None = None
        self._chunk_bytes = 0
        self._chunk_started = 0.0
        self._thread = threading.Thread(target=self._run, name="mcap-recorder", daemon=True)
        self._thread.start()

    # --- taking samples (any thread) ---

    def sample(self, key: str, payload: bytes) -> None:
        """Queue one bus sample, stamped now on the recorder's clock."""
        if len(self._pending) >= self._max_pending:
            self.stats.dropped += 1
            return
        self._pending.append((self.clock.now_ns(), key, payload))
        if len(self._pending) >= 4096:
            self._wake.set()

    def attach(self, bus: Any, key: str = "**") -> None:
        """Record every sample ``bus`` sees on ``key`` (default: everything)."""
        bus.subscribe(key, self.sample)

    # --- the writer thread ---

    def _run(self) -> None:
        try:
            while True:
                self._wake.wait(0.05)
                self._wake.clear()
                self._write_pending()
                if self._chunk_bytes and time.monotonic() - self._chunk_started >= self.chunk_s:
                    self._close_chunk()
                if self._stop:
                    self._write_pending()
                    return
        except BaseException as exc:   # reported by close(); the bus callback must not see it
            self._error = exc

    def _channel(self, key: str, schema: str) -> int:
        cid = self._channels.get((key, schema))
        if cid is not None:
            return cid
        sid = self._schemas.get(schema)
        if sid is None:
            sid = self._writer.register_schema(
                schema, "jsonschema", json.dumps(schema_of(schema)).encode())
            self._schemas[schema] = sid
        cid = self._writer.register_channel(key, "json", sid)
        self._channels[(key, schema)] = cid
        return cid

    def _write_pending(self) -> None:
        pending = self._pending
        topics = self.topics
        stats = self.stats
        while pending:
            t_ns, key, payload = pending.popleft()
            topic = topics(key)
            name = topic.name if topic is not None else "other"
            if name == "frame" and not self.frames:
                continue
            schema, data = to_record(topic, payload)
            if schema == "smallsize.Undecodable":
                stats.undecodable += 1
            if not self._chunk_bytes:
                self._chunk_started = time.monotonic()
            self._writer.add_message(self._channel(key, schema), t_ns, data, t_ns,
                                     sequence=stats.messages & 0xFFFFFFFF)
            stats.messages += 1
            stats.bytes_in += len(payload)
            stats.by_topic[name] = stats.by_topic.get(name, 0) + 1
            self._chunk_bytes += len(data) + 31
            if self._chunk_bytes >= self.chunk_bytes:
                self._close_chunk()

    def _close_chunk(self) -> None:
        self._writer.flush()
        self._chunk_bytes = 0
        self.stats.chunks += 1

    # --- the end ---

    def close(self) -> RecorderStats:
        """Write what is queued, the last chunk, the index and the summary; close the file."""
        if self._stream.closed:
            return self.stats
        self._stop = True
        self._wake.set()
        self._thread.join()
        try:
            if self._error is None:
                if self._chunk_bytes:
                    self.stats.chunks += 1
                self._writer.finish()
        finally:
            self._stream.close()
        if self._error is not None:
            raise self._error
        return self.stats

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- reading ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class RecordedMessage:
    """One message of a recording: its bus key, schema, log time (the recorder's clock) and
    JSON record (``from_record`` turns it back into the message)."""

    log_time_ns: int
    key: str
    schema: str
    data: bytes


@dataclass(frozen=True)
class ChunkInfo:
    """Where a readable chunk starts in the file, its log-time range and message count."""

    offset: int
    start_ns: int
    end_ns: int
    count: int


_HEAD = struct.Struct("<BQ")


class RecordingReader:
    """Reads an MCAP recording, complete or cut short, chunk by chunk.

    Opening scans the file once: every chunk's position and time range, the channels and
    schemas, the metadata; damage is noted as it is met, one line each in ``warnings`` for the
    caller to show (``truncated`` when the file ends inside a record, ``skipped_chunks`` for
    chunks that fail their CRC or do not decompress). ``messages(from_ns)`` then reads the
    chunks that hold messages from that log time on, so a seek does not decode what comes
    before it.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._fh: BinaryIO = open(self.path, "rb")  # noqa: SIM115 (closed in close())
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot read: {exc.strerror or exc}") from None
        self.warnings: list[str] = []
        self.truncated = False
        self.skipped_chunks = 0
        self.chunks: list[ChunkInfo] = []
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, str] = {}
        self.message_count = 0
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        try:
            if self._fh.read(len(MAGIC)) != MAGIC:
                raise RecordingError(f"{self.path}: not an MCAP recording (no MCAP magic)")
            self._scan()
        except BaseException:
            self._fh.close()
            raise

    def _warn(self, text: str) -> None:
        self.warnings.append(text)

    def _records(self, start: int) -> Iterator[tuple[int, int, bytes]]:
        """(offset, opcode, body) of each top-level record from ``start`` to the end or the
        footer; a cut record ends the walk with ``truncated`` set."""
        fh = self._fh
        fh.seek(start)
        while True:
            offset = fh.tell()
            head = fh.read(_HEAD.size)
            if not head:
                return
            if len(head) < _HEAD.size:
                self._cut(offset)
                return
            opcode, length = _HEAD.unpack(head)
            if length > MAX_RECORD_BYTES:
                self._warn(f"record at byte {offset} claims {length} bytes: damaged, "
                           "reading stops there")
                self.truncated = True
                return
            body = fh.read(length)
            if len(body) < length:
                self._cut(offset)
                return
            yield offset, opcode, body
            if opcode == Opcode.FOOTER:
                return

    def _cut(self, offset: int) -> None:
        if not self.truncated:
            self.truncated = True
            self._warn(f"file ends inside the record at byte {offset} (cut short, e.g. the "
                       "recorder was killed): read up to there")

    def _scan(self) -> None:
        for offset, opcode, body in self._records(len(MAGIC)):
            stream = ReadDataStream(io.BytesIO(body))
            try:
                if opcode == Opcode.CHUNK:
                    chunk = Chunk.read(stream)
                    records = self._chunk_records(chunk, offset)
                    if records is None:
                        continue
                    n = 0
                    for rec in records:
                        if isinstance(rec, Message):
                            n += 1
                        else:
                            self._define(rec)
                    if n:
                        self.chunks.append(ChunkInfo(offset, chunk.message_start_time,
                                                     chunk.message_end_time, n))
                        self.message_count += n
                        self.start_ns = (chunk.message_start_time if self.start_ns is None
                                         else min(self.start_ns, chunk.message_start_time))
                        self.end_ns = (chunk.message_end_time if self.end_ns is None
                                       else max(self.end_ns, chunk.message_end_time))
                elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                    self._define(Schema.read(stream) if opcode == Opcode.SCHEMA
                                 else Channel.read(stream))
                elif opcode == Opcode.METADATA:
                    meta = Metadata.read(stream)
                    if meta.name == METADATA_NAME:
                        self.metadata = dict(meta.metadata)
                elif opcode == Opcode.MESSAGE:
                    self._warn(f"message outside a chunk at byte {offset}: not written by us, "
                               "skipped")
            except (McapError, struct.error, UnicodeDecodeError, ValueError) as exc:
                self._warn(f"record at byte {offset} does not parse ({exc}): skipped")

    def _define(self, rec: Any) -> None:
        if isinstance(rec, Schema):
            self.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            self.channels[rec.id] = rec

    def _chunk_records(self, chunk: Chunk, offset: int) -> list[Any] | None:
        """The records of a chunk, or None (warned, counted) when it fails its CRC or does not
        decompress or parse."""
        try:
            return breakup_chunk(chunk, validate_crc=True)   # mcap's own CRC check
        except CRCValidationError as exc:
            problem = str(exc)
        except (McapError, struct.error, UnicodeDecodeError, ValueError, zlib.error,
                RuntimeError, MemoryError) as exc:
            problem = f"{type(exc).__name__}: {exc}"
        except Exception as exc:   # zstandard.ZstdError, lz4 errors: not importable here
            problem = f"{type(exc).__name__}: {exc}"
        self.skipped_chunks += 1
        self._warn(f"chunk at byte {offset} ({chunk.message_start_time}..."
                   f"{chunk.message_end_time} ns) is damaged ({problem}): skipped")
        return None

    def messages(self, from_ns: int | None = None) -> Iterator[RecordedMessage]:
        """Messages in file order (the order they were recorded), from log time ``from_ns``."""
        for info in self.chunks:
            if from_ns is not None and info.end_ns < from_ns:
                continue
            self._fh.seek(info.offset)
            head = self._fh.read(_HEAD.size)
            _, length = _HEAD.unpack(head)
            chunk = Chunk.read(ReadDataStream(io.BytesIO(self._fh.read(length))))
            records = self._chunk_records(chunk, info.offset)
            if records is None:
                continue
            for rec in records:
                if not isinstance(rec, Message):
                    continue
                if from_ns is not None and rec.log_time < from_ns:
                    continue
                channel = self.channels.get(rec.channel_id)
                if channel is None:
                    continue
                schema = self.schemas.get(channel.schema_id)
                yield RecordedMessage(rec.log_time, channel.topic,
                                      schema.name if schema else "", rec.data)

    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def is_mcap(path: str | Path) -> bool:
    """True when the file starts with the MCAP magic."""
    try:
        with open(path, "rb") as fh:
            return fh.read(len(MAGIC)) == MAGIC
    except OSError:
        return False
