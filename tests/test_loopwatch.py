"""The loop watch: frames followed to their wheel packets, stage costs, the status line, and the
watch on a running embedded stack publishing ``LoopStats``."""

from __future__ import annotations

import io

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support import free_port

from core import codec
from core.bus import Bus, BusConfig
from core.msgs import (
    DetectedRobot,
    DetectionFrame,
    GameState,
    LoopStats,
    MotionGoal,
    PoseGoal,
    RefCommand,
    RobotState,
    TeamInfo,
    WorldState,
)
from host.config import StackConfig
from host.loop_status import StatusPrinter, watch_lockstep
from host.loopwatch import LoopWatch, status_line
from host.stack import build_embedded
from sim.realism import load_preset

MS = 1_000_000


def test_a_frame_carried_through_the_chain_gives_latency_and_compute():
    w = LoopWatch(window_ns=1000 * MS)
    w.frame(100 * MS, cost_ns=2 * MS)                 # detector's cost carried in
    w.ran("sim", 100 * MS, 9 * MS, passed=False)     # not in the chain: cost only
    w.ran("tracker", 101 * MS, 1 * MS)
    w.ran("planner", 105 * MS, 3 * MS, passed=False)  # planned nothing: the frame waits
    w.ran("planner", 107 * MS, 5 * MS, passed=False, idle=True)   # not a cost sample
    w.ran("planner", 110 * MS, 4 * MS)
    w.ran("radio", 120 * MS, 1 * MS)
    s = w.stats(200 * MS, 0)
    assert s.frames == 1 and w.frames_done == 1
    assert s.frames_hz == pytest.approx(10.0)    # one frame in the 100 ms the watch has run
    assert s.latency_p50_ms == pytest.approx(20.0)
    assert s.compute_p50_ms == pytest.approx(2 + 1 + 4 + 1)
    costs = {t.stage: t for t in s.stages}
    assert costs["planner"].runs == 2 and costs["planner"].mean_ms == pytest.approx(3.5)
    assert costs["sim"].max_ms == pytest.approx(9.0)


def test_the_newest_frame_wins_and_packets_without_a_new_frame_are_not_counted():
    w = LoopWatch(window_ns=1000 * MS)
    w.frame(100 * MS)
    w.frame(90 * MS)                     # older than the one waiting: never replaces it
    w.frame(116 * MS)
    w.ran("tracker", 117 * MS, 0)
    w.ran("planner", 120 * MS, 0)
    w.ran("radio", 130 * MS, 0)
    w.ran("planner", 140 * MS, 0)        # no new world: nothing to carry
    w.ran("radio", 150 * MS, 0)
    s = w.stats(150 * MS, 0)
    assert s.frames == 1 and w.superseded == 2
    assert s.latency_p50_ms == pytest.approx(14.0)


def test_the_window_drops_old_samples_and_measures_the_clocks_speed():
    w = LoopWatch(window_ns=100 * MS)
    w.stats(0, 0)
    for k in range(9):
        t = k * 50 * MS
        w.frame(t)
        for stage in ("tracker", "planner", "radio"):
            w.ran(stage, t + 5 * MS, MS)
    s = w.stats(450 * MS, 225 * MS)
    # window [350, 450] ms: the frames done at 355 and 405 ms, not the older ones
    assert s.frames == 2
    assert s.frames_hz == pytest.approx(20.0)
    assert s.speed == pytest.approx(2.0)
    assert {t.stage: t.runs for t in s.stages} == {"tracker": 2, "planner": 2, "radio": 2}


def test_status_line_names_robots_rate_latency_score_and_referee():
    stats = LoopStats(t_ns=0, window_s=1.0, frames=60, frames_hz=60.0, speed=1.0,
                      latency_p50_ms=12.5, latency_p99_ms=20.0, compute_p50_ms=1.25,
                      compute_p99_ms=2.0, robots_seen=11)
    game = GameState(t_ns=0, command=RefCommand.STOP, blue=TeamInfo(score=2),
                     yellow=TeamInfo(score=1))
    line = status_line(stats, game, 3.0)
    for part in ("11 robots seen", "60 frames/s ×1.00", "latency 12.5/20.0 ms",
                 "blue 2:1 yellow", "STOP"):
        assert part in line, line
    assert "no referee" in status_line(None, None, 0.0)


def _embedded(preset: str, robots: int = 2):
    cfg = StackConfig()
    cfg = msgspec.structs.replace(
        cfg, bus=BusConfig(listen=[f"tcp/127.0.0.1:{free_port()}"]),
        team=msgspec.structs.replace(cfg.team, robot_ids=tuple(range(robots))))
    spawns = [("blue", k, -1.0, 0.4 * k, 0.0) for k in range(robots)]
    spawns += [("yellow", k, 1.0, 0.4 * k, 0.0) for k in range(robots)]
    emb = build_embedded(cfg, spawns, Bus(cfg.bus), realism=load_preset(preset))
    for k in range(robots):       # the planner plans (and a frame goes on) only for robots told
        emb.bus.publish(emb.team_keys.goal(k), MotionGoal(
            t_ns=0, robot_id=k, target=PoseGoal(x_m=-0.5, y_m=0.4 * k, theta_rad=0.0)))
    return cfg, emb


