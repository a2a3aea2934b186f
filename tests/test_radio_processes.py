"""The radio as processes on loopback: ``smallsize sim serve``, ``radio``, ``bridge`` and ``router``
as real subprocesses, with this test as the planner and observer.

Covered: the robot stops when the radio process dies (watchdog, measured on the sim's clock) and
follows a restarted radio (sequence numbers back at 0), with and without a team key; a clean
shutdown halts the robots at once; the team key never shows in any output; the serial bridge
over a pseudo-terminal survives the device vanishing; the router routes and stays on loopback.
"""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import subprocess
import threading
import time

import pytest
from support import SMALLSIZE, base_env, endpoint, free_port, process_sockets, wait_for

from control.config import RobotConfig
from control.firmware import Firmware
from core import codec, packet
from core.bus import Bus, BusConfig
from core.keys import FieldKeys, TeamKeys
from core.msgs import RobotCommand, SimControl, SimControlReply, SimTruth
from radio.bridge import cobs_decode, cobs_encode
from radio.node import HALT_REPEATS
from radio.packet import PacketWriter

pytestmark = [pytest.mark.timeout(120), pytest.mark.alone]



KEY_HEX = "c0ffee00112233445566778899aabbccddeeff0123456789abcdef0011223344"
OTHER_HEX = "0badc0de0badc0de0badc0de0badc0de0badc0de0badc0de0badc0de0badc0de"
TEAM = TeamKeys("blue")
FIELD = FieldKeys()
OMEGA_RADPS = 6.0
CFG = RobotConfig()
WHEEL_RADPS = CFG.wheel_distance_m * OMEGA_RADPS / CFG.wheel_radius_m   # every wheel, pure spin
WATCHDOG_MS = CFG.watchdog_s * 1000


def leaked(texts: list[str], *hexes: str, window: int = 12) -> list[str]:
    """Every ``window``-long piece of a key's hex found in any text (any case)."""
    found = []
    for text in texts:
        low = text.lower()
        for h in hexes:
            found += [h[i:i + window] for i in range(len(h) - window + 1)
                      if h[i:i + window].lower() in low]
    return found


# --- watchdog and restart across processes -------------------------------------------------------

class Observer:
    """This test's bus: the planner (commands at 100 Hz) and a record of telemetry and truth."""

    def __init__(self, listen: str, connect: str) -> None:
        self.bus = Bus(BusConfig(listen=(listen,), connect=(connect,)))
        self._tel = self.bus.queue(TEAM.telemetry("*"), None, maxlen=200_000)
        self._truth = self.bus.queue(FIELD.sim_truth, SimTruth, maxlen=200_000)
        self.telemetry: list[packet.Telemetry] = []
        self.truth: list[tuple[int, float]] = []           # (sim t_ns, max |wheel speed|)
        self._stop = threading.Event()
        self._planner = threading.Thread(target=self._plan, daemon=True)
        self._planner.start()

    def _plan(self) -> None:
        while not self._stop.wait(0.01):
            self.bus.publish(TEAM.command(0), RobotCommand(
                t_ns=time.monotonic_ns(), robot_id=0, vx_mps=0.0, vy_mps=0.0,
                omega_radps=OMEGA_RADPS))

    def collect(self) -> None:
        # this observer holds no key: it reads keyed (v2) telemetry without checking the tag
        self.telemetry += [packet.decode_telemetry(d, authenticate=False)
                           for _, d in self._tel.drain()]
        self.truth += [(t.t_ns, max(abs(w) for w in t.robots[0].wheel_speeds_radps))
                       for _, t in self._truth.drain()]

    def following(self) -> bool:
        """The robot spins its wheels at the commanded speed on good packets."""
        self.collect()
        return (bool(self.telemetry) and not self.telemetry[-1].watchdog_tripped
                and bool(self.truth) and abs(self.truth[-1][1] - WHEEL_RADPS) < 0.1 * WHEEL_RADPS)

    def close(self) -> None:
        self._stop.set()
        self._planner.join()
        self.bus.close()


def last_packet_ms(tel: list[packet.Telemetry]) -> tuple[int, int, int]:
    """(robot ms of the report before the final sequence number appeared, robot ms of the first
    report showing it, that sequence number): the last packet was accepted in between."""
    final = tel[-1].last_seq
    i = len(tel) - 1
    while i > 0 and tel[i - 1].last_seq == final:
        i -= 1
    return tel[i - 1].robot_time_ms, tel[i].robot_time_ms, final


