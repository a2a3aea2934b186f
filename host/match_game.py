"""``smallsize match`` playing a game on the embedded simulator: our team's complete stack (play
layer included), or both teams' (``--both-teams``), refereed by the internal referee
(``referee.source = "internal"``) or by a game controller (``referee.listen``).

Both teams start in their kick-off formation; a team without a stack stands there (its robots
get no packets). While it runs, our team's loop status line is printed (robots seen, loop rate,
latency, score, referee command; ``host.loop_status``), its last one at the end; then the
scoreboard and the referee's counts (goals, fouls by kind, restarts), with the game's one-line
JSON summary last.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence

from core.bus import Bus, host_config
from core.clock import NS_PER_S
from core.config import ConfigError
from core.geometry import field
from core.msgs import Team
from host.config import StackConfig
from host.loop_status import watch_embedded
from host.match import UI_PACE_NS
from host.match_stack import Match, build_match, game_spawns, other
from host.process import StopFlag, check_duration
from host.record_cmd import recording
from host.runtime import Task, embedded_ready
from host.sim_cmd import run_controlled
from host.ui_cmd import UiProcess
from planner.referee import RefereeReceiver
from sim.referee import GameReferee, config_with_half, off_field

WATCH_NS = 10_000_000    # how often ``play_game`` looks for robots off the field


def internal_referee(cfg: StackConfig, match_robots: dict[Team, list[int]],
                     half_s: float | None) -> GameReferee:
    """The internal referee of a game of ``match_robots``, the half ``half_s`` long (None:
    ``game.half_s``)."""
    rules = cfg.game if half_s is None else config_with_half(cfg.game, half_s)
    return GameReferee(rules, field(cfg.field.division), match_robots, cfg.robot.radius_m,
                       cfg.sim.ball.radius_m)


def run_game(args: argparse.Namespace, cfg: StackConfig) -> int:
    """Play: build the game, run it for ``--duration`` (or until Ctrl-C), print the report."""
    geometry = field(cfg.field.division)
    team = cfg.team.color
    ids = list(cfg.team.robot_ids)
    if len(ids) > geometry.max_robots_per_team:
        raise ConfigError(f"team.robot_ids: {len(ids)} robots, division {geometry.division} "
                          f"allows {geometry.max_robots_per_team}")
    playing: list[Team] = [team, other(team)] if args.both_teams else [team]
    internal = cfg.referee.source == "internal"
    spawns = game_spawns(cfg, geometry, ids)
    duration = check_duration(args.duration)
    referee = (internal_referee(cfg, {t: ids for t in ("blue", "yellow")}, duration)
               if internal else None)
    bus = Bus(host_config(cfg.bus), identity="host")
    receivers: list[RefereeReceiver] = []
    try:
        polls = [] if internal or not cfg.referee.listen else [
            Task("referee in", round(cfg.sim.physics.dt_s * NS_PER_S),
                 lambda t: receivers and receivers[0].poll())]
        match = build_match(cfg, spawns, bus, playing, seed=0, referee=referee,
                            extra_tasks=polls)
        if not internal and cfg.referee.listen:
            receivers.append(RefereeReceiver.listen(cfg.referee.listen, bus, match.field_keys,
                                                    match.clock.now_ns))
    except Exception:
        bus.close()
        raise
    duration_s = duration if duration is not None else math.inf
    realtime = args.realtime or args.duration is None
    who = ("no referee" if referee is None and not receivers else
           "the internal referee" if referee is not None else f"the game controller on "
           f"{cfg.referee.listen}")
    print(f"smallsize match: division {geometry.division}, {len(ids)} blue vs {len(ids)} yellow, "
          f"{' and '.join(playing)} playing, {who}, bus on {', '.join(bus.config.listen)}, "
          f"{'real time' if realtime else 'as fast as possible'}, "
          f"{'until Ctrl-C' if math.isinf(duration_s) else f'{duration_s:g} s'}", flush=True)
    end_ns = round(duration_s * NS_PER_S) if math.isfinite(duration_s) else 2**62
    status = watch_embedded(match)       # our team's loop and the game's score, line by line
    try:
        embedded_ready()
        with recording(args.record, bus, cfg, match.clock, "sim", "match"):
            if args.headless:
                match.loop.run(end_ns, speed=1.0 if realtime else 0.0)
            else:
                with StopFlag() as stop, UiProcess(args, bus.config, "match",
                                                   internal_referee=False, game_referee=internal):
                    run_controlled(match.sim, 1.0 if realtime else 0.0,
                                   lambda: stop() or match.clock.now_ns() >= end_ns,
                                   match.loop.step, pace_ns=UI_PACE_NS)
    except KeyboardInterrupt:
        print("smallsize match: stopped", file=sys.stderr)
    finally:
        status.close()                   # the last status line, what the loop did to its end
        for receiver in receivers:
            receiver.close()
        bus.close()
    print_report(match)
    return 0


def play_game(cfg: StackConfig, playing: Sequence[Team], duration_s: float, seed: int = 0) -> dict:
    """A headless game as fast as possible: ``playing`` teams' stacks, the internal referee,
    ``duration_s`` of simulated time from the kick-off formations; ``game_summary`` of it plus
    ``left_field``: robots the sim's truth (sampled every 10 ms, apart from the referee) showed
    off the field while the ball was in play (the referee's definition, ``sim.referee.off_field``:
    wholly beyond the field lines, the substitution area excepted)."""
    geometry = field(cfg.field.division)
    ids = list(cfg.team.robot_ids)
    referee = internal_referee(cfg, {t: ids for t in ("blue", "yellow")}, duration_s)
    bus = Bus(host_config(cfg.bus), identity="game")
    left: set[tuple[str, int]] = set()
    radius_m, substitution_m = cfg.robot.radius_m, cfg.game.substitution_half_width_m

    def watch(t_ns: int) -> None:
        if not referee.in_play():
            return
        for r in match.world.truth().robots:
            if off_field(r.x_m, r.y_m, geometry, radius_m, substitution_m):
                left.add((r.team, r.robot_id))
    try:
        match = build_match(cfg, game_spawns(cfg, geometry, ids), bus, playing, seed=seed,
                            referee=referee, extra_tasks=[Task("watch", WATCH_NS, watch)])
        match.loop.run(round(duration_s * NS_PER_S))
    finally:
        bus.close()
    return {**game_summary(match), "seed": seed, "left_field": sorted(left)}


def game_summary(match: Match) -> dict:
    """The game in numbers: simulated time, the score and the internal referee's counts."""
    out: dict = {"t_s": round(match.clock.now_ns() / NS_PER_S, 3),
                 "playing": sorted(match.teams)}
    if match.referee is not None:
        report = match.referee.referee.report()
        out["score"] = report["score"]
        out["counts"] = {k: v for k, v in report["counts"].items() if v}
    return out


def print_report(match: Match) -> None:
    """The scoreboard, the referee's counts and events, then the summary as one JSON line."""
    summary = game_summary(match)
    print(f"after {summary['t_s']:.1f} s simulated:")
    if match.referee is not None:
        score = summary["score"]
        print(f"score: blue {score['blue']} : {score['yellow']} yellow")
        for name, n in sorted(summary["counts"].items()):
            print(f"  {name:32} {n}")
    print(json.dumps(summary, sort_keys=True))

