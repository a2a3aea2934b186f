"""An error ends the process: every command that fails in its set-up (after its bus opened) or in
its loop closes its bus, leaves no thread that keeps the process alive, and a real process exits
within 5 s with its port free again."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
from support import free_port, free_udp_port

import host.process
import host.radio_cmd
import host.stack
import host.vision_cmd
from core.bus import Bus, open_buses
from host.cli import main
from host.process import StopFlag
from planner.node import PlannerNode
from planner.play_node import PlayNode
from planner.referee import RefereeReceiver
from radio.bridge import RadioBridge
from radio.node import RadioNode
from sim.node import SimNode
from sim.pacer import SimPacer
from sim.referee_node import RefereeNode
from vision.node import TrackerNode, VisionNode

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.timeout(120)


class Injected(RuntimeError):
    """The fault a test puts into a command (a stack fault, not a user error)."""


def _fail(*_args, **_kwargs):
    raise Injected("injected")


def _fail_after(calls: int, real):
    """``real`` for the first ``calls`` calls, then the injected fault."""
    count = [0]

    def wrapper(*args, **kwargs):
        count[0] += 1
        if count[0] > calls:
            raise Injected("injected")
        return real(*args, **kwargs)
    return wrapper


def _live_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if not t.daemon and t is not threading.main_thread()]


def _argv(command: str, port: int, duration: str = "2", out: Path | None = None) -> list[str]:
    iso = ["--set", f'bus.listen=["tcp/127.0.0.1:{port}"]']
    out = out or Path(tempfile.gettempdir()) / f"smallsize-lifetime-{port}"
    return {
        "match": ["match", "--headless", "--duration", duration],
        "sim run": ["sim", "run", "goto_pose"],
        "sim serve": ["sim", "serve", "--duration", duration],
        "radio": ["radio", "--duration", duration],
        "bridge": ["bridge", "--serial", "/dev/nonexistent-modem", "--duration", duration],
        "router": ["router", "--duration", duration],
        "planner": ["planner", "--duration", duration],
        "planner --play": ["planner", "--play", "--duration", duration],
        "tracker": ["tracker", "--duration", duration],
        "record": ["record", str(out.with_suffix(".mcap")), "--duration", duration],
        "ssl-log record": ["ssl-log", "record", str(out.with_suffix(".log")),
                           "--duration", duration],
        "referee listen": ["referee", "listen", f"127.0.0.1:{free_udp_port()}",
                           "--duration", duration],
        "referee internal": ["referee", "internal", "--duration", duration],
        "vision": ["vision", "--source", "bus", "--duration", duration],
    }[command] + iso


#: command → (where it fails in set-up, where it fails in its loop): (object, attribute, fault)
FAULTS = {
    "match": ((host.stack, "TrackerNode", _fail), (SimNode, "tick", 20)),
    "sim run": ((host.stack, "TrackerNode", _fail), (SimNode, "tick", 20)),
    "sim serve": ((SimNode, "__init__", _fail), (SimPacer, "tick", 5)),
    "radio": ((host.radio_cmd, "RadioNode", _fail), (RadioNode, "tick", 3)),
    "bridge": ((Bus, "subscribe", _fail), (RadioBridge, "poll", 5)),
    "router": ((host.radio_cmd, "_endpoints", _fail), (StopFlag, "wait", 1)),
    "planner": ((host.process, "bus_line", _fail), (PlannerNode, "tick", 3)),
    "planner --play": ((PlayNode, "__init__", _fail), (PlayNode, "tick", 3)),
    "tracker": ((host.process, "bus_line", _fail), (TrackerNode, "tick", 3)),
    "record": ((host.process, "say", _fail), (StopFlag, "wait", 1)),
    "ssl-log record": ((host.process, "say", _fail), (StopFlag, "wait", 1)),
    "referee listen": ((host.process, "say", _fail), (RefereeReceiver, "poll", 3)),
    "referee internal": ((host.process, "say", _fail), (RefereeNode, "tick", 3)),
    "vision": ((host.vision_cmd, "open_source", _fail), (VisionNode, "tick", 3)),
}


@pytest.mark.parametrize("phase", ["set-up", "loop"])
@pytest.mark.parametrize("command", sorted(FAULTS))
def test_a_failing_command_closes_its_bus_and_leaves_no_thread(monkeypatch, tmp_path, command,
                                                               phase):
    owner, name, fault = FAULTS[command][0 if phase == "set-up" else 1]
    if not callable(fault):
        fault = _fail_after(fault, getattr(owner, name))
    monkeypatch.setattr(owner, name, fault)
    before = _live_threads()
    with pytest.raises(Injected):              # a fault of the stack keeps its traceback
        main(_argv(command, free_port(), out=tmp_path / "out"))
    assert open_buses() == 0
    deadline = time.monotonic() + 5.0
    while len(_live_threads()) > len(before) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(_live_threads()) <= len(before), _live_threads()


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


INJECT = """
import sys
import {module} as m
real = m.{cls}.{method}
calls = [0]
def failing(*args, **kwargs):
    calls[0] += 1
    if calls[0] > {after}:
        raise RuntimeError("injected")
    return real(*args, **kwargs)
