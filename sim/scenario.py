"""Scenario files (``sim/scenarios/*.toml``): who is on the field, what they are told and when, and
the checks that decide pass or fail.

Angles in scenario files are degrees (``theta_deg``), being written by people; everything is
converted to SI radians when the scenario becomes bus messages. Loading is strict: an unknown key,
a missing required key or a wrong type is a ``ConfigError`` naming the key and the file.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import msgspec

from core import msgs
from core.config import ConfigError, Section, load
from core.geometry import field

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"


class RobotSpawn(Section, frozen=True, kw_only=True):
    team: msgs.Team = "blue"
    id: msgs.RobotId
    x_m: float
    y_m: float
    theta_deg: float = 0.0


class BallSpawn(Section, frozen=True, kw_only=True):
    x_m: float = 0.0
    y_m: float = 0.0
    vx_mps: float = 0.0
    vy_mps: float = 0.0


class _Order(Section, frozen=True, kw_only=True, tag_field="kind"):
    at_s: float = 0.0
    team: msgs.Team = "blue"
    id: msgs.RobotId


class PoseOrder(_Order, frozen=True, kw_only=True, tag="pose"):
    """Drive to a pose through the planner."""

    x_m: float
    y_m: float
    theta_deg: float = 0.0


class LineOrder(_Order, frozen=True, kw_only=True, tag="line"):
    """Follow a straight line through the planner."""

    x0_m: float
    y0_m: float
    x1_m: float
    y1_m: float
    theta_deg: float = 0.0
    speed_mps: float = 0.5


class CircleOrder(_Order, frozen=True, kw_only=True, tag="circle"):
    """Follow a circle through the planner."""

    cx_m: float
    cy_m: float
    radius_m: float
    speed_mps: float
    theta_deg: float = 0.0
    ccw: bool = True
    laps: float = 1.0


class WaypointsOrder(_Order, frozen=True, kw_only=True, tag="waypoints"):
    """Pass waypoints ([x_m, y_m] pairs) through the planner."""

    points_m: tuple[tuple[float, float], ...]
    theta_deg: float = 0.0
    speed_mps: float = 0.5


class StopOrder(_Order, frozen=True, kw_only=True, tag="stop"):
    """Brake to rest where the robot is."""


class VelocityOrder(_Order, frozen=True, kw_only=True, tag="velocity"):
    """Bypass the planner: command this robot-frame body velocity directly (step experiments)."""

    vx_mps: float = 0.0
    vy_mps: float = 0.0
    omega_radps: float = 0.0


Order = PoseOrder | LineOrder | CircleOrder | WaypointsOrder | StopOrder | VelocityOrder


class RefereeEvent(Section, frozen=True, kw_only=True):
    at_s: float
    command: str

    def ref_command(self) -> msgs.RefCommand:
        try:
            return msgs.RefCommand[self.command]
        except KeyError:
            raise ValueError(f"referee command {self.command!r} is not one of "
                             f"{', '.join(c.name for c in msgs.RefCommand)}") from None


class _Check(Section, frozen=True, kw_only=True, tag_field="kind"):
    pass


class FinalPoseCheck(_Check, frozen=True, kw_only=True, tag="final_pose"):
    """At the end, robot (team, id) is within the tolerances of the pose."""

    team: msgs.Team = "blue"
    id: msgs.RobotId
    x_m: float
    y_m: float
    theta_deg: float = 0.0
    max_pos_err_m: float = 0.02
    max_theta_err_deg: float = 2.0


class ArrivalCheck(_Check, frozen=True, kw_only=True, tag="arrival"):
    """Robot (team, id) settles within the tolerances of its last pose goal by ``max_s``, and
    (when given) within ``max_plan_factor`` × the duration the planner predicted for it."""

    team: msgs.Team = "blue"
    id: msgs.RobotId
    max_s: float
    max_plan_factor: float | None = None
    max_pos_err_m: float = 0.02
    max_theta_err_deg: float = 2.0


class NoCollisionCheck(_Check, frozen=True, kw_only=True, tag="no_collisions"):
    """No robot touches another robot or a wall during the run."""


class CrossTrackCheck(_Check, frozen=True, kw_only=True, tag="cross_track"):
    """RMS distance of robot (team, id) from its line or circle reference, after ``from_s``."""

    team: msgs.Team = "blue"
    id: msgs.RobotId
    max_rms_m: float
    from_s: float = 0.0


class StepResponseCheck(_Check, frozen=True, kw_only=True, tag="step_response"):
    """Identify τ from vision-rate v_x of robot (team, id); compare with the simulated truth."""

    team: msgs.Team = "blue"
    id: msgs.RobotId
    max_tau_rel_err: float = 0.10


class HaltCheck(_Check, frozen=True, kw_only=True, tag="halted"):
    """After the first HALT, every robot of ``team`` is below ``max_speed_mps`` within
    ``within_s`` and stays so while HALT lasts (the rules give 2 s)."""

    team: msgs.Team = "blue"
    within_s: float = 2.0
    max_speed_mps: float = 0.01


class StopRulesCheck(_Check, frozen=True, kw_only=True, tag="stop_rules"):
    """From ``grace_s`` after the first STOP until the next command, every robot of ``team``
    is at most ``max_speed_mps`` fast and at least ``min_ball_distance_m`` from the ball."""

    team: msgs.Team = "blue"
    grace_s: float = 1.0
    max_speed_mps: float = 1.5
    min_ball_distance_m: float = 0.5


Check = (FinalPoseCheck | ArrivalCheck | NoCollisionCheck | CrossTrackCheck | StepResponseCheck
         | HaltCheck | StopRulesCheck)


class Scenario(Section, frozen=True, kw_only=True):
    """One simulated experiment, as read from its TOML file."""

    name: str
    description: str = ""
    division: Literal["A", "B"] = "B"
    duration_s: float
    realism: str = "none"
    seed: int = 0
    robots: tuple[RobotSpawn, ...]
    ball: BallSpawn = msgspec.field(default_factory=BallSpawn)
    orders: tuple[Order, ...] = ()
    referee: tuple[RefereeEvent, ...] = ()
    checks: tuple[Check, ...] = ()


def resolve(name_or_path: str) -> Path:
    """A scenario argument: a path to a TOML file, or the name of a bundled scenario."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.exists():
            raise ConfigError(f"{path}: no such scenario file")
        return path
    bundled = SCENARIO_DIR / f"{name_or_path}.toml"
    if not bundled.exists():
        names = ", ".join(sorted(p.stem for p in SCENARIO_DIR.glob("*.toml")))
        raise ConfigError(f"unknown scenario {name_or_path!r}; bundled: {names}")
    return bundled


