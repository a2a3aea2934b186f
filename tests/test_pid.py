"""Wheel PID (eq. 9): tuned step response, anti-windup, bumpless gains, fixed-point twin."""

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control import bench
from control.config import PidConfig
from control.pid import (
    I40_MAX,
    INT32_MAX,
    INT32_MIN,
    FixedPid,
    Pid,
    from_q,
    sat32,
    to_q,
)

H = 1e-3
# Documented in docs/control.md: the fixed-point output stays within one LSB of a 12-bit PWM of
# the float output, and the closed-loop wheel speeds within 0.01 rad/s.
U_BOUND = 2.0**-12
W_BOUND_RADPS = 0.01
DERIVATIVE = PidConfig(kp=0.01, ti_s=0.05, td_s=0.01, derivative_filter_s=0.001)
CONFIGS = [PidConfig(), PidConfig(kp=0.03, ti_s=0.02, td_s=0.004), DERIVATIVE]


def closed_loop(ctrl, setpoint, gain=180.0, tau_s=0.03):
    """Drive a first-order wheel (gain rad/s per unit PWM, one sample of delay) for
    len(setpoint) samples; returns the outputs and speeds, shape (steps, *ctrl.shape)."""
    y = np.zeros(ctrl.shape)
    applied = np.zeros(ctrl.shape)
    us, ys = [], []
    for sp in setpoint:
        u = ctrl.step(sp, y)
        y = y + H / tau_s * (gain * applied - y)
        applied = u
        us.append(np.array(u))
        ys.append(y.copy())
    return np.array(us), np.array(ys)


def test_default_gains_settle_on_the_wheel_plant_family():
    gain = np.array([120.0, 180.0, 250.0])[:, None] * np.ones((1, 3))
    tau = np.array([0.02, 0.03, 0.04])[None, :] * np.ones((3, 1))
    _, y = closed_loop(Pid(gain.shape), np.full((300, 3, 3), 50.0), gain, tau)
    overshoot = y.max(axis=0) / 50.0 - 1.0
    assert np.all(overshoot <= 0.05)
    outside = np.abs(y / 50.0 - 1.0) > 0.02
    settle_ms = (len(y) - np.argmax(outside[::-1], axis=0)) * H * 1e3
    assert np.all(settle_ms <= 120)
    assert settle_ms[1, 1] <= 45  # nominal plant
    assert overshoot[1, 1] <= 1e-6


@pytest.mark.parametrize("cls", [Pid, FixedPid])
def test_anti_windup_recovers_after_saturation_faster(cls):
    # 300 rad/s is out of reach (180 rad/s at full PWM): the output saturates for 0.3 s
    sp = np.r_[np.full(300, 300.0), np.full(500, 50.0)][:, None]

    def recovery_ms(anti_windup):
        _, y = closed_loop(cls((1,), anti_windup=anti_windup), sp)
        after = np.abs(y[300:, 0] - 50.0) > 2.5
        return (np.flatnonzero(after).max() + 1) * H * 1e3

    with_aw, without = recovery_ms(True), recovery_ms(False)
    assert with_aw <= 60
    assert without > 3 * with_aw


@pytest.mark.parametrize("cls", [Pid, FixedPid])
def test_gain_change_is_bumpless(cls):
    config = PidConfig(kp=0.015, ti_s=0.03, td_s=0.002)
    a, b = cls((1,), config), cls((1,), config)
    _, y = closed_loop(a, np.full((20, 1), 80.0))
    closed_loop(b, np.full((20, 1), 80.0))
    y_hold = y[-1]
    for _ in range(40):  # the wheel is held: the error stays, the derivative filter empties
        a.step(80.0, y_hold)
        u_last = float(b.step(80.0, y_hold)[0])
    e = 80.0 - float(y_hold[0])
    assert e > 10
    a.set_gains(0.03, 0.015, 0.004)
    naive_jump = (0.03 - 0.015) * e
    u_new = float(a.step(80.0, y_hold)[0])
    u_old = float(b.step(80.0, y_hold)[0])
    lsb = 2.0**-15 if cls is FixedPid else 1e-6  # fixed: two output LSBs of rounding
    assert abs(u_new - u_old) <= lsb
    # the output moves by one ordinary integral step, not by the naive (Δk_p·e) jump
    assert abs(u_new - u_last) <= 1.01 * 0.015 * H / 0.03 * e < 0.05 * naive_jump
    # the new gains are in force: the integral grows at k_p·h/T_i = 0.03·1e-3/0.015 per rad/s
    i0 = float(a.integral[0])
    a.step(80.0, y_hold)
    assert float(a.integral[0]) - i0 == pytest.approx(0.03 * H / 0.015 * e, rel=1e-3)


