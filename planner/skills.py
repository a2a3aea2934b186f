"""Skills: what one robot does this tick to reach a small aim (go to a pose, get behind the ball and
kick it toward a target, receive a moving ball, carry it with the dribbler, stand on a line, keep
the goal). Pure: each takes the robot, the ball and the field as arguments and returns an
``Action``; what a skill must remember between ticks (is the robot already pushing through the
ball?) lives in a small ``SkillMemory`` the caller keeps per robot.

Lengths in metres, the SSL field frame; ``own_side`` is −1 when our goal is at −x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from core.geometry import FieldGeometry, angle_diff
from core.patterns import MAX_BALL_SPEED_MPS


@dataclass(frozen=True)
class Action:
    """What one robot is told this tick: drive to (x, y, θ) within the limits and avoid flags, with
    the kicker armed at ``kick_speed_mps`` (0: not armed; ``chip`` for a chip kick) and the
    dribbler at ``dribbler_pct``; ``stop``: brake to rest where it is; ``keep_on_field``: the
    planner keeps the robot on the field (every robot but the ball placer and robots leaving
    the field)."""

    x_m: float
    y_m: float
    theta_rad: float
    avoid_ball: bool = True
    max_speed_mps: float | None = None
    kick_speed_mps: float = 0.0
    chip: bool = False
    dribbler_pct: float = 0.0
    stop: bool = False
    keep_on_field: bool = True


@dataclass(frozen=True)
class Body:
    """The numbers of a robot and the ball that skills need: robot radius, the distance from the
    robot centre to its flat front (dribbler and kicker), the ball radius."""

    radius_m: float
    front_m: float
    ball_radius_m: float

    @property
    def contact_m(self) -> float:
        """Robot centre to ball centre when the ball touches the robot's front."""
        return self.front_m + self.ball_radius_m

    @property
    def plate_half_m(self) -> float:
        """Half the width of the flat front (the kicker plate)."""
        return math.sqrt(max(self.radius_m ** 2 - self.front_m ** 2, 0.0))


@dataclass(frozen=True)
class Motion:
    """Speed, acceleration and ball deceleration the skills reckon with when they estimate times
    (a skill's estimate, not the planner's limits)."""

    speed_mps: float = 2.5
    accel_mps2: float = 2.5
    ball_decel_mps2: float = 0.4


@dataclass
class SkillMemory:
    """What a robot's skill keeps between ticks."""

    pushing: bool = False        # driving through the ball to kick or take it
    holding: bool = False        # the ball sits on the dribbler
    carry_dir: tuple[float, float] | None = None
    kick_dir: tuple[float, float] | None = None      # the kick line, fixed while pushing
    target: tuple[float, float] | None = None        # the kick's target (for hysteresis)
    placed: bool = False         # ball placement done: keep off the ball
    held_since_s: float = 0.0    # when the ball last came onto the dribbler


@dataclass(frozen=True)
class KickTuning:
    """How the kick skill approaches the ball: it stops ``gap_m`` behind the contact point, pushes
    through once within ``lateral_tol_m`` of the kick line and ``heading_tol_rad`` of its
    direction (twice that to keep pushing), at ``push_speed_mps``, aiming ``through_m`` past the
    ball centre. The ball leaves at the kick speed plus the robot's own, so the kicker is armed
    at most ``MAX_BALL_SPEED_MPS − push_speed_mps − ball_speed_margin_mps`` (``kick_speed``)."""

    gap_m: float = 0.12
    lateral_tol_m: float = 0.02
    heading_tol_rad: float = 0.1
    push_speed_mps: float = 1.2
    through_m: float = 0.15
    lead_s: float = 0.1
    ball_speed_margin_mps: float = 0.1

    def kick_speed(self, wanted_mps: float) -> float:
        """The speed to arm the kicker at for ``wanted_mps``: never so fast that the ball, which
        also takes the pushing robot's speed, leaves faster than the rules allow."""
        return min(wanted_mps, MAX_BALL_SPEED_MPS - self.push_speed_mps
                   - self.ball_speed_margin_mps)


def unit(v) -> np.ndarray:
    """``v`` scaled to length 1 (the +x axis for a zero vector)."""
    v = np.asarray(v, float)
    n = math.hypot(v[0], v[1])
    return np.array([1.0, 0.0]) if n < 1e-9 else v / n


def heading_of(v) -> float:
    return math.atan2(float(v[1]), float(v[0]))


def time_to_reach(distance_m, motion: Motion):
    """Rest-to-rest time over ``distance_m`` with a trapezoidal speed profile (numpy-friendly)."""
    d = np.asarray(distance_m, float)
    v, a = motion.speed_mps, motion.accel_mps2
    return np.where(d < v * v / a, 2.0 * np.sqrt(d / a), d / v + v / a)