def speed_below(truth: list[tuple[int, float]], after_ms: float, frac: float) -> float:
    """Sim ms of the first truth sample after ``after_ms`` with every wheel below frac × target."""
    return next(t / 1e6 for t, w in truth if t / 1e6 > after_ms and w < frac * WHEEL_RADPS)


@pytest.mark.slow
@pytest.mark.parametrize("keyed", [False, True], ids=["no-key", "team-key"])
def test_robot_stops_when_the_radio_dies_and_follows_a_restarted_radio(procs, keyed):
    env = base_env(**({"SMALLSIZE_BLUE_KEY": KEY_HEX} if keyed else {}))
    sim_port, obs_port = free_port(), free_port()
    one_robot = ["--set", "team.robot_ids=[0]"]
    procs(["sim", "serve", "--duration", "90", *one_robot, "--set", "realism=realistic",
           "--set", f'bus.listen=["{endpoint(sim_port)}"]',
           "--set", "sim_io.truth_rate_hz=1000", "--set", "sim_io.telemetry_rate_hz=1000"],
          "sim", env)
    radio_args = ["radio", "--duration", "90", *one_robot,
                  "--set", f'bus.connect=["{endpoint(sim_port)}","{endpoint(obs_port)}"]']
    obs = Observer(endpoint(obs_port), endpoint(sim_port))
    try:
        wait_for(lambda: obs.collect() or bool(obs.truth and obs.telemetry), 20,
                 "the sim's truth and telemetry")
        reply = codec.decode(SimControlReply, obs.bus.query(
            FIELD.sim_control, codec.encode(SimControl(op="state")), timeout_s=5)[0])
        assert reply.ok and not reply.paused
        assert obs.telemetry[-1].watchdog_tripped           # no radio yet: the robot waits

        radio = procs(radio_args, "radio", env)
        wait_for(obs.following, 20, "the robot to follow the first radio")
        time.sleep(1.5)
        radio.stop(signal.SIGKILL)                          # a crash: no goodbye packet
        kill_wall = time.monotonic()
        wait_for(lambda: obs.collect() or (
            bool(obs.truth) and obs.truth[-1][0] / 1e6 > obs.telemetry[-1].robot_time_ms - 1
            and time.monotonic() - kill_wall > 0.6), 10, "sim time to pass")
        tel = obs.telemetry
        before_ms, first_ms, final_seq = last_packet_ms(tel)
        trip_ms = next(t.robot_time_ms for t in tel if t.robot_time_ms >= first_ms
                       and t.watchdog_tripped)
        # the firmware gives up exactly one watchdog period after the last packet, not later
        assert trip_ms - first_ms >= WATCHDOG_MS - 1 and trip_ms - before_ms <= WATCHDOG_MS + 1
        spinning_until = max(t for t, w in obs.truth if t / 1e6 <= first_ms + WATCHDOG_MS - 5
                             and w > 0.9 * WHEEL_RADPS) / 1e6
        assert spinning_until >= first_ms + WATCHDOG_MS - 10   # held the set point until then
        half_ms = speed_below(obs.truth, trip_ms - 1, 0.5)
        tenth_ms = speed_below(obs.truth, trip_ms - 1, 0.1)
        assert half_ms - before_ms <= WATCHDOG_MS + 15         # braking starts at the trip
        assert tenth_ms - before_ms <= WATCHDOG_MS + 70        # measured ≈ 100 + 40 ms here
        print(f"\nkeyed={keyed}: trip {trip_ms - first_ms}..{trip_ms - before_ms} ms after the "
              f"last packet; wheels < 50 % at +{half_ms - before_ms:.0f} ms, < 10 % at "
              f"+{tenth_ms - before_ms:.0f} ms")

        restarted = procs(radio_args, "radio", env)         # sequence numbers from 0 again
        wait_for(obs.following, 20, "the robot to follow the restarted radio")
        assert obs.telemetry[-1].last_seq < final_seq       # it took the lower numbers

        assert restarted.stop(signal.SIGTERM) == 0          # clean stop: halt packets at once
        wait_for(lambda: obs.collect() or any(t.halted for t in obs.telemetry[-200:]), 10,
                 "the halt packet")
        halted = next(t for t in obs.telemetry[-200:] if t.halted)
        assert not halted.watchdog_tripped
        wait_for(lambda: obs.collect() or obs.truth[-1][0] / 1e6 > halted.robot_time_ms + 200,
                 10, "sim time to pass")
        assert speed_below(obs.truth, halted.robot_time_ms - 1, 0.1) - halted.robot_time_ms < 70
    finally:
        obs.close()


# --- the team key in process output --------------------------------------------------------------

