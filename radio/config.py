"""Radio link settings (defaults live here once)."""

from __future__ import annotations

from typing import Annotated

from msgspec import Meta

from core.config import Section

Positive = Annotated[float, Meta(gt=0.0)]


class RadioConfig(Section, kw_only=True):
    """How the radio node turns commands into wheel packets.

    ``rate_hz``: keep-alive packets per second and robot (at most 1 kHz, the firmware's loop).
    ``command_timeout_s``: a robot whose planner command is older than this gets zero.
    ``key_hex`` / ``key_env``: the team key (hex), or the environment variable holding it.
    ``loss_window_s``: the window over which packet loss is measured.
    """

    rate_hz: Annotated[float, Meta(gt=0.0, le=1000.0)] = 100.0
    command_timeout_s: Positive = 0.1
    key_hex: str = ""
    key_env: str = "SMALLSIZE_{TEAM}_KEY"
    loss_window_s: Positive = 1.0
