"""MCAP recordings (``core.mcap_log``): a 30 s ``sim run`` recorded and read back against what
the bus carried; cut files, corrupted chunks, foreign files; schemas a viewer reads."""

from __future__ import annotations

import contextlib
import json
import random
import struct
import subprocess
import sys
import threading

import jsonschema_rs
import pytest

from core import codec, msgs
from core.clock import SimClock
from core.keys import FieldKeys, TeamKeys
from core.mcap_log import (
    FRAME_SCHEMA,
    MAGIC,
    MESSAGE_KINDS,
    Recorder,
    RecordingError,
    RecordingReader,
    bus_payload,
    bus_topics,
    from_record,
    schema_of,
)
from host import scenario_cmd
from sim import scenario as sc

SCENARIO = """
name = "record_30s"
description = "30 s of driving about: the recording test's run"
division = "B"
duration_s = 30.0
realism = "realistic"
seed = 5
{robots}
{orders}
"""
TOPICS = bus_topics(FieldKeys(), [TeamKeys("blue"), TeamKeys("yellow")])


def scenario_file(tmp_path) -> str:
    robots = "".join(f"[[robots]]\nid = {i}\nx_m = {-1.5 + i}\ny_m = -1.0\n" for i in range(2))
    points = [(1.0, 1.0), (-1.0, 0.5), (0.5, -1.0), (-1.5, -1.0), (1.5, 0.0)]
    orders = ""
    for k, (x, y) in enumerate(points):
        for i in range(2):
            orders += (f"[[orders]]\nkind = \"pose\"\nat_s = {0.1 + 6 * k}\nid = {i}\n"
                       f"x_m = {x - i * 0.6}\ny_m = {y}\ntheta_deg = {30 * k}\n")
    path = tmp_path / "record_30s.toml"
    path.write_text(SCENARIO.format(robots=robots, orders=orders))
    return str(path)


@pytest.fixture(scope="module")
def run30(tmp_path_factory):
    """(recording path, every (key, payload) the bus carried) of one 30 s sim run."""
    tmp = tmp_path_factory.mktemp("rec")
    seen: list[tuple[str, bytes]] = []
    lock = threading.Lock()
    real = scenario_cmd.recording

    @contextlib.contextmanager
    def spy(path, bus, *args, **kw):
        def note(key: str, payload: bytes) -> None:
            with lock:
                seen.append((key, payload))
        bus.subscribe("**", note)
        with real(path, bus, *args, **kw) as rec:
            yield rec

    out = tmp / "run.mcap"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(scenario_cmd, "recording", spy)
        scenario_cmd.run_scenario(sc.load_scenario(scenario_file(tmp)), record=out)
    return out, seen


def read_all(path):
    with RecordingReader(path) as reader:
        return list(reader.messages()), reader


@pytest.mark.slow
def test_a_30s_sim_run_reads_back_every_message_valid_against_its_schema(run30):
    path, seen = run30
    got, reader = read_all(path)
    assert reader.warnings == [] and not reader.truncated
    assert reader.metadata["command"] == "sim run" and reader.metadata["clock"] == "sim"
    assert reader.end_ns - reader.start_ns >= 29 * 10**9
    assert len(got) == len(seen) > 20_000
    schemas = {s.name: json.loads(s.data) for s in reader.schemas.values()}
    validators = {name: jsonschema_rs.validator_for(s) for name, s in schemas.items()}
    for name, s in schemas.items():
        jsonschema_rs.meta.validate(s)
        assert s == json.loads(json.dumps(schema_of(name)))
    # same keys, same payloads, same order (one publisher thread in lock-step)
    for rec, (key, payload) in zip(got, seen, strict=True):
        assert rec.key == key
        assert bus_payload(from_record(rec.schema, rec.data)) == payload
        validators[rec.schema].validate(json.loads(rec.data))
    kinds = {rec.schema for rec in got}
    assert {"smallsize.DetectionFrame", "smallsize.WorldState", "smallsize.SimTruth",
            "smallsize.RobotCommand", "smallsize.MotionGoal", "smallsize.WheelPacket",
            "smallsize.TelemetryPacket", "smallsize.RobotStatus"} <= kinds
    times = [rec.log_time_ns for rec in got]
    assert times == sorted(times)                # stamped on the lock-step clock


@pytest.mark.slow
def test_a_recording_cut_at_a_random_byte_yields_every_chunk_before_the_cut(run30, tmp_path):
    path, _ = run30
    data = path.read_bytes()
    full, reader = read_all(path)
    chunks = reader.chunks
    assert len(chunks) >= 5
    rng = random.Random(12)
    for _ in range(3):
        cut = rng.randrange(chunks[1].offset, len(data) - 1)
        part = tmp_path / "cut.mcap"
        part.write_bytes(data[:cut])
        got, cut_reader = read_all(part)
        complete = [c for c in chunks if c.offset < cut and chunk_end(data, c) <= cut]
        n = sum(c.count for c in complete)
        assert [(m.key, m.data) for m in got] == [(m.key, m.data) for m in full[:n]]
        if cut < chunk_end(data, chunks[-1]):
            assert cut_reader.truncated and len(cut_reader.warnings) == 1


def chunk_end(data: bytes, chunk) -> int:
    (length,) = struct.unpack_from("<Q", data, chunk.offset + 1)
    return chunk.offset + 9 + length


