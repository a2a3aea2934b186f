"""The planner on the bus: WorldState, goals and the referee in, RobotCommands out.

Each tick (``planner.tick_hz``) the newest WorldState, the goals of ``{team}/planner/goal/*`` and
the referee's GameState go through ``MotionPlanner``; every robot that has a goal and has been
seen gets a body-velocity command on ``{team}/planner/command/{id}``. Robots without a goal are left
alone (a scenario or a skill may command them directly).
"""

from __future__ import annotations

import numpy as np

from control.config import RobotConfig
from core.bus import Bus
from core.clock import NS_PER_S
from core.geometry import FieldGeometry
from core.keys import FieldKeys, TeamKeys, key_id
from core.msgs import (
    GameState,
    MotionGoal,
    PoseGoal,
    RefCommand,
    RobotCommand,
    StopGoal,
    WorldState,
)
from planner.config import PlannerConfig
from planner.follow import Reference, reference_from_goal
from planner.motion import Goals, Mode, MotionPlanner, TickResult, build_obstacles
from planner.rules import robot_rules


class PlannerNode:
    """Owns the planner's bus traffic; ``tick(t_ns)`` is called at ``cfg.tick_hz``."""

    def __init__(self, bus: Bus, cfg: PlannerConfig, robot: RobotConfig, team: str,
                 robot_ids: list[int], geometry: FieldGeometry,
                 field_keys: FieldKeys | None = None, team_keys: TeamKeys | None = None) -> None:
        self.bus = bus
        self.cfg = cfg
        self.team = team
        self.ids = sorted(robot_ids)
        self.row = {rid: k for k, rid in enumerate(self.ids)}
        self.geometry = geometry
        self.keys = team_keys or TeamKeys(team)
        self.motion = MotionPlanner(cfg, robot, len(self.ids))
        self.period_ns = round(NS_PER_S / cfg.tick_hz)
        self._world = bus.latest(self.keys.world, WorldState)
        self._goals = bus.latest(self.keys.goal("*"), MotionGoal,
                                 keys=[self.keys.goal(i) for i in self.ids])
        referee_key = (field_keys or FieldKeys()).referee
        self._referee = bus.latest(referee_key, GameState)
        self._referee_key = referee_key
        self._command_keys = {rid: self.keys.command(rid) for rid in self.ids}
        self.goals: dict[int, MotionGoal] = {}
        self._refs: dict[int, tuple[MotionGoal, Reference]] = {}
        self.last: TickResult | None = None

    def _own_side(self, game: GameState | None) -> int:
        """−1 when our goal is at −x. Without a referee, blue defends −x and yellow +x."""
        blue_positive = game.blue_on_positive_half if game is not None else False
        ours_positive = blue_positive if self.team == "blue" else not blue_positive
        return 1 if ours_positive else -1

    def tick(self, t_ns: int) -> None:
        for key, goal in self._goals.take().items():
            rid = key_id(key)
            if rid in self.row:
                self.goals[rid] = goal
        world = self._world.get(self.keys.world)
        if world is None or not self.goals:
            return
        n = len(self.ids)
        pose = np.zeros((n, 3))
        vel = np.zeros((n, 3))
        seen = np.zeros(n, bool)
        opp_xy, opp_vel = [], []
        for r in world.robots:
            if r.team == self.team and r.robot_id in self.row:
                k = self.row[r.robot_id]
                pose[k] = (r.x_m, r.y_m, r.theta_rad)
                vel[k] = (r.vx_mps, r.vy_mps, r.omega_radps)
                seen[k] = True
            elif r.team != self.team:
                opp_xy.append((r.x_m, r.y_m))
                opp_vel.append((r.vx_mps, r.vy_mps))
        game = self._referee.get(self._referee_key)
        command = game.command if game is not None else RefCommand.FORCE_START
        keeper = (0 if game is None else
                  game.goalkeeper_blue if self.team == "blue" else game.goalkeeper_yellow)
        ball = world.ball
        ball_xy = None if ball is None else (ball.x_m, ball.y_m)
        ball_vel = None if ball is None else (ball.vx_mps, ball.vy_mps)
        goals, avoid_ball, commanded = self._goal_arrays(pose, seen)
        rules = robot_rules(command, self.team, self.ids, keeper, rules=self.cfg.rules,
                            limits=self.cfg.limits,
                            defense_margin_m=self.cfg.avoid.defense_margin_m,
                            ball_xy=ball_xy, avoid_ball=avoid_ball,
                            placement_target=self._placement(game))
        obstacles = build_obstacles(self.cfg, self.geometry, self._own_side(game), rules, pose,
                                    vel, seen, np.asarray(opp_xy).reshape(-1, 2),
                                    np.asarray(opp_vel).reshape(-1, 2), ball_xy, ball_vel)
        res = self.motion.tick(t_ns, world.t_ns, pose, vel, seen, goals, rules, obstacles)
        self.last = res
        for rid in commanded:
            vx, vy, om = res.body[self.row[rid]]
            self.bus.publish(self._command_keys[rid], RobotCommand(
                t_ns=res.t_eff_ns, robot_id=rid, vx_mps=float(vx), vy_mps=float(vy),
                omega_radps=float(om)))

    @staticmethod
    def _placement(game: GameState | None) -> tuple[float, float] | None:
        if game is None or game.designated_x_m is None or game.designated_y_m is None:
            return None
        return (game.designated_x_m, game.designated_y_m)

    def _goal_arrays(self, pose: np.ndarray, seen: np.ndarray):
        """MotionPlanner goals, ball-avoid flags and the ids to command, from the goal messages."""
        n = len(self.ids)
        mode = np.full(n, int(Mode.BRAKE))
        target = pose.copy()
        refs: list[Reference | None] = [None] * n
        avoid = np.ones(n, bool)
        avoid_ball = np.zeros(n, bool)
        max_speed = np.full(n, np.inf)
        commanded = []
        for rid, goal in self.goals.items():
            k = self.row[rid]
            if not seen[k]:
                continue
            commanded.append(rid)
            avoid_ball[k] = goal.avoid_ball
            if goal.max_speed_mps is not None:
                max_speed[k] = goal.max_speed_mps
            t = goal.target
            if isinstance(t, PoseGoal):
                mode[k] = Mode.POSE
                target[k] = (t.x_m, t.y_m, t.theta_rad)
            elif isinstance(t, StopGoal):
                mode[k] = Mode.BRAKE
            else:
                cached = self._refs.get(rid)
                if cached is None or cached[0] is not goal:
                    cached = (goal, reference_from_goal(t, pose[k, :2], self.cfg.limits,
                                                        goal.max_speed_mps))
                    self._refs[rid] = cached
                mode[k] = Mode.PATH
                refs[k] = cached[1]
        return Goals(mode, target, tuple(refs), avoid, max_speed), avoid_ball, commanded