m.{cls}.{method} = failing
from host.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.alone
def test_real_processes_exit_within_5_s_after_an_error_and_free_their_port():
    """The issue's examples and faults in the loop of the long-running commands, as processes."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cases = []
    for argv in (["match", "--duration", "1", "--set", "radio.rate_hz=0"],
                 ["sim", "run", "goto_pose", "--set", "radio.rate_hz=0"],
                 ["match", "--set", "tracker.robot_pos_sigma_m=nan"]):
        port = free_port()
        cases.append((port, 2, [sys.executable, "-m", "host.cli", *argv, "--set",
                                f'bus.listen=["tcp/127.0.0.1:{port}"]']))
    for command, (module, cls, method, after) in {
            "match": ("sim.node", "SimNode", "tick", 200),
            "sim serve": ("sim.pacer", "SimPacer", "tick", 3),
            "radio": ("radio.node", "RadioNode", "tick", 5)}.items():
        port = free_port()
        code = INJECT.format(module=module, cls=cls, method=method, after=after)
        cases.append((port, 1, [sys.executable, "-c", code,
                                *_argv(command, port, duration="60")]))   # ends by the fault
    runs = []
    for batch in (cases[3:], cases[:3]):     # fewer at once: start-up is CPU-bound
        started = [_Run(port, rc, cmd, env) for port, rc, cmd in batch]
        for run in started:
            run.join()
        runs += started
    for run in runs:
        assert run.error_at is not None, (run.cmd, run.stderr)
        assert run.exit_after_error_s < 5.0, (run.cmd, run.exit_after_error_s, run.stderr)
        assert run.proc.returncode == run.rc, (run.cmd, run.stderr)
        if run.rc == 2:
            assert run.stderr.count("\n") == 1 and "smallsize: error:" in run.stderr
        else:
            assert "RuntimeError: injected" in run.stderr, run.stderr
        assert _port_free(run.port), f"port {run.port} still taken after {run.cmd}"


class _Run(threading.Thread):
    """A process whose stderr is watched for the error; records how long it lives after it."""

    def __init__(self, port: int, rc: int, cmd: list[str], env: dict) -> None:
        super().__init__(daemon=True)
        self.port, self.rc, self.cmd = port, rc, cmd
        self.proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, text=True)
        self.error_at: float | None = None
        self.exit_after_error_s = float("inf")
        self.stderr = ""
        self.start()

    def run(self) -> None:
        lines = []
        for line in self.proc.stderr:      # start-up on a loaded machine may take a while
            lines.append(line)
            if self.error_at is None and line.startswith(("Traceback", "smallsize: error:")):
                self.error_at = time.monotonic()
                try:
                    self.proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                self.exit_after_error_s = time.monotonic() - self.error_at
        self.proc.wait()
        self.stderr = "".join(lines)


HANG = """
import sys, time
from core.bus import Bus, BusConfig
port = int(sys.argv[1])
a = Bus(BusConfig(listen=(f"tcp/127.0.0.1:{port}",)))
b = Bus(BusConfig(listen=("tcp/127.0.0.1:0",), connect=(f"tcp/127.0.0.1:{port}",)))
inbox = a.queue("t/*")
a.subscribe("u/*", lambda key, payload: None)
time.sleep(0.3)
for i in range(50):
    b.put(f"t/{i}", b"x")
    b.put(f"u/{i}", b"x")
time.sleep(0.2)
print("raising", flush=True)
raise RuntimeError("a fault nobody caught, both buses still open")
"""


def test_a_bus_left_open_does_not_keep_the_process_alive():
    """Zenoh's callback threads are not daemons; without the backstop this process never ends."""
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-c", HANG, str(port)], cwd=REPO,
                            env={**os.environ, "PYTHONPATH": str(REPO)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline() == "raising\n"
        t0 = time.monotonic()
        proc.wait(timeout=5)
        assert time.monotonic() - t0 < 5
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1 and "nobody caught" in proc.stderr.read()


@pytest.mark.parametrize("argv", [["planner", "--play"], ["match", "--duration", "1"]],
                         ids=["planner", "match"])
def test_the_planners_compiled_kernels_load_before_any_bus_opens(argv):
    """A command that plans loads the compiled kernels (~1 s) before it opens its bus, so the
    first plan of a wall-clock stack does not stall the loop. Run in a fresh interpreter (this
    process may have imported them already): the first Bus records whether they were loaded,
    then refuses to open, which ends the command."""
    probe = (
        "import sys\n"
        "import core.bus\n"
        "from core.errors import UserError\n"
        "def opened(*a, **k):\n"
        "    print('kernels loaded:', 'planner.kernels' in sys.modules, flush=True)\n"
        "    raise UserError('probe: the bus stays closed')\n"
        "core.bus.Bus.__init__ = opened\n"
        "from host.cli import main\n"
        f"sys.exit(main({argv!r}))\n")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          timeout=60, cwd=REPO)
    assert "kernels loaded: True" in done.stdout, (done.stdout, done.stderr)
    assert done.returncode == 2, done.stderr        # the probe's refusal, as one error line
