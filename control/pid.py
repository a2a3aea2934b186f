"""Wheel-speed PID of the paper's eq. 9, u = k_p (e + 1/T_i ∫e dt + T_d de/dt), at a fixed sample
time, in floating point (``Pid``) and in the fixed-point arithmetic of the robot (``FixedPid``).

Both hold one state per wheel of every robot (any array shape, normally (n_robots, n_wheels)) and
run the same discrete law each sample h (see docs/control.md):

    e   = r − y
    f   = a·f + (1 − a)·(y − y_prev)          measurement change per sample, first-order filtered,
                                              a = T_f / (T_f + h)  (backward Euler)
    P   = k_p·e
    D   = −k_d·f,  k_d = k_p·T_d / h          derivative on measurement: no kick on set-point steps
    v   = P + I + D
    u   = clip(v, −u_max, u_max)
    I  += k_i·e + k_t·(u − v),  k_i = k_p·h / T_i,  k_t = h / T_t

The last term is back-calculation anti-windup: while the output is limited, the integral is pulled
back at rate 1/T_t towards the value that just reaches the limit. It is continuous in v (unlike
conditional integration), so the fixed-point twin cannot branch differently from the float one.
T_t defaults to √(T_i·T_d) when there is derivative action, else T_i (Åström & Hägglund).
Changing gains shifts I so that P + I + D is unchanged for the last error and measurement
(bumpless).
"""

from __future__ import annotations

import math

import numpy as np

from control.config import PidConfig

# Fixed-point formats (docs/control.md): signals and output Q16.16 in the int32 range, gains and
# filter coefficients Q7.24 (int32), integral accumulator Q.40 (= signal x gain, no shift needed).
SIGNAL_FRAC_BITS = 16
GAIN_FRAC_BITS = 24
INT32_MIN = -(1 << 31)
INT32_MAX = (1 << 31) - 1
I40_MIN = INT32_MIN << GAIN_FRAC_BITS
I40_MAX = INT32_MAX << GAIN_FRAC_BITS
HALF_GAIN_LSB = 1 << (GAIN_FRAC_BITS - 1)
_LO32 = np.int64(INT32_MIN)
_HI32 = np.int64(INT32_MAX)
_LO40 = np.int64(I40_MIN)
_HI40 = np.int64(I40_MAX)
_HALF = np.int64(HALF_GAIN_LSB)
_LO32_F = float(INT32_MIN)
_HI32_F = float(INT32_MAX)


