"""The wheel-speed budget of planned motion: how fast a robot may turn while it drives."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from control.kinematics import WheelLayout


@lru_cache(maxsize=8)
def _wheel_rows(layout: WheelLayout) -> tuple[np.ndarray, np.ndarray]:
    """‖J_i,xy‖ and |J_i,ω| (n,) of a layout's wheels (layouts are immutable: computed once)."""
    jac = layout.jacobian
    return np.hypot(jac[:, 0], jac[:, 1]), np.abs(jac[:, 2])


def rotation_budget(layout: WheelLayout, speed_mps, headroom_frac: float, omega_cap_radps,
                    omega_floor_radps) -> np.ndarray:
    """Largest |ω| (rad/s) that, added to translation at ``speed_mps``, needs no wheel speed above
    (1 − headroom)·limit, whatever the direction of travel.

    Wheel i needs |J_i·(v, ω)| ≤ ‖J_i,xy‖·|v| + |J_i,ω|·|ω|, tight for the worst direction, so the
    budget is min_i ((1 − h)·ω_max − ‖J_i,xy‖·|v|) / |J_i,ω|, clipped to [floor, cap].
    """
    row_xy, row_w = _wheel_rows(layout)
    limit = (1.0 - headroom_frac) * layout.max_wheel_speed_radps
    v = np.asarray(speed_mps, dtype=float)[..., None]
    w = ((limit - row_xy * v) / row_w).min(axis=-1)
    return np.minimum(np.maximum(w, omega_floor_radps), omega_cap_radps)


def translation_cap(layout: WheelLayout, headroom_frac: float, omega_floor_radps: float) -> float:
    """Largest translational speed that still leaves ``omega_floor`` of rotation on the wheels."""
    jac = layout.jacobian
    row_xy = np.hypot(jac[:, 0], jac[:, 1])
    limit = (1.0 - headroom_frac) * layout.max_wheel_speed_radps
    return float(np.min((limit - np.abs(jac[:, 2]) * omega_floor_radps) / row_xy))
