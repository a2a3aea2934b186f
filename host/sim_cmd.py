"""``smallsize sim serve``: the simulator as its own process on the bus, paced to the wall clock.

The team's robots (``team.robot_ids``, each with its robot config) start in rows on their own half
(``sim.formation.rows``); with ``--game`` both teams' robots (``team.robot_ids`` each) stand in
their kick-off formations on the sides ``[game]`` gives, as a refereed game starts (its referee
is ``smallsize referee internal``, a process of its own). Their firmware takes wheel packets from
``{team}/radio/wheels/*`` (with each team's key, if one is configured, the same way ``smallsize
radio`` loads it), and the node
publishes detections, truth and telemetry. Sim time runs at ``--speed`` × wall time (0: as fast as
the CPU allows) and can be paused, stepped, sped up and teleported through ``{field}/sim/control``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from contextlib import ExitStack

from core.bus import Bus, part_config
from core.clock import NS_PER_S, MonotonicClock
from core.config import ConfigError
from core.geometry import field
from core.keys import TeamKeys
from host.config import load_stack
from host.process import StopFlag, bus_line, check_duration, say, stack_keys
from host.record_cmd import recording
from host.runtime import freeze_heap, run_paced
from host.ui_cmd import UiProcess, with_fixed_listen
from host.wall_clock import WallStampedBus
from radio.node import load_key
from sim.formation import rows
from sim.node import SimNode
from sim.pacer import SimPacer
from sim.realism import load_preset
from sim.sim_protocol import SimProtocolServer
from sim.world import SimWorld

PACE_NS = 1_000_000          # the serving loop's wall period: control queries answered this often


class _SimTime:
    """The served world's clock, for a recording stamped in sim time."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world

    def now_ns(self) -> int:
        return self.world.t_ns


def run_controlled(node: SimNode, speed: float, should_stop: Callable[[], bool],
                   step: Callable[[], object] | None = None, pace_ns: int = PACE_NS) -> SimPacer:
    """Run the sim at ``speed`` × wall time under its control queryable until ``should_stop``,
    one ``SimPacer`` call per ``pace_ns`` of wall time."""
    clock = MonotonicClock()
    node.speed = speed
    pacer = SimPacer(node, clock, budget_ns=pace_ns * 8 // 10, step=step)
    run_paced(pacer.tick, pace_ns, clock, should_stop)
    return pacer


def serve_sim(args: argparse.Namespace) -> int:
    cfg = load_stack(args.config, args.overrides)
    check_duration(args.duration)
    if not (math.isfinite(args.speed) and args.speed >= 0):
        raise ConfigError(f"--speed: must be a number >= 0, got {args.speed}")
    if args.wall_clock and args.speed == 0:
        raise ConfigError("--wall-clock: needs a --speed > 0 (sim time as fast as possible "
                          "maps onto no wall clock)")
    field_keys, team_keys = stack_keys(cfg)
    color = cfg.team.color
    geometry = field(cfg.field.division)
    realism = load_preset(cfg.realism)
    protocol = cfg.sim_protocol.enabled
    teams = ("blue", "yellow") if protocol or args.game else (color,)
    if args.game:       # as a refereed game starts: each team in its kick-off formation
        from host.match_stack import game_spawns
        spawns = game_spawns(cfg, geometry, cfg.team.robot_ids)
        ours = cfg.robot_configs()
        robots = {(t, i): ours[i] for t, i, *_ in spawns}
        auth = {t: k for t in teams if (k := load_key(cfg.radio, t)) is not None}
    else:
        spawns = [s for team in teams for s in rows(team, cfg.team.robot_ids, geometry)]
        ours = cfg.robot_configs()
        robots = {(t, i): ours[i] if t == color else cfg.robot for t, i, *_ in spawns}
        auth = {color: k} if (k := load_key(cfg.radio, color)) is not None else {}
    key = auth.get(color)
    try:
        world = SimWorld(cfg.sim, geometry, robots, spawns, team_keys=auth or None)
    except ValueError as exc:
        raise ConfigError(f"sim: {exc}") from None
    bus_cfg = part_config(cfg.bus) if args.headless else with_fixed_listen(part_config(cfg.bus))
    clock = MonotonicClock()
    with StopFlag(args.duration) as stop, Bus(bus_cfg, identity="sim") as bus, ExitStack() as owned:
        keys = {t: team_keys if t == color else TeamKeys(t) for t in teams}
        node_bus = (WallStampedBus(bus, clock, lambda: world.t_ns, lambda: node.speed)
                    if args.wall_clock else bus)
        node = SimNode(node_bus, world, realism, cfg.sim_io, field_keys, keys, seed=world.seed,
                       cameras=cfg.sim_camera)
        node.speed = args.speed
        owned.enter_context(recording(args.record, bus, cfg, clock if args.wall_clock else
                                      _SimTime(world), "monotonic" if args.wall_clock else "sim",
                                      "sim serve"))
        pacer = SimPacer(node, clock, budget_ns=PACE_NS * 8 // 10)
        tick = pacer.tick
        if protocol:
            server = owned.enter_context(SimProtocolServer(
                node, bus, cfg.sim_protocol, cfg.robot, {color: key}, field_keys))

            def tick(wall_ns: int) -> None:
                pacer.tick(wall_ns)
                server.poll(node.t_ns)

            say("sim serve", f"ssl-simulation-protocol on {cfg.sim_protocol.host} (control "
                             f"{cfg.sim_protocol.control_port}, blue {cfg.sim_protocol.blue_port}, "
                             f"yellow {cfg.sim_protocol.yellow_port}), vision to "
                             f"{cfg.sim_protocol.vision_address}")
        formation = "kick-off formations" if args.game else "rows"
        signed = ", ".join(auth) or "no team"
        say("sim serve", f"{len(spawns)} robots ({', '.join(teams)}) in {formation}, division "
                         f"{cfg.field.division}, speed {args.speed:g}, realism {cfg.realism}, "
                         f"auth tag required by {signed}; bus {bus_line(bus_cfg)}")
        if not args.headless:
            owned.enter_context(UiProcess(args, bus_cfg, "sim serve"))
        freeze_heap()   # numba's objects (the sim's compiled kernels) out of the loop's GC scans
        run_paced(tick, PACE_NS, clock, stop)
        fw = {k: v for k, v in world.packet_counts().items() if v}
    say("sim serve", f"stopped ({stop.signal_name or 'duration'}) at sim time "
                     f"{world.t_ns / NS_PER_S:.3f} s after {pacer.steps} steps, {pacer.lag_resets} "
                     f"lag resets; packets {fw}")
    return 0
