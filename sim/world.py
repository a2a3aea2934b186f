"""The simulated field: pymunk walls, goals, wheel-level robots running the firmware, and the ball.

One ``step()`` is one physics step (``sim.physics.dt_s``, default 1 ms): every robot's firmware
runs its wheel PID on the encoder readings (``control.firmware.Firmware``, one bank for the robots
of both teams, one vectorised call), the PWM drives the motor and traction model
(``sim.drive.WheelDrive``), the resulting wrenches, the ball's ground friction and the dribbler
forces are written to pymunk with ``pymunk.batch`` and the space steps. Kicks change the ball's
velocity directly.

Lengths in metres, field frame of ``core.geometry``; time is the integer ``t_ns`` of the sim clock,
starting at 0. The same construction arguments and the same inputs give the same trajectory.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pymunk
import pymunk.batch as pb

from control.config import RobotConfig
from control.firmware import Firmware
from core.clock import NS_PER_S
from core.geometry import FieldGeometry, wrap_angle
from core.msgs import BallState, SimTruth, TruthBall, TruthRobot
from sim.batch import BodyBatch
from sim.config import SimConfig
from sim.drive import WheelDrive

TEAMS = ("blue", "yellow")
ROBOT, BALL, WALL, GOAL, REACH = 1, 2, 3, 4, 5
_BALL_INERTIA_RATIO = 0.4          # I / (m R²) of a solid sphere: rolling starts at 5/7 v0
_SLIP_EPS_MPS = 1e-4
_MIN_BOUNCE_MPS = 0.1          # a chipped ball bouncing slower than this stays down
_ARC_VERTICES = 24
MAX_TELEPORT_SPEED_MPS = 20.0  # a teleported ball moves at most this fast (a kick is <= 6.5 m/s)


@dataclass
class _Group:
    """Robots that share one ``RobotConfig``: rows ``rows`` of every per-robot array, one
    vectorised drive and one firmware bank."""

    rows: slice
    config: RobotConfig
    drive: WheelDrive
    fw: Firmware
    state: np.ndarray | None = None     # the group's rows of the batch read buffer, of the
    wrench: np.ndarray | None = None    # batch write buffer and of cos θ, sin θ (views)
    rot: np.ndarray | None = None


class SimWorld:
    """The field, ``len(spawns)`` robots and one ball; see the module docstring.

    ``spawns``: (team, robot_id, x_m, y_m, theta_rad) per robot. ``robot``: every robot's
    config, or one per (team, robot_id) (robots of one team must share ``height_m``: vision
    projects a team at one height). ``ball``: initial ball state (default at rest on the centre
    spot). ``seed`` overrides ``config.seed``. ``team_keys``: the auth key each team's robots
    require (None: packets without tag).

    Robots with equal configs form one group (one drive, one firmware bank, one vectorised call
    each); rows of the per-robot arrays run group by group, in each blue first, then yellow.
    """

    def __init__(self, config: SimConfig, geometry: FieldGeometry,
                 robot: RobotConfig | Mapping[tuple[str, int], RobotConfig],
                 spawns: Sequence[Sequence], ball: BallState | None = None,
                 seed: int | None = None, team_keys: Mapping[str, bytes] | None = None) -> None:
        self.config = config
        self.geometry = geometry
        self.seed = config.seed if seed is None else int(seed)
        ph = config.physics
        self.dt_ns = round(ph.dt_s * NS_PER_S)
        self._t_ns = 0
        robots, configs = _group_rows(_parse_spawns(spawns), robot)
        self._start = robots
        self._keys: tuple[tuple[str, int], ...] = tuple((t, i) for t, i, *_ in robots)
        self._index = {key: k for k, key in enumerate(self._keys)}
        n = len(robots)
        self.n_robots = n
        self.robot_configs: tuple[RobotConfig, ...] = tuple(configs)
        #: The config of the first robot (all of them when they share one): what the camera
        #: renderer draws every robot with.
        self.robot_config = configs[0] if configs else (
            robot if isinstance(robot, RobotConfig) else RobotConfig())
        self._team_height_m = _team_heights(self._keys, configs, self.robot_config)
        for c in set(configs):
            if not math.isclose(c.pid.sample_time_s, ph.dt_s, rel_tol=1e-9):
                raise ValueError(f"sim: the firmware runs its PID once per physics step, so "
                                 f"robot.pid.sample_time_s ({c.pid.sample_time_s} s) must equal "
                                 f"sim.physics.dt_s ({ph.dt_s} s)")
        rng = np.random.default_rng(self.seed)
        self._groups: list[_Group] = []
        start = 0
        while start < n:
            stop = start
            while stop < n and configs[stop] == configs[start]:
                stop += 1
            rows = robots[start:stop]
            self._groups.append(_Group(
                slice(start, stop), configs[start],
                WheelDrive(config, configs[start], stop - start, rng),
                Firmware(stop - start, [t for t, *_ in rows], [i for _, i, *_ in rows],
                         configs[start], dict(team_keys or {}),
                         arithmetic=config.firmware_arithmetic)))
            start = stop
        self._row_group = [(g, k - g.rows.start) for g in self._groups
                           for k in range(g.rows.start, g.rows.stop)]
        self._single = len(self._groups) <= 1
        self._receivers = {key: (self._row_group[k][0].fw.receive, self._row_group[k][1])
                           for k, key in enumerate(self._keys)}
        self._max_wheels = max((g.drive.n_wheels for g in self._groups), default=0)

        self.space = space = pymunk.Space()
        space.iterations = ph.iterations
        space.collision_slop = ph.collision_slop_m
        self._add_walls()
        self._bodies: list[pymunk.Body] = []
        mu_r = math.sqrt(config.body.contact_friction)
        front_cut = np.array([c.front_cut_m for c in configs])
        radius = np.array([c.radius_m for c in configs])
        self._front_half_width_m = np.sqrt(radius ** 2 - front_cut ** 2)
        self._face_m = front_cut + config.ball.radius_m      # dribbler face to ball centre
        reach = self._face_m + max(config.dribbler.capture_depth_m,
                                   config.kicker.touch_tolerance_m)
        self._reach_m = np.hypot(reach, self._front_half_width_m)
        self._robot_row: dict[pymunk.Shape, int] = {}
        for k, (_, _, x, y, th) in enumerate(robots):
            group, _ = self._row_group[k]
            body = pymunk.Body(config.body.mass_kg, group.drive.inertia_kgm2)
            body.position = (x, y)
            body.angle = th
            shape = pymunk.Poly(body, robot_outline(configs[k].radius_m, configs[k].front_cut_m))
            shape.elasticity = config.ball.robot_restitution
            shape.friction = mu_r
            shape.collision_type = ROBOT
            shape.filter = pymunk.ShapeFilter(categories=1 << ROBOT)
            space.add(body, shape)
            self._robot_row[shape] = len(self._bodies)
            self._bodies.append(body)
        bc = config.ball
        inertia = _BALL_INERTIA_RATIO * bc.mass_kg * bc.radius_m ** 2
        self.ball_body = pymunk.Body(bc.mass_kg, inertia)
        self._ball_shape = pymunk.Circle(self.ball_body, bc.radius_m)
        self._ball_shape.elasticity = 1.0
        self._ball_shape.friction = bc.contact_friction / mu_r
        self._ball_shape.collision_type = BALL
        # A sensor disc on the ball tells when a robot comes within the dribbler's reach: pymunk
        # finds the overlaps inside Space.step, so the exact per-robot test runs only then. A
        # robot centre within reach puts its body (which holds the disc of radius front_cut_m
        # around the centre) within reach − front_cut_m of the ball.
        reach_sensor = pymunk.Circle(self.ball_body, float(max(self._reach_m - front_cut,
                                                               default=0.0)))
        reach_sensor.sensor = True
        reach_sensor.collision_type = REACH
        reach_sensor.filter = pymunk.ShapeFilter(categories=1 << REACH, mask=1 << ROBOT)
        space.add(self.ball_body, self._ball_shape, reach_sensor)
        self._ball_on_ground = pymunk.ShapeFilter()
        self._ball_in_air = pymunk.ShapeFilter(categories=1 << BALL,
                                               mask=pymunk.ShapeFilter.ALL_MASKS() ^ (1 << ROBOT))

        self.robot_robot_contacts = 0
        self.robot_wall_contacts = 0
        space.on_collision(ROBOT, ROBOT, begin=self._count_robot_robot)
        space.on_collision(ROBOT, WALL, begin=self._count_robot_wall)
        space.on_collision(ROBOT, GOAL, begin=self._count_robot_wall)
        self._ball_near = 0              # robots overlapping the ball's reach sensor
        self._near_unknown = True        # no Space.step since construction or a teleport
        space.on_collision(REACH, ROBOT, begin=self._robot_enters, separate=self._robot_leaves)
        self.ball_touches = np.zeros(n, dtype=np.int64)     # contacts begun + kicks, per robot
        space.on_collision(ROBOT, BALL, begin=self._robot_touches_ball)

        ids = pb.Buffer()
        pb.get_space_bodies(space, pb.BodyFields.BODY_ID, ids)
        order = list(memoryview(ids.int_buf()).cast("P"))
        if order[: n + 1] != [b.id for b in (*self._bodies, self.ball_body)]:
            raise RuntimeError("pymunk.batch does not list bodies in insertion order; the sim's "
                               "row layout (robots, then ball) would be wrong")
        self._batch = BodyBatch(space)
        self._wrench = self._batch.wrench
        self._st = self._batch.state                        # angle, x, y, vx, vy, ω per body
        # ``_st`` holds pymunk's state as read at generation ``_read_gen``; every change of a
        # body (a space step, a teleport) starts a new generation, so all reads between two
        # changes (the step's own, poses, telemetry, truth) share one batch read.
        self._gen = 0
        self._read_gen = -1
        self._dribbler_gen = -1
        self._in_dribbler: list[bool] = [False] * n
        self._pos_xy = self._st[:n, 1:3].view(np.complex128)[:, 0]
        self._rot = np.zeros((n, 2))                        # cos θ, sin θ, set by a step
        self._cos, self._sin = self._rot[:, 0], self._rot[:, 1]
        for group in self._groups:      # each drive reads and writes its rows of the buffers
            rows = group.rows
            group.state, group.wrench = self._st[rows], self._wrench[rows]
            group.rot = self._rot[rows]
        self._pwm_override = np.zeros((n, self._max_wheels))
        self._override_mask = np.zeros(n, dtype=bool)
        self._overriding = False
        self._ready_ns = np.zeros(n, dtype=np.int64)
        self._battery_mv = round(config.motor.supply_voltage_v * 1000)
        self._spin = [0.0, 0.0]          # ball rolling velocity ω×R at the contact, m/s
        self._h_s = ph.dt_s
        self._g_mps2 = config.body.gravity_mps2
        self._ball_mass_kg = config.ball.mass_kg
        self._slide_mps2 = config.ball.slide_friction * self._g_mps2
        self._roll_mps2 = config.ball.roll_friction * self._g_mps2
        self._z_m = 0.0                  # ball height and vertical speed while chipped
        self._vz_mps = 0.0
        self._ball_start = b0 = ball or BallState(x_m=0.0, y_m=0.0)
        self.teleport_ball(b0.x_m, b0.y_m, b0.vx_mps, b0.vy_mps)

    # --- construction ---------------------------------------------------------------------

    def _add_walls(self) -> None:
        g, space = self.geometry, self.space
        static = space.static_body
        t_out = self.config.physics.wall_thickness_m
        xo, yo = g.outer_extent_m()
        boxes = [((-xo - t_out, -yo - t_out), (xo + t_out, -yo), WALL),
                 ((-xo - t_out, yo), (xo + t_out, yo + t_out), WALL),
                 ((-xo - t_out, -yo), (-xo, yo), WALL),
                 ((xo, -yo), (xo + t_out, yo), WALL)]
        t = g.goal_wall_thickness_m
        hw, x0, x1 = g.goal_width_m / 2, g.half_length_m, g.half_length_m + g.goal_depth_m
        for s in (-1.0, 1.0):
            boxes += [((s * x1, -hw - t), (s * (x1 + t), hw + t), GOAL),
                      ((s * x0, hw), (s * (x1 + t), hw + t), GOAL),
                      ((s * x0, -hw - t), (s * (x1 + t), -hw), GOAL)]
        for (ax, ay), (bx, by), kind in boxes:
            lo_x, hi_x, lo_y, hi_y = min(ax, bx), max(ax, bx), min(ay, by), max(ay, by)
            shape = pymunk.Poly(static, [(lo_x, lo_y), (hi_x, lo_y), (hi_x, hi_y), (lo_x, hi_y)])
            shape.elasticity = (self.config.ball.wall_restitution if kind == WALL
                                else self.config.ball.goal_restitution)
            shape.friction = math.sqrt(self.config.body.contact_friction)
            shape.collision_type = kind
            shape.filter = pymunk.ShapeFilter(categories=1 << kind)
            space.add(shape)

    def _count_robot_robot(self, arbiter, space, data) -> None:
        self.robot_robot_contacts += 1

    def _count_robot_wall(self, arbiter, space, data) -> None:
        self.robot_wall_contacts += 1

    def _robot_touches_ball(self, arbiter, space, data) -> None:
        for shape in arbiter.shapes:
            k = self._robot_row.get(shape)
            if k is not None:
                self.ball_touches[k] += 1

    def _robot_enters(self, arbiter, space, data) -> None:
        self._ball_near += 1

    def _robot_leaves(self, arbiter, space, data) -> None:
        self._ball_near -= 1

    # --- lookup ---------------------------------------------------------------------------

    def index(self, team: str, robot_id: int) -> int:
        """Row of robot (team, robot_id) in every per-robot array; KeyError names it if absent."""
        try:
            return self._index[(team, robot_id)]
        except KeyError:
            raise KeyError(f"sim: no robot {team} {robot_id} on the field") from None

    def firmware(self) -> Firmware:
        """The firmware bank of all robots (counters, set points, flags), rows in
        ``robot_keys()`` order (``index(team, robot_id)``), when they share one config."""
        return self._only_group().fw

    @property
    def drive(self) -> WheelDrive:
        """The drive of all robots (wheel speeds, traction), when they share one config."""
        return self._only_group().drive

    def _only_group(self) -> _Group:
        if not self._groups:
            raise KeyError("sim: no robots on the field")
        if not self._single:
            raise KeyError("sim: the robots have different configs, so no single firmware "
                           "bank or drive serves them all (use packet_counts)")
        return self._groups[0]

    def packet_counts(self, team: str | None = None, robot_id: int | None = None
                      ) -> dict[str, int]:
        """The firmware's packet counters (accepted and each reject reason) of one robot, or
        summed over all robots."""
        if team is not None and robot_id is not None:
            group, k = self._row_group[self.index(team, robot_id)]
            return group.fw.counts(k)
        total: dict[str, int] = {}
        for group in self._groups:
            for reason, count in group.fw.counts().items():
                total[reason] = total.get(reason, 0) + count
        return total

    def team_height_m(self, team: str) -> float:
        """The height vision sees the robots of ``team`` at."""
        return self._team_height_m[team]

    def robot_keys(self) -> tuple[tuple[str, int], ...]:
        """(team, robot_id) of every robot, in the row order of all per-robot arrays."""
        return self._keys

    @property
    def t_ns(self) -> int:
        """Sim time, integer ns since construction."""
        return self._t_ns

    @property
    def contacts(self) -> int:
        """Robot–robot plus robot–wall contacts begun so far."""
        return self.robot_robot_contacts + self.robot_wall_contacts

    # --- inputs ---------------------------------------------------------------------------

    def deliver_packet(self, team: str, robot_id: int, data: bytes) -> tuple[bool, str]:
        """Hand a radio payload to robot (team, robot_id)'s firmware now: (accepted, reason)."""
        try:
            receive, k = self._receivers[(team, robot_id)]
        except KeyError:
            raise KeyError(f"sim: no robot {team} {robot_id} on the field") from None
        return receive(k, data, self._t_ns)

    def deliver_packets(self, packets: Sequence[tuple[str, int, bytes]]
                        ) -> list[tuple[bool, str]]:
        """Hand several radio payloads (team, robot_id, data) to their robots' firmware now, in
        order: the outcomes of ``deliver_packet`` on each, with each firmware bank taking its
        share in one call (``Firmware.receive_all``). An unknown robot raises KeyError naming it
        before any packet is delivered."""
        try:
            targets = [self._receivers[(team, rid)][1] for team, rid, _ in packets]
        except KeyError:
            team, rid = next((t, i) for t, i, _ in packets if (t, i) not in self._receivers)
            raise KeyError(f"sim: no robot {team} {rid} on the field") from None
        data = [d for _, _, d in packets]
        if self._single:
            return self._groups[0].fw.receive_all(targets, data, self._t_ns) if packets else []
        out: list[tuple[bool, str]] = [(False, "")] * len(packets)
        for group in self._groups:
            mine = [i for i, (t, r, _) in enumerate(packets)
                    if self._row_group[self._index[(t, r)]][0] is group]
            results = group.fw.receive_all([targets[i] for i in mine], [data[i] for i in mine],
                                           self._t_ns)
            for i, result in zip(mine, results, strict=True):
                out[i] = result
        return out

    def override_pwm(self, team: str, robot_id: int, pwm: Sequence[float] | None) -> None:
        """Drive one robot's motors with fixed PWM in [-1, 1] instead of its firmware (None ends
        the override). For testing the motor model on its own."""
        k = self.index(team, robot_id)
        if pwm is None:
            self._override_mask[k] = False
            self._overriding = bool(self._override_mask.any())
            return
        u = np.asarray(pwm, dtype=float)
        n_wheels = self._row_group[k][0].drive.n_wheels
        if u.shape != (n_wheels,) or not np.all(np.abs(u) <= 1.0):
            raise ValueError(f"override_pwm: need {n_wheels} values in [-1, 1], "
                             f"got {pwm!r}")
        self._pwm_override[k, :n_wheels] = u
        self._override_mask[k] = True
        self._overriding = True

    def teleport_robot(self, team: str, robot_id: int, x_m: float, y_m: float,
                       theta_rad: float) -> None:
        """Put a robot at a pose, at rest, wheels stopped."""
        k = self.index(team, robot_id)
        _check_finite("teleport_robot", x_m=x_m, y_m=y_m, theta_rad=theta_rad)
        self._check_inside("teleport_robot", x_m, y_m)
        body = self._bodies[k]
        body.position = (x_m, y_m)
        body.angle = math.remainder(theta_rad, math.tau)
        body.velocity = (0.0, 0.0)
        body.angular_velocity = 0.0
        group, local = self._row_group[k]
        group.drive.reset(local)
        self._near_unknown = True
        self._gen += 1

    def teleport_ball(self, x_m: float, y_m: float, vx_mps: float = 0.0,
                      vy_mps: float = 0.0) -> None:
        """Put the ball on the ground at (x, y) with velocity (vx, vy) and no spin, i.e. sliding
        as after a flat kick (it then rolls from 5/7 of the speed on)."""
        _check_finite("teleport_ball", x_m=x_m, y_m=y_m, vx_mps=vx_mps, vy_mps=vy_mps)
        self._check_inside("teleport_ball", x_m, y_m)
        if math.hypot(vx_mps, vy_mps) > MAX_TELEPORT_SPEED_MPS:
            raise ValueError(f"teleport_ball: speed {math.hypot(vx_mps, vy_mps):.3g} m/s, at most "
                             f"{MAX_TELEPORT_SPEED_MPS:g} m/s")
        self.ball_body.position = (x_m, y_m)
        self.ball_body.velocity = (vx_mps, vy_mps)
        self.ball_body.angular_velocity = 0.0
        self._spin = [0.0, 0.0]
        self._land()
        self._near_unknown = True
        self._gen += 1

    def _check_inside(self, where: str, x_m: float, y_m: float) -> None:
        """Refuse a position outside the boundary walls (pymunk would take 1e308 and overflow)."""
        hx, hy = self.geometry.outer_extent_m()
        if not (abs(x_m) <= hx and abs(y_m) <= hy):
            raise ValueError(f"{where}: ({x_m:.6g}, {y_m:.6g}) m is outside the field's walls "
                             f"(|x| <= {hx:g}, |y| <= {hy:g})")

    def reset(self) -> None:
        """Every robot back to its spawn pose and the ball to its initial state (clock runs on)."""
        for team, rid, x, y, th in self._start:
            self.teleport_robot(team, rid, x, y, th)
        b0 = self._ball_start
        self.teleport_ball(b0.x_m, b0.y_m, b0.vx_mps, b0.vy_mps)

    # --- stepping -------------------------------------------------------------------------

    def _state(self) -> np.ndarray:
        """All bodies (robots, then the ball) read into ``self._st`` (``sim.batch``), unless
        nothing moved since the last read."""
        if self._read_gen != self._gen:
            self._batch.read()
            self._read_gen = self._gen
        return self._st

    def step(self, steps: int = 1) -> None:
        """Advance ``steps`` physics steps."""
        for _ in range(steps):
            self._step()

    def _step(self) -> None:
        n, wrench = self.n_robots, self._wrench
        st = self._state()
        t_ns = self._t_ns
        for group in self._groups:
            drive, rows = group.drive, group.rows
            group.fw.step(t_ns, drive.measured_radps, out=drive.pwm)
            if self._overriding:
                mask = self._override_mask[rows]
                drive.pwm[mask] = self._pwm_override[rows][mask, :drive.n_wheels]
            # body velocity into the robot frame, the drive, the wrench back: one compiled call
            drive.step_bodies(group.state, group.rot, group.wrench)
        _, bx, by, bvx, bvy, _ = st[n].tolist()
        wrench[n, 0], wrench[n, 1] = self._ball_ground_force(bvx, bvy)
        if (self._ball_near or self._near_unknown) and not self.ball_airborne:
            rel = complex(bx, by) - self._pos_xy
            if np.count_nonzero(np.abs(rel) <= self._reach_m):   # a robot's dribbler reach
                self._ball_actions(st[:n], self._cos, self._sin, rel.real, rel.imag, bvx, bvy,
                                   t_ns)
        self._batch.write()
        self._batch.step(self._h_s)
        self._gen += 1
        self._near_unknown = False
        self._t_ns = t_ns + self.dt_ns

    def _ball_ground_force(self, vx: float, vy: float) -> tuple[float, float]:
        """Two-phase ground friction for this step (and the spin update), or flight while chipped.

        Sliding: friction μ_slide·m·g against the slip v − ω×R, which also spins the ball up
        (solid sphere: slip shrinks 7/2 times faster than v); once the slip is gone, rolling
        resistance μ_roll·m·g against v. Both are capped so they stop, never reverse, in one step.
        """
        h = self._h_s
        spin = self._spin
        if vx == 0.0 == vy == spin[0] == spin[1] and not (self._z_m or self._vz_mps):
            return 0.0, 0.0                                      # at rest on the ground
        if self._z_m > 0.0 or self._vz_mps > 0.0:                # ball_airborne
            self._vz_mps -= self._g_mps2 * h
            self._z_m += self._vz_mps * h
            if self._z_m <= 0.0:
                self._z_m = 0.0
                self._vz_mps *= -self.config.ball.ground_restitution
                if self._vz_mps < _MIN_BOUNCE_MPS:
                    self._land()
            return 0.0, 0.0
        m = self._ball_mass_kg
        sx, sy = vx - spin[0], vy - spin[1]
        slip = math.hypot(sx, sy)
        if slip > _SLIP_EPS_MPS:
            a = min(self._slide_mps2, slip / ((1.0 + 1.0 / _BALL_INERTIA_RATIO) * h))
            ux, uy = sx / slip, sy / slip
            spin[0] += a / _BALL_INERTIA_RATIO * ux * h
            spin[1] += a / _BALL_INERTIA_RATIO * uy * h
            return -m * a * ux, -m * a * uy
        speed = math.hypot(vx, vy)
        if speed == 0.0:
            self._spin = [0.0, 0.0]
            return 0.0, 0.0
        a = min(self._roll_mps2, speed / h)
        ux, uy = vx / speed, vy / speed
        self._spin = [vx - a * ux * h, vy - a * uy * h]
        return -m * a * ux, -m * a * uy

    def _ball_actions(self, rob, c, s, dx, dy, bvx, bvy, t_ns: int) -> None:
        """Dribbler pull and kicks of every robot whose dribbler face the ball touches; (dx, dy)
        is the ball relative to each robot centre."""
        fw = self._actuators()
        dribble = fw.dribbler & (fw.dribbler_pct > 0)
        armed = fw.kick_armed & (fw.kick_speed_mps > 0)
        if not (dribble.any() or armed.any()):
            return
        kc = self.config.kicker
        xr, yr = c * dx + s * dy, c * dy - s * dx
        face = self._face_m
        lateral = np.abs(yr) <= self._front_half_width_m
        touching = lateral & (np.abs(xr - face) <= kc.touch_tolerance_m)
        kick = armed & touching & (self._ready_ns <= t_ns)
        if kick.any():
            k = int(np.flatnonzero(kick)[0])
            speed = min(float(fw.kick_speed_mps[k]), kc.max_speed_mps)
            chip = bool(fw.chip[k])
            horizontal = speed * math.cos(math.radians(kc.chip_angle_deg)) if chip else speed
            wz = rob[k, 5]
            px, py = face[k] * c[k], face[k] * s[k]
            vrx, vry = rob[k, 3] - wz * py, rob[k, 4] + wz * px
            self.ball_body.velocity = (vrx + horizontal * c[k], vry + horizontal * s[k])
            self._wrench[self.n_robots] = 0.0
            self._ready_ns[k] = t_ns + round(kc.recharge_s * NS_PER_S)
            self.ball_touches[k] += 1
            if chip:
                self._vz_mps = speed * math.sin(math.radians(kc.chip_angle_deg))
                self._ball_shape.filter = self._ball_in_air
            return
        held = dribble & lateral & (xr >= face - kc.touch_tolerance_m) & (
            xr <= face + self.config.dribbler.capture_depth_m)
        if not held.any():
            return
        dc = self.config.dribbler
        scale = fw.dribbler_pct * (held / 100.0)
        px, py = face * c, face * s
        wz = rob[:, 5]
        tvx, tvy = rob[:, 3] - wz * py, rob[:, 4] + wz * px
        fx = dc.stiffness_n_per_m * (px - dx) + dc.damping_ns_per_m * (tvx - bvx)
        fy = dc.stiffness_n_per_m * (py - dy) + dc.damping_ns_per_m * (tvy - bvy)
        mag = np.hypot(fx, fy)
        limit = np.where(mag > dc.max_force_n, dc.max_force_n / np.maximum(mag, 1e-12), 1.0)
        fx, fy = fx * limit * scale, fy * limit * scale
        n = self.n_robots
        w = self._wrench
        w[n, 0] += fx.sum()
        w[n, 1] += fy.sum()
        w[:n, 0] -= fx
        w[:n, 1] -= fy
        w[:n, 2] -= px * fy - py * fx

    def _actuators(self) -> _Actuators | Firmware:
        """Every robot's kicker and dribbler state in row order (the firmware bank itself when
        there is one)."""
        if self._single:
            return self._groups[0].fw
        return _Actuators(*(np.concatenate([getattr(g.fw, name) for g in self._groups])
                            for name in _Actuators._fields))

    def _land(self) -> None:
        self._z_m = self._vz_mps = 0.0
        self._ball_shape.filter = self._ball_on_ground

    @property
    def ball_airborne(self) -> bool:
        """True while a chipped ball flies (it then passes over robots, not over walls)."""
        return self._z_m > 0.0 or self._vz_mps > 0.0

    # --- outputs --------------------------------------------------------------------------

    def robot_poses(self) -> np.ndarray:
        """(n, 3) field-frame poses (x m, y m, θ rad unwrapped) in ``robot_keys()`` order."""
        rob = self._state()[: self.n_robots]
        return np.column_stack((rob[:, 1], rob[:, 2], rob[:, 0]))

    def body_velocities(self) -> np.ndarray:
        """(n, 3) robot-frame velocities (v_x m/s, v_y m/s, ω rad/s) in ``robot_keys()`` order."""
        rob = self._state()[: self.n_robots]
        c, s = np.cos(rob[:, 0]), np.sin(rob[:, 0])
        return np.column_stack((c * rob[:, 3] + s * rob[:, 4], c * rob[:, 4] - s * rob[:, 3],
                                rob[:, 5]))

    def body_velocity(self, team: str, robot_id: int) -> np.ndarray:
        """Robot-frame (v_x, v_y, ω) of one robot."""
        return self.body_velocities()[self.index(team, robot_id)]

    def wheel_speeds(self, team: str, robot_id: int) -> np.ndarray:
        """True wheel speeds (rad/s) of one robot."""
        group, k = self._row_group[self.index(team, robot_id)]
        return group.drive.omega_radps[k].copy()

    def ball_in_dribbler(self, team: str, robot_id: int) -> bool:
        """Whether the ball lies against this robot's dribbler face (its ball sensor)."""
        return self._dribbler_flags()[self.index(team, robot_id)]

    def _dribbler_flags(self) -> list[bool]:
        """Every robot's ball sensor, computed for all robots at once and kept until a body
        moves (telemetry asks robot by robot, all at one sim time)."""
        if self._dribbler_gen != self._gen:
            st = self._state()
            n = self.n_robots
            if self.ball_airborne:
                self._in_dribbler = [False] * n
            else:
                rob = st[:n]
                dx, dy = st[n, 1] - rob[:, 1], st[n, 2] - rob[:, 2]
                c, s = np.cos(rob[:, 0]), np.sin(rob[:, 0])
                xr, yr = c * dx + s * dy, c * dy - s * dx
                face = self._face_m
                self._in_dribbler = ((np.abs(yr) <= self._front_half_width_m)
                                     & (face - self.config.kicker.touch_tolerance_m <= xr)
                                     & (xr <= face + self.config.dribbler.capture_depth_m)
                                     ).tolist()
            self._dribbler_gen = self._gen
        return self._in_dribbler

    def telemetry(self, team: str, robot_id: int) -> bytes:
        """Telemetry packet v1 of one robot at the current sim time (from its firmware)."""
        k = self.index(team, robot_id)
        group, local = self._row_group[k]
        return group.fw.telemetry(local, self._t_ns, battery_mv=self._battery_mv,
                                  ball_in_dribbler=self._dribbler_flags()[k],
                                  kicker_charged=bool(self._ready_ns[k] <= self._t_ns))

    def truth(self) -> SimTruth:
        """Exact state now: poses and field-frame velocities, wheel speeds, ball, contacts."""
        st = self._state()
        n = self.n_robots
        rows = st[:n].tolist()
        theta = wrap_angle(st[:n, 0]).tolist()
        wheels = [w for g in self._groups for w in map(tuple, g.drive.omega_radps.tolist())]
        touches = self.ball_touches.tolist()
        robots = tuple(
            TruthRobot(team=team, robot_id=rid, x_m=r[1], y_m=r[2], theta_rad=th,
                       vx_mps=r[3], vy_mps=r[4], omega_radps=r[5], wheel_speeds_radps=w,
                       ball_touches=touch)
            for (team, rid), r, th, w, touch in zip(self._keys, rows, theta, wheels, touches,
                                                    strict=True))
        _, bx, by, bvx, bvy, _ = st[n].tolist()
        ball = TruthBall(x_m=bx, y_m=by, z_m=self._z_m, vx_mps=bvx, vy_mps=bvy)
        return SimTruth(t_ns=self._t_ns, robots=robots, ball=ball, collisions=self.contacts)


