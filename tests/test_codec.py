"""Bus messages survive msgpack and JSON unchanged, and malformed payloads fail with CodecError."""

from __future__ import annotations

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core import codec, msgs

finite = st.floats(allow_nan=False, allow_infinity=False, width=64, min_value=-1e6, max_value=1e6)
robot_ids = st.integers(min_value=0, max_value=15)
teams = st.sampled_from(["blue", "yellow"])

detected_robot = st.builds(msgs.DetectedRobot, team=teams, robot_id=robot_ids, x_m=finite,
                           y_m=finite, theta_rad=finite,
                           confidence=st.floats(min_value=0.0, max_value=1.0))
detection = st.builds(
    msgs.DetectionFrame, camera_id=st.integers(0, 7), frame_number=st.integers(0, 2**31),
    t_capture_ns=st.integers(0, 2**62), t_sent_ns=st.integers(0, 2**62),
    robots=st.lists(detected_robot, max_size=6).map(tuple),
    balls=st.lists(st.builds(msgs.DetectedBall, x_m=finite, y_m=finite), max_size=2).map(tuple))
targets = st.one_of(
    st.builds(msgs.PoseGoal, x_m=finite, y_m=finite, theta_rad=finite),
    st.builds(msgs.CircleGoal, cx_m=finite, cy_m=finite, radius_m=st.floats(0.01, 5),
              speed_mps=st.floats(0.01, 3), theta_rad=finite, ccw=st.booleans()),
    st.builds(msgs.WaypointsGoal, points_m=st.lists(st.tuples(finite, finite), min_size=1,
                                                    max_size=5).map(tuple),
              theta_rad=finite, speed_mps=st.floats(0.01, 3)),
    st.just(msgs.StopGoal()),
)
goal = st.builds(msgs.MotionGoal, t_ns=st.integers(0, 2**62), robot_id=robot_ids, target=targets)
command = st.builds(msgs.RobotCommand, t_ns=st.integers(0, 2**62), robot_id=robot_ids,
                    vx_mps=finite, vy_mps=finite, omega_radps=finite)
game = st.builds(msgs.GameState, t_ns=st.integers(0, 2**62),
                 command=st.sampled_from(list(msgs.RefCommand)),
                 stage=st.sampled_from(list(msgs.RefStage)))
any_msg = st.one_of(detection, goal, command, game)


@settings(derandomize=True, max_examples=200, deadline=None)
@given(any_msg)
def test_msgpack_round_trip(msg):
    assert codec.decode(type(msg), codec.encode(msg)) == msg


@settings(derandomize=True, max_examples=200, deadline=None)
@given(any_msg)
def test_json_round_trip(msg):
    assert codec.from_json(type(msg), codec.to_json(msg)) == msg


def _raw(**fields):
    base = {"t_ns": 5, "robot_id": 2, "vx_mps": 1.0, "vy_mps": 0.0, "omega_radps": 0.0}
    base.update(fields)
    return msgspec.msgpack.encode({k: v for k, v in base.items() if v is not ...})


@pytest.mark.parametrize(("payload", "field"), [
    (_raw(robot_id=16), "robot_id"),
    (_raw(robot_id=-1), "robot_id"),
    (_raw(vx_mps="fast"), "vx_mps"),
    (_raw(vx_mps=float("nan")), "vx_mps"),
    (_raw(omega_radps=float("inf")), "omega_radps"),
    (_raw(t_ns=...), "t_ns"),
    (_raw(colour="red"), "colour"),
    (_raw(dribbler_pct=101.0), "dribbler_pct"),
])
def test_malformed_command_is_rejected_naming_the_field(payload, field):
    with pytest.raises(codec.CodecError, match=field):
        codec.decode(msgs.RobotCommand, payload)


@pytest.mark.parametrize("payload", [b"", b"\xc1", b"\x93\x01\x02", b"\xff" * 40])
def test_garbage_bytes_raise_codec_error(payload):
    with pytest.raises(codec.CodecError, match="RobotCommand"):
        codec.decode(msgs.RobotCommand, payload)


def test_goal_union_rejects_unknown_tag():
    raw = msgspec.msgpack.encode({"t_ns": 0, "robot_id": 1, "target": {"type": "teleport"}})
    with pytest.raises(codec.CodecError, match="target"):
        codec.decode(msgs.MotionGoal, raw)


