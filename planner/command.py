"""The command law: feed-forward through a first-order drive plus clamped P feedback."""

from __future__ import annotations

import numpy as np

from control.kinematics import TeamWheels
from planner.config import FeedbackConfig
from planner.jit import kernels


def robot_commands(ref_pos, ref_vel, ref_acc, pred_pose, fb: FeedbackConfig, cap_mps, zero,
                   half_tick_s: float, wheels: TeamWheels) -> tuple[np.ndarray, np.ndarray]:
    """Robot-frame and field-frame commands (N, 3) of one tick, wheel-saturated.

    The command law: ``feed_forward`` of the reference velocity and acceleration plus a P
    correction on the pose error ``ref_pos`` − ``pred_pose`` (gains ``kp_pos_per_s``,
    ``kp_theta_per_s``; θ the short way round; clamped to ``max_correction_mps`` /
    ``_radps``), the translation then scaled down (direction kept) to at most the larger of
    ``cap_mps`` (N,) and the feed-forward's own speed (a robot braking from above the cap
    keeps its braking profile); zero for the robots ``zero`` (N,). It is turned into the robot
    frame at the heading mid-tick (predicted θ + reference ω · ``half_tick_s``,
    ``control.kinematics.world_to_body``), scaled so no wheel exceeds its limit
    (``control.kinematics.saturate`` with each robot's layout) and turned back
    (``body_to_world``). One compiled call (``planner.kernels.robot_commands``, the same
    arithmetic as those functions: tested equal bit for bit)."""
    f = np.asarray
    ref_pos = f(ref_pos, float)
    cap = f(cap_mps, float)
    if cap.shape != (len(ref_pos),):
        cap = np.broadcast_to(cap, (len(ref_pos),))
    return kernels().robot_commands(ref_pos, f(ref_vel, float), f(ref_acc, float),
                                    f(pred_pose, float), fb.actuator_tau_s, fb.kp_pos_per_s,
                                    fb.kp_theta_per_s, fb.max_correction_mps,
                                    fb.max_correction_radps, cap, f(zero, bool),
                                    float(half_tick_s), wheels.jacobian,
                                    wheels.max_wheel_speed_radps)


def feed_forward(ref_vel, ref_acc, lead_s: float) -> np.ndarray:
    """Field-frame command (N, 3) that makes a robot-frame first-order drive (time constant
    ``lead_s``) move at ``ref_vel``: u = v + τ·(a − ω·J·v), J the +90° rotation.

    With b the body velocity, ḃ = (u_b − b)/τ and v = R(θ)·b, asking v = v_ref gives
    u_b = R(−θ)(v_ref + τ·a_ref) − τ·ω·J·R(−θ)·v_ref; the ω term is the body frame turning under
    the lagging velocity (without it a turning robot drifts sideways by about ω·τ·|v|).
    (``robot_commands``' law with no pose error and no speed cap.)
    """
    v = np.asarray(ref_vel, float)
    zero = np.zeros_like(v)
    return kernels().command(zero, v, np.asarray(ref_acc, float), zero, lead_s, 1.0, 1.0, 1.0,
                             1.0, np.full(len(v), np.inf))
