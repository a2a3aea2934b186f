"""One planner tick for a team: rules → goals → latency prediction → plans (with avoidance) →
body-velocity commands. Pure: time comes in as arguments, nothing reads a clock or the bus.

Per robot the planner keeps a *reference*: the plan made last tick. Each tick it replans from the
reference state at the instant the new command takes effect (position, velocity and acceleration
continuous, so replanning at 100 Hz does not restart the jerk ramp), unless the predicted robot is
further than ``reseed_error_m`` / ``reseed_error_rad`` from it; then it replans from the predicted
state. The command is the new plan's feed-forward plus feedback on (reference − predicted pose).

A robot that continues its reference towards the same goal with the same limits and avoid flag
keeps its translation plan, shifted in time (what a time-optimal replan from a state on it would
give), as long as it stays collision-free against this tick's obstacles; each robot is
replanned anyway every ``replan_ticks`` ticks, the robots in turn. A robot's rotation is kept
with its translation when its goal heading is unchanged.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from control.config import RobotConfig
from control.kinematics import TeamWheels, WheelLayout, body_to_world, world_to_body
from core import patterns
from core.clock import NS_PER_S
from core.geometry import FieldGeometry, wrap_angle
from planner.avoid import Avoider, field_boxes, no_obstacles, push_out
from planner.command import robot_commands
from planner.config import PlannerConfig
from planner.follow import Reference
from planner.jit import kernels
from planner.limits import Limits2D, brake_limits
from planner.obstacles import Boxes, Capsules, Circles, FieldKeepIn, KeepIn, Obstacles
from planner.predict import LatencyPredictor
from planner.rules import RobotRules
from planner.segments import Plan, Segments, concat_plans
from planner.solver import RuckigSolver
from planner.wheels import translation_cap, wheel_rows


class Mode(IntEnum):
    """What a robot is doing: drive to a pose, follow a path reference, or brake to rest."""

    POSE = 0
    PATH = 1
    BRAKE = 2


_POSE, _PATH, _BRAKE = int(Mode.POSE), int(Mode.PATH), int(Mode.BRAKE)  # plain ints compare faster


@dataclass(frozen=True)
class Goals:
    """Per robot (N): the mode, the target pose (N, 3) for POSE, the reference for PATH (a new
    reference object restarts following), whether to avoid obstacles, and an optional speed
    limit (N,) of the goal (inf: none)."""

    mode: np.ndarray
    pose: np.ndarray
    refs: tuple[Reference | None, ...] = ()
    avoid: np.ndarray | None = None
    max_speed_mps: np.ndarray | None = None

    @staticmethod
    def poses(pose, avoid: bool = True) -> Goals:
        """Every robot drives to its row of ``pose`` (N, 3)."""
        p = np.asarray(pose, dtype=float)
        return Goals(np.zeros(len(p), int), p, (None,) * len(p), np.full(len(p), avoid))


@dataclass(frozen=True)
class TickResult:
    """Output of one tick, all (N, ·): robot-frame command (wheel-saturated), the same in the field
    frame, the reference and predicted pose at the effective instant, time left to the goal,
    whether a detour was taken, first predicted collision (inf: none), candidates tried, the
    effective instant, and which robots kept last tick's translation plan."""

    body: np.ndarray
    field: np.ndarray
    ref_pose: np.ndarray
    pred_pose: np.ndarray
    eta_s: np.ndarray
    detour: np.ndarray
    t_hit_s: np.ndarray
    candidates: int
    t_eff_ns: int
    held: np.ndarray


@dataclass
class _Follow:
    ref: Reference | None = None
    t0_ns: int = 0
    started: bool = False
    arrived_ns: int | None = None


@dataclass(frozen=True)
class _Reference:
    """Last tick's plan per robot (N): translation ``xy``, rotation ``theta``, from ``t0_ns``,
    with its state (pose, velocity, acceleration (N, 3)) already sampled at ``next_ns``."""

    xy: Plan
    theta: Segments
    t0_ns: int
    valid: np.ndarray
    next_ns: int
    next_state: tuple[np.ndarray, np.ndarray, np.ndarray]


