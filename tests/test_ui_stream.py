"""The UI's pure parts: page actions checked, bus payloads folded into frames, the referee hook."""

from __future__ import annotations

import json
import math

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core import codec
from core.bus import Bus, BusConfig
from core.config import ConfigError
from core.geometry import field, world_to_robot
from core.keys import FieldKeys, TeamKeys
from core.msgs import (
    GameState,
    LoopStats,
    MotionGoal,
    PlanSample,
    PoseGoal,
    RefCommand,
    RobotCommand,
    RobotPlan,
    RobotState,
    RobotStatus,
    SimTruth,
    TruthBall,
    TruthRobot,
    WorldState,
)
from core.packet import WheelPacket, encode_wheels
from ui.config import UiConfig
from ui.protocol import FieldCheck, GoalAction, Rejected, SimAction, encode, parse_action
from ui.referee import InternalReferee
from ui.server import UiServer, is_loopback_host, resolve_token
from ui.stream import (
    KINDS,
    STALE_NS,
    WORLD_FRESH_NS,
    PlanPath,
    PlanPoint,
    StreamState,
    body_velocities,
    plan_polyline_mm,
    subscriptions,
    wheel_setpoints,
)

B = field("B")
CHECK = FieldCheck(geometry=B, robot_radius_m=0.09, team="blue", on_field=frozenset({0, 1, 2}))
KEYS = TeamKeys("blue")
SETTINGS = settings(max_examples=150, derandomize=True, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


def goal(**kw) -> str:
    return json.dumps({"type": "goal", "robot_id": 1, "x_m": 1.0, "y_m": -0.5, "theta_rad": 0.3,
                       **kw})


# --- page actions ---------------------------------------------------------------------------


def test_a_goal_inside_the_field_for_one_of_our_robots_is_accepted():
    action = parse_action(goal(req=7), CHECK)
    assert action == GoalAction(req=7, robot_id=1, x_m=1.0, y_m=-0.5, theta_rad=0.3)
    assert parse_action('{"type":"sim","op":"step","steps":10}', CHECK) == SimAction(
        op="step", steps=10)


@pytest.mark.parametrize(("text", "reason"), [
    ('{"type":"fly","to":"moon"}', "unknown message type"),
    ('{"robot_id":1}', "missing required field `type`"),
    (goal(x_m=4.8), "outside the field"),
    (goal(y_m=-3.25), "outside the field"),
    (goal(robot_id=5), "blue robot 5 is not on the field (on the field: 0, 1, 2)"),
    (goal(robot_id=16), "<= 15"),
    (goal(x_m="1.0"), "Expected `float`, got `str`"),
    (goal().replace("1.0", "NaN"), "not valid JSON"),
    (goal().replace("1.0", "1e999"), "out of range"),
    (goal(extra=1), "unknown field `extra`"),
    ('{"type":"sim","op":"explode"}', "Invalid enum value 'explode'"),
    ('{"type":"referee","command":"PENALTY"}', "Invalid enum value 'PENALTY'"),
    ('[1,2]', "Expected `object`"),
    ("x" * 5000, "at most 4096"),
])
def test_bad_actions_are_rejected_with_the_reason(text, reason):
    with pytest.raises(Rejected, match=None) as info:
        parse_action(text, CHECK)
    assert reason in str(info.value)


def test_a_goal_just_inside_the_walls_passes_and_just_outside_fails():
    edge = B.outer_extent_m()[0] - 0.09
    assert parse_action(goal(x_m=edge, y_m=0.0), CHECK).x_m == edge
    with pytest.raises(Rejected):
        parse_action(goal(x_m=math.nextafter(edge, 10.0), y_m=0.0), CHECK)


@SETTINGS
@given(st.recursive(st.none() | st.booleans() | st.floats() | st.integers() | st.text(),
                    lambda inner: st.lists(inner, max_size=4)
                    | st.dictionaries(st.sampled_from(["type", "robot_id", "x_m", "y_m",
                                                       "theta_rad", "op", "steps", "speed",
                                                       "command", "stop", "t_ns", "req", "ü"]),
                                      inner, max_size=6), max_leaves=12),
       st.sampled_from(["goal", "sim", "referee", "operator", "replay", "ü", ""]))
def test_any_json_gives_an_action_or_a_rejection_never_a_crash(value, kind):
    if isinstance(value, dict) and "type" not in value:
        value = {**value, "type": kind}
    text = json.dumps(value, allow_nan=True)
    try:
        action = parse_action(text, CHECK)
    except Rejected as exc:
        assert str(exc)
        return
    if isinstance(action, GoalAction):       # what passes is inside the field and ours
        x_wall, y_wall = B.outer_extent_m()
        assert abs(action.x_m) <= x_wall and abs(action.y_m) <= y_wall
        assert action.robot_id in CHECK.on_field
        assert all(map(math.isfinite, (action.x_m, action.y_m, action.theta_rad)))


# --- bus payloads -----------------------------------------------------------------------------


def world(t_ns: int, *robots: tuple[str, int, float, float, float]) -> WorldState:
    return WorldState(t_ns=t_ns, robots=tuple(
        RobotState(team=team, robot_id=i, x_m=x, y_m=y, theta_rad=th, vx_mps=1.0, vy_mps=0.5)
        for team, i, x, y, th in robots))


def offer(state: StreamState, name: str, key: str, msg, t: int = 0) -> bool:
    payload = msg if isinstance(msg, bytes) else codec.encode(msg)
    return state.offer(name, key, payload, 1_700_000_000_000_000_000 + t, t)


def test_a_frame_carries_what_arrived_in_the_page_s_json_shape():
    s = StreamState(team="blue", plan_points=10)
    assert offer(s, "world", KEYS.world, world(5_000_000, ("blue", 1, 1.0, 2.0, 0.5),
                                               ("yellow", 3, -1.0, 0.0, 3.0)))
    samples = tuple(PlanSample(dt_s=k * 0.1, x_m=k * 0.01, y_m=-k * 0.0104, theta_rad=0.0)
                    for k in range(31))
    assert offer(s, "plan", KEYS.plan(1), RobotPlan(t_ns=5_000_000, robot_id=1, samples=samples))
    assert offer(s, "command", KEYS.command(1), RobotCommand(t_ns=6_000_000, robot_id=1,
                                                             vx_mps=0.3, vy_mps=0.0,
                                                             omega_radps=1.0))
    assert offer(s, "wheels", KEYS.wheels(1), encode_wheels(WheelPacket(
        team="blue", robot_id=1, seq=3, host_time_ms=9, wheel_speeds_radps=(1.5, -2.0, 0.01,
                                                                              -149.99))))
    assert offer(s, "goal", KEYS.goal(1), MotionGoal(t_ns=0, robot_id=1, target=PoseGoal(
        x_m=1.0, y_m=1.0, theta_rad=0.0)))
    assert offer(s, "referee", FieldKeys().referee, GameState(t_ns=0, command=RefCommand.HALT))
    f = msgspec.json.decode(encode(s.frame(1_700_000_000_010_000_000, 10, clients=1)))
    assert f["type"] == "frame" and f["source"] == "world" and f["t_ns"] == 5_000_000
    assert f["world"]["robots"][0]["x_m"] == 1.0
    assert f["rx_wall_ms"] == 1_700_000_000_000.0 and f["data_age_ms"] == 10.0
    mm = f["plans"]["1"]
    assert len(mm) <= 2 * 10 and mm[-2:] == [300, -312]            # last sample kept, in mm
    assert f["wheels"]["1"] == [1.5, -2.0, 0.01, -149.99]
    assert f["commands"]["1"]["omega_radps"] == 1.0
    assert f["goals"]["1"]["target"]["type"] == "pose"
    assert f["game"]["command"] == 0
    assert f["timings"]["command_lead_ms"] == 1.0
    assert f["loop"] is None
    assert offer(s, "loop", KEYS.loop, LoopStats(t_ns=0, window_s=1.0, frames=3,
                                                 latency_p50_ms=12.0, robots_seen=2))
    f = msgspec.json.decode(encode(s.frame(1_700_000_000_020_000_000, 20, clients=1)))
    assert f["loop"]["latency_p50_ms"] == 12.0 and f["loop"]["robots_seen"] == 2
    bx, by = world_to_robot(1.0, 0.5, 0.5)
    assert f["body"][0] == pytest.approx([bx, by, 0.0])


def test_key_and_content_must_agree_and_bad_payloads_are_counted():
    s = StreamState(team="blue")
    cmd = RobotCommand(t_ns=0, robot_id=2, vx_mps=0.0, vy_mps=0.0, omega_radps=0.0)
    assert not offer(s, "command", KEYS.command(3), cmd)           # robot 2 on robot 3's key
    assert not offer(s, "command", KEYS.command("x"), cmd)
    assert not offer(s, "command", "smallsize/blue/planner/command/99", cmd)
    assert not offer(s, "status", KEYS.status(2), RobotStatus(
        t_ns=0, team="yellow", robot_id=2, battery_v=1.0, wheel_speeds_radps=(), halted=False,
        ball_in_dribbler=False, kicker_charged=False, watchdog_tripped=False, packet_loss=0.0,
        last_seq=0))
    assert not offer(s, "world", KEYS.world, b"\x93garbage")
    bad_crc = bytearray(encode_wheels(WheelPacket(team="blue", robot_id=2, seq=1, host_time_ms=0,
                                                  wheel_speeds_radps=(1.0, 1.0, 1.0, 1.0))))
    bad_crc[12] ^= 1
    assert not offer(s, "wheels", KEYS.wheels(2), bytes(bad_crc))
    assert s.rejected == 6 and s.received["command"] == 0
    assert offer(s, "command", KEYS.command(2), cmd)
    assert s.frame(0, 0, 1).commands == {2: cmd}


def test_wheel_setpoints_read_tagged_and_untagged_packets_alike():
    pkt = WheelPacket(team="yellow", robot_id=7, seq=9, host_time_ms=1,
                      wheel_speeds_radps=(10.0, -20.5, 0.0, 3.14))
    assert wheel_setpoints(encode_wheels(pkt)) == (10.0, -20.5, 0.0, 3.14)
    assert wheel_setpoints(encode_wheels(pkt, key=bytes(range(32)))) == (10.0, -20.5, 0.0, 3.14)
    with pytest.raises(codec.CodecError):
        wheel_setpoints(b"\x5a" * 5)


def test_per_robot_entries_expire_when_the_stack_clock_moves_on_not_while_it_stands():
    s = StreamState(team="blue")
    offer(s, "world", KEYS.world, world(1_000, ("blue", 0, 0.0, 0.0, 0.0)))
    offer(s, "command", KEYS.command(0), RobotCommand(t_ns=0, robot_id=0, vx_mps=1.0, vy_mps=0.0,
                                                      omega_radps=0.0))
    for _ in range(3):                                    # a paused sim: the clock stands still
        assert 0 in s.frame(0, 0, 1).commands
    offer(s, "world", KEYS.world, world(1_000 + STALE_NS, ("blue", 0, 0.0, 0.0, 0.0)))
    assert 0 in s.frame(0, 0, 1).commands
    offer(s, "world", KEYS.world, world(2_000 + STALE_NS, ("blue", 0, 0.0, 0.0, 0.0)))
    assert s.frame(0, 0, 1).commands == {}


def test_without_a_fresh_world_the_page_draws_the_simulator_truth():
    s = StreamState(team="blue")
    truth = SimTruth(t_ns=7, robots=(TruthRobot(team="blue", robot_id=4, x_m=1.0, y_m=2.0,
                                                theta_rad=0.1, vx_mps=0.0, vy_mps=0.0,
                                                omega_radps=0.0),),
                     ball=TruthBall(x_m=0.5, y_m=0.0, z_m=0.0, vx_mps=0.0, vy_mps=0.0))
    offer(s, "truth", FieldKeys().sim_truth, truth, t=10)
    f = s.frame(0, 20, 1)
    assert f.source == "truth" and f.world.robots[0].robot_id == 4 and f.world.ball.x_m == 0.5
    offer(s, "world", KEYS.world, world(5, ("blue", 4, 1.0, 2.0, 0.1)), t=30)
    assert s.frame(0, 40, 1).source == "world"
    assert s.frame(0, 40, 1).timings.tracker_lag_ms == pytest.approx(2e-6)
    assert s.frame(0, 40 + 5_000_000_000, 1).source == "world"    # a pause changes nothing
    late = msgspec.structs.replace(truth, t_ns=5 + WORLD_FRESH_NS + 1)   # no tracker keeps up
    offer(s, "truth", FieldKeys().sim_truth, late, t=50)
    assert s.frame(0, 60, 1).source == "truth"


def test_the_plan_view_decodes_robot_plans_by_the_same_field_names():
    for view, msg in ((PlanPath, RobotPlan), (PlanPoint, PlanSample)):
        assert set(view.__struct_fields__) <= set(msg.__struct_fields__), view
    plan = RobotPlan(t_ns=3, robot_id=2, samples=(PlanSample(dt_s=0.0, x_m=0.1234, y_m=-5.0,
                                                             theta_rad=1.0),))
    path = codec.decode(PlanPath, codec.encode(plan))
    assert plan_polyline_mm(path, 40) == (123, -5000)
    nan = msgspec.msgpack.encode({"t_ns": 3, "robot_id": 2, "samples": [
        {"dt_s": 0.0, "x_m": float("nan"), "y_m": 0.0, "theta_rad": 0.0}]})
    with pytest.raises(codec.CodecError):
        codec.decode(PlanPath, nan)


@given(st.integers(0, 300), st.integers(2, 60))
@settings(derandomize=True, max_examples=200, deadline=None)
def test_a_plan_polyline_keeps_at_most_points_and_ends_where_the_plan_ends(n, points):
    path = PlanPath(t_ns=0, robot_id=0, samples=tuple(PlanPoint(k * 0.001, -k * 0.002)
                                                      for k in range(n)))
    mm = plan_polyline_mm(path, points)
    assert len(mm) <= 2 * points and (n > points or len(mm) == 2 * n)
    if n:
        assert mm[-2:] == (n - 1, -2 * (n - 1)) and mm[:2] == (0, 0)


def test_body_velocities_rotate_each_robot_s_field_velocity_into_its_frame():
    w = world(0, ("blue", 0, 0.0, 0.0, 0.0), ("blue", 1, 0.0, 0.0, math.pi / 2),
              ("yellow", 2, 0.0, 0.0, -2.0))
    got = np.array(body_velocities(w))
    assert got[0, :2] == pytest.approx([1.0, 0.5])
    assert got[1, :2] == pytest.approx([0.5, -1.0])
    assert got[2, :2] == pytest.approx(world_to_robot(1.0, 0.5, -2.0))
    assert body_velocities(WorldState(t_ns=0)) == ()


finite = st.floats(allow_nan=False, allow_infinity=False)


@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(sorted(KINDS)),
                          st.sampled_from(["0", "15", "16", "-1", "ü", "ロボット", "3/4", ""]),
                          st.one_of(st.binary(max_size=64),
                                    st.builds(lambda x, y: codec.encode(world(
                                        0, ("blue", 1, x, y, 0.0))), finite, finite),
                                    st.builds(lambda v: codec.encode(RobotCommand(
                                        t_ns=0, robot_id=1, vx_mps=v, vy_mps=-v,
                                        omega_radps=v)), finite))),
                max_size=30))
