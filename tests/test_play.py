"""The play layer and the internal referee as pure code: the game phase from referee commands,
roles and their stability, the keeper's place, HALT, robots sent off when ``max_allowed_bots``
drops, sides from ``blue_on_positive_half``, a field that is not the rule book's; the referee's
goals, ball out, fouls and restarts; both nodes fuzzed on the bus."""

from __future__ import annotations

import itertools
import math

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support import free_port

from control.config import RobotConfig
from core import codec
from core.bus import Bus, BusConfig
from core.geometry import angle_diff, field
from core.keys import FieldKeys, TeamKeys
from core.msgs import (
    BallState,
    GameState,
    MotionGoal,
    RefCommand,
    RobotState,
    SimTruth,
    StopGoal,
    TeamInfo,
    TruthBall,
    TruthRobot,
    WorldState,
)
from core.patterns import MAX_BALL_SPEED_MPS
from planner import roles, skills
from planner.game import GameTracker, Situation
from planner.play import Play, PlayConfig, _segment_clearance
from planner.play_node import PlayNode
from sim.config import BallConfig
from sim.referee import GameConfig, GameReferee
from sim.referee_node import RefereeNode

G = field("B")
ROBOT = RobotConfig()
BALL_R = BallConfig().radius_m
IDS = (0, 1, 2, 3, 4, 5)
S = 1_000_000_000


def world(ball=(0.0, 0.0), ours=None, theirs=(), team="blue", t_ns=0) -> WorldState:
    ours = ours if ours is not None else [(-1.0 - 0.4 * k, 0.5 * k - 1.2) for k in IDS]
    other = "yellow" if team == "blue" else "blue"
    robots = [RobotState(team=team, robot_id=k, x_m=x, y_m=y, theta_rad=0.0)
              for k, (x, y) in enumerate(ours)]
    robots += [RobotState(team=other, robot_id=k, x_m=x, y_m=y, theta_rad=math.pi)
               for k, (x, y) in enumerate(theirs)]
    return WorldState(t_ns=t_ns, robots=tuple(robots), ball=BallState(x_m=ball[0], y_m=ball[1]))


def state(command: RefCommand, counter: int, t_ns: int = 0, **kw) -> GameState:
    return GameState(t_ns=t_ns, command=command, command_counter=counter, **kw)


def play(team="blue", geometry=G) -> Play:
    return Play(PlayConfig(), team, dict.fromkeys(IDS, ROBOT), geometry, BALL_R)


# --- the game phase ----------------------------------------------------------------------------


def test_kickoff_phase_runs_from_prepare_through_start_until_the_ball_moves():
    gt = GameTracker("blue")
    assert gt.update(0, state(RefCommand.PREPARE_KICKOFF_BLUE, 1), (0, 0)).situation \
        is Situation.KICKOFF_PREP
    gt.update(S, state(RefCommand.HALT, 2), (0, 0))           # a HALT in between keeps it
    p = gt.update(2 * S, state(RefCommand.NORMAL_START, 3), (0, 0))
    assert (p.situation, p.ours) == (Situation.KICKOFF, True)
    assert gt.update(3 * S, state(RefCommand.NORMAL_START, 3), (0.03, 0)).situation \
        is Situation.KICKOFF
    p = gt.update(3 * S, state(RefCommand.NORMAL_START, 3), (0.06, 0))
    assert p.situation is Situation.RUNNING and p.rules_command == RefCommand.FORCE_START
    other = GameTracker("yellow")
    other.update(0, state(RefCommand.PREPARE_KICKOFF_BLUE, 1), (0, 0))
    p = other.update(S, state(RefCommand.NORMAL_START, 2), (0, 0))
    assert (p.situation, p.ours) == (Situation.KICKOFF, False)
    assert other.update(12 * S, state(RefCommand.NORMAL_START, 2), (0, 0)).situation \
        is Situation.RUNNING                                  # not taken in 10 s: it runs


def test_sides_keeper_and_allowed_robots_come_from_the_referee():
    gt = GameTracker("yellow")
    p = gt.update(0, state(RefCommand.STOP, 1, blue_on_positive_half=True, goalkeeper_yellow=3,
                           yellow=TeamInfo(max_allowed_bots=4)))
    assert (p.own_side, p.keeper, p.max_robots) == (-1, 3, 4)
    p = GameTracker("yellow").update(0, None)
    assert (p.own_side, p.situation) == (1, Situation.RUNNING)


# --- the team ----------------------------------------------------------------------------------


def test_halt_stops_every_robot_and_stop_keeps_them_away_from_the_ball():
    p = play()
    out = p.tick(0, world(ball=(-1.5, 0.0)), state(RefCommand.HALT, 1))
    assert set(out) == set(IDS) and all(a.stop for a in out.values())
    out = p.tick(S, world(ball=(-1.5, 0.0)), state(RefCommand.STOP, 2))
    for rid, a in out.items():
        assert math.dist((a.x_m, a.y_m), (-1.5, 0.0)) >= 0.5 + ROBOT.radius_m, rid
        assert a.kick_speed_mps == 0.0


