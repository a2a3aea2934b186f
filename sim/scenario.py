"""Scenario files (``sim/scenarios/*.toml``): who is on the field, what they are told and when, and
the checks that decide pass or fail.

Angles in scenario files are degrees (``theta_deg``), being written by people; everything is
converted to SI radians when the scenario is loaded. Loading is strict: an unknown key, a missing
required key, a wrong type or a value out of bounds is a ``ConfigError`` naming the file and the
key, before anything runs.

An order is one table ``[[orders]]`` with ``kind``, ``at_s``, ``team`` and ``id``; its other keys
are the fields of the bus message it becomes, so orders have no definition of their own and
meet exactly the constraints of ``core.msgs``:

- ``kind`` = a goal type of ``MotionGoal.target`` (``pose``, ``line``, ``circle``,
  ``waypoints``, ``stop``): the target's fields, plus ``MotionGoal``'s ``avoid_ball`` and
  ``max_speed_mps``; sent to the planner.
- ``kind = "velocity"``: the fields of a ``RobotCommand`` (``vx_mps``, ``vy_mps``,
  ``omega_radps``: 0 when not given ...), sent straight to the radio, bypassing the planner
  (step experiments).

A field ``theta_rad`` of the message may be given as ``theta_deg``; a goal's heading not given is
0. Each robot may carry a
``robot`` table of ``RobotConfig`` keys: its own config on top of the stack's.
"""

from __future__ import annotations

import math
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
from msgspec import Meta

from control.config import RobotConfig, robot_config
from core import msgs
from core.config import ConfigError, KeyedError, Section, build, load, validation_key
from core.geometry import FieldGeometry, field

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"

