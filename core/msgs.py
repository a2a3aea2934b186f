"""Every message on the smallsize bus, defined once.

Conventions (see ``core/__init__.py``): SI units, SSL-Vision field frame, angles in (-pi, pi],
``t_ns`` integer nanoseconds of the monotonic or simulation clock giving the instant the state is
valid for. Messages are frozen msgspec Structs, msgpack on the bus and JSON to browsers and logs
(``core.codec``). Decoding validates types, ranges and finiteness, so a bad payload fails at the
edge with a clear error instead of deeper in a stage.
"""

from __future__ import annotations

import math
import re
import sys
import typing
from collections.abc import Callable
from enum import IntEnum
from functools import cache
from typing import Annotated, Literal, TypeVar

import msgspec
from msgspec import Meta

from core.patterns import ROBOT_HEIGHT_M

Team = Literal["blue", "yellow"]
RobotId = Annotated[int, Meta(ge=0, le=15)]
Confidence = Annotated[float, Meta(ge=0.0, le=1.0)]
NonNegative = Annotated[float, Meta(ge=0.0)]


class Msg(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Base of bus messages: immutable, keyword-only, strict, every float finite (nested tuples
    of floats included), checked on construction and on decoding.

    The check is each message type's own ``__post_init__``, compiled when the type is defined
    (``_finite_post_init``): msgspec calls it for every message built or decoded, so it is one
    ``and`` chain in one Python frame, and a type that holds no float (a detection frame, a
    world state: their nested messages check themselves) has none to call at all."""

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        check = _finite_post_init(cls)
        if check is not None:
            cls.__post_init__ = check   # msgspec takes it when it finishes making the type


def _all_finite(value: object) -> bool:
    """True unless ``value`` is, or a tuple/list (at any depth) holds, a non-finite float."""
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, tuple | list):
        return all(map(_all_finite, value))
    return True


def _reject_non_finite(msg: Msg) -> None:
    """Raise for the first field of ``msg`` that is or holds a non-finite float."""
    kind = type(msg)
    for name in kind.__struct_fields__:
        value = getattr(msg, name)
        if not _all_finite(value):
            raise ValueError(f"{kind.__name__}.{name} must be finite, got {value}")


def _check_all_fields(msg: Msg) -> None:
    """The finiteness check of a type whose annotations did not resolve when it was made."""
    if not all(map(_all_finite, msgspec.structs.astuple(msg))):
        _reject_non_finite(msg)


def _may_hold_float(t: msgspec.inspect.Type) -> bool:
    if isinstance(t, msgspec.inspect.FloatType):
        return True
    if isinstance(t, msgspec.inspect.UnionType):
        return any(map(_may_hold_float, t.types))
    if isinstance(t, msgspec.inspect.VarTupleType | msgspec.inspect.ListType):
        return _may_hold_float(t.item_type)
    if isinstance(t, msgspec.inspect.TupleType):
        return any(map(_may_hold_float, t.item_types))
    return False  # ints, strings, enums, nested Msgs (which check themselves)


def _finite_post_init(kind: type) -> Callable[[Msg], None] | None:
    """The ``__post_init__`` of one message type: ``isfinite`` on each plain float field and
    ``_all_finite`` on fields that may hold floats inside, as one generated ``and`` chain; None
    for a type without floats. Made from the type's own annotations (a message subclasses
    ``Msg`` directly), in the namespace of its module as far as it is defined; one that does not
    resolve yet gets the generic check of every field."""
    try:
        hints = typing.get_type_hints(kind, vars(sys.modules[kind.__module__]),
                                      include_extras=True)
    except NameError:
        return _check_all_fields
    terms = []
    for name, hint in hints.items():
        if name.startswith("__") or typing.get_origin(hint) is typing.ClassVar:
            continue
        t = msgspec.inspect.type_info(hint)
        if isinstance(t, msgspec.inspect.FloatType):
            terms.append(f"_isfinite(m.{name})")
        elif _may_hold_float(t):
            terms.append(f"_all_finite(m.{name})")
    if not terms:
        return None
    scope = {"_isfinite": math.isfinite, "_all_finite": _all_finite,
             "_reject": _reject_non_finite}
    exec(f"def __post_init__(m):\n    if not ({' and '.join(terms)}):\n        _reject(m)\n",
         scope)
    return scope["__post_init__"]


M = TypeVar("M", bound=Msg)
#: Field names that hold an instant (``t_ns``, ``t_capture_ns``, ``command_t_ns``): the ones a
#: change of clock moves. Durations are named for what they are (``delay_ns``, ``period_ns``).
_INSTANT = re.compile(r"^(t_ns|t_\w+_ns|\w+_t_ns)$")


@cache
def instant_fields(kind: type[Msg]) -> tuple[str, ...]:
    """The top-level fields of ``kind`` that hold an instant on some clock."""
    return tuple(f for f in kind.__struct_fields__ if _INSTANT.match(f))


def restamp(msg: M, to_clock: Callable[[int], int]) -> M:
    """``msg`` with every instant field mapped through ``to_clock`` (None stays None): how a
    replay or a wall-clock simulator puts a message on another clock."""
    fields = instant_fields(type(msg))
    if not fields:
        return msg
    changes = {f: to_clock(v) for f in fields if (v := getattr(msg, f)) is not None}
    return msgspec.structs.replace(msg, **changes)


class RefCommand(IntEnum):
    """Game controller commands (SSL ``Referee.Command`` numbers)."""

    HALT = 0
    STOP = 1
    NORMAL_START = 2
    FORCE_START = 3
    PREPARE_KICKOFF_YELLOW = 4
    PREPARE_KICKOFF_BLUE = 5
    PREPARE_PENALTY_YELLOW = 6
    PREPARE_PENALTY_BLUE = 7
    DIRECT_FREE_YELLOW = 8
    DIRECT_FREE_BLUE = 9
    TIMEOUT_YELLOW = 12
    TIMEOUT_BLUE = 13
    BALL_PLACEMENT_YELLOW = 16
    BALL_PLACEMENT_BLUE = 17


class RefStage(IntEnum):
    """Game controller stages (SSL ``Referee.Stage`` numbers)."""

    NORMAL_FIRST_HALF_PRE = 0
    NORMAL_FIRST_HALF = 1
    NORMAL_HALF_TIME = 2
    NORMAL_SECOND_HALF_PRE = 3
    NORMAL_SECOND_HALF = 4
    EXTRA_TIME_BREAK = 5
    EXTRA_FIRST_HALF_PRE = 6
    EXTRA_FIRST_HALF = 7
    EXTRA_HALF_TIME = 8
    EXTRA_SECOND_HALF_PRE = 9
    EXTRA_SECOND_HALF = 10
    PENALTY_SHOOTOUT_BREAK = 11
    PENALTY_SHOOTOUT = 12
    POST_GAME = 13


# --- vision ---------------------------------------------------------------------------------


class DetectedRobot(Msg, frozen=True):
    """One robot seen in one camera frame (pose in the field frame)."""

    team: Team
    robot_id: RobotId
    x_m: float
    y_m: float
    theta_rad: float
    confidence: Confidence = 1.0
    pixel_x: float = 0.0
    pixel_y: float = 0.0
    height_m: NonNegative = ROBOT_HEIGHT_M


class DetectedBall(Msg, frozen=True):
    """One ball candidate seen in one camera frame."""

    x_m: float
    y_m: float
    z_m: float = 0.0
    confidence: Confidence = 1.0
    pixel_x: float = 0.0
    pixel_y: float = 0.0


class DetectionFrame(Msg, frozen=True):
    """What one camera saw at ``t_capture_ns``; ``t_sent_ns`` is when vision published it."""

    camera_id: Annotated[int, Meta(ge=0)]
    frame_number: Annotated[int, Meta(ge=0)]
    t_capture_ns: int
    t_sent_ns: int
    robots: tuple[DetectedRobot, ...] = ()
    balls: tuple[DetectedBall, ...] = ()
    source: str = "smallsize"


class CameraFrame(Msg, frozen=True):
    """One camera image as it travels on the bus: encoded bytes and the mid-exposure instant."""

    camera_id: Annotated[int, Meta(ge=0)]
    frame_number: Annotated[int, Meta(ge=0)]
    t_capture_ns: int
    width_px: Annotated[int, Meta(gt=0)]
    height_px: Annotated[int, Meta(gt=0)]
    encoding: Literal["jpeg", "png", "bgr8"]
    data: bytes


class FieldLine(Msg, frozen=True):
    """One painted field line, centre line from (x1, y1) to (x2, y2); SSL-Vision's name."""

    name: str
    x1_m: float
    y1_m: float
    x2_m: float
    y2_m: float
    thickness_m: NonNegative


