"""What every part process (``smallsize radio``, ``bridge``, ``router``, ``sim serve``) shares:
stopping cleanly on SIGINT / SIGTERM or after ``--duration``, and checked keys from the config."""

from __future__ import annotations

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
        if duration_s is not None and not duration_s > 0:
            raise ConfigError(f"--duration: must be > 0 seconds, got {duration_s}")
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


def stack_keys(cfg: StackConfig) -> tuple[FieldKeys, TeamKeys]:
    """The field's and our team's key builders; a bad prefix is a ConfigError naming it."""
    try:
        field_keys = FieldKeys(cfg.field.prefix)
    except ValueError as exc:
        raise ConfigError(f"field.prefix: {exc}") from None
    try:
        team_keys = TeamKeys(cfg.team.color, cfg.team.prefix)
    except ValueError as exc:
        raise ConfigError(f"team.prefix: {exc}") from None
    return field_keys, team_keys


def say(name: str, text: str) -> None:
    """One status line on stderr (stdout stays for machine-readable output)."""
    print(f"smallsize {name}: {text}", file=sys.stderr, flush=True)


def bus_line(cfg: BusConfig) -> str:
    """How a process joined the bus (mode and endpoints), for its start-up line."""
    return (f"{cfg.mode}, listen {', '.join(cfg.listen) or '-'}, "
            f"connect {', '.join(cfg.connect) or '-'}")
