"""The wheel-speed budget of planned motion: how fast a robot may turn while it drives.

Both functions take one ``WheelLayout`` or a ``TeamWheels`` (one layout per robot; the results
are then per robot, N leading).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from control.kinematics import TeamWheels, WheelLayout
from planner.jit import kernels


@lru_cache(maxsize=32)
def _wheel_rows(wheels: WheelLayout | TeamWheels):
    """‖J_i,xy‖, |J_i,ω| ((n,) or (N, n)) and the limit (scalar or (N, 1)) of each wheel (the
    layouts are immutable: computed once). A wheel a robot lacks has zero rows."""
    jac = wheels.jacobian
    limit = np.asarray(wheels.max_wheel_speed_radps, dtype=float)
    if jac.ndim == 3:
        limit = limit[:, None]
    return np.hypot(jac[..., 0], jac[..., 1]), np.abs(jac[..., 2]), limit


def wheel_rows(wheels: TeamWheels) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A team's ‖J_i,xy‖ and |J_i,ω| (N, n) and each robot's wheel limit (N,): the wheel rows
    ``rotation_budget``'s compiled form (and ``planner.kernels.rotation_rows``) read."""
    row_xy, row_w, limit = _wheel_rows(wheels)
    return row_xy, row_w, limit[:, 0]


def rotation_budget(wheels: WheelLayout | TeamWheels, speed_mps, headroom_frac: float,
                    omega_cap_radps, omega_floor_radps) -> np.ndarray:
    """Largest |ω| (rad/s) that, added to translation at ``speed_mps``, needs no wheel speed above
    (1 − headroom)·limit, whatever the direction of travel.

    Wheel i needs |J_i·(v, ω)| ≤ ‖J_i,xy‖·|v| + |J_i,ω|·|ω|, tight for the worst direction, so the
    budget is min_i ((1 − h)·ω_max − ‖J_i,xy‖·|v|) / |J_i,ω|, clipped to [floor, cap].
    """
    row_xy, row_w, limit = _wheel_rows(wheels)
    v = np.asarray(speed_mps, dtype=float)
    if row_xy.ndim == 2 and v.shape == (len(row_xy),):
        # a team at one speed per robot: one compiled call
        return kernels().rotation_budget(*wheel_rows(wheels), v, float(headroom_frac),
                                         float(omega_cap_radps), float(omega_floor_radps))
    v = v[..., None]
    with np.errstate(divide="ignore"):
        w = np.minimum.reduce(((1.0 - headroom_frac) * limit - row_xy * v) / row_w, axis=-1)
    return np.minimum(np.maximum(w, omega_floor_radps), omega_cap_radps)


def translation_cap(wheels: WheelLayout | TeamWheels, headroom_frac: float,
                    omega_floor_radps: float):
    """Largest translational speed that still leaves ``omega_floor`` of rotation on the wheels
    (float for a layout, (N,) for a team)."""
    row_xy, row_w, limit = _wheel_rows(wheels)
    with np.errstate(divide="ignore"):
        cap = (((1.0 - headroom_frac) * limit - row_w * omega_floor_radps) / row_xy).min(axis=-1)
    return float(cap) if cap.ndim == 0 else cap