def test_the_keeper_is_the_referees_and_stands_between_ball_and_goal_in_its_area():
    for keeper, side, blue_positive in ((2, -1, False), (4, 1, True)):
        p = play()
        ours = [(side * (G.half_length_m - 0.5), 0.6 * k - 1.5) for k in IDS]
        game = state(RefCommand.FORCE_START, 1, goalkeeper_blue=keeper,
                     blue_on_positive_half=blue_positive)
        ball = (side * 2.0, 1.0)
        out = p.tick(0, world(ball=ball, ours=ours), game)
        assert p.roles[keeper] == "keeper"
        a = out[keeper]
        assert G.in_defense_area(a.x_m, a.y_m, side)
        goal = np.array([side * G.half_length_m, 0.0])
        to_ball = np.subtract(ball, goal)
        to_keeper = np.subtract((a.x_m, a.y_m), goal)
        assert abs(to_ball[0] * to_keeper[1] - to_ball[1] * to_keeper[0]) / np.hypot(*to_ball) \
            < 0.05                                           # on the ball's line to the goal


def test_fewer_allowed_robots_send_the_highest_field_players_off_at_the_half_way_line():
    p = play()
    game = state(RefCommand.FORCE_START, 1, goalkeeper_blue=5, blue=TeamInfo(max_allowed_bots=4))
    out = p.tick(0, world(ball=(1.0, 0.0)), game)
    parked = sorted(rid for rid, role in p.roles.items() if role == "parked")
    assert parked == [3, 4] and p.roles[5] == "keeper"
    for rid in parked:
        assert abs(out[rid].y_m) > G.half_width_m and abs(out[rid].x_m) < 1.0


def test_the_field_is_the_one_given_not_the_rule_books():
    small = msgspec.structs.replace(G, length_m=6.0, width_m=4.0, goal_width_m=0.8,
                                    defense_depth_m=0.6, defense_width_m=1.4)
    p = play(geometry=small)
    ours = [(-2.0, 0.5 * k - 1.2) for k in IDS]
    out = p.tick(0, world(ball=(1.0, 1.5), ours=ours), state(RefCommand.FORCE_START, 1))
    keeper = out[0]
    assert small.in_defense_area(keeper.x_m, keeper.y_m, -1)
    for a in out.values():
        assert abs(a.x_m) <= small.half_length_m and abs(a.y_m) <= small.half_width_m + 0.2


def test_beside_the_goal_the_attacker_crosses_slowly_in_front_of_the_area_not_shoots():
    """From near the goal line beside the goal the mouth is too narrow to hit: the ball is rolled
    in front of the defense area (where it stops); from in front of the goal it is shot."""
    cfg = PlayConfig()
    spot = np.array([G.half_length_m - G.defense_depth_m - cfg.cross_gap_m, 0.0])
    for ball, crossed in (((4.3, -1.8), True), ((2.5, 0.4), False)):
        p = play()
        ours = [(-3.0, 0.5 * k - 1.2) for k in IDS]
        lining_up = p.tick(0, world(ball=ball, ours=ours), state(RefCommand.FORCE_START, 1))
        attacker = next(rid for rid, role in p.roles.items() if role == "attacker")
        heading = lining_up[attacker].theta_rad
        to_spot = math.atan2(*(spot - ball)[::-1])
        assert (abs(math.remainder(heading - to_spot, math.tau)) < 0.05) == crossed, heading
        d = np.array([math.cos(heading), math.sin(heading)])
        ours[attacker] = tuple(np.asarray(ball) - d * 0.1)   # behind the ball, facing the aim
        robots = [RobotState(team="blue", robot_id=k, x_m=x, y_m=y,
                             theta_rad=heading if k == attacker else 0.0)
                  for k, (x, y) in enumerate(ours)]
        w = WorldState(t_ns=S, robots=tuple(robots), ball=BallState(x_m=ball[0], y_m=ball[1]))
        a = p.tick(S, w, state(RefCommand.FORCE_START, 1))[attacker]
        assert a.kick_speed_mps > 0, a                      # pushing through, kicker armed
        if crossed:
            assert a.kick_speed_mps <= cfg.cross_speed_mps
            assert a.kick_speed_mps ** 2 / (2 * cfg.ball_decel_mps2) \
                <= np.hypot(*(spot - ball)) + 0.5           # it stops near the spot
        else:
            assert a.kick_speed_mps == cfg.shot_speed_mps


@settings(max_examples=40, derandomize=True, deadline=None)
@given(st.floats(-0.12, 0.2), st.floats(-1.2, 1.2), st.booleans())
def test_a_ball_at_our_areas_edge_is_the_keepers_no_field_player_lines_up_in_the_area(
        out_m, along, side_edge):
    """A ball just outside our defense area, taken from behind toward the other goal, put the
    attacker's body in the area as it touched the ball (a penalty, self-play seed 1): no field
    player's aim puts its body there; a ball the field players cannot take the keeper clears."""
    cfg = PlayConfig()
    x0, x1, _, y1 = G.defense_area(-1)
    if side_edge:
        ball = (x0 + (x1 - x0) * (0.5 + along / 2.4), y1 + out_m)
    else:
        ball = (x1 + out_m, along * 0.8)
    p = play()
    ours = [(-4.35, 0.0)] + [(-2.6, 0.5 * k - 1.5) for k in IDS[1:]]
    out = p.tick(0, world(ball=ball, ours=ours), state(RefCommand.FORCE_START, 1))
    body = ROBOT.radius_m + cfg.area_gap_m - 0.005
    for rid, a in out.items():
        if rid != 0:
            assert not G.in_defense_area(a.x_m, a.y_m, -1, body), (rid, p.roles[rid], a)
    if G.in_defense_area(*ball, -1, ROBOT.radius_m + cfg.area_gap_m + cfg.keeper_reach_m):
        assert math.dist((out[0].x_m, out[0].y_m), ball) < 0.4, out[0]   # it goes to clear it