class _Actuators(NamedTuple):
    """Kicker and dribbler state of every robot, gathered from the firmware banks."""

    dribbler: np.ndarray
    dribbler_pct: np.ndarray
    kick_armed: np.ndarray
    kick_speed_mps: np.ndarray
    chip: np.ndarray


def _group_rows(robots: list[tuple[str, int, float, float, float]],
                robot: RobotConfig | Mapping[tuple[str, int], RobotConfig]
                ) -> tuple[list[tuple[str, int, float, float, float]], list[RobotConfig]]:
    """Spawns reordered so robots with equal configs are adjacent (groups in order of first
    appearance, spawn order kept within), and each row's config."""
    if isinstance(robot, RobotConfig):
        return robots, [robot] * len(robots)
    configs = []
    for team, rid, *_ in robots:
        if (team, rid) not in robot:
            raise ValueError(f"sim: no robot config for {team} {rid}")
        configs.append(robot[(team, rid)])
    first: list[RobotConfig] = []
    for c in configs:
        if c not in first:
            first.append(c)
    order = sorted(range(len(robots)), key=lambda k: first.index(configs[k]))
    return [robots[k] for k in order], [configs[k] for k in order]


def _team_heights(keys: Sequence[tuple[str, int]], configs: Sequence[RobotConfig],
                  fallback: RobotConfig) -> dict[str, float]:
    """One height per team (as vision's calibration holds it); robots of a team that differ
    in height raise ValueError."""
    out = {}
    for team in TEAMS:
        heights = {c.height_m for (t, _), c in zip(keys, configs, strict=True) if t == team}
        if len(heights) > 1:
            raise ValueError(f"sim: the {team} robots have different height_m "
                             f"({sorted(heights)}); vision sees a team at one height")
        out[team] = heights.pop() if heights else fallback.height_m
    return out


