"""The websocket protocol between the page and ``ui.server``: JSON, one message per text frame.

Page → server: one of the ``Action`` structs, tagged by ``type``. ``parse_action`` decodes and
validates it (types, ranges, finite numbers, the goal inside the field walls, the robot one of
ours on the field) and raises ``Rejected`` with the reason the page shows.

Server → page: ``Hello`` once per connection, then ``Frame`` at up to ``ui.rate_hz``, and one
``Reply`` per action (``req`` echoes the action's). Frames carry the bus messages as
``core.msgs`` defines them, so their JSON field names are the messages' own.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from core.geometry import FieldGeometry
from core.msgs import (
    REPLAY_SPEEDS,
    GameState,
    LoopStats,
    MotionGoal,
    Msg,
    OperatorCommand,
    RobotCommand,
    RobotId,
    RobotStatus,
    Team,
    WorldState,
)

MAX_ACTION_BYTES = 4096
REFEREE_COMMANDS = ("HALT", "STOP", "FORCE_START")


class Rejected(ValueError):
    """An action the server will not carry out; the message is the reason shown on the page."""


# --- page → server ------------------------------------------------------------------------


class Action(Msg, frozen=True, tag_field="type"):
    """Base of page actions: ``req`` is the page's number for matching the reply."""

    req: Annotated[int, Meta(ge=0, le=2**53)] = 0


class GoalAction(Action, frozen=True, kw_only=True, tag="goal"):
    """Send our robot ``robot_id`` to the pose (x, y, θ)."""

    robot_id: RobotId
    x_m: float
    y_m: float
    theta_rad: float


class OperatorAction(Action, frozen=True, kw_only=True, tag="operator"):
    """Stop (or resume) every robot of our team."""

    stop: bool


class SimAction(Action, frozen=True, kw_only=True, tag="sim"):
    """Pause, resume, step ``steps`` physics steps, reset, or set the speed of the simulator."""

    op: Literal["pause", "resume", "step", "reset", "speed"]
    steps: Annotated[int, Meta(ge=1, le=100_000)] = 1
    speed: Annotated[float, Meta(ge=0.0, le=100.0)] = 1.0


class RefereeAction(Action, frozen=True, kw_only=True, tag="referee"):
    """A command for the internal referee."""

    command: Literal["HALT", "STOP", "FORCE_START"]


class ReplayAction(Action, frozen=True, kw_only=True, tag="replay"):
    """Pause, resume, seek (to ``position_s`` after the recording's start) or set the speed of
    a running replay (``core.msgs.ReplayControl``'s fields)."""

    op: Literal["pause", "resume", "seek", "speed"]
    position_s: Annotated[float, Meta(ge=0.0)] = 0.0
    speed: Annotated[float, Meta(ge=REPLAY_SPEEDS[0], le=REPLAY_SPEEDS[1])] = 1.0


AnyAction = GoalAction | OperatorAction | SimAction | RefereeAction | ReplayAction
_action_decoder = msgspec.json.Decoder(AnyAction)


class FieldCheck(msgspec.Struct, frozen=True, kw_only=True):
    """What ``parse_action`` checks a goal against: the field, our team and who is on it."""

    geometry: FieldGeometry
    robot_radius_m: float
    team: Team
    on_field: frozenset[int]


def parse_action(data: str | bytes, check: FieldCheck) -> AnyAction:
    """Decode and validate one page action; raises ``Rejected`` naming what is wrong."""
    if len(data) > MAX_ACTION_BYTES:
        raise Rejected(f"message of {len(data)} bytes, at most {MAX_ACTION_BYTES}")
    try:
        action = _action_decoder.decode(data)
    except msgspec.ValidationError as exc:
        raise Rejected(_reason(str(exc))) from None
    except msgspec.DecodeError as exc:
        raise Rejected(f"not valid JSON: {exc}") from None
    if isinstance(action, GoalAction):
        _check_goal(action, check)
    return action


def _reason(text: str) -> str:
    """msgspec's validation message, with the unknown-tag case said plainly."""
    if text.startswith("Invalid value") and "`$.type`" in text:
        known = ", ".join(sorted(c.__struct_config__.tag for c in AnyAction.__args__))
        return f"unknown message type ({text.split(' - ', 1)[0]}); known: {known}"
    return text


