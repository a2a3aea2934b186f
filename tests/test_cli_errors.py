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
    ["referee", "internal", "--half", "0"], ["referee", "internal", "--duration", "nan"],
    ["sim", "serve", "--game", "--set", "team.robot_ids=[0, 1, 2, 3, 4, 5, 6]"],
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


@pytest.fixture(scope="module")
def footage_files(tmp_path_factory):
    """A short rendered video, its image folder, its calibration and an empty folder."""
    from footage import make_footage

    root = tmp_path_factory.mktemp("footage")
    footage = make_footage(n=3)
    (root / "empty").mkdir()
    (root / "binary.toml").write_bytes(b"\x00\xff\xfe binary")
    return {"video": str(footage.write_video(root / "game.avi")),
            "folder": str(footage.write_folder(root / "frames")),
            "calib": str(footage.write_calibration(root / "cal.toml")),
            "empty": str(root / "empty"), "missing": str(root / "missing.mp4"),
            "binary": str(root / "binary.toml"), "out": str(root / "never-written.toml")}


#: (argv with {placeholders} of ``footage_files``, text the error line must contain)
BAD_FOOTAGE = [
    (["vision", "--source", "video"], "vision.path"),
    (["vision", "--source", "camera", "--path", "abc"], "vision.path"),
    (["vision", "--source", "video", "--path", "{missing}"], "missing.mp4"),
    (["vision", "--source", "folder", "--path", "{empty}"], "no images"),
    (["vision", "--source", "video", "--path", "{video}", "--calib", "{missing}"],
     "missing.mp4"),
    (["vision", "--source", "video", "--path", "{video}", "--colours", "nosuch"], "nosuch"),
    (["vision", "--source", "folder", "--path", "{folder}", "--fps", "-3"], "vision.fps"),
    (["vision", "--source", "folder", "--path", "{folder}", "--fps", "nan"], "vision.fps"),
    (["vision", "--camera-id", "-1"], "vision.camera_id"),
    (["replay", "{missing}"], "missing.mp4"),
    (["replay", "{video}", "--fps", "0"], "vision.fps"),
    (["replay", "{folder}", "--fps", "inf"], "vision.fps"),
    (["replay", "{video}", "--calib", "{missing}"], "missing.mp4"),
    (["replay", "{video}", "--calib", "{calib}", "--camera-id", "7"], "camera_id"),
    (["replay", "{video}", "--out", "poses.txt"], "--out"),
    (["replay", "{empty}"], "no images"),
    (["replay", "{video}", "--colours", "{binary}"], "binary.toml: not a TOML file"),
    (["replay", "{video}", "--colours", "{empty}"], "empty: is a directory"),
    (["replay", "{video}", "--calib", "{binary}"], "binary.toml: not a TOML file"),
    (["calibrate", "colours", "{folder}/img_0000.png", "--clicks", "{binary}", "--out", "{out}"],
     "binary.toml: not a sample file"),
    (["calibrate", "colours", "{folder}/img_0000.png", "--clicks", "{empty}", "--out", "{out}"],
     "empty: no such sample file"),
]


@pytest.mark.parametrize(("argv", "text"), BAD_FOOTAGE)
def test_bad_footage_options_are_one_line(capsys, footage_files, argv, text):
    argv = [a.format(**footage_files) for a in argv]
    iso = ["--set", f'bus.listen=["tcp/127.0.0.1:{free_port()}"]', "--duration", "5"]
    line = _one_error_line(capsys, [*argv, *iso] if argv[0] == "vision" else argv)
    assert text in line, line