class FieldArc(Msg, frozen=True):
    """One painted arc around (cx, cy) from ``a1_rad`` to ``a2_rad`` counter-clockwise."""

    name: str
    cx_m: float
    cy_m: float
    radius_m: NonNegative
    a1_rad: float
    a2_rad: float
    thickness_m: NonNegative


class FieldSize(Msg, frozen=True):
    """The field as a vision system measured it (venue fields differ from the rule book).

    ``None``: the sender did not give that dimension (older SSL-Vision versions omit several).
    """

    length_m: Annotated[float, Meta(gt=0.0)]
    width_m: Annotated[float, Meta(gt=0.0)]
    goal_width_m: NonNegative
    goal_depth_m: NonNegative
    boundary_m: NonNegative
    penalty_area_depth_m: NonNegative | None = None
    penalty_area_width_m: NonNegative | None = None
    center_circle_radius_m: NonNegative | None = None
    line_thickness_m: NonNegative | None = None
    goal_center_to_penalty_mark_m: NonNegative | None = None
    goal_height_m: NonNegative | None = None
    ball_radius_m: NonNegative | None = None
    max_robot_radius_m: NonNegative | None = None
    lines: tuple[FieldLine, ...] = ()
    arcs: tuple[FieldArc, ...] = ()


class CameraCalibration(Msg, frozen=True):
    """One camera in SSL-Vision's model, under the SSL_GeometryCameraCalibration names and units
    (mm) that a calibration file uses too (``core.camera.camera_from_mapping`` reads it)."""

    camera_id: Annotated[int, Meta(ge=0)]
    focal_length: Annotated[float, Meta(gt=0.0)]
    principal_point_x: float
    principal_point_y: float
    distortion: float
    q0: float
    q1: float
    q2: float
    q3: float
    tx: float
    ty: float
    tz: float
    pixel_image_width: Annotated[int, Meta(gt=0)] | None = None
    pixel_image_height: Annotated[int, Meta(gt=0)] | None = None


