"""``smallsize sim serve``: the simulator as its own process on the bus, paced to the wall clock.

The team's robots (``team.robot_ids``) start in a formation on their own half; their firmware
takes wheel packets from ``{team}/radio/wheels/*`` (with the team key, if one is configured, the
same way ``smallsize radio`` loads it), and the node publishes detections, truth and telemetry.
Sim time runs at ``--speed`` × wall time (0: as fast as the CPU allows) and can be paused,
stepped, sped up and teleported through ``{field}/sim/control``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from contextlib import ExitStack

from core.bus import Bus, part_config
from core.clock import Clock, MonotonicClock
from core.config import ConfigError
from core.geometry import FieldGeometry, field
from core.keys import TeamKeys
from host.config import load_stack
from host.process import StopFlag, say, stack_keys
from host.record_cmd import recording
from host.runtime import run_paced
from host.ui_cmd import UiProcess, with_fixed_listen
from host.wall_clock import WallStampedBus
from radio.node import load_key
from sim.node import SimNode
from sim.realism import load_preset
from sim.sim_protocol import SimProtocolServer
from sim.world import SimWorld

PACE_NS = 1_000_000          # the serving loop's wall period: control queries answered this often
MAX_CATCH_UP_STEPS = 50      # behind by more physics steps than this: drop the lag (re-anchor)
STEP_SLICE = 200             # requested single steps run per wall period at most, so a large
                             # request never keeps the loop from seeing SIGTERM
ROW_SIZE = 6
FIRST_ROW_M = 1.0            # distance of the first row from the half-way line
ROW_SPACING_M = 0.6
COLUMN_SPACING_M = 0.5


def formation(team: str, robot_ids: tuple[int, ...] | list[int],
              geometry: FieldGeometry) -> list[tuple[str, int, float, float, float]]:
    """Spawns (team, id, x, y, θ): rows of up to six robots across the team's own half (blue on
    −x, as with the referee's default ``blue_on_positive_half`` False), facing the other goal."""
    side = -1.0 if team == "blue" else 1.0
    ids = list(robot_ids)
    spawns = []
    for n, robot_id in enumerate(ids):
        row, col = divmod(n, ROW_SIZE)
        in_row = min(ROW_SIZE, len(ids) - row * ROW_SIZE)
        x = side * (FIRST_ROW_M + row * ROW_SPACING_M)
        y = (col - (in_row - 1) / 2) * COLUMN_SPACING_M
        if abs(x) > geometry.half_length_m:
            raise ConfigError(f"team.robot_ids: {len(ids)} robots do not fit the formation")
        spawns.append((team, robot_id, x, y, 0.0 if team == "blue" else math.pi))
    return spawns


