"""The SSL standard robot pattern (2010, 16 ids) and the nominal colours of what the camera sees.

Geometry from the league's pattern sheet (``ssl-protocols.md``), in metres in the robot frame
(+x forward, +y left): a team-colour centre dot of 50 mm diameter and four 40 mm id dots, pink or
light green, 65 mm from the centre at front-left (+35, +54.772), front-right (+35, -54.772),
back-left (-54.772, +35) and back-right (-54.772, -35) mm. The pattern fits within a circle of
85 mm radius with a straight front cut 55 mm ahead of the centre; the robot top is matte dark.

Colours are nominal BGR values under even light, shared by the sim renderer (what it paints) and
vision (where its colour classes start). They are not the sheet's pure primaries: they are
the muted hues a camera records from paper dots on a dark robot top.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np

IdColour = Literal["pink", "green"]

CENTER_DOT_DIAMETER_M = 0.050
ID_DOT_DIAMETER_M = 0.040
ID_DOT_DISTANCE_M = 0.065
PATTERN_RADIUS_M = 0.085
PATTERN_FRONT_CUT_M = 0.055
#: The league's ball (a golf ball, 43 mm across) and its largest robot (a 180 mm cylinder at most
#: 150 mm high, SSL rules): the one home of these sizes. ``RobotConfig`` takes its defaults from
#: them, and anything that meets a robot it has no config of (an opponent) uses them.
BALL_RADIUS_M = 0.0215
ROBOT_RADIUS_M = 0.09
ROBOT_HEIGHT_M = 0.15
#: The fastest the rules let a kicked ball go (m/s): faster is a foul.
MAX_BALL_SPEED_MPS = 6.5

# Dot order everywhere: front-left, front-right, back-left, back-right.
DOT_NAMES = ("FL", "FR", "BL", "BR")
ID_DOT_OFFSETS_M = np.array(
    [[0.035, 0.054772], [0.035, -0.054772], [-0.054772, 0.035], [-0.054772, -0.035]])
ID_DOT_OFFSETS_M.setflags(write=False)

_P, _G = "pink", "green"
PATTERNS: tuple[tuple[IdColour, IdColour, IdColour, IdColour], ...] = (
    (_P, _P, _G, _P),  # 0
    (_G, _P, _G, _P),  # 1
    (_G, _G, _G, _P),  # 2
    (_P, _G, _G, _P),  # 3
    (_P, _P, _P, _G),  # 4
    (_G, _P, _P, _G),  # 5
    (_G, _G, _P, _G),  # 6
    (_P, _G, _P, _G),  # 7
    (_G, _G, _G, _G),  # 8
    (_P, _P, _P, _P),  # 9
    (_P, _P, _G, _G),  # 10
    (_G, _G, _P, _P),  # 11
    (_G, _P, _G, _G),  # 12
    (_G, _P, _P, _P),  # 13
    (_P, _G, _G, _G),  # 14
    (_P, _G, _P, _P),  # 15
)
_ID_OF = {colours: robot_id for robot_id, colours in enumerate(PATTERNS)}

COLOURS_BGR: dict[str, tuple[int, int, int]] = {
    "blue": (200, 80, 10),
    "yellow": (30, 215, 235),
    "pink": (170, 50, 240),
    "green": (70, 225, 80),
    "orange": (10, 110, 250),
    "carpet": (45, 105, 35),
    "white": (235, 235, 235),
    "dark": (38, 38, 38),
}


def pattern(robot_id: int) -> tuple[IdColour, IdColour, IdColour, IdColour]:
    """Colours of the id dots (FL, FR, BL, BR) of ``robot_id`` (0..15)."""
    if not isinstance(robot_id, int | np.integer) or not 0 <= robot_id < len(PATTERNS):
        raise ValueError(f"robot_id must be an integer 0..15, got {robot_id!r}")
    return PATTERNS[int(robot_id)]


def identify(colours: Sequence[str]) -> int | None:
    """The robot id whose pattern has these dot colours (FL, FR, BL, BR), or None if none does."""
    key = tuple(colours)
    return _ID_OF.get(key) if len(key) == 4 else None


def dot_positions(x_m, y_m, theta_rad) -> np.ndarray:
    """Field positions (N, 5, 2) of every robot's dots: centre, then FL, FR, BL, BR.

    Inputs broadcast to N robots; the offsets are rotated by each robot's heading.
    """
    x = np.atleast_1d(np.asarray(x_m, dtype=float))
    y = np.atleast_1d(np.asarray(y_m, dtype=float))
    th = np.atleast_1d(np.asarray(theta_rad, dtype=float))
    x, y, th = np.broadcast_arrays(x, y, th)
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    ox, oy = ID_DOT_OFFSETS_M[:, 0][None, :], ID_DOT_OFFSETS_M[:, 1][None, :]
    out = np.empty((x.size, 5, 2))
    out[:, 0, 0], out[:, 0, 1] = x, y
    out[:, 1:, 0] = x[:, None] + c * ox - s * oy
    out[:, 1:, 1] = y[:, None] + s * ox + c * oy
    return out
