"""Wiring of a game on the embedded simulator: the sim, the internal referee and one complete stack
per playing team (tracker, play, planner, radio, each team on its own keys), in lock-step.

Order of one step: sim (1 ms) → referee (at the sim's truth rate) → [vision, in frames mode: one
detector for both teams, as on a real field] → for each team: tracker (each
step) → play and planner (``planner.tick_hz``) → radio (``radio.rate_hz``); ``Bus.settle`` after
each, so every stage sees exactly what the one before published. A team without a stack stands
still (its robots get no packets; their firmware watchdogs keep them braked).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field

import msgspec

from control.config import RobotConfig
from core.bus import Bus
from core.clock import NS_PER_S, SimClock
from core.geometry import FieldGeometry
from core.geometry import field as division_field
from core.keys import FieldKeys, TeamKeys
from core.msgs import BallState, Team
from host.config import StackConfig
from host.runtime import Lockstep, Task
from host.stack import Spawn, after_packets, frames_vision, period_ns, team_stages
from planner.node import PlannerNode
from planner.play_node import PlayNode
from planner.roles import kickoff_positions
from radio.node import RadioNode, load_key
from sim.node import SimNode
from sim.realism import RealismConfig, load_preset
from sim.referee import GameReferee
from sim.referee_node import RefereeNode
from sim.world import SimWorld
from vision.node import TrackerNode, VisionNode

TEAMS: tuple[Team, Team] = ("blue", "yellow")
GAME_SETTLE_S = 30.0


def other(team: Team) -> Team:
    return "yellow" if team == "blue" else "blue"


def team_config(cfg: StackConfig, team: Team) -> StackConfig:
    """``cfg`` as team ``team``'s stack sees it: its colour, and its own key prefix (the
    configured one for our team, the default ``smallsize/{team}`` for the other)."""
    if team == cfg.team.color:
        return cfg
    return msgspec.structs.replace(cfg, team=msgspec.structs.replace(cfg.team, color=team,
                                                                     prefix=""))


@dataclass
class TeamStack:
    """One team's stages on the bus."""

    team: Team
    keys: TeamKeys
    tracker: TrackerNode
    play: PlayNode
    planner: PlannerNode
    radio: RadioNode


@dataclass
class Match:
    """Everything of an embedded game; ``loop`` drives it."""

    cfg: StackConfig
    bus: Bus
    clock: SimClock
    world: SimWorld
    sim: SimNode
    referee: RefereeNode | None
    teams: dict[Team, TeamStack]
    loop: Lockstep
    field_keys: FieldKeys
    geometry: FieldGeometry
    spawns: list[Spawn] = field(default_factory=list)
    vision: VisionNode | None = None


def kickoff_spawns(geometry: FieldGeometry, team: Team, ids: Sequence[int], own_side: int,
                   radius_m: float) -> list[Spawn]:
    """Team ``team``'s robots in their kick-off formation (the first id in goal)."""
    poses = kickoff_positions(geometry, own_side, len(ids), radius_m)
    return [(team, rid, x, y, th) for rid, (x, y, th) in zip(ids, poses, strict=True)]


def game_spawns(cfg: StackConfig, geometry: FieldGeometry, ids: Sequence[int]) -> list[Spawn]:
    """Both teams' robots ``ids`` in their kick-off formations, on the sides ``[game]`` gives."""
    blue_side = 1 if cfg.game.blue_on_positive_half else -1
    return (kickoff_spawns(geometry, "blue", ids, blue_side, cfg.robot.radius_m)
            + kickoff_spawns(geometry, "yellow", ids, -blue_side, cfg.robot.radius_m))


