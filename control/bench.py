"""Per-step cost of the wheel PID (float and fixed point) and of the kinematics for a full field
(22 robots × 4 wheels): the numpy-vectorised forms against per-wheel pure-Python forms, measured
side by side in one run (medians of repeated timings). ``smallsize bench control`` prints ``run()``.

The per-wheel Python classes here exist only as the comparison; they compute the same numbers
(tests/test_pid.py checks that).
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable

import numpy as np

from control.config import PidConfig, RobotConfig
from control.kinematics import WheelLayout
from control.pid import (
    GAIN_FRAC_BITS,
    HALF_GAIN_LSB,
    I40_MAX,
    I40_MIN,
    INT32_MAX,
    INT32_MIN,
    FixedPid,
    Pid,
    discrete_gains,
    eq9,
    gain_q,
    to_q,
)

N_ROBOTS = 22
N_WHEELS = 4


class ScalarPid:
    """One wheel's float PID in plain Python: ``eq9`` on floats, as ``Pid`` runs it."""

    def __init__(self, config: PidConfig) -> None:
        self.g = {k: float(v) for k, v in discrete_gains(config, config.kp, config.ti_s,
                                                           config.td_s, True).items()}
        self.f = self.j = self.w = 0.0
        self.y_prev: float | None = None

    def step(self, setpoint: float, measurement: float) -> float:
        y_prev = measurement if self.y_prev is None else self.y_prev
        self.f, self.j, self.y_prev, v = eq9(self.g, self.f, self.j, y_prev, self.w, setpoint,
                                             measurement)
        umax = self.g["umax"]
        u = min(max(v, -umax), umax)
        self.w = u - v
        return u


def _sat32(x: int) -> int:
    return INT32_MIN if x < INT32_MIN else INT32_MAX if x > INT32_MAX else x


class ScalarFixedPid:
    """One wheel's fixed-point PID on Python ints, the same integer law as ``FixedPid.step_q``."""

    def __init__(self, config: PidConfig) -> None:
        g = discrete_gains(config, config.kp, config.ti_s, config.td_s, True)
        self.kp, self.ki, self.kd, self.kt = (int(gain_q(k, g[k])) for k in
                                              ("kp", "ki", "kd", "kt"))
        self.a = int(gain_q("a", g["a"]))
        self.b = (1 << GAIN_FRAC_BITS) - self.a
        self.umax = int(to_q(g["umax"]))
        self.integral = 0
        self.f = 0
        self.y_prev: int | None = None

    def step_q(self, setpoint: int, measurement: int) -> int:
        y = _sat32(measurement)
        e = _sat32(_sat32(setpoint) - y)
        y_prev = y if self.y_prev is None else self.y_prev
        self.f = _sat32((self.a * self.f + self.b * _sat32(y - y_prev) + HALF_GAIN_LSB)
                        >> GAIN_FRAC_BITS)
        pd = (((self.kp * e + HALF_GAIN_LSB) >> GAIN_FRAC_BITS)
              - ((self.kd * self.f + HALF_GAIN_LSB) >> GAIN_FRAC_BITS))
        v = _sat32(pd + ((self.integral + HALF_GAIN_LSB) >> GAIN_FRAC_BITS))
        u = min(max(v, -self.umax), self.umax)
        self.integral = min(max(self.integral + self.ki * e + self.kt * (u - v), I40_MIN),
                            I40_MAX)
        self.y_prev = y
        return u


def python_kinematics(layout: WheelLayout, body: list[list[float]]) -> list[tuple]:
    """Inverse kinematics, saturation and forward kinematics robot by robot, wheel by wheel."""
    jac = layout.jacobian.tolist()
    pinv = layout.pseudo_inverse.tolist()
    limit = layout.max_wheel_speed_radps
    out = []
    for vx, vy, om in body:
        w = [j[0] * vx + j[1] * vy + j[2] * om for j in jac]
        peak = max(abs(x) for x in w)
        s = min(1.0, limit / peak) if peak > 0 else 1.0
        w = [x * s for x in w]
        est = [sum(p[i] * w[i] for i in range(len(w))) for p in pinv]
        res = math.sqrt(sum((w[i] - sum(jac[i][c] * est[c] for c in range(3))) ** 2
                            for i in range(len(w))))
        out.append((est, res))
    return out


def numpy_kinematics(layout: WheelLayout, body: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same chain vectorised over all robots."""
    return layout.body_velocity(layout.wheel_speeds(layout.saturate(body)))


def _median_us(fn: Callable[[], object], inner: int, repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for _ in range(inner):
            fn()
        samples.append((time.perf_counter_ns() - t0) / inner / 1e3)
    return statistics.median(samples)


def run(repeats: int = 15, inner: int = 100) -> dict:
    """Median µs per step (all 22 × 4 wheels) of each form, and python/numpy ratios."""
    if repeats < 1 or inner < 1:
        raise ValueError(f"bench control: repeats and inner must be >= 1, got {repeats}, {inner}")
    config = RobotConfig()
    layout = WheelLayout.from_config(config)
    rng = np.random.default_rng(0)
    shape = (N_ROBOTS, N_WHEELS)
    sp = rng.uniform(-100, 100, shape)
    y = rng.uniform(-100, 100, shape)
    sp_q, y_q = to_q(sp), to_q(y)
    sp_l, y_l = sp.tolist(), y.tolist()
    spq_l, yq_l = sp_q.tolist(), y_q.tolist()
    body = rng.uniform(-3, 3, (N_ROBOTS, 3))
    body_l = body.tolist()

    pid = Pid(shape, config.pid)
    fixed = FixedPid(shape, config.pid)
    scalar = [[ScalarPid(config.pid) for _ in range(N_WHEELS)] for _ in range(N_ROBOTS)]
    scalar_q = [[ScalarFixedPid(config.pid) for _ in range(N_WHEELS)] for _ in range(N_ROBOTS)]

    def py_float():
        for r in range(N_ROBOTS):
            for w in range(N_WHEELS):
                scalar[r][w].step(sp_l[r][w], y_l[r][w])

    def py_fixed():
        for r in range(N_ROBOTS):
            for w in range(N_WHEELS):
                scalar_q[r][w].step_q(spq_l[r][w], yq_l[r][w])

    cases = {
        "pid_float": (lambda: pid.step(sp, y), py_float),
        "pid_fixed": (lambda: fixed.step_q(sp_q, y_q), py_fixed),
        "kinematics": (lambda: numpy_kinematics(layout, body),
                       lambda: python_kinematics(layout, body_l)),
    }
    result: dict = {"robots": N_ROBOTS, "wheels": N_WHEELS, "repeats": repeats, "inner": inner,
                    "unit": "us_per_step"}
    for name, (vec, py) in cases.items():
        numpy_us = _median_us(vec, inner, repeats)
        python_us = _median_us(py, inner, repeats)
        result[name] = {"numpy_us": round(numpy_us, 3), "python_us": round(python_us, 3),
                        "python_over_numpy": float(f"{python_us / numpy_us:.3g}")}
    return result