def build_obstacles(cfg: PlannerConfig, geometry: FieldGeometry, own_side: int, rules: RobotRules,
                    own_pose, own_vel, own_visible, opp_xy, opp_vel, ball_xy=None,
                    ball_vel=None, own_radius_m=None, opp_radius_m=None,
                    on_field=None) -> Obstacles:
    """The obstacle set of one tick for our N robots (radii ``own_radius_m`` (N,); default, and
    the opponents' ``opp_radius_m``: ``RobotConfig``'s).

    Circles: our other robots (first, ``team`` = N of them; ``MotionPlanner`` replaces them by
    their plans) and the opponents, moving at their velocity, and the ball when a robot must keep
    clear of it (one circle per distinct clearance). Boxes: our defense area (robots the
    rules keep out), the opponent's (everyone, with the rule margin), both goals. A capsule for
    an opponent ball placement. Keep-in: inside the boundary walls, and for the robots
    ``on_field`` (N,) marks, a box of their own at the field lines (``field_keep_in``).
    """
    a = cfg.avoid
    own = np.asarray(own_pose, float)[:, :2]
    n = len(own)
    default_r = patterns.ROBOT_RADIUS_M      # RobotConfig's default, without building one a tick
    own_r = np.full(n, default_r) if own_radius_m is None else np.asarray(own_radius_m, float)
    opp = np.asarray(opp_xy, float).reshape(-1, 2)
    centres = [own, opp]
    vels = [np.asarray(own_vel, float)[:, :2], np.asarray(opp_vel, float).reshape(-1, 2)]
    radius = [own_r, np.full(len(opp), default_r if opp_radius_m is None else opp_radius_m)]
    own_mask = _others(n) & np.asarray(own_visible, bool)[None, :]
    masks = [own_mask, np.ones((n, len(opp)), bool)]
    clear = rules.ball_clearance_m
    if ball_xy is not None:
        bv = np.zeros(2) if ball_vel is None else np.asarray(ball_vel, float)
        for c in sorted(set(clear[clear > 0].tolist())):
            centres.append(np.asarray(ball_xy, float).reshape(1, 2))
            vels.append(bv.reshape(1, 2))
            radius.append(np.array([c]))
            masks.append((clear == c)[:, None])
    rects, rect_margin, keep_in = _field_rects(geometry, own_side, a.goal_margin_m,
                                               a.defense_margin_m, rules.opp_defense_margin_m)
    rect_mask = np.ones((n, 4), bool)
    rect_mask[:, 0] = rules.own_defense
    kinds = [Circles(np.concatenate(centres), np.concatenate(vels), np.concatenate(radius),
                     a.margin_m, a.margin_growth_mps, a.obstacle_predict_s,
                     np.concatenate(masks, axis=1)),
             Boxes(rects, rect_margin, rect_mask)]
    if rules.placement is not None:
        kinds.append(Capsules(np.array([[*rules.placement, rules.placement_distance_m]]),
                              a.margin_m, np.ones((n, 1), bool)))
    kinds.append(KeepIn(keep_in, a.boundary_margin_m, np.ones((n, 1), bool)))
    if on_field is not None and np.asarray(on_field).any():
        kinds.append(field_keep_in(geometry, own_r, a.field_overhang_m, on_field))
    return Obstacles(own_r, tuple(kinds), team=n)


@functools.cache
def _others(n: int) -> np.ndarray:
    """(n, n) True off the diagonal, read-only: each robot's mask of the others (kept: built
    every tick it cost more than the rest of the circles' masks)."""
    mask = ~np.eye(n, dtype=bool)
    mask.flags.writeable = False
    return mask


@functools.lru_cache(maxsize=64)
def _field_rects(geometry: FieldGeometry, own_side: int, goal_margin_m: float,
                 defense_margin_m: float, opp_defense_margin_m: float):
    """The boxes of ``build_obstacles`` (own and opponent defense area, own and opponent goal)
    with their margins, and the keep-in box, read-only: they change when the field, the side
    or a rule margin does, a few times a game, not every tick."""
    boxes, keep_in = field_boxes(geometry, own_side, goal_margin_m)
    rects = np.array([boxes["own_defense"], boxes["opp_defense"], boxes["own_goal"],
                      boxes["opp_goal"]])
    margins = np.array([defense_margin_m, opp_defense_margin_m, goal_margin_m, goal_margin_m])
    for array in (rects, margins, keep_in):
        array.flags.writeable = False
    return rects, margins, keep_in


#: How fast a robot found inside a goal backs out through its mouth (m/s).
GOAL_EXIT_SPEED_MPS = 1.0