class VisionGeometry(Msg, frozen=True):
    """The field geometry and camera calibrations a vision system uses, received at ``t_ns``."""

    t_ns: int
    field: FieldSize
    cameras: tuple[CameraCalibration, ...] = ()
    source: str = "smallsize"


# --- tracker -------------------------------------------------------------------------------


class RobotState(Msg, frozen=True):
    """A tracked robot: pose and velocity in the field frame."""

    team: Team
    robot_id: RobotId
    x_m: float
    y_m: float
    theta_rad: float
    vx_mps: float = 0.0
    vy_mps: float = 0.0
    omega_radps: float = 0.0


class BallState(Msg, frozen=True):
    """The tracked ball in the field frame."""

    x_m: float
    y_m: float
    vx_mps: float = 0.0
    vy_mps: float = 0.0
    z_m: float = 0.0


class WorldState(Msg, frozen=True):
    """The tracker's estimate of the field predicted to ``t_ns`` (the instant it is valid for)."""

    t_ns: int
    robots: tuple[RobotState, ...] = ()
    ball: BallState | None = None


# --- planner ------------------------------------------------------------------------------


class PoseGoal(Msg, frozen=True, tag="pose"):
    """Drive to a pose and stop there."""

    x_m: float
    y_m: float
    theta_rad: float


class LineGoal(Msg, frozen=True, tag="line"):
    """Follow the straight line from (x0, y0) to (x1, y1) at ``speed_mps``, then stop."""

    x0_m: float
    y0_m: float
    x1_m: float
    y1_m: float
    theta_rad: float
    speed_mps: Annotated[float, Meta(gt=0.0)]


