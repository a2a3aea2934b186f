"""Planner benchmark: time per tick for 11 robots among 22 on a crowded field.

Goals (issue 10): a tick with avoidance ≤ 10 × the raw Ruckig cost of the same problems
(``goal_10x_raw_ruckig_met``), and its p95 ≤ 2 × its median (``goal_p95_le_2x_median_met``);
ratios from one run.

Figures from one run (closed loop with the kinematic plant; only the planner is timed): ticks
with avoidance on among 11 moving opponents, ticks with no obstacles, both also with plan reuse
off (``replan_ticks`` = 1, every robot replanned every tick: ``*_replan_every_tick``), and the raw
Ruckig ``calculate`` cost of the same direct problems (x–y and θ) the avoidance ticks solved.
"""

from __future__ import annotations

import math
import time

import msgspec
import numpy as np
from ruckig import InputParameter, Ruckig, Synchronization, Trajectory

from control.config import RobotConfig
from core.geometry import field
from core.msgs import RefCommand
from planner.config import PlannerConfig
from planner.limits import split_limits, unwrap_target
from planner.motion import Goals, MotionPlanner, build_obstacles
from planner.plant import KinematicPlant
from planner.rules import robot_rules


def _crowd(rng, geometry, n: int, clearance_m: float):
    """``n`` random points inside the field (outside defense areas) at least ``clearance_m``
    apart."""
    hl, hw = geometry.half_length_m - 0.3, geometry.half_width_m - 0.3
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = rng.uniform([-hl, -hw], [hl, hw])
        if geometry.in_defense_area(p[0], p[1], 1, 0.2) or geometry.in_defense_area(
                p[0], p[1], -1, 0.2):
            continue
        if all(np.hypot(*(p - q)) >= clearance_m for q in pts):
            pts.append(p)
    return np.array(pts)


def _raw_ruckig_s(problems) -> float:
    """Seconds to solve ``problems`` (x–y and θ inputs of one tick) with plain Ruckig calls."""
    otg2, otg1 = Ruckig(2), Ruckig(1)
    tr2, tr1 = Trajectory(2), Trajectory(1)
    inp2, inp1 = InputParameter(2), InputParameter(1)
    inp2.synchronization = Synchronization.Phase
    start = time.perf_counter()
    for xy, th in problems:
        for inp, otg, tr, prob in ((inp2, otg2, tr2, xy), (inp1, otg1, tr1, th)):
            (inp.current_position, inp.current_velocity, inp.current_acceleration,
             inp.target_position, inp.max_velocity, inp.max_acceleration, inp.min_acceleration,
             inp.max_jerk) = prob
            otg.calculate(inp, tr)
    return time.perf_counter() - start


