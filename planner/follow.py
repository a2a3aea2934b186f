"""Path-following references: position, feed-forward velocity and acceleration at any time.

A reference is a path with a jerk-limited speed profile along it (a 1-DoF Ruckig problem in arc
length s, rest to rest, so the acceleration limits hold at start and end):

- ``PathReference``: a straight line between two points, or a polyline through waypoints, stopping
  at each vertex (corners are sharp, so passing them at rest is what keeps the limits exact);
- ``CircleReference``: a circle (centre, radius, speed, direction, laps) whose speed is limited so
  that tangential and centripetal acceleration together stay within the 2-D limit.

Heading is held at the goal's θ. ``MotionPlanner`` closes the loop around a reference with the same
latency prediction and feedback as for trajectories (``planner.command``).
"""

from __future__ import annotations

import math

import numpy as np

from core.msgs import CircleGoal, LineGoal, WaypointsGoal
from planner.config import LimitsConfig
from planner.segments import Segments
from planner.solver import RuckigSolver

_SOLVER = RuckigSolver(1)


def _arc_profile(lengths, speed: float, accel: float, brake: float, jerk: float) -> Segments:
    """Rest-to-rest profiles s(t) from 0 to each of ``lengths`` (M,)."""
    m = len(lengths)
    z = np.zeros((m, 1))

    def full(x):
        return np.full((m, 1), float(x))

    return _SOLVER.solve(z, z, z, np.asarray(lengths, float)[:, None], full(speed), full(accel),
                         full(-brake), full(jerk))


def _check_limits(name: str, speed: float, accel: float, brake: float, jerk: float) -> None:
    for key, value in (("speed_mps", speed), ("accel_mps2", accel), ("brake_mps2", brake),
                       ("jerk_mps3", jerk)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name}: {key} must be a finite value > 0, got {value}")


