"""The robot as host and firmware know it: wheel layout, wheel limit and controller gains."""

from __future__ import annotations

import msgspec

from core.config import Section


class PidConfig(Section):
    """Gains of eq. 9, u = k_p (e + 1/T_i ∫e dt + T_d de/dt), on wheel speed in rad/s to PWM.

    Defaults are SIMC gains (control.sysid.simc_pid, τ_c = 10 ms) for the nominal wheel drive of
    docs/control.md: K = 180 rad/s per unit PWM, τ = 30 ms, dead time 1 ms (one sample).
    ``tracking_time_s`` is the back-calculation anti-windup time T_t; None means √(T_i·T_d) with
    derivative action, else T_i.
    """

    kp: float = 0.015
    ti_s: float = 0.03
    td_s: float = 0.0
    derivative_filter_s: float = 0.002
    sample_time_s: float = 0.001
    output_limit: float = 1.0
    tracking_time_s: float | None = None


class RobotConfig(Section):
    """Geometry and limits of one robot type (defaults: a typical SSL robot, DESIGN.md layout)."""

    wheel_angles_deg: tuple[float, ...] = (60.0, 135.0, 225.0, 300.0)
    wheel_distance_m: float = 0.081
    wheel_radius_m: float = 0.027
    max_wheel_speed_radps: float = 150.0
    radius_m: float = 0.09
    front_cut_m: float = 0.055
    height_m: float = 0.15
    pid: PidConfig = msgspec.field(default_factory=PidConfig)
    watchdog_s: float = 0.1
