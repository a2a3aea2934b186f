"""``smallsize match``: the match host process on the embedded simulator.

Our team's robots start on our half and are sent to a formation; the other team stands on its half
(its robots receive no packets, so their firmware watchdogs keep them braked). The run prints where
each robot ended up against its goal. It stops after ``--duration`` of match time, or at Ctrl-C /
SIGTERM, and reports either way. With ``referee.listen`` set, a game controller's packets become
the GameState on the bus.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from contextlib import ExitStack

import msgspec

from core.bus import Bus, host_config
from core.clock import NS_PER_S
from core.geometry import angle_diff, field
from core.msgs import MotionGoal, PoseGoal, SimTruth
from host.config import StackConfig, load_stack
from host.loop_status import watch_embedded
from host.process import StopFlag, check_duration
from host.record_cmd import recording
from host.runtime import Task, embedded_ready
from host.sim_cmd import run_controlled
from host.stack import build_embedded, stack_robots
from host.ui_cmd import UiProcess
from planner.formation import formation
from planner.referee import RefereeReceiver
from sim.formation import lined_up
from sim.realism import load_preset

ARRIVED_M = 0.02
ARRIVED_DEG = 2.0
UI_PACE_NS = 5_000_000   # with the UI, sim control is answered (and pacing checked) this often
#: Lock-step runs without ``--duration`` go on until stopped (this many ns of match time).
FOREVER_NS = 2**62


def referee_overrides(args: argparse.Namespace) -> list[str]:
    """``--referee internal|HOST:PORT`` as the config keys it is sugar for."""
    choice = getattr(args, "referee", None)
    if choice is None:
        return []
    if choice == "internal":
        return ['referee.source="internal"']
    return ['referee.source="game-controller"', f"referee.listen={json.dumps(choice)}"]


def plays(args: argparse.Namespace, cfg: StackConfig) -> bool:
    """Whether the match plays a game (play layer and a referee) rather than driving our robots
    to a formation: with ``--both-teams`` or any referee."""
    return getattr(args, "both_teams", False) or cfg.referee.source == "internal" or bool(
        cfg.referee.listen)


def run_match(args: argparse.Namespace) -> int:
    cfg: StackConfig = load_stack(args.config, [*args.overrides, *referee_overrides(args)])
    duration_s = check_duration(args.duration)
    if getattr(args, "both_teams", False) and not cfg.referee.listen:
        cfg = msgspec.structs.replace(cfg, referee=msgspec.structs.replace(cfg.referee,
                                                                           source="internal"))
    if plays(args, cfg):
        from host.match_game import run_game
        return run_game(args, cfg)
    geometry = field(cfg.field.division)
    team = cfg.team.color
    other = "yellow" if team == "blue" else "blue"
    side = -1 if team == "blue" else 1          # no referee: blue defends −x
    ours = list(cfg.team.robot_ids)
    spawns = lined_up(team, ours, geometry, 0.15) + lined_up(other, ours, geometry, 0.4)
    goals = dict(zip(ours, formation(geometry, len(ours), side), strict=True))
    realism = load_preset(cfg.realism)
    robots = stack_robots(cfg, spawns)
    bus_cfg = host_config(cfg.bus)
    realtime = args.realtime or duration_s is None
    with StopFlag() as stop, Bus(bus_cfg, identity="host") as bus, ExitStack() as owned:
        sent: list[int] = []
        referee: list[RefereeReceiver] = []

        def send_goals(t_ns: int) -> None:
            if sent:
                return
            sent.append(t_ns)
            for rid, (x, y, th) in goals.items():
                bus.publish(emb.team_keys.goal(rid), MotionGoal(
                    t_ns=t_ns, robot_id=rid, target=PoseGoal(x_m=x, y_m=y, theta_rad=th)))

        step_ns = round(cfg.sim.physics.dt_s * NS_PER_S)
        emb = build_embedded(cfg, spawns, bus, robots, realism=realism,
                             extra_tasks=[Task("goals", 100 * step_ns, send_goals),
                                          Task("referee", step_ns,
                                               lambda t: referee and referee[0].poll())])
        if cfg.referee.listen:
            referee.append(RefereeReceiver.listen(cfg.referee.listen, bus, emb.field_keys,
                                                  emb.clock.now_ns))
            owned.callback(referee[0].close)
        owned.callback(watch_embedded(emb).close)    # the status line, its last one at the end
        print(f"smallsize match: division {geometry.division}, {len(ours)} {team} robots vs "
              f"{len(ours)} {other} on the embedded simulator, bus on "
              f"{', '.join(bus.config.listen)}, "
              f"{'real time' if realtime else 'as fast as possible'}, "
              f"{'until Ctrl-C' if duration_s is None else f'{duration_s:g} s'}", flush=True)
        owned.enter_context(recording(args.record, bus, cfg, emb.clock, "sim", "match"))
        end_ns = FOREVER_NS if duration_s is None else round(duration_s * NS_PER_S)
        embedded_ready()
        if args.headless:
            emb.loop.run(end_ns, speed=1.0 if realtime else 0.0, should_stop=stop)
        else:   # with the UI: the sim's control queryable pauses, steps, resets the loop; its
            # referee panel drives an internal referee unless a game controller does
            owned.enter_context(UiProcess(args, bus.config, "match",
                                          internal_referee=not cfg.referee.listen))
            run_controlled(emb.sim, 1.0 if realtime else 0.0,
                           lambda: stop() or emb.clock.now_ns() >= end_ns, emb.loop.step,
                           pace_ns=UI_PACE_NS)
        if stop():
            print(f"smallsize match: stopped ({stop.signal_name or 'interrupted'})",
                  file=sys.stderr)
        truth = emb.world.truth()
    return report(truth, team, goals, emb.clock.now_ns() / NS_PER_S)


def report(truth: SimTruth, team: str, goals: dict, t_s: float) -> int:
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
