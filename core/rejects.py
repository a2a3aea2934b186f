"""Counting and rate-limited logging of rejected bus input, for every node's callbacks.

A node that drops a message must say so without letting a flood of junk flood its log: each
reason is counted exactly, and logged at most once per ``every_s`` (with how many were dropped
since the last line). Safe to call from Zenoh's delivery threads.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable

DEFAULT_EVERY_S = 5.0
MAX_DETAIL_CHARS = 160      # a hostile key or payload must not make a log line unbounded


class Rejects:
    """Reject counters of one node or protocol edge (``counts[reason]``, ``last_error``), logged
    on ``logging.getLogger(name)`` with the name in each line."""

    def __init__(self, name: str, every_s: float = DEFAULT_EVERY_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.log = logging.getLogger(name)
        self.every_s = every_s
        self.name = name
        self.counts: Counter[str] = Counter()
        self.last_error = ""
        self._clock = clock
        self._next_s: dict[str, float] = {}
        self._unlogged: Counter[str] = Counter()
        self._lock = threading.Lock()

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def __call__(self, reason: str, detail: str = "") -> None:
        """Count one reject of ``reason``; log it unless this reason was logged recently."""
        now = self._clock()
        with self._lock:
            self.counts[reason] += 1
            self.last_error = detail
            if now < self._next_s.get(reason, -float("inf")):
                self._unlogged[reason] += 1
                return
            self._next_s[reason] = now + self.every_s
            skipped = self._unlogged.pop(reason, 0)
        text = detail if len(detail) <= MAX_DETAIL_CHARS else detail[:MAX_DETAIL_CHARS] + "…"
        more = f" (+{skipped} more since the last report)" if skipped else ""
        self.log.warning("%s: rejected (%s): %r%s", self.name, reason, text, more)
