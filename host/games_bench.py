"""``smallsize bench games``: whole 2-minute games over as many seeds as asked, and their verdict.

The suite plays three self-play seeds and one game against a team standing still
(tests/test_match_game.py); this command plays the same games over more seeds, so that the
issue's game goals can be checked beyond the seeds CI sees:

- self-play (blue against yellow, our stack on both sides): both teams score over the seeds and
  neither side wins every seed;
- against a team standing still in its kick-off formation: we win by 5 goals or more;
- every game clean: none of the internal referee's foul counts (``FOULS``), and no robot off the
  field by the sim's truth (``left_field`` of ``host.match_game.play_game``).

Each game runs in a process of its own on a loopback port of its own, as many at once as there
are cores (a game is single-threaded), on the detections path as fast as possible, with the
suite's profile (``TEST_PROFILE``: the planner and radio at 50 Hz and one camera over the field,
which halves a simulated second's cost and leaves the play the same). ``--set`` / ``--config``
items apply on top. Games are deterministic: a seed gives the same game on any run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from core.bus import free_tcp_port
from core.errors import UserError

REPO = Path(__file__).resolve().parent.parent
#: The suite's game profile (tests/test_match_game.py plays with it too).
TEST_PROFILE = ("planner.tick_hz=50", "radio.rate_hz=50", "sim_camera.grid=[1,1]")
#: The referee's counts that must stay 0 in a clean game.
FOULS = ("double_touch", "attacker_touch_in_defense_area", "defender_touch_in_defense_area",
         "defense_area_entries", "off_field")
GAME_S = 120.0
#: The margin over a team standing still that the issue asks for, in goals.
STAND_STILL_MARGIN = 5
#: One game in a process: its ``play_game`` report and the game's CPU time (the process's, from
#: the first step to the last, start-up left out) as one JSON line on stdout.
_PLAY = ("import json, sys, time\n"
         "from host.config import load_stack\n"
         "from host.match_game import play_game\n"
         "a = json.loads(sys.argv[1])\n"
         "cfg = load_stack(a['config'], a['overrides'])\n"
         "t0 = time.process_time()\n"
         "report = play_game(cfg, a['playing'], a['duration_s'], a['seed'])\n"
         "print(json.dumps({**report, 'cpu_s': round(time.process_time() - t0, 2)}))\n")

Game = tuple[tuple[str, ...], int]


class GamesError(UserError):
    """A game process failed or overran: which game, and the end of its error output."""


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0-9"``, ``"3,5,8"`` or a mix (``"0-2,7"``) as sorted distinct seeds."""
    seeds: set[int] = set()
    try:
        if not text.isascii():
            raise ValueError
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            a, b = int(lo), int(hi) if hi else int(lo)
            if a < 0 or b < a or b - a >= 1000:
                raise ValueError
            seeds.update(range(a, b + 1))
    except ValueError:
        raise UserError(f"--seeds: {text!r} is not a list of seeds such as 0-9 or 3,5,8") \
            from None
    return tuple(sorted(seeds))


def play_games(wanted: Sequence[Game], logs: Path, config: Sequence[str] = (),
               overrides: Sequence[str] = (), duration_s: float = GAME_S,
               timeout_s: float = 2400.0, progress=None) -> dict[Game, dict]:
    """Play every (teams playing, seed) of ``wanted``, each in a process on a port of its own,
    as many at once as there are cores; every process is killed on the way out, whatever
    happened. ``progress(game, report)`` is told of each game as it ends."""
    cores = len(os.sched_getaffinity(0))
    pending, running, out = list(wanted), {}, {}
    deadline = time.monotonic() + timeout_s
    try:
        while pending or running:
            while pending and len(running) < cores:
                playing, seed = key = pending.pop(0)
                args = {"config": list(config), "duration_s": duration_s, "seed": seed,
                        "overrides": [f'bus.listen=["tcp/127.0.0.1:{free_tcp_port()}"]',
                                      *TEST_PROFILE, *overrides], "playing": list(playing)}
                log = logs / f"{'+'.join(playing)}-{seed}"
                with log.with_suffix(".out").open("w") as o, \
                        log.with_suffix(".err").open("w") as e:
                    running[key] = (subprocess.Popen([sys.executable, "-c", _PLAY,
                                                      json.dumps(args)], cwd=REPO, stdout=o,
                                                     stderr=e), log)
            for key, (proc, log) in list(running.items()):
                if proc.poll() is None:
                    continue
                del running[key]
                if proc.returncode != 0:
                    err = log.with_suffix(".err").read_text().strip().splitlines()[-3:]
                    raise GamesError(f"game {'+'.join(key[0])} seed {key[1]} exited "
                                     f"{proc.returncode}: {' | '.join(err)}")
                out[key] = json.loads(log.with_suffix(".out").read_text().splitlines()[-1])
                if progress is not None:
                    progress(key, out[key])
            if time.monotonic() > deadline:
                raise GamesError(f"games not over after {timeout_s:.0f} s: {sorted(running)}")
            time.sleep(0.2)
    finally:
        for proc, _ in running.values():
            proc.kill()
            proc.wait()
    return out


