"""Wheel-level drive dynamics of many omni-wheel robots, stepped together in one compiled call.

Per wheel i of robot j (rolling direction (−sin α_i, cos α_i) at b·(cos α_i, sin α_i) in the robot
frame, W row i = (−sin α_i, cos α_i, b)):

    motor + wheel:  J·dω/dt = K_u·u − B·ω − r·F            K_u = G·k_t·V_s/R,  B = G²·k_t·k_e/R + b
    traction:       F = k_s·(r·ω − W_i·q),  |F| ≤ μ·m·g/n   (q = body velocity, robot frame)
    chassis:        M·dq/dt = Wᵀ·F − C·q + (contacts)       M = diag(m, m, I), C = roller drag

The wheel inertia is tiny next to the stiffness k_s, so the step is implicit (backward Euler) in
ω and q together: eliminating ω leaves one 3×3 system per robot. A wheel whose traction would
exceed μ·N is clamped to ±μ·N (it slips) and the system is solved again for the others; the
slipping set only grows, so at most n passes. For a given slipping set the step is linear in
(ω, PWM, q, clamped forces), so it is precomputed per robot for all 2^n sets as one matrix, and a
step is one matrix-vector product per robot (plus one per extra pass), all robots in one compiled
call (``sim.kernels``). The chassis part is
integrated by pymunk with the returned wrench; pymunk's semi-implicit Euler reproduces the
predicted q except where contacts act. Frame rotation within one step is neglected (O(ω·dt)).
"""

from __future__ import annotations

import math

import numpy as np

from control.config import RobotConfig
from core.jit import kernels
from sim.config import SimConfig