def run(ticks: int = 200, seed: int = 7, division: str = "A", n_ours: int = 11,
        n_opponents: int = 11, opponent_speed_mps: float = 1.0) -> dict:
    """Benchmark figures (medians in µs per tick and their ratios) as one JSON-ready dict."""
    cfg = PlannerConfig()
    robot = RobotConfig()
    geometry = field(division)
    rng = np.random.default_rng(seed)
    pts = _crowd(rng, geometry, 2 * n_ours + n_opponents, 0.5)
    start, goals_xy, opp0 = pts[:n_ours], pts[n_ours:2 * n_ours], pts[2 * n_ours:]
    heading = rng.uniform(-math.pi, math.pi, n_opponents)
    opp_vel = opponent_speed_mps * np.column_stack([np.cos(heading), np.sin(heading)])
    goal_pose = np.column_stack([goals_xy, rng.uniform(-math.pi, math.pi, n_ours)])
    rules = robot_rules(RefCommand.FORCE_START, "blue", np.arange(n_ours), 0, rules=cfg.rules,
                        limits=cfg.limits)
    tick_ns = round(cfg.tick_s * 1e9)
    result: dict = {"robots_planned": n_ours, "robots_on_field": n_ours + n_opponents,
                    "ticks": ticks, "division": division, "seed": seed}
    every_tick = msgspec.structs.replace(cfg, replan_ticks=1)
    for label, avoid, pcfg in (("avoid", True, cfg), ("free", False, cfg),
                               ("avoid_replan_every_tick", True, every_tick),
                               ("free_replan_every_tick", False, every_tick)):
        planner = MotionPlanner(pcfg, dict.fromkeys(range(n_ours), robot))
        plant = KinematicPlant(np.column_stack([start, np.zeros(n_ours)]),
                               tau_s=cfg.feedback.actuator_tau_s,
                               cmd_delay_s=cfg.latency.radio_latency_s, vision_delay_s=0.04,
                               dt_s=0.002)
        goals = Goals.poses(goal_pose, avoid=avoid)
        times, problems, detours, calls, held = [], [], 0, 0, 0
        t = 0
        for _ in range(ticks):
            t_state, pose, vel = plant.observe()
            visible = np.ones(n_ours, bool)
            obstacles = None
            if avoid:
                opp = opp0 + opp_vel * (t / 1e9)
                obstacles = build_obstacles(cfg, geometry, -1, rules, pose, vel, visible, opp,
                                            opp_vel)
            tic = time.perf_counter()
            out = planner.tick(t, t_state, pose, vel, visible, goals, rules, obstacles)
            times.append(time.perf_counter() - tic)
            detours += int(np.sum(out.detour))
            calls += out.candidates
            held += int(np.sum(out.held))
            if label == "avoid":
                problems.append(_tick_problems(planner, cfg, goal_pose))
            plant.send(t, out.body)
            t += tick_ns
            plant.run_until(t)
        med = float(np.median(times)) * 1e6
        result[f"{label}_tick_us_median"] = med
        result[f"{label}_tick_us_p95"] = float(np.percentile(times, 95)) * 1e6
        result[f"{label}_plans_kept_frac"] = held / (ticks * n_ours)
        if label == "avoid":
            raw = [_raw_ruckig_s(p) for p in problems]
            result["raw_ruckig_tick_us_median"] = float(np.median(raw)) * 1e6
            result["detour_robot_ticks"] = detours
            result["candidates_per_tick_mean"] = calls / ticks
    result["avoid_over_free"] = result["avoid_tick_us_median"] / result["free_tick_us_median"]
    result["free_over_raw_ruckig"] = (result["free_tick_us_median"]
                                      / result["raw_ruckig_tick_us_median"])
    result["avoid_over_raw_ruckig"] = (result["avoid_tick_us_median"]
                                       / result["raw_ruckig_tick_us_median"])
    result["avoid_p95_over_median"] = (result["avoid_tick_us_p95"]
                                       / result["avoid_tick_us_median"])
    result["goal_1ms_per_tick_met"] = result["avoid_tick_us_median"] <= 1000.0
    result["goal_10x_raw_ruckig_met"] = result["avoid_over_raw_ruckig"] <= 10.0
    result["goal_p95_le_2x_median_met"] = result["avoid_p95_over_median"] <= 2.0
    return result


def _tick_problems(planner: MotionPlanner, cfg: PlannerConfig, goal_pose):
    """The direct x–y and θ Ruckig inputs of the tick just planned, from its reference start."""
    ref = planner.last_start
    lim = cfg.limits
    p0, v0, a0 = ref
    disp = goal_pose[:, :2] - p0[:, :2]
    ax = split_limits(disp, v0[:, :2], a0[:, :2], planner.speed_max_mps, lim.max_accel_mps2,
                      lim.max_brake_mps2, lim.max_jerk_mps3)
    tgt = unwrap_target(p0[:, 2], goal_pose[:, 2])
    out = []
    for i in range(len(p0)):
        xy = (p0[i, :2].tolist(), ax.v0[i].tolist(), ax.a0[i].tolist(),
              goal_pose[i, :2].tolist(), ax.vmax[i].tolist(), ax.amax[i].tolist(),
              ax.amin[i].tolist(), ax.jmax[i].tolist())
        th = ([p0[i, 2]], [v0[i, 2]], [a0[i, 2]], [tgt[i]], [lim.max_omega_radps],
              [lim.max_alpha_radps2], [-lim.max_alpha_radps2], [lim.max_angular_jerk_radps3])
        out.append((xy, th))
    return out
