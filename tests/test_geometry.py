"""Field dimensions from the SSL rules, angle wrapping and frame transforms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.geometry import angle_diff, field, robot_to_world, world_to_robot, wrap_angle


def test_rule_dimensions():
    a, b = field("A"), field("B")
    assert (a.length_m, a.width_m, a.goal_width_m, a.defense_width_m, a.defense_depth_m) == (
        12.0, 9.0, 1.8, 3.6, 1.8)
    assert (b.length_m, b.width_m, b.goal_width_m, b.defense_width_m, b.defense_depth_m) == (
        9.0, 6.0, 1.0, 2.0, 1.0)
    assert a.outer_extent_m() == (6.6, 4.8)
    assert b.max_robots_per_team == 6
    with pytest.raises(ValueError, match="division"):
        field("C")


def test_defense_area_membership():
    b = field("B")
    assert b.in_defense_area(4.0, 0.0, side=1)
    assert not b.in_defense_area(4.0, 0.0, side=-1)
    assert not b.in_defense_area(3.4, 0.0, side=1)
    assert b.in_defense_area(3.4, 0.0, side=1, margin_m=0.2)
    assert not b.in_defense_area(4.0, 1.2, side=1)


def test_line_segments_lie_on_the_field():
    for div in "AB":
        f = field(div)
        for name, p, q in f.line_segments():
            for x, y in (p, q):
                assert abs(x) <= f.half_length_m + 1e-9 and abs(y) <= f.half_width_m + 1e-9, name


angles = st.floats(min_value=-100.0, max_value=100.0, allow_nan=False)


@settings(derandomize=True, max_examples=300, deadline=None)
@given(angles)
def test_wrap_angle_range_and_equivalence(a):
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


def test_wrap_angle_edges_and_arrays():
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert np.allclose(wrap_angle(np.array([0.0, 2 * math.pi, -3 * math.pi / 2])),
                       [0.0, 0.0, math.pi / 2])
    assert angle_diff(math.radians(-170), math.radians(170)) == pytest.approx(math.radians(20))


@settings(derandomize=True, max_examples=200, deadline=None)
@given(st.floats(-5, 5), st.floats(-5, 5), angles)
def test_frame_transforms_are_inverse_rotations(vx, vy, theta):
    rx, ry = world_to_robot(vx, vy, theta)
    wx, wy = robot_to_world(rx, ry, theta)
    assert math.isclose(wx, vx, abs_tol=1e-9) and math.isclose(wy, vy, abs_tol=1e-9)
    assert math.isclose(math.hypot(rx, ry), math.hypot(vx, vy), abs_tol=1e-9)


def test_robot_facing_plus_y_sees_world_x_on_its_right():
    rx, ry = world_to_robot(1.0, 0.0, math.pi / 2)
    assert rx == pytest.approx(0.0, abs=1e-12) and ry == pytest.approx(-1.0)
