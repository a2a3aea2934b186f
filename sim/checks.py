"""Scenario checks on a Recording: each gives a measured value, its limit and a verdict, and every
figure it measured as a number (``figures``, SI units in the names) beside the text."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from control.sysid import fit_step
from core import msgs
from core.geometry import angle_diff, world_to_robot
from sim import scenario as sc
from sim.recording import Recording


@dataclass(frozen=True)
class CheckResult:
    """One check's verdict: ``value`` against ``limit``, every figure measured, and a text."""

    name: str
    passed: bool
    value: float
    limit: float
    detail: str
    figures: dict[str, float] = field(default_factory=dict)

    def line(self) -> str:
        mark = "PASS" if self.passed else "FAIL"
        return f"{mark}  {self.name}: {self.detail}"


def _last_order(orders, team: str, robot_id: int, kinds: tuple[type, ...]) -> sc.Order | None:
    """The last order to robot (team, id) whose goal (or velocity command) is one of ``kinds``."""
    hits = [o for _, o in orders if (o.team, o.id) == (team, robot_id)
            and isinstance(o.target if o.target is not None else o.message, kinds)]
    return hits[-1] if hits else None


def final_pose(rec: Recording, c: sc.FinalPoseCheck) -> CheckResult:
    _, s = rec.truth_of(c.team, c.id)
    pos_err = math.hypot(s[-1, 0] - c.x_m, s[-1, 1] - c.y_m)
    th_err = abs(math.degrees(angle_diff(s[-1, 2], math.radians(c.theta_deg))))
    ok = pos_err <= c.max_pos_err_m and th_err <= c.max_theta_err_deg
    return CheckResult(f"final_pose {c.team} {c.id}", ok, pos_err, c.max_pos_err_m,
                       f"end error {pos_err * 1000:.1f} mm (≤ {c.max_pos_err_m * 1000:.0f}), "
                       f"{th_err:.2f}° (≤ {c.max_theta_err_deg:g})",
                       {"pos_err_m": pos_err, "max_pos_err_m": c.max_pos_err_m,
                        "theta_err_deg": th_err, "max_theta_err_deg": c.max_theta_err_deg})


def arrival(rec: Recording, c: sc.ArrivalCheck) -> CheckResult:
    order = _last_order(rec.orders, c.team, c.id, (msgs.PoseGoal,))
    if order is None:
        return CheckResult(f"arrival {c.team} {c.id}", False, math.inf, c.max_s,
                           "no pose order for this robot")
    goal = order.target
    t, s = rec.truth_of(c.team, c.id)
    order_t = next(at for at, o in rec.orders if o is order)
    pos_err = np.hypot(s[:, 0] - goal.x_m, s[:, 1] - goal.y_m)
    th_err = np.abs(np.degrees(angle_diff(s[:, 2], goal.theta_rad)))
    inside = (pos_err <= c.max_pos_err_m) & (th_err <= c.max_theta_err_deg) & (t >= order_t)
    # arrival = from when on it stays inside until the end
    outside_after = np.flatnonzero(~inside)
    first = outside_after[-1] + 1 if outside_after.size else 0
    took = float(t[first] - order_t) if first < len(t) else math.inf
    ok = took <= c.max_s
    detail = f"arrived and stayed after {took:.3f} s (≤ {c.max_s:g} s)"
    figures = {"arrived_after_s": took, "max_s": c.max_s}
    if c.max_plan_factor is not None:
        index = next(k for k, (_, o) in enumerate(rec.orders) if o is order)
        planned = rec.planned_s.get(index, math.nan)
        factor = took / planned if planned > 0 else math.inf
        ok = ok and factor <= c.max_plan_factor
        detail += (f"; Ruckig predicted {planned:.3f} s, ratio {factor:.3f} "
                   f"(≤ {c.max_plan_factor:g})")
        figures |= {"planned_s": planned, "plan_factor": factor,
                    "max_plan_factor": c.max_plan_factor}
    return CheckResult(f"arrival {c.team} {c.id}", ok, took, c.max_s, detail, figures)


def no_collisions(rec: Recording, c: sc.NoCollisionCheck) -> CheckResult:
    n = rec.collisions[-1] if rec.collisions else 0
    return CheckResult("no_collisions", n == 0, n, 0, f"{n} robot contacts with robots or walls",
                       {"contacts": n})


def _distance_to_reference(goal: msgs.LineGoal | msgs.CircleGoal, xy: np.ndarray) -> np.ndarray:
    if isinstance(goal, msgs.LineGoal):
        a = np.array([goal.x0_m, goal.y0_m])
        b = np.array([goal.x1_m, goal.y1_m])
        ab = b - a
        u = np.clip(((xy - a) @ ab) / (ab @ ab), 0.0, 1.0)
        return np.linalg.norm(xy - (a + u[:, None] * ab), axis=1)
    centre = np.array([goal.cx_m, goal.cy_m])
    return np.abs(np.linalg.norm(xy - centre, axis=1) - goal.radius_m)