@settings(max_examples=40, derandomize=True, deadline=None)
@given(st.floats(-0.2, 0.25), st.floats(-2.9, 2.9), st.integers(1, 3), st.sampled_from((-1, 1)))
def test_defender_spots_are_on_the_field_and_apart_when_the_ball_is_at_our_goal_line(
        behind_m, y, n, side):
    """A ball at or behind our goal line beside the area put the defenders' row along the goal
    line, one spot beyond it; clamped onto the field the spots nearly coincided and a defender
    pushed its teammate off the field (self-play seed 1)."""
    ball = (side * (G.half_length_m + behind_m), y)
    r = ROBOT.radius_m
    spots = roles.defender_spots(ball, G, side, n, r, PlayConfig().defender_gap_m)
    for x, sy in spots:
        assert abs(x) <= G.half_length_m - r and abs(sy) <= G.half_width_m - r + 1e-9, spots
        assert not G.in_defense_area(x, sy, side, r), spots
    for a, b in itertools.combinations(spots, 2):
        if abs(a[1]) < G.half_width_m - r - 1e-6 and abs(b[1]) < G.half_width_m - r - 1e-6:
            assert math.dist(a, b) >= 2 * r, spots


def test_with_the_ball_in_their_area_the_attacker_waits_clear_of_their_defenders_row():
    """The ball in their area is their keeper's: our attacker waited at the area's edge, where
    their defenders stand, and they pushed it into the area (self-play seed 0). It waits beyond
    their row."""
    cfg = PlayConfig()
    for ball in ((3.58, -0.71), (3.9, 0.1), (4.2, 0.8)):
        p = play()
        ours = [(-4.35, 0.0)] + [(2.6, 0.5 * k - 1.5) for k in IDS[1:]]
        out = p.tick(0, world(ball=ball, ours=ours), state(RefCommand.FORCE_START, 1))
        attacker = next(rid for rid, role in p.roles.items() if role == "attacker")
        a = out[attacker]
        for q in roles.defender_spots(ball, G, 1, 3, ROBOT.radius_m, cfg.defender_gap_m):
            assert math.dist((a.x_m, a.y_m), q) >= 2 * ROBOT.radius_m + 0.05, (ball, a, q)


def test_a_push_through_the_ball_stays_armed_up_to_the_touch():
    """The play's robot pose is predicted ahead of the camera's: at the touch it lay past half
    the contact distance, the kick skill stopped pushing, the kicker was disarmed across the
    touch and the kick-off's kicker pushed the ball on unkicked (then touched it again: a double
    touch, the game against the team standing still). Once pushing, it stays so while the ball
    is ahead of the robot's centre."""
    body = skills.Body(ROBOT.radius_m, ROBOT.front_cut_m, BALL_R)
    mem = skills.SkillMemory()
    target = (4.5, 0.0)
    a = skills.kick((-0.2, 0.0), 0.0, (0.0, 0.0), (0.0, 0.0), target, 5.0, body, mem)
    assert mem.pushing and a.kick_speed_mps > 0
    for x in (-0.06, -0.035, -0.01):             # closing in to and through the touch
        a = skills.kick((x, 0.005), 0.0, (0.0, 0.0), (0.0, 0.0), target, 5.0, body, mem)
        assert mem.pushing and a.kick_speed_mps > 0, x
    a = skills.kick((0.03, 0.0), 0.0, (0.0, 0.0), (0.0, 0.0), target, 5.0, body, mem)
    assert not mem.pushing and a.kick_speed_mps == 0      # the ball behind it: lining up again
    mem = skills.SkillMemory()                   # not yet pushing: half the contact distance
    skills.kick((-0.035, 0.0), 0.0, (0.0, 0.0), (0.0, 0.0), target, 5.0, body, mem)
    assert not mem.pushing
    # drifted 4.5 cm off the line at the touch (seen in the game): the ball still meets the
    # plate, the push goes on; off the plate, or from far behind (a push left over), it stops
    for drift, far, pushing in ((0.045, 0.0, True), (body.plate_half_m + 0.005, 0.0, False),
                                (0.0, 0.5, False)):
        mem = skills.SkillMemory()
        skills.kick((-0.2, 0.0), 0.0, (0.0, 0.0), (0.0, 0.0), target, 5.0, body, mem)
        a = skills.kick((-0.08 - far, drift), 0.0, (0.0, 0.0), (0.0, 0.0), target, 5.0, body, mem)
        assert mem.pushing is pushing and (a.kick_speed_mps > 0) is pushing, (drift, far)


