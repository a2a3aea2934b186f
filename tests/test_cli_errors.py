"""Bad command lines end in one ``smallsize: error:`` line and exit status 2 before anything
starts: no traceback, no bus left open, for every command and every kind of bad value."""

from __future__ import annotations

import threading
import time

import pytest
from support import free_port

from core.bus import open_buses
from host.cli import main
from sim import scenario as sc

pytestmark = pytest.mark.timeout(120)

GOTO = (sc.SCENARIO_DIR / "goto_pose.toml").read_text()


def _commands(listen: str) -> dict[str, list[str]]:
    """A minimal run of every built command, on an isolated loopback port."""
    iso = ["--set", f'bus.listen=["{listen}"]']
    return {
        "match": ["match", "--headless", "--duration", "0.01", *iso],
        "sim run": ["sim", "run", "goto_pose", *iso],
        "sim serve": ["sim", "serve", "--duration", "0.05", *iso],
        "radio": ["radio", "--duration", "0.05", *iso],
        "bridge": ["bridge", "--serial", "/dev/nonexistent-modem", "--duration", "0.05", *iso],
        "router": ["router", "--duration", "0.05", *iso],
        "planner": ["planner", "--duration", "0.05", *iso],
        "tracker": ["tracker", "--duration", "0.05", *iso],
        "record": ["record", "/nonexistent-dir/never-written.mcap", "--duration", "0.05", *iso],
        "bench": ["bench", "control", "--quick", "--json"],
    }


#: (--set item, text the error line must contain): the issue's examples and their neighbours.
BAD_SETS = [
    ("field.division=Z", "field.division"),
    ("sim.physics.dt_s=0", "sim.physics.dt_s"),
    ("robot.radius_m=0", "robot.radius_m"),
    ("robot.wheel_angles_deg=[0, 0, 0]", "robot.wheel_angles_deg"),
    ("team.robot_ids=[99]", "team.robot_ids"),
    ("team.robot_ids=[]", "team.robot_ids"),
    ("team.robot_ids=[2, 2]", "team.robot_ids"),
    ("team.robot_ids=[0,1,2,3,4,5,6,7,8,9,10,11,12,13,14,15]", "team.robot_ids"),
    ("team.color=red", "team.color"),
    ("sim_io.truth_rate_hz=0", "sim_io.truth_rate_hz"),
    ("tracker.robot_pos_sigma_m=nan", "tracker.robot_pos_sigma_m"),
    ("tracker.robot_theta_sigma_rad=0", "tracker.robot_theta_sigma_rad"),
    ("radio.rate_hz=0", "radio.rate_hz"),
    ("radio.rate_hz=inf", "radio.rate_hz"),
    ("bus.mode=broker", "bus.mode"),
    ("robots.20.radius_m=0.1", "robots"),
    ("robots.2.front_cut_m=0.2", "robots.2.front_cut_m"),
    ("no_such_section.x=1", "no_such_section"),
    ("robot.pid.kp=fast", "robot.pid.kp"),
    ("sim.seed=-3", "sim.seed"),
    ("a..b=1", "KEY.PATH=VALUE"),
    ("=1", "KEY.PATH=VALUE"),
]


def _one_error_line(capsys, argv: list[str]) -> str:
    before = _live_threads()
    try:
        code = main(argv)
    except SystemExit as exc:                  # argparse's own exit, as the console script's
        code = exc.code
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, (argv, code, err)
    assert len(lines) == 1 and lines[0].startswith("smallsize: error: "), (argv, err)
    assert "Traceback" not in err
    assert open_buses() == 0, argv
    deadline = time.monotonic() + 5.0          # a closed session's delivery threads wind down
    while _live_threads() > before and time.monotonic() < deadline:
        time.sleep(0.01)
    assert _live_threads() <= before, (argv, threading.enumerate())
    return lines[0]


def _live_threads() -> int:
    """Threads that keep a process alive (not daemon)."""
    return sum(not t.daemon for t in threading.enumerate())


@pytest.mark.parametrize(("item", "text"), BAD_SETS)
def test_every_command_refuses_a_bad_value_in_one_line(capsys, item, text):
    commands = _commands(f"tcp/127.0.0.1:{free_port()}")
    for name, argv in commands.items():
        line = _one_error_line(capsys, [*argv, "--set", item])
        assert text in line, (name, line)


def test_a_physics_step_the_firmware_or_the_tasks_do_not_fit_is_refused(capsys):
    commands = _commands(f"tcp/127.0.0.1:{free_port()}")
    for name in ("match", "sim run", "sim serve"):
        line = _one_error_line(capsys, [*commands[name], "--set", "sim.physics.dt_s=0.0005"])
        assert "robot.pid.sample_time_s" in line and "sim.physics.dt_s" in line, line
    for name in ("match", "sim run"):
        line = _one_error_line(capsys, [*commands[name], "--set", "sim.physics.dt_s=0.003",
                                        "--set", "robot.pid.sample_time_s=0.003"])
        assert "planner.tick_hz" in line and "sim steps" in line, line


