"""Serial radio-modem bridge core: COBS framing over pyserial, reconnecting, no bus inside.

``SerialLink`` moves COBS frames over a serial port that may vanish and come back (USB modem
unplugged, udev symlink re-pointed). ``RadioBridge`` puts wheel packets on it and turns what comes
back into telemetry. The Zenoh side (``{team}/radio/wheels/*`` in, ``{team}/radio/telemetry/{id}``
out) is wired by the node; this module only takes bytes and returns decoded packets.

Framing: each packet is one COBS frame (0x00 never occurs inside), written as ``00 frame 00``.
The leading delimiter ends any line noise before the frame, so noise costs at most itself.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import serial

from core.keys import key_id
from core.msgs import Team
from core.packet import (
    CRC_OFFSET,
    ROBOT_ID_MASK,
    TEAM_BIT,
    WHEEL_MAGIC,
    WHEEL_SIZE,
    WHEEL_TAGGED_SIZE,
    PacketError,
    Telemetry,
    crc16_ccitt_false,
    decode_telemetry,
)
from core.rejects import Rejects

log = logging.getLogger(__name__)

DELIMITER = b"\x00"
MAX_FRAME_BYTES = 64        # encoded; radio packets are <= 32 bytes, so anything longer is noise
DEFAULT_BAUDRATE = 115200


class FramingError(ValueError):
    """Bytes between two delimiters that are not a valid COBS frame."""


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data`` (no delimiter added); the result contains no 0x00 byte.

    Canonical form: a run of exactly 254 non-zero bytes at the very end emits no trailing 0x01.
    """
    out = bytearray()
    chunks = data.split(DELIMITER)
    last = len(chunks) - 1
    for i, chunk in enumerate(chunks):
        start = 0
        while len(chunk) - start >= 254:
            out.append(0xFF)
            out += chunk[start:start + 254]
            start += 254
        if start < len(chunk) or i < last or start == 0:
            out.append(len(chunk) - start + 1)
            out += chunk[start:]
    return bytes(out)


def cobs_decode(frame: bytes) -> bytes:
    """Decode one COBS frame (without delimiters); raises FramingError if it is not one."""
    if not frame:
        raise FramingError("empty COBS frame")
    out = bytearray()
    i, n = 0, len(frame)
    while i < n:
        code = frame[i]
        end = i + code
        if code == 0:
            raise FramingError(f"0x00 inside COBS frame at byte {i}")
        if end > n:
            raise FramingError(f"COBS block at byte {i} needs {code - 1} bytes, {n - i - 1} left")
        block = frame[i + 1:end]
        if 0 in block:
            raise FramingError(f"0x00 inside COBS frame after byte {i}")
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


@dataclass(slots=True)
class LinkStats:
    """Counters of one SerialLink since it was created."""

    frames_tx: int = 0
    frames_rx: int = 0
    framing_errors: int = 0     # invalid COBS or over-long frames (line noise, partial frames)
    tx_dropped: int = 0         # frames not written: port absent, write timeout or failure
    opens: int = 0              # successful opens, the first one included
    disconnects: int = 0        # times the open port failed and was closed