class CircleGoal(Msg, frozen=True, tag="circle"):
    """Follow a circle at ``speed_mps``; ``ccw`` picks the direction, ``laps`` how often."""

    cx_m: float
    cy_m: float
    radius_m: Annotated[float, Meta(gt=0.0)]
    speed_mps: Annotated[float, Meta(gt=0.0)]
    theta_rad: float
    ccw: bool = True
    laps: Annotated[float, Meta(gt=0.0)] = 1.0


class WaypointsGoal(Msg, frozen=True, tag="waypoints"):
    """Pass through (x, y) waypoints in order at ``speed_mps`` and stop at the last."""

    points_m: tuple[tuple[float, float], ...]
    theta_rad: float
    speed_mps: Annotated[float, Meta(gt=0.0)]


class StopGoal(Msg, frozen=True, tag="stop"):
    """Brake to rest where the robot is."""


class MotionGoal(Msg, frozen=True):
    """What a robot is told to do, valid from ``t_ns`` until replaced.

    ``kick_speed_mps`` > 0 arms the kicker (``chip`` for a chip kick): it fires when the ball
    touches the robot's front. ``dribbler_pct`` spins the dribbler. The planner passes the three
    on in the robot's commands, except while the referee forbids kicking (HALT, STOP).
    ``keep_on_field``: the planner keeps the robot on the field (its centre within
    ``avoid.field_overhang_m`` of the field lines), not only inside the boundary walls.
    """

    t_ns: int
    robot_id: RobotId
    target: PoseGoal | LineGoal | CircleGoal | WaypointsGoal | StopGoal
    avoid_ball: bool = False
    max_speed_mps: Annotated[float, Meta(gt=0.0)] | None = None
    kick_speed_mps: Annotated[float, Meta(ge=0.0, le=25.0)] = 0.0
    chip: bool = False
    dribbler_pct: Annotated[float, Meta(ge=0.0, le=100.0)] = 0.0
    keep_on_field: bool = False


class RobotCommand(Msg, frozen=True):
    """Body velocity in the robot frame that the planner wants from ``t_ns`` on."""

    t_ns: int
    robot_id: RobotId
    vx_mps: float
    vy_mps: float
    omega_radps: float
    kick_speed_mps: NonNegative = 0.0
    chip: bool = False
    dribbler_pct: Annotated[float, Meta(ge=0.0, le=100.0)] = 0.0


class PlanSample(Msg, frozen=True):
    """One point of a planned trajectory, ``dt_s`` after the plan's ``t_ns``."""

    dt_s: NonNegative
    x_m: float
    y_m: float
    theta_rad: float


class RobotPlan(Msg, frozen=True):
    """The trajectory the planner intends for one robot from ``t_ns`` on (for viewers)."""

    t_ns: int
    robot_id: RobotId
    samples: tuple[PlanSample, ...] = ()


class OperatorCommand(Msg, frozen=True):
    """An operator's stop or resume for one team's robots (``TeamKeys.operator``)."""

    t_ns: int
    stop: bool


# --- referee ------------------------------------------------------------------------------


class TeamInfo(Msg, frozen=True):
    """One team as the game controller reports it (``Referee.TeamInfo``), times in seconds."""

    name: str = ""
    score: Annotated[int, Meta(ge=0)] = 0
    red_cards: Annotated[int, Meta(ge=0)] = 0
    yellow_cards: Annotated[int, Meta(ge=0)] = 0
    yellow_card_times_s: tuple[NonNegative, ...] = ()
    timeouts: Annotated[int, Meta(ge=0)] = 0
    timeout_time_s: NonNegative = 0.0
    goalkeeper: Annotated[int, Meta(ge=0)] = 0
    foul_counter: Annotated[int, Meta(ge=0)] | None = None
    ball_placement_failures: Annotated[int, Meta(ge=0)] | None = None
    can_place_ball: bool | None = None
    max_allowed_bots: Annotated[int, Meta(ge=0)] | None = None