@pytest.mark.parametrize(("preset", "low_ms", "high_ms"), [
    # no delays: only the waits for the planner's and the radio's next tick (100 Hz each)
    ("none", 0.0, 20.0),
    # 35 ms to vision and 10 ms processing come first
    ("realistic", 45.0, 70.0),
])
def test_the_watched_embedded_loop_publishes_its_stats(preset, low_ms, high_ms):
    cfg, emb = _embedded(preset)
    try:
        watcher = watch_lockstep(emb.loop, emb.bus, emb.field_keys, emb.team_keys,
                                 emb.tracker, emb.planner, emb.radio, emb.vision)
        with Bus(BusConfig(mode="client", listen=(), connect=tuple(cfg.bus.listen))) as observer:
            got = observer.queue(emb.team_keys.loop, LoopStats)
            emb.loop.run(1_500 * MS)
            emb.bus.settle()
            seen = [s for _, s in got.drain()]
    finally:
        emb.bus.close()
    last = watcher.last
    assert last is not None and last.frames > 0
    assert low_ms <= last.latency_p50_ms <= last.latency_p99_ms <= high_ms
    assert last.robots_seen == 4
    assert {"sim", "tracker", "planner", "radio"} <= {s.stage for s in last.stages}
    # the sim's cameras run at 60 Hz per camera, and some frame reaches the radio each tick
    assert last.frames_hz >= 30
    assert seen, "nothing reached another session on the loop key"


def test_status_printer_writes_one_line_per_period_into_a_pipe():
    out = io.StringIO()
    _, emb = _embedded("none", robots=1)
    try:
        watcher = watch_lockstep(emb.loop, emb.bus, emb.field_keys, emb.team_keys,
                                 emb.tracker, emb.planner, emb.radio)
        printer = StatusPrinter(watcher, out, every_s=3600.0)
        emb.loop.run(600 * MS)
        printer(emb.clock.now_ns())       # not due: nothing
        printer._next = 0.0
        printer(emb.clock.now_ns())
        printer(emb.clock.now_ns())       # due again only in an hour
        assert len(out.getvalue().splitlines()) == 1
        emb.loop.run(100 * MS)
        printer(emb.clock.now_ns())       # not due
        printer.close()                   # the last figures, once more
    finally:
        emb.bus.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and lines[1].startswith("smallsize match:     0.7 s | 2 robots seen")
    assert lines[0].startswith("smallsize match:     0.6 s | 2 robots seen |")


@pytest.fixture(scope="module")
def watched():
    _, emb = _embedded("none")
    watcher = watch_lockstep(emb.loop, emb.bus, emb.field_keys, emb.team_keys, emb.tracker,
                             emb.planner, emb.radio)
    emb.loop.run(600 * MS)           # past the first LoopStats (every 500 ms)
    yield emb, watcher
    emb.bus.close()


finite = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(
    st.sampled_from(["detection", "world", "referee", "loop"]),
    st.sampled_from(["0", "7", "ü", "カメラ", "-1", "00"]),
    st.one_of(st.binary(max_size=48),
              st.builds(lambda t, x: codec.encode(DetectionFrame(
                  camera_id=0, frame_number=1, t_capture_ns=t, t_sent_ns=t,
                  robots=(DetectedRobot(team="blue", robot_id=0, x_m=x, y_m=-x,
                                        theta_rad=0.0),))),
                        st.integers(-2**62, 2**62), finite),
              st.builds(lambda x: codec.encode(WorldState(t_ns=0, robots=(RobotState(
                  team="blue", robot_id=1, x_m=x, y_m=x, theta_rad=0.0),))), finite))),
    max_size=8))
def test_anything_on_the_watched_keys_leaves_the_watch_following_frames(watched, items):
    emb, watcher = watched
    keys = {"detection": lambda tail: emb.field_keys.detection(tail),
            "world": lambda tail: emb.team_keys.world,
            "referee": lambda tail: emb.field_keys.referee,
            "loop": lambda tail: emb.team_keys.loop}
    for name, tail, payload in items:
        emb.bus.put(keys[name](tail), payload)
    emb.bus.settle()
    done = watcher.watch.frames_done
    emb.loop.run(60 * MS)
    assert watcher.watch.frames_done > done, (     # real frames still reach the radio
        items, emb.planner.tick_errors, emb.tracker.counts(), watcher.watch.superseded)
    assert watcher.last is not None and watcher.line(emb.clock.now_ns())


@pytest.mark.slow
def test_in_frames_mode_the_detector_is_watched_and_its_frames_reach_the_radio():
    cfg = StackConfig()
    cfg = msgspec.structs.replace(
        cfg, bus=BusConfig(listen=[f"tcp/127.0.0.1:{free_port()}"]),
        team=msgspec.structs.replace(cfg.team, robot_ids=(0,)),
        sim_io=msgspec.structs.replace(cfg.sim_io, camera_path="frames"))
    emb = build_embedded(cfg, [("blue", 0, -1.0, 0.0, 0.0), ("yellow", 0, 1.0, 0.0, 0.0)],
                         Bus(cfg.bus), realism=load_preset("none"))
    try:
        emb.bus.publish(emb.team_keys.goal(0), MotionGoal(
            t_ns=0, robot_id=0, target=PoseGoal(x_m=-0.5, y_m=0.0, theta_rad=0.0)))
        watcher = watch_lockstep(emb.loop, emb.bus, emb.field_keys, emb.team_keys,
                                 emb.tracker, emb.planner, emb.radio, emb.vision)
        emb.loop.run(600 * MS)
    finally:
        emb.bus.close()
    last = watcher.last
    assert emb.vision is not None and emb.vision.frames_detected > 0
    assert last.frames > 0 and last.robots_seen == 2
    stages = {s.stage: s for s in last.stages}
    assert "vision" in stages
    # a frame carries the detector's run on it (milliseconds per 780x580 frame set, more than
    # the tracker, planner and radio runs that follow): its compute is at least that run's
    assert last.compute_p50_ms >= stages["vision"].p50_ms, (last.compute_p50_ms, stages)
    assert stages["vision"].p50_ms > stages["tracker"].p50_ms + stages["radio"].p50_ms
