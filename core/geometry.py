"""SSL field geometry (divisions A and B, from the SSL rules), angle wrap and frame transforms.

All lengths in metres in the SSL-Vision field frame (origin at the centre spot, +x toward the
positive goal). ``side`` is +1 for the goal at +x and -1 for the goal at -x.
"""

from __future__ import annotations

import math
from typing import Literal

import msgspec
import numpy as np

Division = Literal["A", "B"]


class FieldGeometry(msgspec.Struct, frozen=True, kw_only=True):
    """Dimensions of one SSL field; ``FIELDS[division]`` holds the league's values."""

    division: Division
    length_m: float
    width_m: float
    boundary_m: float
    boundary_behind_goal_m: float
    goal_width_m: float
    goal_depth_m: float
    goal_height_m: float = 0.16
    goal_wall_thickness_m: float = 0.02
    defense_width_m: float
    defense_depth_m: float
    center_circle_radius_m: float = 0.5
    line_thickness_m: float = 0.01
    max_robots_per_team: int

    @property
    def half_length_m(self) -> float:
        return self.length_m / 2

    @property
    def half_width_m(self) -> float:
        return self.width_m / 2

    def outer_extent_m(self) -> tuple[float, float]:
        """Half extents (x, y) of the area enclosed by the boundary walls."""
        return (self.half_length_m + self.boundary_behind_goal_m,
                self.half_width_m + self.boundary_m)

    def defense_area(self, side: int) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the defense area in front of goal ``side``."""
        x_goal = side * self.half_length_m
        x_inner = x_goal - side * self.defense_depth_m
        hw = self.defense_width_m / 2
        return (min(x_goal, x_inner), max(x_goal, x_inner), -hw, hw)

    def in_defense_area(self, x_m, y_m, side: int, margin_m: float = 0.0):
        """True where (x, y) lies inside goal ``side``'s defense area grown by ``margin_m``."""
        x0, x1, y0, y1 = self.defense_area(side)
        x = np.asarray(x_m)
        y = np.asarray(y_m)
        return ((x >= x0 - margin_m) & (x <= x1 + margin_m)
                & (y >= y0 - margin_m) & (y <= y1 + margin_m))

    def line_segments(self) -> list[tuple[str, tuple[float, float], tuple[float, float]]]:
        """Named field markings as (name, p1, p2), centre lines of the painted lines.

        Names follow SSL-Vision's geometry packet (TopTouchLine, HalfwayLine, ...).
        """
        hl, hw = self.half_length_m, self.half_width_m
        segs = [
            ("TopTouchLine", (-hl, hw), (hl, hw)),
            ("BottomTouchLine", (-hl, -hw), (hl, -hw)),
            ("LeftGoalLine", (-hl, -hw), (-hl, hw)),
            ("RightGoalLine", (hl, -hw), (hl, hw)),
            ("HalfwayLine", (0.0, -hw), (0.0, hw)),
            ("CenterLine", (-hl, 0.0), (hl, 0.0)),
        ]
        for side, name in ((-1, "Left"), (1, "Right")):
            x0, x1, y0, y1 = self.defense_area(side)
            x_in = x0 if side > 0 else x1
            x_goal = x1 if side > 0 else x0
            segs += [
                (f"{name}PenaltyStretch", (x_in, y0), (x_in, y1)),
                (f"{name}FieldLeftPenaltyStretch", (x_goal, y1), (x_in, y1)),
                (f"{name}FieldRightPenaltyStretch", (x_goal, y0), (x_in, y0)),
            ]
        return segs

FIELDS: dict[str, FieldGeometry] = {
    "A": FieldGeometry(division="A", length_m=12.0, width_m=9.0, boundary_m=0.3,
                       boundary_behind_goal_m=0.6, goal_width_m=1.8, goal_depth_m=0.18,
                       defense_width_m=3.6, defense_depth_m=1.8, max_robots_per_team=11),
    "B": FieldGeometry(division="B", length_m=9.0, width_m=6.0, boundary_m=0.3,
                       boundary_behind_goal_m=0.3, goal_width_m=1.0, goal_depth_m=0.18,
                       defense_width_m=2.0, defense_depth_m=1.0, max_robots_per_team=6),
}


def field(division: str) -> FieldGeometry:
    """The league geometry of ``division`` ('A' or 'B')."""
    try:
        return FIELDS[division]
    except KeyError:
        raise ValueError(f"field division must be 'A' or 'B', got {division!r}") from None


def wrap_angle(angle_rad):
    """Wrap angles to (-pi, pi]; works on floats and numpy arrays."""
    a = np.asarray(angle_rad, dtype=float)
    wrapped = np.pi - np.mod(np.pi - a, 2 * np.pi)
    return float(wrapped) if wrapped.ndim == 0 else wrapped


def world_to_robot(vx, vy, theta_rad):
    """Rotate a field-frame vector into the frame of a robot facing ``theta_rad``."""
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return c * vx + s * vy, -s * vx + c * vy


def robot_to_world(vx, vy, theta_rad):
    """Rotate a robot-frame vector into the field frame."""
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return c * vx - s * vy, s * vx + c * vy


def angle_diff(a_rad, b_rad):
    """a - b taken the short way round, in (-pi, pi]."""
    return wrap_angle(np.asarray(a_rad) - np.asarray(b_rad))


def deg(angle_rad: float) -> float:
    """Radians to degrees (for reports)."""
    return math.degrees(angle_rad)
