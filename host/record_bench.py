"""``smallsize bench record``: what recording costs the lock-step loop, and how fast a recording
reads back and replays.

Side by side in one run, alternating: a scenario without and with ``--record`` (medians of the
wall times, their ratio is the overhead); then the recording read and decoded offline (messages
per second) and pushed through the ``Replayer`` as fast as its loop goes (no pacing).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from core.clock import SimClock
from core.keys import FieldKeys


def run(quick: bool = False, scenario: str = "goto_3m") -> dict:
    from core.bus import Bus
    from host.replay_recording_cmd import McapSource, Replayer, topic_selection
    from host.scenario_cmd import run_scenario
    from sim import scenario as sc

    repeats = 1 if quick else 3
    plain, recorded = [], []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        spec = sc.load_scenario(scenario)
        for _ in range(repeats):
            t0 = time.perf_counter()
            run_scenario(spec)
            plain.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            run_scenario(spec, record=path)
            recorded.append(time.perf_counter() - t0)
        size = path.stat().st_size
        t0 = time.perf_counter()
        source = McapSource(path)
        n = sum(1 for _ in source.items())
        read_s = time.perf_counter() - t0
        with Bus() as bus:
            clock = SimClock(0)
            player = Replayer(bus, source, FieldKeys(), clock, topic_selection(None, None),
                              speed=1000.0)
            t0 = time.perf_counter()
            while not player.finished:
                clock.advance(10_000_000)
                player.turn()
            replay_s = time.perf_counter() - t0
        source.close()
    p, r = statistics.median(plain), statistics.median(recorded)
    return {"scenario": scenario, "repeats": repeats, "sim_s": spec.duration_s,
            "wall_plain_s": round(p, 3), "wall_recording_s": round(r, 3),
            "overhead_ratio": round(r / p, 3), "messages": n, "file_bytes": size,
            "read_msgs_per_s": round(n / read_s), "replay_msgs_per_s":
                round(player.published / replay_s), "replay_published": player.published}