@pytest.mark.parametrize("cls", [Pid, FixedPid])
def test_gain_change_mid_transient_has_no_proportional_jump(cls):
    config = PidConfig(kp=0.015, ti_s=0.03, td_s=0.0)
    a, b = cls((1,), config), cls((1,), config)
    _, y = closed_loop(a, np.full((15, 1), 80.0))
    closed_loop(b, np.full((15, 1), 80.0))
    e_seen, e_now = 80.0 - float(y[-2, 0]), 80.0 - float(y[-1, 0])
    a.set_gains(0.03, 0.03, 0.0)
    du = float(a.step(80.0, y[-1])[0]) - float(b.step(80.0, y[-1])[0])
    # bumpless: the new k_p acts only on the error change since the last sample, not on e
    assert du == pytest.approx((0.03 - 0.015) * (e_now - e_seen), rel=1e-3, abs=2.0**-15)
    assert abs(du) < 0.2 * (0.03 - 0.015) * e_now


def test_reset_clears_only_the_masked_robots():
    pid = Pid((2, 4))
    for _ in range(10):
        pid.step(np.full((2, 4), 30.0), np.zeros((2, 4)))
    before = pid.integral.copy()
    pid.reset(np.array([[True], [False]]))
    np.testing.assert_array_equal(pid.integral[0], 0.0)
    np.testing.assert_array_equal(pid.integral[1], before[1])


@pytest.mark.parametrize("config", CONFIGS, ids=["default", "pid", "slow-derivative"])
@settings(derandomize=True, max_examples=5, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_fixed_point_tracks_float_on_steps_and_ramps(config, seed):
    rng = np.random.default_rng(seed)
    n = 8
    t = np.arange(800) * H
    t0 = rng.uniform(0.0, 0.1, n)
    amp = rng.uniform(-200.0, 200.0, n)
    slope = rng.uniform(-500.0, 500.0, n)
    steps = amp * (t[:, None] >= t0)
    ramps = slope * np.maximum(t[:, None] - t0, 0.0)
    sp = np.concatenate([steps, ramps], axis=1)
    u_float, y_float = closed_loop(Pid((2 * n,), config), sp)
    u_fixed, y_fixed = closed_loop(FixedPid((2 * n,), config), sp)
    assert np.abs(u_fixed - u_float).max() <= U_BOUND
    assert np.abs(y_fixed - y_float).max() <= W_BOUND_RADPS
    # open loop: the same measurements into both controllers
    fixed, flt = FixedPid((2 * n,), config), Pid((2 * n,), config)
    measured = np.vstack([np.zeros((1, 2 * n)), y_float[:-1]])
    diff = [np.abs(fixed.step(s, m) - flt.step(s, m)).max()
            for s, m in zip(sp, measured, strict=True)]
    assert max(diff) <= U_BOUND
    assert np.abs(u_float).max() == pytest.approx(1.0)  # the runs do reach the output limit


def test_fixed_point_saturates_instead_of_wrapping():
    assert int(sat32(np.int64(INT32_MAX) + 1)) == INT32_MAX
    assert int(sat32(np.int64(INT32_MIN) - 1)) == INT32_MIN
    assert int(to_q(1e12)) == INT32_MAX and int(to_q(-1e12)) == INT32_MIN
    pid = FixedPid((3,), anti_windup=False)
    sp = to_q([1e6, -1e6, 30_000.0])
    y = to_q([-1e6, 1e6, -30_000.0])
    for _ in range(20_000):
        u = pid.step_q(sp, y)
    np.testing.assert_array_equal(from_q(u), [1.0, -1.0, 1.0])
    # the unbounded (no anti-windup) integral sticks at its limit, with the right sign
    assert int(pid.integral_q40[0]) == I40_MAX
    assert int(pid.integral_q40[1]) == -I40_MAX - (1 << 24)
    assert pid.integral[2] > 0


def test_gains_outside_the_fixed_point_format_are_refused():
    with pytest.raises(ValueError, match=r"Q7\.24"):
        FixedPid((1,), PidConfig(kp=200.0))


@pytest.mark.parametrize(("field", "value"), [("ti_s", 0.0), ("td_s", -1.0),
                                              ("sample_time_s", 0.0), ("output_limit", -1.0),
                                              ("tracking_time_s", 1e-5)])
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=rf"'{field}'"):       # refused by PidConfig itself
        Pid((1,), msgspec.structs.replace(PidConfig(), **{field: value}))