def test_a_ball_against_an_opponent_is_kicked_past_it_not_into_it():
    """A ball lying against an opponent on the line to the goal (pushed there at the kick-off
    against the team standing still): kicked at the goal, the push went into the opponent and
    was deflected, again and again, until the referee called no progress. The kick line turns
    until the opponent's body is off it and the line-up spot is free."""
    p = play()
    ours = [(-4.35, 0.0)] + [(-1.5, 0.5 * k - 1.5) for k in IDS[1:]]
    ours[2] = (0.3, 0.0)
    ball = np.array([0.66, 0.06])
    opponent = ball + np.array([ROBOT.radius_m + BALL_R, 0.0])
    theirs = [tuple(opponent), (4.4, 0.0)]
    out = p.tick(0, world(ball=tuple(ball), ours=ours, theirs=theirs),
                 state(RefCommand.FORCE_START, 1))
    a = out[2]
    assert p.roles[2] == "attacker"
    u = np.array([math.cos(a.theta_rad), math.sin(a.theta_rad)])     # the kick line's heading
    rel = opponent - ball
    ahead, side = rel @ u, abs(rel @ np.array([-u[1], u[0]]))
    assert not (ahead > 0 and side < ROBOT.radius_m), (a, ahead, side)    # misses its body
    behind = ball - u * (skills.Body(ROBOT.radius_m, ROBOT.front_cut_m, BALL_R).contact_m
                         + skills.KickTuning().gap_m)
    assert math.dist(behind, opponent) >= 2 * ROBOT.radius_m
    free = p.tick(S, world(ball=tuple(ball), ours=ours, theirs=[(4.4, 0.0)]),
                  state(RefCommand.FORCE_START, 1))[2]
    assert abs(free.theta_rad - a.theta_rad) > 0.2                   # no opponent: straight on


def test_the_kicker_of_our_restart_keeps_off_the_ball_and_its_way_until_another_touches_it():
    """Our kick-off's kicker pushed the ball on, then drove on toward its supporter place
    beyond the ball and touched it again (a double touch, the game against a team standing
    still): barred, it backs straight away from the ball while closer than ``barred_clear_m``
    or while its way to its place passes the ball so close; elsewhere it goes to its place."""
    p = play()
    clear = PlayConfig().barred_clear_m
    ours = [(-4.35, 0.0)] + [(-1.5, 0.5 * k - 1.5) for k in IDS[1:]]
    ours[2] = (-0.2, 0.0)
    p.tick(0, world(ball=(0.0, 0.0), ours=ours), state(RefCommand.PREPARE_KICKOFF_BLUE, 1))
    p.tick(S, world(ball=(0.0, 0.0), ours=ours), state(RefCommand.NORMAL_START, 2))
    kicker = p.mem.kicker
    assert kicker == 2
    ours[2] = (-0.02, 0.01)                    # right behind the ball it pushed 0.08 m on
    out = p.tick(2 * S, world(ball=(0.08, 0.0), ours=ours), state(RefCommand.NORMAL_START, 2))
    assert p.mem.barred == kicker and p.roles[kicker] != "attacker"
    a = out[kicker]
    assert a.kick_speed_mps == 0
    assert math.dist((a.x_m, a.y_m), (0.08, 0.0)) >= clear - 1e-9
    assert a.x_m < ours[2][0]                  # away from the ball, not past it
    ball = np.array([0.9, 0.0])
    kinds = set()
    for k, (x, y) in enumerate([(-0.6, 0.0), (0.5, 0.1), (-0.6, -1.5), (0.9, 1.2), (2.0, 0.3),
                                (1.0, -0.6), (-1.0, 1.0)]):
        ours[2] = (x, y)
        out = p.tick((3 + k) * S, world(ball=tuple(ball), ours=ours),
                     state(RefCommand.NORMAL_START, 2))
        assert p.mem.barred == kicker
        a = out[kicker]
        xy, place = np.array([x, y]), np.array([a.x_m, a.y_m])
        away = (xy - ball) / np.linalg.norm(xy - ball)
        if np.allclose(place, ball + away * clear):
            kinds.add("backs off")
        else:                                   # its place, on a way clear of the ball
            kinds.add("its place")
            assert math.dist(xy, ball) >= clear
            assert _segment_clearance(xy, place[None], ball[None])[0] >= clear, (xy, place)
    assert kinds == {"backs off", "its place"}


def test_a_ball_beside_their_goal_post_behind_the_line_is_placed_from_outside_the_goal():
    """A ball behind the opponent's goal line against the outside of their goal's side wall
    (self-play seed 1): the placer's line-up point lay inside the goal, where the planner
    keeps it out, and the placement failed after 15 s. Every point the placer aims for keeps
    its body clear of the goal's frame."""
    p = play()
    ours = [(-4.35, 0.0), (-3.3, -0.2), (3.35, -1.8), (3.2, 1.35), (3.15, -0.9), (-3.3, 0.0)]
    theirs = [(4.35, 0.0), (3.3, -0.3), (3.3, 0.3)]
    back = G.half_length_m + G.goal_depth_m + G.goal_wall_thickness_m
    hw = G.goal_width_m / 2 + G.goal_wall_thickness_m
    for k, ball in enumerate([(4.692, -0.542), (4.6, 0.55), (4.75, -0.6)]):
        st = state(RefCommand.BALL_PLACEMENT_BLUE, 5 + k, designated_x_m=4.3,
                   designated_y_m=math.copysign(1.2, ball[1]))
        out = p.tick(k * S, world(ball=ball, ours=ours, theirs=theirs), st)
        placer = next(rid for rid, role in p.roles.items() if role == "placer")
        a = out[placer]
        dx = max(G.half_length_m - abs(a.x_m), abs(a.x_m) - back, 0.0)
        dy = max(abs(a.y_m) - hw, 0.0)
        assert math.hypot(dx, dy) >= ROBOT.radius_m, (ball, a)


