"""The ``[ui]`` section: where the web view listens and how it streams."""

from __future__ import annotations

from typing import Annotated

from msgspec import Meta

from core.config import Section

#: Not 8081–8083 (the SSL game controller, vision client and auto-referees use those at a field).
DEFAULT_PORT = 8090


class UiConfig(Section, kw_only=True):
    """The web view's server.

    ``host`` is 127.0.0.1: only this laptop can open the page. Naming any other address is the
    explicit choice to serve the field's network; the websocket then demands a token, read from
    the environment variable ``token_env`` names, or drawn at random and printed in the URL.
    ``port`` 0 takes a free port. ``rate_hz``: most frames per second streamed to each page;
    ``plan_points``: most points of one planned trajectory sent per frame; ``control_poll_s``:
    how often the simulator's and a replay's state is asked for.
    """

    host: str = "127.0.0.1"
    port: Annotated[int, Meta(ge=0, le=65535)] = DEFAULT_PORT
    rate_hz: Annotated[float, Meta(gt=0.0, le=240.0)] = 60.0
    token_env: str = "SMALLSIZE_UI_TOKEN"
    plan_points: Annotated[int, Meta(ge=2, le=1000)] = 40
    control_poll_s: Annotated[float, Meta(gt=0.0)] = 0.5