def cross_track(rec: Recording, c: sc.CrossTrackCheck) -> CheckResult:
    order = _last_order(rec.orders, c.team, c.id, (msgs.LineGoal, msgs.CircleGoal))
    if order is None:
        return CheckResult(f"cross_track {c.team} {c.id}", False, math.inf, c.max_rms_m,
                           "no line or circle order for this robot")
    t, s = rec.truth_of(c.team, c.id)
    keep = t >= c.from_s
    d = _distance_to_reference(order.target, s[keep, :2])
    rms = float(np.sqrt(np.mean(d**2))) if d.size else math.inf
    worst = float(d.max()) if d.size else math.inf
    return CheckResult(f"cross_track {c.team} {c.id}", rms <= c.max_rms_m, rms, c.max_rms_m,
                       f"RMS {rms * 1000:.2f} mm (≤ {c.max_rms_m * 1000:.1f}), "
                       f"max {worst * 1000:.2f} mm",
                       {"rms_m": rms, "max_m": worst, "max_rms_m": c.max_rms_m})


@dataclass(frozen=True)
class StepIdentification:
    """τ identified from vision-rate data and from the simulated truth, and the host's view."""

    command_mps: float
    t_step_s: float
    tau_vision_s: float
    dead_time_vision_s: float
    gain_vision: float
    r2_vision: float
    tau_truth_s: float
    dead_time_truth_s: float
    overall_t63_s: float
    vision_t_s: np.ndarray
    vision_vx_mps: np.ndarray
    truth_t_s: np.ndarray
    truth_vx_mps: np.ndarray


def _merge_cameras(det: np.ndarray) -> np.ndarray:
    """One row per capture instant: overlapping cameras' detections averaged (θ via its vector)."""
    tc, inverse, counts = np.unique(det[:, 0], return_inverse=True, return_counts=True)
    mean = np.zeros((len(tc), 5))
    for col in (1, 2, 3):
        mean[:, col] = np.bincount(inverse, det[:, col]) / counts
    mean[:, 0] = tc
    mean[:, 4] = np.arctan2(np.bincount(inverse, np.sin(det[:, 4])),
                            np.bincount(inverse, np.cos(det[:, 4])))
    return mean


def identify_step(rec: Recording, team: str, robot_id: int) -> StepIdentification:
    """Fit FOPDT models to the v_x step seen by vision (camera rate) and in the truth (1 kHz),
    with the same estimator, so the difference is what the camera path costs.

    The vision fit uses the detected positions along the robot's initial heading at their capture
    times (the integrated model, which averages the camera noise); the plotted vision velocity is
    their finite difference, rotated into the robot frame. L + τ of the vision fit is the
    first-order reading of the paper's Fig. 5 (robot and radio, as seen on camera timestamps);
    ``overall_t63_s`` adds the mean detection delay: when the host *receives* evidence of 63 %
    of the final speed.
    """
    order = _last_order(rec.orders, team, robot_id, (msgs.RobotCommand,))
    if order is None:
        raise ValueError(f"step_response: no velocity order for {team} {robot_id}")
    command_mps = order.message.vx_mps
    t_step = next(at for at, o in rec.orders if o is order)
    det = rec.detections_of(team, robot_id)
    if len(det) < 10:
        raise ValueError(f"step_response: only {len(det)} detections of {team} {robot_id}")
    det = _merge_cameras(det)
    tc, ts = det[:, 0], det[:, 1]
    dt = np.diff(tc)
    vxw, vyw = np.diff(det[:, 2]) / dt, np.diff(det[:, 3]) / dt
    th_mid = det[:-1, 4] + angle_diff(det[1:, 4], det[:-1, 4]) / 2
    vx_body, _ = world_to_robot(vxw, vyw, th_mid)
    t_mid = (tc[:-1] + tc[1:]) / 2
    heading = det[0, 4]
    along = (det[:, 2] - det[0, 2]) * np.cos(heading) + (det[:, 3] - det[0, 3]) * np.sin(heading)
    fit_v = fit_step(tc, along, command_mps, "fopdt", t_step, signal="position")
    t, s = rec.truth_of(team, robot_id)
    vx_truth, _ = world_to_robot(s[:, 3], s[:, 4], s[:, 2])
    th0 = s[0, 2]
    along_truth = (s[:, 0] - s[0, 0]) * np.cos(th0) + (s[:, 1] - s[0, 1]) * np.sin(th0)
    fit_t = fit_step(t, along_truth, command_mps, "fopdt", t_step, signal="position")
    t63 = fit_v.dead_time_s + fit_v.time_constant_s + float(np.mean(ts - tc))
    return StepIdentification(command_mps, t_step, fit_v.time_constant_s, fit_v.dead_time_s,
                              fit_v.gain, fit_v.r2, fit_t.time_constant_s, fit_t.dead_time_s,
                              t63, t_mid, vx_body, t, vx_truth)