def test_any_payload_on_any_key_leaves_a_frame_that_encodes(items):
    s = StreamState(team="blue")
    subs = subscriptions(FieldKeys(), KEYS)
    for name, tail, payload in items:
        key = subs[name].replace("*", tail) if "*" in subs[name] else subs[name] + tail
        s.offer(name, key, payload, 0, 0)
    frame = msgspec.json.decode(encode(s.frame(0, 0, 1)))
    assert frame["type"] == "frame"
    assert s.rejected + sum(s.received.values()) == len(items)


# --- the referee hook, the listening rules ---------------------------------------------------


def test_the_internal_referee_publishes_each_command_counted_and_repeats_it(loopback_port):
    ep = f"tcp/127.0.0.1:{loopback_port}"
    with Bus(BusConfig(listen=(ep,))) as bus:
        seen = bus.queue(FieldKeys().referee, GameState)
        ref = InternalReferee(bus, FieldKeys(), repeat_ns=100)
        ref.tick(0)                                           # nothing commanded: silent
        ref.command(RefCommand.HALT, t_ns=5, wall_ns=1_000)
        ref.tick(1_050)                                       # too soon to repeat
        ref.tick(1_100)
        ref.command(RefCommand.FORCE_START, t_ns=9, wall_ns=2_000)
        bus.settle()
        got = [m for _, m in seen.drain()]
    assert [(m.command, m.command_counter, m.t_ns) for m in got] == [
        (RefCommand.HALT, 0, 5), (RefCommand.HALT, 0, 5), (RefCommand.FORCE_START, 1, 9)]


def test_only_loopback_listens_without_a_token():
    assert is_loopback_host("127.0.0.1") and is_loopback_host("::1")
    assert is_loopback_host("localhost") and is_loopback_host("127.3.2.1")
    assert not is_loopback_host("0.0.0.0") and not is_loopback_host("192.168.1.20")
    assert not is_loopback_host("field-laptop.local")
    assert resolve_token(UiConfig(), {}) is None
    assert resolve_token(UiConfig(), {"SMALLSIZE_UI_TOKEN": "abc"}) == "abc"
    remote = UiConfig(host="0.0.0.0")
    drawn = resolve_token(remote, {})
    assert drawn and len(drawn) >= 20 and drawn != resolve_token(remote, {})
    with Bus(BusConfig()) as bus, pytest.raises(ConfigError, match=r"ui\.host '0\.0\.0\.0'"):
        UiServer(bus, remote, B, _shapes(), "blue", FieldKeys(), KEYS, token=None)


def _shapes():
    from ui.protocol import Shapes
    return Shapes(robot_radius_m=0.09, robot_front_cut_m=0.055, ball_radius_m=0.0215)