class SerialLink:
    """COBS frames over a serial port that reopens itself when the device vanishes and returns.

    ``path`` is reopened by name, so a udev symlink (``/dev/serial/by-id/...``) that is re-pointed
    to a new device is followed. While the port is absent, open attempts are spaced by a backoff
    that doubles from ``min_backoff_s`` to at most ``max_backoff_s``: the link resumes at most
    ``max_backoff_s`` (+ one read timeout) after the device is back. ``write_frame`` and
    ``read_frames`` may be called from different threads; every call returns within its timeout.
    The first open is attempted at construction; an absent device is not an error.
    """

    def __init__(self, path: str, *, baudrate: int = DEFAULT_BAUDRATE,
                 read_timeout_s: float = 0.01, write_timeout_s: float = 0.05,
                 min_backoff_s: float = 0.05, max_backoff_s: float = 1.0,
                 max_frame_bytes: int = MAX_FRAME_BYTES) -> None:
        for name, value in (("read_timeout_s", read_timeout_s),
                            ("write_timeout_s", write_timeout_s),
                            ("min_backoff_s", min_backoff_s), ("max_backoff_s", max_backoff_s)):
            if not value > 0:
                raise ValueError(f"SerialLink {name}: must be > 0, got {value!r}")
        if max_backoff_s < min_backoff_s:
            raise ValueError("SerialLink max_backoff_s: must be >= min_backoff_s")
        if not isinstance(baudrate, int) or baudrate <= 0:
            raise ValueError(f"SerialLink baudrate: must be a positive integer, got {baudrate!r}")
        self.path = path
        self.stats = LinkStats()
        self._baudrate = baudrate
        self._read_timeout_s = read_timeout_s
        self._write_timeout_s = write_timeout_s
        self._min_backoff_s = min_backoff_s
        self._max_backoff_s = max_backoff_s
        self._max_frame_bytes = max_frame_bytes
        self._lock = threading.Lock()
        self._port: serial.Serial | None = None
        self._closed = False
        self._backoff_s = min_backoff_s
        self._next_open_s = 0.0
        self._open_failed_logged = False
        self._rx = b""
        self._discarding = False
        self._ensure_port()

    def __repr__(self) -> str:
        return f"SerialLink({self.path!r}, connected={self.connected})"

    @property
    def connected(self) -> bool:
        """True while the port is open."""
        return self._port is not None

    def _ensure_port(self) -> serial.Serial | None:
        port = self._port
        if port is not None or self._closed:
            return port
        with self._lock:
            now = time.monotonic()
            if self._port is not None or self._closed or now < self._next_open_s:
                return self._port
            try:
                port = serial.Serial(self.path, self._baudrate, timeout=self._read_timeout_s,
                                     write_timeout=self._write_timeout_s, exclusive=True)
            except (OSError, ValueError) as exc:
                self._next_open_s = now + self._backoff_s
                self._backoff_s = min(2 * self._backoff_s, self._max_backoff_s)
                if not self._open_failed_logged:
                    log.warning("serial %s: cannot open (%s); retrying", self.path, exc)
                    self._open_failed_logged = True
                return None
            self._port = port
            self._backoff_s = self._min_backoff_s
            self._open_failed_logged = False
            self._rx, self._discarding = b"", False
            self.stats.opens += 1
            log.info("serial %s: open", self.path)
            return port

    def _lost(self, port: serial.Serial, exc: Exception) -> None:
        """Close ``port`` after an I/O failure (unless another thread already replaced it)."""
        with self._lock:
            if self._port is not port:
                return
            self._port = None
            self._next_open_s = time.monotonic()
            self.stats.disconnects += 1
        log.warning("serial %s: device lost (%s); reopening", self.path, exc)
        with contextlib.suppress(OSError):
            port.close()

    def write_frame(self, payload: bytes) -> bool:
        """Send ``payload`` as one frame; False (counted in ``tx_dropped``) if it did not go out."""
        frame = DELIMITER + cobs_encode(payload) + DELIMITER
        port = self._ensure_port()
        if port is None:
            self.stats.tx_dropped += 1
            return False
        try:
            port.write(frame)
        except serial.SerialTimeoutException:
            self.stats.tx_dropped += 1
            return False
        except (OSError, TypeError, ValueError) as exc:  # incl. port closed by the other thread
            self._lost(port, exc)
            self.stats.tx_dropped += 1
            return False
        self.stats.frames_tx += 1
        return True

    def read_frames(self) -> list[bytes]:
        """Wait up to the read timeout for input; return the complete frames received, decoded.

        While the port is absent this sleeps at most the read timeout and returns no frames.
        """
        port = self._ensure_port()
        if port is None:
            if self._closed:
                return []
            wait_s = min(self._read_timeout_s, max(0.0, self._next_open_s - time.monotonic()))
            time.sleep(wait_s)
            return []
        try:
            data = port.read(max(1, port.in_waiting))
            if data:
                waiting = port.in_waiting
                if waiting:
                    data += port.read(waiting)
        except (OSError, TypeError, ValueError) as exc:  # incl. port closed by the other thread
            self._lost(port, exc)
            return []
        return self._deframe(data)

    def _deframe(self, chunk: bytes) -> list[bytes]:
        if not chunk:
            return []
        parts = chunk.split(DELIMITER)
        if self._discarding:           # inside an over-long frame: drop up to the next delimiter
            if len(parts) == 1:
                return []
            parts[0] = b""
            self._discarding = False
        else:
            parts[0] = self._rx + parts[0]
        self._rx = parts.pop()
        if len(self._rx) > self._max_frame_bytes:
            self._rx, self._discarding = b"", True
            self.stats.framing_errors += 1
        frames = []
        for part in parts:
            if not part:
                continue               # delimiter run: empty frame, ignored
            if len(part) > self._max_frame_bytes:
                self.stats.framing_errors += 1
                continue
            try:
                frames.append(cobs_decode(part))
            except FramingError:
                self.stats.framing_errors += 1
        self.stats.frames_rx += len(frames)
        return frames

    def close(self) -> None:
        """Close the port for good; later calls send nothing and return no frames."""
        with self._lock:
            self._closed = True
            port, self._port = self._port, None
        if port is not None:
            port.close()