def team_stack(bus: Bus, cfg: StackConfig, geometry: FieldGeometry, field_keys: FieldKeys,
               robot_ids: Sequence[int], realism: RealismConfig) -> TeamStack:
    """``cfg.team.color``'s tracker, play layer, planner and radio for ``robot_ids``."""
    team = cfg.team.color
    keys = TeamKeys(team, cfg.team.prefix)
    robots: dict[int, RobotConfig] = cfg.robot_configs(robot_ids)
    tracker, planner, radio = team_stages(bus, cfg, robots, realism, field_keys)
    play = PlayNode(bus, cfg.play, team, robots, geometry, field_keys, keys,
                    ball_radius_m=cfg.sim.ball.radius_m)
    return TeamStack(team, keys, tracker, play, planner, radio)


def build_match(cfg: StackConfig, spawns: Sequence[Spawn], bus: Bus, playing: Sequence[Team],
                ball: BallState | None = None, realism: RealismConfig | None = None,
                seed: int = 0, referee: GameReferee | None = None,
                extra_tasks: Sequence[Task] = ()) -> Match:
    """The simulator, ``referee`` (None: no internal referee) and a stack for each team in
    ``playing`` (their robots are the ``spawns`` of that colour) on one lock-step loop."""
    geometry = division_field(cfg.field.division)
    field_keys = FieldKeys(cfg.field.prefix)
    configs = {t: team_config(cfg, t) for t in TEAMS}
    all_keys = {t: TeamKeys(t, configs[t].team.prefix) for t in TEAMS}
    realism = realism or load_preset(cfg.realism)
    keys = {t: k for t in TEAMS if (k := load_key(configs[t].radio, t)) is not None}
    robots = {(t, rid): configs[t].robot_configs([rid])[rid] for t, rid, *_ in spawns}
    world = SimWorld(cfg.sim, geometry, robots, spawns, ball=ball, seed=seed,
                     team_keys=keys or None)
    sim = SimNode(bus, world, realism, cfg.sim_io, field_keys, all_keys, seed=seed,
                  cameras=cfg.sim_camera)
    step_ns = world.dt_ns
    clock = SimClock(world.t_ns)
    tasks = [Task("sim", step_ns, sim.tick), *extra_tasks]
    ref_node = None
    if referee is not None:
        ref_node = RefereeNode(bus, referee, field_keys, world.teleport_ball)
        tasks.append(Task("referee", period_ns(cfg.sim_io.truth_rate_hz, step_ns,
                                               "sim_io.truth_rate_hz"), ref_node.tick))
    vision = frames_vision(bus, cfg, sim, world, field_keys)
    if vision is not None:
        tasks.append(Task("vision", step_ns, vision.tick))
    teams: dict[Team, TeamStack] = {}
    planner_ns = period_ns(cfg.planner.tick_hz, step_ns, "planner.tick_hz")
    radio_ns = period_ns(cfg.radio.rate_hz, step_ns, "radio.rate_hz")
    for team in playing:
        ids = sorted(rid for t, rid, *_ in spawns if t == team)
        stack = teams[team] = team_stack(bus, configs[team], geometry, field_keys, ids,
                                          realism)
        tasks.append(Task(f"{team}.tracker", planner_ns,
                          functools.partial(stack.tracker.tick, commands=False)))
        tasks += [Task(f"{team}.play", planner_ns, stack.play.tick),
                  Task(f"{team}.planner", planner_ns,
                       functools.partial(stack.planner.tick, plans=False)),
                  Task(f"{team}.radio", radio_ns,
                       functools.partial(stack.radio.tick, telemetry=False)),
                  *after_packets(stack.tracker, stack.planner, stack.radio, planner_ns,
                                 planner_ns, radio_ns, team)]
    # a game runs for minutes as fast as it can: on a loaded machine Zenoh's delivery threads
    # may wait seconds for a core (a 2 s settle failed a self-play game under load 13)
    loop = Lockstep(bus, clock, step_ns, tasks, settle_timeout_s=GAME_SETTLE_S)
    return Match(cfg, bus, clock, world, sim, ref_node, teams, loop, field_keys, geometry,
                 list(spawns), vision)


def seconds(ns: int) -> float:
    return ns / NS_PER_S