class WheelDrive:
    """Drive state (wheel speeds, encoder angles) and constants of ``n_robots`` identical robots.

    ``rng`` draws the per-wheel motor-constant spread (``MotorConfig.constant_spread``).
    """

    def __init__(self, sim: SimConfig, robot: RobotConfig, n_robots: int,
                 rng: np.random.Generator) -> None:
        m, t = sim.motor, sim.traction
        h = sim.physics.dt_s
        alpha = np.radians(np.asarray(robot.wheel_angles_deg, dtype=float))
        k = alpha.size
        b, r = robot.wheel_distance_m, robot.wheel_radius_m
        self.n_robots, self.n_wheels, self.dt_s = n_robots, k, h
        self.wheel_radius_m = r
        self.W = np.column_stack([-np.sin(alpha), np.cos(alpha), np.full(k, b)])
        self.mass_kg = sim.body.mass_kg
        self.inertia_kgm2 = body_inertia_kgm2(sim, robot)
        spread = 1.0 + m.constant_spread * rng.standard_normal((n_robots, k))
        kt = m.torque_constant_nm_per_a * spread
        ke = m.back_emf_v_per_radps * spread
        g = m.gear_ratio
        self.k_u = g * kt * m.supply_voltage_v / m.winding_resistance_ohm
        self.b_damp = g * g * kt * ke / m.winding_resistance_ohm + m.viscous_friction_nms
        self.j_wheel = wheel_inertia_kgm2(sim)
        d = self.j_wheel / h + self.b_damp
        ks = t.slip_stiffness_n_per_mps
        self._d = d
        self._kappa = ks / (1.0 + ks * r * r / d)
        self._r_over_d = r / d
        self._j_over_h = self.j_wheel / h
        self.f_max_n = t.carpet_friction * sim.body.mass_kg * sim.body.gravity_mps2 / k
        mdiag = np.array([self.mass_kg, self.mass_kg, self.inertia_kgm2]) / h
        self._m_over_h = mdiag
        lat = np.column_stack([np.cos(alpha), np.sin(alpha), np.zeros(k)])
        self.C = t.roller_drag_n_per_mps * lat.T @ lat
        masks = ((np.arange(1 << k)[:, None] >> np.arange(k)) & 1).astype(bool)   # (2^k, k)
        free_kappa = self._kappa[:, None, :] * ~masks[None]                       # (n, 2^k, k)
        a = (np.diag(mdiag) + self.C)[None, None] + np.einsum(
            "nsi,ia,ib->nsab", free_kappa, self.W, self.W)
        # Stored transposed, (inputs, outputs), one row per input: the kernel's sums then run
        # along contiguous memory. Table row of robot j and slipping set s: j·2^k + s (bit i of
        # s: wheel i slips).
        maps = self._linear_maps(np.linalg.inv(a), masks).swapaxes(-1, -2)
        self._maps = np.ascontiguousarray(maps.reshape(-1, *maps.shape[2:]))
        self._kernels = kernels("sim.kernels")   # compiled, or loaded from numba's cache, now
        self._slipping_bool = np.zeros((n_robots, k), dtype=bool)
        # The step's input vector per robot, [ω, PWM, q, F_clamped]. PWM also lives in a
        # contiguous (n, k) array of its own, which the firmware's PID writes; the kernel copies
        # it in.
        self._z = np.zeros((n_robots, 3 * k + 3))
        self.omega_radps = self._z[:, :k]
        self.q_body = self._z[:, 2 * k:2 * k + 3]
        self.pwm = np.zeros((n_robots, k))
        # The step's outputs [wrench, traction, new ω] per robot; ``step`` returns the wrench
        # columns and ``traction_n`` views the traction columns (both valid until the next step).
        self._y = np.zeros((n_robots, 3 + 2 * k))
        self.wrench_body = self._y[:, :3]
        self.traction_n = self._y[:, 3:3 + k]
        self._no_slip = np.zeros((n_robots, k), dtype=bool)
        self._no_slip.flags.writeable = False
        self.slipping = self._no_slip
        cpr = m.encoder_counts_per_rev * g
        self._rad_per_count = 2 * math.pi / cpr if cpr else 0.0
        self._angle_rad = np.zeros((n_robots, k))
        self._counts = np.zeros((n_robots, k))
        self._measured = np.zeros((n_robots, k))

    def _linear_maps(self, ainv: np.ndarray, masks: np.ndarray) -> np.ndarray:
        """T (n, 2^k, 3 + 2k, 3k + 3): [wrench, traction, new ω] = T[s] @ [ω, PWM, q, F_clamped]
        when the wheels of set s slip (their traction is the clamped input, the others follow
        the implicit step); built by applying the step to unit inputs."""
        k = self.n_wheels
        m = 3 * k + 3
        unit = np.eye(m)[:, None, None, :]                                 # (m, 1, 1, m)
        omega, pwm, q, f_c = (unit[..., :k], unit[..., k:2 * k], unit[..., 2 * k:2 * k + 3],
                              unit[..., 2 * k + 3:])
        p = self._j_over_h * omega + self.k_u[None, :] * pwm               # (m, 1, n, k)
        s_hat = p * self._r_over_d
        slip = masks[None, :, None, :]                                     # (1, 2^k, 1, k)
        rhs = q * self._m_over_h + np.where(slip, f_c, self._kappa * s_hat) @ self.W
        q_new = np.einsum("nsab,msnb->msna", ainv, rhs)                    # (m, 2^k, n, 3)
        force = np.where(slip, f_c, self._kappa * (s_hat - q_new @ self.W.T))
        wrench = force @ self.W - q_new @ self.C
        omega_new = (p - self.wheel_radius_m * force) / self._d
        out = np.concatenate([wrench, force, omega_new], axis=-1)         # (m, 2^k, n, 3 + 2k)
        return np.ascontiguousarray(out.transpose(2, 1, 3, 0))

    @property
    def measured_radps(self) -> np.ndarray:
        """What the encoders reported over the last step: the exact speeds, or with
        ``encoder_counts_per_rev`` the count difference over the step."""
        return self._measured if self._rad_per_count else self.omega_radps

    def step(self) -> np.ndarray:
        """Advance the wheels one step under ``pwm`` (n, k) from the body velocity ``q_body``
        (n, 3, robot frame), both set by the caller; returns the chassis wrench (n, 3): body-frame
        force x, y (N) and torque (N·m), a view valid until the next step."""
        self._slipped(self._kernels.drive_step(self._z, self.pwm, self._maps, self.f_max_n,
                                               self._y, self._slipping_bool))
        return self.wrench_body

    def step_bodies(self, state: np.ndarray, rot: np.ndarray, wrench: np.ndarray) -> None:
        """``step`` from the robots' body state (n, 6: angle, x, y, vx, vy, ω, field frame, as
        ``sim.batch`` reads it), the wrench written into ``wrench`` (n, 3) in the field frame;
        cos θ and sin θ of each robot left in ``rot`` (n, 2). One compiled call."""
        self._slipped(self._kernels.drive_step_field(
            state, self._z, self.pwm, self._maps, self.f_max_n, self._y, self._slipping_bool,
            rot, wrench))

    def _slipped(self, n_slipping: int) -> None:
        """After a step: the slipping flags (a read-only all-false array when none slips) and the
        encoder reading."""
        self.slipping = self._slipping_bool if n_slipping else self._no_slip
        if self._rad_per_count:
            self._angle_rad = self._angle_rad + self.omega_radps * self.dt_s
            counts = np.floor(self._angle_rad / self._rad_per_count)
            self._measured = (counts - self._counts) * (self._rad_per_count / self.dt_s)
            self._counts = counts

    def reset(self, robot_index: int) -> None:
        """Stop the wheels of one robot (teleport): speeds, traction and encoder reading to 0."""
        self.omega_radps[robot_index] = 0.0
        self.traction_n[robot_index] = 0.0
        self._measured[robot_index] = 0.0


def body_inertia_kgm2(sim: SimConfig, robot: RobotConfig) -> float:
    """Chassis moment of inertia: the configured value, else a uniform disk of the robot radius."""
    if sim.body.inertia_kgm2 is not None:
        return sim.body.inertia_kgm2
    return 0.5 * sim.body.mass_kg * robot.radius_m ** 2


def wheel_inertia_kgm2(sim: SimConfig) -> float:
    """Inertia on the wheel axle: rotor reflected through the gear (× G²) plus the wheel's own."""
    m = sim.motor
    return m.rotor_inertia_kgm2 * m.gear_ratio ** 2 + m.wheel_inertia_kgm2
