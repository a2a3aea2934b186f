"""The loop watch on a running lock-step stack: times every task, follows each camera frame to
its wheel packets (``host.loopwatch``), publishes ``LoopStats`` on ``{team}/loop/stats`` and
prints the one-line live status of ``smallsize match``.

``watch_lockstep`` wraps the loop's tasks in place (the nodes are not changed): the tracker's
task learns the capture instants of the detections that reached it from its own queue on
``{field}/vision/detection/*``, and each node's counters tell whether it passed its output on
(the tracker published a world, the planner planned, the radio sent every robot a packet; in a
game the play layer passes the frame on each run, as it decides from the newest world). A
stage's cost samples are its runs that did that work (the detector's runs that detected); the
polls in between that found nothing are not (the tracker runs every step, but what it costs is
what fusing a frame costs). Tasks outside the chain (the sim, goals, the referee, the other
team's stack in a game) count every run.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO

from core.bus import Bus
from core.clock import NS_PER_S
from core.keys import FieldKeys, TeamKeys
from core.msgs import DetectionFrame, GameState, LoopStats, WorldState
from host.loopwatch import CHAIN, LoopWatch, status_line
from host.match_stack import Match
from host.runtime import Lockstep, Task
from host.stack import Embedded
from planner.node import PlannerNode
from planner.play_node import PlayNode
from radio.node import RadioNode
from vision.node import TrackerNode, VisionNode

PUBLISH_NS = NS_PER_S // 2     # stack time between LoopStats
PRINT_S = 1.0                  # wall time between status lines on a terminal
PRINT_PIPE_S = 5.0             # ... and into a pipe or file
MAX_CAPTURE_AGE_NS = NS_PER_S  # older detections are not followed to the radio


class LoopWatcher:
    """What ``watch_lockstep`` installed: the watch, the newest stats, and the status line."""

    def __init__(self, bus: Bus, field_keys: FieldKeys, team_keys: TeamKeys,
                 watch: LoopWatch) -> None:
        self.bus = bus
        self.watch = watch
        self.key = team_keys.loop
        self._world = bus.latest(team_keys.world, WorldState)
        self._world_key = team_keys.world
        self._game = bus.latest(field_keys.referee, GameState)
        self._game_key = field_keys.referee
        self.last: LoopStats | None = None
        self.t0_ns = 0

    def publish(self, t_ns: int) -> None:
        world = self._world.get(self._world_key)
        self.last = self.watch.stats(t_ns, time.monotonic_ns(),
                                     robots_seen=0 if world is None else len(world.robots))
        self.bus.publish(self.key, self.last)

    def line(self, t_ns: int) -> str:
        """The status line at ``t_ns``, its time counted from ``t0_ns``, the loop's start (on a
        real field the stack's clock is the monotonic clock since boot)."""
        return status_line(self.last, self._game.get(self._game_key),
                           (t_ns - self.t0_ns) / NS_PER_S)


def _timed(tick: Callable[[int], None], done: Callable[[int, int], None]) -> Callable[[int], None]:
    def run(t_ns: int) -> None:
        t0 = time.perf_counter_ns()
        tick(t_ns)
        done(t_ns, time.perf_counter_ns() - t0)
    return run