def predict_ball(ball_xy, ball_vel, t_s, decel_mps2: float) -> np.ndarray:
    """Ball positions at times ``t_s`` (K,) → (K, 2), rolling to rest at ``decel_mps2``."""
    p = np.asarray(ball_xy, float)
    v = np.asarray(ball_vel, float)
    t = np.atleast_1d(np.asarray(t_s, float))
    speed = math.hypot(v[0], v[1])
    if speed < 1e-6:
        return np.broadcast_to(p, (len(t), 2)).copy()
    t_stop = speed / decel_mps2
    tc = np.minimum(t, t_stop)
    dist = speed * tc - 0.5 * decel_mps2 * tc * tc
    return p + (v / speed)[None, :] * dist[:, None]


def intercept(robot_xy, ball_xy, ball_vel, motion: Motion, horizon_s: float = 4.0,
              step_s: float = 0.05) -> tuple[np.ndarray, float]:
    """Where and when the robot can first meet the rolling ball: the earliest predicted ball
    position the robot reaches no later than the ball (the ball's rest point if none)."""
    t = np.arange(0.0, horizon_s + step_s / 2, step_s)
    pts = predict_ball(ball_xy, ball_vel, t, motion.ball_decel_mps2)
    reach = time_to_reach(np.hypot(*(pts - np.asarray(robot_xy, float)).T), motion)
    ok = np.flatnonzero(reach <= t)
    k = int(ok[0]) if len(ok) else len(t) - 1
    return pts[k], float(t[k])


def clamp_to_field(x: float, y: float, geometry: FieldGeometry, inset_m: float) -> tuple[float,
                                                                                           float]:
    """(x, y) moved inside the field lines by at least ``inset_m``."""
    hx, hy = geometry.half_length_m - inset_m, geometry.half_width_m - inset_m
    return min(max(x, -hx), hx), min(max(y, -hy), hy)


def inside_field(x: float, y: float, geometry: FieldGeometry, inset_m: float = 0.0) -> bool:
    return (abs(x) <= geometry.half_length_m - inset_m
            and abs(y) <= geometry.half_width_m - inset_m)


def go_to(x: float, y: float, theta: float, avoid_ball: bool = True,
          max_speed_mps: float | None = None) -> Action:
    return Action(float(x), float(y), float(theta), avoid_ball=avoid_ball,
                  max_speed_mps=max_speed_mps)


def face(robot_xy, point) -> float:
    """The heading from ``robot_xy`` toward ``point``."""
    return heading_of(np.asarray(point, float) - np.asarray(robot_xy, float))


