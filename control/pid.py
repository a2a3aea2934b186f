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

The float law is written once, in ``eq9``; ``Pid`` evaluates it for all wheels as one matrix
product built from ``eq9`` itself. ``FixedPid`` is its integer twin.
"""

from __future__ import annotations

import math

import numpy as np

from control.config import PidConfig
from core.jit import kernels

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
    a = np.asarray(tf / (tf + h))
    return {"kp": kp, "ki": ki, "kd": kd, "kt": kt, "a": a, "b": 1.0 - a,
            "umax": np.asarray(umax)}


def eq9(g, f, j, y_prev, w, r, y):
    """One sample of eq. 9 up to the output limit, for floats or arrays of any shape.

    State: ``f`` the filtered measurement change, ``j`` the integral without the last sample's
    anti-windup term, which waits in ``w`` = u − v of the last sample (so I = j + k_t·w), ``y_prev``
    the last measurement; ``r``, ``y`` the set point and measurement now; ``g`` the gains of
    ``discrete_gains``. Returns (f⁺, j⁺, y_prev⁺, v); the caller limits u = clip(v, ±u_max) and
    keeps w⁺ = u − v. Linear in the state and inputs, which ``Pid`` relies on.
    """
    e = r - y                                      # error
    f = g["a"] * f + g["b"] * (y - y_prev)         # filtered measurement change (D's input)
    i = j + g["kt"] * w                            # I, with the last sample's back-calculation
    v = g["kp"] * e + i - g["kd"] * f              # P + I + D, derivative on the measurement
    return f, i + g["ki"] * e, y, v                # I grows by k_i·e; y becomes y_prev


def _clip(x, lo, hi):
    """np.clip without its Python-level overhead (two ufuncs)."""
    return np.minimum(np.maximum(x, lo), hi)


def _mask(mask, shape) -> np.ndarray:
    if mask is None:
        return np.ones(shape, dtype=bool)
    return np.broadcast_to(np.asarray(mask, dtype=bool), shape)


def _gain_array(value, shape, dtype=float) -> np.ndarray:
    """A gain broadcast to ``shape`` as a contiguous read-only array (fast elementwise loops)."""
    out = np.array(np.broadcast_to(np.asarray(value, dtype=dtype), shape))
    out.flags.writeable = False
    return out


class Pid:
    """Floating-point eq. 9 for an array of wheels; gains may be scalars or arrays per wheel.

    The state of every wheel is one column of ``_z``, rows (f, j, y_prev, w, r, y) as in ``eq9``.
    ``eq9`` is linear in them, so a sample is one product ``_z[:4] = A @ _z`` giving
    (f⁺, j⁺, y_prev⁺, v), then u = clip(v) and w = u − v in place, all wheels of all robots in
    one compiled call (``control.kernels.pid_step``) after the copies of y (and r) in. Column c
    of A is ``eq9`` applied to the unit vector c, so the product computes eq. 9 and nothing else
    (to rounding). With gains per wheel A has one (4, 6) block per wheel. State is updated in
    place, so a step allocates only its output.
    """

    _ROWS = ("f", "j", "y_prev", "w", "r", "y")

    def __init__(self, shape, config: PidConfig | None = None, *, anti_windup: bool = True) -> None:
        self.config = config or PidConfig()
        self.shape = (int(shape),) if np.ndim(shape) == 0 else tuple(int(n) for n in shape)
        self.anti_windup = anti_windup
        self._z = np.zeros((len(self._ROWS), math.prod(self.shape)))
        self._f, self._j, self._y_prev, self._w, self._r, self._y = (
            row.reshape(self.shape) for row in self._z)
        self._kernels = kernels("control.kernels")    # compiled, or loaded from numba's cache
        self._primed = np.zeros(self.shape, dtype=bool)
        self._all_primed = False
        self._set(self.config.kp, self.config.ti_s, self.config.td_s)

    def _set(self, kp, ti_s, td_s) -> None:
        g = discrete_gains(self.config, kp, ti_s, td_s, self.anti_windup)
        self._g = {k: _gain_array(v, self.shape) for k, v in g.items()}
        self.kp = self._g["kp"]
        self.ti_s = np.broadcast_to(np.asarray(ti_s, dtype=float), self.shape)
        self.td_s = np.broadcast_to(np.asarray(td_s, dtype=float), self.shape)
        uniform = all(np.all(v == v.flat[0]) for v in self._g.values())
        gains = ({k: float(v.flat[0]) for k, v in self._g.items()} if uniform
                 else {k: v.reshape(-1) for k, v in self._g.items()})
        unit = np.eye(len(self._ROWS))
        # A[o, c] (uniform) or A[o, c, wheel]: output o of eq9 for the unit vector c.
        self._a = np.array([np.broadcast_arrays(*eq9(gains, *col)) if not uniform
                            else eq9(gains, *col) for col in unit]).swapaxes(0, 1)
        self._a = np.ascontiguousarray(self._a)
        self._a.flags.writeable = False
        self._uniform = uniform
        umax = gains["umax"]
        self._lo = np.asarray(-umax) if uniform else -self._g["umax"]
        self._hi = np.asarray(umax) if uniform else self._g["umax"]
        # The same per wheel (A as (4, 6, wheels), limits flat) for the compiled sample.
        n = self._z.shape[1]
        self._a_wheels = np.ascontiguousarray(np.broadcast_to(
            self._a[..., None] if uniform else self._a, (*self._a.shape[:2], n)))
        self._lo_wheels, self._hi_wheels = (
            np.ascontiguousarray(np.broadcast_to(x, self.shape)).reshape(-1)
            for x in (self._lo, self._hi))

    @property
    def integral(self) -> np.ndarray:
        """Integral term I = j + k_t·w in output units (a new array)."""
        return self._j + self._g["kt"] * self._w

    @property
    def measurement(self) -> np.ndarray:
        """The measurements of the last sample (a view, updated by ``step``)."""
        return self._y

    @property
    def setpoint(self) -> np.ndarray:
        """The set points of the last sample (a view). A caller may keep its next set points
        here and pass this array to ``step``, which then does not copy them."""
        return self._r

    def step(self, setpoint, measurement, out: np.ndarray | None = None) -> np.ndarray:
        """One sample: set points and measurements (broadcast to shape) → outputs u (shape),
        limited; written into ``out`` when given, else into a new array."""
        if setpoint is not self._r:
            np.copyto(self._r, setpoint)
        np.copyto(self._y, measurement)
        if not self._all_primed:                   # a wheel's first sample: no change yet
            np.copyto(self._y_prev, self._y, where=~self._primed)
            self._primed[...] = True
            self._all_primed = True
        if out is not None and (out.shape != self.shape or out.dtype != np.float64):
            raise ValueError(f"pid.step: out must be a float64 array of shape {self.shape}, "
                             f"got {out.dtype} {out.shape}")
        u = out if out is not None and out.flags.c_contiguous else np.empty(self.shape)
        self._kernels.pid_step(self._a_wheels, self._z, self._lo_wheels, self._hi_wheels,
                               u.reshape(-1))
        if u is not out and out is not None:
            np.copyto(out, u)
            return out
        return u

    def set_gains(self, kp, ti_s, td_s) -> None:
        """New eq. 9 gains (broadcast to shape) without an output jump (bumpless): I moves by the
        change of P + D at the last error and filter state."""
        e = self._r - self._y                      # the last sample's error (0 after reset)
        integral = self.integral + (self._g["kp"] * e - self._g["kd"] * self._f)
        self._set(kp, ti_s, td_s)
        integral -= self._g["kp"] * e - self._g["kd"] * self._f
        np.subtract(integral, self._g["kt"] * self._w, out=self._j)

    def reset(self, mask=None) -> None:
        """Clear integral, derivative filter and error where ``mask`` (broadcast to shape) holds."""
        m = _mask(mask, self.shape)
        for row in (self._f, self._j, self._w):
            np.copyto(row, 0.0, where=m)
        np.copyto(self._r, self._y, where=m)     # error r − y = 0
        self._primed &= ~m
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


def sat32(x, out: np.ndarray | None = None) -> np.ndarray:
    """Saturate int64 values to the int32 range (overflow sticks at the limit, never wraps);
    into ``out`` when given (the hot path allocates nothing)."""
    if out is None:
        return np.minimum(np.maximum(x, _LO32), _HI32)
    np.maximum(x, _LO32, out=out)
    return np.minimum(out, _HI32, out=out)


def _rshift_round(x, out: np.ndarray | None = None) -> np.ndarray:
    """Arithmetic right shift by GAIN_FRAC_BITS with round-half-up: (x + 2^23) >> 24."""
    if out is None:
        return (x + _HALF) >> GAIN_FRAC_BITS
    np.add(x, _HALF, out=out)
    return np.right_shift(out, GAIN_FRAC_BITS, out=out)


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
    ``step`` converts floats at the edge. State is updated in place.
    """

    def __init__(self, shape, config: PidConfig | None = None, *, anti_windup: bool = True) -> None:
        self.config = config or PidConfig()
        self.shape = (int(shape),) if np.ndim(shape) == 0 else tuple(int(n) for n in shape)
        self.anti_windup = anti_windup
        self._set(self.config.kp, self.config.ti_s, self.config.td_s)
        z = np.zeros(self.shape, dtype=np.int64)
        self.integral_q40 = z.copy()
        self._f = z.copy()
        self._y = z.copy()
        self._y_prev = z.copy()
        self._e = z.copy()
        self._v = z.copy()
        self._tmp = z.copy()
        self._primed = np.zeros(self.shape, dtype=bool)
        self._all_primed = False

    def _set(self, kp, ti_s, td_s) -> None:
        g = discrete_gains(self.config, kp, ti_s, td_s, self.anti_windup)
        q = {k: gain_q(k, g[k]) for k in ("kp", "ki", "kd", "kt")}
        q["a"] = gain_q("a", g["a"])
        q["b"] = (1 << GAIN_FRAC_BITS) - q["a"]
        q["umax"] = to_q(g["umax"])
        q["lo"] = -q["umax"]
        self._q = {k: _gain_array(v, self.shape, np.int64) for k, v in q.items()}
        self._gains = tuple(self._q[k] for k in ("kp", "kd", "ki", "kt", "a", "b", "lo", "umax"))
        self._has_d = bool(np.any(self._q["kd"]))    # (0·f + ½) >> 24 = 0: D is skipped exactly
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
        y, e = self._y, self._e
        sat32(_int64(measurement_q), out=y)
        sat32(_int64(setpoint_q), out=e)
        return self._step(e, y)

    def step_q_in_range(self, setpoint_q, measurement_q) -> np.ndarray:
        """``step_q`` for inputs already in the int32 range, as ``to_q`` makes them (their
        saturation is then a no-op and skipped)."""
        np.copyto(self._y, measurement_q)
        return self._step(setpoint_q, self._y)

    def _step(self, r, y: np.ndarray) -> np.ndarray:
        """The integer core on saturated set points ``r`` and measurements ``y`` (``self._y``,
        which becomes the next sample's y_prev)."""
        kp, kd, ki, kt, a, b, lo, hi = self._gains
        e, f, v, t, integral = self._e, self._f, self._v, self._tmp, self.integral_q40
        sat32(np.subtract(r, y, out=e), out=e)                 # e = sat32(r − y)
        if self._all_primed:
            np.subtract(y, self._y_prev, out=t)
        else:
            np.subtract(y, np.where(self._primed, self._y_prev, y), out=t)
            self._primed[...] = True
            self._all_primed = True
        sat32(t, out=t)                                        # Δy = sat32(y − y_prev)
        np.multiply(a, f, out=f)                               # f = (a·f + b·Δy + ½) >> 24;
        np.multiply(b, t, out=t)                               # a, b ≥ 0 and a + b = 2^24, so
        np.add(f, t, out=f)                                    # the weighted mean of two int32
        _rshift_round(f, out=f)                                # values stays int32: its sat32
        #                                                        is the identity
        _rshift_round(np.multiply(kp, e, out=v), out=v)        # v = sat32(P + D + I)
        if self._has_d:
            np.subtract(v, _rshift_round(np.multiply(kd, f, out=t), out=t), out=v)
        np.add(v, _rshift_round(integral, out=t), out=v)
        sat32(v, out=v)
        u = np.maximum(v, lo)
        np.minimum(u, hi, out=u)
        np.multiply(ki, e, out=t)                              # I = clip40(I + k_i·e + k_t·(u − v))
        np.add(integral, t, out=integral)
        np.subtract(u, v, out=t)
        np.multiply(kt, t, out=t)
        np.add(integral, t, out=integral)
        np.maximum(integral, _LO40, out=integral)
        np.minimum(integral, _HI40, out=integral)
        self._y, self._y_prev = self._y_prev, y
        return u

    def step(self, setpoint, measurement) -> np.ndarray:
        """``step_q`` with float set points and measurements in, float output out."""
        return from_q(self.step_q_in_range(to_q(setpoint), to_q(measurement)))

    def set_gains(self, kp, ti_s, td_s) -> None:
        """New eq. 9 gains without an output jump (bumpless), as in ``Pid.set_gains``."""
        old_pd = self._pd(self._e, self._f)
        self._set(kp, ti_s, td_s)
        shift = sat32(old_pd - self._pd(self._e, self._f)) << GAIN_FRAC_BITS
        integral = self.integral_q40
        np.add(integral, shift, out=integral)
        np.maximum(integral, _LO40, out=integral)
        np.minimum(integral, _HI40, out=integral)

    def reset(self, mask=None) -> None:
        """Clear integral, derivative filter and error where ``mask`` (broadcast to shape) holds."""
        m = _mask(mask, self.shape)
        for state in (self.integral_q40, self._f, self._e):
            np.copyto(state, 0, where=m)
        self._primed &= ~m
        self._all_primed = bool(self._primed.all())


def _int64(x) -> np.ndarray:
    return x if type(x) is np.ndarray and x.dtype == np.int64 else np.asarray(x, dtype=np.int64)
