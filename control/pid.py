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


def _gain_array(value, shape, dtype=float) -> np.ndarray:
    """A gain broadcast to ``shape`` as a contiguous read-only array (fast elementwise loops)."""
    out = np.array(np.broadcast_to(np.asarray(value, dtype=dtype), shape))
    out.flags.writeable = False
    return out


class Pid:
    """Floating-point eq. 9 for an array of wheels; gains may be scalars or arrays per wheel.

    State is updated in place, so a step allocates only its output. The integral is kept as
    I = J + k_t·w, w = u − v of the last sample: the anti-windup term is added in the next sample's
    linear part. With the same gains for every wheel (the usual case) that linear part,
    [f⁺, v, J⁺] from [f, r, y, y_prev, J, w], is one small matrix product, and its output rows
    alternate between two blocks of the state array so that nothing is copied back: six numpy
    calls per step. Per-wheel gain arrays use the elementwise form; the two differ by rounding.
    """

    # Rows of the state array: output block A (f, v, J), set point r, measurements yA, yB, w,
    # output block B (f, v, J). At parity 0 the state is in block A, the new measurement goes to
    # yA and the step writes block B; at parity 1 the other way round.
    _R, _YA, _YB, _W = 3, 4, 5, 6
    _BLOCK = (0, 7)               # first row of the current output block at parity 0, 1
    _INPUT = (slice(0, 7), slice(3, 10))

    def __init__(self, shape, config: PidConfig | None = None, *, anti_windup: bool = True) -> None:
        self.config = config or PidConfig()
        self.shape = (int(shape),) if np.ndim(shape) == 0 else tuple(int(n) for n in shape)
        self.anti_windup = anti_windup
        self._z = np.zeros((10, math.prod(self.shape)))
        self._rows = [row.reshape(self.shape) for row in self._z]
        self._parity = 0
        self._tmp = np.zeros(self.shape)
        self._tmp2 = np.zeros(self.shape)
        self._primed = np.zeros(self.shape, dtype=bool)
        self._all_primed = False
        # Per parity: the matrix input rows, the output block and the views of _views.
        self._io = tuple((self._z[self._INPUT[p]],
                          self._z[self._BLOCK[1 - p]:self._BLOCK[1 - p] + 3], *self._views(p))
                         for p in (0, 1))
        self._set(self.config.kp, self.config.ti_s, self.config.td_s)

    def _set(self, kp, ti_s, td_s) -> None:
        g = discrete_gains(self.config, kp, ti_s, td_s, self.anti_windup)
        g["b"] = 1.0 - g["a"]
        g["lo"] = -g["umax"]
        self._g = {k: _gain_array(v, self.shape) for k, v in g.items()}
        self._gains = tuple(self._g[k] for k in ("a", "b", "kp", "kd", "ki", "kt", "lo", "umax"))
        self.kp = self._g["kp"]
        self.ti_s = np.broadcast_to(np.asarray(ti_s, dtype=float), self.shape)
        self.td_s = np.broadcast_to(np.asarray(td_s, dtype=float), self.shape)
        uniform = all(np.all(v == v.flat[0]) for v in self._g.values())
        self._maps = self._linear_maps({k: float(v.flat[0]) for k, v in g.items()}) if uniform \
            else None
        self._limits = (float(g["lo"]), float(g["umax"])) if uniform else None

    def _linear_maps(self, g: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
        """Per parity, A (3, 7) with [f⁺, v, J⁺] = A @ (input rows):
        f⁺ = a·f + b·(y − y_prev),  v = k_p·(r − y) + J + k_t·w − k_d·f⁺,
        J⁺ = J + k_t·w + k_i·(r − y)."""
        a, b, kp, kd, ki, kt = (g[k] for k in ("a", "b", "kp", "kd", "ki", "kt"))
        maps = []
        for parity in (0, 1):
            first = self._INPUT[parity].start
            f, j = self._BLOCK[parity] - first, self._BLOCK[parity] + 2 - first
            r, w = self._R - first, self._W - first
            y, y_prev = ((self._YA, self._YB) if parity == 0 else (self._YB, self._YA))
            y, y_prev = y - first, y_prev - first
            m = np.zeros((3, 7))
            m[0, [f, y, y_prev]] = a, b, -b
            m[1, [f, r, y, y_prev, j, w]] = -kd * a, kp, -kp - kd * b, kd * b, 1.0, kt
            m[2, [r, y, j, w]] = ki, -ki, 1.0, kt
            maps.append(m)
        return maps[0], maps[1]

    def _views(self, parity: int) -> tuple:
        """(f, J, y_new, y_prev, output rows f⁺, v, J⁺) of a step at ``parity``."""
        rows, cur, nxt = self._rows, self._BLOCK[parity], self._BLOCK[1 - parity]
        y, y_prev = (self._YA, self._YB) if parity == 0 else (self._YB, self._YA)
        return rows[cur], rows[cur + 2], rows[y], rows[y_prev], rows[nxt], rows[nxt + 1], \
            rows[nxt + 2]

    @property
    def integral(self) -> np.ndarray:
        """Integral term I in output units (a new array)."""
        return self._rows[self._BLOCK[self._parity] + 2] + self._g["kt"] * self._rows[self._W]

    @property
    def measurement(self) -> np.ndarray:
        """The measurements of the last sample (a view, updated by ``step``)."""
        return self._rows[self._YB if self._parity == 0 else self._YA]

    @property
    def setpoint(self) -> np.ndarray:
        """The set points of the last sample (a view). A caller may keep its next set points
        here and pass this array to ``step``, which then does not copy them."""
        return self._rows[self._R]

    def step(self, setpoint, measurement, out: np.ndarray | None = None) -> np.ndarray:
        """One sample: set points and measurements (broadcast to shape) → outputs u (shape),
        limited; written into ``out`` when given, else into a new array."""
        parity = self._parity
        rows = self._rows
        z_in, z_out, f, j, y, y_prev, f_new, v, j_new = self._io[parity]
        if setpoint is not rows[self._R]:
            np.copyto(rows[self._R], setpoint)
        np.copyto(y, measurement)
        if not self._all_primed:
            np.copyto(y_prev, y, where=~self._primed)
            self._primed[...] = True
            self._all_primed = True
        self._parity = 1 - parity
        w = rows[self._W]
        if self._maps is not None:
            lo, hi = self._limits
            np.matmul(self._maps[parity], z_in, out=z_out)
            u = np.maximum(v, lo, out=out)
            np.minimum(u, hi, out=u)
            np.subtract(u, v, out=w)
            return u
        a, b, kp, kd, ki, kt, lo, hi = self._gains
        e, integral = self._tmp, self._tmp2
        np.subtract(rows[self._R], y, out=e)
        np.multiply(kt, w, out=integral)                 # I = J + k_t·w
        np.add(j, integral, out=integral)
        np.subtract(y, y_prev, out=f_new)                # f⁺ = a·f + b·Δy
        np.multiply(b, f_new, out=f_new)
        np.multiply(a, f, out=v)
        np.add(v, f_new, out=f_new)
        np.multiply(kp, e, out=v)                        # v = k_p·e + I − k_d·f⁺
        np.add(v, integral, out=v)
        np.multiply(kd, f_new, out=j_new)
        np.subtract(v, j_new, out=v)
        u = np.maximum(v, lo, out=out)
        np.minimum(u, hi, out=u)
        np.multiply(ki, e, out=j_new)                    # J⁺ = I + k_i·e, w = u − v
        np.add(integral, j_new, out=j_new)
        np.subtract(u, v, out=w)
        return u

    def set_gains(self, kp, ti_s, td_s) -> None:
        """New eq. 9 gains (broadcast to shape) without an output jump (bumpless)."""
        f, j = self._rows[self._BLOCK[self._parity]], self._rows[self._BLOCK[self._parity] + 2]
        e = self._rows[self._R] - self.measurement       # the last sample's error (0 after reset)
        integral = self.integral + (self._g["kp"] * e - self._g["kd"] * f)
        self._set(kp, ti_s, td_s)
        integral -= self._g["kp"] * e - self._g["kd"] * f
        np.subtract(integral, self._g["kt"] * self._rows[self._W], out=j)

    def reset(self, mask=None) -> None:
        """Clear integral, derivative filter and error where ``mask`` (broadcast to shape) holds."""
        m = _mask(mask, self.shape)
        cur = self._BLOCK[self._parity]
        for row in (cur, cur + 2, self._W):
            np.copyto(self._rows[row], 0.0, where=m)
        np.copyto(self._rows[self._R], self.measurement, where=m)     # error r − y = 0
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
