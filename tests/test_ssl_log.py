"""League log files: the vectors read exactly, what we write is read by a reader written here from
the format description only, cut and foreign files give one clear problem, and the record stream
becomes our messages."""

from __future__ import annotations

import gzip
import json
import struct
import subprocess
import sys
from pathlib import Path

import protowire as pw
import pytest
from support import REFERENCE

from core.clocksync import EpochMap
from core.geometry import field
from core.msgs import DetectedRobot, DetectionFrame, GameState, RefCommand, VisionGeometry
from core.ssl_log import (
    LogExporter,
    LogFileError,
    LogReader,
    LogWriter,
    MessageType,
    is_ssl_log,
    read_messages,
)
from core.ssl_vision import geometry_of

VECTORS = REFERENCE / "vectors"
SMALLSIZE = Path(sys.executable).with_name("smallsize")


def reference_reader(data: bytes) -> list[tuple[int, int, bytes]]:
    """The format as vectors/README.md describes it: 'SSL_LOG_FILE', big-endian int32 version 1,
    then records of big-endian int64 timestamp, int32 type, int32 size and the payload."""
    assert data[:12] == b"SSL_LOG_FILE" and struct.unpack(">i", data[12:16]) == (1,)
    i, out = 16, []
    while i < len(data):
        t, kind, size = struct.unpack(">qii", data[i:i + 16])
        out.append((t, kind, data[i + 16:i + 16 + size]))
        i += 16 + size
    assert i == len(data)
    return out


@pytest.mark.parametrize("name", ["log_file.bin", "log_file.log.gz"])
def test_we_read_the_vector_log_files(name):
    spec = json.loads((VECTORS / "log_file.json").read_text())
    with LogReader(VECTORS / name) as reader:
        records = list(reader)
    assert not reader.truncated and reader.version == 1
    assert len(records) == spec["record_count"]
    for rec, want in zip(records, spec["records"], strict=True):
        assert (rec.offset, rec.timestamp_ns, rec.message_type, len(rec.payload)) == \
            (want["record_offset"], want["timestamp_ns"], want["message_type"], want["size"])
        assert rec.payload == (VECTORS / want["payload_file"]).read_bytes()
        assert type(rec.decoded()).DESCRIPTOR.name == want["decoded_message_type"]


def test_the_vector_log_becomes_our_messages():
    messages = list(read_messages(VECTORS / "log_file.log.gz"))
    assert [type(m) for _, m in messages] == [DetectionFrame, GameState, VisionGeometry]
    t0, frame = messages[0]
    assert t0 == 1765700000000000000 and frame.camera_id == 2 and len(frame.robots) == 3
    # capture time on the log's receive clock: 5 ms before t_sent, which arrived at t0
    assert frame.t_sent_ns - frame.t_capture_ns == pytest.approx(5_000_000, abs=1000)
    assert frame.t_sent_ns <= t0
    assert messages[1][1].command == RefCommand.STOP and messages[1][1].t_ns == messages[1][0]
    assert messages[2][1].field.length_m == 9.0


@pytest.mark.parametrize("suffix", [".log", ".log.gz"])
def test_a_log_we_write_is_read_by_the_reference_reader(tmp_path, suffix):
    path = tmp_path / f"ours{suffix}"
    epoch = EpochMap(1_765_700_000 * 10**9)
    frame = DetectionFrame(camera_id=1, frame_number=12, t_capture_ns=2_000_000_000,
                           t_sent_ns=2_004_000_000,
                           robots=(DetectedRobot(team="yellow", robot_id=7, x_m=-1.5, y_m=0.75,
                                                 theta_rad=1.0),))
    state = GameState(t_ns=2_010_000_000, command=RefCommand.STOP, command_counter=3)
    with LogWriter(path) as writer:
        out = LogExporter(writer, epoch)
        out.detection(frame, 2_005_000_000)
        out.game_state(state, 2_011_000_000)
        out.geometry(geometry_of(field("B")), 2_020_000_000)
    raw = path.read_bytes()
    if suffix.endswith(".gz"):
        assert raw[:2] == b"\x1f\x8b"
        raw = gzip.decompress(raw)
    records = reference_reader(raw)
    assert [(t, k) for t, k, _ in records] == [
        (1_765_700_002_005_000_000, 4), (1_765_700_002_011_000_000, 3),
        (1_765_700_002_020_000_000, 4)]
    det = pw.parse(pw.one(pw.parse(records[0][2]), 1))
    assert pw.one(det, 2) == 1_765_700_002.0 and pw.one(det, 3) == 1_765_700_002.004
    robot = pw.parse(pw.one(det, 6))                               # robots_yellow
    assert (pw.one(robot, 2), pw.one(robot, 3), pw.one(robot, 4)) == (7, -1500.0, 750.0)
    ref = pw.parse(records[1][2])
    assert (pw.one(ref, 4), pw.one(ref, 5), pw.one(ref, 1)) == (1, 3, 1_765_700_002_010_000)
    size = pw.parse(pw.one(pw.parse(pw.one(pw.parse(records[2][2]), 2)), 1))
    assert (pw.one(size, 1), pw.one(size, 2)) == (9000, 6000)
    assert is_ssl_log(path)