def _check_goal(goal: GoalAction, check: FieldCheck) -> None:
    x_wall, y_wall = check.geometry.outer_extent_m()
    x_max = x_wall - check.robot_radius_m
    y_max = y_wall - check.robot_radius_m
    if abs(goal.x_m) > x_max or abs(goal.y_m) > y_max:
        raise Rejected(f"goal ({goal.x_m:.3f}, {goal.y_m:.3f}) m is outside the field: a robot "
                       f"centre must stay within |x| <= {x_max:.3f} m, |y| <= {y_max:.3f} m")
    if goal.robot_id not in check.on_field:
        seen = ", ".join(str(i) for i in sorted(check.on_field)) or "none"
        raise Rejected(f"{check.team} robot {goal.robot_id} is not on the field "
                       f"(on the field: {seen})")


# --- server → page ------------------------------------------------------------------------


class Shapes(msgspec.Struct, frozen=True, kw_only=True):
    """Sizes the page draws at field scale (from the robot and ball configs)."""

    robot_radius_m: float
    robot_front_cut_m: float
    ball_radius_m: float


class Hello(msgspec.Struct, frozen=True, kw_only=True, tag="hello", tag_field="type"):
    """First message of a connection: the field, our team, and which controls exist."""

    team: Team
    geometry: FieldGeometry
    lines: tuple[tuple[float, float, float, float], ...]
    shapes: Shapes
    internal_referee: bool
    rate_hz: float


class SimState(msgspec.Struct, frozen=True, kw_only=True):
    """The simulator's clock and run state (from truth and its control queryable)."""

    t_ns: int
    paused: bool
    speed: float
    dt_ns: int


class ReplayView(msgspec.Struct, frozen=True, kw_only=True):
    """Where a running replay is in its recording (``core.msgs.ReplayState``, its position
    moved on since the last answer while it plays)."""

    position_s: float
    duration_s: float
    paused: bool
    speed: float
    finished: bool
    source: str


class Timings(msgspec.Struct, frozen=True, kw_only=True):
    """How the loop is doing as seen from the bus, and the stream's own cost.

    Rates in Hz over the last second; ``tracker_lag_ms``: sim clock minus the world state's
    instant (sim only); ``command_lead_ms``: newest command's instant minus the world state's;
    ``build_us``: the server's time to build the previous frame; ``rejected``: bus payloads that
    did not decode, since start.
    """

    rates_hz: dict[str, float]
    tracker_lag_ms: float | None
    command_lead_ms: float | None
    build_us: float
    clients: int
    rejected: int


class Frame(msgspec.Struct, frozen=True, kw_only=True, tag="frame", tag_field="type"):
    """What the operator sees at one instant.

    ``t_ns``: the instant of the drawn state (``source``: the tracker's WorldState, else the
    simulator's truth). ``rx_wall_ms``: wall clock (Unix ms) when that state reached the server,
    so the page can tell how old what it draws is. ``body``: measured body velocity per robot
    (robot frame, from the tracked field velocity), in the order of ``world.robots``.
    ``plans``: each planned path as a flat x, y polyline in mm (``ui.stream.plan_polyline_mm``).
    ``wheels``: wheel set points in the last packet sent. Per-robot dicts are keyed by the robot
    id of our team. ``loop``: the team loop's newest stage timings and frame-to-packets latency
    (``host.loopwatch``; None where no loop watch runs).
    """

    seq: int
    wall_ms: float
    rx_wall_ms: float | None
    data_age_ms: float | None
    t_ns: int | None
    source: Literal["world", "truth", "none"]
    world: WorldState | None
    body: tuple[tuple[float, float, float], ...]
    goals: dict[int, MotionGoal]
    plans: dict[int, tuple[int, ...]]
    commands: dict[int, RobotCommand]
    wheels: dict[int, tuple[float, float, float, float]]
    status: dict[int, RobotStatus]
    game: GameState | None
    operator: OperatorCommand | None
    sim: SimState | None
    replay: ReplayView | None
    timings: Timings
    loop: LoopStats | None = None


class Reply(msgspec.Struct, frozen=True, kw_only=True, tag="reply", tag_field="type"):
    """The answer to one action: done, or rejected with the reason."""

    req: int
    action: str
    ok: bool
    reason: str = ""


_json = msgspec.json.Encoder()


def encode(msg: Hello | Frame | Reply) -> bytes:
    """Server message → JSON bytes."""
    return _json.encode(msg)
