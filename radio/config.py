"""Radio link settings (defaults live here once)."""

from __future__ import annotations

from core.config import Section


class RadioConfig(Section, kw_only=True):
    """How the radio node turns commands into wheel packets and measures the command latency.

    ``command_timeout_s``: zero commands once none arrived for this long (planner gone);
    ``max_command_age_s``: a command whose ``t_ns`` is older than this is never sent. Latency
    (docs/radio.md): round-trip brackets of the last ``latency_window_s`` (echoes implying more
    than ``max_round_trip_s`` are ignored), published at ``latency_rate_hz``; the one-way figure
    is the round trip less ``uplink_share_frac`` of it (the telemetry's way back: 0.5 for a
    symmetric radio link, 0 for the embedded simulator, whose telemetry has no delay).
    """

    rate_hz: float = 100.0
    command_timeout_s: float = 0.1
    max_command_age_s: float = 0.1
    key_hex: str = ""
    key_env: str = "SMALLSIZE_{TEAM}_KEY"
    loss_window_s: float = 1.0
    latency_window_s: float = 1.0
    latency_rate_hz: float = 10.0
    uplink_share_frac: float = 0.5
    max_round_trip_s: float = 0.5
