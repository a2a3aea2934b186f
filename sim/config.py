"""Configuration of the physics simulator (``[sim]`` in a profile); every default lives here once.

Units are SI. Motor constants are on the motor side of the gearbox (torque constant, back-EMF
constant, rotor inertia) or on the wheel side (wheel inertia, viscous friction), as named. The
defaults model a Maxon EC 45 flat class motor through a 3.6:1 gear on a 2.3 kg robot: wheel no-load
speed ≈ 178 rad/s at full PWM and an open-loop wheel-speed time constant of 30 ms for forward
motion, the nominal wheel drive that ``control.config.PidConfig``'s default gains are tuned for
(docs/sim.md derives the numbers).
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from core import patterns
from core.config import Section

Positive = Annotated[float, Meta(gt=0.0)]
NonNegative = Annotated[float, Meta(ge=0.0)]
Unit = Annotated[float, Meta(ge=0.0, le=1.0)]


class PhysicsConfig(Section):
    """The pymunk space: fixed step and solver settings scaled for metres."""

    dt_s: Annotated[float, Meta(gt=0.0, le=0.01)] = 0.001
    iterations: Annotated[int, Meta(ge=1, le=1000)] = 10
    collision_slop_m: Positive = 0.0005
    wall_thickness_m: Positive = 0.1


class BodyConfig(Section):
    """The robot chassis; ``inertia_kgm2`` None means a uniform disk of the robot's radius.

    ``contact_friction`` is the Coulomb coefficient robot–robot and robot–wall.
    """

    mass_kg: Positive = 2.3
    inertia_kgm2: Positive | None = None
    contact_friction: NonNegative = 0.4
    gravity_mps2: Positive = 9.81


class MotorConfig(Section):
    """One wheel drive: DC motor, gearbox, wheel and encoder.

    Terminal voltage = PWM × ``supply_voltage_v``; current i = (V − k_e·G·ω)/R (the electrical
    time constant, well under 1 ms, is neglected); wheel torque = G·k_t·i − b·ω.
    ``constant_spread`` is the relative standard deviation of k_t = k_e per wheel, drawn from the
    seed (manufacturing spread). ``encoder_counts_per_rev`` counts per motor revolution (0: ideal
    speed measurement); the firmware sees the count difference over one step.
    """

    supply_voltage_v: Positive = 24.0
    winding_resistance_ohm: Positive = 0.62
    torque_constant_nm_per_a: Positive = 0.0369
    back_emf_v_per_radps: Positive = 0.0369
    gear_ratio: Positive = 3.6
    rotor_inertia_kgm2: NonNegative = 1.35e-5
    wheel_inertia_kgm2: NonNegative = 1.8e-5
    viscous_friction_nms: NonNegative = 0.0005
    constant_spread: Annotated[float, Meta(ge=0.0, le=0.2)] = 0.01
    encoder_counts_per_rev: Annotated[int, Meta(ge=0)] = 0


class TractionConfig(Section):
    """Wheel–carpet contact: traction from slip, limited by μ·N with N = m·g / n_wheels."""

    carpet_friction: Positive = 0.7  # with the realistic preset paper_step shows L + τ ≈ 86 ms
    slip_stiffness_n_per_mps: Positive = 1000.0
    roller_drag_n_per_mps: NonNegative = 0.5


class BallConfig(Section):
    """The golf ball: two-phase ground friction (sliding, then rolling) and restitutions.

    A ball without spin slides at μ_slide·g until its speed is 5/7 of the start (solid sphere),
    then rolls at μ_roll·g. Restitutions are ball–wall, ball–robot, ball–goal wall (0: the net)
    and ground (chip bounces); pymunk multiplies per-shape values, so robot–robot contacts get
    robot_restitution² and robot–wall robot_restitution·wall_restitution. ``contact_friction``
    is ball–robot and ball–wall.
    """

    radius_m: Positive = patterns.BALL_RADIUS_M
    mass_kg: Positive = 0.046
    slide_friction: NonNegative = 0.35
    roll_friction: NonNegative = 0.035
    wall_restitution: Unit = 0.6
    robot_restitution: Unit = 0.4
    goal_restitution: Unit = 0.0
    ground_restitution: Unit = 0.5
    contact_friction: NonNegative = 0.3


class KickerConfig(Section):
    """Flat and chip kicker: fires when armed, charged and the ball touches the dribbler face."""

    max_speed_mps: Positive = 6.5
    recharge_s: NonNegative = 0.5
    chip_angle_deg: Annotated[float, Meta(gt=0.0, lt=90.0)] = 45.0
    touch_tolerance_m: NonNegative = 0.004


class DribblerConfig(Section):
    """Spring-damper pull of the ball to the dribbler contact point, scaled by dribbler percent."""

    stiffness_n_per_m: NonNegative = 300.0
    damping_ns_per_m: NonNegative = 3.0
    max_force_n: NonNegative = 2.0
    capture_depth_m: NonNegative = 0.015


class SimConfig(Section):
    """All simulator physics settings; ``firmware_arithmetic`` picks the robots' PID arithmetic."""

    physics: PhysicsConfig = msgspec.field(default_factory=PhysicsConfig)
    body: BodyConfig = msgspec.field(default_factory=BodyConfig)
    motor: MotorConfig = msgspec.field(default_factory=MotorConfig)
    traction: TractionConfig = msgspec.field(default_factory=TractionConfig)
    ball: BallConfig = msgspec.field(default_factory=BallConfig)
    kicker: KickerConfig = msgspec.field(default_factory=KickerConfig)
    dribbler: DribblerConfig = msgspec.field(default_factory=DribblerConfig)
    firmware_arithmetic: Literal["fixed", "float"] = "float"
    seed: Annotated[int, Meta(ge=0)] = 0
