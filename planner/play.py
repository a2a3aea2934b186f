"""The play layer: the referee's game state and the tracked world in, one ``Action`` per robot out.

Roles: a goalkeeper (the referee's keeper id) between the ball and our goal inside our defense
area, clearing the ball out of it; an attacker (whoever gets to the ball first, kept with
hysteresis) that gets behind the ball and kicks it at the open part of the goal, passes to a
supporter when the shot is blocked, or chips over a blocker close in front; defenders on the
ball's line to our goal just outside our defense area; supporters spread over the attacking half.
Every referee situation has its own placement (``planner.game``): kick-off and penalty positions,
free kicks taken and defended, ball placement by our team with the dribbler, STOP distances;
HALT and timeouts brake every robot where it is; robots beyond the referee's ``max_allowed_bots``
(a yellow card) leave the field at the half-way line, over the nearer touch line. After a restart
the robot that took it keeps off the ball until another robot has touched it (the double-touch
rule).

Pure: ``Play.tick(t_ns, world, game, geometry)``; the field is whatever geometry the stack was
given. ``planner/play_node.py`` puts it on the bus.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Annotated

import numpy as np
from msgspec import Meta

from control.config import RobotConfig
from core.clock import NS_PER_S
from core.config import Section
from core.geometry import FieldGeometry
from core.msgs import GameState, RobotState, Team, WorldState
from planner import roles, skills
from planner.game import GameTracker, Phase, Situation
from planner.skills import Action, Body, KickTuning, Motion, SkillMemory

Positive = Annotated[float, Meta(gt=0.0)]
NonNegative = Annotated[float, Meta(ge=0.0)]
Speed = Annotated[float, Meta(gt=0.0, le=10.0)]


class PlayConfig(Section, kw_only=True):
    """``[play]``: how the team plays (kick speeds, distances, hysteresis, estimates).

    ``defenders``: how many field players defend (−1: from the team size, 1 to 3).
    ``stop_distance_m``: where robots wait from the ball while the rules keep them 0.5 m away
    (the planner enforces the rule; this keeps them out of its way). ``shot_clearance_m``: a shot
    line closer than this to a robot is blocked. ``min_shot_angle_rad``: the least angle the goal
    mouth spans from the ball for a shot (from a narrower angle, near the goal line beside the
    goal, a shot misses or goes out: the ball is passed, or crossed at ``cross_speed_mps`` at
    most to ``cross_gap_m`` in front of the opponent's defense area). ``ball_decel_mps2``: the
    rolling ball's deceleration used to predict it (the field's carpet). Kick speeds are the
    kicker's; the ball also takes the pushing robot's speed, so the kick skill arms at most
    6.5 m/s (the rules) minus ``kick_push_speed_mps`` and a margin
    (``skills.KickTuning.kick_speed``): 5.2 m/s with the defaults. ``area_gap_m``: the body's
    gap to a defense area that a field player's kick line keeps (the planner's
    ``avoid.defense_margin_m``): a ball at our area's edge, taken from behind, put the body in
    the area at the touch (a penalty); such a ball, and any within ``keeper_reach_m`` of where a
    field player's body may go, is the keeper's to clear. ``restart_area_gap_m``: the rules'
    distance from the opponent's defense area in STOP and at our free kicks (the planner's
    ``rules.opponent_defense_distance_m``); a target closer (a kick's push excepted) is moved
    out of the area on the robot's side of it, so that its plan need not cross the area.
    ``their_area_wait_m``: how far from the opponent's defense area (body to area) the attacker
    waits while the ball is in it, beyond their defenders' row (``defender_gap_m`` and a
    body): waiting at the edge it stood where their defenders stand, and they pushed it in.
    ``barred_clear_m``: the robot that took our restart, barred from the ball, keeps this far
    from it and off its way: closer, or with its next place's straight line passing closer, it
    backs straight away from the ball to this distance (driving on to a place beyond the ball
    it had just kicked or pushed, it touched the ball again: a kick-off's double touch).
    """

    shot_speed_mps: Speed = 5.2
    pass_speed_mps: Speed = 3.5
    clear_speed_mps: Speed = 4.5
    chip_speed_mps: Speed = 4.0
    kickoff_speed_mps: Speed = 5.2
    max_shot_distance_m: Positive = 7.0
    chip_blocker_within_m: Positive = 1.2
    shot_clearance_m: NonNegative = 0.04
    min_shot_angle_rad: Annotated[float, Meta(ge=0.0, lt=math.pi)] = 0.15
    cross_speed_mps: Speed = 2.5
    cross_gap_m: NonNegative = 0.4
    defenders: Annotated[int, Meta(ge=-1, le=3)] = -1
    keeper_depth_m: Positive = 0.15
    defender_gap_m: NonNegative = 0.12
    stop_distance_m: Positive = 0.75
    receive_speed_mps: Positive = 1.2
    placement_done_m: Positive = 0.05
    carry_speed_mps: Speed = 0.8
    role_hysteresis_s: NonNegative = 0.3
    spot_hysteresis_m: NonNegative = 0.3
    touch_distance_m: NonNegative = 0.03
    in_play_distance_m: Positive = 0.05
    kickoff_timeout_s: Positive = 10.0
    free_kick_timeout_s: Positive = 10.0
    estimate_speed_mps: Positive = 2.5
    estimate_accel_mps2: Positive = 2.5
    ball_decel_mps2: Positive = 0.4
    kick_gap_m: Positive = 0.12
    kick_lateral_tol_m: Positive = 0.02
    kick_heading_tol_rad: Positive = 0.1
    kick_push_speed_mps: Speed = 1.2
    area_gap_m: NonNegative = 0.05
    restart_area_gap_m: NonNegative = 0.2
    their_area_wait_m: NonNegative = 0.5
    keeper_reach_m: NonNegative = 0.05
    barred_clear_m: NonNegative = 0.5


#: The kick target kept unless another is this much clearer (m).
TARGET_HYSTERESIS_M = 0.05
#: A penalty's kicker starts its kick once slower than this (m/s).
SETTLED_MPS = 0.2
_OUR_RESTARTS = (Situation.KICKOFF_PREP, Situation.KICKOFF, Situation.FREE_KICK,
                 Situation.PENALTY_PREP, Situation.PENALTY)


@dataclass
class _Memory:
    skills: dict[int, SkillMemory] = field(default_factory=dict)
    attacker: int | None = None
    spots: dict[int, int] = field(default_factory=dict)
    kicker: int | None = None
    barred: int | None = None
    last_situation: Situation | None = None
    last_ours: bool | None = None
    ball: tuple[float, float] | None = None
    park_sides: dict[int, int] = field(default_factory=dict)


@dataclass(frozen=True)
class _Seen:
    """One tick's view: our robots by id, the other team's positions, the ball."""

    ours: dict[int, RobotState]
    opponents: np.ndarray          # (M, 2)
    ball: np.ndarray               # (2,)
    ball_vel: np.ndarray           # (2,)


class Play:
    """The whole team's decisions, tick by tick (see the module docstring).

    ``robots``: our robot ids and their configs (radius and front of each robot);
    ``ball_radius_m``: the ball's (the sim's ball config, or the league's ball).
    """

    def __init__(self, cfg: PlayConfig, team: Team, robots: Mapping[int, RobotConfig],
                 geometry: FieldGeometry, ball_radius_m: float) -> None:
        self.cfg = cfg
        self.team = team
        self.ids = sorted(robots)
        self.geometry = geometry
        shapes = list(robots.values()) or [RobotConfig()]
        self.body = Body(radius_m=max(r.radius_m for r in shapes),
                         front_m=min(r.front_cut_m for r in shapes), ball_radius_m=ball_radius_m)
        self.motion = Motion(cfg.estimate_speed_mps, cfg.estimate_accel_mps2, cfg.ball_decel_mps2)
        self.tune = KickTuning(gap_m=cfg.kick_gap_m, lateral_tol_m=cfg.kick_lateral_tol_m,
                               heading_tol_rad=cfg.kick_heading_tol_rad,
                               push_speed_mps=cfg.kick_push_speed_mps)
        self._inset = self.body.radius_m + 0.02      # targets keep the body on the field
        # at the ball, the centre half a radius inside the lines (half the body may be over):
        # a robot pressed at a line by another is pushed a radius and a half before it is off
        self._ball_inset = self.body.radius_m / 2
        # a field player's centre keeps this far from our defense area; the keeper clears what
        # lies that far and ``keeper_reach_m`` more from it
        self._area_clear = self.body.radius_m + cfg.area_gap_m
        self._keeper_zone = self._area_clear + cfg.keeper_reach_m
        self.tracker = GameTracker(team, cfg.in_play_distance_m, cfg.kickoff_timeout_s,
                                   cfg.free_kick_timeout_s)
        self.mem = _Memory()
        self.phase: Phase | None = None
        self.roles: dict[int, str] = {}
        self.sensors: dict[int, bool] = {}
        self.t_ns = 0

    # --- one tick ---------------------------------------------------------------------

    def tick(self, t_ns: int, world: WorldState, game: GameState | None,
             geometry: FieldGeometry | None = None,
             ball_sensors: Mapping[int, bool] | None = None) -> dict[int, Action]:
        """An action for each of our robots seen in ``world`` (robots not seen get none).

        ``ball_sensors``: robot id → whether its ball sensor sees the ball on the dribbler
        (fresh telemetry only; robots missing from it are judged from vision)."""
        if geometry is not None:
            self.geometry = geometry
        self.sensors = dict(ball_sensors or {})
        self.t_ns = t_ns
        seen = self._seen(world)
        ball_xy = None if world.ball is None else seen.ball
        phase = self.tracker.update(t_ns, game, ball_xy)
        self.phase = phase
        self._double_touch(phase, seen)
        if not seen.ours:
            return {}
        if phase.situation in (Situation.HALT, Situation.TIMEOUT):
            # a timeout too: people handle the robots, which must stay where they are put
            self.roles = dict.fromkeys(seen.ours, phase.situation.value)
            return {rid: Action(r.x_m, r.y_m, r.theta_rad, stop=True)
                    for rid, r in seen.ours.items()}
        keeper = phase.keeper if phase.keeper in seen.ours else None
        players, parked = self._on_field(seen, keeper, phase)
        out: dict[int, Action] = {}
        self.roles = {}
        # each leaves over the touch line it was nearest when sent off, and keeps to it
        sides = self.mem.park_sides = {rid: self.mem.park_sides.get(
            rid, 1 if seen.ours[rid].y_m > 0 else -1) for rid in parked}
        for k, rid in enumerate(parked):
            out[rid] = self._park(k, phase.own_side, sides[rid])
            self.roles[rid] = "parked"
        out.update(self._players(players, seen, phase))
        barred = self.mem.barred
        if barred in out and phase.situation is Situation.RUNNING:
            out[barred] = self._keep_off(out[barred], seen.ours[barred], seen.ball)
        if keeper is not None:                 # after the players: a keeper's clearance at our
            out[keeper] = self._keeper(seen, phase)      # free kick makes it the kicker
            self.roles.setdefault(keeper, "keeper")   # or "placer"
        self.mem.last_situation, self.mem.last_ours = phase.situation, phase.ours
        return {rid: self._off_their_area(rid, self._inside(rid, a, seen.ball), seen, phase)
                for rid, a in out.items()}

    def _seen(self, world: WorldState) -> _Seen:
        ours = {r.robot_id: r for r in world.robots
                if r.team == self.team and r.robot_id in self.ids}
        opp = np.array([(r.x_m, r.y_m) for r in world.robots if r.team != self.team],
                       float).reshape(-1, 2)
        if world.ball is not None:
            self.mem.ball = (world.ball.x_m, world.ball.y_m)
            ball_vel = np.array([world.ball.vx_mps, world.ball.vy_mps])
        else:
            ball_vel = np.zeros(2)
        ball = np.array(self.mem.ball if self.mem.ball is not None else (0.0, 0.0))
        for rid, held in self.sensors.items():
            r = ours.get(rid)
            if held and r is not None:    # on a dribbler, under the robot's top: not in view
                front = self.body.contact_m * np.array([math.cos(r.theta_rad),
                                                        math.sin(r.theta_rad)])
                ball = np.array([r.x_m, r.y_m]) + front
                ball_vel = np.array([r.vx_mps, r.vy_mps])
                self.mem.ball = (float(ball[0]), float(ball[1]))
                break
        return _Seen(ours, opp, ball, ball_vel)

    def _memory(self, rid: int) -> SkillMemory:
        return self.mem.skills.setdefault(rid, SkillMemory())

    def _on_field(self, seen: _Seen, keeper: int | None, phase: Phase) -> tuple[list[int],
                                                                                 list[int]]:
        """Field players and the robots that must leave (beyond ``max_allowed_bots``; the
        highest ids go, never the keeper)."""
        others = sorted(rid for rid in seen.ours if rid != keeper)
        if phase.max_robots is None:
            return others, []
        room = max(phase.max_robots - (keeper is not None), 0)
        return others[:room], others[room:]

    def _double_touch(self, phase: Phase, seen: _Seen) -> None:
        """Bar the robot that took our restart from the ball until someone else touched it."""
        m = self.mem
        restart = phase.situation in (Situation.KICKOFF, Situation.FREE_KICK, Situation.PENALTY)
        if restart and phase.ours:
            return
        if (phase.situation is Situation.RUNNING and m.last_ours
                and m.last_situation in (Situation.KICKOFF, Situation.FREE_KICK,
                                         Situation.PENALTY)):
            m.barred = m.kicker
        if phase.situation is not Situation.RUNNING:
            m.barred = None
            return
        if m.barred is None:
            return
        near = self.body.radius_m + self.body.ball_radius_m + self.cfg.touch_distance_m
        others = [np.array([r.x_m, r.y_m]) for rid, r in seen.ours.items() if rid != m.barred]
        others += list(seen.opponents)
        if any(math.dist(p, seen.ball) <= near for p in others):
            m.barred = None

    # --- the players ------------------------------------------------------------------

    def _players(self, players: list[int], seen: _Seen, phase: Phase) -> dict[int, Action]:
        if not players:
            return {}
        s = phase.situation
        ours = bool(phase.ours)
        if s is Situation.PLACEMENT and ours and phase.designated is not None:
            return self._placement(players, seen, phase)
        if s in (Situation.STOP, Situation.PLACEMENT) or (
                s is Situation.FREE_KICK and not ours):
            return self._formation(players, seen, phase, attacker_action=self._wait_at_ball)
        if s in (Situation.KICKOFF_PREP, Situation.KICKOFF):
            if ours:
                return self._formation(players, seen, phase, attacker_action=(
                    self._kickoff_line_up if s is Situation.KICKOFF_PREP else self._attack),
                    own_half=True)
            return self._formation(players, seen, phase, attacker_action=self._kickoff_wait,
                                   own_half=True)
        if s in (Situation.PENALTY_PREP, Situation.PENALTY):
            return self._penalty(players, seen, phase)
        return self._formation(players, seen, phase, attacker_action=self._attack)

    def _choose_attacker(self, players: list[int], seen: _Seen, phase: Phase) -> int:
        m = self.mem
        candidates = [rid for rid in players if rid != m.barred] or players
        times = {}
        for rid in candidates:
            r = seen.ours[rid]
            _, t = skills.intercept((r.x_m, r.y_m), seen.ball, seen.ball_vel, self.motion)
            times[rid] = t
        restart = phase.ours and phase.situation in _OUR_RESTARTS
        # taking a restart, the robot lined up keeps the kick unless another is far closer
        hysteresis = self.cfg.role_hysteresis_s * (4.0 if restart else 1.0)
        chosen = roles.pick_first(times, m.attacker, hysteresis)
        m.attacker = chosen
        if restart:
            m.kicker = chosen
        return chosen

    def _n_defenders(self, others: int) -> int:
        if self.cfg.defenders >= 0:
            return min(self.cfg.defenders, others)
        return min(max(1, (others + 1) // 2), 3, others)

    def _formation(self, players: list[int], seen: _Seen, phase: Phase, attacker_action,
                   own_half: bool = False) -> dict[int, Action]:
        """Attacker (its action from ``attacker_action``), defenders and supporters."""
        cfg, g, body = self.cfg, self.geometry, self.body
        attacker = self._choose_attacker(players, seen, phase)
        rest = [rid for rid in players if rid != attacker]
        n_def = self._n_defenders(len(rest))
        waiting = phase.ours is False and phase.situation is not Situation.RUNNING
        keep = cfg.stop_distance_m if phase.stopped or waiting else 1.0
        spots = roles.defender_spots(seen.ball, g, phase.own_side, n_def, body.radius_m,
                                     cfg.defender_gap_m)
        if phase.ours is False or phase.stopped:
            spots = [self._away_from_ball(p, seen.ball, cfg.stop_distance_m) for p in spots]
        circle = (g.center_circle_radius_m + body.radius_m + 0.1) if own_half else 0.0
        spots += roles.supporter_spots(seen.ball, g, phase.own_side, len(rest) - n_def,
                                       body.radius_m, keep, own_half_only=own_half,
                                       outside_circle_m=circle)
        assigned = roles.assign({rid: (seen.ours[rid].x_m, seen.ours[rid].y_m) for rid in rest},
                                spots, self.mem.spots, cfg.spot_hysteresis_m)
        self.mem.spots = assigned
        self.roles[attacker] = "attacker"          # the action may name it otherwise
        out = {attacker: attacker_action(attacker, seen, phase)}
        speed = self._stop_speed(phase)
        for rid, k in assigned.items():
            self._memory(rid).pushing = False           # a push of an earlier attack is over
            x, y = spots[k]
            out[rid] = skills.go_to(x, y, skills.face((x, y), seen.ball), max_speed_mps=speed)
            self.roles[rid] = "defender" if k < n_def else "supporter"
        return out

    @staticmethod
    def _stop_speed(phase: Phase) -> float | None:
        # our own placement: the rules cap nobody, yet the others keep STOP speed near it
        return 1.4 if phase.situation is Situation.PLACEMENT else None

    @staticmethod
    def _away_from_ball(p, ball, distance_m: float) -> tuple[float, float]:
        d = np.asarray(p, float) - ball
        n = math.hypot(*d)
        if n >= distance_m:
            return (float(p[0]), float(p[1]))
        q = ball + (d / n if n > 1e-6 else np.array([1.0, 0.0])) * distance_m
        return (float(q[0]), float(q[1]))

    # --- attacker actions -------------------------------------------------------------

    def _attack(self, rid: int, seen: _Seen, phase: Phase) -> Action:
        """Open play (and taking our restarts): receive a fast ball, else shoot, pass or chip."""
        cfg, g, body = self.cfg, self.geometry, self.body
        r = seen.ours[rid]
        xy = np.array([r.x_m, r.y_m])
        mem = self._memory(rid)
        ball = seen.ball
        restart = phase.situation in (Situation.KICKOFF, Situation.FREE_KICK, Situation.PENALTY)
        keeper = phase.keeper in seen.ours and phase.keeper != rid
        if g.in_defense_area(ball[0], ball[1], -phase.own_side) or (
                keeper and g.in_defense_area(ball[0], ball[1], phase.own_side,
                                             self._keeper_zone)):
            mem.pushing = False          # not ours to touch there: wait at its edge
            return self._edge_wait(xy, ball, phase)
        speed = math.hypot(*seen.ball_vel)
        if speed > cfg.receive_speed_mps and not restart:
            mem.pushing = False
            heading_away = float(seen.ball_vel @ (ball - xy)) > 0
            if not (heading_away and math.dist(xy, ball) < 0.3):
                return skills.receive(xy, ball, seen.ball_vel, body, self.motion)
        target, kick_speed, chip = self._kick_choice(rid, seen, phase)
        if phase.situation is Situation.PENALTY:   # the ball lies still until the kick: its
            seen = replace(seen, ball_vel=np.zeros(2))  # tracked speed is noise then
        kick = self._kick(xy, r.theta_rad, seen, target, kick_speed, chip, mem,
                          own_side=phase.own_side if rid != phase.keeper else None)
        if kick is None:                 # no line keeps the body out of our area: the keeper's
            mem.pushing = False
            return self._edge_wait(xy, ball, phase)
        return kick

    def _kick(self, xy, theta, seen: _Seen, target, speed, chip, mem: SkillMemory,
              own_side: int | None = None) -> Action | None:
        """The kick skill, with the kick line turned (up to 90°) when standing behind the ball
        would put the robot off the field, onto an opponent or, with ``own_side`` (a field
        player, our keeper playing), its body into our defense area while it lines up or
        touches the ball, or when the ball's line meets an opponent's body right at the ball (a
        ball against an opponent, kicked into it, went nowhere: the push was deflected, again
        and again, until the referee called no progress); None if no line keeps the body to
        the field and out of our area."""
        g, body = self.geometry, self.body
        ball = seen.ball
        base = skills.heading_of(np.asarray(target) - ball)
        reach = body.contact_m + self.tune.gap_m
        rel = seen.opponents - ball                               # (M, 2)
        lines = []                          # (line, its body keeps to the field and our area)
        for turn in (0.0, 0.3, -0.3, 0.6, -0.6, 1.0, -1.0, 1.5, -1.5):
            a = base + turn
            u = np.array([math.cos(a), math.sin(a)])
            behind, touch = ball - reach * u, ball - body.contact_m * u
            if skills.inside_field(behind[0], behind[1], g, self._ball_inset) and (
                    own_side is None or not any(
                        g.in_defense_area(p[0], p[1], own_side, self._area_clear)
                        for p in (behind, touch))):
                ahead, side = rel @ u, np.abs(rel @ np.array([-u[1], u[0]]))
                blocked = bool((((ahead > 0.0) & (ahead < self.tune.through_m + body.radius_m)
                                 & (side < body.radius_m))
                                | (np.hypot(*(seen.opponents - behind).T)
                                   < 2 * body.radius_m)).any())
                lines.append((blocked, turn, u))
        if lines:
            _, turn, u = min(lines, key=lambda line: line[0])   # the first free one, if any
            if turn:
                target = ball + u
        elif own_side is not None:
            return None
        return skills.kick(xy, theta, ball, seen.ball_vel, target, speed, body, mem, self.tune,
                           chip=chip, motion=self.motion)

    def _kick_choice(self, rid: int, seen: _Seen, phase: Phase):
        """(target, speed, chip): the open goal if the line is clear and in range and the mouth
        not too narrow, else a pass to a free supporter further up, else a cross from beside the
        goal, else a chip over the nearest blocker or a shot anyway."""
        cfg = self.cfg
        ball = seen.ball
        attack = -phase.own_side
        blockers = np.concatenate([seen.opponents, np.array(
            [(r.x_m, r.y_m) for i, r in seen.ours.items() if i != rid], float).reshape(-1, 2)])
        mem = self._memory(rid)
        target, clear = self._best_goal_point(ball, attack, blockers, mem.target)
        mem.target = (float(target[0]), float(target[1]))
        dist = math.dist(ball, target)
        if phase.situation is Situation.KICKOFF:
            if clear >= cfg.shot_clearance_m:
                return target, cfg.kickoff_speed_mps, False
            return target, cfg.chip_speed_mps, True      # over the robots in front
        penalty = phase.situation is Situation.PENALTY
        wide = not penalty and self._mouth_angle(ball, attack) < cfg.min_shot_angle_rad
        if clear >= cfg.shot_clearance_m and dist <= cfg.max_shot_distance_m and not wide:
            return target, cfg.shot_speed_mps, False
        if not penalty:
            mate = self._pass_target(rid, seen, attack, blockers)
            if mate is not None:
                return mate, cfg.pass_speed_mps, False
        if wide:
            return self._cross(ball, attack)
        near = self._nearest_on_line(ball, target, blockers)
        if near is not None and near < cfg.chip_blocker_within_m and dist > 2.0:
            return target, cfg.chip_speed_mps, True
        return target, cfg.shot_speed_mps, False

    def _mouth_angle(self, ball, attack: int) -> float:
        """The angle (rad) the opponent's goal mouth spans seen from the ball."""
        g = self.geometry
        dx = abs(attack * g.half_length_m - float(ball[0]))
        half = g.goal_width_m / 2
        return abs(math.atan2(half - float(ball[1]), dx) - math.atan2(-half - float(ball[1]), dx))

    def _cross(self, ball, attack: int):
        """(target, speed, chip) of a ball rolled from beside the goal to ``cross_gap_m`` in
        front of the opponent's defense area, at the speed that stops it there."""
        cfg, g = self.cfg, self.geometry
        spot = np.array([attack * (g.half_length_m - g.defense_depth_m - cfg.cross_gap_m), 0.0])
        need = math.sqrt(2.0 * cfg.ball_decel_mps2 * math.dist(ball, spot))
        return spot, min(max(need, 1.0), cfg.cross_speed_mps), False

    def _best_goal_point(self, ball, attack: int, blockers: np.ndarray,
                         previous=None) -> tuple[np.ndarray, float]:
        """The point of the goal mouth whose line from the ball passes furthest from every robot,
        and that clearance (robot body to ball edge); the point nearest ``previous`` counts
        ``TARGET_HYSTERESIS_M`` clearer, so the aim does not swing between equal choices."""
        g, body = self.geometry, self.body
        half = g.goal_width_m / 2 - body.ball_radius_m - 0.03
        ys = np.linspace(-half, half, 9)
        pts = np.column_stack([np.full(len(ys), attack * g.half_length_m), ys])
        if not len(blockers):
            k = int(np.argmin(np.abs(ys)))
            return pts[k], math.inf
        clear = _segment_clearance(ball, pts, blockers) - body.radius_m - body.ball_radius_m
        score = clear - 0.02 * np.abs(ys) / max(half, 1e-6)   # ties: nearer the middle
        if previous is not None and abs(previous[0] - pts[0, 0]) < 1e-6:
            score[int(np.argmin(np.abs(ys - previous[1])))] += TARGET_HYSTERESIS_M
        k = int(np.argmax(score))
        return pts[k], float(clear[k])

    def _pass_target(self, rid: int, seen: _Seen, attack: int, blockers: np.ndarray):
        """A teammate (not the keeper) further up the field with a clear line from the ball."""
        body = self.body
        best, best_x = None, -math.inf
        for i, r in seen.ours.items():
            if i == rid or i == (self.phase.keeper if self.phase else None):
                continue
            p = np.array([r.x_m, r.y_m])
            if (p[0] - seen.ball[0]) * attack < 0.5 or math.dist(p, seen.ball) > 5.0:
                continue
            others = np.array([q for q in blockers if math.dist(q, p) > 1e-6]).reshape(-1, 2)
            clear = (_segment_clearance(seen.ball, p[None], others)[0] - body.radius_m
                     - body.ball_radius_m) if len(others) else math.inf
            if clear >= 0.12 and p[0] * attack > best_x:
                best, best_x = p, p[0] * attack
        return best

    @staticmethod
    def _nearest_on_line(ball, target, blockers: np.ndarray) -> float | None:
        """Distance from the ball along the line to the nearest robot within 0.25 m of it."""
        if not len(blockers):
            return None
        d = skills.unit(np.asarray(target) - ball)
        rel = blockers - ball
        along = rel @ d
        lateral = np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0])
        hit = (along > 0) & (lateral < 0.25)
        return float(along[hit].min()) if hit.any() else None

    def _edge_wait(self, xy, ball, phase: Phase) -> Action:
        """Wait outside the defense area the ball is in, on its line to our goal: just outside
        ours, beyond their defenders' row at theirs."""
        g, body = self.geometry, self.body
        theirs = bool(g.in_defense_area(ball[0], ball[1], -phase.own_side))
        side = -phase.own_side if theirs else phase.own_side
        x0, x1, y0, y1 = g.defense_area(side)
        m = body.radius_m + (self.cfg.their_area_wait_m if theirs else 0.15)
        x = (x0 - m) if side > 0 else (x1 + m)
        y = float(np.clip(ball[1], y0 - m, y1 + m))
        if abs(ball[1]) > g.defense_width_m / 2 - 0.3:   # level with the area's side
            x = float(np.clip(ball[0], x0, x1))
            y = (y1 + m) if ball[1] > 0 else (y0 - m)
        return skills.go_to(x, y, skills.face((x, y), ball))

    def _wait_at_ball(self, rid: int, seen: _Seen, phase: Phase) -> Action:
        """STOP and the other team's free kick: wait ``stop_distance_m`` from the ball on its
        line to our goal (where their kick would go)."""
        self._memory(rid).pushing = False
        goal = np.array([phase.own_side * self.geometry.half_length_m, 0.0])
        a = skills.block_line(goal, seen.ball, self.cfg.stop_distance_m, seen.ball)
        # block_line measures from b (the ball) toward a (our goal)
        return replace(a, max_speed_mps=self._stop_speed(phase))

    def _kickoff_line_up(self, rid: int, seen: _Seen, phase: Phase) -> Action:
        """Our kick-off: behind the ball on our side, facing the other goal."""
        self._memory(rid).pushing = False
        attack = -phase.own_side
        d = np.array([attack, 0.0])
        p = seen.ball - d * (self.body.contact_m + self.tune.gap_m)
        p[0] = phase.own_side * max(p[0] * phase.own_side, self.body.radius_m * 0.5)
        return skills.go_to(p[0], p[1], skills.heading_of(d))

    def _kickoff_wait(self, rid: int, seen: _Seen, phase: Phase) -> Action:
        """Their kick-off: in our half, just outside the centre circle, facing the ball."""
        g = self.geometry
        x = phase.own_side * (g.center_circle_radius_m + self.body.radius_m + 0.1)
        return skills.go_to(x, 0.0, skills.face((x, 0.0), seen.ball))

    # --- special situations -----------------------------------------------------------

    def _placement(self, players: list[int], seen: _Seen, phase: Phase) -> dict[int, Action]:
        """Our ball placement: the robot nearest the ball carries it to the designated point
        (the keeper, ``_keeper``, a ball at or in our defense area, where no field player may
        go: one stood beside the area until the placement failed); the others keep the STOP
        distances."""
        carry = self._carry
        if self._keepers_ball(seen, phase):
            def carry(rid: int, seen: _Seen, phase: Phase) -> Action:
                r = seen.ours[rid]
                return self._edge_wait(np.array([r.x_m, r.y_m]), seen.ball, phase)
        return self._formation(players, seen, phase, attacker_action=carry)

    def _keepers_ball(self, seen: _Seen, phase: Phase) -> bool:
        """Whether the ball lies where only our keeper may take it (in or at our area)."""
        return phase.keeper in seen.ours and bool(self.geometry.in_defense_area(
            seen.ball[0], seen.ball[1], phase.own_side, self._keeper_zone))

    def _carry(self, rid: int, seen: _Seen, phase: Phase) -> Action:
        r = seen.ours[rid]
        self.roles[rid] = "placer"
        return skills.carry((r.x_m, r.y_m), r.theta_rad, seen.ball, seen.ball_vel,
                            phase.designated, self.body, self._memory(rid), self.tune,
                            self.cfg.carry_speed_mps, done_m=self.cfg.placement_done_m,
                            sensor=self.sensors.get(rid), t_s=self.t_ns / NS_PER_S,
                            reachable=self._reachable)

    def _reachable(self, x: float, y: float) -> bool:
        """Whether a robot centre can be at (x, y): inside the boundary walls with room, and
        its body clear of both goals' frames (a ball beside a goal's post behind the goal line
        was approached from inside the goal, which the planner keeps out of: the placement
        failed after 15 s)."""
        g = self.geometry
        ex, ey = g.outer_extent_m()
        room = self.body.radius_m + 0.08
        if not (abs(x) <= ex - room and abs(y) <= ey - room):
            return False
        back = g.half_length_m + g.goal_depth_m + g.goal_wall_thickness_m
        clear = self.body.radius_m + 0.02
        dx = max(g.half_length_m - abs(x), abs(x) - back, 0.0)
        dy = max(abs(y) - (g.goal_width_m / 2 + g.goal_wall_thickness_m), 0.0)
        return math.hypot(dx, dy) >= clear

    def _penalty(self, players: list[int], seen: _Seen, phase: Phase) -> dict[int, Action]:
        """Penalty: our kicker lines up behind the ball and shoots after the start; everyone
        else stands over 1 m behind the ball (on the kicker's side of it), until it is in play."""
        g, body = self.geometry, self.body
        ours = bool(phase.ours)
        out: dict[int, Action] = {}
        rest = players
        if ours:
            kicker = self._choose_attacker(players, seen, phase)
            rest = [rid for rid in players if rid != kicker]
            r, mem = seen.ours[kicker], self._memory(kicker)
            # lined up and at rest before it kicks: a kicker still sliding when it pushes through
            # loses the line and nudges the ball, which it may then not touch again
            settling = not mem.pushing and math.hypot(r.vx_mps, r.vy_mps) > SETTLED_MPS
            if phase.situation is Situation.PENALTY_PREP or settling:
                attack = -phase.own_side
                goal = np.array([attack * g.half_length_m, 0.0])
                d = skills.unit(goal - seen.ball)
                p = seen.ball - d * (body.contact_m + self.tune.gap_m)
                mem.pushing = False
                out[kicker] = skills.go_to(p[0], p[1], skills.heading_of(d))
            else:
                out[kicker] = self._attack(kicker, seen, phase)
            self.roles[kicker] = "attacker"
        # "behind the ball" is away from the goal being attacked
        behind = phase.own_side if ours else -phase.own_side
        others = max(len(seen.opponents) - 2, 0)      # their kicker and keeper stand elsewhere
        spots = roles.penalty_line_spots(seen.ball, g, behind, len(rest), body.radius_m, ours,
                                         others)
        assigned = roles.assign({rid: (seen.ours[rid].x_m, seen.ours[rid].y_m) for rid in rest},
                                spots, self.mem.spots, self.cfg.spot_hysteresis_m)
        self.mem.spots = assigned
        for rid, k in assigned.items():
            self._memory(rid).pushing = False           # a push of an earlier attack is over
            x, y = spots[k]
            out[rid] = skills.go_to(x, y, skills.face((x, y), seen.ball))
            self.roles[rid] = "supporter"
        return out

    def _keeper(self, seen: _Seen, phase: Phase) -> Action:
        """Between the ball and our goal; clears a slow ball out of our defense area (chip
        toward the other half); touching our goal line until their penalty is kicked (the
        rules' place for the keeper then)."""
        cfg, g, body = self.cfg, self.geometry, self.body
        rid = phase.keeper
        r = seen.ours[rid]
        xy = np.array([r.x_m, r.y_m])
        mem = self._memory(rid)
        ball = seen.ball
        if phase.situation is Situation.PLACEMENT and phase.ours and \
                phase.designated is not None and self._keepers_ball(seen, phase):
            return self._carry(rid, seen, phase)
        if phase.situation in (Situation.PENALTY_PREP, Situation.PENALTY) and not phase.ours:
            x = phase.own_side * (g.half_length_m - body.radius_m + 0.03)   # its back on the line
            half_mouth = g.goal_width_m / 2 - body.radius_m
            y = float(np.clip(ball[1], -half_mouth, half_mouth))
            return skills.go_to(x, y, skills.face((x, y), ball), avoid_ball=False)
        running = phase.situation is Situation.RUNNING or (
            phase.ours and phase.situation is Situation.FREE_KICK)
        slow = math.hypot(*seen.ball_vel) < 0.8
        if running and slow and g.in_defense_area(ball[0], ball[1], phase.own_side,
                                                  self._keeper_zone) \
                and self.mem.barred != rid:
            attack = -phase.own_side
            y = 0.6 * g.half_width_m * (1 if ball[1] >= 0 else -1)
            target = (attack * 0.3 * g.half_length_m, y)
            a = self._kick(xy, r.theta_rad, seen, target, cfg.clear_speed_mps, True, mem)
            if phase.situation is Situation.FREE_KICK:
                self.mem.kicker = rid
            return a
        mem.pushing = False
        return skills.keep_goal(xy, ball, seen.ball_vel, g, phase.own_side, body,
                                cfg.keeper_depth_m)

    def _park(self, k: int, own_side: int, touch_side: int) -> Action:
        """Leave the field: stand outside the touch line (at ``touch_side`` y) next to the
        half-way line."""
        g = self.geometry
        x = own_side * (0.3 + 0.3 * k)
        y = touch_side * (g.half_width_m + min(g.boundary_m / 2, 0.15))
        return skills.go_to(x, y, 0.0)

    def _inside(self, rid: int, a: Action, ball) -> Action:
        """Keep every target's robot body on the field, the ball's robots (kicking too) with
        their centre half a radius inside it (parked robots and the placer excepted), and have
        the planner keep every robot on the field (``keep_on_field``) but the parked ones and a
        placer while the ball lies off the field or at a line (it fetches the ball from wherever
        it is): a robot wholly off the field while the ball is in play is a foul, and
        collisions, pushes and overshoot need the margin."""
        role = self.roles.get(rid)
        if role == "parked" or (role == "placer" and not skills.inside_field(
                ball[0], ball[1], self.geometry, self.body.radius_m)):
            return replace(a, keep_on_field=False)
        if role == "placer":
            return a
        if a.stop:
            return a
        inset = (self._ball_inset if role in ("attacker", "keeper") or a.kick_speed_mps > 0
                 else self._inset)
        x, y = skills.clamp_to_field(a.x_m, a.y_m, self.geometry, inset)
        return a if (x, y) == (a.x_m, a.y_m) else replace(a, x_m=x, y_m=y)


    def _keep_off(self, a: Action, r: RobotState, ball) -> Action:
        """``a`` for the robot barred from the ball, unless it is within ``barred_clear_m`` of
        the ball or its straight line to ``a``'s place passes so close: then straight away from
        the ball to that distance, facing it, kicker off."""
        clear = self.cfg.barred_clear_m
        xy = np.array([r.x_m, r.y_m])
        away = xy - ball
        n = math.hypot(*away)
        way = _segment_clearance(xy, np.array([[a.x_m, a.y_m]]), ball[None])[0]
        if n >= clear and way >= clear:
            return a
        p = ball + (away / n if n > 1e-6 else np.array([-1.0, 0.0])) * clear
        return skills.go_to(p[0], p[1], skills.face(p, ball))

    def _off_their_area(self, rid: int, a: Action, seen: _Seen, phase: Phase) -> Action:
        """``a`` with a target (not a kick's push, a parked robot's or a placer's) that puts the
        body within the gap the rules ask now (``area_gap_m``, and ``restart_area_gap_m`` more
        in STOP and at our free kicks) of the opponent's defense area moved out of it: beside
        the area over the side the robot is on, else over its front. A robot waiting at the
        ball that went out next to their goal aimed inside the area, and its plan from beside
        the area (among opponents) took it in."""
        if a.stop or a.kick_speed_mps > 0 or self.roles.get(rid) in ("parked", "placer"):
            return a
        g, cfg = self.geometry, self.cfg
        side = -phase.own_side
        gap = cfg.area_gap_m + (cfg.restart_area_gap_m if phase.stopped or (
            phase.ours and phase.situation is Situation.FREE_KICK) else 0.0)
        m = self.body.radius_m + gap
        if not g.in_defense_area(a.x_m, a.y_m, side, m):
            return a
        x0, x1, y0, y1 = g.defense_area(side)
        r = seen.ours[rid]
        if r.y_m > y1:
            return replace(a, y_m=y1 + m)
        if r.y_m < y0:
            return replace(a, y_m=y0 - m)
        return replace(a, x_m=(x0 - m) if side > 0 else (x1 + m))


def _segment_clearance(a, ends: np.ndarray, points: np.ndarray) -> np.ndarray:
    """For each segment a → ends[k], the least distance from any of ``points`` (K,)."""
    a = np.asarray(a, float)
    d = ends - a                                            # (K, 2)
    length2 = np.maximum((d * d).sum(axis=1), 1e-12)
    rel = points[None, :, :] - a                            # (1, M, 2)
    t = np.clip((rel * d[:, None, :]).sum(axis=2) / length2[:, None], 0.0, 1.0)   # (K, M)
    closest = a + t[..., None] * d[:, None, :]
    return np.hypot(*(points[None] - closest).transpose(2, 0, 1)).min(axis=1)
