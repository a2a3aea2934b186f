"""The planner's keep-in box at the field lines (``planner.obstacles.FieldKeepIn``): robots whose
goal asks to keep on the field never leave it, whatever their target, and a robot already off
the field comes back on without ever going further out; the others keep only to the walls."""

from __future__ import annotations

import numpy as np
from hypothesis import Phase, given, settings
from hypothesis import strategies as st

from control.config import RobotConfig
from core.geometry import field
from core.msgs import BallState, GameState, RefCommand, RobotState, TeamInfo, WorldState
from planner.avoid import clearance, first_collision, push_out
from planner.config import PlannerConfig
from planner.motion import GOAL_EXIT_SPEED_MPS, Goals, MotionPlanner, build_obstacles, out_of_goals
from planner.plant import KinematicPlant, simulate
from planner.play import Play, PlayConfig
from planner.play_node import goal_of
from planner.rules import robot_rules
from sim.config import BallConfig
from sim.referee import GameConfig, off_field

CFG = PlannerConfig()
ROBOT = RobotConfig()
GEO = field("B")
HX, HY = GEO.half_length_m, GEO.half_width_m
EX, EY = GEO.outer_extent_m()
TOL_M = 0.01            # the plant's tracking error: commands follow the plan a tick late


def _rules(n: int, command=RefCommand.FORCE_START):
    return robot_rules(command, "blue", range(n), 9, rules=CFG.rules, limits=CFG.limits)


def _obstacles(pose, on_field, rules=None, opp=None):
    n = len(pose)
    opp = np.zeros((0, 2)) if opp is None else opp
    return build_obstacles(CFG, GEO, -1, rules or _rules(n), pose, np.zeros((n, 3)),
                           np.ones(n, bool), opp, np.zeros((len(opp), 2)),
                           on_field=np.asarray(on_field, bool))


def _beyond(xy) -> np.ndarray:
    """How far (m) each centre (…, 2) lies beyond the field lines (≤ 0: on the field)."""
    xy = np.asarray(xy, float)
    return np.maximum(np.abs(xy[..., 0]) - HX, np.abs(xy[..., 1]) - HY)


_inside_walls = st.tuples(st.floats(-EX, EX), st.floats(-EY, EY))


@settings(max_examples=60, derandomize=True, deadline=None)
@given(goals=st.lists(_inside_walls, min_size=4, max_size=4),
       on=st.lists(st.booleans(), min_size=4, max_size=4))
def test_a_goal_off_the_field_is_moved_onto_it_only_for_robots_kept_on_it(goals, on):
    own = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [-1.0, 1.0, 0.0], [1.0, 1.0, 0.0]])
    obs = _obstacles(own, on)
    goals = np.array(goals)
    out = push_out(goals, np.arange(4), obs, extra_m=0.01)
    on = np.array(on)
    assert np.all(_beyond(out[on]) <= CFG.avoid.field_overhang_m - 0.01 + 1e-9)
    assert not any(off_field(x, y, GEO, ROBOT.radius_m, 0.0) for x, y in out[on])
    assert np.all(clearance(out, np.arange(4), obs, resting_only=True) >= 0.005)
    # robots not kept on the field may stand between the lines and the walls
    free = ~on & (clearance(goals, np.arange(4), obs) >= 0.01)
    assert np.allclose(out[free], goals[free])


def test_off_the_field_is_the_body_wholly_beyond_a_line_outside_the_substitution_area():
    r, sub = ROBOT.radius_m, GameConfig().substitution_half_width_m
    assert not off_field(HX + r - 0.001, 0.7, GEO, r, sub)               # touching the line
    assert off_field(HX + r + 0.001, 0.7, GEO, r, sub)
    assert off_field(2.0, -(HY + r + 0.01), GEO, r, sub)
    assert not off_field(sub - 0.01, -(HY + r + 0.01), GEO, r, sub)     # substitution area
    assert off_field(sub + 0.01, -(HY + r + 0.01), GEO, r, sub)


def test_only_the_robots_kept_on_the_field_collide_with_its_lines():
    """A plan from the field out over the touch line collides for a robot kept on the field
    (at the sample where its centre passes the line), not for one that is not."""
    t = np.arange(0.0, 1.0, 0.05)
    path = np.column_stack([np.zeros_like(t), HY - 0.11 + 0.25 * t])       # 0.13 m out
    obs = _obstacles(np.zeros((2, 3)), [True, False])
    hit = first_collision(np.stack([path, path]), t, np.array([0, 1]), obs)
    assert hit[0] == t[np.argmax(path[:, 1] > HY + CFG.avoid.field_overhang_m)]
    assert hit[1] == np.inf


