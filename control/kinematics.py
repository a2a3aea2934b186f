"""Omni-wheel kinematics of the paper (eq. 1–8) for any number of wheels at any angles.

Wheel i sits at angle α_i from the robot's +x axis, distance b from the centre, and rolls along
(−sin α_i, cos α_i), so with wheel radius r

    r·ω_i = b·ω + v_x·(−sin α_i) + v_y·cos α_i,

i.e. ω_wheels = J · (v_x, v_y, ω) with row i of J equal to (−sin α_i, cos α_i, b) / r. Body
velocities are in the robot frame (m/s, m/s, rad/s); wheel speeds in rad/s. Every function takes
arrays with any leading dimensions (one row per robot), so a whole team is one call.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from core.geometry import robot_to_world, world_to_robot

if TYPE_CHECKING:
    from control.config import RobotConfig

_RANK_TOL = 1e-9


class WheelLayout:
    """An immutable wheel layout with its Jacobian, checked for full rank at construction."""

    __slots__ = ("_angles", "_b", "_jac", "_max", "_pinv", "_r")

    def __init__(self, angles_rad: Sequence[float], wheel_distance_m: float,
                 wheel_radius_m: float, max_wheel_speed_radps: float) -> None:
        angles = tuple(float(a) for a in angles_rad)
        if len(angles) < 3:
            raise ValueError(f"wheel layout: needs at least 3 wheels to control (v_x, v_y, ω), "
                             f"got {len(angles)} wheel angle(s)")
        if not all(math.isfinite(a) for a in angles):
            raise ValueError(f"wheel layout: wheel angles must be finite, got {angles}")
        for name, value in (("wheel_distance_m", wheel_distance_m),
                            ("wheel_radius_m", wheel_radius_m),
                            ("max_wheel_speed_radps", max_wheel_speed_radps)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"wheel layout: {name} must be a finite value > 0, got {value}"
                                 + (" (b = 0 leaves the rotation ω unobservable)"
                                    if name == "wheel_distance_m" else ""))
        a = np.asarray(angles)
        unit = np.column_stack([-np.sin(a), np.cos(a), np.ones_like(a)])
        sv = np.linalg.svd(unit, compute_uv=False)
        rank = int(np.sum(sv > _RANK_TOL * sv[0]))
        if rank < 3:
            sv_t = np.linalg.svd(unit[:, :2], compute_uv=False)
            if np.sum(sv_t > _RANK_TOL * sv_t[0]) < 2:
                why = "all wheels roll along parallel directions, so one translation is lost"
            else:
                why = ("the wheels roll along only two distinct directions, so rotation cannot "
                       "be told apart from translation")
            degs = ", ".join(f"{math.degrees(x):g}" for x in angles)
            raise ValueError(f"wheel layout with angles ({degs}) deg is rank-deficient "
                             f"(rank {rank} < 3): {why}")
        self._angles = angles
        self._b = float(wheel_distance_m)
        self._r = float(wheel_radius_m)
        self._max = float(max_wheel_speed_radps)
        jac = np.column_stack([-np.sin(a), np.cos(a), np.full_like(a, self._b)]) / self._r
        jac.flags.writeable = False
        pinv = np.linalg.pinv(jac)
        pinv.flags.writeable = False
        self._jac = jac
        self._pinv = pinv

    @classmethod
    def from_config(cls, config: RobotConfig) -> WheelLayout:
        """The layout of a ``RobotConfig`` (angles in degrees there)."""
        return cls([math.radians(d) for d in config.wheel_angles_deg], config.wheel_distance_m,
                   config.wheel_radius_m, config.max_wheel_speed_radps)

    @property
    def angles_rad(self) -> tuple[float, ...]:
        return self._angles

    @property
    def wheel_distance_m(self) -> float:
        return self._b

    @property
    def wheel_radius_m(self) -> float:
        return self._r

    @property
    def max_wheel_speed_radps(self) -> float:
        return self._max

    @property
    def n_wheels(self) -> int:
        return len(self._angles)

    @property
    def jacobian(self) -> np.ndarray:
        """J (n, 3): wheel speeds rad/s = J @ (v_x m/s, v_y m/s, ω rad/s); read-only."""
        return self._jac

    @property
    def pseudo_inverse(self) -> np.ndarray:
        """J⁺ (3, n), the least-squares forward kinematics; read-only."""
        return self._pinv

    def __repr__(self) -> str:
        degs = ", ".join(f"{math.degrees(x):g}" for x in self._angles)
        return (f"WheelLayout(angles_deg=({degs}), wheel_distance_m={self._b}, "
                f"wheel_radius_m={self._r}, max_wheel_speed_radps={self._max})")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, WheelLayout):
            return NotImplemented
        return (self._angles, self._b, self._r, self._max) == (
            other._angles, other._b, other._r, other._max)

    def __hash__(self) -> int:
        return hash((self._angles, self._b, self._r, self._max))

    def _last_dim(self, x, size: int, name: str) -> np.ndarray:
        arr = np.asarray(x, dtype=float)
        if arr.ndim == 0 or arr.shape[-1] != size:
            raise ValueError(f"{name}: last dimension must be {size}, got shape {arr.shape}")
        return arr

    def wheel_speeds(self, body_vel) -> np.ndarray:
        """Inverse kinematics: body velocity (…, 3) robot frame → wheel speeds (…, n) rad/s."""
        return self._last_dim(body_vel, 3, "body_vel") @ self._jac.T

    def body_velocity(self, wheel_speeds) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics by least squares: wheel speeds (…, n) → (body velocity (…, 3),
        residual (…,) rad/s).

        The residual is the Euclidean norm of the wheel-speed misfit; it is zero for consistent
        wheels and grows when a wheel slips (identically zero with 3 wheels: no redundancy).
        """
        w = self._last_dim(wheel_speeds, self.n_wheels, "wheel_speeds")
        body = w @ self._pinv.T
        residual = np.linalg.norm(w - body @ self._jac.T, axis=-1)
        return body, residual

    def saturate(self, body_vel) -> np.ndarray:
        """``saturate`` with this layout's Jacobian and limit."""
        return saturate(self._last_dim(body_vel, 3, "body_vel"), self._jac, self._max)


