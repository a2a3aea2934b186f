"""The command law: feed-forward through a first-order drive plus clamped P feedback."""

from __future__ import annotations

import numpy as np

from core.geometry import wrap_angle


def feed_forward(ref_vel, ref_acc, lead_s: float) -> np.ndarray:
    """Field-frame command (N, 3) that makes a robot-frame first-order drive (time constant
    ``lead_s``) move at ``ref_vel``: u = v + τ·(a − ω·J·v), J the +90° rotation.

    With b the body velocity, ḃ = (u_b − b)/τ and v = R(θ)·b, asking v = v_ref gives
    u_b = R(−θ)(v_ref + τ·a_ref) − τ·ω·J·R(−θ)·v_ref; the ω term is the body frame turning under
    the lagging velocity (without it a turning robot drifts sideways by about ω·τ·|v|).
    """
    v = np.asarray(ref_vel, float)
    a = np.asarray(ref_acc, float)
    w = v[:, 2]
    out = v + lead_s * a
    out[:, 0] += lead_s * w * v[:, 1]
    out[:, 1] -= lead_s * w * v[:, 0]
    return out


def feedback(ref_pos, pred_pose, *, kp_pos: float, kp_theta: float, max_corr_mps: float,
             max_corr_radps: float) -> np.ndarray:
    """Clamped P correction (N, 3) on the pose error ``ref_pos`` − ``pred_pose`` (θ the short
    way round): added to ``feed_forward`` by ``MotionPlanner``."""
    err = np.asarray(ref_pos, float) - np.asarray(pred_pose, float)
    out = np.empty_like(err)
    err_xy = err[:, :2] * kp_pos
    norm = np.hypot(err_xy[:, 0], err_xy[:, 1])
    out[:, :2] = err_xy * np.minimum(1.0, max_corr_mps / np.maximum(norm, 1e-12))[:, None]
    out[:, 2] = np.minimum(np.maximum(kp_theta * wrap_angle(err[:, 2]), -max_corr_radps),
                           max_corr_radps)
    return out


def clamp_speed(u_field, cap_mps) -> np.ndarray:
    """Scale translation (N, 3) down to |v| ≤ ``cap_mps`` (N,); rotation untouched."""
    u = np.array(u_field, float)
    speed = np.hypot(u[:, 0], u[:, 1])
    u[:, :2] *= np.minimum(1.0, np.asarray(cap_mps, float) / np.maximum(speed, 1e-12))[:, None]
    return u
