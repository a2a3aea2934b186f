"""A/B check of the tracker against an earlier revision of ``vision/tracker.py`` (not a test:
run it by hand when the tracker's arithmetic changes; docs/vision.md "Tracker speed").

    .venv/bin/python tests/tracker_ab.py [REV] [--game-s S] [--frames N] [--repeat K]

Records every call into the tracker (``queue_frame``, ``queue_command``, ``process``, ``world``)
in the loop bench's in-process chain at 780x580 (11 commanded robots of 22, one camera) and in
a blue-vs-yellow game (both teams' trackers, four cameras, out-of-order frames), replays them
through the tracker of ``REV`` (default ``main``, loaded from ``git show``) and the one of the
working tree in one process, and prints the largest difference over every ``world`` answer and
every head state (means and covariances) after every ``process``, whether the counts agree,
and each one's thread CPU per frame (median of ``--repeat`` replays).
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

import vision.tracker as current  # noqa: E402


def record(run) -> list[tuple[int, str, tuple]]:
    """Every tracker call made while ``run()`` runs: (tracker number, method, arguments)."""
    log: list[tuple[int, str, tuple]] = []
    ids: dict[int, int] = {}
    saved = {n: getattr(current.Tracker, n)
             for n in ("queue_frame", "queue_command", "process", "world")}

    def wrap(name, f):
        def call(self, *args):
            log.append((ids.setdefault(id(self), len(ids)), name, args))
            return f(self, *args)
        return call

    for name, f in saved.items():
        setattr(current.Tracker, name, wrap(name, f))
    try:
        run()
    finally:
        for name, f in saved.items():
            setattr(current.Tracker, name, f)
    return log


def bench_chain(frames: int) -> None:
    from host import loop_bench

    camera, period, scene, render = loop_bench._scene(780, 580, 0)
    loop_bench.bench_in_process(camera, period, scene, render, frames, 10)


def game(duration_s: float) -> None:
    from support import free_port

    from host.config import load_stack
    from host.match_game import play_game

    cfg = load_stack([], [f'bus.listen=["tcp/127.0.0.1:{free_port()}"]',
                          "planner.tick_hz=50", "radio.rate_hz=50"])
    play_game(cfg, ("blue", "yellow"), duration_s, 0)


def old_module(rev: str):
    src = subprocess.run(["git", "show", f"{rev}:vision/tracker.py"], cwd=REPO, check=True,
                         capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp(prefix="tracker-ab-")) / "tracker_old.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("tracker_old", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["tracker_old"] = module
    spec.loader.exec_module(module)
    return module


def replay(module, log):
    trackers = [module.Tracker() for _ in range(1 + max(i for i, _, _ in log))]
    outputs, cpu_ns, frames = [], 0, 0
    for i, name, args in log:
        t0 = time.thread_time_ns()
        answer = getattr(trackers[i], name)(*args)
        cpu_ns += time.thread_time_ns() - t0
        frames += name == "queue_frame"
        if name == "world":
            outputs.append(answer)
        elif name == "process":
            h = trackers[i].head
            outputs.append((list(h.robots.keys), list(h.ball.keys), h.t_ns, h.robots.t_ns.copy(),
                            [h.robots.x.copy(), h.robots.P.copy(), h.ball.x.copy(),
                             h.ball.P.copy()]))
    return outputs, cpu_ns / frames / 1e6, [t.counts for t in trackers]


def largest_difference(a, b) -> float:
    worst = 0.0
    for p, q in zip(a, b, strict=True):
        if isinstance(p, tuple):
            assert p[:3] == q[:3] and (p[3] == q[3]).all(), "different tracks or instants"
            for u, v in zip(p[4], q[4], strict=True):
                if u.size:
                    worst = max(worst, float(np.max(np.abs(u - v))))
            continue
        assert p.t_ns == q.t_ns and [(r.team, r.robot_id) for r in p.robots] == \
            [(r.team, r.robot_id) for r in q.robots] and (p.ball is None) == (q.ball is None)
        pairs = list(zip(p.robots, q.robots, strict=True))
        if p.ball is not None:
            pairs.append((p.ball, q.ball))
        for r, s in pairs:
            for name in r.__struct_fields__:
                value = getattr(r, name)
                if isinstance(value, float):
                    worst = max(worst, abs(value - getattr(s, name)))
    return worst


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("rev", nargs="?", default="main")
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--game-s", type=float, default=6.0)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    old = old_module(args.rev)
    ok = True
    for name, run in (("bench loop chain 780x580", lambda: bench_chain(args.frames)),
                      ("blue-vs-yellow game", lambda: game(args.game_s))):
        log = record(run)
        times = {"old": [], "new": []}
        for _ in range(args.repeat):
            a, t_old, counts_old = replay(old, log)
            b, t_new, counts_new = replay(current, log)
            times["old"].append(t_old)
            times["new"].append(t_new)
        diff = largest_difference(a, b)
        same = counts_old == counts_new
        ok = ok and same and diff <= 1e-9
        t_old, t_new = np.median(times["old"]), np.median(times["new"])
        print(f"{name}: {sum(n == 'queue_frame' for _, n, _ in log)} frames, largest difference "
              f"{diff:.3g}, counts {'equal' if same else 'DIFFER'}; thread CPU per frame "
              f"{args.rev} {t_old:.3f} ms, working tree {t_new:.3f} ms ({t_old / t_new:.1f} x)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