def test_our_keeper_places_a_ball_in_our_defense_area():
    """A field player may not enter our defense area: asked to place a ball lying in it, one
    stood at its side until the placement failed (self-play seed 1); the keeper carries it."""
    p = play()
    ours = [(-4.35, 0.0)] + [(-2.6, 0.5 * k - 1.5) for k in IDS[1:]]
    game = state(RefCommand.BALL_PLACEMENT_BLUE, 1, designated_x_m=-3.0, designated_y_m=0.5)
    out = p.tick(0, world(ball=(-4.2, 0.48), ours=ours), game)
    assert p.roles[0] == "placer" and "placer" not in [p.roles[k] for k in IDS[1:]]
    assert math.dist((out[0].x_m, out[0].y_m), (-4.2, 0.48)) < 0.35, out[0]   # to the ball
    for k in IDS[1:]:
        assert not G.in_defense_area(out[k].x_m, out[k].y_m, -1, ROBOT.radius_m), (k, out[k])


def test_no_target_in_the_opponents_area_and_from_beside_it_none_across_it():
    """STOP after the ball went out next to their goal: the attacker's place on the ball's line
    to our goal lay in their defense area, and its robot, beside the area among opponents, took
    a plan into it (an entry, self-play seed 0). Every target keeps the body the rules' 0.2 m
    (and the planner's gap) off their area, and one beside the area stays beside it."""
    cfg = PlayConfig()
    y1 = G.defense_area(1)[3]
    for command, gap in ((RefCommand.STOP, cfg.area_gap_m + cfg.restart_area_gap_m),
                         (RefCommand.FORCE_START, cfg.area_gap_m)):
        p = play()
        ours = [(-4.35, 0.0), (4.34, 1.19), (3.3, -1.3), (3.2, 0.0), (-1.0, 0.5), (-1.0, -0.5)]
        ball = (4.7, 0.55) if command == RefCommand.STOP else (4.0, 0.2)
        out = p.tick(0, world(ball=ball, ours=ours), state(command, 1))
        for rid, a in out.items():
            if a.kick_speed_mps == 0:
                assert not G.in_defense_area(a.x_m, a.y_m, 1, ROBOT.radius_m + gap - 1e-9), \
                    (command.name, rid, p.roles[rid], a)
        beside = out[1]
        assert beside.y_m >= y1 + ROBOT.radius_m + gap - 1e-9 or not G.in_defense_area(
            beside.x_m, y1, 1, ROBOT.radius_m + gap), beside


@settings(max_examples=60, derandomize=True, deadline=None)
@given(st.floats(-4, 4), st.floats(-3, 3), st.floats(-math.pi, math.pi), st.floats(0.5, 10.0),
       st.floats(0.2, 3.0), st.booleans())
def test_a_kicked_ball_never_leaves_faster_than_the_rules_allow(bx, by, heading, wanted_mps,
                                                                push_mps, chip):
    """The ball leaves at the kick speed plus the pushing robot's: the two together stay under
    the rules' 6.5 m/s, and a slower kick is armed as asked."""
    body = skills.Body(radius_m=0.09, front_m=0.075, ball_radius_m=0.0215)
    tune = skills.KickTuning(push_speed_mps=push_mps)
    d = np.array([math.cos(heading), math.sin(heading)])
    ball = np.array([bx, by])
    robot = ball - d * (body.contact_m + 0.01)       # behind the ball on the kick line
    a = skills.kick(robot, heading, ball, np.zeros(2), ball + 2.0 * d, wanted_mps, body,
                    skills.SkillMemory(), tune, chip=chip)
    assert a.kick_speed_mps > 0 and a.max_speed_mps == push_mps
    assert a.kick_speed_mps + a.max_speed_mps <= MAX_BALL_SPEED_MPS - tune.ball_speed_margin_mps \
        + 1e-9
    room = MAX_BALL_SPEED_MPS - push_mps - tune.ball_speed_margin_mps
    assert a.kick_speed_mps == pytest.approx(min(wanted_mps, room))


def test_roles_stay_put_when_the_ball_jitters():
    p = play()
    rng = np.random.default_rng(3)
    seen = []
    for k in range(40):
        ball = (0.5 + rng.normal(0, 0.02), 0.3 + rng.normal(0, 0.02))
        p.tick(k * 10_000_000, world(ball=ball), state(RefCommand.FORCE_START, 1))
        seen.append(dict(p.roles))
    assert all(r == seen[0] for r in seen), "roles flickered with 2 cm of ball noise"


@settings(max_examples=60, derandomize=True, deadline=None)
@given(st.lists(st.tuples(st.floats(-4, 4), st.floats(-3, 3)), min_size=1, max_size=6),
       st.lists(st.tuples(st.floats(-4, 4), st.floats(-3, 3)), min_size=1, max_size=6))
def test_assignment_is_the_least_total_travel_over_distinct_spots(robots, spots):
    ids = {k: p for k, p in enumerate(robots)}
    out = roles.assign(ids, spots, hysteresis_m=0.0)
    assert len(set(out.values())) == len(out) == min(len(robots), len(spots))
    cost = sum(math.dist(robots[r], spots[s]) for r, s in out.items())
    best = min(sum(math.dist(robots[r], spots[s]) for s, r in enumerate(perm))
               for perm in roles._perms(len(robots), len(out)))
    assert cost <= best + 1e-9


