"""What every part process (``smallsize radio``, ``bridge``, ``router``, ``sim serve``) shares:
stopping cleanly on SIGINT / SIGTERM or after ``--duration``, and checked keys from the config."""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from types import FrameType

from core.bus import BusConfig
from core.config import ConfigError
from core.keys import FieldKeys, TeamKeys
from host.config import StackConfig

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopFlag:
    """True once SIGINT or SIGTERM arrived or ``duration_s`` (None: no limit) has passed.

    Use as a context manager in the main thread: it installs the signal handlers on entry and
    restores the previous ones on exit. Calling the flag is cheap enough for every loop turn.
    """

    def __init__(self, duration_s: float | None = None) -> None:
        duration_s = check_duration(duration_s)
        self._event = threading.Event()
        self._deadline = None if duration_s is None else time.monotonic() + duration_s
        self._previous: dict[int, object] = {}
        self.signal_name = ""

    def _handle(self, signum: int, _frame: FrameType | None) -> None:
        self.signal_name = signal.Signals(signum).name
        self._event.set()

    def __enter__(self) -> StopFlag:
        for sig in _SIGNALS:
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def __call__(self) -> bool:
        if self._event.is_set():
            return True
        if self._deadline is not None and time.monotonic() >= self._deadline:
            self._event.set()
        return self._event.is_set()

    def wait(self, timeout_s: float) -> bool:
        """Sleep up to ``timeout_s`` or until stopped; returns whether stopped."""
        if self._deadline is not None:
            timeout_s = max(0.0, min(timeout_s, self._deadline - time.monotonic()))
        self._event.wait(timeout_s)
        return self()


def check_duration(duration_s: float | None, option: str = "--duration") -> float | None:
    """A run length in seconds: None (or infinity) runs until stopped; anything else must be a
    number > 0 (0, negative and NaN are refused)."""
    if duration_s is None or duration_s == math.inf:
        return None
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ConfigError(f"{option}: must be a number of seconds > 0, got {duration_s}")
    return duration_s


def stack_keys(cfg: StackConfig) -> tuple[FieldKeys, TeamKeys]:
    """The field's and our team's key builders (the prefixes were checked when loading)."""
    return FieldKeys(cfg.field.prefix), TeamKeys(cfg.team.color, cfg.team.prefix)


def say(name: str, text: str) -> None:
    """One status line on stderr (stdout stays for machine-readable output)."""
    print(f"smallsize {name}: {text}", file=sys.stderr, flush=True)


def bus_line(cfg: BusConfig) -> str:
    """How a process joined the bus (mode and endpoints), for its start-up line."""
    return (f"{cfg.mode}, listen {', '.join(cfg.listen) or '-'}, "
            f"connect {', '.join(cfg.connect) or '-'}")
