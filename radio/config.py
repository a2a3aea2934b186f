"""Radio link settings (defaults live here once)."""

from __future__ import annotations

from typing import Annotated

from msgspec import Meta

from core.config import Section

Positive = Annotated[float, Meta(gt=0.0)]


class RadioConfig(Section, kw_only=True):
    """How the radio node turns commands into wheel packets and measures the command latency.

    ``rate_hz``: keep-alive packets per second and robot (at most 1 kHz, the firmware's loop).
    ``command_timeout_s``: zero commands once none arrived for this long (planner gone);
    ``max_command_age_s``: a command whose ``t_ns`` is older than this is never sent.
    ``key_hex`` / ``key_env``: the team key (hex), or the environment variable holding it.
    ``loss_window_s``: the window over which packet loss is measured. Latency (docs/radio.md):
    round-trip brackets of the last ``latency_window_s`` (echoes implying more than
    ``max_round_trip_s`` are ignored), published at ``latency_rate_hz``; the one-way figure is the
    round trip less ``uplink_share_frac`` of it (the telemetry's way back: 0.5 for a symmetric
    radio link, 0 for the embedded simulator, whose telemetry has no delay).
    """

    rate_hz: Annotated[float, Meta(gt=0.0, le=1000.0)] = 100.0
    command_timeout_s: Positive = 0.1
    max_command_age_s: Positive = 0.1
    key_hex: str = ""
    key_env: str = "SMALLSIZE_{TEAM}_KEY"
    loss_window_s: Positive = 1.0
    latency_window_s: Positive = 1.0
    latency_rate_hz: Positive = 10.0
    uplink_share_frac: Annotated[float, Meta(ge=0.0, le=1.0)] = 0.5
    max_round_trip_s: Positive = 0.5
