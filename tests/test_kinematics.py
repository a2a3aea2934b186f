"""Omni-wheel kinematics: paper eq. 1–8 for any full-rank layout, forward LS, saturation."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from control.config import RobotConfig
from control.kinematics import WheelLayout, body_to_world, world_to_body

angle = st.floats(0.0, 2 * math.pi, allow_nan=False)


THREE_OR_FOUR = st.sampled_from([3, 4])


@st.composite
def layouts(draw, n_wheels=THREE_OR_FOUR):
    """Random wheel layouts of full rank, kept well conditioned (a near-singular layout is a
    legal but useless robot; the law is exact only up to its condition number)."""
    n = draw(n_wheels)
    angles = draw(st.lists(angle, min_size=n, max_size=n))
    unit = np.column_stack([-np.sin(angles), np.cos(angles), np.ones(n)])
    assume(np.linalg.cond(unit) < 30)
    return WheelLayout(angles, draw(st.floats(0.03, 0.15)), draw(st.floats(0.01, 0.05)),
                       draw(st.floats(20.0, 300.0)))


body_vels = st.tuples(st.floats(-5, 5, allow_subnormal=False),
                      st.floats(-5, 5, allow_subnormal=False),
                      st.floats(-30, 30, allow_subnormal=False))


def test_default_layout_matches_the_paper_equations():
    cfg = RobotConfig()
    layout = WheelLayout.from_config(cfg)
    vx, vy, om = 0.7, -0.4, 2.5
    expected = [(cfg.wheel_distance_m * om + vy * math.cos(math.radians(a))
                 - vx * math.sin(math.radians(a))) / cfg.wheel_radius_m
                for a in cfg.wheel_angles_deg]
    np.testing.assert_allclose(layout.wheel_speeds([vx, vy, om]), expected, rtol=1e-12)


def test_wheel_on_the_x_axis_is_eq_8():
    layout = WheelLayout(np.radians([60, 135, 225, 0]), 0.09, 0.025, 100.0)
    w = layout.wheel_speeds([0.3, 0.5, 1.5])
    assert w[3] == pytest.approx((0.09 * 1.5 + 0.5) / 0.025)


@settings(derandomize=True, max_examples=150, deadline=None)
@given(layouts(), st.lists(body_vels, min_size=1, max_size=5))
def test_inverse_then_forward_returns_the_body_velocity(layout, vels):
    body = np.array(vels)
    est, residual = layout.body_velocity(layout.wheel_speeds(body))
    np.testing.assert_allclose(est, body, atol=1e-9 * (1 + np.abs(body).max()))
    assert np.all(residual < 1e-7 * (1 + np.abs(body).max()) / layout.wheel_radius_m)


@settings(derandomize=True, max_examples=150, deadline=None)
@given(layouts(), st.lists(body_vels, min_size=1, max_size=5))
def test_saturation_respects_the_limit_and_keeps_the_direction(layout, vels):
    body = np.array(vels)
    out = layout.saturate(body)
    peak = np.abs(layout.wheel_speeds(out)).max(axis=-1)
    assert np.all(peak <= layout.max_wheel_speed_radps * (1 + 1e-12))
    for v, s in zip(body, out, strict=True):
        if np.linalg.norm(v) > 1e-9:
            factor = s @ v / (v @ v)
            assert 0 < factor <= 1 + 1e-12
            np.testing.assert_allclose(s, factor * v, atol=1e-12 * (1 + np.abs(v).max()))
    within = np.abs(layout.wheel_speeds(body)).max(axis=-1) <= layout.max_wheel_speed_radps
    np.testing.assert_array_equal(out[within], body[within])
    # the fastest wheel of a scaled command sits exactly on the limit
    np.testing.assert_allclose(peak[~within], layout.max_wheel_speed_radps, rtol=1e-12)


def test_three_wheel_robot():
    layout = WheelLayout(np.radians([0, 120, 240]), 0.08, 0.025, 200.0)
    spin = layout.wheel_speeds([0.0, 0.0, 2.0])
    np.testing.assert_allclose(spin, 0.08 * 2.0 / 0.025)
    body = np.array([[0.5, -1.0, 3.0], [0.0, 1.0, 0.0]])
    slip = np.array([[5.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    est, residual = layout.body_velocity(layout.wheel_speeds(body) + slip)
    # three wheels determine the body velocity exactly: nothing to detect slip with
    np.testing.assert_allclose(residual, 0.0, atol=1e-9)
    np.testing.assert_allclose(est[1], body[1], atol=1e-12)


@pytest.mark.parametrize(("angles_deg", "b", "words"), [
    ((45, 45, 45, 45), 0.08, "parallel"),
    ((0, 180, 0), 0.08, "parallel"),
    ((0, 90, 0, 90), 0.08, "two distinct directions"),
    ((60, 135, 225, 300), 0.0, "wheel_distance_m"),
    ((0, 120), 0.08, "at least 3 wheels"),
])
def test_rank_deficient_layout_is_rejected_clearly(angles_deg, b, words):
    with pytest.raises(ValueError, match=words):
        WheelLayout(np.radians(angles_deg), b, 0.025, 100.0)


@pytest.mark.parametrize("field", ["wheel_radius_m", "max_wheel_speed_radps"])
def test_non_positive_parameters_are_named(field):
    kw = {"wheel_radius_m": 0.025, "max_wheel_speed_radps": 100.0, field: -1.0}
    with pytest.raises(ValueError, match=field):
        WheelLayout(np.radians([60, 135, 225, 300]), 0.08, **kw)


@settings(derandomize=True, max_examples=100, deadline=None)
@given(layouts(st.just(4)), body_vels, st.integers(0, 3), st.floats(0.5, 50.0))
def test_residual_grows_when_one_wheel_slips(layout, vel, wheel, slip_radps):
    wheels = layout.wheel_speeds(np.array(vel))
    jac = layout.jacobian
    leverage = (jac @ np.linalg.solve(jac.T @ jac, jac.T))[wheel, wheel]
    assume(leverage < 0.99)  # a wheel the others cannot check
    residuals = []
    for k in (0.0, 0.5, 1.0):
        slipped = wheels.copy()
        slipped[wheel] += k * slip_radps
        residuals.append(float(layout.body_velocity(slipped)[1]))
    assert residuals[0] < 1e-8 * (1 + np.abs(wheels).max())
    assert residuals[0] < residuals[1] < residuals[2]
    assert residuals[2] == pytest.approx(slip_radps * math.sqrt(1 - leverage), rel=1e-6)


def test_one_call_serves_a_whole_team():
    layout = WheelLayout.from_config(RobotConfig())
    rng = np.random.default_rng(3)
    body = rng.uniform(-4, 4, (2, 11, 3))
    wheels = layout.wheel_speeds(body)
    assert wheels.shape == (2, 11, 4)
    np.testing.assert_allclose(wheels[1, 7], layout.wheel_speeds(body[1, 7]))
    sat = layout.saturate(body)
    np.testing.assert_allclose(sat[0, 3], layout.saturate(body[0, 3]))
    est, residual = layout.body_velocity(wheels)
    assert est.shape == (2, 11, 3) and residual.shape == (2, 11)
    with pytest.raises(ValueError, match="last dimension must be 3"):
        layout.wheel_speeds(np.zeros((11, 4)))
    with pytest.raises(ValueError, match="last dimension must be 4"):
        layout.body_velocity(np.zeros((11, 3)))


def test_world_and_robot_frames():
    # a robot facing +y that moves along +x in the field moves to its own right
    np.testing.assert_allclose(world_to_body([1.0, 0.0, 0.5], math.pi / 2), [0.0, -1.0, 0.5],
                               atol=1e-12)
    rng = np.random.default_rng(4)
    vel = rng.normal(size=(6, 3))
    theta = rng.uniform(-math.pi, math.pi, 6)
    np.testing.assert_allclose(body_to_world(world_to_body(vel, theta), theta), vel, atol=1e-12)
