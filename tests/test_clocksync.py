"""Another computer's clock mapped onto ours: offset and drift, delays and spikes, jumps, and the
tracker's latency compensation with a source whose clock is 1000 s off and 100 ppm fast."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from core.clocksync import EpochMap, RemoteClock, seconds_to_ns
from core.msgs import DetectedRobot, DetectionFrame
from vision.tracker import Tracker

EPOCH_NS = 1_765_700_000 * 10**9
OFFSET_NS = 1000 * 10**9
DRIFT = 100e-6
FLOOR_NS = 200_000                 # the network's smallest delay: what no one-way map can see
FRAME_NS = 16_666_667
PROCESSING_NS = 5_000_000          # SSL-Vision's capture → send


def remote(t_ns: int) -> int:
    """The source's clock: the epoch, 1000 s ahead, running 100 ppm fast."""
    return EPOCH_NS + OFFSET_NS + round(t_ns * (1 + DRIFT))


def delays(rng: np.random.Generator, n: int) -> np.ndarray:
    """Network delays: the floor, exponential jitter (0.3 ms) and 3 % spikes of 20 ms."""
    return (FLOOR_NS + rng.exponential(300_000, n) + (rng.random(n) < 0.03) * 20_000_000)


def mapped_captures(seconds: float, seed: int = 1):
    """(true capture t_ns, mapped capture t_ns, receive t_ns, clock) of a 60 Hz source."""
    rng = np.random.default_rng(seed)
    n = round(seconds * 1e9 / FRAME_NS)
    t_capture = 1_000_000_000 + np.arange(n, dtype=np.int64) * FRAME_NS
    received = t_capture + PROCESSING_NS + delays(rng, n).astype(np.int64)
    clock = RemoteClock()
    mapped = np.empty(n, dtype=np.int64)
    for k in range(n):
        clock.observe(remote(int(t_capture[k]) + PROCESSING_NS), int(received[k]))
        mapped[k] = clock.to_local(remote(int(t_capture[k])))
    return t_capture, mapped, received, clock


def test_offset_and_drift_are_mapped_to_the_delay_floor():
    t_capture, mapped, _, clock = mapped_captures(30.0)
    error = (mapped - t_capture - FLOOR_NS)[60:]          # after the first second
    p50, p99, worst = np.percentile(np.abs(error), [50, 99, 100])
    print(f"clock map, 1000 s off, 100 ppm: |error| beyond the floor p50 {p50 / 1e3:.1f} µs, "
          f"p99 {p99 / 1e3:.1f} µs, max {worst / 1e3:.1f} µs; drift estimate "
          f"{-clock.drift_ppm:.2f} ppm; uncertainty {clock.uncertainty_ns / 1e3:.1f} µs")
    assert p99 < 60_000 and worst < 100_000
    assert -clock.drift_ppm == pytest.approx(100.0, abs=2.0)
    assert clock.uncertainty_ns < 100_000 and clock.resets == 0


def test_latency_compensation_is_as_accurate_as_with_our_own_clock():
    """A robot on a 1 m circle at 2 m/s, seen at 60 Hz with 1.3 mm noise: the pose predicted to
    the moment each frame arrives, from capture times on our clock or mapped from the source's."""
    t_true, t_mapped, received, _ = mapped_captures(8.0, seed=2)
    rng = np.random.default_rng(3)
    noise = rng.normal(0.0, 0.0013, (len(t_true), 2))

    def pose(t_ns):
        a = 2.0 * np.asarray(t_ns) / 1e9
        return np.cos(a), np.sin(a)

    def run(captures: np.ndarray) -> np.ndarray:
        tracker = Tracker()
        errors = []
        for k, t in enumerate(captures):
            x, y = pose(t_true[k])
            tracker.queue_frame(DetectionFrame(camera_id=0, frame_number=k, t_capture_ns=int(t),
                                               t_sent_ns=int(t) + PROCESSING_NS, robots=(
                DetectedRobot(team="blue", robot_id=1, x_m=float(x + noise[k, 0]),
                              y_m=float(y + noise[k, 1]), theta_rad=0.0),)))
            now = int(received[k])
            tracker.process(now)
            (r,) = tracker.world(now).robots               # latency compensation: to "now"
            tx, ty = pose(now)
            errors.append(math.hypot(r.x_m - tx, r.y_m - ty))
        return np.array(errors[60:])

    own, league = run(t_true), run(t_mapped)
    rms_own, rms_league = (float(np.sqrt(np.mean(e * e))) for e in (own, league))
    print(f"latency compensation RMS: own clock {rms_own * 1000:.3f} mm, league clock mapped "
          f"{rms_league * 1000:.3f} mm")
    # the map is late by the delay floor only: 0.2 ms at 2 m/s is 0.4 mm
    assert rms_league <= rms_own + 0.0005
    skewed = run(t_true + 5_000_000)         # the check sees a 5 ms error: mapping matters
    assert float(np.sqrt(np.mean(skewed ** 2))) > rms_own + 0.005


def test_one_wrong_reading_never_moves_the_map_but_a_real_jump_does():
    clock = RemoteClock()
    for k in range(200):
        clock.observe(remote(k * FRAME_NS), k * FRAME_NS + FLOOR_NS)
    before = clock.to_local(remote(200 * FRAME_NS))
    clock.observe(remote(200 * FRAME_NS) + 10**12, 200 * FRAME_NS)        # one reading 1000 s off
    clock.observe(remote(201 * FRAME_NS) - 10**12, 201 * FRAME_NS)        # and one back
    assert clock.to_local(remote(200 * FRAME_NS)) == before and clock.resets == 0
    for k in range(202, 206):                                            # the clock stepped 2 s
        clock.observe(remote(k * FRAME_NS) + 2 * 10**9, k * FRAME_NS + FLOOR_NS)
    assert clock.resets == 1
    late = clock.to_local(remote(206 * FRAME_NS) + 2 * 10**9) - 206 * FRAME_NS
    assert abs(late - FLOOR_NS) < 10_000
    back = 206 * FRAME_NS
    for k in range(80):                       # stepped back 1 s: late by 1 s for over 1 s
        t = back + k * FRAME_NS
        clock.observe(remote(t) + 10**9, t + FLOOR_NS)
    assert clock.resets == 2
    late = clock.to_local(remote(back + 80 * FRAME_NS) + 10**9) - (back + 80 * FRAME_NS)
    assert abs(late - FLOOR_NS) < 10_000


def test_epoch_map_and_seconds():
    epoch = EpochMap(EPOCH_NS)
    assert epoch.epoch_s(250_000_000) == 1_765_700_000.25
    assert epoch.epoch_us(1_500) == EPOCH_NS // 1000 + 1
    assert seconds_to_ns(1765700000.125) == 1_765_700_000_125_000_000
    assert abs(EpochMap.now().epoch_s(time.monotonic_ns()) - time.time()) < 0.01
    with pytest.raises(ValueError, match="window_s"):
        RemoteClock(window_s=0.5, bin_s=0.5)
