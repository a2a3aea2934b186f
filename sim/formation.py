"""Where robots start when no scenario places them: spawns on each team's own half.

Blue defends −x and yellow +x, as with the referee's default ``blue_on_positive_half`` False.
Spawns are (team, robot_id, x_m, y_m, theta_rad), as ``SimWorld`` takes them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from core.config import ConfigError
from core.geometry import FieldGeometry
from core.msgs import Team

ROW_SIZE = 6
FIRST_ROW_M = 1.0            # distance of the first row from the half-way line
ROW_SPACING_M = 0.6
COLUMN_SPACING_M = 0.5


def _side(team: Team) -> float:
    return -1.0 if team == "blue" else 1.0


def rows(team: Team, robot_ids: Sequence[int],
         geometry: FieldGeometry) -> list[tuple[str, int, float, float, float]]:
    """Rows of up to six robots across the team's own half, facing the other goal."""
    side = _side(team)
    ids = list(robot_ids)
    spawns = []
    for n, robot_id in enumerate(ids):
        row, col = divmod(n, ROW_SIZE)
        in_row = min(ROW_SIZE, len(ids) - row * ROW_SIZE)
        x = side * (FIRST_ROW_M + row * ROW_SPACING_M)
        y = (col - (in_row - 1) / 2) * COLUMN_SPACING_M
        if abs(x) > geometry.half_length_m:
            raise ConfigError(f"team.robot_ids: {len(ids)} robots do not fit the formation")
        spawns.append((team, robot_id, x, y, 0.0 if team == "blue" else math.pi))
    return spawns


def line_up(geometry: FieldGeometry, n: int, side: int, x_frac: float) -> list[tuple[float, float]]:
    """``n`` positions (x_m, y_m) in a line across 70 % of the field's width at ``x_frac`` of the
    half on side ``side`` (−1 or +1)."""
    x = side * x_frac * geometry.half_length_m
    span = geometry.width_m * 0.7
    return [(x, -span / 2 + span * (k + 0.5) / n) for k in range(n)]


def lined_up(team: Team, robot_ids: Sequence[int], geometry: FieldGeometry,
             x_frac: float) -> list[tuple[str, int, float, float, float]]:
    """Spawns of ``team`` on a ``line_up`` across its own half, facing the other goal."""
    side = _side(team)
    points = line_up(geometry, len(robot_ids), int(side), x_frac)
    return [(team, rid, x, y, 0.0 if team == "blue" else math.pi)
            for rid, (x, y) in zip(robot_ids, points, strict=True)]
