"""The README and ``--help`` say what the code does: every command example runs, every ``--set``
example names a key that exists, the braking limit is the same number everywhere, and start-up
refuses a package that resolves outside the project."""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from footage import make_footage
from support import free_port

from host.cli import PackageClash, build_parser, check_packages
from host.config import StackConfig, load_stack

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()
#: Commands that run until stopped: the example runs until its start line, then gets Ctrl-C.
LONG_RUNNING = ("sim serve", "radio", "bridge", "router", "ui")
OPENS_BUS = ("match", "vision", *LONG_RUNNING)


def readme_commands() -> list[list[str]]:
    """Every ``smallsize`` command line of the README: those in its shell blocks and the one the
    ``make run RUN_ARGS=...`` example runs."""
    commands = []
    for block in re.findall(r"```sh\n(.*?)```", README, flags=re.S):
        for line in block.splitlines():
            if line.startswith(".venv/bin/smallsize"):
                commands.append(shlex.split(line.split("#", 1)[0])[1:])
    makefile = (REPO / "Makefile").read_text()
    assert "$(VENV)/bin/smallsize match $(RUN_ARGS) --camera-path $(CAMERA_PATH)" in makefile
    for args in re.findall(r'make run RUN_ARGS="([^"]*)"', README):
        commands.append(["match", *shlex.split(args)])
    return commands


def _helps(parser: argparse.ArgumentParser) -> list[str]:
    """The ``--help`` text of ``parser`` and of all its sub-commands."""
    texts = [parser.format_help()]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                texts += _helps(sub)
    return texts


def help_set_examples() -> list[str]:
    """The ``--set`` examples of every command's ``--help``."""
    text = " ".join(" ".join(_helps(build_parser())).split())
    return sorted(set(re.findall(r"--set\s+([a-z_]+(?:\.[a-z_0-9]+)+=[^\s)]+)", text)))


def test_make_run_plays_both_teams_refereed_with_the_ui_and_the_readme_says_so():
    makefile = (REPO / "Makefile").read_text()
    defaults = dict(re.findall(r"^(RUN_ARGS|CAMERA_PATH) \?= (.*)$", makefile, flags=re.M))
    argv = ["match", *shlex.split(defaults["RUN_ARGS"]), "--camera-path",
            defaults["CAMERA_PATH"]]
    args = build_parser().parse_args(argv)
    assert args.both_teams and not args.headless and args.duration == 20
    assert args.camera_path == "frames"  # vision in the loop: our detector reads rendered images
    assert "`smallsize match --both-teams --duration 20`" in README
    assert "--both-teams" in re.findall(r'make run RUN_ARGS="([^"]*)"', README)[0]


def test_the_readme_lists_every_built_command():
    names = {" ".join(c[:2]) if c[0] == "sim" else c[0] for c in readme_commands()}
    assert {"--help", "sim run", "bench", "match", "sim serve", "radio", "bridge",
            "router"} <= names


def test_every_help_set_example_names_an_existing_key():
    examples = help_set_examples()
    assert "planner.limits.max_speed_mps=2.0" in examples
    for item in examples:
        load_stack(overrides=[item])                   # an unknown key would raise here


