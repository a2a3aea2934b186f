"""Planner configuration: tick rate, motion limits, latency, feedback, avoidance and rule distances.

Defaults are a strong SSL team's (3 m/s, 3 m/s² accelerating) except braking: 3.5 m/s², below the
simulated carpet's weakest-direction friction limit (4.1 m/s² sideways, docs/sim.md), because the
2-D limits hold in every direction and a harder brake slips and overshoots. Every default lives
here once; derivations and reasons are in ``docs/planner.md``.
"""

from __future__ import annotations

from typing import Annotated

import msgspec
from msgspec import Meta

from core.config import Section

Positive = Annotated[float, Meta(gt=0.0)]
NonNegative = Annotated[float, Meta(ge=0.0)]
Fraction = Annotated[float, Meta(ge=0.0, lt=1.0)]


class LimitsConfig(Section):
    """2-D motion limits (any direction) and rotation limits of the planned trajectories.

    ``max_omega_radps`` is an upper bound: the planner lowers it per robot so that translation plus
    rotation never needs a wheel speed above the motor limit (``wheel_headroom_frac`` of the wheel
    speed is kept free for the feedback correction).
    """

    max_speed_mps: Positive = 3.0
    max_accel_mps2: Positive = 3.0
    max_brake_mps2: Positive = 3.5
    max_jerk_mps3: Positive = 50.0
    max_omega_radps: Positive = 20.0
    max_alpha_radps2: Positive = 50.0
    max_angular_jerk_radps3: Positive = 500.0
    min_omega_radps: Positive = 2.0
    wheel_headroom_frac: Fraction = 0.1


class LatencyConfig(Section):
    """Latency compensation: the state is predicted from the instant it was valid for to the
    instant the command takes effect.

    ``vision_delay_s`` is how much older the world state is than its ``t_ns`` stamp (0 for a
    tracker that stamps the capture instant, as ours does; set it for sources that stamp on
    arrival). The command latency (from computing a command to the robot applying it) is the
    radio's measurement (``CommandLatency``); ``radio_latency_s`` is only the prior until the
    first one arrives (the embedded simulator's own figure there), and measurements above
    ``max_radio_latency_s`` are clamped to it.
    """

    vision_delay_s: NonNegative = 0.0
    radio_latency_s: NonNegative = 0.01
    max_radio_latency_s: Annotated[float, Meta(ge=0.0, le=1.0)] = 0.1


class FeedbackConfig(Section):
    """Feed-forward and position feedback of the command law (see docs/planner.md, stability).

    ``actuator_tau_s`` is the first-order time constant of the robot's velocity response, used
    both to predict the state over the latency and as the feed-forward lead (u = v + τ·a).
    """

    kp_pos_per_s: Positive = 6.0
    kp_theta_per_s: Positive = 6.0
    actuator_tau_s: NonNegative = 0.012
    max_correction_mps: Positive = 0.5
    max_correction_radps: Positive = 4.0
    reseed_error_m: Positive = 0.15
    reseed_error_rad: Positive = 0.5
    model_reset_mps: Positive = 0.5
    model_reset_radps: Positive = 2.0
    follow_start_tol_m: Positive = 0.01
    follow_start_tol_rad: Positive = 0.03
    follow_settle_s: Positive = 0.5
    history_len: Annotated[int, Meta(ge=2, le=64)] = 16


