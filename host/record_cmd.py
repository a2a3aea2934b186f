"""``smallsize record OUT.mcap`` and the ``--record FILE`` option of ``match``, ``sim run`` and
``sim serve``: bus traffic into an MCAP recording (``core.mcap_log``, docs/recording.md).

In-process recording (``--record``) stamps messages on the process's own clock: the simulation
clock in lock-step (``match``, ``sim run``), the served simulator's clock in ``sim serve``. The
``record`` command joins the bus like any part process and stamps on this machine's monotonic
clock.
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:   # the parser is built without importing the bus or mcap
    from core.bus import Bus
    from core.clock import Clock
    from core.mcap_log import Recorder, RecorderStats
    from host.config import StackConfig


def recorder_for(path: str | Path, cfg: StackConfig, clock: Clock, clock_name: str,
                 command: str, **metadata: str) -> Recorder:
    """A recorder of the field's and both teams' topics, with what produced it as metadata."""
    from core.keys import TeamKeys
    from core.mcap_log import Recorder, bus_topics
    from host.process import stack_keys

    field_keys, team_keys = stack_keys(cfg)
    other = "yellow" if team_keys.team == "blue" else "blue"
    topics = bus_topics(field_keys, [team_keys, TeamKeys(other)])
    return Recorder(path, topics, clock, frames=True, metadata={
        "command": command, "clock": clock_name, "field_prefix": field_keys.prefix,
        "team": team_keys.team, "team_prefix": team_keys.prefix, **metadata})


@contextlib.contextmanager
def recording(path: str | Path | None, bus: Bus, cfg: StackConfig, clock: Clock,
              clock_name: str, command: str, **metadata: str) -> Iterator[Recorder | None]:
    """Record ``bus`` into ``path`` for the block (nothing when ``path`` is None); the file is
    finished however the block ends, and a summary line goes to stderr."""
    from host.process import say

    if path is None:
        yield None
        return
    recorder = recorder_for(path, cfg, clock, clock_name, command, **metadata)
    recorder.attach(bus)
    try:
        yield recorder
    finally:
        stats = recorder.close()
        say(command, f"recorded {summary(stats)} into {path}")


def summary(stats: RecorderStats) -> str:
    topics = ", ".join(f"{k} {v}" for k, v in sorted(stats.by_topic.items()))
    extra = ""
    if stats.dropped or stats.undecodable:
        extra = f"; {stats.dropped} dropped (writer behind), {stats.undecodable} undecodable"
    return f"{stats.messages} messages in {stats.chunks} chunks ({topics}){extra}"


def run_record(args: argparse.Namespace) -> int:
    """Join the bus as a part process and record everything until SIGINT/SIGTERM/--duration."""
    from core.bus import Bus, part_config
    from core.clock import MonotonicClock
    from host.config import load_stack
    from host.process import StopFlag, say, stack_keys

    cfg = load_stack(args.config, args.overrides)
    stack_keys(cfg)
    bus_cfg = part_config(cfg.bus)
    clock = MonotonicClock()
    with StopFlag(args.duration) as stop, Bus(bus_cfg, identity="operator") as bus:
        recorder = recorder_for(args.out, cfg, clock, "monotonic", "record")
        try:
            recorder.attach(bus)
            say("record", f"everything on the bus into {args.out}; bus {bus_cfg.mode}, "
                          f"listen {', '.join(bus_cfg.listen) or '-'}, connect "
                          f"{', '.join(bus_cfg.connect) or '-'}")
            while not stop.wait(0.2):
                pass
        finally:
            stats = recorder.close()
    say("record", f"stopped ({stop.signal_name or 'duration'}): {summary(stats)} in {args.out}")
    return 0


def add_parser(sub: argparse._SubParsersAction, common) -> None:
    """The ``record`` command (the module imports nothing heavy until it runs)."""
    p = sub.add_parser("record", help="bus traffic into an MCAP recording (Foxglove reads it)")
    common(p)
    p.add_argument("out", metavar="OUT.mcap", help="the recording to write")
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="stop after this long (default: run until Ctrl-C or SIGTERM)")
    p.set_defaults(func=run_record)