def test_no_integral_action_with_infinite_ti():
    pid = Pid((1,), PidConfig(ti_s=float("inf")))
    for _ in range(50):
        u = pid.step(10.0, 0.0)
    assert float(u[0]) == pytest.approx(PidConfig().kp * 10.0)
    assert float(pid.integral[0]) == 0.0


def test_bench_python_forms_compute_the_same_as_numpy():
    config = PidConfig(kp=0.02, ti_s=0.03, td_s=0.003)
    rng = np.random.default_rng(5)
    sp = rng.uniform(-150, 150, (60, 3))
    y = rng.uniform(-150, 150, (60, 3))
    vec, vec_q = Pid((3,), config), FixedPid((3,), config)
    scal = [bench.ScalarPid(config) for _ in range(3)]
    scal_q = [bench.ScalarFixedPid(config) for _ in range(3)]
    for s, m in zip(sp, y, strict=True):
        u = vec.step(s, m)
        uq = vec_q.step_q(to_q(s), to_q(m))
        np.testing.assert_allclose(u, [p.step(a, b) for p, a, b in zip(scal, s, m, strict=True)],
                                   rtol=1e-12, atol=1e-15)
        assert uq.tolist() == [p.step_q(a, b) for p, a, b in
                               zip(scal_q, to_q(s).tolist(), to_q(m).tolist(), strict=True)]


def test_bench_run_reports_both_forms():
    out = bench.run(repeats=1, inner=1)
    for name in ("pid_float", "pid_fixed", "kinematics"):
        row = out[name]
        assert row["numpy_us"] > 0 and row["python_us"] > 0
        assert row["python_over_numpy"] == pytest.approx(row["python_us"] / row["numpy_us"],
                                                         rel=0.02)


@settings(derandomize=True, max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_per_wheel_gains_match_separate_controllers(seed):
    """Gains given per wheel run the elementwise form; each wheel must compute what a controller
    with that wheel's gains as scalars (the fused matrix form) computes, on the same inputs."""
    rng = np.random.default_rng(seed)
    kp = rng.uniform(0.005, 0.05, 3)
    ti = rng.uniform(0.01, 0.1, 3)
    td = rng.uniform(0.0, 0.005, 3)
    mixed = Pid((2, 3), DERIVATIVE)
    mixed.set_gains(kp, ti, td)
    single = [Pid((2, 1), DERIVATIVE) for _ in range(3)]
    for j, p in enumerate(single):
        p.set_gains(kp[j], ti[j], td[j])
    for _ in range(300):
        sp = rng.uniform(-200.0, 200.0, (2, 3))
        y = rng.uniform(-200.0, 200.0, (2, 3))
        u = mixed.step(sp, y)
        for j, p in enumerate(single):
            np.testing.assert_allclose(u[:, j:j + 1], p.step(sp[:, j:j + 1], y[:, j:j + 1]),
                                       rtol=1e-12, atol=1e-12)
    assert np.abs(u).max() == pytest.approx(1.0)          # saturation (anti-windup) exercised
    for j, p in enumerate(single):
        np.testing.assert_allclose(mixed.integral[:, j:j + 1], p.integral, rtol=1e-9, atol=1e-12)


def test_step_writes_into_out_and_keeps_no_reference_to_inputs():
    pid, ref = Pid((2, 4)), Pid((2, 4))
    sp, y = np.full((2, 4), 30.0), np.zeros((2, 4))
    out = np.empty((2, 4))
    for _ in range(5):
        assert pid.step(sp, y, out=out) is out
        np.testing.assert_array_equal(out, ref.step(sp, y))
        y += 1.0                                  # the caller reuses its arrays
        sp -= 2.0
    np.testing.assert_array_equal(pid.measurement, y - 1.0)