def robot_outline(radius_m: float, front_cut_m: float) -> list[tuple[float, float]]:
    """Convex polygon of the robot body: the circle cut flat at x = ``front_cut_m``."""
    if not 0 < front_cut_m < radius_m:
        raise ValueError(f"robot.front_cut_m must lie in (0, radius_m={radius_m}), got "
                         f"{front_cut_m}")
    phi = math.acos(front_cut_m / radius_m)
    arc = np.linspace(phi, 2 * math.pi - phi, _ARC_VERTICES)
    return [(radius_m * math.cos(a), radius_m * math.sin(a)) for a in arc]


def _parse_spawns(spawns: Sequence[Sequence]) -> list[tuple[str, int, float, float, float]]:
    """Validate spawns and order them blue first, then yellow (spawn order within a team)."""
    out = []
    seen = set()
    for n, sp in enumerate(spawns):
        try:
            team, rid, x, y, th = sp
        except (TypeError, ValueError):
            raise ValueError(f"spawns[{n}]: expected (team, robot_id, x_m, y_m, theta_rad), got "
                             f"{sp!r}") from None
        if team not in TEAMS:
            raise ValueError(f"spawns[{n}]: team must be 'blue' or 'yellow', got {team!r}")
        if not isinstance(rid, int) or not 0 <= rid <= 15:
            raise ValueError(f"spawns[{n}]: robot_id must be an integer 0..15, got {rid!r}")
        if (team, rid) in seen:
            raise ValueError(f"spawns[{n}]: robot {team} {rid} spawned twice")
        seen.add((team, rid))
        _check_finite(f"spawns[{n}]", x_m=x, y_m=y, theta_rad=th)
        out.append((team, rid, float(x), float(y), float(th)))
    return sorted(out, key=lambda r: TEAMS.index(r[0]))


def _check_finite(where: str, **values: float) -> None:
    for name, v in values.items():
        if not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{where}: {name} must be a finite number, got {v!r}")