@settings(max_examples=60, derandomize=True, deadline=None)
@given(st.sampled_from(["A", "B"]), st.floats(-1.0, 1.0), st.floats(-0.5, 0.5),
       st.sampled_from([-1, 1]), st.integers(0, 10), st.integers(0, 10))
def test_penalty_lines_keep_every_body_1_m_behind_the_ball_and_the_teams_apart(
        division, x_frac, y, behind, n_kicking, n_defending):
    g = field(division)
    r = ROBOT.radius_m
    ball = (x_frac * g.half_length_m / 2, y)           # about the penalty marks (±1/6 length)
    kicking = roles.penalty_line_spots(ball, g, behind, n_kicking, r, True)
    defending = roles.penalty_line_spots(ball, g, behind, n_defending, r, False, n_kicking)
    spots = kicking + defending
    assert len(kicking) == n_kicking and len(defending) == n_defending
    for x, sy in spots:
        assert (x - ball[0]) * behind - r >= 1.0            # the whole body behind the line
        assert abs(x) <= g.half_length_m - r and abs(sy) <= g.half_width_m - r
    for a, b in itertools.combinations(spots, 2):
        assert math.dist(a, b) >= 2 * r + 0.1, (a, b)        # nobody aims at another's place


def test_a_timeout_brakes_every_robot_where_it_is():
    p = play()
    p.tick(0, world(ball=(1.0, 0.0)), state(RefCommand.FORCE_START, 1))
    out = p.tick(S, world(ball=(1.0, 0.0)), state(RefCommand.TIMEOUT_YELLOW, 2))
    assert set(out) == set(IDS) and all(a.stop for a in out.values())
    assert set(p.roles.values()) == {"timeout"}


# --- the internal referee ----------------------------------------------------------------------


def truth(ball=(0.0, 0.0), robots=(), z=0.0, t_ns=0) -> SimTruth:
    return SimTruth(t_ns=t_ns, ball=TruthBall(x_m=ball[0], y_m=ball[1], z_m=z, vx_mps=0.0,
                                              vy_mps=0.0),
                    robots=tuple(TruthRobot(team=t, robot_id=i, x_m=x, y_m=y, theta_rad=0.0,
                                            vx_mps=0.0, vy_mps=0.0, omega_radps=0.0,
                                            ball_touches=n) for t, i, x, y, n in robots))


def formation(touches=None):
    touches = touches or {}
    return [(t, i, side * (1.0 + 0.4 * i), 0.5 * i - 1.0, touches.get((t, i), 0))
            for t, side in (("blue", -1), ("yellow", 1)) for i in range(3)]


def referee(**kw) -> GameReferee:
    return GameReferee(GameConfig(**kw), G, {"blue": [0, 1, 2], "yellow": [0, 1, 2]},
                       ROBOT.radius_m, BALL_R)


def running(ref: GameReferee, t_ns: int = 0) -> int:
    ref.update(t_ns, truth(robots=formation()))
    ref.command(RefCommand.FORCE_START, t_ns)
    return t_ns


def test_a_goal_scores_and_the_conceding_team_kicks_off_from_the_centre():
    ref = referee()
    running(ref)
    d = ref.update(S, truth(ball=(G.half_length_m + 0.05, 0.1), robots=formation()))
    assert d.changed and d.state.command == RefCommand.STOP and d.state.yellow.score == 0
    assert ref.teams["blue"].score == 1
    d = ref.update(3 * S, truth(ball=(G.half_length_m + 0.05, 0.1), robots=formation()))
    assert d.place == (0.0, 0.0)                       # the ball back to the centre spot
    d = ref.update(4 * S, truth(ball=(0.0, 0.0), robots=formation()))
    assert d.state.command == RefCommand.PREPARE_KICKOFF_YELLOW