@pytest.mark.slow
def test_every_readme_command_example_runs(tmp_path):
    """Each example as a process, side by side; bus commands on a free loopback port (never the
    default 7447), the long-running ones stopped with Ctrl-C once they have started; the footage
    examples read a short rendered video and its calibration."""
    (tmp_path / "config").symlink_to(REPO / "config")
    footage = make_footage(n=6)                  # the files the footage examples name
    footage.write_video(tmp_path / "game.mp4")
    footage.write_calibration(tmp_path / "cal.toml")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    runs = []
    for argv in readme_commands():
        name = " ".join(argv[:2]) if argv[0] == "sim" else argv[0]
        extra = []
        if name in OPENS_BUS:
            extra = ["--set", f'bus.listen=["tcp/127.0.0.1:{free_port()}"]']
        if name in ("ui", "match"):
            extra += ["--set", f"ui.port={free_port()}"]
        proc = subprocess.Popen([sys.executable, "-m", "host.cli", *argv, *extra], cwd=tmp_path,
                                env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        runs.append((name, argv, proc))
    runs.sort(key=lambda run: run[0] not in LONG_RUNNING)   # stop those first: sim serve spins
    try:
        for name, argv, proc in runs:
            if name in LONG_RUNNING:
                seen = []
                while not (seen and seen[-1].startswith(f"smallsize {name}:")) and len(seen) < 20:
                    seen.append(proc.stderr.readline())
                assert seen[-1].startswith(f"smallsize {name}:"), (argv, seen)
                time.sleep(0.3)
                proc.send_signal(signal.SIGINT)
            try:
                out, err = proc.communicate(timeout=240)
            except subprocess.TimeoutExpired:
                proc.kill()
                pytest.fail(f"{argv} did not finish")
            assert "Traceback" not in err, (argv, err)
            if name in LONG_RUNNING:
                assert proc.returncode == 0 and "stopped (SIGINT)" in err, (argv, err)
            elif name == "match" and "--both-teams" in argv:     # a game: score and status
                assert proc.returncode == 0, (argv, err)
                assert re.search(r"^smallsize match: .* robots seen .* \| blue \d+:\d+ yellow "
                                 r"\| [A-Z_]+$", out, flags=re.M), (argv, out)
                assert "score: blue" in out, (argv, out)
                if "--headless" not in argv:
                    assert "smallsize match: UI at http://127.0.0.1:" in err, (argv, out, err)
            elif name == "match":
                assert proc.returncode in (0, 1), (argv, err)
                assert "robots reached their goals" in out, (argv, err)
            else:
                assert proc.returncode == 0, (argv, out, err)
            if name == "bench":
                assert isinstance(json.loads(out), dict)
            if name == "match" and "division-a" in " ".join(argv):
                assert "division A, 11 blue robots vs 11 yellow" in out
            if name == "vision":
                assert "stopped (end of footage): 6 frames detected" in err, (argv, err)
            if name == "replay":
                assert len((tmp_path / "poses.csv").read_text().splitlines()) > 6
                assert (tmp_path / "seen.mp4").stat().st_size > 0
            if name == "sim run":
                for scenario in ("paper_step", "paper_line", "paper_circle"):
                    text = (tmp_path / "reports" / scenario / "result.json").read_text()
                    info = json.loads(text, parse_constant=lambda c: pytest.fail(f"bare {c}"))
                    assert info["passed"] is True
                    for check in info["checks"]:
                        figures = check["figures"].values()
                        assert figures and all(v is None or isinstance(v, int | float)
                                               for v in figures)
    finally:                                 # a failed check leaves no process behind
        for _, _, proc in runs:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()


def test_the_braking_limit_is_one_number_below_the_carpets_grip():
    cfg = StackConfig()
    a = np.radians(cfg.robot.wheel_angles_deg)
    grip = cfg.sim.traction.carpet_friction * cfg.sim.body.gravity_mps2 / len(a)
    forward, sideways = grip * np.abs(np.sin(a)).sum(), grip * np.abs(np.cos(a)).sum()
    brake = cfg.planner.limits.max_brake_mps2
    assert brake < min(forward, sideways)
    assert cfg.planner.rules.halt_brake_mps2 <= brake          # HALT must not slip either
    planner_doc = (REPO / "docs" / "planner.md").read_text()
    sim_doc = (REPO / "docs" / "sim.md").read_text()
    decisions = (REPO / "docs" / "decisions.md").read_text()
    source = (REPO / "planner" / "config.py").read_text()
    for text in (planner_doc, sim_doc, decisions, source):
        assert f"{brake:g} m/s²" in text
        assert f"{min(forward, sideways):.1f} m/s²" in text
        mentioned = {float(m) for m in re.findall(r"brak\w*[^.]{0,40}?(\d+\.\d) m/s²", text)}
        assert mentioned <= {brake, round(min(forward, sideways), 1)}, mentioned
    assert f"{forward:.1f} m/s²" in sim_doc


def test_start_up_names_a_package_that_resolves_outside_the_project(tmp_path):
    with pytest.raises(PackageClash, match=r"package 'core' resolves to .*core"):
        check_packages(tmp_path)
    check_packages()                                   # this checkout is whole


def test_a_shadowing_control_package_stops_smallsize_with_one_line(tmp_path):
    shadow = tmp_path / "control"
    shadow.mkdir()
    (shadow / "__init__.py").write_text("raise SystemExit('the shadow ran')\n")
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from host.cli import main; "
            "sys.exit(main(['--help']))")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=REPO,
                         env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 2, out
    assert out.stderr.count("\n") == 1 and "package 'control'" in out.stderr, out.stderr
    assert str(shadow) in out.stderr and "the shadow ran" not in out.stderr
