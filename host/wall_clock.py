"""``sim serve --wall-clock``: the served simulator's messages stamped on this machine's clock.

Tracker, planner and radio processes run on the monotonic clock (as on a real field) and refuse
states and commands stamped far from it; a served simulator's own clock starts at 0 and falls
behind the wall whenever the pacer gives up lag. ``WallStampedBus`` stands between the ``SimNode``
and its bus: every message it publishes leaves with each instant ``t`` mapped to
``wall_now − (sim_now − t) / speed``, keeping the message's age in sim time (a detection still
arrives its simulated vision delay after its capture). Raw bytes (telemetry, whose robot time is
the firmware's own) pass unchanged.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from core.bus import Qos
from core.clock import Clock
from core.msgs import restamp


class WallStampedBus:
    """A bus whose ``publish`` re-stamps messages from sim time onto ``clock``; everything
    else is the wrapped bus's. ``sim_now`` and ``speed`` are read at each publish."""

    def __init__(self, bus: Any, clock: Clock, sim_now: Callable[[], int],
                 speed: Callable[[], float]) -> None:
        self._bus = bus
        self._clock = clock
        self._sim_now = sim_now
        self._speed = speed

    def publish(self, key: str, msg: Any, qos: Qos | None = None) -> None:
        wall = self._clock.now_ns()
        sim = self._sim_now()
        speed = self._speed() or 1.0
        self._bus.publish(key, restamp(msg, lambda t: wall - round((sim - t) / speed)), qos)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)