@pytest.mark.parametrize("argv", [
    ["match", "--duration", "0"], ["match", "--duration", "-1"], ["match", "--duration", "nan"],
    ["match", "--duration", "abc"], ["match", "--dur", "1"], ["match", "--nope"],
    ["sim", "serve", "--speed", "-1"], ["sim", "serve", "--speed", "nan"],
    ["sim", "serve", "--speed", "inf"], ["sim", "serve", "--duration", "0"],
    ["radio", "--duration", "-5"], ["router", "--duration", "nan"],
    ["bridge", "--serial", "/dev/nonexistent-modem", "--baudrate", "0", "--duration", "1"],
    ["bridge", "--serial", "/dev/nonexistent-modem", "--baudrate", "-9600", "--duration", "1"],
    ["bridge", "--duration", "1"], ["bench", "nope"], ["sim", "run"], ["sim"], [],
    ["sim", "run", "no_such_scenario"], ["sim", "run", "missing.toml"],
    ["vision", "--ssl-vision", "nonsense", "--duration", "1"],
    ["vision", "--ssl-vision", "127.0.0.1:99999", "--duration", "1"],
    ["referee", "listen", "127.0.0.1:0", "--duration", "1"],
    ["referee", "listen", "--duration", "-1"],
])
def test_bad_options_are_one_line(capsys, argv):
    iso = ["--set", f'bus.listen=["tcp/127.0.0.1:{free_port()}"]'] if len(argv) > 1 else []
    _one_error_line(capsys, [*argv, *iso] if argv[:1] != ["bridge"] or "--serial" in argv
                    else argv)


@pytest.mark.parametrize("argv", [
    ["referee", "send", "NOPE"], ["referee", "send", "halt", "--to", "nonsense"],
    ["referee", "send", "halt", "--repeat", "-1"], ["referee", "send", "halt", "--interval", "nan"],
    ["ssl-log", "show", "/nonexistent.log"], ["ssl-log", "show", "/tmp"],
    ["ssl-log", "show", "/etc/hostname"],
])
def test_bad_options_of_commands_without_a_bus_are_one_line(capsys, argv):
    _one_error_line(capsys, argv)


def test_robots_of_our_team_with_different_configs_are_one_line_until_the_planner_takes_them(
        capsys):
    """The planner and the radio take one config per team for now: say so, do not crash."""
    line = _one_error_line(capsys, [*_commands(f"tcp/127.0.0.1:{free_port()}")["match"],
                                    "--set", "robots.1.wheel_radius_m=0.025"])
    assert "different robot configs" in line, line


@pytest.fixture
def profiles(tmp_path):
    folder = tmp_path / "a_folder.toml"
    folder.mkdir()
    binary = tmp_path / "binary.toml"
    binary.write_bytes(bytes(range(256)) * 4)
    return {"directory": folder, "binary": binary, "missing": tmp_path / "missing.toml"}


@pytest.mark.parametrize("kind", ["directory", "binary", "missing"])
def test_a_config_that_is_no_toml_file_is_one_line_naming_it(capsys, profiles, kind):
    commands = _commands(f"tcp/127.0.0.1:{free_port()}")
    for argv in commands.values():
        line = _one_error_line(capsys, [*argv, "--config", str(profiles[kind])])
        assert str(profiles[kind]) in line, line


def _scenario(tmp_path, name: str, text: str):
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return str(path)


BASE = """name = "t"
duration_s = 1.0
realism = "none"
[[robots]]
id = 0
x_m = -1.0
y_m = -0.5
"""
CIRCLE = '\n[[orders]]\nkind = "circle"\nid = 0\ncx_m = 0.0\ncy_m = 0.0\n'

