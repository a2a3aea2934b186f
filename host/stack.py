"""Wiring of one team stack and the embedded simulator on one bus, in lock-step.

sim (1 ms) → [vision] → tracker (each step; publishes when frames arrived) → planner
(``planner.tick_hz``) → radio (``radio.rate_hz``), all through Zenoh with ``Bus.settle`` between
them, on one SimClock. With ``sim_io.camera_path = "frames"`` the sim publishes rendered images and
the vision node (the real detector, the rig's exact calibration) turns them into the detections
the sim otherwise publishes itself (the images pass in-process, ``sim.frames.LocalFrames``); the
rest of the stack is the same code either way. The caller owns the bus (``with Bus(...) as bus:
build_embedded(..., bus)``): nothing here opens or closes one.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import msgspec

from control.config import RobotConfig
from core.bus import Bus
from core.clock import NS_PER_S, SimClock
from core.config import ConfigError
from core.geometry import field
from core.keys import FieldKeys, TeamKeys
from core.msgs import BallState
from host.config import StackConfig
from host.runtime import Lockstep, Task, collect_due
from planner.node import PlannerNode
from radio.node import RadioNode, load_key
from sim.frames import LocalFrames
from sim.node import SimNode
from sim.realism import RealismConfig, load_preset
from sim.world import SimWorld
from vision.detector import ObjectHeights
from vision.node import TrackerNode, VisionNode

Spawn = tuple[str, int, float, float, float]


@dataclass
class Embedded:
    """Everything of an embedded run; ``loop`` drives it."""

    cfg: StackConfig
    bus: Bus
    clock: SimClock
    world: SimWorld
    sim: SimNode
    tracker: TrackerNode
    vision: VisionNode | None
    planner: PlannerNode
    radio: RadioNode
    loop: Lockstep
    field_keys: FieldKeys
    team_keys: TeamKeys
    robots: dict[tuple[str, int], RobotConfig]


def period_ns(rate_hz: float, step_ns: int, name: str) -> int:
    """The period of a task at ``rate_hz`` on a loop of ``step_ns`` steps; a rate that is no
    whole number of steps is a ConfigError naming the key ``name``."""
    period = round(NS_PER_S / rate_hz / step_ns) * step_ns
    if period <= 0 or not math.isclose(period, NS_PER_S / rate_hz, rel_tol=0.02):
        raise ConfigError(f"key '{name}': {rate_hz:g} Hz is not a whole number of "
                          f"{step_ns} ns sim steps (sim.physics.dt_s)")
    return period


def after_packets(tracker: TrackerNode, planner: PlannerNode, radio: RadioNode, tracker_ns: int,
                  planner_ns: int, radio_ns: int, team: str = "") -> list[Task]:
    """The tasks of a lock-step stack that run after its radio's tick, off the path from a frame
    to its wheel packets (docs/match.md): the plans for viewers, the tracker's intake of the
    commands just sent, the radio's of the telemetry, and the garbage collection that is
    coming (``host.runtime.collect_due``) (named ``planner.plans``, ``tracker.commands``,
    ``radio.telemetry``, ``gc``, or ``{team}.plans`` ... ``{team}.gc`` in a game of two
    stacks). The stack ticks its tracker with ``commands=False``, its planner with
    ``plans=False`` and its radio with ``telemetry=False``."""
    names = (("planner.plans", "tracker.commands", "radio.telemetry", "gc") if not team else
             (f"{team}.plans", f"{team}.commands", f"{team}.telemetry", f"{team}.gc"))
    return [Task(names[0], planner_ns, planner.publish_plans),
            Task(names[1], tracker_ns, tracker.take_commands),
            Task(names[2], radio_ns, radio.fold_telemetry),
            Task(names[3], radio_ns, collect_due)]


def stack_robots(cfg: StackConfig, spawns: Sequence[Spawn]) -> dict[tuple[str, int], RobotConfig]:
    """Each spawned robot's config: our team's with its ``[robots.N]`` table, the other team's
    the plain ``robot`` config."""
    team = cfg.team.color
    ours = cfg.robot_configs([rid for t, rid, *_ in spawns if t == team])
    return {(t, rid): ours[rid] if t == team else cfg.robot for t, rid, *_ in spawns}


def team_stages(bus: Bus, cfg: StackConfig, robots: Mapping[int, RobotConfig],
                realism: RealismConfig, field_keys: FieldKeys
                ) -> tuple[TrackerNode, PlannerNode, RadioNode]:
    """Team ``cfg.team.color``'s tracker, planner and radio for ``robots`` (id → config) on the
    embedded simulator, on the team's keys (``cfg.team.prefix``)."""
    team = cfg.team.color
    team_keys = TeamKeys(team, cfg.team.prefix)
    geometry = field(cfg.field.division)
    tracker = TrackerNode(bus, team_keys, cfg.tracker, field_keys)
    # the sim's radio latency is the planner's prior until the radio has measured it; the sim
    # returns telemetry without delay, so the whole round trip is the command's
    prior = msgspec.structs.replace(cfg.planner.latency,
                                    radio_latency_s=realism.command_latency_s)
    planner = PlannerNode(bus, msgspec.structs.replace(cfg.planner, latency=prior), robots, team,
                          geometry, field_keys, team_keys)
    radio = RadioNode(bus, team, robots, msgspec.structs.replace(cfg.radio, uplink_share_frac=0.0),
                      field_keys, team_keys)
    return tracker, planner, radio


