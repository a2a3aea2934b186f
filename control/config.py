"""The robot as host and firmware know it: wheel layout, wheel limit and controller gains.

``RobotConfig`` describes one robot. A team may field robots that differ (a spare with another
wheel layout, a robot with worn wheels): the stack config's ``[robots.N]`` tables and a
scenario's per-robot ``robot`` tables hold any ``RobotConfig`` keys for robot N, and
``robot_configs`` resolves them into one ``RobotConfig`` per robot id, the one place that merge
is done, for the sim, the firmware, the radio and the planner alike.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Mapping
from typing import Annotated, Any

import msgspec
import numpy as np
from msgspec import Meta

from core import patterns
from core.config import ALLOW_INF, KeyedError, Section, build, merge

Positive = Annotated[float, Meta(gt=0.0)]
NonNegative = Annotated[float, Meta(ge=0.0)]
#: Largest wheel speed a wheel packet v1 carries: an i16 in units of 0.01 rad/s.
PACKET_MAX_WHEEL_SPEED_RADPS = 327.67


class PidConfig(Section):
    """Gains of eq. 9, u = k_p (e + 1/T_i ∫e dt + T_d de/dt), on wheel speed in rad/s to PWM.

    Defaults are SIMC gains (control.sysid.simc_pid, τ_c = 10 ms) for the nominal wheel drive of
    docs/control.md: K = 180 rad/s per unit PWM, τ = 30 ms, dead time 1 ms (one sample).
    ``ti_s`` may be ``inf`` (no integral action). ``tracking_time_s`` is the back-calculation
    anti-windup time T_t; None means √(T_i·T_d) with derivative action, else T_i.
    """

    kp: Positive = 0.015
    ti_s: Annotated[float, Meta(gt=0.0, extra=ALLOW_INF)] = 0.03
    td_s: NonNegative = 0.0
    derivative_filter_s: NonNegative = 0.002
    sample_time_s: Positive = 0.001
    output_limit: Positive = 1.0
    tracking_time_s: Positive | None = None

    def check(self) -> None:
        if self.tracking_time_s is not None and self.tracking_time_s < self.sample_time_s:
            raise KeyedError("tracking_time_s", f"must be >= sample_time_s "
                                                f"({self.sample_time_s} s), got "
                                                f"{self.tracking_time_s}")


class RobotConfig(Section):
    """Geometry and limits of one robot type (defaults: a typical SSL robot, DESIGN.md layout;
    its size the league's largest, ``core.patterns``)."""

    wheel_angles_deg: Annotated[tuple[float, ...], Meta(min_length=3, max_length=4)] = (
        60.0, 135.0, 225.0, 300.0)
    wheel_distance_m: Positive = 0.081
    wheel_radius_m: Positive = 0.027
    max_wheel_speed_radps: Annotated[float, Meta(gt=0.0, le=PACKET_MAX_WHEEL_SPEED_RADPS)] = 150.0
    radius_m: Positive = patterns.ROBOT_RADIUS_M
    front_cut_m: Positive = 0.055
    height_m: Positive = patterns.ROBOT_HEIGHT_M
    pid: PidConfig = msgspec.field(default_factory=PidConfig)
    watchdog_s: Positive = 0.1

    def check(self) -> None:
        if not self.front_cut_m < self.radius_m:
            raise KeyedError("front_cut_m", f"must be below radius_m ({self.radius_m} m), got "
                                            f"{self.front_cut_m}")
        if not _drives_all(self.wheel_angles_deg):
            raise KeyedError("wheel_angles_deg", f"wheels at {list(self.wheel_angles_deg)} deg "
                                                 "cannot drive v_x, v_y and ω independently")


@functools.cache
def _drives_all(wheel_angles_deg: tuple[float, ...]) -> bool:
    """True if wheels at these angles can drive v_x, v_y and ω independently (the rolling
    matrix has rank 3). Cached: a ``RobotConfig()`` is built in loops (the planner's tick), and
    the SVD was most of its cost."""
    a = np.radians(wheel_angles_deg)
    rolling = np.column_stack([-np.sin(a), np.cos(a), np.ones_like(a)])
    sv = np.linalg.svd(rolling, compute_uv=False)
    return bool(np.sum(sv > 1e-9 * sv[0]) >= 3)


#: Per-robot tables: robot id → any ``RobotConfig`` keys (nested ``pid`` table included).
RobotOverrides = Mapping[int, Mapping[str, Any]]


def robot_config(base: RobotConfig, override: Mapping[str, Any] | None, where: str = "robot"
                 ) -> RobotConfig:
    """``base`` with the keys of one per-robot table on top; a bad key or value raises
    ``ConfigError`` naming ``where`` and the key."""
    if not override:
        return base
    merged = merge(msgspec.to_builtins(base), override)
    return build(RobotConfig, merged, where=where)


def robot_configs(base: RobotConfig, overrides: RobotOverrides | None,
                  robot_ids: Iterable[int]) -> dict[int, RobotConfig]:
    """One ``RobotConfig`` per robot id: ``base`` with that robot's table of ``overrides`` (if
    any) merged on top. Robots without a table share ``base`` itself."""
    overrides = overrides or {}
    return {rid: robot_config(base, overrides.get(rid), f"robots.{rid}") for rid in robot_ids}
