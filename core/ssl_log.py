"""League log files (``SSL_LOG_FILE``): what ssl-go-tools, TIGERs' and ER-Force's log players read.

Layout (all integers big-endian): the 12 ASCII bytes ``SSL_LOG_FILE``, int32 version 1, then
records of int64 receive timestamp (ns since the epoch), int32 message type, int32 size and
``size`` bytes of protobuf; no index, no end marker. A file may be gzip-compressed (recognised by
its first bytes, whatever its name); the writer compresses when the name ends in ``.gz``.

``LogReader`` yields ``LogRecord``s lazily. A file that is not an SSL log raises ``LogFileError``
at once; a file cut short (a recorder killed mid-write) or corrupt further on yields every
complete record before the damage and then stops, with ``truncated`` set and one warning logged.

``league_messages`` turns the records into our messages timed on the log's receive clock (vision
capture times mapped through ``RemoteClock``, as live reception does): the reader API a replay
builds on. ``LogExporter`` writes our detections, geometry and game states as league records.
"""

from __future__ import annotations

import gzip
import logging
import math
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path
from typing import BinaryIO

from google.protobuf.message import Message

from core.clocksync import EpochMap, RemoteClock, seconds_to_ns
from core.codec import CodecError
from core.errors import UserError
from core.msgs import DetectionFrame, GameState, VisionGeometry
from core.referee import CommandTracker, decode_referee, game_state, referee_proto
from core.ssl_vision import (
    MAX_ABS_TIME_S,
    decode_wrapper,
    detection_frame,
    detection_proto,
    geometry_proto,
    source_name,
    vision_geometry,
    wrapper_bytes,
)

HEADER = b"SSL_LOG_FILE"
VERSION = 1
_FILE_HEADER = struct.Struct(">12si")
_RECORD = struct.Struct(">qii")
MAX_RECORD_BYTES = 16 * 1024 * 1024     # far above any league message; more means corruption
_GZIP_MAGIC = b"\x1f\x8b"
log = logging.getLogger(__name__)


class MessageType(IntEnum):
    """Record types of the log format."""

    BLANK = 0
    UNKNOWN = 1
    SSL_VISION_2010 = 2
    SSL_REFBOX_2013 = 3
    SSL_VISION_2014 = 4
    SSL_VISION_TRACKER_2020 = 5
    SSL_INDEX_2021 = 6


class LogFileError(UserError):
    """A file that is not an SSL log (or cannot be read at all), naming it."""


@dataclass(frozen=True)
class LogRecord:
    """One record: receive time (ns since the epoch, the logger's clock), type, raw payload and
    where it starts in the (uncompressed) file."""

    timestamp_ns: int
    message_type: int
    payload: bytes
    offset: int

    def decoded(self) -> Message | None:
        """The payload as an SSL_WrapperPacket or Referee (None for other types); CodecError
        when it does not parse."""
        if self.message_type == MessageType.SSL_VISION_2014:
            return decode_wrapper(self.payload)
        if self.message_type == MessageType.SSL_REFBOX_2013:
            return decode_referee(self.payload)
        return None


def _open_binary(path: Path) -> BinaryIO:
    try:
        raw = open(path, "rb")  # noqa: SIM115 (closed by the reader's close)
    except FileNotFoundError:
        raise LogFileError(f"{path}: no such file") from None
    except OSError as exc:
        raise LogFileError(f"{path}: cannot open: {exc.strerror or exc}") from None
    if raw.peek(2)[:2] == _GZIP_MAGIC:
        return gzip.GzipFile(fileobj=raw, mode="rb")   # closes nothing of raw: closed below
    return raw