@pytest.mark.slow
def test_a_corrupted_chunk_is_skipped_with_a_warning_and_the_rest_is_read(run30, tmp_path):
    path, _ = run30
    data = bytearray(path.read_bytes())
    full, reader = read_all(path)
    victim = reader.chunks[2]
    first = sum(c.count for c in reader.chunks[:2])
    # the chunk record's compressed payload sits at its end: flip bytes in its middle
    end = chunk_end(data, victim)
    start = victim.offset + 9 + 8 * 3 + 4 + 4 + len("zstd") + 8
    mid = (start + end) // 2
    for k in range(mid, mid + 8):
        data[k] ^= 0xA5
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    got, bad_reader = read_all(bad)
    assert bad_reader.skipped_chunks == 1 and len(bad_reader.warnings) == 1
    # zstd's own check or mcap's CRC catches it, depending on which bytes were hit
    assert f"chunk at byte {victim.offset} " in bad_reader.warnings[0]
    assert "damaged" in bad_reader.warnings[0] and "skipped" in bad_reader.warnings[0]
    kept = full[:first] + full[first + victim.count:]
    assert len(got) == len(full) - victim.count and victim.count > 0
    assert [(m.key, m.data) for m in got] == [(m.key, m.data) for m in kept]


def test_recorder_keeps_unknown_keys_undecodable_payloads_and_frames(tmp_path):
    clock = SimClock()
    path = tmp_path / "x.mcap"
    frame = msgs.CameraFrame(camera_id=2, frame_number=7, t_capture_ns=3 * 10**9 + 5,
                             width_px=4, height_px=2, encoding="jpeg", data=b"\xff\xd8ab\x00")
    raw = msgs.CameraFrame(camera_id=1, frame_number=1, t_capture_ns=1, width_px=1,
                           height_px=1, encoding="bgr8", data=b"\x01\x02\x03")
    samples = [("smallsize/field/camera/2/frame", codec.encode(frame)),
               ("smallsize/field/camera/1/frame", codec.encode(raw)),
               ("smallsize/blue/world", b"\x93not a world"),
               ("elsewhere/über/ключ", b"\x00\x01"),
               ("smallsize/blue/radio/wheels/3", bytes(range(22)))]
    with Recorder(path, TOPICS, clock) as rec:
        for key, payload in samples:
            clock.advance(1000)
            rec.sample(key, payload)
    got, _ = read_all(path)
    assert [(m.key, m.schema) for m in got] == [
        ("smallsize/field/camera/2/frame", FRAME_SCHEMA),
        ("smallsize/field/camera/1/frame", "smallsize.CameraFrame"),
        ("smallsize/blue/world", "smallsize.Undecodable"),
        ("elsewhere/über/ключ", "smallsize.Bytes"),
        ("smallsize/blue/radio/wheels/3", "smallsize.WheelPacket")]
    assert [bus_payload(from_record(m.schema, m.data)) for m in got] == [p for _, p in samples]
    image = json.loads(got[0].data)
    assert image["format"] == "jpeg" and image["timestamp"] == {"sec": 3, "nsec": 5}
    jsonschema_rs.validate(schema_of(FRAME_SCHEMA), image)
    assert [m.log_time_ns for m in got] == [1000, 2000, 3000, 4000, 5000]


def test_every_message_schema_is_self_contained_and_named():
    for name, kind in MESSAGE_KINDS.items():
        schema = schema_of(name)
        text = json.dumps(schema)
        assert "$ref" not in text and schema["title"] == name
        jsonschema_rs.meta.validate(json.loads(json.dumps(schema)))
        assert set(schema["properties"]) == set(kind.__struct_fields__)


def test_a_foreign_file_is_refused_in_one_line(tmp_path):
    foreign = tmp_path / "notes.mcap"
    foreign.write_text("hello, not a recording\n")
    with pytest.raises(RecordingError, match="not an MCAP recording"):
        RecordingReader(foreign)
    head_only = tmp_path / "head.mcap"
    head_only.write_bytes(MAGIC + b"\x01")
    with RecordingReader(head_only) as reader:
        assert reader.truncated and reader.message_count == 0


def test_recorder_thread_killed_mid_run_loses_at_most_the_open_chunk(tmp_path):
    """A process killed hard (no close) leaves every chunk already written readable."""
    path = tmp_path / "killed.mcap"
    code = f"""
import os, sys
from core.clock import SimClock
from core.keys import FieldKeys, TeamKeys
from core.mcap_log import Recorder, bus_topics
from core import codec, msgs
clock = SimClock()
rec = Recorder({str(path)!r}, bus_topics(FieldKeys(), [TeamKeys("blue")]), clock,
               chunk_bytes=20_000)
for i in range(3000):
    clock.advance(1_000_000)
    rec.sample("smallsize/blue/planner/command/1", codec.encode(msgs.RobotCommand(
        t_ns=clock.now_ns(), robot_id=1, vx_mps=i * 1e-3, vy_mps=0.0, omega_radps=0.0)))
import time
while rec.stats.messages < 3000:
    time.sleep(0.01)
print(rec.stats.chunks, flush=True)
os._exit(9)
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 9, r.stderr
    chunks_written = int(r.stdout.strip())
    got, reader = read_all(path)
    assert len(reader.chunks) == chunks_written >= 10
    values = [from_record(m.schema, m.data).vx_mps for m in got]
    assert values == [i * 1e-3 for i in range(len(values))]     # a prefix, in order
    assert 3000 - len(values) < 3000 / chunks_written * 1.5     # lost: only the open chunk
