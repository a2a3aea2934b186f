"""``smallsize radio``, ``smallsize bridge`` and ``smallsize router``: the radio link as processes.

Part processes join the bus of the match host or router (``core.bus.part_config``: by default they
connect to ``core.bus.HOST_ENDPOINT`` and listen on an ephemeral loopback port). Each runs until
SIGINT, SIGTERM or ``--duration`` and then shuts down cleanly. The team key is never printed.
"""

from __future__ import annotations

import argparse
import json
import time

from core.bus import Bus, part_config, router_config
from core.clock import MonotonicClock
from core.config import ConfigError
from host.config import load_stack
from host.process import StopFlag, say, stack_keys
from host.process import bus_line as _endpoints
from host.runtime import freeze_heap, run_paced
from radio.node import RadioNode

#: After the final halt packets, how long the session stays open so they leave the machine.
FLUSH_S = 0.05


def run_radio(args: argparse.Namespace) -> int:
    """RadioNode in real-time mode, keep-alive ticks paced at ``radio.rate_hz`` on the monotonic
    clock; on exit every robot gets a halt packet."""
    cfg = load_stack(args.config, args.overrides)
    field_keys, team_keys = stack_keys(cfg)
    robots = cfg.robot_configs()
    bus_cfg = part_config(cfg.bus)
    clock = MonotonicClock()
    with StopFlag(args.duration) as stop, Bus(bus_cfg, identity="radio") as bus:
        node = RadioNode(bus, cfg.team.color, robots, cfg.radio, field_keys, team_keys,
                         clock=clock)
        auth = "with auth tag" if node.writer.authenticated else "without auth tag"
        say("radio", f"team {cfg.team.color} robots {node.robot_ids}, keep-alive "
                     f"{cfg.radio.rate_hz:g} Hz, packets {auth}; bus {_endpoints(bus_cfg)}")
        try:
            freeze_heap()
            stats = run_paced(node.tick, node.period_ns, clock, stop)
        finally:                 # on an error too: the robots brake now, not at their watchdog
            node.stop_all(clock.now_ns())
            time.sleep(FLUSH_S)
        say("radio", f"stopped ({stop.signal_name or 'duration'}): {node.packets_sent} packets "
                     f"sent, {stats.ticks} ticks, {stats.skipped} late ticks skipped, "
                     f"{node.rejected_commands} commands rejected, {node.telemetry_errors} bad "
                     f"telemetry, {bus.callback_errors} callback errors")
    return 0


def run_bridge(args: argparse.Namespace) -> int:
    """``{team}/radio/wheels/*`` → COBS frames on ``--serial``; telemetry frames →
    ``{team}/radio/telemetry/{id}``. The port may vanish and return; counters go to stdout as one
    JSON object on exit."""
    from radio.bridge import DEFAULT_BAUDRATE, RadioBridge, SerialLink

    cfg = load_stack(args.config, args.overrides)
    _, team_keys = stack_keys(cfg)
    baudrate = DEFAULT_BAUDRATE if args.baudrate is None else args.baudrate
    try:
        link = SerialLink(args.serial, baudrate=baudrate)
    except ValueError as exc:
        raise ConfigError(f"--baudrate: {exc}") from None
    bridge = RadioBridge(link, cfg.team.color)
    bus_cfg = part_config(cfg.bus)
    published = 0
    try:
        with StopFlag(args.duration) as stop, Bus(bus_cfg, identity="bridge") as bus:
            bus.subscribe(team_keys.wheels("*"), lambda key, data: bridge.send_wheels(data, key))
            state = "open" if link.connected else "absent, retrying"
            say("bridge", f"{args.serial} at {baudrate} Bd ({state}), team {cfg.team.color}; "
                          f"bus {_endpoints(bus_cfg)}")
            while not stop():
                for item in bridge.poll():
                    bus.put(team_keys.telemetry(item.telemetry.robot_id), item.data)
                    published += 1
            callback_errors = bus.callback_errors
    finally:
        link.close()
    s = link.stats
    print(json.dumps({
        "frames_tx": s.frames_tx, "frames_rx": s.frames_rx, "framing_errors": s.framing_errors,
        "tx_dropped": s.tx_dropped, "opens": s.opens, "disconnects": s.disconnects,
        "tx_rejected": dict(bridge.tx_rejected), "rx_rejected": dict(bridge.rx_rejected),
        "telemetry_published": published, "callback_errors": callback_errors}), flush=True)
    say("bridge", f"stopped ({stop.signal_name or 'duration'})")
    return 0


def run_router(args: argparse.Namespace) -> int:
    """A Zenoh router (``core.bus.router_config``: loopback ``HOST_ENDPOINT``, no multicast)."""
    cfg = load_stack(args.config, args.overrides)
    bus_cfg = router_config(cfg.bus)
    with StopFlag(args.duration) as stop, Bus(bus_cfg, identity="router") as bus:
        say("router", f"bus {_endpoints(bus_cfg)}")
        while not stop.wait(0.2):
            pass
        peers = len(bus.peers())
    say("router", f"stopped ({stop.signal_name or 'duration'}), {peers} peers at the end")
    return 0
