"""``smallsize referee listen`` (game controller → bus), ``smallsize referee send`` (a small
game controller for tests and for driving our own sim games) and ``smallsize referee internal``
(the internal referee of a simulated game as its own process, where a real field's game
controller runs: beside ``sim serve --game``, ruling on its truth)."""

from __future__ import annotations

import argparse
import json
import select
import time

from core.config import ConfigError
from core.msgs import RefCommand, RefStage
from core.udp import REFEREE_ADDRESS

SEND_DEFAULT = "127.0.0.1:10003"      # loopback: a real field's game controller owns the group
STAGE_NAMES = {s.name.lower().replace("_", "-"): s for s in RefStage}
#: Command names as a user types them (``force-start``) → command.
COMMAND_NAMES = {c.name.lower().replace("_", "-"): c for c in RefCommand}


def run_listen(args: argparse.Namespace) -> int:
    from core.bus import Bus, part_config
    from core.udp import open_receiver, parse_address
    from host.config import load_stack
    from host.process import StopFlag, say, stack_keys
    from planner.referee import RefereeReceiver

    cfg = load_stack(args.config, args.overrides)
    field_keys, _ = stack_keys(cfg)
    addr = parse_address(args.address, "referee listen ADDR", default_port=10003)
    bus_cfg = part_config(cfg.bus)
    sock = open_receiver(addr, "referee listen")
    with sock, StopFlag(args.duration) as stop, Bus(bus_cfg, identity="referee") as bus:
        receiver = RefereeReceiver(bus, sock, field_keys)
        say("referee", f"listening on {addr}, publishing GameState on {field_keys.referee}")
        while not stop():
            select.select([sock], [], [], 0.1)
            receiver.poll()
    say("referee", f"stopped ({stop.signal_name or 'duration'}) after {receiver.packets} packets, "
                   f"{receiver.tracker.commands} commands; rejected {receiver.rejects.counts or 0}")
    return 0


def run_internal(args: argparse.Namespace) -> int:
    """``sim.referee_node.RefereeNode`` on the served simulator's truth, ticked at
    ``sim_io.truth_rate_hz`` on the monotonic clock (the ``sim serve --wall-clock`` stamps); the
    ball goes down by hand through the simulator's control queryable. On exit the scoreboard,
    then the game's one-line JSON summary (score, the referee's non-zero counts) on stdout."""
    from core.bus import Bus, part_config
    from core.clock import NS_PER_S, MonotonicClock
    from host.config import load_stack
    from host.match_game import internal_referee
    from host.process import StopFlag, bus_line, check_duration, say, stack_keys
    from host.runtime import run_paced
    from sim.referee_node import RefereeNode, sim_control_placer

    cfg = load_stack(args.config, args.overrides)
    duration = check_duration(args.duration)
    half_s = check_duration(args.half, "--half") if args.half is not None else duration
    field_keys, _ = stack_keys(cfg)
    ids = list(cfg.team.robot_ids)
    referee = internal_referee(cfg, {"blue": ids, "yellow": ids}, half_s)
    clock = MonotonicClock()
    with StopFlag(duration) as stop, Bus(part_config(cfg.bus), identity="referee") as bus:
        node = RefereeNode(bus, referee, field_keys, sim_control_placer(bus, field_keys))
        say("referee internal", f"{len(ids)} blue vs {len(ids)} yellow, half "
                                f"{referee.cfg.half_s:g} s, truth {field_keys.sim_truth} → "
                                f"GameState {field_keys.referee}; bus {bus_line(bus.config)}")
        t0 = clock.now_ns()
        stats = run_paced(node.tick, round(NS_PER_S / cfg.sim_io.truth_rate_hz), clock, stop)
        t_s = (clock.now_ns() - t0) / NS_PER_S
    report = referee.report()
    summary = {"t_s": round(t_s, 3), "score": report["score"],
               "command": referee.command_value.name,
               "counts": {k: v for k, v in report["counts"].items() if v}}
    print(f"score: blue {summary['score']['blue']} : {summary['score']['yellow']} yellow")
    print(json.dumps(summary, sort_keys=True), flush=True)
    say("referee internal", f"stopped ({stop.signal_name or 'duration'}) after {t_s:.1f} s: "
                            f"{stats.ticks} ticks, {stats.skipped} late ticks skipped, "
                            f"{node.rejected} operator requests refused")
    return 0