Positive = Annotated[float, Meta(gt=0.0)]
NonNegative = Annotated[float, Meta(ge=0.0)]
#: A scenario name is also its report folder's name: one path component, nothing else.
Name = Annotated[str, Meta(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")]
MAX_DURATION_S = 600.0


class RobotSpawn(Section, frozen=True, kw_only=True):
    """A robot on the field at the start; ``robot``: its own ``RobotConfig`` keys."""

    team: msgs.Team = "blue"
    id: msgs.RobotId
    x_m: float
    y_m: float
    theta_deg: float = 0.0
    robot: dict[str, Any] = msgspec.field(default_factory=dict)


class BallSpawn(Section, frozen=True, kw_only=True):
    x_m: float = 0.0
    y_m: float = 0.0
    vx_mps: float = 0.0
    vy_mps: float = 0.0


class Order(msgspec.Struct, frozen=True, kw_only=True):
    """From ``at_s`` on, robot (team, id) is told ``message`` (its ``t_ns`` is set when sent)."""

    at_s: float
    team: msgs.Team
    id: int
    message: msgs.MotionGoal | msgs.RobotCommand

    @property
    def target(self) -> msgs.PoseGoal | msgs.LineGoal | msgs.CircleGoal | msgs.WaypointsGoal \
            | msgs.StopGoal | None:
        """The planner goal of this order (None for a velocity order)."""
        return self.message.target if isinstance(self.message, msgs.MotionGoal) else None

    def at(self, t_ns: int) -> msgs.MotionGoal | msgs.RobotCommand:
        """The bus message this order becomes when sent at ``t_ns``."""
        return msgspec.structs.replace(self.message, t_ns=t_ns)


class RefereeEvent(Section, frozen=True, kw_only=True):
    at_s: NonNegative
    command: str

    def check(self) -> None:
        if self.command not in msgs.RefCommand.__members__:
            raise KeyedError("command", f"{self.command!r} is not one of "
                                        f"{', '.join(c.name for c in msgs.RefCommand)}")

    def ref_command(self) -> msgs.RefCommand:
        return msgs.RefCommand[self.command]


class _Check(Section, frozen=True, kw_only=True, tag_field="kind"):
    pass


class FinalPoseCheck(_Check, frozen=True, kw_only=True, tag="final_pose"):
    """At the end, robot (team, id) is within the tolerances of the pose."""

    team: msgs.Team = "blue"
    id: msgs.RobotId
    x_m: float
    y_m: float
    theta_deg: float = 0.0
    max_pos_err_m: Positive = 0.02
    max_theta_err_deg: Positive = 2.0


class ArrivalCheck(_Check, frozen=True, kw_only=True, tag="arrival"):
    """Robot (team, id) settles within the tolerances of its last pose goal by ``max_s``, and
    (when given) within ``max_plan_factor`` × the duration the planner predicted for it."""

    team: msgs.Team = "blue"
    id: msgs.RobotId
    max_s: Positive
    max_plan_factor: Positive | None = None
    max_pos_err_m: Positive = 0.02
    max_theta_err_deg: Positive = 2.0


class NoCollisionCheck(_Check, frozen=True, kw_only=True, tag="no_collisions"):
    """No robot touches another robot or a wall during the run."""


class CrossTrackCheck(_Check, frozen=True, kw_only=True, tag="cross_track"):
    """RMS distance of robot (team, id) from its line or circle reference, after ``from_s``."""

    team: msgs.Team = "blue"
    id: msgs.RobotId
    max_rms_m: Positive
    from_s: NonNegative = 0.0


class StepResponseCheck(_Check, frozen=True, kw_only=True, tag="step_response"):
    """Identify τ from vision-rate v_x of robot (team, id); compare with the simulated truth."""

    team: msgs.Team = "blue"
    id: msgs.RobotId
    max_tau_rel_err: Positive = 0.10


class HaltCheck(_Check, frozen=True, kw_only=True, tag="halted"):
    """After the first HALT, every robot of ``team`` is below ``max_speed_mps`` within
    ``within_s`` and stays so while HALT lasts (the rules give 2 s)."""

    team: msgs.Team = "blue"
    within_s: Positive = 2.0
    max_speed_mps: Positive = 0.01


class StopRulesCheck(_Check, frozen=True, kw_only=True, tag="stop_rules"):
    """From ``grace_s`` after the first STOP until the next command, every robot of ``team``
    is at most ``max_speed_mps`` fast and at least ``min_ball_distance_m`` from the ball."""

    team: msgs.Team = "blue"
    grace_s: NonNegative = 1.0
    max_speed_mps: Positive = 1.5
    min_ball_distance_m: Positive = 0.5


Check = (FinalPoseCheck | ArrivalCheck | NoCollisionCheck | CrossTrackCheck | StepResponseCheck
         | HaltCheck | StopRulesCheck)


class _ScenarioFile(Section, frozen=True, kw_only=True):
    """A scenario file as written; ``orders`` are converted into messages by ``load_scenario``."""

    name: Name
    description: str = ""
    division: Literal["A", "B"] = "B"
    duration_s: Annotated[float, Meta(gt=0.0, le=MAX_DURATION_S)]
    realism: str = "none"
    seed: Annotated[int, Meta(ge=0)] = 0
    robots: Annotated[tuple[RobotSpawn, ...], Meta(min_length=1)]
    ball: BallSpawn = msgspec.field(default_factory=BallSpawn)
    orders: tuple[dict[str, Any], ...] = ()
    referee: tuple[RefereeEvent, ...] = ()
    checks: tuple[Check, ...] = ()


class Scenario(msgspec.Struct, frozen=True, kw_only=True):
    """One simulated experiment, loaded and validated (see the module docstring)."""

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

    def robot_configs(self, base: Mapping[tuple[str, int], RobotConfig] | RobotConfig
                      ) -> dict[tuple[str, int], RobotConfig]:
        """Each robot's config: its ``robot`` table on top of ``base`` (one config for all, or
        one per (team, id))."""
        out = {}
        for i, r in enumerate(self.robots):
            start = base if isinstance(base, RobotConfig) else base[(r.team, r.id)]
            out[(r.team, r.id)] = robot_config(start, r.robot, f"robots[{i}].robot")
        return out

    def spawns(self) -> list[tuple[str, int, float, float, float]]:
        """(team, id, x_m, y_m, theta_rad) of every robot, as ``SimWorld`` takes them."""
        return [(r.team, r.id, r.x_m, r.y_m, math.radians(r.theta_deg)) for r in self.robots]


#: Order kinds that become a MotionGoal: the tags of its target types.
GOAL_KINDS: dict[str, type] = {
    t.__struct_config__.tag: t
    for t in typing.get_args(msgspec.structs.fields(msgs.MotionGoal)[2].type)}
VELOCITY_KIND = "velocity"
_HEAD = ("kind", "at_s", "team", "id")
_VELOCITY_FIELDS = ("vx_mps", "vy_mps", "omega_radps")      # not given: 0
_GOAL_FIELDS = tuple(f.name for f in msgspec.structs.fields(msgs.MotionGoal)
                     if f.name not in ("t_ns", "robot_id", "target"))


class _OrderHead(Section, frozen=True, kw_only=True):
    at_s: NonNegative = 0.0
    team: msgs.Team = "blue"
    id: msgs.RobotId


def _order(table: Mapping[str, Any], where: str) -> Order:
    """The Order of one ``[[orders]]`` table; errors name ``where`` and the key as written."""
    kind = table.get("kind")
    if kind != VELOCITY_KIND and kind not in GOAL_KINDS:
        choices = ", ".join(repr(k) for k in (*GOAL_KINDS, VELOCITY_KIND))
        raise KeyedError(f"{where}.kind", f"must be one of {choices}, got {kind!r}")
    head = build(_OrderHead, {k: table[k] for k in _HEAD[1:] if k in table}, where=where)
    body: dict[str, Any] = {}
    written: dict[str, str] = {}            # message field -> key as written in the file
    for key, value in table.items():
        if key in _HEAD:
            continue
        name = key
        if key.endswith("_deg"):
            name = key.removesuffix("_deg") + "_rad"
            if isinstance(value, int | float) and not isinstance(value, bool):
                value = math.radians(value)
        if name in body:
            raise KeyedError(f"{where}.{key}", f"given twice (as {written[name]} and {key})")
        body[name] = value
        written[name] = key
    if kind == VELOCITY_KIND:
        data = {"t_ns": 0, "robot_id": head.id, **dict.fromkeys(_VELOCITY_FIELDS, 0.0), **body}
        nested = ""
    else:
        goal = {k: body.pop(k) for k in _GOAL_FIELDS if k in body}
        if "theta_rad" in GOAL_KINDS[kind].__struct_fields__:
            body.setdefault("theta_rad", 0.0)
        data = {"t_ns": 0, "robot_id": head.id, "target": {"type": kind, **body}, **goal}
        nested = "target."
    try:
        message = msgspec.convert(data, msgs.MotionGoal if nested else msgs.RobotCommand,
                                  strict=False)
    except msgspec.ValidationError as exc:
        key, reason = validation_key(exc)
        key = written.get(key.removeprefix(nested), key.removeprefix(nested))
        if reason.startswith("Expected") and "got" not in reason and key in table:
            reason = f"{reason}, got {table[key]!r}"
        raise KeyedError(f"{where}.{key}", reason) from None
    return Order(at_s=head.at_s, team=head.team, id=head.id, message=message)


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


def overlaps(spawns: Sequence[tuple[str, int, float, float, float]],
             radii: Sequence[float]) -> list[tuple[int, int]]:
    """Index pairs of spawned robots whose bodies overlap (centres closer than r_i + r_j)."""
    out = []
    for i in range(len(spawns)):
        for j in range(i + 1, len(spawns)):
            dist = math.hypot(spawns[i][2] - spawns[j][2], spawns[i][3] - spawns[j][3])
            if dist < radii[i] + radii[j]:
                out.append((i, j))
    return out


def placement_problems(scenario: Scenario, configs: Mapping[tuple[str, int], RobotConfig],
                       ball_radius_m: float) -> list[str]:
    """What is wrong with where the scenario puts robots and ball for these robot configs:
    bodies outside the walls, bodies overlapping, the ball outside or inside a robot."""
    geometry: FieldGeometry = field(scenario.division)
    hx, hy = geometry.outer_extent_m()
    spawns = scenario.spawns()
    radii = [configs[(t, i)].radius_m for t, i, *_ in spawns]
    problems = []
    for k, ((_, _, x, y, _), r) in enumerate(zip(spawns, radii, strict=True)):
        if abs(x) > hx - r or abs(y) > hy - r:
            problems.append(f"robots[{k}]: ({x}, {y}) puts the robot outside the division "
                            f"{scenario.division} field's walls")
    for i, j in overlaps(spawns, radii):
        gap = math.hypot(spawns[i][2] - spawns[j][2], spawns[i][3] - spawns[j][3])
        problems.append(f"robots[{j}]: overlaps robots[{i}] (centres {gap:.3f} m apart, the "
                        f"bodies need {radii[i] + radii[j]:.3f} m)")
    b = scenario.ball
    if abs(b.x_m) > hx - ball_radius_m or abs(b.y_m) > hy - ball_radius_m:
        problems.append(f"ball: ({b.x_m}, {b.y_m}) is outside the division {scenario.division} "
                        f"field's walls")
    for k, ((_, _, x, y, _), r) in enumerate(zip(spawns, radii, strict=True)):
        if math.hypot(b.x_m - x, b.y_m - y) < r + ball_radius_m:
            problems.append(f"ball: ({b.x_m}, {b.y_m}) lies inside robots[{k}]")
    return problems


def load_scenario(name_or_path: str, overrides: tuple[str, ...] = ()) -> Scenario:
    """Read and validate a scenario (strict), including cross-field rules."""
    from sim.config import BallConfig
    from sim.realism import load_preset

    path = resolve(name_or_path)
    raw = load(_ScenarioFile, [path], overrides)
    problems = []
    orders = []
    for i, table in enumerate(raw.orders):
        try:
            orders.append(_order(table, f"orders[{i}]"))
        except KeyedError as exc:
            problems.append(str(exc))
    spawned = {(r.team, r.id) for r in raw.robots}
    if len(spawned) != len(raw.robots):
        problems.append("robots: the same team and id appear twice")
    for team in ("blue", "yellow"):
        count = sum(r.team == team for r in raw.robots)
        allowed = field(raw.division).max_robots_per_team
        if count > allowed:
            problems.append(f"robots: {count} {team} robots, division {raw.division} allows "
                            f"{allowed} per team")
    for i, order in enumerate(orders):
        if (order.team, order.id) not in spawned:
            problems.append(f"orders[{i}]: robot {order.team} {order.id} is not in robots")
        if order.at_s > raw.duration_s:
            problems.append(f"orders[{i}].at_s: {order.at_s} is after duration_s")
    for i, check in enumerate(raw.checks):
        if hasattr(check, "id") and (check.team, check.id) not in spawned:
            problems.append(f"checks[{i}]: robot {check.team} {check.id} is not in robots")
    for i, event in enumerate(raw.referee):
        if event.at_s > raw.duration_s:
            problems.append(f"referee[{i}].at_s: {event.at_s} is after duration_s")
    try:
        load_preset(raw.realism)
    except ConfigError as exc:
        problems.append(f"realism: {exc}")
    scenario = Scenario(
        name=raw.name, description=raw.description, division=raw.division,
        duration_s=raw.duration_s, realism=raw.realism, seed=raw.seed, robots=raw.robots,
        ball=raw.ball, orders=tuple(orders), referee=raw.referee, checks=raw.checks)
    try:
        configs = scenario.robot_configs(RobotConfig())
    except KeyedError as exc:
        problems.append(str(exc))
    else:
        problems += placement_problems(scenario, configs, BallConfig().radius_m)
    if problems:
        raise ConfigError(f"{path}: " + "; ".join(problems))
    return scenario