def out_of_goals(goals: Goals, pose, visible, geometry: FieldGeometry, radius_m,
                 margin_m: float) -> Goals:
    """``goals`` with each driving robot whose centre lies inside a goal (behind its line,
    between its side walls) sent straight out through the mouth first: to ``margin_m`` clear
    of the line, its y kept off the posts, without obstacle avoidance and at most
    ``GOAL_EXIT_SPEED_MPS``. The goal's inside is no obstacle's free space (the avoider keeps
    the whole goal out as one box), so a robot pushed in there escaped the box the shortest
    way, through a side wall, and pressed into it for seconds (self-play: 7 s, then wholly off
    the field). ``goals`` itself when no robot is in a goal."""
    p = np.asarray(pose, float)
    r = np.asarray(radius_m, float)
    hw = geometry.goal_width_m / 2
    inside = (np.asarray(visible, bool) & (np.asarray(goals.mode) != _BRAKE)
              & (np.abs(p[:, 0]) > geometry.half_length_m) & (np.abs(p[:, 1]) < hw))
    if not inside.any():
        return goals
    side = np.sign(p[:, 0])
    target = np.array(goals.pose, float)
    target[inside, 0] = (side * (geometry.half_length_m - r - margin_m))[inside]
    post = np.maximum(hw - r - margin_m, 0.0)
    target[inside, 1] = np.clip(p[:, 1], -post, post)[inside]
    target[inside, 2] = p[inside, 2]
    mode = np.where(inside, _POSE, goals.mode)
    avoid = np.ones(len(p), bool) if goals.avoid is None else np.array(goals.avoid, bool)
    avoid[inside] = False
    speed = (np.full(len(p), np.inf) if goals.max_speed_mps is None
             else np.array(goals.max_speed_mps, float))
    speed[inside] = np.minimum(speed[inside], GOAL_EXIT_SPEED_MPS)
    refs = tuple(None if inside[k] else ref for k, ref in enumerate(goals.refs))
    return Goals(mode, target, refs, avoid, speed)


def field_keep_in(geometry: FieldGeometry, radius_m, overhang_m: float, on_field) -> FieldKeepIn:
    """Per robot (radii ``radius_m`` (N,)) that ``on_field`` (N,) marks, the field lines grown
    by its radius and ``overhang_m``: its centre stays within ``overhang_m`` of the field."""
    on = np.flatnonzero(np.asarray(on_field, bool))
    r = np.asarray(radius_m, float)[on]
    hx = geometry.half_length_m + r + overhang_m
    hy = geometry.half_width_m + r + overhang_m
    mask = np.eye(len(radius_m), dtype=bool)[:, on]
    return FieldKeepIn(np.column_stack([-hx, hx, -hy, hy]), mask)