class GameState(Msg, frozen=True):
    """The referee's current command and stage as the team software needs them.

    ``t_ns`` is the instant of the game controller's packet on our clock. ``command_counter``
    tells commands apart: a packet with the counter of the previous one repeats that command and
    is no new command. ``command_t_ns``: when the command was issued, on our clock.
    ``stage_time_left_s`` is negative in overtime. ``blue``/``yellow`` carry each team's info
    when the game controller sent it; ``goalkeeper_blue``/``goalkeeper_yellow`` are theirs too.
    """

    t_ns: int
    command: RefCommand
    command_counter: Annotated[int, Meta(ge=0)] = 0
    stage: RefStage = RefStage.NORMAL_FIRST_HALF
    designated_x_m: float | None = None
    designated_y_m: float | None = None
    blue_on_positive_half: bool = False
    goalkeeper_blue: RobotId = 0
    goalkeeper_yellow: RobotId = 0
    command_t_ns: int | None = None
    stage_time_left_s: float | None = None
    next_command: RefCommand | None = None
    blue: TeamInfo | None = None
    yellow: TeamInfo | None = None
    source: str = ""
    status_message: str = ""


class RefereeRequest(Msg, frozen=True):
    """An operator's command for the internal referee of a simulated game
    (``FieldKeys.referee_request``, the UI's referee panel): the referee rules on it and
    publishes the resulting ``GameState`` itself, so the game has one referee.

    ``restart``: start the game over instead of ``command`` (the UI's reset put the simulator
    back to the start): scores, cards and counts cleared, the stage before the first half, the
    first kick-off again; the command counter goes on counting."""

    t_ns: int
    command: RefCommand
    restart: bool = False


# --- sim ----------------------------------------------------------------------------------


class TruthRobot(Msg, frozen=True):
    """Ground truth of one simulated robot, including its wheel speeds; ``ball_touches`` counts
    the ball contacts it began and the kicks it made since the start (for a simulated referee)."""

    team: Team
    robot_id: RobotId
    x_m: float
    y_m: float
    theta_rad: float
    vx_mps: float
    vy_mps: float
    omega_radps: float
    wheel_speeds_radps: tuple[float, ...] = ()
    ball_touches: Annotated[int, Meta(ge=0)] = 0


class TruthBall(Msg, frozen=True):
    """Ground truth of the simulated ball."""

    x_m: float
    y_m: float
    z_m: float
    vx_mps: float
    vy_mps: float


class SimTruth(Msg, frozen=True):
    """The simulator's exact state at ``t_ns`` (sim clock)."""

    t_ns: int
    robots: tuple[TruthRobot, ...]
    ball: TruthBall
    collisions: Annotated[int, Meta(ge=0)] = 0


MAX_SIM_STEPS = 600_000     # steps pending at most: 10 simulated minutes at 1 ms
MAX_SIM_SPEED = 1000.0      # × real time; 0 (flat out) is the way to ask for more


class SimControl(Msg, frozen=True):
    """A request to the ``{field}/sim/control`` queryable.

    ``op``: pause, resume, step (``steps`` physics steps), speed (``speed`` × real time, 0 = as fast
    as possible), teleport_robot (team, robot_id, x, y, theta), teleport_ball (x, y, vx, vy), reset
    (every robot and the ball back to where the run started them, at rest), state.
    """

    op: Literal["pause", "resume", "step", "speed", "teleport_robot", "teleport_ball", "reset",
                "state"]
    steps: Annotated[int, Meta(ge=1, le=MAX_SIM_STEPS)] = 1
    speed: Annotated[float, Meta(ge=0.0, le=MAX_SIM_SPEED)] = 1.0
    team: Team = "blue"
    robot_id: RobotId = 0
    x_m: float = 0.0
    y_m: float = 0.0
    theta_rad: float = 0.0
    vx_mps: float = 0.0
    vy_mps: float = 0.0


class SimControlReply(Msg, frozen=True):
    """The simulator's answer: whether it did it, and its clock and run state afterwards
    (``dt_ns``: its physics step; 0 from a simulator that does not say)."""

    ok: bool
    t_ns: int
    paused: bool
    speed: NonNegative
    error: str = ""
    pending_steps: Annotated[int, Meta(ge=0)] = 0
    dt_ns: Annotated[int, Meta(ge=0)] = 0


