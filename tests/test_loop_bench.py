"""``smallsize bench loop --quick``: one JSON object whose figures come from frames that went all
the way to the radio, in-process and through the stage processes."""

from __future__ import annotations

import os
import subprocess
import sys

import msgspec
import pytest
from support import REPO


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
        assert ip["all"]["frames"] == ip["windowed"]["frames"] + ip["full_scan"]["frames"]
        assert ip["full_scan"]["frames"] >= 1                 # one in full_scan_every
        # the floor is part of the loop: the loop can never cost less
        assert ip["over_floor_p50"] >= 1.0 and ip["cpu"]["over_floor_p50"] >= 1.0
        assert set(ip["stages_p50_ms"]) == {"vision", "tracker", "planner", "radio"}
        procs = result[size]["processes"]
        assert procs["frames"] >= 6 and procs["p50_ms"] > 0
        assert isinstance(result[size]["goal_p99_met"], bool)