class SimPacer:
    """Keeps sim time at ``node.speed`` × wall time, one call per wall period.

    Each call answers the pending ``sim/control`` queries, runs requested single steps (at most
    ``STEP_SLICE`` and ``budget_ns`` of wall time per call; the rest in the next calls, so the
    process can stop in between), and then (unless paused and once no requested step is left)
    steps the world until sim time has caught up with the wall clock. Sim time that
    falls more than ``MAX_CATCH_UP_STEPS`` behind is given up (``lag_resets``) rather than run in
    a burst. Speed 0 steps for ``budget_ns`` of wall time per call. ``step`` is one physics step
    of whatever the sim drives (default: the node alone; ``smallsize match``: its whole lock-step
    loop, so pausing the sim pauses every stage with it).
    """

    def __init__(self, node: SimNode, clock: Clock, budget_ns: int,
                 step: Callable[[], object] | None = None) -> None:
        self.node = node
        self.clock = clock
        self.budget_ns = budget_ns
        self.steps = 0
        self.lag_resets = 0
        self._anchor: tuple[int, int, float] | None = None   # (wall ns, sim ns, speed)
        self._step_once = step or (lambda: node.tick(node.t_ns + node.world.dt_ns))

    def _step(self) -> None:
        self._step_once()
        self.steps += 1

    def tick(self, wall_ns: int) -> None:
        node = self.node
        node.serve_control()
        if node.pending_steps:
            self._anchor = None
            deadline = self.clock.now_ns() + self.budget_ns
            for _ in range(min(node.pending_steps, STEP_SLICE)):
                self._step()
                node.pending_steps -= 1
                if self.clock.now_ns() >= deadline:
                    break
            if node.pending_steps:
                return
        if node.paused:
            self._anchor = None
            return
        if node.speed == 0:
            deadline = wall_ns + self.budget_ns
            while self.clock.now_ns() < deadline:
                self._step()
            self._anchor = None
            return
        if self._anchor is None or self._anchor[2] != node.speed:
            self._anchor = (wall_ns, node.t_ns, node.speed)
        wall0, sim0, speed = self._anchor
        target = sim0 + (wall_ns - wall0) * speed
        for _ in range(MAX_CATCH_UP_STEPS):
            if node.t_ns >= target:
                return
            self._step()
        if node.t_ns < target:
            self.lag_resets += 1
            self._anchor = None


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
    if not args.speed >= 0:
        raise ConfigError(f"--speed: must be >= 0, got {args.speed}")
    if args.wall_clock and args.speed == 0:
        raise ConfigError("--wall-clock: needs a --speed > 0 (sim time as fast as possible "
                          "maps onto no wall clock)")
    field_keys, team_keys = stack_keys(cfg)
    color = cfg.team.color
    try:
        geometry = field(cfg.field.division)
    except ValueError as exc:
        raise ConfigError(f"field.division: {exc}") from None
    realism = load_preset(cfg.realism)
    key = load_key(cfg.radio, color)
    protocol = cfg.sim_protocol.enabled
    teams = ("blue", "yellow") if protocol else (color,)
    spawns = [s for team in teams for s in formation(team, cfg.team.robot_ids, geometry)]
    try:
        world = SimWorld(cfg.sim, geometry, cfg.robot, spawns,
                         team_keys={color: key} if key is not None else None)
    except ValueError as exc:
        raise ConfigError(f"sim: {exc}") from None
    bus_cfg = part_config(cfg.bus) if args.headless else with_fixed_listen(part_config(cfg.bus))
    clock = MonotonicClock()
    with StopFlag(args.duration) as stop, Bus(bus_cfg, identity="sim") as bus, ExitStack() as stack:
        keys = {t: team_keys if t == color else TeamKeys(t) for t in teams}
        node_bus = (WallStampedBus(bus, clock, lambda: world.t_ns, lambda: node.speed)
                    if args.wall_clock else bus)
        node = SimNode(node_bus, world, realism, cfg.sim_io, field_keys, keys, seed=world.seed,
                       cameras=cfg.sim_camera)
        node.speed = args.speed
        stack.enter_context(recording(args.record, bus, cfg, clock if args.wall_clock else
                                      _SimTime(world), "monotonic" if args.wall_clock else "sim",
                                      "sim serve"))
        pacer = SimPacer(node, clock, budget_ns=PACE_NS * 8 // 10)
        tick = pacer.tick
        if protocol:
            server = stack.enter_context(SimProtocolServer(
                node, bus, cfg.sim_protocol, cfg.robot, {color: key}, field_keys))

            def tick(wall_ns: int) -> None:
                pacer.tick(wall_ns)
                server.poll(node.t_ns)

            say("sim serve", f"ssl-simulation-protocol on {cfg.sim_protocol.host} (control "
                             f"{cfg.sim_protocol.control_port}, blue {cfg.sim_protocol.blue_port}, "
                             f"yellow {cfg.sim_protocol.yellow_port}), vision to "
                             f"{cfg.sim_protocol.vision_address}")
        say("sim serve", f"{len(spawns)} robots ({', '.join(teams)}), division "
                         f"{cfg.field.division}, speed {args.speed:g}, realism {cfg.realism}, "
                         f"robots {'require' if key is not None else 'take packets without'} the "
                         f"auth tag; bus {bus_cfg.mode}, listen {', '.join(bus_cfg.listen)}, "
                         f"connect {', '.join(bus_cfg.connect) or '-'}")
        if not args.headless:
            stack.enter_context(UiProcess(args, bus_cfg, "sim serve"))
        run_paced(tick, PACE_NS, clock, stop)
        fw = {k: v for k, v in world.firmware().counts().items() if v} if world.n_robots else {}
    say("sim serve", f"stopped ({stop.signal_name or 'duration'}) at sim time "
                     f"{world.t_ns / 1e9:.3f} s after {pacer.steps} steps, {pacer.lag_resets} lag "
                     f"resets; packets {fw}")
    return 0