def run_cli(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([*SMALLSIZE, *args], env=env, capture_output=True, text=True,
                          timeout=60)


@pytest.mark.slow
def test_team_key_tags_packets_and_never_shows_in_output():
    env = base_env(SMALLSIZE_BLUE_KEY=KEY_HEX)
    texts = []
    r = run_cli(["radio", "--help"], env)
    assert r.returncode == 0 and "--duration" in r.stdout
    texts.append(r.stdout + r.stderr)

    port = free_port()
    robot = Firmware(1, "blue", [0], key=bytes.fromhex(KEY_HEX))
    with Bus(BusConfig(listen=(endpoint(port),))) as bus:
        wheels = bus.queue(TEAM.wheels("*"))
        done = threading.Event()

        def report() -> None:             # the robot's telemetry: the radio learns its nonce
            while not done.wait(0.01):
                bus.put(TEAM.telemetry(0), robot.telemetry(0, 0, battery_mv=16_000))

        reporter = threading.Thread(target=report, daemon=True)
        reporter.start()
        try:
            r = run_cli(["radio", "--duration", "1.5", "--set", "team.robot_ids=[0]",
                         "--set", f'bus.connect=["{endpoint(port)}"]'], env)
        finally:
            done.set()
            reporter.join()
        assert r.returncode == 0, r.stderr
        assert "with auth tag" in r.stderr
        texts.append(r.stdout + r.stderr)
        time.sleep(0.2)
        sent = [d for _, d in wheels.drain()]
    assert len(sent) > 50 and all(len(d) == packet.WHEEL_TAGGED_SIZE for d in sent)
    results = [robot.receive(0, d, k * 1_000_000)[1] for k, d in enumerate(sent, start=1)]
    polls = results.count("unbound")        # before the first telemetry reached the radio
    assert results == ["unbound"] * polls + ["accepted"] * (len(sent) - polls), results
    assert len(sent) - polls > 50
    nonce = robot.boot_nonce[0]
    assert sum(packet.decode_wheels(d, bytes.fromhex(KEY_HEX), nonce).halt
               for d in sent[polls:]) == HALT_REPEATS
    for bad in (KEY_HEX + "z", KEY_HEX[:-1], KEY_HEX[:24]):   # not hex, odd length, too short
        r = run_cli(["radio", "--duration", "1", "--set", "team.robot_ids=[0]",
                     "--set", f'bus.connect=["{endpoint(free_port())}"]'],
                    base_env(SMALLSIZE_BLUE_KEY=bad))
        assert r.returncode == 2 and "$SMALLSIZE_BLUE_KEY" in r.stderr, r.stderr
        assert r.stderr.count("\n") == 1                       # one message, no traceback
        texts.append(r.stdout + r.stderr)
    r = run_cli(["radio", "--duration", "1", "--set", f"radio.key_hex={OTHER_HEX}",
                 "--set", f'bus.connect=["{endpoint(free_port())}"]'], env)
    assert r.returncode == 2 and "set it in one place" in r.stderr
    texts.append(r.stdout + r.stderr)
    assert leaked(texts, KEY_HEX, OTHER_HEX) == []


# --- serial bridge over a pseudo-terminal --------------------------------------------------------

class Modem:
    """The far end of a pty pair: what a radio modem would see on its UART."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        self.path = os.ttyname(self.slave)
        self._rx = b""

    def frames(self) -> list[bytes]:
        """Complete frames read so far (non-blocking), decoded."""
        while True:
            try:
                ready, _, _ = select.select([self.master], [], [], 0)
                if not ready:
                    break
                chunk = os.read(self.master, 4096)
            except OSError:
                break
            if not chunk:
                break
            self._rx += chunk
        *done, self._rx = self._rx.split(b"\x00")
        return [cobs_decode(f) for f in done if f]

    def write_frame(self, payload: bytes) -> None:
        os.write(self.master, b"\x00" + cobs_encode(payload) + b"\x00")

    def close(self) -> None:
        os.close(self.master)
        os.close(self.slave)


@pytest.mark.slow
def test_bridge_process_over_a_pty_survives_the_device_vanishing(procs, tmp_path):
    port = free_port()
    device = tmp_path / "modem"
    modem = Modem()
    os.symlink(modem.path, device)
    writer = PacketWriter("blue")
    bridge = procs(["bridge", "--serial", str(device), "--duration", "60",
                    "--set", f'bus.connect=["{endpoint(port)}"]'], "bridge")
    second = None
    with Bus(BusConfig(listen=(endpoint(port),))) as bus:
        telemetry = bus.queue(TEAM.telemetry("*"))
        got: list[bytes] = []

        def deliver(m: Modem, count: int, what: str) -> list[bytes]:
            """Publish ``count`` packets (re-sending the first until the path is up)."""
            sent = []
            while True:
                data = writer.pack(len(sent) % 4, (1.0, -2.0, 3.5, -4.25), 10**9)
                bus.put(TEAM.wheels(len(sent) % 4), data)
                sent.append(data)
                time.sleep(0.005)
                got.extend(m.frames())
                if got:
                    break
                if len(sent) > 1000:
                    raise AssertionError(f"no frame on the pty ({what})")
            first = sent.index(got[0])
            for _ in range(count):
                data = writer.pack(len(sent) % 4, (0.5, 0.25, -0.125, 8.0), 10**9)
                bus.put(TEAM.wheels(len(sent) % 4), data)
                sent.append(data)
            wait_for(lambda: got.extend(m.frames()) or len(got) >= len(sent) - first, 10,
                     f"all frames ({what})")
            return sent[first:]

        sent = deliver(modem, 200, "first device")
        assert got == sent                      # intact, in order, nothing lost or duplicated

        tel = packet.encode_telemetry(packet.Telemetry(
            team="blue", robot_id=2, last_seq=9, robot_time_ms=5, battery_mv=16000,
            wheel_speeds_radps=(1.0, 2.0, 3.0, 4.0)))
        os.write(modem.master, b"\x17\x42garbage\x00")          # line noise: one framing error
        modem.write_frame(tel)
        arrived: list = []
        wait_for(lambda: arrived.extend(telemetry.drain()) or bool(arrived), 10,
                 "telemetry on the bus")
        time.sleep(0.1)
        assert arrived + telemetry.drain() == [(TEAM.telemetry(2), tel)]

        modem.close()                                          # the modem is unplugged ...
        time.sleep(0.3)
        second = Modem()                                       # ... and comes back elsewhere
        tmp_link = tmp_path / "modem.new"
        os.symlink(second.path, tmp_link)
        os.replace(tmp_link, device)
        got.clear()
        sent = deliver(second, 100, "device back")
        assert got == sent
        assert bridge.p.poll() is None                         # never restarted

        assert bridge.stop(signal.SIGINT) == 0
    counters = json.loads(bridge.out.read_text().strip().splitlines()[-1])
    assert counters["opens"] >= 2 and counters["disconnects"] >= 1
    assert counters["frames_tx"] >= 300 and counters["telemetry_published"] == 1
    assert counters["framing_errors"] + sum(counters["rx_rejected"].values()) >= 1
    assert counters["callback_errors"] == 0
    second.close()


# --- router --------------------------------------------------------------------------------------

def accepts(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.mark.slow
def test_router_process_routes_between_clients_and_stays_on_loopback(procs):
    port = free_port()
    router = procs(["router", "--duration", "60",
                    "--set", f'bus.listen=["{endpoint(port)}"]'], "router")
    wait_for(lambda: accepts(port), 20, "the router to listen", every_s=0.05)
    # clients never connect to each other: everything goes through the router
    cfg = BusConfig(mode="client", listen=(), connect=(endpoint(port),))
    with Bus(cfg) as a, Bus(cfg) as b:
        inbox = b.queue("t/router/*")
        got: list = []

        def arrived() -> bool:
            a.put("t/router/x", b"hello")
            got.extend(inbox.drain())
            return bool(got)

        wait_for(arrived, 20, "a sample through the router", every_s=0.1)
        assert got[0] == ("t/router/x", b"hello")
        tcp, udp = process_sockets(router.p.pid)
    assert tcp and all(addr.split(":")[0] in ("0100007F", "00000000000000000000000001000000")
                       for addr in tcp), tcp
    assert udp == []                                           # no scouting sockets
    assert router.stop(signal.SIGINT) == 0
    assert "stopped (SIGINT)" in router.output()


# --- benchmark ------------------------------------------------------------------------------------

@pytest.mark.slow
def test_bench_radio_prints_one_json_object():
    r = run_cli(["bench", "radio", "--json", "--quick"], base_env())
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)                       # the whole stdout is one object
    assert {c["case"] for c in report["latency"]} == {"11x100", "22x1000"}
    for case in report["latency"]:
        for path in ("raw", "radio"):
            assert 0 < case[path]["p50_us"] <= case[path]["p99_us"] <= case[path]["max_us"]
        assert case["radio"]["delivered"] > 0 and case["radio"]["bad_packets"] == 0
    small = report["latency"][0]
    assert small["radio"]["commands"] == small["radio"]["delivered"] >= 11 * 40   # 0.5 s, 100 Hz
    assert report["goals"]["zero_loss_11x100"] is True
    assert report["codec"]["decode_us"] > 0