def _drive(start, goal, ticks, on_field=True, command=RefCommand.FORCE_START, opp=None):
    """Closed loop of one robot on the kinematic plant; its true centres (T, 2)."""
    planner = MotionPlanner(CFG, {0: ROBOT})
    plant = KinematicPlant(np.atleast_2d([*start, 0.0]), tau_s=CFG.feedback.actuator_tau_s,
                           dt_s=0.005)
    rules = _rules(1, command)
    opp = np.zeros((0, 2)) if opp is None else np.atleast_2d(opp)

    def obstacles(t_ns, pose, vel):
        return build_obstacles(CFG, GEO, -1, rules, pose, vel, np.ones(1, bool), opp,
                               np.zeros((len(opp), 2)), on_field=[on_field])

    log = simulate(planner, plant, ticks, Goals.poses(np.array([[*goal, 0.0]])), rules,
                   obstacles)
    return log["pose"][:, 0, :2]


_on_field = st.tuples(st.floats(-HX + 0.3, HX - 0.3), st.floats(-HY + 0.3, HY - 0.3))


@settings(max_examples=6, derandomize=True, deadline=None, phases=(Phase.generate,))
@given(start=_on_field, goal=_inside_walls)
def test_a_robot_kept_on_the_field_stays_on_it_whatever_its_target(start, goal):
    """From rest anywhere on the field to any target inside the walls (behind a goal line,
    beside a goal, in a corner): at full speed, the centre never passes a line."""
    xy = _drive(start, goal, 200)
    assert _beyond(xy).max() <= CFG.avoid.field_overhang_m + TOL_M
    target = np.clip(goal, [-HX, -HY], [HX, HY])
    if (np.hypot(*(target - start)) < 2.5 and not GEO.in_defense_area(*target, 1, 0.3)
            and not GEO.in_defense_area(*target, -1, 0.3)):
        assert np.hypot(*(xy[-1] - target)) < 0.15                   # got there (or to the line)


def test_without_the_flag_the_robot_drives_past_the_line():
    xy = _drive((0.0, HY - 0.5), (0.0, EY - 0.15), 100, on_field=False)
    assert _beyond(xy[-1]) > 0.05


_off_field = st.tuples(st.booleans(), st.floats(-1.0, 1.0), st.sampled_from([-1.0, 1.0]),
                       st.floats(0.02, 0.13))


def _off_point(spec):
    """Between the field lines and the walls: beyond a touch line (``touch``) or a goal line,
    ``out`` m past it, at fraction ``along`` of the line (short of the corners and goals)."""
    touch, along, side, out = spec
    if touch:
        return np.array([along * (HX - 0.3), side * (HY + out)])
    y = np.sign(along) * (GEO.goal_width_m / 2 + 0.2 + abs(along) * (HY - GEO.goal_width_m / 2
                                                                       - 0.5))
    return np.array([side * (HX + out), y])


@settings(max_examples=6, derandomize=True, deadline=None, phases=(Phase.generate,))
@given(spec=_off_field, goal=_inside_walls)
def test_a_robot_off_the_field_comes_back_on_and_never_goes_further_out(spec, goal):
    start = _off_point(spec)
    xy = _drive(start, goal, 150)
    out = _beyond(xy)
    assert np.all(np.diff(np.maximum(out, 0.0)) <= 1e-3)                 # never further out
    assert out[-1] <= CFG.avoid.field_overhang_m + TOL_M                  # back on the field


def test_a_robot_behind_the_goal_comes_round_it_onto_the_field():
    start = (HX + GEO.goal_depth_m + GEO.goal_wall_thickness_m + ROBOT.radius_m + 0.04, 0.0)
    xy = _drive(start, (HX + 0.2, 0.0), 200)
    assert _beyond(xy[-1]) <= CFG.avoid.field_overhang_m + TOL_M
    assert np.all(np.diff(np.maximum(_beyond(xy), 0.0)) <= 1e-3)


def test_an_opponent_at_the_line_is_gone_round_on_the_field():
    """A robot running along the touch line round an opponent standing on it passes on the
    field side, not outside."""
    xy = _drive((-2.0, HY - 0.1), (2.0, HY - 0.1), 300, opp=(0.0, HY - 0.05))
    assert _beyond(xy).max() <= CFG.avoid.field_overhang_m + TOL_M
    assert np.hypot(*(xy[-1] - (2.0, HY - 0.1))) < 0.02


