"""Step-response identification (FOPDT, critically damped SOPDT) and SIMC tuning."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.config import PidConfig
from control.pid import Pid
from control.sysid import StepFit, fit_step, identify, simc_pid


def fopdt(t, gain, dead_s, tau_s, command):
    return gain * command * -np.expm1(-np.maximum(t - dead_s, 0.0) / tau_s)


def sopdt(t, gain, dead_s, tau_s, command):
    x = np.maximum(t - dead_s, 0.0) / tau_s
    return gain * command * (1.0 - (1.0 + x) * np.exp(-x))


@settings(derandomize=True, max_examples=40, deadline=None)
@given(gain=st.floats(0.5, 2.0), dead_s=st.floats(0.0, 0.05), tau_s=st.floats(0.02, 0.2),
       sample_s=st.sampled_from([0.001, 0.005, 1 / 60]), command=st.floats(0.3, 1.0),
       seed=st.integers(0, 2**32 - 1))
def test_fopdt_recovers_time_constant_and_dead_time_from_noisy_data(
        gain, dead_s, tau_s, sample_s, command, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(-0.05, max(10 * tau_s + dead_s, 1.0), sample_s)
    noise = 0.01 * gain * command  # 1 % of the step
    v = fopdt(t, gain, dead_s, tau_s, command) + rng.normal(0.0, noise, t.size)
    fit = fit_step(t, v, command)
    assert fit.time_constant_s == pytest.approx(tau_s, rel=0.05)
    assert abs(fit.dead_time_s - dead_s) <= sample_s
    assert fit.gain == pytest.approx(gain, rel=0.03)
    assert fit.rms == pytest.approx(noise, rel=0.3)
    assert fit.r2 > 0.99


def fopdt_position(t, gain, dead_s, tau_s, command):
    s = np.maximum(t - dead_s, 0.0)
    return gain * command * (s + tau_s * np.expm1(-s / tau_s))


@pytest.mark.parametrize("tau_s", [0.04, 0.06, 0.09])
@pytest.mark.parametrize("dead_s", [0.0, 0.03])
def test_position_fit_recovers_the_velocity_model_from_camera_positions(dead_s, tau_s):
    """60 Hz positions with SSL-Vision's 1.3 mm noise, what the paper's Fig. 5 was read from:
    over 30 noise draws τ is within 5 % in the median and 13 % in 9 of 10, L within a frame."""
    t = np.arange(-0.2, 1.0, 1 / 60)
    tau_err, dead_err, rms = [], [], []
    for seed in range(30):
        rng = np.random.default_rng(seed)
        x = 0.3 + fopdt_position(t, 1.0, dead_s, tau_s, 0.85) + rng.normal(0.0, 0.0013, t.size)
        fit = fit_step(t, x, 0.85, signal="position")
        tau_err.append(abs(fit.time_constant_s / tau_s - 1))
        dead_err.append(abs(fit.dead_time_s - dead_s))
        rms.append(fit.rms)
        assert fit.gain == pytest.approx(1.0, rel=0.03)
    assert np.median(tau_err) <= 0.05
    assert np.quantile(tau_err, 0.9) <= 0.13
    assert max(dead_err) <= 1 / 60
    assert np.median(rms) == pytest.approx(0.0013, rel=0.2)  # residual = the camera noise
    # the same data differentiated is far noisier
    v_fit = fit_step((t[1:] + t[:-1]) / 2, np.diff(x) / np.diff(t), 0.85)
    assert v_fit.rms > 20 * fit.rms


def test_unknown_signal_is_named():
    t = np.linspace(0, 1, 50)
    with pytest.raises(ValueError, match="signal"):
        fit_step(t, t, 1.0, signal="acceleration")


@settings(derandomize=True, max_examples=20, deadline=None)
@given(dead_s=st.floats(0.0, 0.04), tau_s=st.floats(0.02, 0.1), seed=st.integers(0, 2**32 - 1))
def test_critically_damped_model_is_recovered_and_preferred(dead_s, tau_s, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 12 * tau_s + dead_s, 0.002)
    v = 0.2 + sopdt(t, 1.1, dead_s, tau_s, 0.85) + rng.normal(0.0, 0.005, t.size)
    fits = identify(t, v, 0.85)
    s = fits["sopdt"]
    assert s.time_constant_s == pytest.approx(tau_s, rel=0.05)
    assert abs(s.dead_time_s - dead_s) <= 0.002
    assert s.baseline == pytest.approx(0.2, abs=0.01)
    assert s.r2 > fits["fopdt"].r2


def test_step_time_and_prediction():
    t = np.linspace(0.0, 1.0, 400)
    v = 0.5 + fopdt(t - 0.3, 2.0, 0.02, 0.09, -0.4)
    fit = fit_step(t, v, -0.4, t_step_s=0.3)
    assert fit.time_constant_s == pytest.approx(0.09, rel=1e-3)
    assert fit.dead_time_s == pytest.approx(0.02, abs=1e-3)
    np.testing.assert_allclose(fit.predict(t, -0.4), v, atol=1e-4)


@pytest.mark.parametrize(("args", "words"), [
    ((np.arange(5.0), np.arange(5.0), 1.0), "at least 8 samples"),
    ((np.arange(10.0), np.arange(9.0), 1.0), "equal length"),
    ((np.arange(10.0)[::-1], np.arange(10.0), 1.0), "strictly increasing"),
    ((np.arange(10.0), np.arange(10.0), 0.0), "non-zero step"),
])
def test_bad_input_is_named(args, words):
    with pytest.raises(ValueError, match=words):
        fit_step(*args)


def simulate_pid_on(fit: StepFit, gains, steps=2000, h=1e-3, command=1.0):
    """Closed loop of the eq. 9 PID on the fitted plant (exact discretisation, dead time in
    samples), returning the output trajectory for a unit set-point step."""
    pid = Pid((1,), gains.pid_config(PidConfig(output_limit=1e9, derivative_filter_s=0.0005)))
    delay = round(fit.dead_time_s / h)
    queue = [0.0] * delay
    a = math.exp(-h / fit.time_constant_s)
    x1 = x2 = 0.0
    out = []
    for _ in range(steps):
        y = x2 if fit.model == "sopdt" else x1
        queue.append(float(pid.step(command, y)[0]))
        u = queue.pop(0)
        x1 = a * x1 + (1 - a) * fit.gain * u
        x2 = a * x2 + (1 - a) * x1
        out.append(y)
    return np.array(out)


@pytest.mark.parametrize("model", ["fopdt", "sopdt"])
def test_simc_gains_give_a_well_damped_loop(model):
    fit = StepFit(model=model, gain=2.0, dead_time_s=0.01, time_constant_s=0.09, baseline=0.0,
                  t_step_s=0.0, r2=1.0, rms=0.0, n_samples=100)
    gains = simc_pid(fit)
    assert gains.rule == "SIMC" and gains.tau_c_s == fit.dead_time_s
    y = simulate_pid_on(fit, gains)
    assert y.max() < 1.25  # SIMC tight tuning: moderate overshoot
    assert abs(y[-200:].mean() - 1.0) < 0.01  # integral action removes the offset
    t90 = np.argmax(y >= 0.9) * 1e-3
    assert t90 < fit.time_constant_s  # faster than open loop


def test_simc_needs_a_closed_loop_time_without_dead_time():
    fit = StepFit(model="fopdt", gain=1.0, dead_time_s=0.0, time_constant_s=0.05, baseline=0.0,
                  t_step_s=0.0, r2=1.0, rms=0.0, n_samples=10)
    with pytest.raises(ValueError, match="tau_c_s"):
        simc_pid(fit)
    assert simc_pid(fit, tau_c_s=0.01).kp == pytest.approx(5.0)


def test_default_pid_gains_are_simc_for_the_nominal_wheel():
    nominal = StepFit(model="fopdt", gain=180.0, dead_time_s=0.001, time_constant_s=0.03,
                      baseline=0.0, t_step_s=0.0, r2=1.0, rms=0.0, n_samples=0)
    gains = simc_pid(nominal, tau_c_s=0.01)
    defaults = PidConfig()
    assert defaults.kp == pytest.approx(gains.kp, rel=0.02)
    assert defaults.ti_s == pytest.approx(gains.ti_s, rel=0.02)
    assert defaults.td_s == gains.td_s == 0.0


def test_identified_wheel_gains_close_the_loop():
    # identify the nominal wheel from an open-loop PWM step sampled at 1 kHz, tune, close loop
    h, tau, gain = 1e-3, 0.03, 180.0
    t = np.arange(0.0, 0.3, h)
    rng = np.random.default_rng(9)
    v = fopdt(t, gain, h, tau, 0.5) + rng.normal(0.0, 0.5, t.size)
    fit = fit_step(t, v, 0.5)
    gains = simc_pid(fit, tau_c_s=0.01)
    y = simulate_pid_on(fit, gains, steps=300, command=50.0)
    assert y.max() < 50.0 * 1.05
    assert abs(y[-50:].mean() - 50.0) < 0.5


def test_data_without_a_step_response_fits_poorly_but_safely():
    t = np.linspace(0.0, 1.0, 200)
    noise = np.random.default_rng(2).normal(size=t.size)
    for fit in identify(t, noise, 1.0).values():
        assert fit.r2 < 0.2
        assert 0.0 <= fit.dead_time_s <= 1.0 and 0.0 < fit.time_constant_s <= 1e3