def block_line(a, b, distance_from_b_m: float, facing) -> Action:
    """Stand on the segment b → a, ``distance_from_b_m`` from b (at a when shorter), facing
    ``facing``: between the ball (a) and what it would be kicked at (b)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = a - b
    n = math.hypot(d[0], d[1])
    p = a if n <= distance_from_b_m else b + d / n * distance_from_b_m
    return go_to(p[0], p[1], face(p, facing))


def kick(robot_xy, robot_theta: float, ball_xy, ball_vel, target, speed_mps: float, body: Body,
         mem: SkillMemory, tune: KickTuning = KickTuning(), chip: bool = False,
         motion: Motion = Motion()) -> Action:
    """Get behind the ball on the line from ``target`` through it, turn toward the target, then
    drive through the ball with the kicker armed (it fires as the ball touches the front).

    While not behind the ball the robot keeps clear of it (it goes round); ``mem.pushing`` is the
    hysteresis between lining up and pushing through.
    """
    r = np.asarray(robot_xy, float)
    b = np.asarray(ball_xy, float)
    v = np.asarray(ball_vel, float)
    if math.hypot(v[0], v[1]) > 0.05:
        lead = tune.lead_s if mem.pushing else min(float(time_to_reach(math.dist(r, b), motion)),
                                                   1.0)
        b = predict_ball(b, v, [lead], motion.ball_decel_mps2)[0]
    d = unit(np.asarray(target, float) - b)
    if mem.pushing and mem.kick_dir is not None:
        d = np.asarray(mem.kick_dir)          # committed: the line does not swing mid-push
    want = heading_of(d)
    rel = r - b
    along = float(rel @ d)
    lateral = float(d[0] * rel[1] - d[1] * rel[0])
    err = abs(float(angle_diff(robot_theta, want)))
    k = 2.0 if mem.pushing else 1.0
    # once pushing, it goes on while the ball is ahead of the robot's centre and its centre on
    # the kicker plate (the kick goes along the heading wherever the ball meets the plate): the
    # play's robot pose is predicted ahead of the camera's, and a few cm of drift or of the
    # ball's velocity noise at the touch stopped the push there; the kicker was disarmed across
    # the touch and the ball pushed into play unkicked (then touched again: a double touch)
    behind = (-(body.contact_m + 2 * tune.gap_m) < along < 0.0 if mem.pushing
              else along < -0.5 * body.contact_m)
    lateral_tol = body.plate_half_m if mem.pushing else tune.lateral_tol_m
    mem.pushing = (behind and abs(lateral) <= lateral_tol and err <= k * tune.heading_tol_rad)
    mem.kick_dir = (float(d[0]), float(d[1])) if mem.pushing else None
    if mem.pushing:
        p = b + d * tune.through_m
        return Action(float(p[0]), float(p[1]), want, avoid_ball=False,
                      max_speed_mps=tune.push_speed_mps,
                      kick_speed_mps=tune.kick_speed(speed_mps), chip=chip)
    p = b - d * (body.contact_m + tune.gap_m)
    # from in front of the ball or off to its side the robot goes round it
    clear = not (along < -body.contact_m and abs(lateral) < body.radius_m)
    return Action(float(p[0]), float(p[1]), want, avoid_ball=clear)


def receive(robot_xy, ball_xy, ball_vel, body: Body, motion: Motion = Motion(),
            dribbler_pct: float = 60.0) -> Action:
    """Meet a rolling ball: stand where the robot first gets to its path, front toward the ball,
    dribbler on so it stays."""
    p, _ = intercept(robot_xy, ball_xy, ball_vel, motion)
    v = np.asarray(ball_vel, float)
    back = -unit(v) if math.hypot(v[0], v[1]) > 0.05 else unit(np.asarray(ball_xy) - p)
    centre = p - back * body.contact_m
    return Action(float(centre[0]), float(centre[1]), heading_of(back), avoid_ball=False,
                  dribbler_pct=dribbler_pct)


def carry(robot_xy, robot_theta: float, ball_xy, ball_vel, target, body: Body,
          mem: SkillMemory, tune: KickTuning = KickTuning(), speed_mps: float = 0.8,
          dribbler_pct: float = 100.0, done_m: float = 0.05,
          sensor: bool | None = None, t_s: float = 0.0, settle_s: float = 0.25,
          reachable=None) -> Action:
    """Take the ball on the dribbler and bring it to ``target`` (ball placement): line up behind
    it, creep onto it with the dribbler on until it sits on the dribbler, drive so that it ends on
    the target, and once it lies there at rest let go and back away.

    ``sensor``: the robot's ball sensor (telemetry), which tells that the ball sits on the
    dribbler better than vision can while both move; None: judged from the poses. Once it has
    the ball the robot holds still for ``settle_s`` (``t_s``: now) before it drives off.
    ``reachable(x, y)``: whether the robot can stand there; a ball against a wall is taken
    from the side it can be reached from and pulled away, the robot keeping that heading."""
    r = np.asarray(robot_xy, float)
    b = np.asarray(ball_xy, float)
    t = np.asarray(target, float)
    to_ball = b - r
    dist = math.hypot(to_ball[0], to_ball[1])
    facing = np.array([math.cos(robot_theta), math.sin(robot_theta)])
    at_rest = math.hypot(float(ball_vel[0]), float(ball_vel[1])) < 0.05
    if mem.placed and math.dist(b, t) > 2 * done_m:
        mem.placed = False                    # it rolled off: fetch it again
    if mem.placed or (math.dist(b, t) <= done_m and at_rest):
        mem.placed, mem.holding, mem.pushing, mem.carry_dir = True, False, False, None
        back = body.contact_m + 0.25       # away from the ball, by a way it can go
        d = _reachable_line(b, -(unit(r - b) if dist > 1e-6 else -facing), back, reachable)
        p = b - d * back
        return _reachable_target(no_sweep(Action(float(p[0]), float(p[1]), heading_of(d),
                                                 avoid_ball=True, max_speed_mps=speed_mps),
                                          r, robot_theta, b, body, tune.heading_tol_rad),
                                 r, reachable)
    if sensor is not None:
        mem.holding = sensor         # vision often loses a ball under the robot's top
    else:
        slack = 0.03 if mem.holding else 0.015
        mem.holding = (dist <= body.contact_m + slack
                       and float(unit(to_ball) @ facing) > (0.8 if mem.holding else 0.9))
    if mem.carry_dir is None or not mem.holding:
        ideal = unit(t - b) if math.dist(b, t) > done_m else facing
        mem.carry_dir = tuple(_reachable_line(b, ideal, body.contact_m + tune.gap_m, reachable))
        mem.held_since_s = t_s
    d = np.asarray(mem.carry_dir)
    if mem.holding:
        p = t - d * body.contact_m
        if t_s - mem.held_since_s < settle_s:
            p = r                                  # let the ball settle on the dribbler
        return Action(float(p[0]), float(p[1]), heading_of(d), avoid_ball=False,
                      max_speed_mps=speed_mps, dribbler_pct=dribbler_pct)
    # creep until the front just touches the ball; the dribbler pulls it in
    onto = replace(tune, through_m=-body.contact_m + 0.005, push_speed_mps=0.15)
    a = kick(r, robot_theta, b, (0.0, 0.0), b + d, 0.0, body, mem, onto)
    if not mem.pushing:
        a = no_sweep(a, r, robot_theta, b, body, tune.heading_tol_rad)
    return _reachable_target(replace(a, dribbler_pct=dribbler_pct if mem.pushing else 0.0), r,
                             reachable)


#: How much room beyond the body's reach of the ball a robot keeps before it turns (m).
SWEEP_CLEAR_M = 0.02


def no_sweep(a: Action, robot_xy, robot_theta: float, ball_xy, body: Body,
             tol_rad: float) -> Action:
    """``a`` without its turn while the ball lies within the robot's reach (its radius, the
    ball's and ``SWEEP_CLEAR_M``): turning in place, the body's rim sweeps a ball beside or at
    the front away (a placer turning beside the ball knocked it 5 m). A turn of more than
    ``tol_rad`` waits, the heading kept, until the translation has taken the robot clear."""
    reach = body.radius_m + body.ball_radius_m + SWEEP_CLEAR_M
    if math.dist(robot_xy, ball_xy) >= reach or \
            abs(float(angle_diff(a.theta_rad, robot_theta))) <= tol_rad:
        return a
    return replace(a, theta_rad=float(robot_theta))


def _reachable_target(a: Action, robot_xy, reachable, steps: int = 8) -> Action:
    """``a`` with a target ``reachable`` rejects (beyond a boundary wall, in a goal's frame)
    moved back along the way from the robot to the first point it accepts (the robot's own
    place at worst): a placer sent beyond the wall pressed into it and turned there."""
    if reachable is None or reachable(a.x_m, a.y_m):
        return a
    p, r = np.array([a.x_m, a.y_m]), np.asarray(robot_xy, float)
    for k in range(1, steps + 1):
        q = p + (r - p) * (k / steps)
        if reachable(float(q[0]), float(q[1])):
            return replace(a, x_m=float(q[0]), y_m=float(q[1]))
    return a


def _reachable_line(ball, ideal, back_m: float, reachable) -> np.ndarray:
    """The direction nearest ``ideal`` whose point ``back_m`` behind the ball is reachable."""
    if reachable is None:
        return ideal
    base = heading_of(ideal)
    for turn in (0.0, 0.4, -0.4, 0.8, -0.8, 1.2, -1.2, 1.6, -1.6, 2.0, -2.0, 2.5, -2.5, math.pi):
        d = np.array([math.cos(base + turn), math.sin(base + turn)])
        p = ball - d * back_m
        if reachable(float(p[0]), float(p[1])):
            return d
    return ideal


def keep_goal(robot_xy, ball_xy, ball_vel, geometry: FieldGeometry, own_side: int, body: Body,
              depth_m: float = 0.15) -> Action:
    """The goalkeeper's stand: ``depth_m`` in front of our goal line, on the ball's line to the
    goal centre, or where a ball rolling at the goal would cross that line; facing the ball."""
    g = geometry
    gx = own_side * g.half_length_m
    x = gx - own_side * depth_m
    bx, by = float(ball_xy[0]), float(ball_xy[1])
    vx, vy = float(ball_vel[0]), float(ball_vel[1])
    half_mouth = g.goal_width_m / 2
    y = by * depth_m / max(abs(bx - gx), depth_m) if abs(bx - gx) > 1e-6 else by
    toward = vx * own_side
    if toward > 0.3 and abs(bx - gx) > depth_m:
        t = (x - bx) / vx
        y_cross = by + vy * t
        if 0 <= t < 3.0 and abs(y_cross) < half_mouth + 2 * body.radius_m:
            y = y_cross
    y = min(max(y, -half_mouth + body.radius_m * 0.5), half_mouth - body.radius_m * 0.5)
    return go_to(x, y, face((x, y), (bx, by)), avoid_ball=False)