class AvoidConfig(Section):
    """Obstacle clearances and the sub-destination search (TIGERs-style).

    Sub-destinations lie at ``angles_deg`` off the direct line on both sides at ``length_factors``
    times its length; each is tried with a switch back to the goal at ``switch_fractions`` of the
    sub-path's duration. Per tick ``candidate_budget`` new draws from that grid are shared among
    the robots whose direct plan collides (1 to ``candidates_per_tick`` each), plus each one's
    last winner, from a generator seeded with ``seed``; a new winner must be ``hysteresis_s``
    faster than the kept one. A robot whose direct plan collides within ``urgent_s`` gets its
    candidates in the same tick, others from the next tick on. Samples are ``sample_dt_s`` apart
    up to ``coarse_after_s``, twice that up to ``horizon_s`` (moving obstacles are checked up to
    here) and three times that up to ``static_horizon_s`` (boxes, capsules, walls). Our robots
    count with their own ``RobotConfig.radius_m``, opponents as the league's largest
    (``core.patterns.ROBOT_RADIUS_M``, ``RobotConfig``'s default). A robot whose goal asks to
    keep on the field (``MotionGoal.keep_on_field``) keeps its centre within
    ``field_overhang_m`` of the field lines (0: on the field, half the body may be over; the
    referee rules a robot off the field once its body is wholly beyond a line). Robots keep
    their body ``defense_margin_m`` off a defense area they must not enter (the referee calls
    an entry at 2 cm inside: the 7 cm between are for contact and tracking error). When no
    plan is free, the one colliding latest wins, a collision with what does not move (a field
    line, a defense area, a goal, the placement corridor, the walls) counted
    ``static_priority_s`` earlier than it comes: crossing a line the rules draw is worse than
    coming close to a robot, and momentum toward a line cannot be undone later. Whatever the
    plan, no command drives into an opponent faster than the robot brakes to a stop
    ``contact_margin_m`` short of its body (``planner.contact``): a robot never presses one.
    """

    margin_m: NonNegative = 0.03
    margin_growth_mps: NonNegative = 0.05
    boundary_margin_m: NonNegative = 0.05
    field_overhang_m: NonNegative = 0.0
    defense_margin_m: NonNegative = 0.05
    goal_margin_m: NonNegative = 0.02
    horizon_s: Positive = 1.5
    static_horizon_s: Positive = 4.5
    sample_dt_s: Positive = 0.05
    coarse_after_s: Positive = 0.8
    obstacle_predict_s: Positive = 1.5
    angles_deg: tuple[float, ...] = (20.0, 45.0, 70.0, 100.0, 140.0)
    length_factors: tuple[float, ...] = (0.5, 1.0, 1.5)
    min_length_m: Positive = 0.4
    switch_fractions: tuple[float, ...] = (0.4, 0.7, 1.0)
    candidates_per_tick: Annotated[int, Meta(ge=1, le=90)] = 4
    candidate_budget: Annotated[int, Meta(ge=1)] = 10
    hysteresis_s: NonNegative = 0.05
    urgent_s: NonNegative = 0.3
    static_priority_s: NonNegative = 1.0
    contact_margin_m: NonNegative = 0.02
    seed: int = 0


class RulesConfig(Section):
    """Distances and speeds the SSL rules demand, with the planner's own safety margins."""

    stop_speed_mps: Positive = 1.5
    stop_speed_margin_mps: NonNegative = 0.1
    stop_ball_distance_m: Positive = 0.5
    stop_ball_margin_m: NonNegative = 0.05
    opponent_defense_distance_m: NonNegative = 0.2
    placement_distance_m: Positive = 0.5
    halt_brake_mps2: Positive = 3.5


class PlannerConfig(Section):
    """Everything the planner stage reads from the configuration.

    ``replan_ticks``: a robot whose goal, limits and avoid flag are unchanged keeps its
    (collision-free) translation plan and is replanned from scratch every ``replan_ticks``
    ticks (1: every tick). Each robot's plan is published at ``plan_rate_hz`` as
    ``plan_samples`` poses evenly spaced from now to the plan's end (for viewers).
    """

    tick_hz: Positive = 100.0
    replan_ticks: Annotated[int, Meta(ge=1)] = 10
    plan_rate_hz: Positive = 10.0
    plan_samples: Annotated[int, Meta(ge=2, le=100)] = 16
    limits: LimitsConfig = msgspec.field(default_factory=LimitsConfig)
    latency: LatencyConfig = msgspec.field(default_factory=LatencyConfig)
    feedback: FeedbackConfig = msgspec.field(default_factory=FeedbackConfig)
    avoid: AvoidConfig = msgspec.field(default_factory=AvoidConfig)
    rules: RulesConfig = msgspec.field(default_factory=RulesConfig)

    @property
    def tick_s(self) -> float:
        return 1.0 / self.tick_hz