def test_json_rejects_wrong_team():
    bad = b'{"team":"red","robot_id":1,"x_m":0,"y_m":0,"theta_rad":0}'
    with pytest.raises(codec.CodecError, match="team"):
        codec.from_json(msgs.DetectedRobot, bad)


def _non_finite_variants():
    """Every message type with a float reachable only inside a tuple or an optional field."""
    nan, inf = float("nan"), float("inf")
    yield msgs.WaypointsGoal, {"points_m": [[0.0, 0.0], [1.0, nan]], "theta_rad": 0.0,
                               "speed_mps": 1.0}, "points_m"
    yield msgs.GameState, {"t_ns": 0, "command": 0, "designated_x_m": inf}, "designated_x_m"
    yield msgs.MotionGoal, {"t_ns": 0, "robot_id": 1, "max_speed_mps": nan,
                            "target": {"type": "stop"}}, "max_speed_mps"
    yield msgs.TruthRobot, {"team": "blue", "robot_id": 1, "x_m": 0.0, "y_m": 0.0,
                            "theta_rad": 0.0, "vx_mps": 0.0, "vy_mps": 0.0,
                            "omega_radps": 0.0, "wheel_speeds_radps": [1.0, -inf]},\
        "wheel_speeds_radps"


@pytest.mark.parametrize(("kind", "fields", "name"), list(_non_finite_variants()))
def test_non_finite_floats_nested_or_optional_are_rejected(kind, fields, name):
    with pytest.raises(codec.CodecError, match=name):
        codec.decode(kind, msgspec.msgpack.encode(fields))


def test_finite_nested_and_absent_optional_floats_pass():
    goal = codec.decode(msgs.WaypointsGoal, msgspec.msgpack.encode(
        {"points_m": [[0.0, 0.0], [1.0, 2.0]], "theta_rad": 0.0, "speed_mps": 1.0}))
    assert goal.points_m == ((0.0, 0.0), (1.0, 2.0))
    assert codec.decode(msgs.GameState, msgspec.msgpack.encode(
        {"t_ns": 0, "command": 0})).designated_x_m is None


def _message_types() -> list[type]:
    from ui import protocol  # noqa: F401  (its messages subclass Msg too)

    kinds, todo = [], [msgs.Msg]
    while todo:
        for sub in todo.pop().__subclasses__():
            kinds.append(sub)
            todo.append(sub)
    return kinds


def _holding_nan(t: msgspec.inspect.Type):
    """A value of type ``t`` with a NaN inside (``t`` may hold a float)."""
    if isinstance(t, msgspec.inspect.UnionType):
        return _holding_nan(next(u for u in t.types if msgs._may_hold_float(u)))
    if isinstance(t, msgspec.inspect.VarTupleType | msgspec.inspect.ListType):
        return (_holding_nan(t.item_type),)
    if isinstance(t, msgspec.inspect.TupleType):
        return tuple(_holding_nan(u) if msgs._may_hold_float(u) else 0 for u in t.item_types)
    return float("nan")


@pytest.mark.parametrize("kind", _message_types(), ids=lambda k: k.__name__)
def test_each_message_type_checks_exactly_the_fields_that_may_hold_a_float(kind):
    """The ``__post_init__`` compiled for each type when it was made tests every field the
    finished type (msgspec's view) says may hold a float, and no other: a type without one has
    none to call."""
    fields = msgspec.inspect.type_info(kind).fields
    floats = [f for f in fields if msgs._may_hold_float(f.type)]
    check = getattr(kind, "__post_init__", None)
    assert (check is None) == (not floats)
    fake = type("Fake", (), {"__struct_fields__": tuple(f.name for f in fields)})
    for field in fields:
        obj = fake()
        for f in fields:
            setattr(obj, f.name, 0.0)
        if check is not None:
            check(obj)      # every field finite
        setattr(obj, field.name, _holding_nan(field.type) if field in floats else float("nan"))
        if field in floats:
            with pytest.raises(ValueError, match=f"{field.name} must be finite"):
                check(obj)
        elif check is not None:
            check(obj)      # not a float field: not its business