def _play_tick(game, ball):
    p = Play(PlayConfig(), "blue", dict.fromkeys(range(6), ROBOT), GEO, BallConfig().radius_m)
    ours = [(-1.0 - 0.4 * k, 0.5 * k - 1.2) for k in range(6)]
    world = WorldState(t_ns=0, ball=BallState(x_m=ball[0], y_m=ball[1]), robots=tuple(
        RobotState(team="blue", robot_id=k, x_m=x, y_m=y, theta_rad=0.0)
        for k, (x, y) in enumerate(ours)))
    out = p.tick(0, world, game)
    return p, {rid: goal_of(rid, a, 0) for rid, a in out.items()}


def test_the_play_layer_keeps_every_robot_on_the_field_but_the_parked_and_a_placer_fetching():
    p, goals = _play_tick(GameState(t_ns=0, command=RefCommand.FORCE_START, command_counter=1,
                                    goalkeeper_blue=5, blue=TeamInfo(max_allowed_bots=4)),
                          (1.0, 0.0))
    parked = {rid for rid, role in p.roles.items() if role == "parked"}
    assert parked and len(goals) == 6
    assert all(g.keep_on_field == (rid not in parked) for rid, g in goals.items())
    p, goals = _play_tick(GameState(t_ns=0, command=RefCommand.BALL_PLACEMENT_BLUE,
                                    command_counter=1, designated_x_m=-1.0,
                                    designated_y_m=1.0), (-2.0, -HY - 0.1))
    placer = {rid for rid, role in p.roles.items() if role == "placer"}
    assert len(placer) == 1
    assert all(g.keep_on_field == (rid not in placer) for rid, g in goals.items())
    p, goals = _play_tick(GameState(t_ns=0, command=RefCommand.BALL_PLACEMENT_BLUE,
                                    command_counter=1, designated_x_m=-1.0,
                                    designated_y_m=1.0), (-2.0, -HY + 0.3))
    assert "placer" in p.roles.values()
    assert all(g.keep_on_field for g in goals.values())      # the ball on the field: all on it


def test_a_robot_inside_its_goal_backs_out_through_the_mouth_not_through_a_side_wall():
    """Pushed into our goal beside a side wall with a target beyond the wall's line: the goal
    is one box to the avoider, so its shortest way out was through the wall (self-play: 7 s
    pressed against it, then wholly off the field); ``out_of_goals`` sends it out through the
    mouth first, never nearer a wall than its radius, and leaves the others' goals alone."""
    hw, r = GEO.goal_width_m / 2, ROBOT.radius_m
    start = np.array([[-HX - 0.07, -hw + r + 0.005, 0.0], [0.0, 0.0, 0.0]])
    goals = Goals.poses(np.array([[-HX + 0.43, -1.17, 0.0], [1.0, 1.0, 0.0]]))
    out = out_of_goals(goals, start, np.ones(2, bool), GEO, np.full(2, r), 0.05)
    assert out.pose[0, 0] == -HX + r + 0.05 and abs(out.pose[0, 1]) <= hw - r
    assert not out.avoid[0] and out.max_speed_mps[0] <= GOAL_EXIT_SPEED_MPS
    assert np.array_equal(out.pose[1], goals.pose[1]) and out.avoid[1]
    assert out_of_goals(Goals.poses(start), start[[1, 1]], np.ones(2, bool), GEO,
                        np.full(2, r), 0.05).pose is not None
    planner = MotionPlanner(CFG, {0: ROBOT})
    plant = KinematicPlant(start[:1].copy(), tau_s=CFG.feedback.actuator_tau_s, dt_s=0.005)
    rules = _rules(1)
    exit_goal = Goals(out.mode[:1], out.pose[:1], out.refs[:1], out.avoid[:1],
                      out.max_speed_mps[:1])
    log = simulate(planner, plant, 100, exit_goal, rules,
                   lambda t, pose, vel: build_obstacles(CFG, GEO, -1, rules, pose, vel,
                                                        np.ones(1, bool), np.zeros((0, 2)),
                                                        np.zeros((0, 2)), on_field=[True]))
    xy = log["pose"][:, 0, :2]
    assert np.all(np.abs(xy[:, 1]) <= hw - r + TOL_M)              # clear of the side walls
    assert xy[-1, 0] > -HX + r                                      # out through the mouth
    # without it, the avoider's way out of the goal box is through the side wall
    plain = MotionPlanner(CFG, {0: ROBOT})
    plant = KinematicPlant(start[:1].copy(), tau_s=CFG.feedback.actuator_tau_s, dt_s=0.005)
    log = simulate(plain, plant, 100, Goals.poses(goals.pose[:1]), rules,
                   lambda t, pose, vel: build_obstacles(CFG, GEO, -1, rules, pose, vel,
                                                        np.ones(1, bool), np.zeros((0, 2)),
                                                        np.zeros((0, 2)), on_field=[True]))
    assert np.abs(log["pose"][:, 0, 1]).max() > hw - r + TOL_M
