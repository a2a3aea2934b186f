"""``smallsize referee listen`` (game controller → bus) and ``smallsize referee send`` (a small
game controller for tests and for driving our own sim games)."""

from __future__ import annotations

import argparse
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
