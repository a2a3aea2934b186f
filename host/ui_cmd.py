"""``smallsize ui``: the web view as its own process; ``match`` and ``sim serve`` start it as a
child process beside their loops (its own interpreter, so a page never waits on a busy sim loop
for the GIL, and a fault in the view cannot stop the match)."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading

import msgspec

from core.bus import Bus, BusConfig, endpoint_host, free_tcp_port, part_config
from core.config import ConfigError
from core.geometry import field
from host.config import StackConfig, load_stack
from host.process import StopFlag, say, stack_keys
from ui.protocol import Shapes
from ui.referee import GameRefereeLink, InternalReferee
from ui.server import UiServer, UiThread, resolve_token

STOP_TIMEOUT_S = 5.0


def ui_server(cfg: StackConfig, bus: Bus, internal_referee: bool,
              game_referee: bool = False) -> UiServer:
    """The UI server of ``cfg``'s team and field on ``bus``; its referee panel drives the internal
    referee hook when no game controller referees (simulation), or asks a simulated game's own
    referee (``game_referee``)."""
    field_keys, team_keys = stack_keys(cfg)
    try:
        geometry = field(cfg.field.division)
    except ValueError as exc:
        raise ConfigError(f"field.division: {exc}") from None
    shapes = Shapes(robot_radius_m=cfg.robot.radius_m, robot_front_cut_m=cfg.robot.front_cut_m,
                    ball_radius_m=cfg.sim.ball.radius_m)
    referee = (GameRefereeLink(bus, field_keys) if game_referee else
               InternalReferee(bus, field_keys) if internal_referee else None)
    return UiServer(bus, cfg.ui, geometry, shapes, cfg.team.color, field_keys, team_keys,
                    referee=referee, token=resolve_token(cfg.ui))


def run_ui(args: argparse.Namespace) -> int:
    cfg = load_stack(args.config, args.overrides)
    parent = args.parent_pid
    with StopFlag(args.duration) as stop, Bus(part_config(cfg.bus)) as bus, \
            UiThread(ui_server(cfg, bus, args.internal_referee, args.game_referee)) as ui:
        url = ui.start()
        if args.print_url:      # the parent says where
            print(url, flush=True)
        else:
            note = f" ({ui.server.port_note})" if ui.server.port_note else ""
            say("ui", f"serving {url}{note}")
        while not stop.wait(0.2):
            if parent is not None and os.getppid() != parent:
                stop.signal_name = "parent gone"
                break
        pages = len(ui.server.pages)
    say("ui", f"stopped ({stop.signal_name or 'duration'}); {ui.server.frames_sent} frames "
              f"streamed, {pages} page(s) open at the end, {ui.server.reject_log.count} actions "
              f"rejected")
    return 0


def with_fixed_listen(cfg: BusConfig) -> BusConfig:
    """``cfg`` with a free port in place of each ephemeral listen port, so that a child process
    can be told where to connect."""
    listen = []
    for ep in cfg.listen:
        if ep.split("#", 1)[0].rpartition(":")[2] == "0":
            port = free_tcp_port(endpoint_host(ep))
            ep = f"{ep.split('#', 1)[0].rpartition(':')[0]}:{port}"
        listen.append(ep)
    return msgspec.structs.replace(cfg, listen=tuple(listen))


class UiProcess:
    """``smallsize ui`` as a child of a match or sim process, joined to the parent's bus.

    The child connects to every endpoint the parent listens on or connects to, takes the same
    profiles and ``--set`` overrides, runs the internal referee hook when asked (no game
    controller referees) or sends its referee panel's commands to a game's internal referee
    (``game_referee``), and stops when the parent does
    (SIGTERM on exit; on its own if the parent vanishes). The parent's loop does not wait for it:
    its URL is printed as soon as it serves, and a UI that cannot start is said once while the
    parent goes on without it.
    """

    def __init__(self, args: argparse.Namespace, bus_cfg: BusConfig, name: str,
                 internal_referee: bool = True, game_referee: bool = False) -> None:
        endpoints = [*bus_cfg.connect, *(ep for ep in bus_cfg.listen
                                         if ep.split("#", 1)[0].rpartition(":")[2] != "0")]
        if not endpoints:
            raise ConfigError("ui: the bus has no fixed endpoint for the UI process to join")
        self.name = name
        self.argv = [sys.executable, "-m", "host.cli", "ui", "--print-url",
                     *(["--game-referee"] if game_referee else
                       ["--internal-referee"] if internal_referee else []),
                     "--parent-pid", str(os.getpid()),
                     *(a for p in args.config for a in ("--config", p)),
                     *(a for o in args.overrides for a in ("--set", o)),
                     "--set", "bus.mode=peer", "--set", 'bus.listen=["tcp/127.0.0.1:0"]',
                     "--set", f"bus.connect={json.dumps(endpoints)}"]
        self.proc: subprocess.Popen | None = None
        self.url = ""
        self.served = threading.Event()
        self._stopping = False

    def _announce(self) -> None:
        self.url = self.proc.stdout.readline().strip()
        if self.url:
            say(self.name, f"UI at {self.url}")
        elif not self._stopping:
            say(self.name, "the UI did not start (its error is above); going on without it")
        self.served.set()

    def __enter__(self) -> UiProcess:
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stdin=subprocess.DEVNULL,
                                     text=True)
        threading.Thread(target=self._announce, name="ui-url", daemon=True).start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stopping = True
        proc = self.proc
        if proc is None or proc.poll() is not None:
            return
        proc.terminate()
        try:
            proc.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
