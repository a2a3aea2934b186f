"""The loop closes with the real parts: planner → radio packets over Zenoh → firmware → pymunk."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import msgspec
import pytest

from host.cli import main
from host.scenario_cmd import run_scenario
from sim import scenario as sc

REPO = Path(__file__).resolve().parents[1]


def smallsize(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "host.cli", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def test_robot_reaches_pose_within_2cm_2deg_through_bus_and_packets():
    scenario = sc.load_scenario("goto_pose")
    result = run_scenario(scenario)
    goal = scenario.orders[0].target
    _, s = result.recording.truth_of("blue", 0)
    assert math.hypot(s[0, 0] - goal.x_m, s[0, 1] - goal.y_m) > 1.5, "robot must start far away"
    err = math.hypot(s[-1, 0] - goal.x_m, s[-1, 1] - goal.y_m)
    err_deg = abs(math.degrees(math.remainder(s[-1, 2] - goal.theta_rad, 2 * math.pi)))
    assert err <= 0.02 and err_deg <= 2.0, (err, err_deg)
    assert result.passed
    # the motion came through wheel packets the firmware accepted, not a shortcut
    world = result.embedded.world
    counts = world.firmware().counts(world.index("blue", 0))
    assert counts["accepted"] >= 0.9 * scenario.duration_s * 100
    assert sum(v for k, v in counts.items() if k != "accepted") == 0
    in_flight = result.embedded.radio.writer.next_seq(0) - counts["accepted"]
    assert in_flight in (0, 1), "every packet sent arrives, bar the one sent on the last step"


def test_failing_check_fails_the_run(tmp_path, capsys):
    """A check that fails is exit status 1 and a FAIL line; the report still gets written.
    (Passing runs through the CLI: tests/test_docs.py runs the README's; bad files:
    tests/test_cli_errors.py.)"""
    base = (sc.SCENARIO_DIR / "goto_pose.toml").read_text()
    harsh = base.replace('name = "goto_pose"', 'name = "too_short"').replace(
        "duration_s = 4.0", "duration_s = 0.6")
    path = tmp_path / "too_short.toml"
    path.write_text(harsh)
    assert main(["sim", "run", str(path), "--report", str(tmp_path / "r")]) == 1
    out = capsys.readouterr().out
    assert "too_short: FAIL" in out and "FAIL  final_pose blue 0" in out
    info = msgspec.json.decode((tmp_path / "r" / "too_short" / "result.json").read_bytes())
    failing = [c for c in info["checks"] if not c["passed"]]
    assert [c["name"] for c in failing] == ["final_pose blue 0"]
    assert failing[0]["value"] > 0.5 and failing[0]["figures"]["pos_err_m"] > 0.5
    assert (tmp_path / "r" / "too_short" / "paths.png").stat().st_size > 10_000


@pytest.mark.slow
def test_match_command_prints_robots_reaching_goals(loopback_port):
    port = loopback_port
    out = smallsize("match", "--headless", "--duration", "6",
                    "--set", f'bus.listen=["tcp/127.0.0.1:{port}"]')
    assert out.returncode == 0, out.stdout + out.stderr
    assert "6/6 robots reached their goals" in out.stdout
    assert out.stdout.count("arrived") == 6
    assert f"bus on tcp/127.0.0.1:{port}" in out.stdout


def test_help_lists_every_design_command_and_unbuilt_ones_say_so():
    out = smallsize("--help")
    assert out.returncode == 0
    for name in ("match", "sim", "replay", "record", "bench", "vision", "planner", "radio",
                 "bridge", "ui", "router", "calibrate"):
        assert f"    {name}" in out.stdout, name
    from host.cli import NOT_BUILT
    for name in NOT_BUILT:
        res = smallsize(name)
        assert res.returncode == 3 and "not built yet" in res.stderr, name


@pytest.mark.slow
@pytest.mark.parametrize(("name", "keys"), [
    ("control", {"pid_float", "pid_fixed", "kinematics"}),
    ("sim", {"real_time_factor", "space_step_us", "rsim", "render_ms_per_frame"}),
    ("planner", {"avoid_tick_us_median", "free_tick_us_median", "raw_ruckig_tick_us_median"}),
])
def test_bench_commands_print_one_json_object(name, keys):
    out = smallsize("bench", name, "--json", "--quick", timeout=600)
    assert out.returncode == 0, out.stderr
    result = msgspec.json.decode(out.stdout.strip())
    assert isinstance(result, dict) and result
    assert keys <= set(result), set(result)