def frames_vision(bus: Bus, cfg: StackConfig, sim: SimNode, world: SimWorld,
                  field_keys: FieldKeys) -> VisionNode | None:
    """With ``sim_io.camera_path = "frames"``: the vision node that reads ``sim``'s rendered
    images in-process (the rig's exact calibration, both teams' heights) and publishes the
    detections for every stack on the field; None otherwise (the sim publishes them itself)."""
    if cfg.sim_io.camera_path != "frames":
        return None
    cameras = {cam.camera_id: cam for cam in sim.cameras}
    heights = ObjectHeights(
        robot_height_m={t: world.team_height_m(t) for t in ("blue", "yellow")},
        ball_height_m=cfg.sim.ball.radius_m)
    frames = LocalFrames()
    sim.frame_sink = frames.push
    return VisionNode(bus, frames, cameras, heights, cfg.vision.detector, cfg.vision.colours,
                      world.geometry, field_keys)


def build_embedded(cfg: StackConfig, spawns: Sequence[Spawn], bus: Bus,
                   robots: Mapping[tuple[str, int], RobotConfig] | None = None,
                   ball: BallState | None = None, realism: RealismConfig | None = None,
                   seed: int = 0, extra_tasks: Sequence[Task] = ()) -> Embedded:
    """The embedded simulator plus our team's tracker, planner and radio on one lock-step loop.

    ``spawns``: (team, robot_id, x_m, y_m, theta_rad). Our team's robots are ``spawns`` of
    ``cfg.team.color``; the radio serves exactly those. ``robots``: each spawned robot's config
    (default ``stack_robots``).
    """
    geometry = field(cfg.field.division)
    field_keys = FieldKeys(cfg.field.prefix)
    team = cfg.team.color
    team_keys = TeamKeys(team, cfg.team.prefix)
    others = "yellow" if team == "blue" else "blue"
    all_keys = {team: team_keys, others: TeamKeys(others)}
    realism = realism or load_preset(cfg.realism)
    robots = dict(robots) if robots is not None else stack_robots(cfg, spawns)
    step_ns = round(cfg.sim.physics.dt_s * NS_PER_S)
    periods = (period_ns(cfg.planner.tick_hz, step_ns, "planner.tick_hz"),
               period_ns(cfg.radio.rate_hz, step_ns, "radio.rate_hz"))
    key = load_key(cfg.radio, team)
    try:
        world = SimWorld(cfg.sim, geometry, robots, spawns, ball=ball, seed=seed,
                         team_keys={team: key} if key else None)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    sim = SimNode(bus, world, realism, cfg.sim_io, field_keys, all_keys, seed=seed,
                  cameras=cfg.sim_camera)
    vision = frames_vision(bus, cfg, sim, world, field_keys)
    ours = {rid: c for (t, rid), c in robots.items() if t == team}
    tracker, planner, radio = team_stages(bus, cfg, ours, realism, field_keys)
    clock = SimClock(world.t_ns)
    tasks = [Task("sim", step_ns, sim.tick), *extra_tasks,
             *([Task("vision", step_ns, vision.tick)] if vision else []),
             Task("tracker", step_ns, functools.partial(tracker.tick, commands=False)),
             Task("planner", periods[0], functools.partial(planner.tick, plans=False)),
             Task("radio", periods[1], functools.partial(radio.tick, telemetry=False)),
             *after_packets(tracker, planner, radio, step_ns, *periods)]
    loop = Lockstep(bus, clock, step_ns, tasks)
    return Embedded(cfg, bus, clock, world, sim, tracker, vision, planner, radio, loop,
                    field_keys, team_keys, robots)