#: Body velocities above this are scaled down to it first, so J·v cannot overflow
HUGE_BODY_VEL = 1e150


def saturate(body_vel, jacobian, max_wheel_speed_radps) -> np.ndarray:
    """Scale each robot's body velocity (…, 3) by one factor so that no wheel of its Jacobian
    ((n, 3), or (…, n, 3) per robot) exceeds its limit (scalar or (…,)).

    The direction of motion (and the ratio of turning to driving) is kept; a velocity within
    the limits is returned unchanged. Any finite input gives a finite result (a velocity near
    the float maximum is scaled before the Jacobian is applied).
    """
    v = np.asarray(body_vel, dtype=float)
    big = np.abs(v).max(axis=-1, keepdims=True)
    if (big > HUGE_BODY_VEL).any():
        v = v * (HUGE_BODY_VEL / np.maximum(big, HUGE_BODY_VEL))
    jac = np.asarray(jacobian, dtype=float)
    if jac.ndim == 2:
        wheels = v @ jac.T
    else:
        # per robot, summed in this order (``planner.kernels.robot_commands`` does the same)
        vb = v[..., None, :]
        wheels = jac[..., 0] * vb[..., 0] + jac[..., 1] * vb[..., 1] + jac[..., 2] * vb[..., 2]
    peak = np.abs(wheels).max(axis=-1)
    limit = np.asarray(max_wheel_speed_radps, dtype=float)
    with np.errstate(divide="ignore"):
        factor = np.minimum(1.0, limit / peak)
    return v * factor[..., None]


class TeamWheels:
    """The wheel layouts of N robots stacked for one vectorised call: Jacobians (N, n, 3) with n
    the most wheels of any robot (a robot with fewer gets zero rows, which need no speed) and
    limits (N,). ``wheels`` (N, n) marks each robot's real wheels."""

    __slots__ = ("jacobian", "layouts", "max_wheel_speed_radps", "wheels")

    def __init__(self, layouts: Sequence[WheelLayout]) -> None:
        self.layouts = tuple(layouts)
        n = max((lay.n_wheels for lay in self.layouts), default=0)
        self.jacobian = np.zeros((len(self.layouts), n, 3))
        self.wheels = np.zeros((len(self.layouts), n), bool)
        for i, lay in enumerate(self.layouts):
            self.jacobian[i, :lay.n_wheels] = lay.jacobian
            self.wheels[i, :lay.n_wheels] = True
        self.max_wheel_speed_radps = np.array([lay.max_wheel_speed_radps
                                               for lay in self.layouts])
        for arr in (self.jacobian, self.wheels, self.max_wheel_speed_radps):
            arr.flags.writeable = False

    def wheel_speeds(self, body_vel) -> np.ndarray:
        """Wheel speeds (N, n) rad/s of body velocities (N, 3); 0 for wheels a robot lacks."""
        return np.einsum("nij,nj->ni", self.jacobian, np.asarray(body_vel, dtype=float))

    def saturate(self, body_vel) -> np.ndarray:
        """``saturate`` per robot with its own layout."""
        return saturate(body_vel, self.jacobian, self.max_wheel_speed_radps)


def world_to_body(vel_world, theta_rad) -> np.ndarray:
    """Field-frame velocity (…, 3) = (v_x, v_y, ω) of robots facing ``theta_rad`` (…) → robot
    frame."""
    v = np.asarray(vel_world, dtype=float)
    return _stack3(*world_to_robot(v[..., 0], v[..., 1], theta_rad), v)


def body_to_world(body_vel, theta_rad) -> np.ndarray:
    """Robot-frame velocity (…, 3) of robots facing ``theta_rad`` (…) → field frame."""
    v = np.asarray(body_vel, dtype=float)
    return _stack3(*robot_to_world(v[..., 0], v[..., 1], theta_rad), v)


def _stack3(vx, vy, v) -> np.ndarray:
    """(vx, vy, v's ω) stacked on a last axis of 3 (broadcast where θ had more dimensions)."""
    out = np.empty((*vx.shape, 3))
    out[..., 0] = vx
    out[..., 1] = vy
    out[..., 2] = v[..., 2]
    return out