def step_response(rec: Recording, c: sc.StepResponseCheck) -> CheckResult:
    ident = identify_step(rec, c.team, c.id)
    rel = abs(ident.tau_vision_s - ident.tau_truth_s) / ident.tau_truth_s
    return CheckResult(
        f"step_response {c.team} {c.id}", rel <= c.max_tau_rel_err, rel, c.max_tau_rel_err,
        f"τ from vision {ident.tau_vision_s * 1000:.1f} ms vs truth "
        f"{ident.tau_truth_s * 1000:.1f} ms ({rel * 100:.1f} % ≤ {c.max_tau_rel_err * 100:g} %); "
        f"dead time L {ident.dead_time_vision_s * 1000:.1f} ms, L + τ "
        f"{(ident.dead_time_vision_s + ident.tau_vision_s) * 1000:.0f} ms; the host receives "
        f"63 % after {ident.overall_t63_s * 1000:.0f} ms",
        {"tau_rel_err": rel, "max_tau_rel_err": c.max_tau_rel_err,
         "tau_vision_s": ident.tau_vision_s, "tau_truth_s": ident.tau_truth_s,
         "dead_time_vision_s": ident.dead_time_vision_s,
         "dead_time_truth_s": ident.dead_time_truth_s, "gain_vision": ident.gain_vision,
         "r2_vision": ident.r2_vision, "overall_t63_s": ident.overall_t63_s})


def _command_window(rec: Recording, command: str) -> tuple[float, float] | None:
    """[start, end) of the first period the referee's command was ``command``."""
    for k, (t, name) in enumerate(rec.referee):
        if name == command:
            end = rec.referee[k + 1][0] if k + 1 < len(rec.referee) else math.inf
            return t, end
    return None


def _team_speeds(rec: Recording, team: str) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """(t_s (T,), speed (T, R), ids) of every robot of ``team``."""
    ids = sorted(rid for t, rid in rec.robots if t == team)
    t = np.asarray(rec.t_s)
    speed = np.column_stack([np.hypot(*np.asarray(rec.robots[(team, i)])[:, 3:5].T)
                             for i in ids])
    return t, speed, ids


def _never_sent(name: str, command: str, limit: float) -> CheckResult:
    return CheckResult(name, False, math.inf, limit, f"the scenario never sends {command}")


def halted(rec: Recording, c: sc.HaltCheck) -> CheckResult:
    window = _command_window(rec, "HALT")
    name = f"halted {c.team}"
    if window is None:
        return _never_sent(name, "HALT", c.within_s)
    t, speed, _ = _team_speeds(rec, c.team)
    inside = (t >= window[0]) & (t < window[1])
    moving = inside & (speed.max(axis=1) > c.max_speed_mps)
    last = t[moving].max() - window[0] if moving.any() else 0.0
    return CheckResult(name, last <= c.within_s, last, c.within_s,
                       f"all robots below {c.max_speed_mps} m/s {last:.2f} s after HALT "
                       f"(≤ {c.within_s:g} s)",
                       {"stopped_after_s": float(last), "within_s": c.within_s,
                        "max_speed_mps": c.max_speed_mps})


def stop_rules(rec: Recording, c: sc.StopRulesCheck) -> CheckResult:
    window = _command_window(rec, "STOP")
    name = f"stop_rules {c.team}"
    if window is None:
        return _never_sent(name, "STOP", c.max_speed_mps)
    t, speed, ids = _team_speeds(rec, c.team)
    keep = (t >= window[0] + c.grace_s) & (t < window[1])
    ball = np.asarray(rec.ball)[:, :2]
    dist = np.column_stack([np.hypot(*(np.asarray(rec.robots[(c.team, i)])[:, :2] - ball).T)
                            for i in ids])
    fastest = float(speed[keep].max()) if keep.any() else 0.0
    closest = float(dist[keep].min()) if keep.any() else math.inf
    ok = keep.any() and fastest <= c.max_speed_mps and closest >= c.min_ball_distance_m
    return CheckResult(name, bool(ok), fastest, c.max_speed_mps,
                       f"during STOP (after {c.grace_s:g} s grace) fastest {fastest:.2f} m/s "
                       f"(≤ {c.max_speed_mps:g}), closest to the ball {closest:.3f} m "
                       f"(≥ {c.min_ball_distance_m:g})",
                       {"fastest_mps": fastest, "max_speed_mps": c.max_speed_mps,
                        "closest_to_ball_m": closest,
                        "min_ball_distance_m": c.min_ball_distance_m})


EVALUATORS = {
    sc.HaltCheck: halted,
    sc.StopRulesCheck: stop_rules,
    sc.FinalPoseCheck: final_pose,
    sc.ArrivalCheck: arrival,
    sc.NoCollisionCheck: no_collisions,
    sc.CrossTrackCheck: cross_track,
    sc.StepResponseCheck: step_response,
}


def evaluate(rec: Recording, checks) -> list[CheckResult]:
    """Every check of a scenario on its recording."""
    return [EVALUATORS[type(c)](rec, c) for c in checks]