def test_a_placement_is_asked_for_where_the_rolling_ball_comes_to_rest():
    """A ball out rolls on: asked for while it rolled, a placement of a ball that then stopped
    against the boundary wall failed after 15 s (self-play seed 0). The referee waits for it to
    rest (up to ``placement_wait_s``) and then asks the team, or places an unreachable ball by
    hand at once."""
    for rest_y, by_hand in ((G.half_width_m + 0.28, True), (G.half_width_m + 0.1, False)):
        ref = referee()
        running(ref)
        ref.update(S, truth(ball=(1.0, 1.0), robots=formation({("yellow", 1): 1})))
        out = truth(ball=(1.5, G.half_width_m + 0.05), robots=formation({("yellow", 1): 1}))
        ref.update(2 * S, out)
        rolling = msgspec.structs.replace(out, ball=msgspec.structs.replace(
            out.ball, y_m=rest_y - 0.05, vy_mps=0.3))
        d = ref.update(3 * S + S // 2, rolling)          # past the STOP's least time
        assert d.state.command == RefCommand.STOP and ref.counts["placements"] == 0
        d = ref.update(4 * S, truth(ball=(1.5, rest_y), robots=formation({("yellow", 1): 1})))
        assert ref.counts["placements_by_hand"] == int(by_hand)
        assert ref.counts["placements"] == int(not by_hand)
        assert (d.state.command == RefCommand.BALL_PLACEMENT_BLUE) == (not by_hand)


def test_ball_out_is_a_free_kick_for_the_team_that_did_not_touch_it_inside_the_field():
    ref = referee()
    running(ref)
    ref.update(S, truth(ball=(1.0, 1.0), robots=formation({("yellow", 1): 1})))
    d = ref.update(2 * S, truth(ball=(1.5, G.half_width_m + 0.1), robots=formation(
        {("yellow", 1): 1})))
    assert d.state.command == RefCommand.STOP and ref.counts["ball_out"] == 1
    assert ref._restart.kind == "free_kick" and ref._restart.team == "blue"
    _, y = ref._restart.spot
    assert abs(y) <= G.half_width_m - ref.cfg.restart_inset_m + 1e-9


def test_a_free_kick_spot_near_a_defense_area_can_be_kicked_toward_it_within_the_rules():
    """A ball out over the goal line beside the goal was put 0.2 m from the area: the kicker,
    keeping the rules' 0.2 m from the opponent's area at its free kick, could not touch it
    from the area's side, and the free kick timed out. The spot keeps 0.2 m and a robot's
    diameter from both areas, inside the field lines."""
    ref = referee()
    d, r = ref.cfg.restart_inset_m, ref.r
    for side in (-1, 1):
        for ball in [(side * 4.6, -0.55), (side * 4.5, 1.1), (side * 3.6, 0.2), (side * 4.3, 0.0)]:
            x, y = ref.legal_spot(*ball)
            assert abs(x) <= G.half_length_m - d + 1e-9 and abs(y) <= G.half_width_m - d + 1e-9
            assert not G.in_defense_area(x, y, side, d + 2 * r - 1e-9), (ball, (x, y))
            # the kicker's body, touching it from the area's side, keeps 0.2 m from the area
            x0, x1, y0, y1 = G.defense_area(side)
            toward = np.array([min(max(x, x0), x1), min(max(y, y0), y1)]) - (x, y)
            u = toward / np.linalg.norm(toward)
            centre = np.array([x, y]) + u * (ROBOT.front_cut_m + BALL_R)
            assert not G.in_defense_area(centre[0], centre[1], side, d + ROBOT.radius_m), ball


def test_double_touch_and_touching_in_the_opponents_area_are_fouls():
    ref = referee()
    running(ref)
    ref.award("free_kick", "blue", (1.0, 0.0), 0)
    ref.update(2 * S, truth(ball=(1.0, 0.0), robots=formation()))       # STOP → free kick
    assert ref.command_value == RefCommand.DIRECT_FREE_BLUE
    kicked = formation({("blue", 0): 1})
    ref.update(3 * S, truth(ball=(1.0, 0.0), robots=kicked))
    ref.update(3 * S + 10**7, truth(ball=(1.2, 0.0), robots=kicked))     # in play
    again = formation({("blue", 0): 2})
    ref.update(4 * S, truth(ball=(1.6, 0.0), robots=again))
    assert ref.counts["double_touch"] == 1 and ref._restart.team == "yellow"
    ref = referee()
    running(ref)
    inside = [("blue", 0, G.half_length_m - 0.3, 0.0, 1), *formation()[1:]]
    ref.update(S, truth(ball=(G.half_length_m - 0.2, 0.0), robots=inside))
    assert ref.counts["defense_area_entries"] + ref.counts["attacker_touch_in_defense_area"] >= 1
    assert ref.counts["fouls_blue"] == 1 and ref._restart.team == "yellow"


# --- the nodes on the bus, fuzzed --------------------------------------------------------------


@pytest.fixture(scope="module")
def bus():
    """One session for every example (a node per example, on keys of its own)."""
    b = Bus(BusConfig(mode="peer", listen=(f"tcp/127.0.0.1:{free_port()}",)), identity="fuzz")
    yield b
    b.close()


_examples = itertools.count()


floats = st.floats(allow_nan=False, allow_infinity=False, width=64)
payloads = st.one_of(
    st.binary(max_size=64),
    st.builds(lambda x, y: codec.encode(world(ball=(x, y))), floats, floats),
    st.builds(lambda c, n: codec.encode(state(RefCommand(c), n)),
              st.sampled_from([int(c) for c in RefCommand]), st.integers(0, 2**31)),
    st.text(max_size=20).map(str.encode))


@settings(max_examples=60, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(["world", "referee", "geometry", "status/0",
                                            "status/é"]), payloads), max_size=6))
def test_play_node_survives_any_message_and_still_plays(bus, messages):
    n = next(_examples)
    keys, fk = TeamKeys("blue", f"fuzz{n}/blue"), FieldKeys(f"fuzz{n}/field")
    node = PlayNode(bus, PlayConfig(), "blue", dict.fromkeys(IDS, ROBOT), G, fk, keys,
                    ball_radius_m=BALL_R)
    goals = bus.latest(keys.goal("*"), MotionGoal)
    where = {"world": keys.world, "referee": fk.referee, "geometry": fk.geometry,
             "status/0": keys.status(0), "status/é": keys.status(0) + "é"}
    for t, (name, payload) in enumerate(messages):
        bus.put(where[name], payload)
        bus.settle()
        node.tick(t * 10_000_000)
        bus.settle()
    bus.publish(keys.world, world(ball=(1.0, 0.0), t_ns=S))
    bus.publish(fk.referee, state(RefCommand.FORCE_START, 10**9))
    bus.settle()
    node.tick(S)
    bus.settle()
    got = goals.values()
    assert {g.robot_id for g in got.values()} == set(IDS)
    assert any(not isinstance(g.target, StopGoal) for g in got.values())


