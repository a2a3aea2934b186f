"""The simulator's physics: motor and traction model, slip, ball, kicker, dribbler, walls, seeds.

Robots are commanded the way the stack does it: body velocity → ``control.kinematics`` inverse
kinematics → wheel packet v1 (``core.packet.encode_wheels``) → the robot's firmware PID.
Predictions are derived here from the configured parameters, not copied from a run.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pymunk.batch as pb
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.config import RobotConfig
from control.kinematics import WheelLayout
from control.sysid import fit_step
from core.geometry import field
from core.msgs import BallState
from core.packet import WheelPacket, decode_telemetry, encode_wheels
from sim import bench
from sim.batch import READ, BodyBatch
from sim.bench import run as bench_run
from sim.config import MotorConfig, SimConfig
from sim.drive import WheelDrive, wheel_inertia_kgm2
from sim.world import SimWorld

RC = RobotConfig()
LAYOUT = WheelLayout.from_config(RC)
ALPHA = np.radians(RC.wheel_angles_deg)
CFG = SimConfig()
GEO = field("A")
H = CFG.physics.dt_s


def motor_gain_and_damping(cfg: SimConfig = CFG) -> tuple[float, float]:
    """K_u (wheel torque per unit PWM) and B (torque per rad/s) of one wheel drive."""
    m = cfg.motor
    k_u = m.gear_ratio * m.torque_constant_nm_per_a * m.supply_voltage_v / m.winding_resistance_ohm
    b = (m.gear_ratio ** 2 * m.torque_constant_nm_per_a * m.back_emf_v_per_radps
         / m.winding_resistance_ohm + m.viscous_friction_nms)
    return k_u, b


def forward_inertia(cfg: SimConfig = CFG) -> float:
    """Inertia one wheel sees in pure forward motion: its own plus m r² / Σ sin² α_i."""
    return wheel_inertia_kgm2(cfg) + cfg.body.mass_kg * RC.wheel_radius_m ** 2 / float(
        np.sum(np.sin(ALPHA) ** 2))


class Commander:
    """Sends wheel packets for body velocities at 100 Hz, as the radio does."""

    def __init__(self, world: SimWorld) -> None:
        self.world, self.seq = world, 0

    def send(self, team: str, rid: int, body, **flags) -> tuple[bool, str]:
        wheels = LAYOUT.wheel_speeds(np.asarray(body, dtype=float))
        return self.send_wheels(team, rid, wheels, **flags)

    def send_wheels(self, team: str, rid: int, wheels, **flags) -> tuple[bool, str]:
        self.seq += 1
        pkt = WheelPacket(team=team, robot_id=rid, seq=self.seq,
                          host_time_ms=self.world.t_ns // 1_000_000,
                          wheel_speeds_radps=tuple(float(w) for w in wheels), **flags)
        return self.world.deliver_packet(team, rid, encode_wheels(pkt))

    def hold(self, orders: dict, steps: int, record=None) -> list:
        """Repeat ``orders`` {(team, id): (body, flags)} every 10 ms for ``steps`` steps."""
        out = []
        for k in range(steps):
            if k % 10 == 0:
                for (team, rid), (body, flags) in orders.items():
                    self.send(team, rid, body, **flags)
            if record is not None:
                out.append(record(self.world))
            self.world.step()
        return out


def one_robot(x=0.0, y=0.0, th=0.0, cfg: SimConfig = CFG, ball=None) -> SimWorld:
    return SimWorld(cfg, GEO, RC, [("blue", 0, x, y, th)], ball=ball)


# --- motor model ------------------------------------------------------------------------------


def test_open_loop_pwm_step_has_the_motor_time_constant_and_gain():
    """Fixed PWM on the four motors in the forward pattern: v_x rises with τ = J_eq/B to
    r·K_u/B·U (traction compliance m/(Σsin²·k_s) ≈ 1 ms and backward Euler h/2 add to τ; 8 %)."""
    k_u, b = motor_gain_and_damping()
    tau_pred, gain_pred = forward_inertia() / b, RC.wheel_radius_m * k_u / b
    u = 0.02
    w = one_robot(cfg=msgspec.structs.replace(CFG, motor=msgspec.structs.replace(
        CFG.motor, constant_spread=0.0)))
    w.override_pwm("blue", 0, list(-np.sin(ALPHA) * u))
    v = []
    for _ in range(300):
        v.append(w.body_velocity("blue", 0)[0])
        w.step()
    assert not w.drive.slipping.any()
    fit = fit_step(np.arange(300) * H, np.array(v), u)
    assert fit.r2 > 0.999
    assert fit.time_constant_s == pytest.approx(tau_pred, rel=0.08)
    assert fit.gain == pytest.approx(gain_pred, rel=0.02)


@pytest.mark.parametrize("speed_mps", [0.02, -0.03])
def test_velocity_step_through_firmware_is_first_order_with_predicted_tau(speed_mps):
    """A forward step sent as wheel packets: first-order response. Default gains are SIMC with
    T_i = τ_open, so the PI zero cancels the motor pole and τ_cl = J_eq/(k_p·K_u), plus the one
    sample the discrete loop lags (h). Tolerance 10 %; gain within 2 % (packet quantisation)."""
    k_u, b = motor_gain_and_damping()
    assert RC.pid.ti_s == pytest.approx(forward_inertia() / b, rel=0.05)  # the cancellation
    tau_pred = forward_inertia() / (RC.pid.kp * k_u) + H
    w = one_robot()
    v = Commander(w).hold({("blue", 0): ((speed_mps, 0, 0), {})}, 200,
                          lambda w: w.body_velocity("blue", 0)[0])
    assert not w.drive.slipping.any()
    fit = fit_step(np.arange(200) * H, np.array(v), speed_mps)
    assert fit.r2 > 0.999
    assert fit.time_constant_s == pytest.approx(tau_pred, rel=0.10)
    assert fit.gain == pytest.approx(1.0, abs=0.02)
    vy, omega = w.body_velocity("blue", 0)[1:]
    assert abs(vy) < 0.01 * abs(speed_mps) and abs(omega) < 0.01


def test_wheel_asked_beyond_friction_slips_and_kinematics_residual_grows():
    """One wheel told 60 rad/s while the others hold 0: it slips at ±μ·N and the forward
    kinematics residual grows to many rad/s; a consistent command keeps it near zero."""
    f_max = CFG.traction.carpet_friction * CFG.body.mass_kg * CFG.body.gravity_mps2 / 4
    w = one_robot()
    cmd = Commander(w)
    residual, slipping = [], []
    for k in range(350):
        if k % 10 == 0:
            cmd.send_wheels("blue", 0, [60.0 if k >= 50 else 0.0, 0.0, 0.0, 0.0])
        w.step()
        residual.append(float(LAYOUT.body_velocity(w.wheel_speeds("blue", 0))[1]))
        slipping.append(bool(w.drive.slipping[0, 0]))
    assert max(residual[:50]) < 1e-6 and not any(slipping[:50])
    assert all(slipping[100:])
    assert abs(w.drive.traction_n[0, 0]) == pytest.approx(f_max)
    assert min(residual[150:]) > 20.0

    w2 = one_robot()
    Commander(w2).hold({("blue", 0): ((0.02, 0.01, 0.1), {})}, 300)
    assert float(LAYOUT.body_velocity(w2.wheel_speeds("blue", 0))[1]) < 0.2


def test_large_step_is_friction_limited():
    """A 1.5 m/s forward step: wheels slip and the chassis accelerates no faster than the
    carpet allows, μ·g·Σ|sin α_i|/n (all wheels at the friction limit)."""
    a_max = (CFG.traction.carpet_friction * CFG.body.gravity_mps2
             * float(np.sum(np.abs(np.sin(ALPHA)))) / 4)
    w = one_robot(x=-3.0)
    v = Commander(w).hold({("blue", 0): ((1.5, 0, 0), {})}, 600,
                          lambda w: w.body_velocity("blue", 0)[0])
    accel = np.diff(v) / H
    assert accel.max() <= a_max * 1.01
    assert accel[5:100].mean() > 0.8 * a_max
    assert v[-1] == pytest.approx(1.5, rel=0.03)


@settings(derandomize=True, max_examples=60, deadline=None)
@given(st.integers(0, 2 ** 32 - 1))
def test_implicit_step_satisfies_its_equations(seed):
    """For any PWM, wheel speeds and body velocity: |traction| ≤ μ·N; the wheel ODE holds at the
    end of the step (backward Euler); a wheel that does not slip has F = k_s·(r·ω − W·q) with the
    q that the returned wrench produces; a slipping wheel sits exactly at ±μ·N."""
    rng = np.random.default_rng(seed)
    cfg = CFG
    d = WheelDrive(cfg, RC, 5, rng)
    omega0 = rng.uniform(-150, 150, (5, 4))
    d.omega_radps[...] = omega0
    d.pwm[...] = rng.uniform(-1, 1, (5, 4))
    q0 = rng.uniform(-2, 2, (5, 3))
    d.q_body[...] = q0
    pwm = d.pwm.copy()
    wrench = d.step()
    om, force = d.omega_radps, d.traction_n
    k_u, b = d.k_u, d.b_damp
    r = RC.wheel_radius_m
    assert np.all(np.abs(force) <= d.f_max_n * (1 + 1e-12))
    lhs = d.j_wheel * (om - omega0) / H
    np.testing.assert_allclose(lhs, k_u * pwm - b * om - r * force, atol=1e-9)
    q1 = q0 + H * wrench / np.array([d.mass_kg, d.mass_kg, d.inertia_kgm2])
    ks = cfg.traction.slip_stiffness_n_per_mps
    free = ~d.slipping
    np.testing.assert_allclose(force[free], (ks * (r * om - q1 @ d.W.T))[free], atol=1e-7)
    np.testing.assert_allclose(np.abs(force[d.slipping]), d.f_max_n)


@settings(derandomize=True, max_examples=30, deadline=None)
@given(st.integers(0, 2 ** 32 - 1))
def test_drive_step_from_the_body_state_is_the_body_frame_step_rotated(seed):
    """``step_bodies`` (what the world calls) = the field-frame velocity rotated into the robot
    frame, ``step``, and the wrench rotated back: two drives built alike agree to rounding."""
    rng = np.random.default_rng(seed)
    ours, theirs = (WheelDrive(CFG, RC, 5, np.random.default_rng(seed)) for _ in range(2))
    state = rng.uniform(-3, 3, (5, 6))                    # angle, x, y, vx, vy, ω
    for d in (ours, theirs):
        d.omega_radps[...] = rng.uniform(-150, 150, (5, 4)) if d is ours else ours.omega_radps
        d.pwm[...] = rng.uniform(-1, 1, (5, 4)) if d is ours else ours.pwm
    rot, wrench = np.zeros((5, 2)), np.zeros((5, 3))
    ours.step_bodies(state, rot, wrench)
    np.testing.assert_allclose(rot, np.column_stack([np.cos(state[:, 0]), np.sin(state[:, 0])]),
                               rtol=0, atol=1e-15)
    c, s = rot.T
    theirs.q_body[...] = np.column_stack([c * state[:, 3] + s * state[:, 4],
                                          c * state[:, 4] - s * state[:, 3], state[:, 5]])
    body = theirs.step()
    field_wrench = np.column_stack([c * body[:, 0] - s * body[:, 1],
                                    s * body[:, 0] + c * body[:, 1], body[:, 2]])
    np.testing.assert_allclose(wrench, field_wrench, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ours.omega_radps, theirs.omega_radps, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(ours.slipping, theirs.slipping)


def test_encoder_counts_quantise_the_measured_speed():
    cfg = msgspec.structs.replace(CFG, motor=msgspec.structs.replace(
        CFG.motor, encoder_counts_per_rev=2048))
    w = one_robot(cfg=cfg)
    w.override_pwm("blue", 0, [0.01, -0.01, 0.01, -0.01])
    w.step(50)
    step = 2 * math.pi / (2048 * cfg.motor.gear_ratio) / H
    meas = w.drive.measured_radps[0]
    np.testing.assert_allclose(meas / step, np.round(meas / step), atol=1e-6)
    assert np.all(np.abs(meas - w.wheel_speeds("blue", 0)) <= step)


# --- ball -------------------------------------------------------------------------------------


def test_ball_rolled_at_3mps_stops_where_the_two_phase_model_says():
    """Sliding at μ_s·g until 5/7 of the speed (solid sphere), then rolling at μ_r·g."""
    bc, g, v0 = CFG.ball, CFG.body.gravity_mps2, 3.0
    v_roll = 5.0 / 7.0 * v0
    d_pred = ((v0 ** 2 - v_roll ** 2) / (2 * bc.slide_friction * g)
              + v_roll ** 2 / (2 * bc.roll_friction * g))
    w = SimWorld(CFG, GEO, RC, [("blue", 0, 0.0, -4.0, 0.0)])
    w.teleport_ball(-5.0, 1.0, v0, 0.0)
    speeds = []
    for _ in range(20000):
        w.step()
        b = w.truth().ball if len(speeds) % 500 == 0 else None
        speeds.append(math.hypot(*w.ball_body.velocity))
        if b is not None:
            assert b.z_m == 0.0
        if speeds[-1] == 0.0:
            break
    assert speeds[-1] == 0.0
    x, y = w.ball_body.position
    assert x + 5.0 == pytest.approx(d_pred, rel=0.05)
    assert y == pytest.approx(1.0, abs=1e-6)
    decel = -np.diff(speeds) / H
    switch = int(np.argmax(decel < 0.5 * bc.slide_friction * g))
    assert speeds[switch] == pytest.approx(v_roll, rel=0.02)


def test_ball_bounces_off_the_wall_with_restitution():
    w = one_robot(y=-3.0)
    w.teleport_ball(0.0, 4.4, 0.0, 2.0)          # 2 m/s toward the +y wall
    vy = []
    for _ in range(400):
        w.step()
        vy.append(w.ball_body.velocity.y)
    hit = int(np.argmax(np.asarray(vy) < 0))
    assert hit > 0
    assert vy[hit] == pytest.approx(-CFG.ball.wall_restitution * vy[hit - 1], rel=0.02)


def test_ball_stops_in_the_goal():
    """Shot into the goal at 5 m/s: the net (inelastic goal walls) keeps it inside, at rest."""
    w = one_robot(y=-3.0)
    w.teleport_ball(5.0, 0.2, 5.0, 0.0)
    w.step(3000)
    x, y = w.ball_body.position
    assert GEO.half_length_m < x < GEO.half_length_m + GEO.goal_depth_m
    assert abs(y) < GEO.goal_width_m / 2
    assert math.hypot(*w.ball_body.velocity) < 1e-3


# --- kicker, dribbler ---------------------------------------------------------------------------


def ball_at_face(theta: float) -> BallState:
    d = RC.front_cut_m + CFG.ball.radius_m + 0.001
    return BallState(x_m=d * math.cos(theta), y_m=d * math.sin(theta))


@pytest.mark.parametrize(("kick_mps", "theta"), [(4.0, 0.0), (6.0, 2.1), (9.0, -1.0)])
def test_kick_reaches_the_commanded_speed_along_the_heading(kick_mps, theta):
    w = one_robot(th=theta, ball=ball_at_face(theta))
    assert w.ball_in_dribbler("blue", 0)
    Commander(w).send("blue", 0, (0, 0, 0), kick_armed=True, kick_speed_mps=kick_mps)
    w.step(3)
    vx, vy = w.ball_body.velocity
    want = min(kick_mps, CFG.kicker.max_speed_mps)
    slide = CFG.ball.slide_friction * CFG.body.gravity_mps2 * 2 * H    # the 2 steps after the kick
    assert math.hypot(vx, vy) == pytest.approx(want - slide, abs=1e-4)
    assert math.atan2(vy, vx) == pytest.approx(theta, abs=1e-3)
    tele = decode_telemetry(w.telemetry("blue", 0))
    assert not tele.kicker_charged


def test_kick_needs_arming_and_recharges():
    w = one_robot(ball=ball_at_face(0.0))
    cmd = Commander(w)
    cmd.hold({("blue", 0): ((0, 0, 0), {"kick_speed_mps": 5.0})}, 20)
    assert math.hypot(*w.ball_body.velocity) < 0.01
    cmd.send("blue", 0, (0, 0, 0), kick_armed=True, kick_speed_mps=5.0)
    w.step(2)
    assert math.hypot(*w.ball_body.velocity) > 4.9
    back = ball_at_face(0.0)
    w.teleport_ball(back.x_m, back.y_m)
    cmd.hold({("blue", 0): ((0, 0, 0), {"kick_armed": True, "kick_speed_mps": 5.0})}, 100)
    assert math.hypot(*w.ball_body.velocity) < 0.01          # still recharging
    cmd.hold({("blue", 0): ((0, 0, 0), {"kick_armed": True, "kick_speed_mps": 5.0})},
             round(CFG.kicker.recharge_s / H))
    assert math.hypot(*w.ball_body.velocity) > 1.0


def test_chip_flies_over_a_robot_and_lands_at_the_ballistic_distance():
    speed, angle = 4.0, math.radians(CFG.kicker.chip_angle_deg)
    g = CFG.body.gravity_mps2
    spawns = [("blue", 0, 0.0, 0.0, 0.0), ("yellow", 3, 0.6, 0.0, math.pi)]
    w = SimWorld(CFG, GEO, RC, spawns, ball=ball_at_face(0.0))
    Commander(w).send("blue", 0, (0, 0, 0), kick_armed=True, chip=True, kick_speed_mps=speed)
    x0 = w.ball_body.position.x
    z_max, land_x = 0.0, None
    for _ in range(2000):
        w.step()
        z_max = max(z_max, w.truth().ball.z_m)
        if z_max > 0 and w.truth().ball.z_m == 0.0 and land_x is None:
            land_x = w.ball_body.position.x
            break
    assert z_max == pytest.approx((speed * math.sin(angle)) ** 2 / (2 * g), rel=0.02)
    assert land_x - x0 == pytest.approx(speed ** 2 * math.sin(2 * angle) / g, rel=0.02)
    assert land_x > 0.6 + RC.radius_m                     # passed over the yellow robot


def test_teleport_onto_an_armed_dribbler_kicks_at_the_next_step():
    for moved in ("ball", "robot"):
        w = SimWorld(CFG, GEO, RC, [("blue", 0, 0.0, 0.0, 0.0)],
                     ball=BallState(x_m=-3.0, y_m=-3.0))
        cmd = Commander(w)
        cmd.hold({("blue", 0): ((0, 0, 0), {"kick_armed": True, "kick_speed_mps": 3.0})}, 5)
        face = ball_at_face(0.0)
        if moved == "ball":
            w.teleport_ball(face.x_m, face.y_m)
        else:
            w.teleport_robot("blue", 0, -3.0 - face.x_m, -3.0, 0.0)
        w.step()
        assert math.hypot(*w.ball_body.velocity) == pytest.approx(3.0, abs=1e-6), moved


def test_robot_driving_onto_a_resting_ball_kicks_it():
    """The armed robot starts out of reach and drives at the ball: the kick fires when the
    dribbler face arrives (the ball's reach sensor must notice the approach)."""
    w = SimWorld(CFG, GEO, RC, [("blue", 0, -0.6, 0.0, 0.0), ("yellow", 1, 2.0, 2.0, 0.0)],
                 ball=BallState(x_m=0.0, y_m=0.0))
    cmd = Commander(w)
    speeds = cmd.hold({("blue", 0): ((0.8, 0.0, 0.0), {"kick_armed": True,
                                                        "kick_speed_mps": 4.0})}, 1500,
                      lambda w: math.hypot(*w.ball_body.velocity))
    kicked = int(np.argmax(np.asarray(speeds) > 3.0))
    assert kicked > 300                                   # it had to drive there first
    assert max(speeds[:kicked]) < 1e-9                    # untouched before the kick
    x_robot = w.robot_poses()[0, 0]
    assert speeds[kicked] == pytest.approx(4.0 + 0.8, abs=0.15)    # kick plus the robot's speed
    assert w.ball_body.position.x > x_robot + 0.5         # and it left the robot behind


def test_dribbler_holds_the_ball_while_driving_backwards_and_turning():
    w = one_robot(ball=ball_at_face(0.0))
    cmd = Commander(w)
    on = {"dribbler": True, "dribbler_pct": 100.0}
    cmd.hold({("blue", 0): ((-0.5, 0.0, 1.0), on)}, 1500)
    assert w.ball_in_dribbler("blue", 0)
    assert decode_telemetry(w.telemetry("blue", 0)).ball_in_dribbler
    x, y = w.robot_poses()[0, :2]
    assert math.hypot(x, y) > 0.3                          # it did move

    w2 = one_robot(ball=ball_at_face(0.0))
    Commander(w2).hold({("blue", 0): ((-0.5, 0.0, 1.0), {})}, 1500)
    assert not w2.ball_in_dribbler("blue", 0)



def test_outputs_see_every_change_of_the_bodies_at_once():
    """Poses, truth and the ball sensors share one batch read until a body changes: a teleport
    or a step must show in all of them without anything else in between."""
    w = one_robot(ball=ball_at_face(0.0))
    assert w.ball_in_dribbler("blue", 0)
    w.teleport_ball(1.0, 1.0)
    assert not w.ball_in_dribbler("blue", 0)
    assert (w.truth().ball.x_m, w.truth().ball.y_m) == (1.0, 1.0)
    d = ball_at_face(0.0).x_m
    w.teleport_robot("blue", 0, 1.0 - d, 1.0, 0.0)
    assert w.robot_poses()[0].tolist() == [1.0 - d, 1.0, 0.0]
    assert w.ball_in_dribbler("blue", 0)
    assert decode_telemetry(w.telemetry("blue", 0)).ball_in_dribbler
    w.teleport_ball(1.0, 1.0, 2.0, 0.0)                    # rolls off the face
    assert w.ball_in_dribbler("blue", 0)
    w.step(20)
    assert not w.ball_in_dribbler("blue", 0)
    assert w.truth().ball.x_m == pytest.approx(w.ball_body.position.x, abs=0.0)


def test_truth_and_sensors_match_the_bodies_robot_by_robot():
    """The whole-field outputs (one read, vectorised) equal pymunk's per-body values and the
    per-robot dribbler test in the robot frame, for every robot of a running 11 v 11 scene."""
    scene = bench.Scene(0.3, 11, "A", 100.0, 0, CFG.physics.dt_s, kind="pileup")
    w = SimWorld(CFG, GEO, RC, scene.spawns, ball=BallState(x_m=0.0, y_m=0.0))
    w.step(100)
    truth = w.truth()
    bx, by = w.ball_body.position
    face = RC.front_cut_m + CFG.ball.radius_m
    half = math.sqrt(RC.radius_m ** 2 - RC.front_cut_m ** 2)
    for k, ((team, rid), robot) in enumerate(zip(w.robot_keys(), truth.robots, strict=True)):
        body = w._bodies[k]
        assert (robot.team, robot.robot_id) == (team, rid)
        assert (robot.x_m, robot.y_m) == tuple(body.position)
        assert (robot.vx_mps, robot.vy_mps, robot.omega_radps) == (*body.velocity,
                                                                    body.angular_velocity)
        assert robot.wheel_speeds_radps == tuple(w.wheel_speeds(team, rid).tolist())
        c, s = math.cos(body.angle), math.sin(body.angle)
        dx, dy = bx - body.position.x, by - body.position.y
        xr, yr = c * dx + s * dy, c * dy - s * dx
        want = abs(yr) <= half and face - CFG.kicker.touch_tolerance_m <= xr <= face + \
            CFG.dribbler.capture_depth_m
        assert w.ball_in_dribbler(team, rid) == want
    # the scene puts no robot at the ball: place one there so both answers are exercised
    x0, y0 = w.robot_poses()[0, :2].tolist()
    w.teleport_ball(x0 + face + 0.001, y0)
    w.teleport_robot(*w.robot_keys()[0], x0, y0, 0.0)
    assert w.ball_in_dribbler(*w.robot_keys()[0])
    assert sum(w.ball_in_dribbler(t, i) for t, i in w.robot_keys()) >= 1


# --- contacts ---------------------------------------------------------------------------------


def max_penetration_m(w: SimWorld) -> float:
    """Deepest overlap of any robot with any other solid shape in the space right now (0 if
    none); sensors (the ball's reach disc) are not solid."""
    deepest = 0.0
    for body in w.space.bodies:
        for shape in body.shapes:
            if shape.sensor:
                continue
            for hit in w.space.shape_query(shape):
                if hit.shape.sensor:
                    continue
                for p in hit.contact_point_set.points:
                    deepest = max(deepest, -p.distance)
    return deepest


def test_robots_driven_into_each_other_and_into_walls_do_not_pass():
    xo, yo = GEO.outer_extent_m()
    spawns = [("blue", 0, -0.4, 0.0, 0.0), ("yellow", 0, 0.4, 0.0, math.pi),
              ("blue", 1, 0.0, yo - 0.5, math.pi / 2), ("yellow", 1, xo - 0.4, -2.0, 0.0)]
    w = SimWorld(CFG, GEO, RC, spawns, ball=BallState(x_m=-3.0, y_m=-3.0))
    cmd = Commander(w)
    hard = (3.0, 0.0, 0.0)
    worst = 0.0
    for k in range(1500):
        if k % 10 == 0:
            for team, rid, *_ in spawns:
                cmd.send(team, rid, hard)
        w.step()
        if k % 25 == 0:
            worst = max(worst, max_penetration_m(w))
    assert w.robot_robot_contacts >= 1 and w.robot_wall_contacts >= 2
    assert w.truth().collisions == w.robot_robot_contacts + w.robot_wall_contacts
    # one step of closing at the commanded speeds, plus the solver's slop
    assert worst < 2 * hard[0] * H + CFG.physics.collision_slop_m
    poses = w.robot_poses()
    gap = poses[w.index("yellow", 0), 0] - poses[w.index("blue", 0), 0]
    assert gap > 2 * RC.front_cut_m - 0.001                          # pressed front to front
    assert np.all(np.abs(poses[:, 0]) < xo) and np.all(np.abs(poses[:, 1]) < yo)
    assert poses[w.index("blue", 1), 1] > yo - RC.radius_m - 0.01   # pressed to the wall


# --- determinism, interface -----------------------------------------------------------------------


def scene_trajectory(seed: int) -> list:
    spawns = [("blue", i, -1.0 + 0.5 * i, 0.3 * (-1) ** i, 0.5 * i) for i in range(3)]
    spawns += [("yellow", i, 1.0 - 0.5 * i, -0.3 * (-1) ** i, -0.5 * i) for i in range(3)]
    w = SimWorld(CFG, GEO, RC, spawns, ball=BallState(x_m=0.0, y_m=0.0, vx_mps=1.0, vy_mps=0.5),
                 seed=seed)
    orders = {(t, i): ((1.2 * (1 if t == "blue" else -1), 0.2, 1.0), {}) for t, i, *_ in spawns}
    truths = Commander(w).hold(orders, 800, lambda w: w.truth() if w.t_ns % 50_000_000 == 0
                               else None)
    return [t for t in truths if t is not None] + [w.truth()]


def test_same_seed_gives_the_same_trajectory_and_another_seed_does_not():
    a, b, c = scene_trajectory(7), scene_trajectory(7), scene_trajectory(8)
    assert a == b
    assert a[-1].collisions > 0
    assert a != c


def test_interface_time_teleport_telemetry_and_errors():
    w = SimWorld(CFG, GEO, RC, [("yellow", 2, 1.0, 1.0, 0.0), ("blue", 5, 0.0, 0.0, 0.0)])
    assert w.robot_keys() == (("blue", 5), ("yellow", 2))
    assert w.t_ns == 0
    w.step(3)
    assert w.t_ns == 3 * w.dt_ns == 3_000_000
    good = encode_wheels(WheelPacket(team="blue", robot_id=5, seq=1, host_time_ms=0,
                                     wheel_speeds_radps=(1.0, 1.0, 1.0, 1.0)))
    ok, reason = w.deliver_packet("blue", 5, good[:-1] + bytes([good[-1] ^ 1]))
    assert (ok, reason) == (False, "crc")
    assert w.firmware().counts(w.index("blue", 5))["crc"] == 1
    assert w.firmware().teams == ("blue", "yellow")       # one bank, rows as robot_keys()
    ok, reason = Commander(w).send("yellow", 2, (0.5, 0, 0))
    assert ok
    w.step(50)
    w.teleport_robot("yellow", 2, -2.0, 1.5, 1.0)
    r = next(r for r in w.truth().robots if r.team == "yellow")
    assert (r.x_m, r.y_m, r.theta_rad) == pytest.approx((-2.0, 1.5, 1.0))
    assert r.wheel_speeds_radps == (0.0, 0.0, 0.0, 0.0)
    tele = decode_telemetry(w.telemetry("yellow", 2))
    assert (tele.team, tele.robot_id, tele.robot_time_ms) == ("yellow", 2, w.t_ns // 1_000_000)
    assert tele.battery_mv == round(CFG.motor.supply_voltage_v * 1000)
    with pytest.raises(KeyError, match="blue 9"):
        w.deliver_packet("blue", 9, b"")
    with pytest.raises(ValueError, match="spawned twice"):
        SimWorld(CFG, GEO, RC, [("blue", 1, 0, 0, 0), ("blue", 1, 1, 0, 0)])
    with pytest.raises(ValueError, match=r"spawns\[0\]: team"):
        SimWorld(CFG, GEO, RC, [("red", 1, 0, 0, 0)])
    with pytest.raises(ValueError, match="teleport_ball: x_m"):
        w.teleport_ball(float("nan"), 0.0)
    # bad settings are refused by the config schema itself, before a world exists
    with pytest.raises(ValueError, match="'winding_resistance_ohm'"):
        MotorConfig(winding_resistance_ohm=0.0)
    with pytest.raises(ValueError, match="'wall_restitution'"):
        msgspec.structs.replace(CFG.ball, wall_restitution=1.5)
    with pytest.raises(ValueError, match="override_pwm"):
        w.override_pwm("blue", 5, [2.0, 0, 0, 0])


def test_packets_of_a_tick_delivered_together_act_as_one_by_one():
    """``deliver_packets`` gives each packet the outcome ``deliver_packet`` gives it (also with
    two firmware banks), refuses an unknown robot before delivering any, and the worlds stay
    identical."""
    spawns = [("blue", 1, -1.0, 0.0, 0.0), ("blue", 2, 1.0, 0.0, 0.0),
              ("yellow", 4, 0.0, 1.0, 0.0)]
    three = msgspec.structs.replace(RC, wheel_angles_deg=(60.0, 180.0, 300.0))
    for robot in (RC, {("blue", 1): RC, ("blue", 2): three, ("yellow", 4): RC}):
        together, apart = (SimWorld(CFG, GEO, robot, spawns) for _ in range(2))
        for seq in range(1, 30):
            batch = [(t, i, encode_wheels(WheelPacket(
                team=t, robot_id=i, seq=seq // (1 + i % 2), host_time_ms=seq,
                wheel_speeds_radps=(20.0 * i, -10.0, 15.0, 0.0))))
                for t, i, *_ in spawns]
            if seq % 7 == 0:
                batch[0] = (*batch[0][:2], batch[0][2][:-1] + b"\0")
            want = [apart.deliver_packet(t, i, d) for t, i, d in batch]
            assert together.deliver_packets(batch) == want
            together.step()
            apart.step()
        np.testing.assert_array_equal(together.robot_poses(), apart.robot_poses())
        assert together.packet_counts() == apart.packet_counts()
        assert together.packet_counts()["replay"] > 0 and together.packet_counts()["crc"] > 0
    with pytest.raises(KeyError, match="blue 9"):
        together.deliver_packets([batch[1], ("blue", 9, b"")])
    assert together.packet_counts() == apart.packet_counts()   # nothing delivered


def test_bench_reports_a_real_time_factor_above_its_own_floor():
    r = bench_run(0.05, robots_per_team=2, peer=False, repeats=3)
    assert r["sim_s"] == pytest.approx(0.05)
    assert r["real_time_factor"] == pytest.approx(r["sim_s"] / r["wall_s"])
    assert r["ratio_to_bare_space_step"] > 1.0
    assert r["rsim"] == {"absent": "not requested"}
    runs = r["real_time_factor_runs"]
    assert len(runs) == 3 and r["real_time_factor"] == pytest.approx(sorted(runs)[1])
    parts = r["parts_us_per_step"]
    assert all(parts[k] > 0 for k in ("packet_delivery", "firmware_step", "drive_step",
                                       "space_step", "rest_of_world_step"))
    assert sum(v for k, v in parts.items() if k != "total") == pytest.approx(parts["total"])
    pile = r["pileup"]
    assert pile["sim_s"] == pytest.approx(0.005) and pile["real_time_factor"] > 0
    assert pile["rsim"] == {"absent": "not requested"}
    with pytest.raises(ValueError, match="repeats"):
        bench_run(0.05, repeats=0)


def test_bench_pileup_scene_is_robots_pushing_each_other():
    """The pile-up scene: every robot presses against another while they chase their points
    (the field scene for comparison has robots mostly apart)."""
    def run(kind):
        return bench._ours(bench.Scene(0.4, 11, "A", 100.0, 0, H, kind=kind), CFG)

    pile, spread = run("pileup"), run("field")
    assert pile["robots_touching_at_end"] >= 20 > 4 >= spread["robots_touching_at_end"]
    assert pile["robot_robot_contacts"] >= 22


def test_direct_batch_calls_match_pymunk_batch(monkeypatch):
    """``BodyBatch`` calls pymunk's internals directly; a world on the public ``pymunk.batch``
    functions instead (its fallback) steps a pile-up to the identical state, and the direct view
    of the read buffer holds what ``pymunk.batch`` reads."""
    spawns = bench.Scene(0.1, 11, "A", 100.0, 0, H, kind="pileup").spawns
    direct = SimWorld(CFG, GEO, RC, spawns)
    with monkeypatch.context() as m:
        m.setattr(BodyBatch, "_bind_direct", lambda self: {}["no pymunk internals"])
        public = SimWorld(CFG, GEO, RC, spawns)
    assert direct._batch.direct and not public._batch.direct
    for w in (direct, public):
        for team, rid, *_ in spawns:
            w.override_pwm(team, rid, [-0.5, -0.4, 0.4, 0.5])   # forward, to the centre
        w.step(200)
    assert direct.robot_robot_contacts == public.robot_robot_contacts > 0
    np.testing.assert_array_equal(direct.robot_poses(), public.robot_poses())
    buf = pb.Buffer()
    pb.get_space_bodies(direct.space, READ, buf)
    direct._batch.read()
    np.testing.assert_array_equal(direct._batch.state.reshape(-1), np.frombuffer(buf.float_buf()))