def _choice(text: str, names: dict, what: str):
    key = text.strip().lower().replace("_", "-")
    if key not in names:
        raise ConfigError(f"{what}: {text!r} is not one of {', '.join(names)}")
    return names[key]


def _point(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"--designated: expected X,Y in metres, got {text!r}") from None
    return x, y


def run_send(args: argparse.Namespace) -> int:
    from core.clocksync import EpochMap
    from core.msgs import GameState
    from core.referee import referee_proto
    from core.udp import open_sender, parse_address, send
    from host.process import say

    command = _choice(args.command, COMMAND_NAMES, "referee send COMMAND")
    stage = _choice(args.stage, STAGE_NAMES, "--stage")
    next_command = _choice(args.next, COMMAND_NAMES, "--next") if args.next else None
    target = parse_address(args.to, "--to", default_port=10003)
    if not args.repeat >= 1 or not args.interval >= 0:
        raise ConfigError("--repeat must be >= 1 and --interval >= 0")
    counter = args.counter if args.counter is not None else int(time.time() * 10) % 2**32
    if not 0 <= counter < 2**32:
        raise ConfigError(f"--counter: {counter} is outside 0..2^32-1")
    x, y = _point(args.designated) if args.designated else (None, None)
    state = GameState(t_ns=0, command=command, command_counter=counter, stage=stage,
                      designated_x_m=x, designated_y_m=y,
                      blue_on_positive_half=args.blue_on_positive_half,
                      next_command=next_command, source="smallsize referee send")
    epoch = EpochMap.now()
    issued_us = epoch.epoch_us(time.monotonic_ns())
    sock = open_sender("referee send")
    with sock:
        for k in range(args.repeat):
            packet = referee_proto(state, epoch.epoch_us(time.monotonic_ns()), issued_us)
            if not send(sock, packet.SerializeToString(), target):
                raise ConfigError(f"--to {target}: the network refused the packet")
            if k + 1 < args.repeat:
                time.sleep(args.interval)
    say("referee send", f"{command.name} (counter {counter}) × {args.repeat} to {target}")
    return 0


def add_parsers(sub, common) -> None:
    """The ``referee`` command and its two subcommands (``common`` adds --config / --set)."""
    p = sub.add_parser("referee", help="game controller in (listen) and a small one out (send)")
    ref_sub = p.add_subparsers(dest="referee_command", metavar="REFCOMMAND", required=True)
    q = ref_sub.add_parser("listen", help="receive Referee packets and publish GameState")
    common(q)
    q.add_argument("address", nargs="?", default=REFEREE_ADDRESS, metavar="ADDR",
                   help=f"HOST:PORT to receive (default: the league's {REFEREE_ADDRESS})")
    q.add_argument("--duration", type=float, default=None, metavar="SECONDS")
    q.set_defaults(func=run_listen)
    q = ref_sub.add_parser("internal", help="the internal referee of a simulated game (sim "
                                            "serve --game) as its own process")
    common(q)
    q.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="stop after this long (default: run until Ctrl-C or SIGTERM)")
    q.add_argument("--half", type=float, default=None, metavar="SECONDS",
                   help="length of the half (default: --duration, else game.half_s); HALT at "
                        "its end")
    q.set_defaults(func=run_internal)
    q = ref_sub.add_parser("send", help="send one Referee command (like the game controller)")
    q.add_argument("command", metavar="COMMAND",
                   help=f"one of: {', '.join(COMMAND_NAMES)}")
    q.add_argument("--to", default=SEND_DEFAULT, metavar="ADDR",
                   help=f"HOST:PORT to send to (default {SEND_DEFAULT})")
    q.add_argument("--counter", type=int, default=None,
                   help="command counter (default: from the clock, new on every call); the same "
                        "counter twice is the same command")
    q.add_argument("--stage", default="normal-first-half", help="game stage")
    q.add_argument("--designated", default=None, metavar="X,Y",
                   help="ball placement position in metres")
    q.add_argument("--next", default=None, metavar="COMMAND", help="the next command")
    q.add_argument("--blue-on-positive-half", action="store_true")
    q.add_argument("--repeat", type=int, default=1,
                   help="send the packet this often (the game controller repeats at 10 Hz)")
    q.add_argument("--interval", type=float, default=0.1, metavar="SECONDS")
    q.set_defaults(func=run_send)
