"""Radio link settings (defaults live here once)."""

from __future__ import annotations

from core.config import Section


class RadioConfig(Section, kw_only=True):
    """How the radio node turns commands into wheel packets."""

    rate_hz: float = 100.0
    command_timeout_s: float = 0.1
    key_hex: str = ""
    key_env: str = "SMALLSIZE_{TEAM}_KEY"
    loss_window_s: float = 1.0
