"""``smallsize tracker``: the tracker as its own process.

It joins the bus like every part process (``core.bus.part_config``) and ticks ``TrackerNode``
every millisecond on this machine's monotonic clock (as in lock-step, where it runs at each
physics step): the detections of every camera in, the team's WorldState out whenever frames
arrived, until SIGINT, SIGTERM or ``--duration``. The bus is closed however the process ends.
"""

from __future__ import annotations

import argparse

TRACKER_PERIOD_NS = 1_000_000


def run_tracker(args: argparse.Namespace) -> int:
    from core.bus import Bus, part_config
    from core.clock import MonotonicClock
    from host.config import load_stack
    from host.process import StopFlag, bus_line, say, stack_keys
    from host.runtime import freeze_heap, run_paced
    from vision.jit import tracker_kernels
    from vision.node import TrackerNode

    cfg = load_stack(args.config, args.overrides)
    tracker_kernels()   # the compiled kernels (~0.5 s) before the loop: no stall at its first frame
    field_keys, team_keys = stack_keys(cfg)
    clock = MonotonicClock()
    with StopFlag(args.duration) as stop, Bus(part_config(cfg.bus), identity="tracker") as bus:
        node = TrackerNode(bus, team_keys, cfg.tracker, field_keys)
        say("tracker", f"detections {field_keys.detection('*')} → {team_keys.world}; "
                       f"bus {bus_line(bus.config)}")
        freeze_heap()
        stats = run_paced(node.tick, TRACKER_PERIOD_NS, clock, stop)
    rejects = dict(node.rejects.counts)
    say("tracker", f"stopped ({stop.signal_name or 'duration'}): {stats.ticks} ticks, "
                   f"{stats.skipped} late ticks skipped, {node.frames_in} frames, "
                   f"{node.published} world states, rejected {rejects or 'none'}")
    return 0


def add_parser(sub: argparse._SubParsersAction, common) -> None:
    p = sub.add_parser("tracker", help="the tracker as its own process: every camera's "
                                       "detections in, the team's world state out")
    common(p)
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="stop after this long (default: run until Ctrl-C or SIGTERM)")
    p.set_defaults(func=run_tracker)