def fouls(report: dict) -> dict[str, int]:
    """The nonzero foul counts of one game's report."""
    return {k: report["counts"][k] for k in FOULS if report["counts"].get(k)}


def winner(report: dict) -> str:
    score = report["score"]
    return ("blue" if score["blue"] > score["yellow"] else
            "yellow" if score["yellow"] > score["blue"] else "draw")


def verdict(self_play: Sequence[dict], stand_still: Sequence[dict]) -> dict:
    """The issue's game goals over these games (see the module doc)."""
    goals = {t: sum(r["score"][t] for r in self_play) for t in ("blue", "yellow")}
    winners = {winner(r) for r in self_play}
    margins = [r["score"]["blue"] - r["score"]["yellow"] for r in stand_still]
    unclean = [{"playing": r["playing"], "seed": r["seed"], "fouls": fouls(r),
                "left_field": r["left_field"]}
               for r in (*self_play, *stand_still) if fouls(r) or r["left_field"]]
    out = {"self_play_goals": goals,
           "self_play_winners": sorted(winners),
           "both_score": bool(self_play) and goals["blue"] > 0 and goals["yellow"] > 0,
           "neither_wins_every_seed": bool(self_play) and winners not in ({"blue"}, {"yellow"}),
           "stand_still_margins": margins,
           "stand_still_margin_met": bool(stand_still)
           and min(margins) >= STAND_STILL_MARGIN,
           "unclean_games": unclean, "clean": not unclean}
    out["goals_met"] = all(out[k] for k in ("both_score", "neither_wins_every_seed",
                                            "stand_still_margin_met", "clean"))
    return out


def run(seeds: Sequence[int] = tuple(range(6)), quick: bool = False,
        config: Sequence[str] = (), overrides: Sequence[str] = ()) -> dict:
    """Self-play and stand-still games over ``seeds`` (``quick``: seed 0, 5 s games)."""
    duration_s = 5.0 if quick else GAME_S
    seeds = (0,) if quick else tuple(seeds)
    wanted = [*((("blue", "yellow"), s) for s in seeds), *((("blue",), s) for s in seeds)]

    def progress(key: Game, report: dict) -> None:
        print(f"bench games: seed {key[1]}, {'+'.join(key[0])} playing: "
              f"{report['score']['blue']}:{report['score']['yellow']}, {report['counts']}, "
              f"{report['cpu_s']} s CPU", file=sys.stderr, flush=True)

    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="smallsize-bench-games-") as tmp:
        played = play_games(wanted, Path(tmp), config, overrides, duration_s, progress=progress)
    self_play = [played[(("blue", "yellow"), s)] for s in seeds]
    stand_still = [played[(("blue",), s)] for s in seeds]

    def row(r: dict) -> dict:
        return {"seed": r["seed"], "score": r["score"], "fouls": fouls(r),
                "left_field": r["left_field"], "counts": r["counts"], "cpu_s": r["cpu_s"]}
    return {"bench": "games", "duration_s": duration_s, "seeds": list(seeds),
            "profile": list(TEST_PROFILE), "overrides": list(overrides),
            "self_play": [row(r) for r in self_play],
            "stand_still": [row(r) for r in stand_still],
            "wall_s": round(time.monotonic() - t0, 1),
            "cpu_s_per_simulated_s": round(sum(r["cpu_s"] for r in played.values())
                                           / (duration_s * len(played)), 2),
            **verdict(self_play, stand_still)}