@settings(max_examples=40, derandomize=True, deadline=None)
@given(st.lists(st.one_of(st.binary(max_size=64), st.builds(
    lambda x, y, z: codec.encode(truth(ball=(x, y), z=z, robots=formation())),
    floats, floats, floats)), max_size=6))
def test_referee_node_survives_any_truth_and_still_referees(bus, payloads):
    fk = FieldKeys(f"fuzz{next(_examples)}/field")
    placed = []
    node = RefereeNode(bus, referee(), fk, lambda x, y: placed.append((x, y)))
    states = bus.latest(fk.referee, GameState)
    for t, payload in enumerate(payloads):
        bus.put(fk.sim_truth, payload)
        bus.settle()
        node.tick(t * 10_000_000)
    bus.publish(fk.sim_truth, truth(robots=formation(), t_ns=S))
    bus.settle()
    node.tick(10 * S)
    bus.settle()
    assert states.get(fk.referee) is not None
    assert all(math.isfinite(x) and math.isfinite(y) for x, y in placed)


# --- ball placement: skills.carry ----------------------------------------------------------------


def _carry(p: Play, robot, theta, ball, target, mem=None):
    mem = mem or skills.SkillMemory()
    a = skills.carry(robot, theta, ball, (0.0, 0.0), target, p.body, mem, p.tune,
                     sensor=False, reachable=p._reachable)
    return a, mem


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.floats(-math.pi, math.pi), st.floats(0.0, 0.99), st.floats(-math.pi, math.pi),
       st.sampled_from([(-1, -1), (-1, 1), (1, -1), (1, 1)]))
def test_a_placer_beside_the_ball_does_not_turn_until_clear_of_it(bearing, depth, theta, corner):
    """Turning in place, the body's rim sweeps a ball beside it or at its front away (a placer
    turning beside the ball knocked it 5 m, self-play): within reach of the ball, a placer not
    yet creeping onto it keeps its heading, whatever its line to the ball, anywhere on the
    field (balls in the four corners' run-off, near the walls)."""
    p = play()
    sx, sy = corner
    ex, _ = G.outer_extent_m()
    ball = np.array([sx * (ex - 0.12), sy * (G.half_width_m + 0.15)])
    reach = p.body.radius_m + p.body.ball_radius_m + skills.SWEEP_CLEAR_M
    robot = ball + (p.body.contact_m + depth * (reach - p.body.contact_m)) * np.array(
        [math.cos(bearing), math.sin(bearing)])
    a, mem = _carry(p, robot, theta, ball, (sx * 3.0, sy * 1.5))
    if not mem.pushing:
        assert abs(float(angle_diff(a.theta_rad, theta))) <= p.tune.heading_tol_rad, (a, theta)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-math.pi, math.pi),
       st.floats(0.1, 0.6), st.floats(-math.pi, math.pi), st.booleans())
def test_every_point_a_placer_is_sent_to_is_reachable(u, v, bearing, dist, theta, placed):
    """A placer sent beyond the boundary wall pressed into it (self-play): for a ball anywhere
    up to the walls (outside the goals) and the placer anywhere it can stand near it, lining
    up, creeping, or backing off after the placement, its target is a place it can stand."""
    p = play()
    ex, ey = G.outer_extent_m()
    ball = np.array([u * (ex - 0.03), v * (ey - 0.03)])
    robot = ball + dist * np.array([math.cos(bearing), math.sin(bearing)])
    in_goal = (abs(ball[0]) > G.half_length_m
               and abs(ball[1]) < G.goal_width_m / 2 + G.goal_wall_thickness_m)
    if in_goal or not p._reachable(*robot):
        return
    target = (0.0, 0.0)
    mem = skills.SkillMemory(placed=placed)
    if placed:
        target = tuple(ball)
    a, _ = _carry(p, robot, theta, ball, target, mem)
    assert p._reachable(a.x_m, a.y_m), (ball, robot, a)


@pytest.mark.parametrize("side", [(0, 1), (0, -1), (1, 0), (-1, 0)])
def test_a_placer_between_the_ball_and_a_wall_backs_off_along_the_field(side):
    """Placement done with the placer between the ball and a boundary wall: it backed off
    straight away from the ball, which sent it beyond the wall (self-play). It backs off as
    far, by a way it can go, on every side of the field."""
    p = play()
    ex, ey = G.outer_extent_m()
    room = p.body.radius_m + 0.08
    n = np.array(side, float)
    at_wall = np.array([ex - room, ey - room]) * np.abs(n) + np.array([0.5, -1.0]) * (1 - np.abs(n))
    robot = at_wall * np.where(n != 0, n, 1.0)
    ball = robot - n * (p.body.contact_m + 0.005)
    a, _ = _carry(p, robot, math.atan2(-n[1], -n[0]), ball, tuple(ball),
                  skills.SkillMemory(placed=True))
    assert p._reachable(a.x_m, a.y_m), (side, a)
    assert math.dist((a.x_m, a.y_m), ball) >= p.body.contact_m + 0.25 - 1e-9, (side, a)