def watch_lockstep(loop: Lockstep, bus: Bus, field_keys: FieldKeys, team_keys: TeamKeys,
                   tracker: TrackerNode, planner: PlannerNode, radio: RadioNode,
                   vision: VisionNode | None = None, play: PlayNode | None = None,
                   tasks: str = "", publish_ns: int = PUBLISH_NS) -> LoopWatcher:
    """Time every task of ``loop`` and follow frames through tracker → [play →] planner → radio
    (the detector's cost carried in with the frame when ``vision`` runs); a task publishing the
    stats every ``publish_ns`` of stack time is appended. ``tasks``: the prefix of the watched
    team's task names (``"blue."`` in a game, where each team has its own); their stages are
    reported by their plain names, every other task by its own name."""
    watch = LoopWatch(CHAIN if play is None else ("tracker", "play", *CHAIN[1:]))
    watcher = LoopWatcher(bus, field_keys, team_keys, watch)
    watcher.t0_ns = loop.clock.now_ns()
    detections = bus.queue(field_keys.detection("*"), DetectionFrame, maxlen=256)
    vision_cost = [0]
    counts = {"vision": 0, "tracker": 0, "radio": 0, "plan": None}

    def on_vision(t_ns: int, cost_ns: int) -> None:
        detected = vision is not None and vision.frames_detected != counts["vision"]
        watch.ran("vision", t_ns, cost_ns, passed=False, idle=not detected)
        if detected:
            counts["vision"] = vision.frames_detected
            vision_cost[0] += cost_ns

    def before_tracker(t_ns: int) -> None:
        # only captures a camera could have made by now (a frame stamped ahead, or a second
        # old, would follow no real frame; the tracker counts such frames itself)
        captures = [f.t_capture_ns for _, f in detections.drain()
                    if t_ns - MAX_CAPTURE_AGE_NS <= f.t_capture_ns <= t_ns]
        if captures:
            watch.frame(max(captures), vision_cost[0])
            vision_cost[0] = 0

    def on_tracker(t_ns: int, cost_ns: int) -> None:
        passed = tracker.published != counts["tracker"]
        counts["tracker"] = tracker.published
        watch.ran("tracker", t_ns, cost_ns, passed, idle=not passed)

    def on_play(t_ns: int, cost_ns: int) -> None:    # it decides from the newest world each run
        watch.ran("play", t_ns, cost_ns)

    def on_planner(t_ns: int, cost_ns: int) -> None:
        passed = planner.last is not None and planner.last is not counts["plan"]
        counts["plan"] = planner.last
        watch.ran("planner", t_ns, cost_ns, passed, idle=not passed)

    def on_radio(t_ns: int, cost_ns: int) -> None:
        passed = radio.packets_sent - counts["radio"] >= len(radio.robot_ids)
        counts["radio"] = radio.packets_sent
        watch.ran("radio", t_ns, cost_ns, passed, idle=not passed)

    hooks = {"vision": on_vision, f"{tasks}tracker": on_tracker, f"{tasks}play": on_play,
             f"{tasks}planner": on_planner, f"{tasks}radio": on_radio}
    for task in loop.tasks:
        done = hooks.get(task.name) or (lambda t, c, name=task.name: watch.ran(name, t, c, False))
        timed = _timed(task.tick, done)
        if task.name == f"{tasks}tracker":
            def tick(t_ns: int, timed: Callable[[int], None] = timed) -> None:
                before_tracker(t_ns)
                timed(t_ns)
            task.tick = tick
        else:
            task.tick = timed
    loop.tasks.append(Task("loopwatch", publish_ns, watcher.publish))
    return watcher


class StatusPrinter:
    """Prints the status line at most every ``PRINT_S`` on a terminal (redrawn in place) or
    ``PRINT_PIPE_S`` into a pipe or file (one line each), and once more on ``close``."""

    def __init__(self, watcher: LoopWatcher, out: TextIO = sys.stdout,
                 every_s: float | None = None) -> None:
        self.watcher = watcher
        self.out = out
        self.tty = out.isatty()
        self.every_s = every_s if every_s is not None else PRINT_S if self.tty else PRINT_PIPE_S
        self._next = time.monotonic() + self.every_s
        self._t_ns: int | None = None

    def __call__(self, t_ns: int) -> None:
        now = time.monotonic()
        self._t_ns = t_ns
        if now < self._next:
            return
        self._next = now + self.every_s
        self._write(t_ns)

    def _write(self, t_ns: int) -> None:
        line = "smallsize match: " + self.watcher.line(t_ns)
        self.out.write("\r\x1b[2K" + line if self.tty else line + "\n")
        self.out.flush()

    def close(self) -> None:
        """The last status (what the loop did up to its end), on a line of its own."""
        if self._t_ns is not None:
            self._write(self._t_ns)
        if self.tty:
            self.out.write("\n")
            self.out.flush()


def watch_embedded(emb: Embedded | Match, out: TextIO = sys.stdout,
                   status_ns: int = 10_000_000) -> StatusPrinter:
    """The loop watch on an embedded stack (``host.stack.Embedded``) or game
    (``host.match_stack.Match``: our team's stack, ``cfg.team.color``), with its status line
    checked every ``status_ns`` of stack time (printed at the printer's wall-clock pace)."""
    if isinstance(emb, Match):
        ours = emb.teams[emb.cfg.team.color]
        watcher = watch_lockstep(emb.loop, emb.bus, emb.field_keys, ours.keys, ours.tracker,
                                 ours.planner, ours.radio, emb.vision, ours.play,
                                 tasks=f"{ours.team}.")
    else:
        watcher = watch_lockstep(emb.loop, emb.bus, emb.field_keys, emb.team_keys, emb.tracker,
                                 emb.planner, emb.radio, emb.vision)
    printer = StatusPrinter(watcher, out)
    emb.loop.tasks.append(Task("status", status_ns, printer))
    return printer
