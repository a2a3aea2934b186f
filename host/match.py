"""``smallsize match``: the match host process on the embedded simulator.

Our team's robots start on our half and are sent to a formation; the other team stands on its half
(its robots receive no packets, so their firmware watchdogs keep them braked). The run prints where
each robot ended up against its goal.
"""

from __future__ import annotations

import argparse
import math
import sys

from core.bus import Bus, host_config
from core.config import ConfigError
from core.geometry import FieldGeometry, angle_diff, field
from core.keys import TeamKeys
from core.msgs import MotionGoal, PoseGoal
from host.config import StackConfig, load_stack
from host.loop_status import watch_embedded
from host.process import StopFlag
from host.record_cmd import recording
from host.runtime import Task
from host.sim_cmd import run_controlled
from host.stack import build_embedded
from host.ui_cmd import UiProcess
from planner.referee import RefereeReceiver

NS_PER_S = 1_000_000_000
ARRIVED_M = 0.02
ARRIVED_DEG = 2.0
UI_PACE_NS = 5_000_000   # with the UI, sim control is answered (and pacing checked) this often


def line_up(geometry: FieldGeometry, n: int, side: int, x_frac: float) -> list[tuple[float, float]]:
    """``n`` positions in a line across the field at ``x_frac`` of our half (side −1 or +1)."""
    x = side * x_frac * geometry.half_length_m
    span = geometry.width_m * 0.7
    return [(x, -span / 2 + span * (k + 0.5) / n) for k in range(n)]


def formation(geometry: FieldGeometry, n: int, side: int) -> list[tuple[float, float, float]]:
    """Goals: a keeper on the goal line centre, the rest in a wedge facing the opponent."""
    out = [(side * (geometry.half_length_m - 0.25), 0.0, 0.0 if side < 0 else math.pi)]
    rest = n - 1
    for k in range(rest):
        row, col = divmod(k, 3)
        x = side * (geometry.half_length_m * 0.55 - 0.6 * row)
        y = (col - 1) * geometry.width_m * 0.22
        out.append((x, y, 0.0 if side < 0 else math.pi))
    return out[:n]


def run_match(args: argparse.Namespace) -> int:
    cfg: StackConfig = load_stack(args.config, args.overrides)
    geometry = field(cfg.field.division)
    team = cfg.team.color
    other = "yellow" if team == "blue" else "blue"
    ours = list(cfg.team.robot_ids)
    if len(ours) > geometry.max_robots_per_team:
        raise ConfigError(f"team.robot_ids: {len(ours)} robots, division {geometry.division} "
                          f"allows {geometry.max_robots_per_team}")
    side = -1
    start = line_up(geometry, len(ours), side, 0.15)
    opp = line_up(geometry, len(ours), -side, 0.4)
    spawns = [(team, rid, x, y, 0.0) for rid, (x, y) in zip(ours, start, strict=True)]
    spawns += [(other, rid, x, y, math.pi) for rid, (x, y) in zip(ours, opp, strict=True)]
    goals = dict(zip(ours, formation(geometry, len(ours), side), strict=True))
    keys = TeamKeys(team, cfg.team.prefix)
    holder = []

    def send_goals(t_ns: int) -> None:
        if holder:
            return
        holder.append(t_ns)
        for rid, (x, y, th) in goals.items():
            emb.bus.publish(keys.goal(rid), MotionGoal(
                t_ns=t_ns, robot_id=rid, target=PoseGoal(x_m=x, y_m=y, theta_rad=th)))

    step_ns = round(cfg.sim.physics.dt_s * NS_PER_S)
    bus = Bus(host_config(cfg.bus), identity="host")
    referee: list[RefereeReceiver] = []
    emb = build_embedded(cfg, spawns, bus=bus,
                         extra_tasks=[Task("goals", 100 * step_ns, send_goals),
                                      Task("referee", step_ns, lambda t: referee and
                                           referee[0].poll())])
    status = watch_embedded(emb)
    if cfg.referee.listen:
        try:
            referee.append(RefereeReceiver.listen(cfg.referee.listen, bus, emb.field_keys,
                                                  emb.clock.now_ns))
        except Exception:
            bus.close()
            raise
    duration_s = args.duration if args.duration is not None else math.inf
    realtime = args.realtime or args.duration is None
    print(f"smallsize match: division {geometry.division}, {len(ours)} {team} robots vs "
          f"{len(ours)} {other} on the embedded simulator, bus on {', '.join(bus.config.listen)}, "
          f"{'real time' if realtime else 'as fast as possible'}, "
          f"{'until Ctrl-C' if math.isinf(duration_s) else f'{duration_s:g} s'}")
    end_ns = round(duration_s * NS_PER_S) if math.isfinite(duration_s) else 2**62
    try:
        with recording(args.record, bus, cfg, emb.clock, "sim", "match"):
            if args.headless:
                emb.loop.run(end_ns, speed=1.0 if realtime else 0.0)
            else:   # with the UI: the sim's control queryable pauses, steps, resets the loop;
                # its referee panel drives an internal referee unless a game controller does
                with StopFlag() as stop, UiProcess(args, bus.config, "match",
                                                   internal_referee=not cfg.referee.listen):
                    run_controlled(emb.sim, 1.0 if realtime else 0.0,
                                   lambda: stop() or emb.clock.now_ns() >= end_ns,
                                   emb.loop.step, pace_ns=UI_PACE_NS)
    except KeyboardInterrupt:
        print("smallsize match: stopped", file=sys.stderr)
    finally:
        status.close()
        for receiver in referee:
            receiver.close()
        emb.bus.close()
    truth = emb.world.truth()
    return report(truth, team, goals, emb.clock.now_ns() / NS_PER_S)


def report(truth, team: str, goals: dict, t_s: float) -> int:
    """Print each robot's end pose against its goal; 0 when all arrived."""
    print(f"after {t_s:.1f} s simulated:")
    print(f"{'robot':>8} {'goal (m, deg)':>24} {'final (m, deg)':>24} {'error':>16}")
    arrived = 0
    for r in truth.robots:
        if r.team != team or r.robot_id not in goals:
            continue
        gx, gy, gth = goals[r.robot_id]
        err = math.hypot(r.x_m - gx, r.y_m - gy)
        err_deg = abs(math.degrees(angle_diff(r.theta_rad, gth)))
        ok = err <= ARRIVED_M and err_deg <= ARRIVED_DEG
        arrived += ok
        print(f"{team:>5} {r.robot_id:>2} ({gx:6.2f}, {gy:6.2f}, {math.degrees(gth):6.1f}) "
              f"({r.x_m:6.2f}, {r.y_m:6.2f}, {math.degrees(r.theta_rad):6.1f}) "
              f"{err * 1000:7.1f} mm {err_deg:5.1f}° {'arrived' if ok else 'NOT THERE'}")
    print(f"{arrived}/{len(goals)} robots reached their goals within {ARRIVED_M * 100:.0f} cm "
          f"and {ARRIVED_DEG:g}°; robot contacts: {truth.collisions}")
    return 0 if arrived == len(goals) else 1