# --- replay -------------------------------------------------------------------------------


#: The slowest and fastest replay pace, × the recording's (a slower pace would stretch a
#: message's times past any clock).
REPLAY_SPEEDS = (1e-3, 1000.0)


class ReplayControl(Msg, frozen=True):
    """A request to a running replay's ``{field}/replay/control`` queryable.

    ``op``: pause, resume, seek (to ``position_s`` seconds after the recording's first message),
    speed (``speed`` × the recording's pace), state (only the reply).
    """

    op: Literal["pause", "resume", "seek", "speed", "state"]
    position_s: NonNegative = 0.0
    speed: Annotated[float, Meta(ge=REPLAY_SPEEDS[0], le=REPLAY_SPEEDS[1])] = 1.0


class ReplayState(Msg, frozen=True):
    """A replay's answer to every ``ReplayControl``: whether it did it and where it is now.

    ``position_s`` and ``duration_s`` count from the recording's first message; ``t_ns`` is the
    replay's clock when it answered (the clock republished messages are stamped on).
    """

    ok: bool
    t_ns: int
    position_s: NonNegative
    duration_s: NonNegative
    paused: bool
    speed: Annotated[float, Meta(gt=0.0)]
    finished: bool = False
    source: str = ""
    error: str = ""


# --- loop -------------------------------------------------------------------------------


class StageTiming(Msg, frozen=True):
    """One stage's wall-clock cost per run over a ``LoopStats`` window."""

    stage: str
    runs: Annotated[int, Meta(ge=0)]
    mean_ms: NonNegative
    p50_ms: NonNegative
    p99_ms: NonNegative
    max_ms: NonNegative


class LoopStats(Msg, frozen=True):
    """How a team's loop is doing over the last ``window_s`` of the stack's clock
    (``TeamKeys.loop``, made by ``host.loopwatch``).

    ``frames``: camera frames whose wheel packets all went out in the window, ``frames_hz`` per
    second of the stack's clock; ``speed``: stack time per wall time (1 in real time, more in a
    lock-step run flat out). ``latency_*``: frame captured → the last wheel packet of that frame
    sent, on the stack's clock (in lock-step: the waits for the next tick, not the compute);
    ``compute_*``: the wall-clock cost of the stages that frame went through. None: no frame
    went all the way in the window. ``robots_seen``: robots in the newest world state.
    """

    t_ns: int
    window_s: NonNegative
    frames: Annotated[int, Meta(ge=0)] = 0
    frames_hz: NonNegative = 0.0
    speed: NonNegative | None = None
    latency_p50_ms: float | None = None
    latency_p99_ms: float | None = None
    compute_p50_ms: NonNegative | None = None
    compute_p99_ms: NonNegative | None = None
    robots_seen: Annotated[int, Meta(ge=0)] = 0
    stages: tuple[StageTiming, ...] = ()


# --- radio --------------------------------------------------------------------------------


class RobotStatus(Msg, frozen=True):
    """What the radio node knows of a robot from its telemetry and the link statistics."""

    t_ns: int
    team: Team
    robot_id: RobotId
    battery_v: NonNegative
    wheel_speeds_radps: tuple[float, ...]
    ball_in_dribbler: bool
    kicker_charged: bool
    watchdog_tripped: bool
    halted: bool
    packet_loss: Annotated[float, Meta(ge=0.0, le=1.0)]
    last_seq: Annotated[int, Meta(ge=0, le=0xFFFF)]


class CommandLatency(Msg, frozen=True):
    """The radio's measured command latency (``TeamKeys.latency``, see docs/radio.md).

    ``round_trip_s``: wheel packet out to telemetry back, bracketed by telemetry's echo of the last
    sequence number received; ``spread_s``: half the bracket, the estimate's uncertainty;
    ``one_way_s``: the radio sending a command to the robot receiving it, the round trip less the
    uplink's share. ``samples``: echoes in the estimate's window.
    """

    t_ns: int
    one_way_s: NonNegative
    round_trip_s: NonNegative
    spread_s: NonNegative = 0.0
    samples: Annotated[int, Meta(ge=0)] = 0