class PathReference:
    """A polyline through ``points`` (P ≥ 2, (x, y) m) at up to ``speed_mps``, stopping at each
    vertex, with heading ``theta_rad``. ``at(t)`` is valid for any t ≥ 0 (holds the end)."""

    def __init__(self, points, theta_rad: float, speed_mps: float, accel_mps2: float,
                 brake_mps2: float, jerk_mps3: float) -> None:
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
            raise ValueError(f"path: points must be (P ≥ 2, 2) metres, got shape {pts.shape}")
        if not np.all(np.isfinite(pts)) or not math.isfinite(theta_rad):
            raise ValueError("path: points and theta_rad must be finite")
        _check_limits("path", speed_mps, accel_mps2, brake_mps2, jerk_mps3)
        step = np.diff(pts, axis=0)
        length = np.hypot(step[:, 0], step[:, 1])
        keep = length > 1e-9
        if not np.any(keep):
            raise ValueError("path: all points coincide; use a pose goal instead")
        self.points = np.vstack([pts[:1], pts[1:][keep]])
        self._start = self.points[:-1]
        self._unit = step[keep] / length[keep][:, None]
        self._profile = _arc_profile(length[keep], speed_mps, accel_mps2, brake_mps2, jerk_mps3)
        self._t_start = np.concatenate([[0.0], np.cumsum(self._profile.duration)[:-1]])
        self.theta_rad = float(theta_rad)
        self.duration_s = float(np.sum(self._profile.duration))
        self.length_m = float(np.sum(length))

    @property
    def start_pose(self) -> np.ndarray:
        return np.array([*self.points[0], self.theta_rad])

    def at(self, t_s):
        """Position, velocity, acceleration (K, 3) at times (K,) s from the start."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        seg = np.clip(np.searchsorted(self._t_start, t, side="right") - 1, 0,
                      len(self._t_start) - 1)
        local = t[None, :] - self._t_start[:, None]                      # (S, K)
        s, ds, dds = (x[..., 0] for x in self._profile.at(local))       # (S, K)
        cols = np.arange(len(t))
        s, ds, dds = s[seg, cols], ds[seg, cols], dds[seg, cols]
        u = self._unit[seg]
        pos = np.column_stack([self._start[seg] + u * s[:, None], np.full(len(t), self.theta_rad)])
        vel = np.column_stack([u * ds[:, None], np.zeros(len(t))])
        acc = np.column_stack([u * dds[:, None], np.zeros(len(t))])
        return pos, vel, acc


class CircleReference:
    """``laps`` round a circle at up to ``speed_mps`` starting at ``start_angle_rad`` (from the
    centre), counter-clockwise if ``ccw``; speed profile limited so that
    √(tangential² + centripetal²) ≤ ``accel_mps2`` everywhere."""

    def __init__(self, centre, radius_m: float, speed_mps: float, ccw: bool, laps: float,
                 theta_rad: float, start_angle_rad: float, accel_mps2: float,
                 jerk_mps3: float) -> None:
        c = np.asarray(centre, dtype=float)
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise ValueError(f"circle: centre must be finite (x, y) metres, got {centre!r}")
        for key, value in (("radius_m", radius_m), ("laps", laps)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"circle: {key} must be a finite value > 0, got {value}")
        _check_limits("circle", speed_mps, accel_mps2, accel_mps2, jerk_mps3)
        centripetal = speed_mps**2 / radius_m
        if centripetal >= 0.95 * accel_mps2:
            top = math.sqrt(0.95 * accel_mps2 * radius_m)
            raise ValueError(f"circle: speed_mps {speed_mps} needs {centripetal:.2f} m/s² "
                             f"centripetal acceleration on radius {radius_m} m, above the "
                             f"{accel_mps2} m/s² limit; at most {top:.3f} m/s is possible")
        tangential = math.sqrt(accel_mps2**2 - centripetal**2)
        self.centre = c
        self.radius_m = float(radius_m)
        self.direction = 1.0 if ccw else -1.0
        self.start_angle_rad = float(start_angle_rad)
        self.theta_rad = float(theta_rad)
        self._profile = _arc_profile([laps * 2 * math.pi * radius_m], speed_mps, tangential,
                                     tangential, jerk_mps3)
        self.duration_s = float(self._profile.duration[0])

    @property
    def start_pose(self) -> np.ndarray:
        a = self.start_angle_rad
        return np.array([self.centre[0] + self.radius_m * math.cos(a),
                         self.centre[1] + self.radius_m * math.sin(a), self.theta_rad])

    def at(self, t_s):
        """Position, velocity, acceleration (K, 3) at times (K,) s from the start."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        s, ds, dds = (x[0, :, 0] for x in self._profile.at(t))
        phi = self.start_angle_rad + self.direction * s / self.radius_m
        radial = np.column_stack([np.cos(phi), np.sin(phi)])
        tangent = self.direction * np.column_stack([-np.sin(phi), np.cos(phi)])
        zeros = np.zeros(len(t))
        pos = np.column_stack([self.centre + self.radius_m * radial, np.full(len(t),
                                                                             self.theta_rad)])
        vel = np.column_stack([tangent * ds[:, None], zeros])
        acc = np.column_stack([tangent * dds[:, None] - radial * (ds**2 / self.radius_m)[:, None],
                               zeros])
        return pos, vel, acc


Reference = PathReference | CircleReference


def reference_from_goal(target: LineGoal | CircleGoal | WaypointsGoal, robot_xy,
                        limits: LimitsConfig, speed_cap_mps: float | None = None) -> Reference:
    """The reference a path goal asks for. A circle starts at the point nearest the robot
    (``robot_xy``); a line and a waypoint list start at their first point. Speeds are capped at
    the planner's limit (and ``speed_cap_mps``)."""
    cap = limits.max_speed_mps if speed_cap_mps is None else min(limits.max_speed_mps,
                                                                   speed_cap_mps)
    lim = (limits.max_accel_mps2, limits.max_brake_mps2, limits.max_jerk_mps3)
    if isinstance(target, LineGoal):
        return PathReference([(target.x0_m, target.y0_m), (target.x1_m, target.y1_m)],
                             target.theta_rad, min(target.speed_mps, cap), *lim)
    if isinstance(target, WaypointsGoal):
        return PathReference(target.points_m, target.theta_rad, min(target.speed_mps, cap), *lim)
    if isinstance(target, CircleGoal):
        start = math.atan2(robot_xy[1] - target.cy_m, robot_xy[0] - target.cx_m)
        return CircleReference((target.cx_m, target.cy_m), target.radius_m,
                               min(target.speed_mps, cap), target.ccw, target.laps,
                               target.theta_rad, start, limits.max_accel_mps2,
                               limits.max_jerk_mps3)
    raise ValueError(f"no path reference for goal type {type(target).__name__}")