def discrete_gains(config: PidConfig, kp, ti_s, td_s, anti_windup: bool) -> dict[str, np.ndarray]:
    """Discrete coefficients of the law above from eq. 9's gains; bad values raise ValueError."""
    h = config.sample_time_s
    tf = config.derivative_filter_s
    umax = config.output_limit
    for name, value in (("pid.sample_time_s", h), ("pid.output_limit", umax)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite value > 0, got {value}")
    if not (math.isfinite(tf) and tf >= 0):
        raise ValueError(f"pid.derivative_filter_s must be finite and >= 0, got {tf}")
    kp = np.asarray(kp, dtype=float)
    ti = np.asarray(ti_s, dtype=float)
    td = np.asarray(td_s, dtype=float)
    if not np.all(np.isfinite(kp)):
        raise ValueError(f"pid.kp must be finite, got {kp}")
    if not np.all(ti > 0):
        raise ValueError(f"pid.ti_s must be > 0 (inf for no integral action), got {ti}")
    if not np.all(np.isfinite(td) & (td >= 0)):
        raise ValueError(f"pid.td_s must be finite and >= 0, got {td}")
    ki = kp * h / ti
    kd = kp * td / h
    if not anti_windup:
        kt = np.zeros_like(ki)
    else:
        if config.tracking_time_s is not None:
            tt = np.full_like(ki, config.tracking_time_s)
        else:
            tt = np.where(td > 0, np.sqrt(ti * np.where(td > 0, td, 1.0)), ti)
        if not np.all(tt >= h):
            raise ValueError(f"pid.tracking_time_s must be >= sample_time_s ({h} s), got {tt}")
        kt = np.where(np.isinf(ti), 0.0, h / tt)
    return {"kp": kp, "ki": ki, "kd": kd, "kt": kt, "a": np.asarray(tf / (tf + h)),
            "umax": np.asarray(umax)}


def _clip(x, lo, hi):
    """np.clip without its Python-level overhead (two ufuncs)."""
    return np.minimum(np.maximum(x, lo), hi)


def _mask(mask, shape) -> np.ndarray:
    if mask is None:
        return np.ones(shape, dtype=bool)
    return np.broadcast_to(np.asarray(mask, dtype=bool), shape)


class Pid:
    """Floating-point eq. 9 for an array of wheels; gains may be scalars or arrays per wheel."""

    def __init__(self, shape, config: PidConfig | None = None, *, anti_windup: bool = True) -> None:
        self.config = config or PidConfig()
        self.shape = (int(shape),) if np.ndim(shape) == 0 else tuple(int(n) for n in shape)
        self.anti_windup = anti_windup
        self._set(self.config.kp, self.config.ti_s, self.config.td_s)
        self.integral = np.zeros(self.shape)
        self._f = np.zeros(self.shape)
        self._y_prev = np.zeros(self.shape)
        self._primed = np.zeros(self.shape, dtype=bool)
        self._all_primed = False
        self._e = np.zeros(self.shape)

    def _set(self, kp, ti_s, td_s) -> None:
        g = discrete_gains(self.config, kp, ti_s, td_s, self.anti_windup)
        g["b"] = 1.0 - g["a"]
        g["lo"] = -g["umax"]
        self._g = {k: np.broadcast_to(v, self.shape) for k, v in g.items()}
        self.kp = self._g["kp"]
        self.ti_s = np.broadcast_to(np.asarray(ti_s, dtype=float), self.shape)
        self.td_s = np.broadcast_to(np.asarray(td_s, dtype=float), self.shape)

    def step(self, setpoint, measurement) -> np.ndarray:
        """One sample: set points and measurements (shape) → outputs u (shape), limited."""
        g = self._g
        y = np.array(np.broadcast_to(np.asarray(measurement, dtype=float), self.shape))
        e = np.asarray(setpoint, dtype=float) - y
        y_prev = self._y_prev if self._all_primed else np.where(self._primed, self._y_prev, y)
        self._f = g["a"] * self._f + g["b"] * (y - y_prev)
        v = g["kp"] * e + self.integral - g["kd"] * self._f
        u = _clip(v, g["lo"], g["umax"])
        self.integral = self.integral + g["ki"] * e + g["kt"] * (u - v)
        self._y_prev = y
        if not self._all_primed:
            self._primed[...] = True
            self._all_primed = True
        self._e = e
        return u

    def set_gains(self, kp, ti_s, td_s) -> None:
        """New eq. 9 gains (broadcast to shape) without an output jump (bumpless)."""
        old_pd = self._g["kp"] * self._e - self._g["kd"] * self._f
        self._set(kp, ti_s, td_s)
        self.integral = self.integral + old_pd - (self._g["kp"] * self._e
                                                  - self._g["kd"] * self._f)

    def reset(self, mask=None) -> None:
        """Clear integral, derivative filter and error where ``mask`` (broadcast to shape) holds."""
        m = _mask(mask, self.shape)
        self.integral = np.where(m, 0.0, self.integral)
        self._f = np.where(m, 0.0, self._f)
        self._e = np.where(m, 0.0, self._e)
        self._primed = self._primed & ~m
        self._all_primed = bool(self._primed.all())


def to_q(x, frac_bits: int = SIGNAL_FRAC_BITS) -> np.ndarray:
    """Float → fixed point with ``frac_bits`` fraction bits, rounded, saturated to int32 (int64
    array). This is the conversion at the sensor/packet edge, not part of the controller."""
    scaled = _clip(np.rint(np.asarray(x, dtype=float) * float(1 << frac_bits)), _LO32_F, _HI32_F)
    if np.isnan(scaled).any():
        scaled = np.where(np.isnan(scaled), 0.0, scaled)  # a failed sensor reads as zero
    return scaled.astype(np.int64)


def from_q(q, frac_bits: int = SIGNAL_FRAC_BITS) -> np.ndarray:
    """Fixed point → float."""
    return np.asarray(q, dtype=np.int64) / float(1 << frac_bits)


def sat32(x) -> np.ndarray:
    """Saturate int64 values to the int32 range (overflow sticks at the limit, never wraps)."""
    return np.minimum(np.maximum(x, _LO32), _HI32)


def _rshift_round(x) -> np.ndarray:
    """Arithmetic right shift by GAIN_FRAC_BITS with round-half-up: (x + 2^23) >> 24."""
    return (x + _HALF) >> GAIN_FRAC_BITS


def gain_q(name: str, value) -> np.ndarray:
    q = np.rint(np.asarray(value, dtype=float) * (1 << GAIN_FRAC_BITS))
    if not np.all(np.abs(q) <= INT32_MAX):
        raise ValueError(f"pid: {name} = {value} does not fit the Q7.24 gain format (|x| < 128)")
    return q.astype(np.int64)


class FixedPid:
    """The same law in integer add, subtract, multiply, shift and saturation only (int64 arrays).

    Signals are Q16.16 (1 rad/s = 65536), the output Q16.16 PWM. Every product is a Q16.16 signal
    times a Q7.24 gain, below 2^62 by construction, so int64 never overflows; every stored value
    is saturated to its range instead of wrapping. ``step_q`` is the firmware's integer core;
    ``step`` converts floats at the edge.
    """

    def __init__(self, shape, config: PidConfig | None = None, *, anti_windup: bool = True) -> None:
        self.config = config or PidConfig()
        self.shape = (int(shape),) if np.ndim(shape) == 0 else tuple(int(n) for n in shape)
        self.anti_windup = anti_windup
        self._set(self.config.kp, self.config.ti_s, self.config.td_s)
        z = np.zeros(self.shape, dtype=np.int64)
        self.integral_q40 = z.copy()
        self._f = z.copy()
        self._y_prev = z.copy()
        self._e = z.copy()
        self._primed = np.zeros(self.shape, dtype=bool)
        self._all_primed = False

    def _set(self, kp, ti_s, td_s) -> None:
        g = discrete_gains(self.config, kp, ti_s, td_s, self.anti_windup)
        q = {k: np.broadcast_to(gain_q(k, g[k]), self.shape) for k in ("kp", "ki", "kd", "kt")}
        a = gain_q("a", g["a"])
        q["a"] = np.broadcast_to(a, self.shape)
        q["b"] = np.broadcast_to((1 << GAIN_FRAC_BITS) - a, self.shape)
        q["umax"] = np.broadcast_to(to_q(g["umax"]), self.shape)
        q["lo"] = -q["umax"]
        self._q = q
        self.kp = np.broadcast_to(g["kp"], self.shape)
        self.ti_s = np.broadcast_to(np.asarray(ti_s, dtype=float), self.shape)
        self.td_s = np.broadcast_to(np.asarray(td_s, dtype=float), self.shape)

    @property
    def integral(self) -> np.ndarray:
        """Integral term in output units (float view of the Q.40 accumulator)."""
        return self.integral_q40 / float(1 << (SIGNAL_FRAC_BITS + GAIN_FRAC_BITS))

    def _pd(self, e, f) -> np.ndarray:
        q = self._q
        return _rshift_round(q["kp"] * e) - _rshift_round(q["kd"] * f)

    def step_q(self, setpoint_q, measurement_q) -> np.ndarray:
        """One sample on Q16.16 int64 set points and measurements → Q16.16 output (int64)."""
        q = self._q
        y = sat32(np.broadcast_to(np.asarray(measurement_q, dtype=np.int64), self.shape))
        e = sat32(sat32(np.asarray(setpoint_q, dtype=np.int64)) - y)
        y_prev = self._y_prev if self._all_primed else np.where(self._primed, self._y_prev, y)
        self._f = sat32(_rshift_round(q["a"] * self._f + q["b"] * sat32(y - y_prev)))
        v = sat32(self._pd(e, self._f) + _rshift_round(self.integral_q40))
        u = _clip(v, q["lo"], q["umax"])
        self.integral_q40 = _clip(self.integral_q40 + q["ki"] * e + q["kt"] * (u - v),
                                  _LO40, _HI40)
        self._y_prev = y
        if not self._all_primed:
            self._primed[...] = True
            self._all_primed = True
        self._e = e
        return u

    def step(self, setpoint, measurement) -> np.ndarray:
        """``step_q`` with float set points and measurements in, float output out."""
        return from_q(self.step_q(to_q(setpoint), to_q(measurement)))

    def set_gains(self, kp, ti_s, td_s) -> None:
        """New eq. 9 gains without an output jump (bumpless), as in ``Pid.set_gains``."""
        old_pd = self._pd(self._e, self._f)
        self._set(kp, ti_s, td_s)
        shift = sat32(old_pd - self._pd(self._e, self._f)) << GAIN_FRAC_BITS
        self.integral_q40 = _clip(self.integral_q40 + shift, _LO40, _HI40)

    def reset(self, mask=None) -> None:
        """Clear integral, derivative filter and error where ``mask`` (broadcast to shape) holds."""
        m = _mask(mask, self.shape)
        self.integral_q40 = np.where(m, 0, self.integral_q40)
        self._f = np.where(m, 0, self._f)
        self._e = np.where(m, 0, self._e)
        self._primed = self._primed & ~m
        self._all_primed = bool(self._primed.all())
