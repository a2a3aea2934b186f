"""The planner node on a bus: per-robot robot configs (a mixed team), the operator's stop, the
published plans and latency, degenerate goals, and a fuzz of everything it listens to."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from control.config import RobotConfig
from control.kinematics import WheelLayout, saturate
from core.bus import Bus
from core.clock import NS_PER_S
from core.codec import encode
from core.geometry import field
from core.keys import FieldKeys, TeamKeys, key_id
from core.msgs import (
    CircleGoal,
    CommandLatency,
    GameState,
    LineGoal,
    MotionGoal,
    OperatorCommand,
    PoseGoal,
    RefCommand,
    RobotCommand,
    RobotPlan,
    RobotState,
    StopGoal,
    WaypointsGoal,
    WorldState,
)
from core.packet import decode_wheels
from planner.config import PlannerConfig
from planner.motion import Goals, MotionPlanner
from planner.node import PlannerNode
from planner.plant import KinematicPlant, simulate
from planner.rules import robot_rules
from radio.node import RadioNode

CFG = PlannerConfig()
GEO = field("B")
TICK_NS = round(CFG.tick_s * NS_PER_S)
#: a three-wheeled robot with smaller, slower wheels beside the default four-wheeled one
TRIKE = RobotConfig(wheel_angles_deg=(0.0, 120.0, 240.0), wheel_distance_m=0.07,
                    wheel_radius_m=0.025, max_wheel_speed_radps=90.0)
MIXED = {0: RobotConfig(), 1: TRIKE}


def _layouts(robots):
    return [WheelLayout.from_config(robots[i]) for i in sorted(robots)]


# --- a mixed team --------------------------------------------------------------------------

@pytest.mark.parametrize("seed", range(3))
def test_a_mixed_team_is_planned_within_each_robots_own_wheels(seed):
    rng = np.random.default_rng(seed)
    planner = MotionPlanner(CFG, MIXED)
    layouts = _layouts(MIXED)
    pose = np.column_stack([rng.uniform(-2, 2, (2, 2)), rng.uniform(-np.pi, np.pi, 2)])
    goal = np.column_stack([-pose[:, :2], rng.uniform(-np.pi, np.pi, 2)])
    rules = robot_rules(RefCommand.FORCE_START, "blue", [0, 1], 9, rules=CFG.rules,
                        limits=CFG.limits)
    body0 = np.array([[2.0, 0.5, 8.0], [1.5, -0.5, -6.0]])
    plant = KinematicPlant(pose, tau_s=CFG.feedback.actuator_tau_s, dt_s=0.002, body=body0)
    log = simulate(planner, plant, 60, Goals.poses(goal, avoid=False), rules)
    for i, lay in enumerate(layouts):
        peak = np.abs(lay.wheel_speeds(log["body"][:, i])).max()
        assert peak <= lay.max_wheel_speed_radps * (1 + 1e-9)
        assert peak > 0.6 * lay.max_wheel_speed_radps               # it drives hard
    # the trike's slower wheels cap its speed below the default robot's
    assert planner.speed_max_mps[1] < planner.speed_max_mps[0]


def test_the_radio_sends_each_robot_of_a_mixed_team_its_own_wheel_speeds():
    bus = Bus()
    keys = TeamKeys("blue")
    try:
        node = RadioNode(bus, "blue", MIXED, team_keys=keys)
        wheels = bus.queue(keys.wheels("*"))
        body = np.array([[1.2, -0.4, 5.0], [2.5, 1.0, -9.0]])
        for rid, (vx, vy, om) in enumerate(body.tolist()):
            bus.publish(keys.command(rid), RobotCommand(t_ns=0, robot_id=rid, vx_mps=vx,
                                                        vy_mps=vy, omega_radps=om))
        bus.settle()
        node.tick(0)
        bus.settle()
        got = {key_id(k): decode_wheels(d).wheel_speeds_radps for k, d in wheels.drain()}
        for rid, lay in enumerate(_layouts(MIXED)):
            want = lay.wheel_speeds(saturate(body[rid], lay.jacobian, lay.max_wheel_speed_radps))
            np.testing.assert_allclose(got[rid][:lay.n_wheels], want, atol=0.006)
            assert np.all(np.asarray(got[rid][lay.n_wheels:]) == 0.0)
        assert np.abs(got[1]).max() == pytest.approx(TRIKE.max_wheel_speed_radps, abs=0.01)
    finally:
        bus.close()


# --- the node in a kinematic loop ----------------------------------------------------------

class Loop:
    """Planner nodes of one or two teams on one bus, each driving a kinematic plant."""

    def __init__(self, teams=("blue",), ids=(0, 1), cfg=CFG) -> None:
        self.bus = Bus()
        self.t = 0
        self.teams = {}
        for k, team in enumerate(teams):
            keys = TeamKeys(team)
            start = np.array([[-1.0 + k, -1.0 + 0.5 * i, 0.0] for i in range(len(ids))])
            node = PlannerNode(self.bus, cfg, dict.fromkeys(ids, RobotConfig()), team, GEO,
                               team_keys=keys)
            plant = KinematicPlant(start, tau_s=cfg.feedback.actuator_tau_s, cmd_delay_s=0.01,
                                   vision_delay_s=0.04, dt_s=0.002)
            commands = self.bus.latest(keys.command("*"), RobotCommand)
            self.teams[team] = (keys, node, plant, commands, list(ids))

    def reset_plant(self, team) -> KinematicPlant:
        """A new plant at rest at the start poses for ``team``."""
        keys, node, plant, commands, ids = self.teams[team]
        new = KinematicPlant(plant.observe()[1] * 0 + [[-1.0, -1.0 + 0.5 * i, 0.0]
                                                       for i in range(len(ids))],
                             tau_s=plant.tau_s, cmd_delay_s=0.01, vision_delay_s=0.04,
                             dt_s=0.002, t0_ns=self.t)
        self.teams[team] = (keys, node, new, commands, ids)
        return new

    def goal(self, team, rid, target, **kw) -> None:
        keys = self.teams[team][0]
        self.bus.publish(keys.goal(rid), MotionGoal(t_ns=self.t, robot_id=rid, target=target,
                                                    **kw))

    def run(self, ticks: int) -> dict[str, list[np.ndarray]]:
        """Ticks of every team; the body command each robot got per tick."""
        out = {team: [] for team in self.teams}
        for _ in range(ticks):
            for team, (keys, _, plant, _, ids) in self.teams.items():
                t_state, pose, vel = plant.observe()
                others = [r for other, (_, _, p, _, oids) in self.teams.items() if other != team
                          for r in _states(other, oids, *p.observe()[1:])]
                self.bus.publish(keys.world, WorldState(
                    t_ns=t_state, robots=(*_states(team, ids, pose, vel), *others)))
            self.bus.settle()
            for _, node, _, _, _ in self.teams.values():
                node.tick(self.t)
            self.bus.settle()
            for team, (_, _, plant, commands, ids) in self.teams.items():
                got = commands.take()
                body = np.zeros((len(ids), 3))
                for key, cmd in got.items():
                    body[ids.index(key_id(key))] = (cmd.vx_mps, cmd.vy_mps, cmd.omega_radps)
                plant.send(self.t, body)
                out[team].append(body)
            self.t += TICK_NS
            for _, _, plant, _, _ in self.teams.values():
                plant.run_until(self.t)
        return {team: np.array(v) for team, v in out.items()}

    def close(self) -> None:
        self.bus.close()


def _states(team, ids, pose, vel):
    return [RobotState(team=team, robot_id=rid, x_m=float(pose[i, 0]), y_m=float(pose[i, 1]),
                       theta_rad=float(pose[i, 2]), vx_mps=float(vel[i, 0]),
                       vy_mps=float(vel[i, 1]), omega_radps=float(vel[i, 2]))
            for i, rid in enumerate(ids)]


@pytest.fixture
def loop():
    lp = Loop(teams=("blue", "yellow"))
    yield lp
    lp.close()


def test_operator_stop_brakes_our_team_to_rest_until_resume_and_leaves_the_other(loop):
    loop.goal("blue", 0, PoseGoal(x_m=2.5, y_m=1.0, theta_rad=1.0))
    loop.goal("blue", 1, PoseGoal(x_m=2.5, y_m=-1.5, theta_rad=0.0))
    loop.goal("yellow", 0, PoseGoal(x_m=-2.5, y_m=2.0, theta_rad=0.0))
    loop.goal("yellow", 1, PoseGoal(x_m=-2.5, y_m=-2.0, theta_rad=0.0))
    loop.run(60)
    blue_plant, yellow_plant = loop.teams["blue"][2], loop.teams["yellow"][2]
    assert np.hypot(*blue_plant.field_velocity()[:, :2].T).min() > 0.5       # driving fast
    loop.bus.publish(TeamKeys("blue").operator, OperatorCommand(t_ns=loop.t, stop=True))
    yellow_before = yellow_plant.pose.copy()
    stopped = loop.run(120)
    assert np.all(stopped["blue"][-40:] == 0.0)                  # at rest, exactly zero commands
    assert np.abs(blue_plant.field_velocity()).max() < 1e-3
    assert np.abs(stopped["yellow"][:40]).max() > 0.5            # the yellow team kept driving
    assert np.hypot(*(yellow_plant.pose[:, :2] - yellow_before[:, :2]).T).max() > 0.3
    held = blue_plant.pose.copy()
    loop.bus.publish(TeamKeys("blue").operator, OperatorCommand(t_ns=loop.t, stop=False))
    loop.run(300)
    goals = np.array([[2.5, 1.0], [2.5, -1.5]])
    assert np.hypot(*(blue_plant.pose[:, :2] - goals).T).max() < 0.01       # resumed, arrived
    assert np.hypot(*(held[:, :2] - goals).T).min() > 0.3


def test_the_node_follows_a_new_goal_at_once_and_the_referee_from_then_on(loop):
    """What the node keeps from tick to tick (the goal arrays, the rules) follows a new goal in
    the very next tick and a referee command from its arrival on: the same run with and
    without a STOP, side by side."""
    stopped = Loop(teams=("blue", "yellow"))
    try:
        for lp in (loop, stopped):
            lp.goal("blue", 0, PoseGoal(x_m=4.0, y_m=-2.5, theta_rad=0.0))
            lp.goal("blue", 1, PoseGoal(x_m=4.0, y_m=2.3, theta_rad=0.0))
            lp.run(120)
        stopped.bus.publish(FieldKeys().referee,
                            GameState(t_ns=stopped.t, command=RefCommand.STOP))
        free, stop = loop.run(150)["blue"], stopped.run(150)["blue"]
        assert np.hypot(free[:, :, 0], free[:, :, 1]).max() > 1.6
        # STOP's 1.5 m/s (+ feedback) once braked (the rules give 2 s)
        assert np.hypot(stop[-50:, :, 0], stop[-50:, :, 1]).max() < 1.55
    finally:
        stopped.close()
    loop.goal("blue", 0, PoseGoal(x_m=-2.0, y_m=2.0, theta_rad=1.0))
    loop.run(1)
    node = loop.teams["blue"][1]
    _, poses = node.motion.planned_poses(node.last.t_eff_ns, 4)
    np.testing.assert_allclose(poses[0, -1], [-2.0, 2.0, 1.0], atol=1e-6)   # the new goal
    np.testing.assert_allclose(poses[1, -1, :2], [4.0, 2.3], atol=1e-6)     # the kept one


def test_plans_are_published_at_the_plan_rate_and_end_at_the_goal(loop):
    plans = loop.bus.queue(TeamKeys("blue").plan("*"), RobotPlan)
    loop.goal("blue", 0, PoseGoal(x_m=0.5, y_m=0.2, theta_rad=0.5))
    loop.run(50)                                                   # 0.5 s
    got = [p for _, p in plans.drain() if p.robot_id == 0]
    assert 4 <= len(got) <= 6
    last = got[-1]
    assert len(last.samples) == CFG.plan_samples
    end = last.samples[-1]
    assert math.hypot(end.x_m - 0.5, end.y_m - 0.2) < 0.01 and abs(end.theta_rad - 0.5) < 0.01
    dts = [s.dt_s for s in last.samples]
    assert dts[0] == 0.0 and np.all(np.diff(dts) > 0)           # from now to the plan's end
    node = loop.teams["blue"][1]
    since_s = (node.last.t_eff_ns - last.t_ns) / NS_PER_S
    assert dts[-1] - since_s == pytest.approx(float(node.last.eta_s[0]), abs=0.02)


def test_plans_left_by_a_tick_go_out_with_publish_plans_after_the_commands(loop):
    """``tick(t, plans=False)`` (a lock-step stack: plans after the radio's packets) sends the
    commands and no plan; ``publish_plans`` then sends that tick's plans, once."""
    keys = TeamKeys("blue")
    node = loop.teams["blue"][1]
    plans = loop.bus.queue(keys.plan("*"), RobotPlan)
    commands = loop.bus.queue(keys.command("*"), RobotCommand)
    loop.goal("blue", 0, PoseGoal(x_m=0.5, y_m=0.2, theta_rad=0.5))
    loop.run(1)                                       # a world state on the bus
    plans.drain()
    commands.drain()
    node.tick(loop.t, plans=False)
    loop.bus.settle()
    assert [c.robot_id for _, c in commands.drain()] == [0]
    assert plans.drain() == []
    node._next_plan_ns = None                         # due now, whatever the last plan time
    node.publish_plans(loop.t)
    loop.bus.settle()
    sent = [p for _, p in plans.drain()]
    assert [p.robot_id for p in sent] == [0] and sent[0].t_ns == node.last.t_eff_ns
    node.publish_plans(loop.t)                        # nothing left to send
    loop.bus.settle()
    assert plans.drain() == []


def test_the_measured_latency_replaces_the_prior_and_absurd_ones_are_clamped(loop):
    node = loop.teams["blue"][1]
    loop.goal("blue", 0, PoseGoal(x_m=0.5, y_m=0.2, theta_rad=0.5))
    loop.run(2)
    assert node.command_latency_s == CFG.latency.radio_latency_s
    keys = TeamKeys("blue")
    loop.bus.publish(keys.latency, CommandLatency(t_ns=loop.t, one_way_s=0.017,
                                                  round_trip_s=0.034))
    loop.run(2)
    assert node.command_latency_s == pytest.approx(0.017)
    assert node.last.t_eff_ns == loop.t - TICK_NS + round(0.017 * NS_PER_S)
    loop.bus.publish(keys.latency, CommandLatency(t_ns=loop.t, one_way_s=1.7e308,
                                                  round_trip_s=1.7e308))
    loop.run(2)
    assert node.command_latency_s == CFG.latency.max_radio_latency_s
    assert node.rejects.counts["latency"] >= 1


DEGENERATE = [
    LineGoal(x0_m=0.3, y0_m=0.4, x1_m=0.3, y1_m=0.4, theta_rad=0.0, speed_mps=1.0),
    WaypointsGoal(points_m=((0.3, 0.4),), theta_rad=0.0, speed_mps=1.0),
    WaypointsGoal(points_m=((0.3, 0.4), (0.3, 0.4), (0.3, 0.4)), theta_rad=0.0, speed_mps=1.0),
    WaypointsGoal(points_m=(), theta_rad=0.0, speed_mps=1.0),
    CircleGoal(cx_m=0.0, cy_m=0.0, radius_m=1e-300, speed_mps=1.0, theta_rad=0.0),
    CircleGoal(cx_m=0.0, cy_m=0.0, radius_m=0.5, speed_mps=1.0, theta_rad=0.0, laps=1e300),
    LineGoal(x0_m=0.0, y0_m=0.0, x1_m=1.0, y1_m=0.0, theta_rad=0.0, speed_mps=1e-300),
    PoseGoal(x_m=1.7e308, y_m=-1.7e308, theta_rad=1.7e308),
    PoseGoal(x_m=0.3, y_m=0.4, theta_rad=1e300),
]


def test_degenerate_goals_that_decode_fine_do_not_crash_the_planner(loop):
    """Each goal in turn (robot 1 with a speed limit of 1e-300 m/s meanwhile), then a valid one
    is followed."""
    node = loop.teams["blue"][1]
    loop.goal("blue", 1, PoseGoal(x_m=0.8, y_m=-0.8, theta_rad=0.0), max_speed_mps=1e-300)
    for target in DEGENERATE:
        loop.goal("blue", 0, target)
        loop.run(8)
        assert node.tick_errors == 0, target
        assert node.last is not None and np.isfinite(node.last.body).all()
    assert node.rejects.total >= 4                   # the impossible ones are counted
    loop.goal("blue", 0, PoseGoal(x_m=-0.5, y_m=0.5, theta_rad=0.0))
    loop.run(200)
    assert np.hypot(*(loop.teams["blue"][2].pose[0, :2] - [-0.5, 0.5])) < 0.01
    assert node.tick_errors == 0


# --- fuzz ------------------------------------------------------------------------------------

_FLOAT = st.one_of(st.floats(allow_nan=False, allow_infinity=False),
                   st.sampled_from([0.0, -0.0, 1e-300, -1e-300, 1.7e308, -1.7e308, 5e-324]),
                   st.floats(-10, 10))
_POS = st.floats(min_value=5e-324, max_value=1.7e308) | st.sampled_from([1e-300, 1.7e308])
_TARGETS = st.one_of(
    st.builds(PoseGoal, x_m=_FLOAT, y_m=_FLOAT, theta_rad=_FLOAT),
    st.builds(LineGoal, x0_m=_FLOAT, y0_m=_FLOAT, x1_m=_FLOAT, y1_m=_FLOAT, theta_rad=_FLOAT,
              speed_mps=_POS),
    st.builds(CircleGoal, cx_m=_FLOAT, cy_m=_FLOAT, radius_m=_POS, speed_mps=_POS,
              theta_rad=_FLOAT, ccw=st.booleans(), laps=_POS),
    st.builds(WaypointsGoal, points_m=st.lists(st.tuples(_FLOAT, _FLOAT), max_size=4).map(tuple),
              theta_rad=_FLOAT, speed_mps=_POS),
    st.just(StopGoal()))
_IDS = st.integers(0, 15)
_KEY_TAILS = st.one_of(_IDS.map(str), st.sampled_from(["²", "٣", "一", "x", "-1", "99"]),
                       st.text(st.characters(blacklist_characters="/*$?#",
                                             blacklist_categories=("Cs",)),
                               min_size=1, max_size=4))
_ROBOT = st.builds(RobotState, team=st.sampled_from(["blue", "yellow"]), robot_id=_IDS,
                   x_m=_FLOAT, y_m=_FLOAT, theta_rad=_FLOAT, vx_mps=_FLOAT, vy_mps=_FLOAT,
                   omega_radps=_FLOAT)
_T_NS = st.integers(-2**63, 2**63 - 1) | st.integers(-10**9, 10**9)


def _message(draw):
    """(key kind, key tail, payload bytes) of one fuzz message."""
    kind = draw(st.sampled_from(["goal", "world", "referee", "latency", "operator", "junk"]))
    if kind == "goal":
        rid = draw(_IDS)
        msg = MotionGoal(t_ns=draw(_T_NS), robot_id=rid, target=draw(_TARGETS),
                         avoid_ball=draw(st.booleans()),
                         max_speed_mps=draw(st.none() | _POS))
        return kind, draw(st.just(str(rid)) | _KEY_TAILS), encode(msg)
    if kind == "world":
        return kind, "", encode(WorldState(t_ns=draw(_T_NS), robots=tuple(draw(
            st.lists(_ROBOT, max_size=6)))))
    if kind == "referee":
        return kind, "", encode(GameState(
            t_ns=draw(_T_NS), command=draw(st.sampled_from(list(RefCommand))),
            designated_x_m=draw(st.none() | _FLOAT), designated_y_m=draw(st.none() | _FLOAT),
            blue_on_positive_half=draw(st.booleans()), goalkeeper_blue=draw(_IDS)))
    if kind == "latency":
        return kind, "", encode(CommandLatency(t_ns=draw(_T_NS), one_way_s=abs(draw(_FLOAT)),
                                               round_trip_s=abs(draw(_FLOAT))))
    if kind == "operator":
        return kind, "", encode(OperatorCommand(t_ns=draw(_T_NS), stop=draw(st.booleans())))
    return draw(st.sampled_from(["goal", "world", "referee", "latency", "operator"])), draw(
        _KEY_TAILS), draw(st.binary(max_size=40))


_MESSAGES = st.lists(st.composite(_message)(), min_size=1, max_size=12)


def test_fuzz_every_message_and_key_the_planner_listens_to():
    """Goals (every target type, any key tail), world states, referee, latency, operator and
    junk bytes, extreme finite floats and non-ASCII keys: the node survives every message and
    still follows a valid goal afterwards."""
    lp = Loop(ids=(0, 1))
    keys = TeamKeys("blue")
    node = lp.teams["blue"][1]
    where = {"world": keys.world, "referee": FieldKeys().referee, "latency": keys.latency,
             "operator": keys.operator}

    @settings(derandomize=True, max_examples=80, deadline=None,
              suppress_health_check=[HealthCheck.too_slow])
    @given(_MESSAGES)
    def feed(messages):
        for kind, tail, payload in messages:
            key = f"{keys.prefix}/planner/goal/{tail}" if kind == "goal" else where[kind]
            lp.bus.put(key, payload)
            lp.bus.settle()
            node.tick(lp.t)                     # the fuzzed inputs, as they stand
            lp.t += TICK_NS
        assert node.tick_errors == 0

    try:
        feed()
        lp.bus.publish(keys.operator, OperatorCommand(t_ns=lp.t, stop=False))
        lp.bus.publish(FieldKeys().referee, GameState(t_ns=lp.t, command=RefCommand.FORCE_START))
        lp.bus.publish(keys.latency, CommandLatency(t_ns=lp.t, one_way_s=0.01,
                                                    round_trip_s=0.02))
        plant = lp.reset_plant("blue")
        goal = plant.pose[0, :2] + [0.3, 0.1]
        lp.goal("blue", 0, PoseGoal(x_m=float(goal[0]), y_m=float(goal[1]), theta_rad=0.0))
        lp.goal("blue", 1, StopGoal())
        lp.run(120)
        assert node.tick_errors == 0
        assert np.hypot(*(plant.pose[0, :2] - goal)) < 0.01
        assert node.rejects.total > 0                # the fuzz did reach the checks
    finally:
        lp.close()


def test_the_world_pass_wraps_a_heading_beyond_pi_and_counts_states_beyond_the_limits():
    """``_robot_arrays``: ours by row (an id we do not field left out), theirs in world order,
    a θ beyond π wrapped bit for bit, a robot beyond ``MAX_*`` counted and left out."""
    with Bus() as bus:
        node = PlannerNode(bus, CFG, {3: RobotConfig(), 5: RobotConfig()}, "blue", GEO)
        theta = 3.5
        world = WorldState(t_ns=0, robots=(
            RobotState(team="yellow", robot_id=1, x_m=1.0, y_m=2.0, theta_rad=0.1, vx_mps=0.5),
            RobotState(team="blue", robot_id=5, x_m=-1.0, y_m=0.5, theta_rad=theta,
                       omega_radps=2.0),
            RobotState(team="blue", robot_id=9, x_m=0.0, y_m=0.0, theta_rad=0.0),
            RobotState(team="yellow", robot_id=2, x_m=500.0, y_m=0.0, theta_rad=0.0),
            RobotState(team="blue", robot_id=3, x_m=0.25, y_m=-0.5, theta_rad=-0.2,
                       vy_mps=1.5)))
        pose, vel, seen, opp_xy, opp_vel = node._robot_arrays(world)
        assert seen.tolist() == [True, True]
        wrapped = math.remainder(theta, 2 * math.pi)
        assert pose.tolist() == [[0.25, -0.5, -0.2], [-1.0, 0.5, wrapped]]
        assert vel.tolist() == [[0.0, 1.5, 0.0], [0.0, 0.0, 2.0]]
        assert opp_xy.tolist() == [[1.0, 2.0]] and opp_vel.tolist() == [[0.5, 0.0]]
        assert node.rejects.counts == {"robot state": 1}
        pose, vel, seen, opp_xy, _ = node._robot_arrays(WorldState(t_ns=0, robots=(
            RobotState(team="yellow", robot_id=1, x_m=1.0, y_m=2.0, theta_rad=0.1),)))
        assert seen.tolist() == [False, False] and opp_xy.tolist() == [[1.0, 2.0]]
