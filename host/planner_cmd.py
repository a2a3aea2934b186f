"""``smallsize planner``: the planner as its own process, with the play layer if asked.

It joins the bus like every part process (``core.bus.part_config``: the match host or router at
``core.bus.HOST_ENDPOINT`` unless the config names endpoints) and ticks ``PlannerNode`` at
``planner.tick_hz`` on this machine's monotonic clock for ``team.robot_ids`` until SIGINT,
SIGTERM or ``--duration``. With ``--play`` the play layer (``PlayNode``) ticks just before it in
the same loop: world, referee and field geometry in, one goal per robot out, which the planner
turns into commands in that same tick (as in the embedded game, ``host.match_stack``); without
it, goals come from elsewhere (the UI, a scenario driver).

On a clean stop every robot it commanded gets a zero command, so it brakes now rather than when
the radio's command timeout notices, and the last line says which referee commands the planner
saw (a game controller in another process reaching this one). The bus is closed however the
process ends (a failure in set-up or in the loop exits at once).
"""

from __future__ import annotations

import argparse

#: How long a tick waits for the play layer's goals to reach the planner's own inbox.
PLAY_SETTLE_S = 0.5


class RefereeSeen:
    """The referee commands a planner acted on, in the order first seen, each with how many
    times it was issued (a new command counter; a repeated packet is not a new command)."""

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}
        self._counter: int | None = None

    def note(self, game) -> None:
        if game is None or game.command_counter == self._counter:
            return
        self._counter = game.command_counter
        name = game.command.name
        self.counts[name] = self.counts.get(name, 0) + 1

    def line(self) -> str:
        return ", ".join(f"{name}×{n}" for name, n in self.counts.items()) or "none"


def run_planner(args: argparse.Namespace) -> int:
    from core.bus import Bus, BusError, part_config
    from core.clock import MonotonicClock
    from core.geometry import field
    from core.msgs import RobotCommand
    from host.config import load_stack
    from host.process import StopFlag, bus_line, say, stack_keys
    from host.runtime import freeze_heap, run_paced
    from planner.jit import kernels
    from planner.node import PlannerNode
    from planner.play_node import PlayNode

    cfg = load_stack(args.config, args.overrides)
    kernels()       # the compiled kernels (~1 s) before the loop: its first plan must not stall
    field_keys, team_keys = stack_keys(cfg)
    geometry = field(cfg.field.division)
    robots = cfg.robot_configs()
    clock = MonotonicClock()
    seen = RefereeSeen()
    late = [0]
    with StopFlag(args.duration) as stop, Bus(part_config(cfg.bus), identity="planner") as bus:
        node = PlannerNode(bus, cfg.planner, robots, cfg.team.color, geometry, field_keys,
                           team_keys)
        play = (PlayNode(bus, cfg.play, cfg.team.color, robots, geometry, field_keys, team_keys,
                         ball_radius_m=cfg.sim.ball.radius_m) if args.play else None)

        def tick(t_ns: int) -> None:
            if play is not None:
                play.tick(t_ns)
                try:                   # its goals reach the planner in this tick
                    bus.settle(PLAY_SETTLE_S)
                except BusError:       # a starved delivery thread: this tick plans the last
                    late[0] += 1
            node.tick(t_ns)
            seen.note(node.game)
        say("planner", f"team {cfg.team.color} robots {node.ids}, {cfg.planner.tick_hz:g} Hz, "
                       f"{'with' if play else 'without'} the play layer, division "
                       f"{geometry.division}; bus {bus_line(bus.config)}")
        freeze_heap()
        stats = run_paced(tick, node.period_ns, clock, stop)
        commanded = sorted(node.goals)
        now = clock.now_ns()
        for rid in commanded:
            bus.publish(team_keys.command(rid), RobotCommand(
                t_ns=now, robot_id=rid, vx_mps=0.0, vy_mps=0.0, omega_radps=0.0))
    play_errors = (f", {play.errors} play errors, {late[0]} ticks planned on late goals"
                   if play is not None else "")
    say("planner", f"stopped ({stop.signal_name or 'duration'}): {stats.ticks} ticks, "
                   f"{stats.skipped} late ticks skipped{play_errors}; zero commands to robots "
                   f"{commanded}; referee commands seen: {seen.line()}")
    return 0


def add_parser(sub: argparse._SubParsersAction, common) -> None:
    p = sub.add_parser("planner", help="the planner as its own process: world, goals and "
                                       "referee in, robot commands out")
    common(p)
    p.add_argument("--play", action="store_true",
                   help="run the play layer in this process too: the team plays the referee's "
                        "game (goals from world and referee, not from the bus)")
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="stop after this long (default: run until Ctrl-C or SIGTERM)")
    p.set_defaults(func=run_planner)
