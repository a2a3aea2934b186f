"""``smallsize match``'s choice of parts: the ``[match]`` config section, and the options that
are sugar for config keys (``--vision``, ``--radio``, ``--team``; ``--config`` names a profile).

Each option only adds ``--set`` items, after the profiles and before the command line's own
``--set`` (which wins):

- ``--vision detections`` / ``frames``: ``match.vision = "sim"``, ``sim_io.camera_path``;
- ``--vision camera:N`` / ``video:FILE``: ``match.vision = "camera"``, ``vision.source``
  (``camera`` / ``video``), ``vision.path``;
- ``--vision ssl-vision[:ADDR]``: ``match.vision = "ssl-vision"``, ``match.ssl_vision`` (the
  league's group unless ADDR is given);
- ``--radio sim`` / ``serial:PORT``: ``match.radio``, ``match.serial_port``;
- ``--team blue`` / ``yellow``: ``team.color``.

``--camera-path detections|frames|both`` (``host.cli``, also on ``sim run`` / ``sim serve``) sets
``sim_io.camera_path`` too; given with ``--vision``, the two must agree.

``--config NAME`` also finds ``config/NAME.toml`` of the project when NAME is no file.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Annotated, Literal

from msgspec import Meta

from core.config import ConfigError, KeyedError, Section
from core.errors import UserError
from core.udp import SSL_VISION_ADDRESS, parse_address

PROFILES = Path(__file__).resolve().parents[1] / "config"
VISION_FORMS = "detections, frames, camera:N, video:FILE, ssl-vision[:HOST:PORT]"


class MatchConfig(Section, kw_only=True):
    """``[match]``: what ``smallsize match`` runs against.

    ``vision``: ``sim``, the embedded simulator (its cameras give detections or rendered frames,
    ``sim_io.camera_path``); ``camera``, our detector on ``vision.source`` (a camera device or
    footage, calibrated by ``vision.calibration``); ``ssl-vision``, the league's SSL-Vision
    packets received at ``ssl_vision`` (HOST:PORT). ``radio``: ``sim``, wheel packets on the bus
    only (the embedded or a served simulator takes them); ``serial``, also to the radio modem at
    ``serial_port`` (``radio.bridge``, COBS frames at ``serial_baudrate``; None: the bridge's
    ``DEFAULT_BAUDRATE``).
    """

    vision: Literal["sim", "camera", "ssl-vision"] = "sim"
    ssl_vision: str = ""
    radio: Literal["sim", "serial"] = "sim"
    serial_port: str = ""
    serial_baudrate: Annotated[int, Meta(gt=0)] | None = None

    def check(self) -> None:
        """The rules between the keys (``core.config.Section`` calls it on every build)."""
        if self.vision == "ssl-vision":
            if not self.ssl_vision:
                raise KeyedError("ssl_vision", "match.vision = 'ssl-vision' needs the HOST:PORT "
                                               "SSL-Vision sends to")
            try:
                parse_address(self.ssl_vision, "HOST:PORT", 10006)
            except UserError as exc:
                raise KeyedError("ssl_vision", str(exc)) from None
        if self.radio == "serial":
            if not self.serial_port:
                raise KeyedError("serial_port", "match.radio = 'serial' needs the modem's "
                                                "serial device")
            if self.vision == "sim":
                raise KeyedError("radio", "'serial' drives real robots, so match.vision must "
                                          "be 'camera' or 'ssl-vision', not the simulator's")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``--vision``, ``--radio`` and ``--team`` of ``smallsize match``."""
    p.add_argument("--vision", default=None, metavar="SOURCE",
                   help=f"where the stack sees the field: {VISION_FORMS} (sugar for "
                        "match.vision and its keys; default: the simulator's detections)")
    p.add_argument("--radio", default=None, metavar="LINK",
                   help="where wheel packets go: sim (the bus, default) or serial:PORT (a "
                        "radio modem; sugar for match.radio, match.serial_port)")
    p.add_argument("--team", default=None, metavar="COLOUR",
                   help="our team: blue or yellow (sugar for team.color)")


def _set(key: str, value: object) -> str:
    return f"{key}={json.dumps(value)}"


def vision_items(value: str) -> list[str]:
    """``--set`` items of one ``--vision`` value (a ConfigError names the option)."""
    kind, _, rest = value.partition(":")
    if kind in ("detections", "frames") and not rest:
        return [_set("match.vision", "sim"), _set("sim_io.camera_path", kind)]
    if kind == "camera" and rest.isdigit():
        return [_set("match.vision", "camera"), _set("vision.source", "camera"),
                _set("vision.path", rest)]
    if kind == "video" and rest:
        return [_set("match.vision", "camera"), _set("vision.source", "video"),
                _set("vision.path", rest)]
    if kind == "ssl-vision":
        address = rest or SSL_VISION_ADDRESS
        parse_address(address, "--vision ssl-vision:ADDR", 10006)
        return [_set("match.vision", "ssl-vision"), _set("match.ssl_vision", address)]
    raise ConfigError(f"--vision: {value!r} is not one of {VISION_FORMS}")


def radio_items(value: str) -> list[str]:
    """``--set`` items of one ``--radio`` value."""
    kind, _, port = value.partition(":")
    if kind == "sim" and not port:
        return [_set("match.radio", "sim")]
    if kind == "serial" and port:
        return [_set("match.radio", "serial"), _set("match.serial_port", port)]
    raise ConfigError(f"--radio: {value!r} is not 'sim' or 'serial:PORT'")


def team_items(value: str) -> list[str]:
    if value not in ("blue", "yellow"):
        raise ConfigError(f"--team: {value!r} is not 'blue' or 'yellow'")
    return [_set("team.color", value)]


def profile_path(name: str) -> str:
    """``name`` itself when it is a file, else the project's ``config/NAME.toml`` if that
    exists (so ``--config real-field`` works from anywhere), else ``name`` (its error then
    names it)."""
    if Path(name).is_file():
        return name
    for candidate in (PROFILES / name, PROFILES / f"{name}.toml"):
        if candidate.is_file():
            return str(candidate)
    return name


def apply(args: argparse.Namespace) -> None:
    """Rewrite ``args``: profiles found by name, the options as ``--set`` items placed before
    the command line's own ``--set`` items."""
    args.config = [profile_path(p) for p in args.config]
    camera_path = getattr(args, "camera_path", None)
    if camera_path is not None and args.vision not in (None, camera_path):
        raise ConfigError(f"--camera-path {camera_path} and --vision {args.vision} disagree "
                          "(--vision detections|frames is the same as --camera-path)")
    items: list[str] = []
    if args.vision is not None:
        items += vision_items(args.vision)
    if args.radio is not None:
        items += radio_items(args.radio)
    if args.team is not None:
        items += team_items(args.team)
    args.overrides[:0] = items


def run(args: argparse.Namespace) -> int:
    """``smallsize match``: the options applied, then the embedded simulator
    (``host.match``) or the real field (``host.field_match``) as ``match.vision`` says."""
    from host.config import load_stack
    from planner.jit import kernels
    from vision.jit import tracker_kernels

    apply(args)
    cfg = load_stack(args.config, args.overrides)
    kernels()       # the compiled kernels (~1 s) before a bus opens: no stall at the first plan
    tracker_kernels()   # the tracker's likewise, for its first frame
    if cfg.match.vision == "sim":
        from host.match import run_match
        return run_match(args)
    from host.field_match import run_field_match
    return run_field_match(args, cfg)