class LogReader:
    """Iterate the records of one SSL log file (plain or gzip); use as a context manager."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.truncated = False
        self.problem = ""
        self.records = 0
        self._raw: BinaryIO | None = None
        self._fh = _open_binary(self.path)
        self._raw = getattr(self._fh, "fileobj", None)
        try:
            head = self._read(_FILE_HEADER.size)
        except LogFileError:
            self.close()
            raise
        if len(head) < _FILE_HEADER.size or not head.startswith(HEADER):
            self.close()
            raise LogFileError(f"{self.path}: not an SSL log file (no '{HEADER.decode()}' "
                               "header)")
        _, self.version = _FILE_HEADER.unpack(head)
        if self.version != VERSION:
            self.close()
            raise LogFileError(f"{self.path}: SSL log version {self.version}, only version "
                               f"{VERSION} is known")
        self._offset = _FILE_HEADER.size

    def _read(self, n: int) -> bytes:
        try:
            return self._fh.read(n)
        except (OSError, EOFError, gzip.BadGzipFile) as exc:
            raise LogFileError(f"{self.path}: unreadable: {exc}") from None

    def _stop(self, problem: str) -> None:
        self.truncated = True
        self.problem = f"{self.path}: {problem} at byte {self._offset}; read {self.records} " \
                       "complete records before it"
        log.warning("%s", self.problem)

    def __iter__(self) -> Iterator[LogRecord]:
        while True:
            try:
                head = self._read(_RECORD.size)
            except LogFileError as exc:
                self._stop(str(exc).split(": ", 1)[-1])
                return
            if not head:
                return
            if len(head) < _RECORD.size:
                self._stop("file ends inside a record header")
                return
            t_ns, kind, size = _RECORD.unpack(head)
            if not 0 <= size <= MAX_RECORD_BYTES:
                self._stop(f"record size {size} is impossible (corrupt file)")
                return
            try:
                payload = self._read(size)
            except LogFileError as exc:
                self._stop(str(exc).split(": ", 1)[-1])
                return
            if len(payload) < size:
                self._stop(f"file ends inside a record of {size} bytes")
                return
            record = LogRecord(t_ns, kind, payload, self._offset)
            self._offset += _RECORD.size + size
            self.records += 1
            if kind != MessageType.BLANK:
                yield record

    def close(self) -> None:
        self._fh.close()
        if self._raw is not None:
            self._raw.close()

    def __enter__(self) -> LogReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


LeagueMessage = DetectionFrame | VisionGeometry | GameState


def league_messages(records, rejected: dict[str, int] | None = None
                    ) -> Iterator[tuple[int, LeagueMessage]]:
    """(log receive time ns, message) for every vision detection, geometry and referee record.

    Times are on the logger's clock: detection capture and send times are mapped onto it per
    camera with ``RemoteClock`` from the pairs (t_sent, receive time); game states are valid at
    their receive time and keep the command across repeated counters. Records that do not parse
    are skipped and counted in ``rejected`` by reason.
    """
    rejected = {} if rejected is None else rejected
    clocks: dict[int, RemoteClock] = {}
    tracker = CommandTracker()

    def reject(reason: str) -> None:
        rejected[reason] = rejected.get(reason, 0) + 1

    for rec in records:
        try:
            msg = rec.decoded()
        except CodecError:
            reject("malformed")
            continue
        if msg is None:
            reject(f"type {rec.message_type}")
            continue
        if rec.message_type == MessageType.SSL_REFBOX_2013:
            try:
                state = game_state(msg, rec.timestamp_ns)
            except CodecError:
                reject("referee")
                continue
            yield rec.timestamp_ns, tracker.update(state)[0]
            continue
        source = source_name(msg)
        if msg.HasField("detection"):
            det = msg.detection
            times = (det.t_capture, det.t_sent)
            if not all(math.isfinite(t) and abs(t) < MAX_ABS_TIME_S for t in times):
                reject("time")
                continue
            clock = clocks.setdefault(det.camera_id, RemoteClock())
            clock.observe(seconds_to_ns(det.t_sent), rec.timestamp_ns)
            frame, _ = detection_frame(det, clock.to_local(seconds_to_ns(det.t_capture)),
                                       clock.to_local(seconds_to_ns(det.t_sent)), source)
            yield rec.timestamp_ns, frame
        if msg.HasField("geometry"):
            try:
                yield rec.timestamp_ns, vision_geometry(msg.geometry, rec.timestamp_ns, source)
            except CodecError:
                reject("geometry")


def read_messages(path: str | Path, rejected: dict[str, int] | None = None
                  ) -> Iterator[tuple[int, LeagueMessage]]:
    """``league_messages`` of one log file (closed when the iteration ends)."""
    with LogReader(path) as reader:
        yield from league_messages(reader, rejected)


class LogWriter:
    """Writes an SSL log file record by record (gzip when the name ends in ``.gz``).

    Each record is flushed to the OS as it is written, so a crash loses at most the record being
    written (of a gzip file: what the compressor still holds).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            raw = open(self.path, "wb")  # noqa: SIM115 (closed by close)
        except OSError as exc:
            raise LogFileError(f"{self.path}: cannot write: {exc.strerror or exc}") from None
        self._raw = raw
        self._fh: BinaryIO = (gzip.GzipFile(fileobj=raw, mode="wb", mtime=0, filename="")
                              if self.path.suffix == ".gz" else raw)
        self.records = 0
        self._fh.write(_FILE_HEADER.pack(HEADER, VERSION))

    def write(self, timestamp_ns: int, message_type: int, payload: bytes) -> None:
        """Append one record."""
        if len(payload) > MAX_RECORD_BYTES:
            raise ValueError(f"SSL log record of {len(payload)} bytes is too large")
        self._fh.write(_RECORD.pack(int(timestamp_ns), int(message_type), len(payload)))
        self._fh.write(payload)
        self._fh.flush()
        self.records += 1

    def close(self) -> None:
        try:
            self._fh.close()
        finally:
            self._raw.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LogExporter:
    """Our bus messages as league records: detections and geometry as SSL_WrapperPacket 2014,
    game states as Referee 2013; ``t_ns`` readings become epoch times through ``epoch``."""

    def __init__(self, writer: LogWriter, epoch: EpochMap) -> None:
        self.writer = writer
        self.epoch = epoch

    def detection(self, frame: DetectionFrame, received_t_ns: int) -> None:
        det = detection_proto(frame, self.epoch.epoch_s(frame.t_capture_ns),
                              self.epoch.epoch_s(frame.t_sent_ns))
        self.writer.write(self.epoch.epoch_ns(received_t_ns), MessageType.SSL_VISION_2014,
                          wrapper_bytes(detection=det))

    def geometry(self, geom: VisionGeometry, received_t_ns: int) -> None:
        self.writer.write(self.epoch.epoch_ns(received_t_ns), MessageType.SSL_VISION_2014,
                          wrapper_bytes(geometry=geometry_proto(geom)))

    def game_state(self, state: GameState, received_t_ns: int) -> None:
        command_t = state.command_t_ns if state.command_t_ns is not None else state.t_ns
        ref = referee_proto(state, self.epoch.epoch_us(state.t_ns), self.epoch.epoch_us(command_t))
        self.writer.write(self.epoch.epoch_ns(received_t_ns), MessageType.SSL_REFBOX_2013,
                          ref.SerializeToString())


def is_ssl_log(path: str | Path) -> bool:
    """True when the file (plain or gzip) starts with the SSL log header."""
    try:
        fh = _open_binary(Path(path))
    except LogFileError:
        return False
    raw = getattr(fh, "fileobj", None)
    try:
        return fh.read(len(HEADER)) == HEADER
    except (OSError, EOFError):
        return False
    finally:
        fh.close()
        if raw is not None:
            raw.close()

