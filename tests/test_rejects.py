"""core.rejects: every reject counted, each reason logged at most once per interval."""

from __future__ import annotations

import logging
import threading

from core.rejects import MAX_DETAIL_CHARS, Rejects


def test_counts_every_reject_and_logs_each_reason_once_per_interval(caplog):
    now = [0.0]
    rejects = Rejects("smallsize.test", every_s=5.0, clock=lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="smallsize.test"):
        for _ in range(1000):
            rejects("key", "smallsize/blue/radio/wheels/²")
        rejects("payload", "x" * 10_000)
        rejects("terminal", "\x1b[2J\n")             # escapes never reach the terminal raw
        now[0] = 5.0
        rejects("key", "smallsize/blue/radio/wheels/٣")
    assert rejects.counts == {"key": 1001, "payload": 1, "terminal": 1}
    assert rejects.total == 1003
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 4                         # 1003 rejects, four lines
    assert lines[0].startswith("smallsize.test: rejected (key)") and "wheels/²" in lines[0]
    assert len(lines[1]) < MAX_DETAIL_CHARS + 80   # a huge payload does not make a huge line
    assert "\x1b" not in lines[2] and "\n" not in lines[2] and "\\x1b" in lines[2]
    assert "+999 more" in lines[3]
    assert rejects.last_error.endswith("٣")


def test_safe_from_many_threads():
    rejects = Rejects("smallsize.test")
    threads = [threading.Thread(target=lambda: [rejects("r") for _ in range(2000)])
               for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert rejects.counts["r"] == 16_000