class MotionPlanner:
    """The per-tick motion pipeline for N robots of one team (see module docstring)."""

    def __init__(self, cfg: PlannerConfig, robots: Mapping[int, RobotConfig]) -> None:
        self.cfg = cfg
        self.ids = sorted(robots)
        n_robots = self.n = len(self.ids)
        self.robots = tuple(robots[i] for i in self.ids)
        self.wheels = TeamWheels([WheelLayout.from_config(r) for r in self.robots])
        lim, fb = cfg.limits, cfg.feedback
        self.predictor = LatencyPredictor(n_robots, fb.actuator_tau_s, fb.history_len,
                                          fb.model_reset_mps, fb.model_reset_radps)
        self.avoider = Avoider(n_robots, cfg.avoid)
        self._theta_solver = RuckigSolver(1)
        self._theta_brake = RuckigSolver(1, brake=True)
        self._xy_brake = RuckigSolver(2, brake=True)
        self.speed_max_mps = np.minimum(lim.max_speed_mps,
                                        translation_cap(self.wheels, lim.wheel_headroom_frac,
                                                        lim.min_omega_radps))
        self._ref: _Reference | None = None
        self._samples: tuple[int, np.ndarray] | None = None
        self.last_start: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._follow = [_Follow() for _ in range(n_robots)]
        # per-config constants of the tick
        self.command_latency_s = cfg.latency.radio_latency_s
        self._vision_ns = round(cfg.latency.vision_delay_s * NS_PER_S)
        self._tick_ns = round(cfg.tick_s * NS_PER_S)
        self._t_samples = np.array([0.0, cfg.tick_s / 2, self._tick_ns / NS_PER_S])
        self._next_gap_ns = self._tick_ns       # when the next tick is expected, after this
        self._accel = np.full(n_robots, lim.max_accel_mps2)
        self._brake = np.full(n_robots, lim.max_brake_mps2)
        self._jerk = np.full(n_robots, lim.max_jerk_mps3)
        # the tick's translation limits: its speed limits written in each tick
        self._limits = Limits2D(self.speed_max_mps, self._accel, self._brake, self._jerk)
        self.radius_m = np.array([r.radius_m for r in self.robots])
        self._no_obstacles = no_obstacles(self.radius_m, cfg.avoid)
        self._all = np.arange(n_robots)
        self._no_samples = np.zeros((n_robots, 2, 2))
        self._all_valid = np.ones(n_robots, bool)
        self._no_zero = np.zeros(n_robots, bool)      # read only: no robot braking or zeroed
        self._no_rows = np.zeros(0, np.int64)
        self._all_brake = np.full(n_robots, _BRAKE)
        self._ticks = 0
        self._last_goal: np.ndarray | None = None
        self._last_speed = np.zeros(n_robots)
        self._last_avoid = np.zeros(n_robots, bool)
        self._last_planned = np.zeros(n_robots, bool)
        self._last_free = np.zeros(n_robots, bool)
        self._last_theta = np.full(n_robots, np.nan)   # written by ``rotation_rows``
        # the rotation step's buffers (``planner.kernels.rotation_rows``)
        self._wheel_rows = wheel_rows(self.wheels)
        self._theta_rows = np.zeros(n_robots, np.int64)
        self._theta_inputs = np.zeros((8, n_robots, 1))
        self._theta_mins = np.zeros(n_robots)

    @property
    def command_latency_s(self) -> float:
        """From a tick to its command taking effect on the robot (s): the radio's measurement
        once the node has one, ``latency.radio_latency_s`` before."""
        return self._radio_ns / NS_PER_S

    @command_latency_s.setter
    def command_latency_s(self, value_s: float) -> None:
        self._radio_ns = round(min(max(float(value_s), 0.0), 1.0) * NS_PER_S)

    def planned_poses(self, t_ns: int, samples: int):
        """Each robot's plan from ``t_ns`` to its end as ``samples`` evenly spaced poses: times
        (N, K) s after ``t_ns`` and poses (N, K, 3); last tick's plan, or the path reference
        while a robot follows one (None before the first tick)."""
        ref = self._ref
        if ref is None:
            return None
        since = (t_ns - ref.t0_ns) / NS_PER_S
        left = np.maximum(np.maximum(ref.xy.duration, ref.theta.duration) - since, 0.0)
        for i, f in enumerate(self._follow):
            if f.ref is not None and f.started:
                left[i] = max(f.ref.duration_s - (t_ns - f.t0_ns) / NS_PER_S, 0.0)
        dt = left[:, None] * np.linspace(0.0, 1.0, samples)
        out = _pose_segments(ref.xy, ref.theta).positions(np.maximum(since + dt, 0.0))
        for i, f in enumerate(self._follow):
            if f.ref is not None and f.started:
                out[i] = f.ref.at((t_ns - f.t0_ns) / NS_PER_S + dt[i])[0]
        return dt, out

    @property
    def plans(self) -> tuple[Plan, Segments, int] | None:
        """Last tick's translation plans (N), rotation plans (N) and the instant (t_ns) they
        start at, or None before the first tick."""
        return None if self._ref is None else (self._ref.xy, self._ref.theta, self._ref.t0_ns)

    def reset(self) -> None:
        """Forget every reference, kept detour and command history."""
        self._ref = None
        self._samples = None
        self._last_goal = None
        self._follow = [_Follow() for _ in range(self.n)]
        self.predictor.reset(slice(None))
        self.avoider.forget(slice(None))

    def _next_samples(self, t_eff_ns: int) -> np.ndarray:
        """The tick's sample times (s after ``t_eff_ns``): the effective instant, half a tick
        on (the feed-forward) and the next tick's effective instant, expected as far on as this
        one came after the last (``planner.tick_s`` on the first tick, or when the ticks came
        closer than half a tick): its reference state, sampled here, is its start
        (``_reference_state``), the same numbers as sampling it then. A stack ticking the
        planner at every camera frame instead of at ``tick_hz`` (the loop bench) saves the
        second sampling."""
        ref = self._ref
        gap = self._tick_ns if ref is None else t_eff_ns - ref.t0_ns
        if gap != self._next_gap_ns and gap / NS_PER_S >= self.cfg.tick_s / 2:
            self._next_gap_ns = gap
            self._t_samples = np.array([0.0, self.cfg.tick_s / 2, gap / NS_PER_S])
        return self._t_samples

    def _reference_state(self, t_eff_ns: int):
        """Reference pose, velocity, acceleration (N, 3) at ``t_eff_ns`` and which are valid
        (taken from last tick's samples when the ticks are regular)."""
        ref = self._ref
        if ref is None:
            z = np.zeros((self.n, 3))
            return z, z, z, np.zeros(self.n, bool)
        if ref.next_ns == t_eff_ns:
            return (*ref.next_state, ref.valid)
        tau = np.array([max((t_eff_ns - ref.t0_ns) / NS_PER_S, 0.0)])
        p, v, a = (x[:, 0, :] for x in kernels().sample_pose(ref.xy.seg.coef, ref.theta.coef,
                                                               tau))
        return p, v, a, ref.valid

    def tick(self, t_now_ns: int, t_state_ns: int, pose, vel, visible, goals: Goals,
             rules: RobotRules, obstacles: Obstacles | None = None,
             opponents=None) -> TickResult:
        """Commands for the instant ``t_now_ns`` + radio latency from the state (N, 3) valid at
        ``t_state_ns`` (field frame: pose x, y, θ; velocity vx, vy, ω). ``opponents``: their
        positions and velocities (M, 2) at ``t_state_ns``; no command drives into one faster
        than the robot can stop at the touch (``planner.contact``)."""
        cfg, lim, fb = self.cfg, self.cfg.limits, self.cfg.feedback
        n = self.n
        pose = np.asarray(pose, dtype=float)
        vel = np.asarray(vel, dtype=float)
        visible = np.asarray(visible, bool)
        if pose.shape != (n, 3) or vel.shape != (n, 3):
            raise ValueError(f"tick: pose and vel must be ({n}, 3), got {pose.shape}, "
                             f"{vel.shape}")
        if visible.shape != (n,):
            visible = np.broadcast_to(visible, (n,))
        mode = np.asarray(goals.mode, int)
        if rules.halt:
            mode = self._all_brake
        elif mode.shape != (n,):
            mode = np.broadcast_to(mode, (n,))
        # visibility, finiteness and the modes present: one compiled pass
        k = kernels()
        flags = k.tick_modes(pose, vel, visible, mode, _POSE, _PATH, _BRAKE)
        if not flags & k.FINITE:
            raise ValueError("tick: pose and vel of visible robots must be finite")
        all_visible = bool(flags & k.ALL_VISIBLE)
        if not all_visible:
            pose = np.where(visible[:, None], pose, 0.0)
            vel = np.where(visible[:, None], vel, 0.0)
        target = np.asarray(goals.pose, dtype=float)
        hold_s = cfg.tick_s
        t_eff = int(t_now_ns + self._radio_ns)
        t_state = int(t_state_ns - self._vision_ns)
        pred, pred_vel, pred_body = self.predictor.predict(t_state, pose, vel, t_eff)

        # start state: continue the reference unless the robot is too far from it
        rp, rv, ra, valid = self._reference_state(t_eff)
        keep, (p0, v0, a0) = kernels().start_state(rp, rv, ra, valid, pred, pred_vel, visible,
                                                   fb.reseed_error_m, fb.reseed_error_rad)
        self.last_start = (p0, v0, a0)

        # path references: approach the start first, then run the reference
        following = np.zeros(n, bool)
        path = (mode == _PATH).nonzero()[0] if flags & k.ANY_PATH else self._no_rows
        follow_ref = (self._path_references(path, goals, target, following, p0, v0, pred,
                                            t_eff) if len(path) else None)
        drive = mode == _POSE
        if len(path):
            drive |= (mode == _PATH) & ~following
        any_brake = bool(flags & k.ANY_BRAKE)
        brake = mode == _BRAKE if any_brake else self._no_zero
        planned = drive & ~brake if any_brake else drive
        all_drive = bool(drive.all()) if len(path) else bool(flags & k.ALL_POSE)

        # limits: rule speed, goal speed, wheel budget, braking
        speed = np.minimum(self.speed_max_mps, rules.plan_speed_mps)
        if goals.max_speed_mps is not None:
            speed = np.minimum(speed, np.asarray(goals.max_speed_mps, float))
        lim2d = self._limits                     # read within this tick only
        lim2d.columns[0, :, 0] = speed
        goal_xy = target[:, :2].copy()
        if obstacles is None:
            obstacles = self._no_obstacles
        else:
            if obstacles.team:
                obstacles = obstacles.with_team_paths(
                    self._team_paths(t_eff, pred, pred_vel),
                    self.avoider.t_s[:self.avoider.k_moving], None if all_visible else visible,
                    cfg.avoid.margin_m)
            moved = push_out(goal_xy, self._all, obstacles, extra_m=0.01)
            # the targets of robots that avoid nothing stay where they are
            pushed = drive if goals.avoid is None else drive & np.asarray(goals.avoid, bool)
            goal_xy = moved if all_drive and goals.avoid is None else np.where(
                pushed[:, None], moved, goal_xy)
        avoid = drive if all_visible else drive & visible
        if goals.avoid is not None:
            avoid = avoid & np.asarray(goals.avoid, bool)
        reuse = self._reusable(keep, planned, goal_xy, speed, avoid)
        kept, since_s = None, 0.0
        if reuse is not None:
            kept, since_s = self._ref.xy, (t_eff - self._ref.t0_ns) / NS_PER_S
        res = self.avoider.plan(t_eff, p0[:, :2], v0[:, :2], a0[:, :2], goal_xy, lim2d,
                                obstacles, avoid, reuse, kept, since_s)
        self._ticks += 1
        self._last_goal, self._last_speed, self._last_avoid = goal_xy, speed, avoid
        self._last_free = res.t_hit_s == np.inf
        self._last_planned = planned
        xy = res.plan
        self._samples = (t_eff, res.positions)
        if any_brake:
            xy = self._brake_plans(xy, brake, p0, v0, a0, rules)

        # rotation: short way round, spread over the drive, within the wheel budget; a robot
        # keeping its translation, goal heading and unwrapped heading keeps its rotation (same
        # problem; the wheel budget is unchanged as a kept plan keeps its peak speed); the
        # others' rotations are solved (their inputs in one compiled call)
        rows, inputs, mins = self._theta_rows, self._theta_inputs, self._theta_mins
        m = kernels().rotation_rows(
            xy.peak_speed(), speed, *self._wheel_rows, lim.wheel_headroom_frac,
            lim.max_omega_radps, lim.min_omega_radps, res.held, target[:, 2], self._last_theta,
            p0, v0, a0, rp, brake, xy.duration, lim.max_alpha_radps2,
            lim.max_angular_jerk_radps3, rows, inputs, mins)
        if m == 0:
            theta = self._ref.theta.shifted((t_eff - self._ref.t0_ns) / NS_PER_S)
        else:
            solve = rows[:m]
            fresh = self._theta_plans(solve, inputs[:, :m], mins[:m],
                                      any_brake and bool(brake[solve].any()), brake)
            theta = (fresh if m == n else
                     self._ref.theta.replaced(solve, fresh, (t_eff - self._ref.t0_ns) / NS_PER_S))

        pose_s, vel_s, acc_s = kernels().sample_pose(xy.seg.coef, theta.coef,
                                                     self._next_samples(t_eff))   # (N, 3, 3)
        ref_eff = pose_s[:, 0].copy()
        ref_vel = vel_s[:, 1]
        ref_acc = acc_s[:, 1]
        if len(path) and following.any():
            ref_vel, ref_acc = ref_vel.copy(), ref_acc.copy()
            ref_eff[following] = follow_ref[following, 0]
            ref_vel[following] = follow_ref[following, 1]
            ref_acc[following] = follow_ref[following, 2]

        # commands: zero for robots at rest in a halt and for unseen ones
        zero = self._no_zero
        if rules.halt:
            zero = (xy.duration <= hold_s) & (theta.duration <= hold_s)
        if not all_visible:
            zero = zero | ~visible
        body, u = robot_commands(ref_eff, ref_vel, ref_acc, pred, fb, rules.speed_cap_mps,
                                 zero, hold_s / 2, self.wheels)
        if opponents is not None and len(opponents[0]):
            body, u = self._closing_limited(body, u, pred, ref_vel[:, 2] * (hold_s / 2),
                                            opponents, (t_eff - t_state) / NS_PER_S)
        self.predictor.record(t_eff, body, pred_body)
        if not all_visible:
            self.predictor.reset(~visible)

        ref_valid = visible & ~following if len(path) else visible.copy()
        self._ref = _Reference(xy, theta, t_eff, ref_valid, t_eff + self._next_gap_ns,
                               (pose_s[:, 2], vel_s[:, 2], acc_s[:, 2]))
        eta = np.maximum(xy.duration, theta.duration)
        for i in following.nonzero()[0] if len(path) else ():
            f = self._follow[i]
            eta[i] = max(0.0, goals.refs[i].duration_s - (t_eff - f.t0_ns) / NS_PER_S)
        return TickResult(body, u, ref_eff, pred, eta, res.detour, res.t_hit_s,
                          res.candidates, t_eff, res.held)

    def _closing_limited(self, body, u, pred, turn_rad, opponents, ahead_s: float):
        """``body`` and ``u`` (the robot- and field-frame commands) with the translation of each
        robot on course to hit an opponent cut to what stops at the touch
        (``planner.contact``, ``avoid.contact_margin_m`` short of it; the opponents moved on
        ``ahead_s`` along their velocity, to the commands' instant; one compiled call), turned
        into the robot frame at the heading ``robot_commands`` used (predicted θ +
        ``turn_rad``) and wheel-saturated; the other rows as they were."""
        opp_xy, opp_vel = opponents
        v, cut = kernels().closing_limited(
            u[:, :2], pred[:, :2], np.asarray(opp_xy, float), np.asarray(opp_vel, float),
            self.radius_m, patterns.ROBOT_RADIUS_M, self.cfg.limits.max_brake_mps2,
            self.cfg.avoid.contact_margin_m, ahead_s, 2)
        if not cut.any():
            return body, u
        u, body = u.copy(), body.copy()
        u[cut, :2] = v[cut]
        theta = pred[cut, 2] + turn_rad[cut]
        body[cut] = world_to_body(u[cut], theta)
        body[cut] = self.wheels.saturate(body)[cut]
        u[cut] = body_to_world(body[cut], theta)
        return body, u

    def _reusable(self, keep, planned, goal_xy, speed, avoid) -> np.ndarray | None:
        """Robots (N,) whose translation plan of last tick may be kept (None if none): they
        continue their reference (``keep``), were and are planned towards the same goal with
        the same speed limit and avoid flag, and this is not its periodic replan tick: robot i
        is replanned from scratch (a detour's candidate search may find a faster way; a plan
        begun across its displacement gets the current limit split) on the ticks where
        (tick + i) is a multiple of ``replan_ticks``, so the replans are spread over the
        ticks."""
        if self._last_goal is None or self.cfg.replan_ticks <= 1:
            return None
        reuse, anyone = kernels().reusable(keep, planned, self._last_planned, self._last_free,
                                           speed, self._last_speed, avoid, self._last_avoid,
                                           goal_xy, self._last_goal, self._ticks,
                                           self.cfg.replan_ticks)
        return reuse if anyone else None

    def _path_references(self, path, goals: Goals, target, following, p0, v0, pred,
                         t_eff: int) -> np.ndarray:
        """Reference (pose, velocity, acceleration) (N, 3, 3) of the PATH robots ``path`` that
        follow their path (marked in ``following``); the others get the path's start pose as
        their ``target``."""
        follow_ref = np.zeros((self.n, 3, 3))
        hold_s = self.cfg.tick_s
        for i in path:
            f = self._follow[i]
            ref = goals.refs[i] if i < len(goals.refs) else None
            if ref is None:
                raise ValueError(f"tick: robot {i} is in PATH mode without a reference")
            if ref is not f.ref:
                self._follow[i] = f = _Follow(ref=ref)
            if not f.started:
                f.started = self._approach_done(f, ref.start_pose, p0[i], v0[i], pred[i], t_eff)
                f.t0_ns = t_eff
            if f.started:
                t_ref = (t_eff - f.t0_ns) / NS_PER_S
                pr, vr, ar = ref.at([t_ref, t_ref + hold_s / 2])
                follow_ref[i] = [pr[0], vr[1], ar[1]]
                following[i] = True
            else:
                target[i] = ref.start_pose
        return follow_ref

    def _team_paths(self, t_eff_ns: int, pred, pred_vel) -> np.ndarray:
        """Where each of our robots will be at the avoider's sample times (N, K, 2): last tick's
        sampled plan, shifted in time (linear between samples, held after the last), or at its
        predicted velocity where there is none (first tick, robots not planned with avoidance).
        Laid out (N, 2, K) in memory, as ``first_collision`` reads it. One compiled call
        (``planner.kernels.team_paths``)."""
        av = self.avoider
        last = self._samples
        since_s, last_xy, valid = ((0.0, self._no_samples, self._all_valid) if last is None else
                                   ((t_eff_ns - last[0]) / NS_PER_S, last[1], self._ref.valid))
        return kernels().team_paths(pred, pred_vel, av.t_s[:av.k_moving],
                                    self.cfg.avoid.obstacle_predict_s, last_xy, av.t_s, since_s,
                                    valid, last is not None).transpose(0, 2, 1)

    def _approach_done(self, f: _Follow, start, ref_pose, ref_vel, pred, t_eff_ns: int) -> bool:
        """Whether the drive to a path's start is over: the reference rests at the start and the
        robot is within tolerance, or has rested there for ``follow_settle_s``."""
        fb = self.cfg.feedback
        resting = (np.hypot(*(ref_pose[:2] - start[:2])) < 1e-3
                   and abs(wrap_angle(ref_pose[2] - start[2])) < 1e-3
                   and np.hypot(*ref_vel[:2]) < 1e-3 and abs(ref_vel[2]) < 1e-3)
        if not resting:
            f.arrived_ns = None
            return False
        if f.arrived_ns is None:
            f.arrived_ns = t_eff_ns
        close = (np.hypot(*(pred[:2] - start[:2])) <= fb.follow_start_tol_m
                 and abs(wrap_angle(pred[2] - start[2])) <= fb.follow_start_tol_rad)
        return bool(close or t_eff_ns - f.arrived_ns >= fb.follow_settle_s * NS_PER_S)

    def _brake_plans(self, xy: Plan, brake, p0, v0, a0, rules: RobotRules) -> Plan:
        """Replace the plans of robots ``brake`` with a straight-line stop at the braking limit."""
        lim = self.cfg.limits
        idx = np.flatnonzero(brake)
        decel = self.cfg.rules.halt_brake_mps2 if rules.halt else lim.max_brake_mps2
        # a box aligned with the velocity keeps the stop on a straight line with |a| ≤ decel
        amax, jmax, a_fit = brake_limits(v0[idx, :2], a0[idx, :2], decel, lim.max_jerk_mps3)
        seg = self._xy_brake.solve(p0[idx, :2], v0[idx, :2], a_fit, p0[idx, :2],
                                   np.full((len(idx), 2), 1e3), amax, -amax, jmax)
        pick = np.arange(self.n)
        pick[idx] = self.n + np.arange(len(idx))
        return concat_plans([xy, Plan.direct(seg)]).take(pick)

    def _theta_plans(self, rows, inputs, mins, any_brake: bool, brake) -> Segments:
        """Rotation plans (1 DoF) of robots ``rows`` from their Ruckig inputs (8, M, 1) and
        least durations ``mins`` (M,) (``planner.kernels.rotation_rows``): short way to the
        goal heading, or, for the robots ``brake`` (N,) marks when ``any_brake``, a stop."""
        seg = self._theta_solver.solve_rows(inputs, mins)
        if not any_brake:
            return seg
        idx = np.flatnonzero(brake[rows])
        th0, w0, acc0, _, omega, alpha, alpha_min, jerk = inputs[:, idx]
        stop = self._theta_brake.solve(th0, w0, acc0, th0, omega, alpha, alpha_min, jerk)
        coef, dur = seg.coef.copy(), seg.duration.copy()
        coef[:, idx], dur[idx] = stop.coef, stop.duration
        return Segments(coef, dur)


def _pose_segments(xy: Plan, theta: Segments) -> Segments:
    """x, y and θ plans (N) as one 3-DoF ``Segments``, so they are sampled in one call."""
    s = xy.seg.coef.shape[3]
    return Segments(np.concatenate([xy.seg.coef, theta.padded(s).coef], axis=2), xy.duration)
