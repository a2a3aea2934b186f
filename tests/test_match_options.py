"""``smallsize match``'s options as config keys, the shipped profiles, and the real-field match on
footage with a serial modem (a pty)."""

from __future__ import annotations

import argparse
import json
import os
import re
import select
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
from footage import BLUE_ID, make_footage
from support import REPO, free_port, free_udp_port

from core.bus import Bus, BusConfig
from core.config import ConfigError
from core.errors import UserError
from core.keys import TeamKeys
from core.msgs import DetectedRobot, DetectionFrame, LoopStats
from core.packet import decode_wheels
from core.ssl_vision import detection_proto, wrapper_bytes
from core.udp import REFEREE_ADDRESS, SSL_VISION_ADDRESS
from host.config import load_stack
from host.match_options import apply, profile_path, radio_items, team_items, vision_items
from radio.bridge import cobs_decode

PROFILES = sorted((REPO / "config").glob("*.toml"))
SHIPPED = {"embedded-sim", "real-field", "lab-camera"}


def _load(items):
    return load_stack((), items)


@pytest.mark.parametrize(("value", "keys"), [
    ("detections", {"match.vision": "sim", "sim_io.camera_path": "detections"}),
    ("frames", {"match.vision": "sim", "sim_io.camera_path": "frames"}),
    ("camera:2", {"match.vision": "camera", "vision.source": "camera", "vision.path": "2"}),
    ("video:/tmp/a b:c.mp4", {"match.vision": "camera", "vision.source": "video",
                              "vision.path": "/tmp/a b:c.mp4"}),
    ("ssl-vision", {"match.vision": "ssl-vision", "match.ssl_vision": SSL_VISION_ADDRESS}),
    ("ssl-vision:127.0.0.1:10020", {"match.vision": "ssl-vision",
                                    "match.ssl_vision": "127.0.0.1:10020"}),
])
def test_each_vision_form_sets_its_keys(value, keys):
    cfg = _load(vision_items(value))
    for dotted, want in keys.items():
        section, name = dotted.split(".")
        assert getattr(getattr(cfg, section), name) == want, dotted


@pytest.mark.parametrize("bad", ["", "camera", "camera:x", "video:", "frames:1", "sim",
                                 "ssl-vision:nohost:1", "ssl-vision:1.2.3.4:99999", "ü"])
def test_a_bad_vision_value_is_one_error_naming_the_option(bad):
    with pytest.raises(UserError, match=r"^--vision"):
        vision_items(bad)


def test_radio_and_team_forms():
    cfg = _load(vision_items("camera:0") + radio_items("serial:/dev/ttyACM3")
                + team_items("yellow"))
    assert (cfg.match.radio, cfg.match.serial_port, cfg.team.color) == (
        "serial", "/dev/ttyACM3", "yellow")
    assert _load(radio_items("sim")).match.radio == "sim"
    for bad in ("serial", "serial:", "sim:1", "usb:/dev/x"):
        with pytest.raises(ConfigError, match=r"^--radio"):
            radio_items(bad)
    with pytest.raises(ConfigError, match=r"^--team"):
        team_items("red")


def test_options_go_before_the_command_line_set_which_wins():
    args = argparse.Namespace(config=["real-field"], overrides=["team.color=\"blue\""],
                              vision="ssl-vision:127.0.0.1:10020", radio=None, team="yellow")
    apply(args)
    assert args.config == [str(REPO / "config" / "real-field.toml")]
    cfg = load_stack(args.config, args.overrides)
    assert cfg.team.color == "blue" and cfg.match.ssl_vision == "127.0.0.1:10020"


def test_camera_path_and_vision_must_agree():
    def args(vision, camera_path):
        return argparse.Namespace(config=[], overrides=[], vision=vision, radio=None, team=None,
                                  camera_path=camera_path)
    agreeing = args("frames", "frames")
    apply(agreeing)
    assert load_stack((), agreeing.overrides).sim_io.camera_path == "frames"
    apply(args(None, "both"))                      # --camera-path alone: its own key
    for vision in ("detections", "camera:0"):
        with pytest.raises(ConfigError, match="--camera-path frames and --vision"):
            apply(args(vision, "frames"))