#: kind → (scenario text, what the error line must name)
BAD_SCENARIOS = {
    "circle_radius": (BASE + CIRCLE + "radius_m = -1\nspeed_mps = 0.5\n", "orders[0].radius_m"),
    "circle_speed": (BASE + CIRCLE + "radius_m = 0.5\nspeed_mps = 0\n", "orders[0].speed_mps"),
    "circle_laps": (BASE + CIRCLE + "radius_m = 0.5\nspeed_mps = 1\nlaps = -2\n",
                    "orders[0].laps"),
    "line_speed": (BASE + '\n[[orders]]\nkind = "line"\nid = 0\nx0_m = 0\ny0_m = 0\nx1_m = 1\n'
                   'y1_m = 0\nspeed_mps = -1\n', "orders[0].speed_mps"),
    "pose_type": (BASE + '\n[[orders]]\nkind = "pose"\nid = 0\nx_m = 1\ny_m = "a"\n',
                  "orders[0].y_m"),
    "pose_unknown": (BASE + '\n[[orders]]\nkind = "pose"\nid = 0\nx_m = 1\ny_m = 0\nz_m = 1\n',
                     "orders[0].z_m"),
    "kind": (BASE + '\n[[orders]]\nkind = "spin"\nid = 0\n', "orders[0].kind"),
    "max_speed": (BASE + '\n[[orders]]\nkind = "stop"\nid = 0\nmax_speed_mps = 0\n',
                  "orders[0].max_speed_mps"),
    "velocity_inf": (BASE + '\n[[orders]]\nkind = "velocity"\nid = 0\nvx_mps = inf\n',
                     "orders[0].vx_mps"),
    "dribbler": (BASE + '\n[[orders]]\nkind = "velocity"\nid = 0\ndribbler_pct = 101\n',
                 "orders[0].dribbler_pct"),
    "both_angles": (BASE + '\n[[orders]]\nkind = "pose"\nid = 0\nx_m = 1\ny_m = 0\n'
                    'theta_deg = 1\ntheta_rad = 1\n', "given twice"),
    "name_up": (BASE.replace('name = "t"', 'name = "../../x"'), "name"),
    "name_abs": (BASE.replace('name = "t"', 'name = "/tmp/x"'), "name"),
    "name_sub": (BASE.replace('name = "t"', 'name = "a/b"'), "name"),
    "overlap": (BASE + "\n[[robots]]\nid = 1\nx_m = -0.95\ny_m = -0.5\n", "overlaps"),
    "ball_out": (BASE + "\n[ball]\nx_m = 7.0\ny_m = 0.0\n", "ball"),
    "ball_in_robot": (BASE + "\n[ball]\nx_m = -1.0\ny_m = -0.45\n", "inside robots[0]"),
    "robot_out": (BASE.replace("x_m = -1.0", "x_m = -9.0"), "robots[0]"),
    "no_robots": ('name = "t"\nduration_s = 1.0\nrobots = []\n', "robots"),
    "too_many": (BASE + "".join(f"\n[[robots]]\nid = {i}\nx_m = {i * 0.3}\ny_m = 2.0\n"
                                for i in range(1, 7)), "division B allows 6"),
    "twice": (BASE + "\n[[robots]]\nid = 0\nx_m = 1.0\ny_m = 1.0\n", "appear twice"),
    "duration_zero": (BASE.replace("duration_s = 1.0", "duration_s = 0"), "duration_s"),
    "duration_nan": (BASE.replace("duration_s = 1.0", "duration_s = nan"), "duration_s"),
    "duration_long": (BASE.replace("duration_s = 1.0", "duration_s = 1e9"), "duration_s"),
    "order_late": (BASE + '\n[[orders]]\nkind = "stop"\nid = 0\nat_s = 9.0\n',
                   "orders[0].at_s"),
    "order_robot": (BASE + '\n[[orders]]\nkind = "stop"\nid = 5\n', "orders[0]"),
    "check_robot": (BASE + '\n[[checks]]\nkind = "cross_track"\nid = 3\nmax_rms_m = 0.1\n',
                    "checks[0]"),
    "check_limit": (BASE + '\n[[checks]]\nkind = "cross_track"\nid = 0\nmax_rms_m = -1\n',
                    "checks[0].max_rms_m"),
    "referee": (BASE + '\n[[referee]]\nat_s = 0.5\ncommand = "PAUSE"\n', "referee[0].command"),
    "robot_table": (BASE + "robot = { wheel_radius_m = 0 }\n", "robots[0].robot.wheel_radius_m"),
    "robot_table_key": (BASE + "robot = { wheels = 3 }\n", "robots[0].robot.wheels"),
    "preset": (BASE.replace('realism = "none"', 'realism = "hazy"'), "realism"),
    "seed": (BASE.replace('realism = "none"', 'realism = "none"\nseed = -1'), "seed"),
}


@pytest.mark.parametrize("kind", sorted(BAD_SCENARIOS))
def test_a_bad_scenario_is_one_line_naming_file_and_key(capsys, tmp_path, kind):
    text, key = BAD_SCENARIOS[kind]
    path = _scenario(tmp_path, kind, text)
    line = _one_error_line(capsys, ["sim", "run", path, "--report", str(tmp_path / "reports")])
    assert path in line and key in line, line
    assert not (tmp_path / "reports").exists() or not any((tmp_path / "reports").iterdir())


def test_an_unwritable_report_folder_is_found_before_anything_runs(capsys, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    for report in (blocker / "reports", "/proc/version/reports"):
        line = _one_error_line(capsys, ["sim", "run", "goto_pose", "paper_step",
                                        "--report", str(report)])
        assert str(report) in line and "cannot write" in line, line
    out = capsys.readouterr().out
    assert "PASS" not in out and "FAIL" not in out


def test_two_scenarios_of_one_name_would_share_a_report_folder(capsys, tmp_path):
    copy = _scenario(tmp_path, "other_file", GOTO)
    line = _one_error_line(capsys, ["sim", "run", "goto_pose", copy,
                                    "--report", str(tmp_path / "r")])
    assert "goto_pose" in line and "overwrite" in line, line


def test_orders_go_only_to_the_team_whose_stack_runs(capsys, tmp_path):
    yellow = _scenario(tmp_path, "yellow_order",
                       BASE + '\n[[robots]]\nteam = "yellow"\nid = 0\nx_m = 1.0\ny_m = 1.0\n'
                       '\n[[orders]]\nkind = "stop"\nteam = "yellow"\nid = 0\n')
    line = _one_error_line(capsys, ["sim", "run", yellow])
    assert "orders[0]" in line and "yellow" in line, line
