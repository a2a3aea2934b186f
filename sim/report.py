"""Report folders of scenario runs: ``result.json`` plus PNG plots like the paper's Figs. 5–7."""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from core import msgs
from sim import scenario as sc
from sim.checks import CheckResult, identify_step
from sim.recording import Recording


def _reference_xy(goal) -> np.ndarray | None:
    """Points of a goal's reference path (one point for a pose; None: nothing to draw)."""
    if isinstance(goal, msgs.LineGoal):
        return np.array([[goal.x0_m, goal.y0_m], [goal.x1_m, goal.y1_m]])
    if isinstance(goal, msgs.CircleGoal):
        a = np.linspace(0, 2 * math.pi, 361)
        return np.column_stack([goal.cx_m + goal.radius_m * np.cos(a),
                                goal.cy_m + goal.radius_m * np.sin(a)])
    if isinstance(goal, msgs.WaypointsGoal):
        return np.asarray(goal.points_m)
    if isinstance(goal, msgs.PoseGoal):
        return np.array([[goal.x_m, goal.y_m]])
    return None


def json_numbers(value):
    """``value`` with every non-finite float replaced by None, so the JSON has no bare NaN."""
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, dict):
        return {k: json_numbers(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_numbers(v) for v in value]
    return value


def plot_paths(rec: Recording, path: Path, title: str) -> None:
    """Traced paths (truth) against their references, in millimetres like the paper's figures."""
    fig, ax = plt.subplots(figsize=(6, 6))
    for (team, rid), rows in rec.robots.items():
        s = np.asarray(rows)
        ax.plot(s[:, 0] * 1000, s[:, 1] * 1000, lw=1.2, label=f"{team} {rid} traced")
        for _, order in rec.orders:
            if (order.team, order.id) != (team, rid):
                continue
            ref = _reference_xy(order.target)
            if ref is None:
                continue
            style = "x" if len(ref) == 1 else "--"
            ax.plot(ref[:, 0] * 1000, ref[:, 1] * 1000, style, color="k", lw=0.8,
                    label=f"{team} {rid} {type(order.target).__struct_config__.tag}")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_step(rec: Recording, team: str, robot_id: int, path: Path) -> dict:
    """v_x against time from vision and truth with the identified first-order fit (Fig. 5)."""
    ident = identify_step(rec, team, robot_id)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(ident.truth_t_s - ident.t_step_s, ident.truth_vx_mps, lw=0.8, color="0.6",
            label="truth (1 kHz)")
    ax.plot(ident.vision_t_s - ident.t_step_s, ident.vision_vx_mps, ".", ms=4,
            label="vision (camera rate)")
    t = np.linspace(0, float(ident.truth_t_s[-1] - ident.t_step_s), 400)
    s = np.clip(t - ident.dead_time_vision_s, 0, None)
    fit = ident.gain_vision * ident.command_mps * (1 - np.exp(-s / ident.tau_vision_s))
    ax.plot(t, fit, "k--", lw=1,
            label=f"FOPDT fit: τ = {ident.tau_vision_s * 1000:.0f} ms, "
                  f"L = {ident.dead_time_vision_s * 1000:.0f} ms")
    ax.axhline(ident.command_mps, color="r", lw=0.6, ls=":", label="command")
    ax.set_xlabel("time since command (s)")
    ax.set_ylabel("v_x (m/s)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"step response of {team} {robot_id}; host sees 63 % after "
                 f"{ident.overall_t63_s * 1000:.0f} ms")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return {"tau_vision_s": ident.tau_vision_s, "tau_truth_s": ident.tau_truth_s,
            "dead_time_vision_s": ident.dead_time_vision_s,
            "dead_time_truth_s": ident.dead_time_truth_s, "gain_vision": ident.gain_vision,
            "r2_vision": ident.r2_vision, "overall_t63_s": ident.overall_t63_s}


def write_report(folder: Path, rec: Recording, scenario: sc.Scenario,
                 checks: list[CheckResult], info: dict) -> None:
    """Write ``result.json`` and the plots that fit the scenario's orders into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    plot_paths(rec, folder / "paths.png", scenario.description or scenario.name)
    info = dict(info)
    for c in scenario.checks:
        if isinstance(c, sc.StepResponseCheck):
            info["step_response"] = plot_step(rec, c.team, c.id,
                                              folder / f"step_{c.team}_{c.id}.png")
    text = json.dumps(json_numbers(info), indent=2, allow_nan=False)
    (folder / "result.json").write_text(text + "\n")
