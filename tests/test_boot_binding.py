"""Boot binding in the closed loop (DESIGN.md "Boot binding"): a keyed robot refuses a recording of
earlier traffic once it has rebooted, and the sim's keyed robots are still driven normally."""

from __future__ import annotations

import pytest

from control.firmware import Firmware
from core.bus import Bus
from core.msgs import RobotCommand
from host.config import load_stack
from host.runtime import Task
from host.scenario_cmd import run_scenario
from host.stack import build_embedded
from sim import scenario as sc
from sim.realism import load_preset

KEY_HEX = "5ca1ab1e" * 8
KEY = bytes.fromhex(KEY_HEX)
MS = 1_000_000
OMEGA_RADPS = 4.0


def keyed_config():
    return load_stack((), [f'radio.key_hex="{KEY_HEX}"'])


def spinning(emb) -> bool:
    """Robot blue 0 turns at the commanded rate (it obeys good packets)."""
    robot = next(r for r in emb.world.truth().robots if (r.team, r.robot_id) == ("blue", 0))
    return abs(robot.omega_radps - OMEGA_RADPS) < 0.2 * OMEGA_RADPS


def test_a_recording_replayed_across_a_reboot_is_never_accepted():
    cfg = keyed_config()
    holder = []

    def planner(t_ns: int) -> None:          # a spin command every radio period
        holder[0].bus.publish(holder[0].team_keys.command(0), RobotCommand(
            t_ns=t_ns, robot_id=0, vx_mps=0.0, vy_mps=0.0, omega_radps=OMEGA_RADPS))

    with Bus(cfg.bus) as bus:
        emb = build_embedded(cfg, [("blue", 0, -1.0, 0.0, 0.0)], bus, realism=load_preset("none"),
                             extra_tasks=[Task("planner", 10 * MS, planner)])
        holder.append(emb)
        wheels = emb.bus.queue(emb.team_keys.wheels("*"), maxlen=100_000)
        fw = emb.world.firmware()
        emb.loop.run(600 * MS)
        assert spinning(emb) and emb.radio.rebinds == 1
        recording = [data for _, data in wheels.drain()]
        before = fw.counts(0)
        assert before["accepted"] >= 50 and before["tag"] == 0
        old_nonce = fw.boot_nonce[0]

        fw.reboot(0)                                       # power-cycle: a new boot nonce
        assert fw.boot_nonce[0] != old_nonce
        radio_task = next(t for t in emb.loop.tasks if t.name == "radio")
        emb.loop.tasks.remove(radio_task)                  # the real radio is silent ...
        for data in recording:                             # ... and an attacker replays
            emb.bus.put(emb.team_keys.wheels(0), data)
        emb.loop.run(200 * MS)
        after = fw.counts(0)
        assert after["accepted"] - before["accepted"] == 0      # not one of them
        assert after["tag"] - before["tag"] == len(recording)
        assert fw.watchdog_tripped[0] and not spinning(emb)

        # the same recording would have driven the robot had it kept its old nonce
        same_boot = Firmware(1, "blue", [0], key=KEY, nonce_source=lambda: old_nonce)
        assert sum(same_boot.receive(0, d, (k + 1) * MS)[0]
                   for k, d in enumerate(recording)) >= 50

        emb.loop.tasks.append(radio_task)                  # the radio is back: it learns the
        emb.loop.run(600 * MS)                             # new nonce from the telemetry
        assert emb.radio.rebinds == 2 and spinning(emb)
        assert fw.counts(0)["accepted"] > after["accepted"]
        assert emb.radio.telemetry_errors == 0
        print(f"\nreplayed across a reboot: {len(recording)} packets, 0 accepted")


@pytest.mark.slow
def test_keyed_goto_pose_still_passes():
    result = run_scenario(sc.load_scenario("goto_pose"), keyed_config())
    assert result.passed, [c.line() for c in result.checks if not c.passed]
    counts = result.embedded.world.firmware().counts()
    assert counts["tag"] == 0 and counts["accepted"] > 100
    assert counts["unbound"] <= 2                   # polls before the first telemetry came back
    assert result.embedded.radio.writer.authenticated


def test_keyed_and_unkeyed_sims_report_their_telemetry_version():
    """The sim's robots speak v2 exactly when keyed; the radio of either set-up reads it."""
    for overrides, size, binds in (([f'radio.key_hex="{KEY_HEX}"'], 34, 1), ([], 22, 0)):
        cfg = load_stack((), overrides)
        with Bus(cfg.bus) as bus:
            emb = build_embedded(cfg, [("blue", 0, 0.0, 0.0, 0.0)], bus,
                                 realism=load_preset("none"))
            telemetry = emb.bus.queue(emb.team_keys.telemetry("*"))
            emb.loop.run(50 * MS)
            sizes = {len(d) for _, d in telemetry.drain()}
            assert sizes == {size}
            assert emb.radio.telemetry_errors == 0 and emb.radio.rebinds == binds
            assert not emb.world.firmware().watchdog_tripped[0]      # driven (zero command)
