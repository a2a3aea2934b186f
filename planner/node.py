"""The planner on the bus: WorldState, goals, the referee, the radio's latency and the operator in,
RobotCommands and plans out.

Each tick (``planner.tick_hz``) the newest WorldState, the goals of ``{team}/planner/goal/*`` and
the referee's GameState go through ``MotionPlanner``; every robot that has a goal and has been
seen gets a body-velocity command on ``{team}/planner/command/{id}``. Robots without a goal are left
alone (a scenario or a skill may command them directly), except while the operator has stopped
the team: then every seen robot of ours brakes to rest and stands. The command latency is the
radio's measurement (``{team}/radio/latency``) once one arrived, ``planner.latency.radio_latency_s``
before. Each robot's plan goes out on ``{team}/planner/plan/{id}`` at ``planner.plan_rate_hz``.

Nothing a message holds may stop the node: goals that cannot be planned (a circle too tight for
the limits, coordinates far off the field) are counted and the robot brakes instead; robots,
balls and referee points far outside any field are ignored; a degenerate path (a line whose
ends coincide, one waypoint) is a pose goal at its point.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import operator
import time
from collections.abc import Mapping
from itertools import chain

import numpy as np

from control.config import RobotConfig
from core.bus import Bus
from core.clock import NS_PER_S
from core.geometry import FieldGeometry
from core.keys import FieldKeys, TeamKeys, key_id
from core.msgs import (
    CircleGoal,
    CommandLatency,
    GameState,
    LineGoal,
    MotionGoal,
    OperatorCommand,
    PlanSample,
    PoseGoal,
    RefCommand,
    RobotCommand,
    RobotPlan,
    StopGoal,
    WaypointsGoal,
    WorldState,
)
from planner.config import PlannerConfig
from planner.follow import Reference, reference_from_goal
from planner.motion import Goals, Mode, MotionPlanner, TickResult, build_obstacles, out_of_goals
from planner.rules import RobotRules, robot_rules

log = logging.getLogger(__name__)

#: Coordinates (m), speeds (m/s) and turn rates (rad/s) beyond these are no real robot's: the
#: robot, ball or goal that has them is ignored or refused.
MAX_COORD_M = 100.0
MAX_SPEED_MPS = 100.0
MAX_OMEGA_RADPS = 1000.0
#: The slowest speed limit planned with: a goal's smaller limit means standing nearly still.
MIN_SPEED_MPS = 1e-3
#: The longest path reference accepted (s): longer ones are refused, not planned for days.
MAX_REFERENCE_S = 3600.0
#: A world state stamped further than this from the tick (either way) is not planned from.
MAX_STATE_AGE_S = 1.0
#: |x|, |y|, |θ|, |vx|, |vy|, |ω| of a robot state the planner takes (θ is already wrapped).
_STATE_LIMITS = np.array([MAX_COORD_M, MAX_COORD_M, math.pi, MAX_SPEED_MPS, MAX_SPEED_MPS,
                          MAX_OMEGA_RADPS])
_STATE = operator.attrgetter("x_m", "y_m", "theta_rad", "vx_mps", "vy_mps", "omega_radps")
_WHO = operator.attrgetter("team", "robot_id")


class _Rejects:
    """Counts of rejected inputs by kind, logged at most once per second per kind."""

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}
        self._logged: dict[str, float] = {}

    def note(self, kind: str, detail: str) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1
        now = time.monotonic()
        if now - self._logged.get(kind, -math.inf) >= 1.0:
            self._logged[kind] = now
            log.warning("planner: %s rejected (%d so far): %s", kind, self.counts[kind], detail)

    @property
    def total(self) -> int:
        return sum(self.counts.values())


def _finite_within(limit: float, *values: float) -> bool:
    return all(math.isfinite(v) and abs(v) <= limit for v in values)


def _degenerate_point(target: LineGoal | WaypointsGoal) -> tuple[float, float] | None:
    """The single point of a path whose points all coincide (None for a real path)."""
    if isinstance(target, LineGoal):
        pts = [(target.x0_m, target.y0_m), (target.x1_m, target.y1_m)]
    else:
        pts = list(target.points_m)
    if not pts:
        return None
    x0, y0 = pts[0]
    if all(math.hypot(x - x0, y - y0) <= 1e-9 for x, y in pts):
        return (x0, y0)
    return None


def _goal_coords(target) -> tuple[float, ...]:
    """Every coordinate of a goal target (m)."""
    if isinstance(target, PoseGoal):
        return (target.x_m, target.y_m)
    if isinstance(target, LineGoal):
        return (target.x0_m, target.y0_m, target.x1_m, target.y1_m)
    if isinstance(target, CircleGoal):
        return (target.cx_m, target.cy_m, target.radius_m)
    if isinstance(target, WaypointsGoal):
        return tuple(c for p in target.points_m for c in p)
    return ()


class PlannerNode:
    """Owns the planner's bus traffic; ``tick(t_ns)`` is called at ``cfg.tick_hz``.

    ``robots``: one robot config per robot id of our team (wheel layout, radius and limits may
    differ per robot).
    """

    def __init__(self, bus: Bus, cfg: PlannerConfig, robots: Mapping[int, RobotConfig], team: str,
                 geometry: FieldGeometry, field_keys: FieldKeys | None = None,
                 team_keys: TeamKeys | None = None) -> None:
        self.bus = bus
        self.cfg = cfg
        self.team = team
        self.ids = sorted(robots)
        self.row = {rid: k for k, rid in enumerate(self.ids)}
        self.geometry = geometry
        self.keys = team_keys or TeamKeys(team)
        self.motion = MotionPlanner(cfg, robots)
        self.period_ns = round(NS_PER_S / cfg.tick_hz)
        self._world = bus.latest(self.keys.world, WorldState)
        self._goals = bus.latest(self.keys.goal("*"), MotionGoal,
                                 keys=[self.keys.goal(i) for i in self.ids])
        referee_key = (field_keys or FieldKeys()).referee
        self._referee = bus.latest(referee_key, GameState)
        self._referee_key = referee_key
        self._latency = bus.latest(self.keys.latency, CommandLatency)
        self._operator = bus.latest(self.keys.operator, OperatorCommand)
        self._command_keys = {rid: self.keys.command(rid) for rid in self.ids}
        self._plan_keys = {rid: self.keys.plan(rid) for rid in self.ids}
        self._plan_period_ns = round(NS_PER_S / cfg.plan_rate_hz)
        self._next_plan_ns: int | None = None
        self.goals: dict[int, MotionGoal] = {}
        self._refs: dict[int, tuple[MotionGoal, Reference | PoseGoal | StopGoal]] = {}
        self.rejects = _Rejects()
        self.tick_errors = 0
        self.last: TickResult | None = None
        self._plans_due: tuple[int, int, list[int]] | None = None   # (tick, t_eff, robots)
        self._rules_cache: tuple[tuple, RobotRules] | None = None
        self._goal_cache: tuple | None = None     # (stopped, seen.tobytes(), goals, what they give)

    @property
    def game(self) -> GameState | None:
        """The referee's last GameState (None before one arrived)."""
        return self._referee.get(self._referee_key)

    @property
    def command_latency_s(self) -> float:
        """The command latency the planner leads by now (measured, or the configured prior)."""
        return self.motion.command_latency_s

    @property
    def stopped(self) -> bool:
        """True while the operator's last word for our team is stop."""
        op = self._operator.get(self.keys.operator)
        return op is not None and op.stop

    def _own_side(self, game: GameState | None) -> int:
        """−1 when our goal is at −x. Without a referee, blue defends −x and yellow +x."""
        blue_positive = game.blue_on_positive_half if game is not None else False
        ours_positive = blue_positive if self.team == "blue" else not blue_positive
        return 1 if ours_positive else -1

    def tick(self, t_ns: int, plans: bool = True) -> None:
        """One planning tick at ``t_ns``; an unexpected failure is counted and logged, every
        robot is sent a stop, and the planner starts afresh next tick.

        ``plans`` False leaves the tick's plans (for viewers, at ``plan_rate_hz``) to a later
        ``publish_plans``: a lock-step stack calls it after the radio's tick, so that building
        11 plans (≈ 0.5 ms every ``plan_rate_hz``) does not delay the wheel packets."""
        try:
            self._tick(t_ns)
            if plans:
                self.publish_plans()
        except Exception:
            self.tick_errors += 1
            log.exception("planner: tick at %d ns failed (%d so far); robots stopped",
                          t_ns, self.tick_errors)
            self.motion.reset()
            self._refs.clear()
            self._rules_cache = self._goal_cache = None
            self._plans_due = None
            for rid in self.goals:
                self.bus.publish(self._command_keys[rid], RobotCommand(
                    t_ns=t_ns, robot_id=rid, vx_mps=0.0, vy_mps=0.0, omega_radps=0.0))

    def _take_inputs(self) -> None:
        for key, goal in self._goals.take().items():
            rid = key_id(key)
            if rid not in self.row or rid != goal.robot_id:
                self.rejects.note("goal key", f"{key!r} carries a goal for robot {goal.robot_id}")
                continue
            self.goals[rid] = goal
        est = self._latency.get(self.keys.latency)
        if est is not None:
            latency = est.one_way_s
            if latency > self.cfg.latency.max_radio_latency_s:
                self.rejects.note("latency", f"{latency} s is above "
                                             f"{self.cfg.latency.max_radio_latency_s} s")
                latency = self.cfg.latency.max_radio_latency_s
            self.motion.command_latency_s = latency

    def _tick(self, t_ns: int) -> None:
        self._take_inputs()
        stopped = self.stopped
        world = self._world.get(self.keys.world)
        if world is None or not (self.goals or stopped):
            return
        if abs(t_ns - world.t_ns) > MAX_STATE_AGE_S * NS_PER_S:
            self.rejects.note("world state", f"stamped {(world.t_ns - t_ns) / NS_PER_S:.3g} s "
                                             "from now")
            return
        pose, vel, seen, opp_xy, opp_vel = self._robot_arrays(world)
        game = self._referee.get(self._referee_key)
        command = game.command if game is not None else RefCommand.FORCE_START
        keeper = (0 if game is None else
                  game.goalkeeper_blue if self.team == "blue" else game.goalkeeper_yellow)
        ball = world.ball
        if ball is not None and not (_finite_within(MAX_COORD_M, ball.x_m, ball.y_m)
                                     and _finite_within(MAX_SPEED_MPS, ball.vx_mps, ball.vy_mps)):
            self.rejects.note("ball state", f"ball at ({ball.x_m}, {ball.y_m})")
            ball = None
        ball_xy = None if ball is None else (ball.x_m, ball.y_m)
        ball_vel = None if ball is None else (ball.vx_mps, ball.vy_mps)
        goals, avoid_ball, on_field, commanded = self._goal_arrays(pose, seen, stopped)
        goals = out_of_goals(goals, pose, seen, self.geometry, self.motion.radius_m,
                             self.cfg.avoid.goal_margin_m + self.cfg.avoid.margin_m)
        rules = self._rules(command, keeper, ball_xy, avoid_ball, self._placement(game, ball_xy),
                            stopped)
        obstacles = build_obstacles(self.cfg, self.geometry, self._own_side(game), rules, pose,
                                    vel, seen, opp_xy, opp_vel, ball_xy, ball_vel,
                                    own_radius_m=self.motion.radius_m, on_field=on_field)
        res = self.motion.tick(t_ns, world.t_ns, pose, vel, seen, goals, rules, obstacles,
                               opponents=(opp_xy, opp_vel))
        self.last = res
        may_kick = not stopped and command not in (RefCommand.HALT, RefCommand.STOP)
        body, row, keys, publish = res.body.tolist(), self.row, self._command_keys, self.bus.publish
        goals_of = self.goals if may_kick else {}
        t_eff = res.t_eff_ns
        for rid in commanded:
            vx, vy, om = body[row[rid]]
            goal = goals_of.get(rid)
            publish(keys[rid], RobotCommand(
                t_ns=t_eff, robot_id=rid, vx_mps=vx, vy_mps=vy, omega_radps=om,
                kick_speed_mps=0.0 if goal is None else goal.kick_speed_mps,
                chip=goal is not None and goal.chip,
                dribbler_pct=0.0 if goal is None else goal.dribbler_pct))
        self._plans_due = (t_ns, res.t_eff_ns, commanded)

    def _rules(self, command: RefCommand, keeper: int, ball_xy, avoid_ball: np.ndarray,
               placement, stopped: bool) -> RobotRules:
        """The tick's ``robot_rules`` (halting every robot while the operator has stopped the
        team); last tick's, arrays read-only, while nothing they depend on changed (the referee
        command, the keeper, who keeps clear of the ball, the operator's stop, and the ball's
        place only for an opponent's placement corridor): they change a few times a game, and
        building them costs ~20 us a tick."""
        key = (command, keeper, avoid_ball.tobytes(), stopped, placement,
               None if placement is None else ball_xy)
        if self._rules_cache is not None and self._rules_cache[0] == key:
            return self._rules_cache[1]
        rules = robot_rules(command, self.team, self.ids, keeper, rules=self.cfg.rules,
                            limits=self.cfg.limits,
                            defense_margin_m=self.cfg.avoid.defense_margin_m,
                            ball_xy=ball_xy, avoid_ball=avoid_ball, placement_target=placement)
        if stopped:
            rules = dataclasses.replace(rules, halt=True)
        for array in (rules.speed_cap_mps, rules.plan_speed_mps, rules.ball_clearance_m,
                      rules.own_defense):
            array.flags.writeable = False
        self._rules_cache = (key, rules)
        return rules

    def publish_plans(self, t_ns: int | None = None) -> None:
        """The last tick's plans, if it left any and they are due (after ``tick(t, plans=
        False)``); ``t_ns`` is unused (a ``Lockstep`` task passes the step's instant)."""
        due, self._plans_due = self._plans_due, None
        if due is not None:
            self._publish_plans(*due)

    def _robot_arrays(self, world: WorldState):
        """Our robots' pose and field velocity (N, 3) by row, which of them were seen (N,), and
        the opponents' positions and velocities (M, 2), from ``world``: one array pass over
        the robots (every frame, 22 of them), robots beyond ``MAX_*`` counted and left out."""
        n = len(self.ids)
        ours = np.zeros((n, 6))
        seen = np.zeros(n, bool)
        robots = world.robots
        if not robots:
            return ours[:, :3], ours[:, 3:], seen, np.zeros((0, 2)), np.zeros((0, 2))
        row, team = self.row, self.team
        m = len(robots)
        # fromiter over a flat chain of C-level attribute tuples: np.array of a list of tuples
        # costs 4 x more, a generator of tuples 2 x more
        state = np.fromiter(chain.from_iterable(map(_STATE, robots)), float, 6 * m).reshape(m, 6)
        ok = None                       # all within the limits: the usual world, no mask
        if not (np.abs(state) <= _STATE_LIMITS).all():
            # θ wrapped to [-π, π] as math.remainder does; it is the identity there (the quotient
            # rounds to 0), so only the rare θ beyond π is wrapped, one by one, bit for bit
            for k in np.flatnonzero(np.abs(state[:, 2]) > math.pi):
                state[k, 2] = math.remainder(state[k, 2], 2 * math.pi)
            within = (np.abs(state) <= _STATE_LIMITS).all(axis=1)
            for k in np.flatnonzero(~within):
                r = robots[k]
                self.rejects.note("robot state", f"{r.team} {r.robot_id} at ({r.x_m}, {r.y_m})")
            ok = within.tolist()
        # which are ours (by row) and which theirs, in one Python pass: numpy masks over 22
        # robots cost more than the loop (each call ~2 us here)
        mine, mine_rows, theirs = [], [], []
        for k, (t, i) in enumerate(map(_WHO, robots)):
            if ok is not None and not ok[k]:
                continue
            if t != team:
                theirs.append(k)
            elif (r := row.get(i)) is not None:
                mine.append(k)
                mine_rows.append(r)
        ours[mine_rows] = state[mine]
        seen[mine_rows] = True
        their = state[theirs]
        return ours[:, :3].copy(), ours[:, 3:].copy(), seen, their[:, :2], their[:, 3:5]

    def _publish_plans(self, t_ns: int, t_eff_ns: int, commanded: list[int]) -> None:
        """Each commanded robot's plan to its end (``RobotPlan``: ``plan_samples`` poses, the
        last at the plan's end, so its ``dt_s`` is the time left), at ``plan_rate_hz``."""
        if self._next_plan_ns is not None and t_ns < self._next_plan_ns:
            return
        self._next_plan_ns = t_ns + self._plan_period_ns
        planned = self.motion.planned_poses(t_eff_ns, self.cfg.plan_samples)
        if planned is None:
            return
        dt, poses = planned
        for rid in commanded:
            k = self.row[rid]
            self.bus.publish(self._plan_keys[rid], RobotPlan(
                t_ns=t_eff_ns, robot_id=rid,
                samples=tuple(PlanSample(dt_s=d, x_m=x, y_m=y, theta_rad=th)
                              for d, (x, y, th) in zip(dt[k].tolist(), poses[k].tolist(),
                                                       strict=True))))

    def _placement(self, game: GameState | None, ball_xy) -> tuple[float, float] | None:
        if game is None or game.designated_x_m is None or game.designated_y_m is None:
            return None
        if not _finite_within(MAX_COORD_M, game.designated_x_m, game.designated_y_m):
            self.rejects.note("placement", f"({game.designated_x_m}, {game.designated_y_m})")
            return None
        return (game.designated_x_m, game.designated_y_m)

    def _target(self, rid: int, goal: MotionGoal, robot_xy) -> Reference | PoseGoal | StopGoal:
        """What robot ``rid`` is to do for ``goal``: a path reference, a pose or a stop (a goal
        that cannot be planned is counted and becomes a stop)."""
        t = goal.target
        if not _finite_within(MAX_COORD_M, *_goal_coords(t)):
            self.rejects.note("goal", f"robot {rid}: coordinates beyond {MAX_COORD_M} m")
            return StopGoal()
        if isinstance(t, PoseGoal | StopGoal):
            return t
        if isinstance(t, LineGoal | WaypointsGoal):
            point = _degenerate_point(t)
            if point is not None:
                return PoseGoal(x_m=point[0], y_m=point[1], theta_rad=t.theta_rad)
        cap = goal.max_speed_mps
        try:
            ref = reference_from_goal(t, robot_xy, self.cfg.limits,
                                      None if cap is None else max(cap, MIN_SPEED_MPS))
            if not ref.duration_s <= MAX_REFERENCE_S:
                raise ValueError(f"the path takes {ref.duration_s:.3g} s, more than "
                                 f"{MAX_REFERENCE_S:g} s")
        except ValueError as exc:
            self.rejects.note("goal", f"robot {rid}: {exc}")
            return StopGoal()
        return ref

    def _goal_arrays(self, pose: np.ndarray, seen: np.ndarray, stopped: bool):
        """MotionPlanner goals, ball-avoid and keep-on-field flags and the ids to command, from
        the goal messages (every seen robot brakes while the operator has stopped the team).

        What they give is made again only when a goal message, the robots seen or the stop
        changed (a goal lasts a second or more, a tick is 10 ms); every tick only the targets
        of the robots without a pose goal (their own pose) are new."""
        goals = tuple(self.goals.get(rid) for rid in self.ids)
        cached = self._goal_cache
        seen_now = seen.tobytes()   # (N,) bools: equal bytes, equal arrays (array_equal ~4 us)
        if (cached is None or cached[0] != stopped or cached[1] != seen_now
                or any(a is not b for a, b in zip(cached[2], goals, strict=True))):
            cached = self._goal_cache = (stopped, seen_now, goals,
                                         self._goal_plan(pose, seen, stopped))
        mode, posed, base, refs, avoid, avoid_ball, on_field, max_speed, commanded = cached[3]
        target = np.where(posed[:, None], base, pose)
        return Goals(mode, target, refs, avoid, max_speed), avoid_ball, on_field, commanded

    def _goal_plan(self, pose: np.ndarray, seen: np.ndarray, stopped: bool) -> tuple:
        """What ``_goal_arrays`` gives, its arrays read-only (kept from tick to tick), with
        the pose-goal rows ``posed`` and their targets ``base`` in place of ``target``."""
        n = len(self.ids)
        mode = np.full(n, int(Mode.BRAKE))
        base = np.zeros((n, 3))
        refs: list[Reference | None] = [None] * n
        avoid = np.ones(n, bool)
        avoid_ball = np.zeros(n, bool)
        on_field = np.zeros(n, bool)
        max_speed = np.full(n, np.inf)
        commanded = []
        ids = self.ids if stopped else self.goals
        for rid in ids:
            k = self.row[rid]
            if not seen[k]:
                continue
            commanded.append(rid)
            goal = self.goals.get(rid)
            if goal is None or stopped:
                continue
            avoid_ball[k] = goal.avoid_ball
            on_field[k] = goal.keep_on_field
            if goal.max_speed_mps is not None:
                max_speed[k] = max(goal.max_speed_mps, MIN_SPEED_MPS)
            cached = self._refs.get(rid)
            if cached is None or cached[0] is not goal:
                cached = (goal, self._target(rid, goal, pose[k, :2]))
                self._refs[rid] = cached
            t = cached[1]
            if isinstance(t, PoseGoal):
                mode[k] = Mode.POSE
                base[k] = (t.x_m, t.y_m, math.remainder(t.theta_rad, 2 * math.pi))
            elif not isinstance(t, StopGoal):
                mode[k] = Mode.PATH
                refs[k] = t
        posed = mode == Mode.POSE
        for array in (mode, posed, base, avoid, avoid_ball, on_field, max_speed):
            array.flags.writeable = False
        return (mode, posed, base, tuple(refs), avoid, avoid_ball, on_field, max_speed,
                sorted(commanded))
