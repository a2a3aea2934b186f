"""Serial bridge: COBS framing and a real pseudo-terminal pair standing in for the radio modem."""

from __future__ import annotations

import os
import select
import threading
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.packet import Telemetry, WheelPacket, decode_wheels, encode_telemetry, encode_wheels
from radio.bridge import FramingError, RadioBridge, SerialLink, cobs_decode, cobs_encode
from radio.packet import PacketWriter

pytestmark = pytest.mark.timeout(30)

# Published COBS examples (Cheshire & Baker; the Wikipedia "Consistent Overhead Byte Stuffing"
# table): independent of this implementation.
_RUN_01_FE = bytes(range(1, 255))
COBS_EXAMPLES = [
    (b"\x00", b"\x01\x01"),
    (b"\x00\x00", b"\x01\x01\x01"),
    (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
    (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
    (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    (_RUN_01_FE, b"\xff" + _RUN_01_FE),
    (b"\x00" + _RUN_01_FE, b"\x01\xff" + _RUN_01_FE),
    (bytes(range(1, 256)), b"\xff" + _RUN_01_FE + b"\x02\xff"),
    (bytes(range(2, 256)) + b"\x00", b"\xff" + bytes(range(2, 256)) + b"\x01\x01"),
    (bytes(range(3, 256)) + b"\x00\x01", b"\xfe" + bytes(range(3, 256)) + b"\x02\x01"),
]


@pytest.mark.parametrize(("raw", "encoded"), COBS_EXAMPLES)
def test_cobs_matches_published_examples(raw, encoded):
    assert cobs_encode(raw) == encoded
    assert cobs_decode(encoded) == raw


@settings(derandomize=True, max_examples=400, deadline=None)
@given(st.binary(max_size=1200) | st.lists(st.sampled_from([b"\x00", b"\x01" * 253, b"\x02"]),
                                            max_size=12).map(b"".join))
def test_cobs_round_trips_arbitrary_bytes(data):
    enc = cobs_encode(data)
    assert 0 not in enc
    assert len(enc) <= len(data) + len(data) // 254 + 1
    assert cobs_decode(enc) == data


@pytest.mark.parametrize("bad", [b"", b"\x03\x11", b"\x02\x00", b"\x01\x00\x01", b"\x05abc"])
def test_cobs_decode_rejects_invalid_frames(bad):
    with pytest.raises(FramingError):
        cobs_decode(bad)


# --- pseudo-terminal modem ---------------------------------------------------------------------

class Modem:
    """The far end of a pty pair: what a radio modem would see on its UART."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        self.path = os.ttyname(self.slave)
        self._rx = b""
        self._closed = False

    def write(self, data: bytes) -> None:
        os.write(self.master, data)

    def frames(self, n: int, timeout_s: float = 3.0) -> list[bytes]:
        """Read until ``n`` non-empty frames arrived (or fail after ``timeout_s``)."""
        deadline = time.monotonic() + timeout_s
        while True:
            parts = [p for p in self._rx.split(b"\x00")[:-1] if p]
            if len(parts) >= n:
                keep = self._rx.split(b"\x00")
                self._rx = keep[-1]
                return [cobs_decode(p) for p in parts]
            left = deadline - time.monotonic()
            assert left > 0, f"modem: got {len(parts)} of {n} frames"
            ready, _, _ = select.select([self.master], [], [], left)
            if ready:
                self._rx += os.read(self.master, 4096)

    def close(self) -> None:
        """Close both ends once (a second call must not close a reused descriptor number)."""
        if self._closed:
            return
        self._closed = True
        os.close(self.master)
        os.close(self.slave)


def _frame(data: bytes) -> bytes:
    return b"\x00" + cobs_encode(data) + b"\x00"


def _telemetry(team: str, robot_id: int, seq: int) -> bytes:
    return encode_telemetry(Telemetry(team=team, robot_id=robot_id, last_seq=seq,
                                      robot_time_ms=seq * 10, wheel_speeds_radps=(1, -2, 3, -4),
                                      battery_mv=16000 - seq))


def _wait(cond, timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "condition not reached in time"
        time.sleep(0.005)


@pytest.fixture
def modem():
    m = Modem()
    yield m
    m.close()


@pytest.fixture
def bridge(modem):
    link = SerialLink(modem.path, read_timeout_s=0.01, min_backoff_s=0.01, max_backoff_s=0.1)
    assert link.connected
    b = RadioBridge(link, "blue")
    yield b
    link.close()


def test_wheel_packets_arrive_intact(bridge, modem):
    writer = PacketWriter("blue")
    sent = [writer.pack(i % 11, (i * 0.5, -i, 3.25, 0.0), i * 10_000_000, halt=i % 3 == 0)
            for i in range(200)]
    assert all(bridge.send_wheels(p) for p in sent)
    assert modem.frames(len(sent)) == sent
    assert bridge.link.stats.frames_tx == len(sent)
    assert [decode_wheels(p).seq for p in sent[:11]] == [0] * 11


@settings(derandomize=True, max_examples=30, deadline=None)
@given(st.lists(st.binary(min_size=1, max_size=32), min_size=1, max_size=20))
def test_arbitrary_payloads_cross_the_pty_intact(payloads):
    m = Modem()
    link = SerialLink(m.path, read_timeout_s=0.01)
    try:
        for p in payloads:
            assert link.write_frame(p)
        assert m.frames(len(payloads)) == payloads
        m.write(b"".join(_frame(p) for p in payloads))
        got: list[bytes] = []
        _wait(lambda: got.extend(link.read_frames()) or len(got) >= len(payloads))
        assert got == payloads
    finally:
        link.close()
        m.close()


def test_bridge_rejects_bad_outgoing_packets_without_sending(bridge, modem):
    good = PacketWriter("blue").pack(1, (0, 0, 0, 0), 0)
    yellow = PacketWriter("yellow").pack(1, (0, 0, 0, 0), 0)
    bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
    for data in (good[:-1], b"\x5b" + good[1:], bad_crc, yellow, "text"):
        assert not bridge.send_wheels(data)
    assert dict(bridge.tx_rejected) == {"length": 1, "magic": 1, "crc": 1, "team": 1, "type": 1}
    assert bridge.send_wheels(good)
    assert modem.frames(1) == [good]      # only the good one went out


def test_telemetry_is_decoded_and_garbage_costs_only_itself(bridge, modem):
    good = [_telemetry("blue", i, 100 + i) for i in range(5)]
    garbage = [
        b"\x07\x01\x02",                      # noise with no delimiter, right before a frame
        b"\x00\x05\x01\x00",                  # COBS block overruns its frame
        b"\x00" + b"\x01" * 200 + b"\x00",    # over-long frame
        b"\x00" + b"\x02" * 150,              # over-long and unterminated (ends at next frame)
    ]
    stream = b""
    for g, t in zip(garbage, good[:4], strict=True):
        stream += g + _frame(t)
    stream += _frame(b"not telemetry") + _frame(_telemetry("yellow", 3, 1)) + _frame(good[4])
    got = []
    for i in range(0, len(stream), 7):        # dribble it in, splitting frames across reads
        modem.write(stream[i:i + 7])
    _wait(lambda: got.extend(bridge.poll()) or len(got) >= len(good))
    assert [f.data for f in got] == good
    assert [f.telemetry.robot_id for f in got] == list(range(5))
    assert got[2].telemetry.last_seq == 102 and got[2].telemetry.battery_mv == 16000 - 102
    # the noise-terminated frame, the overrun, the over-long frame, the unterminated one
    assert bridge.link.stats.framing_errors == 4
    assert dict(bridge.rx_rejected) == {"length": 1, "team": 1}


def test_device_vanishes_and_returns_at_the_watched_path(tmp_path: Path):
    link_path = tmp_path / "serial-by-id-modem"
    first = Modem()
    os.symlink(first.path, link_path)
    link = SerialLink(str(link_path), read_timeout_s=0.01, min_backoff_s=0.01,
                      max_backoff_s=0.2)
    bridge = RadioBridge(link, "yellow")
    received = []
    stop = threading.Event()
    thread = threading.Thread(target=bridge.run, args=(stop, received.append), daemon=True)
    thread.start()
    writer = PacketWriter("yellow")
    second = None
    try:
        _wait(lambda: link.connected)
        first.write(_frame(_telemetry("yellow", 2, 7)))
        _wait(lambda: len(received) == 1)
        assert bridge.send_wheels(p1 := writer.pack(2, (1, 2, 3, 4), 0))
        assert first.frames(1) == [p1]

        first.close()                                         # modem unplugged
        _wait(lambda: link.stats.disconnects == 1)
        assert not link.connected
        assert not bridge.send_wheels(writer.pack(2, (0, 0, 0, 0), 0))
        assert link.stats.tx_dropped == 1

        second = Modem()                                      # plugged back in, new device node
        tmp_link = tmp_path / "tmp-link"
        os.symlink(second.path, tmp_link)
        os.replace(tmp_link, link_path)                       # udev re-points the symlink
        t0 = time.monotonic()
        _wait(lambda: link.connected)
        assert time.monotonic() - t0 < 0.2 + 1.0              # max backoff plus scheduling slack
        assert link.stats.opens == 2

        second.write(_frame(_telemetry("yellow", 2, 8)))
        _wait(lambda: len(received) == 2)
        assert [r.telemetry.last_seq for r in received] == [7, 8]
        assert bridge.send_wheels(p2 := writer.pack(2, (5, 6, 7, 8), 0))
        assert second.frames(1) == [p2]
        assert thread.is_alive()                              # same bridge, never restarted
    finally:
        stop.set()
        thread.join(timeout=2)
        link.close()
        first.close()
        if second is not None:
            second.close()
    assert not thread.is_alive()


def test_link_waits_boundedly_while_device_absent(tmp_path: Path):
    link = SerialLink(str(tmp_path / "missing"), read_timeout_s=0.02, min_backoff_s=0.01,
                      max_backoff_s=0.05)
    t0 = time.monotonic()
    for _ in range(10):
        assert link.read_frames() == []
    elapsed = time.monotonic() - t0
    assert elapsed < 10 * 0.02 + 0.3
    assert not link.connected and link.stats.opens == 0
    assert not link.write_frame(b"\x01")
    link.close()


def test_wheel_packet_bytes_survive_framing_with_tag():
    pkt = WheelPacket(team="blue", robot_id=0, seq=0, host_time_ms=0,
                      wheel_speeds_radps=(0.0, 0.0, 0.0, 0.0))
    key = bytes(16)
    data = encode_wheels(pkt, key)                # mostly zero bytes: worst case for stuffing
    enc = cobs_encode(data)
    assert 0 not in enc and len(enc) == len(data) + 1
    assert decode_wheels(cobs_decode(enc), key) == pkt
