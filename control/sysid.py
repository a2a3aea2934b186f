"""Step-response identification (the paper's two readings of its Fig. 5) and SIMC PID tuning.

Models, for a step of amplitude ``command`` applied at ``t_step_s`` and s = t − t_step_s − L:

    FOPDT:                    y = y0 + K·command·(1 − e^(−s/τ))               (s ≥ 0, else y0)
    critically damped SOPDT:  y = y0 + K·command·(1 − (1 + s/τ)·e^(−s/τ))     (two poles at −1/τ)

For given (L, τ) the model is linear in (y0, K), which are solved by least squares; (L, log τ) are
found by Nelder–Mead on that residual, started from the 28 %/63 % two-point estimate (Smith).
No scipy: the search is a few dozen lines and runs on a few hundred samples.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import msgspec
import numpy as np

from control.config import PidConfig

Model = Literal["fopdt", "sopdt"]
MODELS: tuple[Model, ...] = ("fopdt", "sopdt")


def _shape(model: Model, s: np.ndarray, tau_s: float) -> np.ndarray:
    """Unit step response of ``model`` at times ``s`` after the dead time (0 before)."""
    x = np.maximum(s, 0.0) / tau_s
    if model == "fopdt":
        return -np.expm1(-x)
    return 1.0 - (1.0 + x) * np.exp(-x)


def _integral_shape(model: Model, s: np.ndarray, tau_s: float) -> np.ndarray:
    """Time integral of ``_shape`` from 0 to ``s``: the position a unit velocity step covers."""
    t = np.maximum(s, 0.0)
    x = t / tau_s
    if model == "fopdt":
        return t + tau_s * np.expm1(-x)
    return t - 2 * tau_s + (2 * tau_s + t) * np.exp(-x)


@dataclass(frozen=True, slots=True)
class StepFit:
    """An identified step-response model with its fit quality on the data it came from."""

    model: Model
    gain: float             # K: output change per unit of command change
    dead_time_s: float      # L
    time_constant_s: float  # τ (each of the two equal poles for "sopdt")
    baseline: float         # y0: output before the step
    t_step_s: float
    r2: float
    rms: float              # root-mean-square residual, output units
    n_samples: int

    def predict(self, t_s, command: float) -> np.ndarray:
        """Model output at times ``t_s`` for a step of ``command``."""
        s = np.asarray(t_s, dtype=float) - self.t_step_s - self.dead_time_s
        return self.baseline + self.gain * command * _shape(self.model, s, self.time_constant_s)


def _nelder_mead(f: Callable[[np.ndarray], float], x0: np.ndarray, step: np.ndarray,
                 iters: int = 400, tol: float = 1e-10) -> np.ndarray:
    """Minimise ``f`` from ``x0`` (standard coefficients 1, 2, 0.5, 0.5)."""
    simplex = [x0] + [x0 + step * np.eye(len(x0))[i] for i in range(len(x0))]
    values = [f(x) for x in simplex]
    for _ in range(iters):
        order = np.argsort(values)
        simplex = [simplex[i] for i in order]
        values = [values[i] for i in order]
        if abs(values[-1] - values[0]) <= tol * (abs(values[0]) + tol):
            break
        centroid = np.mean(simplex[:-1], axis=0)
        xr = centroid + (centroid - simplex[-1])
        fr = f(xr)
        if fr < values[0]:
            xe = centroid + 2.0 * (centroid - simplex[-1])
            fe = f(xe)
            simplex[-1], values[-1] = (xe, fe) if fe < fr else (xr, fr)
        elif fr < values[-2]:
            simplex[-1], values[-1] = xr, fr
        else:
            xc = centroid + 0.5 * (simplex[-1] - centroid)
            fc = f(xc)
            if fc < values[-1]:
                simplex[-1], values[-1] = xc, fc
            else:
                simplex = [simplex[0]] + [simplex[0] + 0.5 * (x - simplex[0])
                                          for x in simplex[1:]]
                values = [values[0]] + [f(x) for x in simplex[1:]]
    return simplex[int(np.argmin(values))]


def _two_point(s: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(L, τ) of an FOPDT from the 28 % and 63 % crossing times of the normalised response."""
    n = len(y)
    y0 = float(np.median(y[: max(1, n // 20)]))
    y1 = float(np.median(y[-max(1, n // 10):]))
    z = (y - y0) / (y1 - y0) if y1 != y0 else np.zeros_like(y)

    def cross(level: float) -> float:
        idx = int(np.argmax(z >= level))
        if z[idx] < level:
            return float(s[-1])
        if idx == 0:
            return float(s[0])
        return float(np.interp(level, [z[idx - 1], z[idx]], [s[idx - 1], s[idx]]))

    t28, t63 = cross(0.283), cross(0.632)
    tau = max(1.5 * (t63 - t28), (s[-1] - s[0]) / (10 * n))
    return max(t63 - tau, 0.0), tau


def _check(t_s, v, command: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(v, dtype=float)
    if t.ndim != 1 or y.shape != t.shape:
        raise ValueError(f"step response: t_s and v must be 1-D and of equal length, got shapes "
                         f"{t.shape} and {y.shape}")
    if len(t) < 8:
        raise ValueError(f"step response: need at least 8 samples, got {len(t)}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise ValueError("step response: t_s and v must be finite")
    if not np.all(np.diff(t) > 0):
        raise ValueError("step response: t_s must be strictly increasing")
    if not (math.isfinite(command) and command != 0):
        raise ValueError(f"step response: command must be a finite non-zero step, got {command}")
    return t, y


def fit_step(t_s, v, command: float, model: Model = "fopdt", t_step_s: float = 0.0, *,
             signal: Literal["velocity", "position"] = "velocity") -> StepFit:
    """Fit ``model`` to a step response ``v`` sampled at ``t_s`` (step of ``command`` at
    ``t_step_s``) by least squares; K, L, τ, y0 with R² and RMS residual.

    With ``signal="position"`` ``v`` is the position whose velocity responds to the step (what a
    camera measures): the integrated model x0 + y0·s + K·command·∫shape is fitted, which averages
    the measurement noise instead of differentiating it. K, L, τ and y0 keep their velocity
    meaning; R² and RMS refer to the positions."""
    if model not in MODELS:
        raise ValueError(f"step response: model must be one of {MODELS}, got {model!r}")
    t, y = _check(t_s, v, command)
    s = t - t_step_s
    span = float(s[-1] - max(s[0], 0.0))
    if span <= 0:
        raise ValueError("step response: no samples after t_step_s")

    log_tau_lo, log_tau_hi = math.log(span * 1e-4), math.log(span * 1e3)

    def params(p: np.ndarray) -> tuple[float, float]:
        """(L, τ) of a search point, kept inside 0 ≤ L ≤ span and span·1e-4 ≤ τ ≤ span·1e3."""
        return (min(max(float(p[0]), 0.0), span),
                math.exp(min(max(float(p[1]), log_tau_lo), log_tau_hi)))

    if signal not in ("velocity", "position"):
        raise ValueError(f"step response: signal must be 'velocity' or 'position', got {signal!r}")
    integrated = signal == "position"

    def solve(p: np.ndarray) -> tuple[float, np.ndarray]:
        dead, tau = params(p)
        if integrated:
            basis = np.column_stack([np.ones_like(s), s,
                                     command * _integral_shape(model, s - dead, tau)])
        else:
            basis = np.column_stack([np.ones_like(s), command * _shape(model, s - dead, tau)])
        coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
        resid = y - basis @ coef
        return float(resid @ resid), coef

    if integrated:
        # differentiated positions are too noisy for the two-point start: take the best point of a
        # coarse (L, log τ) grid instead, so the search cannot settle in the L–τ trade-off valley
        grid = [(d, tau) for d in np.linspace(0.0, span / 4, 16)
                for tau in np.geomspace(span / 400, span, 24)]
        dead0, tau0 = min(grid, key=lambda p: solve(np.array([p[0], math.log(p[1])]))[0])
    else:
        dead0, tau0 = _two_point(s, y)
    if model == "sopdt":
        tau0 /= 2.0
    x0 = np.array([dead0, math.log(tau0)])
    best = _nelder_mead(lambda p: solve(p)[0], x0, np.array([max(tau0 * 0.2, span / 200), 0.2]))
    sse, coef = solve(best)
    y0, gain = (coef[1], coef[2]) if integrated else (coef[0], coef[1])
    dead, tau = params(best)
    sst = float(np.sum((y - y.mean()) ** 2))
    return StepFit(model=model, gain=float(gain), dead_time_s=dead,
                   time_constant_s=tau, baseline=float(y0),
                   t_step_s=float(t_step_s), r2=1.0 - sse / sst if sst > 0 else 0.0,
                   rms=math.sqrt(sse / len(y)), n_samples=len(y))


def identify(t_s, v, command: float, t_step_s: float = 0.0) -> dict[Model, StepFit]:
    """Both readings of the paper's Fig. 5: {"fopdt": ..., "sopdt": ...}."""
    return {m: fit_step(t_s, v, command, m, t_step_s) for m in MODELS}


@dataclass(frozen=True, slots=True)
class PidGains:
    """Gains in the paper's ideal form (eq. 9) and the rule that produced them."""

    kp: float
    ti_s: float
    td_s: float
    tau_c_s: float
    rule: str = "SIMC"

    def pid_config(self, base: PidConfig | None = None) -> PidConfig:
        """``base`` (default PidConfig()) with these gains."""
        return msgspec.structs.replace(base or PidConfig(), kp=self.kp, ti_s=self.ti_s,
                                       td_s=self.td_s)


def simc_pid(fit: StepFit, tau_c_s: float | None = None) -> PidGains:
    """SIMC rule (Skogestad 2003) for ``fit``; τ_c is the desired closed-loop time constant.

    Series form: K_c = τ / (K·(τ_c + L)), τ_I = min(τ, 4·(τ_c + L)), τ_D = 0 (FOPDT) or τ (the
    second pole of the critically damped model). Converted to eq. 9's ideal form:
    k_p = K_c·(1 + τ_D/τ_I), T_i = τ_I + τ_D, T_d = τ_I·τ_D / (τ_I + τ_D).
    Default τ_c = L ("tight" SIMC tuning); it must then be > 0.
    """
    tau_c = fit.dead_time_s if tau_c_s is None else float(tau_c_s)
    if not (math.isfinite(tau_c) and tau_c + fit.dead_time_s > 0 and tau_c >= 0):
        raise ValueError(f"simc_pid: tau_c_s must be >= 0 with tau_c_s + dead time > 0, got "
                         f"tau_c_s={tau_c} and dead time {fit.dead_time_s} s; pass tau_c_s")
    if fit.gain == 0:
        raise ValueError("simc_pid: the identified gain is 0; the plant does not respond")
    tau = fit.time_constant_s
    kc = tau / (fit.gain * (tau_c + fit.dead_time_s))
    tau_i = min(tau, 4.0 * (tau_c + fit.dead_time_s))
    tau_d = tau if fit.model == "sopdt" else 0.0
    return PidGains(kp=kc * (1.0 + tau_d / tau_i), ti_s=tau_i + tau_d,
                    td_s=tau_i * tau_d / (tau_i + tau_d), tau_c_s=tau_c)
