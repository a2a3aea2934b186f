"""``smallsize bench NAME``: runs one stage's benchmark and prints ONE JSON object on stdout.

Each stage owns its benchmark as ``{stage}.bench.run(...) -> dict``, imported only when asked for.
``--quick`` passes ``quick=True`` to a ``run`` that takes it, else the smaller arguments below; a
``run`` that takes ``robot`` gets the configured ``RobotConfig`` (``--config`` / ``--set``).
Progress and notes go to stderr; stdout carries only the JSON.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json

from host.config import load_stack

MODULES = {"control": "control.bench", "sim": "sim.bench", "planner": "planner.bench",
           "radio": "radio.bench", "record": "host.record_bench", "ui": "ui.bench",
           "vision": "host.vision_bench", "loop": "host.loop_bench"}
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
    result = run(**kwargs)
    print(json.dumps(result) if args.json else json.dumps(result, indent=2), flush=True)
    return 0