def load_scenario(name_or_path: str, overrides: tuple[str, ...] = ()) -> Scenario:
    """Read and validate a scenario (strict), including cross-field rules."""
    path = resolve(name_or_path)
    sc = load(Scenario, [path], overrides)
    problems = []
    geometry = field(sc.division)
    if sc.duration_s <= 0:
        problems.append(f"duration_s must be positive, got {sc.duration_s}")
    spawned = {(r.team, r.id) for r in sc.robots}
    if len(spawned) != len(sc.robots):
        problems.append("robots: the same team and id appear twice")
    for i, order in enumerate(sc.orders):
        if (order.team, order.id) not in spawned:
            problems.append(f"orders.{i}: robot {order.team} {order.id} is not in robots")
        if not 0 <= order.at_s <= sc.duration_s:
            problems.append(f"orders.{i}.at_s: {order.at_s} is outside 0..duration_s")
    for i, check in enumerate(sc.checks):
        if hasattr(check, "id") and (check.team, check.id) not in spawned:
            problems.append(f"checks.{i}: robot {check.team} {check.id} is not in robots")
    for i, event in enumerate(sc.referee):
        try:
            event.ref_command()
        except ValueError as exc:
            problems.append(f"referee.{i}.command: {exc}")
    hx, hy = geometry.outer_extent_m()
    for i, r in enumerate(sc.robots):
        if abs(r.x_m) > hx or abs(r.y_m) > hy:
            problems.append(f"robots.{i}: ({r.x_m}, {r.y_m}) is outside the division "
                            f"{sc.division} field")
    if problems:
        raise ConfigError(f"{path}: " + "; ".join(problems))
    return sc


def order_to_message(order: Order, t_ns: int) -> msgs.MotionGoal | msgs.RobotCommand:
    """The bus message an order becomes at ``t_ns``: a MotionGoal, or a RobotCommand (velocity)."""
    th = math.radians(getattr(order, "theta_deg", 0.0))
    match order:
        case VelocityOrder():
            return msgs.RobotCommand(t_ns=t_ns, robot_id=order.id, vx_mps=order.vx_mps,
                                     vy_mps=order.vy_mps, omega_radps=order.omega_radps)
        case PoseOrder():
            target = msgs.PoseGoal(x_m=order.x_m, y_m=order.y_m, theta_rad=th)
        case LineOrder():
            target = msgs.LineGoal(x0_m=order.x0_m, y0_m=order.y0_m, x1_m=order.x1_m,
                                   y1_m=order.y1_m, theta_rad=th, speed_mps=order.speed_mps)
        case CircleOrder():
            target = msgs.CircleGoal(cx_m=order.cx_m, cy_m=order.cy_m, radius_m=order.radius_m,
                                     speed_mps=order.speed_mps, theta_rad=th, ccw=order.ccw,
                                     laps=order.laps)
        case WaypointsOrder():
            target = msgs.WaypointsGoal(points_m=order.points_m, theta_rad=th,
                                        speed_mps=order.speed_mps)
        case StopOrder():
            target = msgs.StopGoal()
    return msgs.MotionGoal(t_ns=t_ns, robot_id=order.id, target=target)
