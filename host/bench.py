"""``smallsize bench NAME``: runs one stage's benchmark and prints ONE JSON object on stdout.

Each stage owns its benchmark as ``{stage}.bench.run(...) -> dict``, imported only when asked for.
``--quick`` passes ``quick=True`` to a ``run`` that takes it, else the smaller arguments below; a
``run`` that takes ``robot`` gets the configured ``RobotConfig`` (``--config`` / ``--set``); one
that takes ``overrides`` (games, which play in processes of their own) gets the profiles and
``--set`` items themselves, and ``--seeds``.
Progress and notes go to stderr; stdout carries only the JSON.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json

from core.errors import UserError
from host.config import load_stack
from host.games_bench import parse_seeds

MODULES = {"control": "control.bench", "sim": "sim.bench", "planner": "planner.bench",
           "radio": "radio.bench", "record": "host.record_bench", "ui": "ui.bench",
           "vision": "host.vision_bench", "loop": "host.loop_bench", "games": "host.games_bench"}
#: ``--quick`` arguments for benchmarks whose ``run`` has no ``quick`` parameter.
QUICK_ARGS = {"control": {"repeats": 3, "inner": 20},
              "sim": {"seconds": 1.0, "repeats": 1, "render_frames": 3, "pileup_seconds": 0.02},
              "planner": {"ticks": 20}}


def run_bench(args: argparse.Namespace) -> int:
    cfg = load_stack(args.config, args.overrides)
    run = importlib.import_module(MODULES[args.name]).run
    params = inspect.signature(run).parameters
    kwargs: dict = {}
    if args.quick:
        kwargs = {"quick": True} if "quick" in params else dict(QUICK_ARGS.get(args.name, {}))
    if "robot" in params:
        kwargs["robot"] = cfg.robot
    if "overrides" in params:
        kwargs.update(config=list(args.config or ()), overrides=list(args.overrides or ()))
    if args.seeds is not None:
        if "seeds" not in params:
            raise UserError(f"--seeds: only the games benchmark takes seeds, not {args.name}")
        kwargs["seeds"] = parse_seeds(args.seeds)
    result = run(**kwargs)
    print(json.dumps(result) if args.json else json.dumps(result, indent=2), flush=True)
    return 0