class TelemetryFrame(NamedTuple):
    """One accepted telemetry packet: decoded, and the exact bytes to republish."""

    telemetry: Telemetry
    data: bytes


class RadioBridge:
    """One team's wheel packets out to the modem and telemetry back, over a SerialLink.

    Outgoing packets are checked only for what the bridge can check without the team key
    (length, magic, CRC, team bit, and that the bus key names the robot the packet is for); the
    robots do the full check. Incoming frames that are not valid telemetry of this team are
    dropped; keyed telemetry (version 2) is passed on with its tag unchecked — the radio checks
    it. Rejects are counted by reason in ``tx_rejected`` / ``rx_rejected`` and logged at a
    bounded rate.
    """

    def __init__(self, link: SerialLink, team: Team) -> None:
        if team not in ("blue", "yellow"):
            raise ValueError(f"RadioBridge team: expected 'blue' or 'yellow', got {team!r}")
        self.link = link
        self.team: Team = team
        self._team_bit = TEAM_BIT if team == "yellow" else 0
        self._tx = Rejects("smallsize.bridge.tx")
        self._rx = Rejects("smallsize.bridge.rx")
        self.tx_rejected: Counter[str] = self._tx.counts
        self.rx_rejected: Counter[str] = self._rx.counts

    def send_wheels(self, data: bytes, key: str | None = None) -> bool:
        """Forward one wheel packet (bytes from the bus, published on ``key`` when given: its id
        must be the packet's); False if rejected or not sent."""
        reason = self._outgoing_fault(data)
        if reason is None and key is not None and key_id(key) != data[2] & ROBOT_ID_MASK:
            reason = "address"
        if reason is not None:
            self._tx(reason, key or "")
            return False
        return self.link.write_frame(data)

    def _outgoing_fault(self, data: bytes) -> str | None:
        if not isinstance(data, (bytes, bytearray, memoryview)):
            return "type"
        if len(data) not in (WHEEL_SIZE, WHEEL_TAGGED_SIZE):
            return "length"
        if data[0] != WHEEL_MAGIC:
            return "magic"
        if crc16_ccitt_false(data[:CRC_OFFSET]) != int.from_bytes(
                data[CRC_OFFSET:CRC_OFFSET + 2], "little"):
            return "crc"
        if data[2] & TEAM_BIT != self._team_bit:
            return "team"
        return None

    def poll(self) -> list[TelemetryFrame]:
        """Read for up to the link's read timeout; return the valid telemetry of this team."""
        out = []
        for frame in self.link.read_frames():
            try:
                t = decode_telemetry(frame, authenticate=False)
            except PacketError as exc:
                self._rx(exc.reason, frame.hex())
                continue
            if t.team != self.team:
                self._rx("team", frame.hex())
                continue
            out.append(TelemetryFrame(t, frame))
        return out

    def run(self, stop: threading.Event, on_telemetry: Callable[[TelemetryFrame], None]) -> None:
        """Poll until ``stop`` is set, handing each telemetry packet to ``on_telemetry``."""
        while not stop.is_set():
            for item in self.poll():
                on_telemetry(item)