def test_profile_names_resolve_only_to_existing_files(tmp_path):
    mine = tmp_path / "mine.toml"
    mine.write_text("")
    assert profile_path(str(mine)) == str(mine)
    assert profile_path("lab-camera") == str(REPO / "config" / "lab-camera.toml")
    assert profile_path("no-such-profile") == "no-such-profile"


def test_the_rules_between_match_keys():
    for items, key in ((['match.vision="ssl-vision"'], "match.ssl_vision"),
                       (['match.vision="ssl-vision"', 'match.ssl_vision="x:1"'],
                        "match.ssl_vision"),
                       (['match.vision="camera"', 'match.radio="serial"'], "match.serial_port"),
                       (['match.radio="serial"', 'match.serial_port="/dev/x"'], "match.radio")):
        with pytest.raises(ConfigError, match=re.escape(f"key '{key}'")):
            _load(items)


# --- the shipped profiles ---------------------------------------------------------------------


def _strings(value):
    if isinstance(value, str):
        yield value
    elif isinstance(value, dict):
        for v in value.values():
            yield from _strings(v)
    elif isinstance(value, list):
        for v in value:
            yield from _strings(v)


def test_the_three_set_ups_are_shipped():
    assert {p.stem for p in PROFILES} >= SHIPPED


@pytest.mark.parametrize("path", PROFILES, ids=lambda p: p.stem)
def test_each_profile_loads_and_keeps_the_network_rule(path):
    cfg = load_stack([str(path)])
    assert not cfg.bus.multicast_scouting
    for ep in (*cfg.bus.listen, *cfg.bus.connect):
        assert ep.startswith(("tcp/127.0.0.1:", "tcp/[::1]:")), (path.name, ep)
    assert cfg.ui.host in ("127.0.0.1", "::1")
    multicast = [s for s in _strings(tomllib.loads(path.read_text()))
                 if re.match(r"22[4-9]\.|23\d\.", s)]
    assert not multicast or path.stem == "real-field", (path.name, multicast)


def test_the_profiles_say_what_their_set_up_is():
    field = load_stack([str(REPO / "config" / "real-field.toml")])
    assert (field.match.vision, field.match.radio) == ("ssl-vision", "serial")
    assert field.match.ssl_vision == SSL_VISION_ADDRESS and field.referee.listen == REFEREE_ADDRESS
    assert len(field.team.robot_ids) == 11 and field.field.division == "A"
    lab = load_stack([str(REPO / "config" / "lab-camera.toml")])
    assert (lab.match.vision, lab.vision.source, lab.match.radio) == ("camera", "camera",
                                                                      "serial")
    assert not lab.referee.listen
    sim = load_stack([str(REPO / "config" / "embedded-sim.toml")])
    assert (sim.match.vision, sim.sim_io.camera_path) == ("sim", "frames")


# --- the command ------------------------------------------------------------------------------


def _smallsize(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "host.cli", *args], capture_output=True,
                          text=True, cwd=REPO, timeout=timeout,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})


@pytest.mark.parametrize("argv", [
    ["--vision", "webcam"], ["--radio", "usb"], ["--team", "green"],
    ["--vision", "camera:0"],                          # no calibration
    ["--radio", "serial:/dev/ttyS9"],                  # real robots, simulated vision
    ["--config", "no-such-profile"],
    ["--vision", "frames", "--camera-path", "detections"],   # the same key, two answers
])
def test_bad_match_options_are_one_error_line_and_exit_2(argv):
    out = _smallsize("match", "--headless", "--duration", "1", *argv)
    assert out.returncode == 2, out.stderr
    assert out.stderr.count("\n") == 1 and out.stderr.startswith("smallsize: error: ")
    assert "Traceback" not in out.stderr


