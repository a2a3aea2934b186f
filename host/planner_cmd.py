"""``smallsize planner``: the planner as its own process.

It joins the bus like every part process (``core.bus.part_config``: the match host or router at
``core.bus.HOST_ENDPOINT`` unless the config names endpoints) and ticks ``PlannerNode`` at
``planner.tick_hz`` on this machine's monotonic clock for ``team.robot_ids`` until SIGINT,
SIGTERM or ``--duration``. On a clean stop every robot it commanded gets a zero command, so it
brakes now rather than when the radio's command timeout notices. The bus is closed however the
process ends (a failure in set-up or in the loop exits at once).
"""

from __future__ import annotations

import argparse


def run_planner(args: argparse.Namespace) -> int:
    from core.bus import Bus, part_config
    from core.clock import MonotonicClock
    from core.geometry import field
    from core.msgs import RobotCommand
    from host.config import load_stack
    from host.process import StopFlag, bus_line, say, stack_keys
    from host.runtime import run_paced
    from planner.node import PlannerNode

    cfg = load_stack(args.config, args.overrides)
    field_keys, team_keys = stack_keys(cfg)
    geometry = field(cfg.field.division)
    robots = cfg.robot_configs()
    clock = MonotonicClock()
    with StopFlag(args.duration) as stop, Bus(part_config(cfg.bus), identity="planner") as bus:
        node = PlannerNode(bus, cfg.planner, robots, cfg.team.color, geometry, field_keys,
                           team_keys)
        say("planner", f"team {cfg.team.color} robots {node.ids}, {cfg.planner.tick_hz:g} Hz, "
                       f"division {geometry.division}; bus {bus_line(bus.config)}")
        stats = run_paced(node.tick, node.period_ns, clock, stop)
        commanded = sorted(node.goals)
        now = clock.now_ns()
        for rid in commanded:
            bus.publish(team_keys.command(rid), RobotCommand(
                t_ns=now, robot_id=rid, vx_mps=0.0, vy_mps=0.0, omega_radps=0.0))
    say("planner", f"stopped ({stop.signal_name or 'duration'}): {stats.ticks} ticks, "
                   f"{stats.skipped} late ticks skipped; zero commands to robots {commanded}")
    return 0


def add_parser(sub: argparse._SubParsersAction, common) -> None:
    p = sub.add_parser("planner", help="the planner as its own process: world, goals and "
                                       "referee in, robot commands out")
    common(p)
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="stop after this long (default: run until Ctrl-C or SIGTERM)")
    p.set_defaults(func=run_planner)