def test_a_cut_file_yields_every_record_before_the_cut(tmp_path):
    data = (VECTORS / "log_file.bin").read_bytes()
    ends = [205, 347, 621]                       # where records 0, 1, 2 end
    near_ends = {e + d for e in (16, *ends) for d in range(-17, 18)}
    for cut in sorted({c for c in near_ends | set(range(16, len(data), 5)) if 16 <= c < len(data)}):
        path = tmp_path / "cut.log"
        path.write_bytes(data[:cut])
        with LogReader(path) as reader:
            got = list(reader)
        complete = sum(end <= cut for end in ends)
        assert len(got) == complete, cut
        assert reader.truncated == (cut not in (16, *ends)), cut
        if reader.truncated:
            assert f"read {complete} complete records" in reader.problem


def test_foreign_and_corrupt_files(tmp_path):
    foreign = tmp_path / "notes.txt"
    foreign.write_text("hello, this is not a log\n")
    with pytest.raises(LogFileError, match="not an SSL log file"):
        LogReader(foreign)
    assert not is_ssl_log(foreign)
    with pytest.raises(LogFileError, match="no such file"):
        LogReader(tmp_path / "missing.log")
    bad_gz = tmp_path / "bad.log.gz"
    bad_gz.write_bytes(gzip.compress((VECTORS / "log_file.bin").read_bytes())[:-30] + b"x" * 30)
    with LogReader(bad_gz) as reader:
        got = list(reader)
    # gzip checks its CRC at the end of the stream: the records read before are kept, the last of
    # them may hold the garbled bytes (its payload then fails to parse), and the file is flagged
    assert reader.truncated
    assert [r.payload for r in got[:2]] == [(VECTORS / f"{n}.bin").read_bytes()
                                            for n in ("vision_detection", "referee_stop")]
    huge = bytearray((VECTORS / "log_file.bin").read_bytes())
    huge[205 + 12:205 + 16] = struct.pack(">i", 2**30)         # record 1 claims 1 GiB
    (tmp_path / "huge.log").write_bytes(huge)
    with LogReader(tmp_path / "huge.log") as reader:
        assert len(list(reader)) == 1 and "impossible" in reader.problem
    version = bytearray((VECTORS / "log_file.bin").read_bytes())
    version[12:16] = struct.pack(">i", 2)
    (tmp_path / "v2.log").write_bytes(version)
    with pytest.raises(LogFileError, match="version 2"):
        LogReader(tmp_path / "v2.log")


def test_records_that_do_not_parse_are_counted_not_raised(tmp_path):
    path = tmp_path / "mixed.log"
    with LogWriter(path) as writer:
        writer.write(1, MessageType.SSL_VISION_2014, b"\xff\x00garbage")
        writer.write(2, MessageType.SSL_VISION_TRACKER_2020, b"\x08\x01")
        writer.write(3, MessageType.SSL_REFBOX_2013, (VECTORS / "referee_halt.bin").read_bytes())
    rejected: dict[str, int] = {}
    got = list(read_messages(path, rejected))
    assert [m.command for _, m in got] == [RefCommand.HALT]
    assert rejected == {"malformed": 1, "type 5": 1}


def test_ssl_log_show_reports_one_clear_line_for_a_foreign_file(tmp_path):
    foreign = tmp_path / "x.log"
    foreign.write_bytes(b"\x00" * 40)
    done = subprocess.run([str(SMALLSIZE), "ssl-log", "show", str(foreign)], capture_output=True,
                          text=True, timeout=30)
    assert done.returncode == 2 and done.stderr.count("\n") == 1
    assert "not an SSL log file" in done.stderr
    ok = subprocess.run([str(SMALLSIZE), "ssl-log", "show", "--json",
                         str(VECTORS / "log_file.log.gz")], capture_output=True, text=True,
                        timeout=30)
    assert json.loads(ok.stdout)["messages"] == {"detections": 1, "referee": 1, "geometry": 1}