class Modem:
    """The far end of a pty: the radio modem's UART."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        self.path = os.ttyname(self.slave)
        self.rx = b""

    def read_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            if select.select([self.master], [], [], left)[0]:
                try:
                    self.rx += os.read(self.master, 65536)
                except OSError:
                    return

    def packets(self):
        return [decode_wheels(cobs_decode(p)) for p in self.rx.split(b"\x00") if p]

    def close(self) -> None:
        os.close(self.master)
        os.close(self.slave)


@pytest.mark.slow
@pytest.mark.alone
def test_a_match_on_footage_sends_wheel_packets_to_the_serial_modem(tmp_path: Path):
    footage = make_footage(45)           # 1.5 s at 30 fps: blue 3 drives across the view
    video = footage.write_video(tmp_path / "field.avi")
    cal = footage.write_calibration(tmp_path / "cal.toml")
    modem = Modem()
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", "host.cli", "match", "--headless", "--duration", "3",
             "--vision", f"video:{video}", "--radio", f"serial:{modem.path}",
             "--set", f"vision.calibration={json.dumps(str(cal))}",
             "--set", f"team.robot_ids=[{BLUE_ID}]",
             "--set", f'bus.listen=["tcp/127.0.0.1:{free_port()}"]'],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})
        deadline = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < deadline:
            modem.read_for(0.1)
        out, err = proc.communicate(timeout=30)
        modem.read_for(0.2)
        packets = modem.packets()
    finally:
        modem.close()
    assert proc.returncode == 0, out + err
    assert "seen by our detector on video" in out
    assert packets and {p.robot_id for p in packets} == {BLUE_ID}
    assert {p.team for p in packets} == {"blue"}
    # the robot was seen and driven (not only braked), then halted on the way out
    assert any(any(abs(w) > 0.1 for w in p.wheel_speeds_radps) for p in packets), packets[-5:]
    assert all(p.halt for p in packets[-3:])
    frames = int(re.search(r"(\d+) frames tracked", err).group(1))
    assert frames >= 30, err


@pytest.mark.slow
@pytest.mark.alone
def test_a_match_on_ssl_vision_plans_from_league_packets_and_watches_its_loop():
    udp = free_udp_port()
    bus_ep = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "host.cli", "match", "--headless", "--duration", "4",
         "--vision", f"ssl-vision:127.0.0.1:{udp}", "--team", "yellow",
         "--set", "team.robot_ids=[0,1]", "--set", f'bus.listen=["{bus_ep}"]'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})
    keys = TeamKeys("yellow")
    try:
        first = proc.stdout.readline()         # the start line: the match's bus listens now
        with Bus(BusConfig(mode="client", listen=(), connect=(bus_ep,))) as bus, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
            wheels = bus.queue(keys.wheels("*"), None, maxlen=100_000)
            stats = bus.queue(keys.loop, LoopStats)
            k = 0
            while proc.poll() is None and k < 600:
                now = time.time()
                frame = DetectionFrame(camera_id=0, frame_number=k, t_capture_ns=0,
                                       t_sent_ns=0, robots=tuple(
                                           DetectedRobot(team="yellow", robot_id=i, x_m=1.0 + i,
                                                         y_m=0.5, theta_rad=0.0)
                                           for i in (0, 1)))
                out.sendto(wrapper_bytes(detection_proto(frame, now - 0.005, now)),
                           ("127.0.0.1", udp))
                k += 1
                time.sleep(1 / 60)
            stdout, stderr = proc.communicate(timeout=30)
            stdout = first + stdout
            bus.settle()
            packets = [decode_wheels(data) for _, data in wheels.drain()]
            watched = [s for _, s in stats.drain()]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stdout + stderr
    assert "seen by SSL-Vision at 127.0.0.1" in stdout
    assert {p.robot_id for p in packets} == {0, 1} and {p.team for p in packets} == {"yellow"}
    assert any(any(abs(w) > 0.1 for w in p.wheel_speeds_radps) for p in packets)
    done = [s for s in watched if s.frames]
    assert done, watched[-3:]
    # on the wall clock now: a league frame's 5 ms before sending, then our loop's own waits
    assert all(0 < s.latency_p50_ms < 200 for s in done), done[-1]
    assert max(s.robots_seen for s in done) == 2
    assert re.search(r"smallsize match: .* 2 robots seen \| \d+ frames/s", stdout), stdout

