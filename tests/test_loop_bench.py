"""``smallsize bench loop --quick``: one JSON object whose figures come from frames that went all
the way to the radio, in-process and through the stage processes."""

from __future__ import annotations

import os
import subprocess
import sys

import msgspec
import numpy as np
import pytest
from support import REPO

from control.config import RobotConfig
from host.loop_bench import ROBOTS, _scene, _view_box, bench_in_process


@pytest.mark.slow
def test_bench_loop_quick_prints_its_figures_as_one_json_object():
    out = subprocess.run([sys.executable, "-m", "host.cli", "bench", "loop", "--json", "--quick"],
                         capture_output=True, text=True, cwd=REPO, timeout=600,
                         env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("\n") == 1
    result = msgspec.json.decode(out.stdout)
    assert result["bench"] == "loop" and result["robots"] == 11
    for size in ("780x580", "1920x1200"):
        ip = result[size]["in_process"]
        assert ip["packets_per_frame"] == 11.0                # every frame: all 11 packets
        assert ip["robots_tracked"] == 22                     # both teams seen through vision
        assert ip["robots_moving_in_last_plan"] == 11
        assert ip["start_state_cm"]["reference"]["p50"] >= 0     # closed over our robots
        assert ip["all"]["frames"] == ip["windowed"]["frames"] + ip["full_scan"]["frames"]
        assert ip["full_scan"]["frames"] >= 1                 # one in full_scan_every
        # the floor is part of the loop: the loop can never cost less
        assert ip["over_floor_p50"] >= 1.0 and ip["cpu"]["over_floor_p50"] >= 1.0
        assert set(ip["stages_p50_ms"]) == {"vision", "tracker", "planner", "radio"}
        tail = ip["tail"]["slowest_windowed_cpu"]
        assert tail and tail[0]["loop_ms"] == ip["cpu"]["windowed"]["max_ms"]
        assert all(f["candidates"] >= 0 and 0 <= f["plans_kept"] <= 11 for f in tail)
        assert (ip["tail"]["with_escape_search"]["frames"]
                + ip["tail"]["without_escape_search"]["frames"] == ip["windowed"]["frames"])
        procs = result[size]["processes"]
        assert procs["frames"] >= 6 and procs["p50_ms"] > 0
        assert isinstance(result[size]["goal_p99_met"], bool)


def test_game_scene_closed_over_the_loop_keeps_every_robot_in_view_apart_with_new_goals():
    """The loop bench's scene with our robots moved by the loop's own wheel packets: both teams
    drive to goals as in open play, inside the camera's view (nothing the detector could lose
    off the image), never overlapping, with new goals coming while it runs (the replans a match
    causes); the loop plans from where its robots really are."""
    frames = 45
    camera, period, scene, render = _scene(780, 580, 3, hold_s=(0.2, 0.4))
    out, images = bench_in_process(camera, period, scene, render, frames, 10)
    assert len(images) == len(scene.truths) == len(scene.goals) == frames
    assert out["packets_per_frame"] == ROBOTS and out["robots_tracked"] == 2 * ROBOTS
    assert sorted(g.robot_id for g in scene.goals[0]) == list(range(ROBOTS))
    assert scene.goal_changes >= ROBOTS          # every blue robot re-posted at least once
    image = _view_box(camera, RobotConfig().height_m, 0.0)
    xy = np.array([[(r.x_m, r.y_m) for r in t.robots] for t in scene.truths])
    assert xy.shape == (frames, 2 * ROBOTS, 2)
    assert (xy[..., 0] > image[0]).all() and (xy[..., 0] < image[1]).all()
    assert (xy[..., 1] > image[2]).all() and (xy[..., 1] < image[3]).all()
    gap = np.hypot(*np.moveaxis(xy[:, :, None] - xy[:, None], -1, 0))
    gap[:, np.arange(2 * ROBOTS), np.arange(2 * ROBOTS)] = np.inf
    assert gap.min() > 2 * RobotConfig().radius_m
    speed = np.array([[np.hypot(r.vx_mps, r.vy_mps) for r in t.robots]
                      for t in scene.truths[15:]])
    assert np.median(speed[:, :ROBOTS]) > 0.2     # ours driving by the loop's commands
    assert np.median(speed[:, ROBOTS:]) > 0.2     # the opponents by the scene's planner
    # closed loop: the planner's start state is where the robot is (open loop: 7 cm at p50)
    assert out["start_state_cm"]["reference"]["p90"] < 2.0
    d = scene.describe()
    assert d["speed_p90_mps"] >= d["speed_p50_mps"] > 0
