"""A team formation as pose goals: the goals ``smallsize match`` sends its robots to."""

from __future__ import annotations

import math

from core.geometry import FieldGeometry


def formation(geometry: FieldGeometry, n: int, side: int) -> list[tuple[float, float, float]]:
    """``n`` goals (x_m, y_m, theta_rad) for the team defending goal ``side`` (−1 or +1): a
    keeper on the goal line centre, the rest in a wedge facing the opponent."""
    heading = 0.0 if side < 0 else math.pi
    out = [(side * (geometry.half_length_m - 0.25), 0.0, heading)]
    for k in range(n - 1):
        row, col = divmod(k, 3)
        x = side * (geometry.half_length_m * 0.55 - 0.6 * row)
        y = (col - 1) * geometry.width_m * 0.22
        out.append((x, y, heading))
    return out[:n]
