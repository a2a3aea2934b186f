"""The ``smallsize`` command: parses arguments, loads config, hands off to the parts.

Every command takes ``--config PROFILE`` (repeatable TOML overrides) and ``--set KEY=VALUE``.
User errors (a bad option, config, scenario, file or payload: ``core.errors.UserError``, raised
where the user's input is read, file and key named) end in one ``smallsize: error: …`` line and
exit status 2; a failed scenario check exits 1. Anything else is a fault of the stack and keeps
its traceback.

At start-up the command checks that each of the project's eight top-level packages resolves
inside the project: their names are generic (``control`` is also the python-control
distribution's), and a stranger's package of the same name would otherwise run instead.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import logging
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from core.errors import UserError

PROJECT = Path(__file__).resolve().parents[1]
PACKAGES = ("core", "control", "vision", "planner", "radio", "sim", "ui", "host")

NOT_BUILT = {
}


class PackageClash(UserError):
    """A project package name resolves to something outside the project."""


def check_packages(project: Path = PROJECT, packages: Sequence[str] = PACKAGES) -> None:
    """Raise ``PackageClash`` naming the first package of ``packages`` that does not resolve to
    ``project/NAME`` (found without importing it, so nothing foreign runs)."""
    for name in packages:
        spec = importlib.util.find_spec(name)
        origin = Path(spec.origin).resolve() if spec is not None and spec.origin else None
        if origin is None or origin.parent != project / name:
            where = origin or "nowhere"
            raise PackageClash(
                f"package '{name}' resolves to {where}, not to this project's {project / name}: "
                f"another installed package named '{name}' shadows it (uninstall it, or run "
                f"smallsize from its own virtual environment)")


class Parser(argparse.ArgumentParser):
    """argparse with the stack's error form (one ``smallsize: error:`` line, exit status 2) and
    no abbreviated options (a prefix that works today would break when an option is added)."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:
        where = self.prog.removeprefix("smallsize").strip()
        self.exit(2, f"smallsize: error: {where + ': ' if where else ''}{message} "
                     f"(see {self.prog} --help)\n")


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", action="append", default=[], metavar="PROFILE",
                   help="TOML profile with overrides (repeatable, applied in order)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override one config key, e.g. --set planner.limits.max_speed_mps=2.0")


def _camera_path(p: argparse.ArgumentParser) -> None:
    p.add_argument("--camera-path", choices=["detections", "frames", "both"], default=None,
                   dest="camera_path",
                   help="what the simulated cameras give the stack: the sim's detections, or "
                        "rendered frames for the real detector (sugar for sim_io.camera_path)")


def _match_game(p: argparse.ArgumentParser) -> None:
    p.add_argument("--both-teams", action="store_true", dest="both_teams",
                   help="a complete stack for each team, blue against yellow on one simulated "
                        "field (refereed by the internal referee unless a game controller is set)")
    p.add_argument("--referee", default=None, metavar="internal|HOST:PORT",
                   help="who referees: the internal referee of simulated games, or a game "
                        "controller's address (sugar for referee.source / referee.listen)")


def _not_built(name: str) -> Callable[[argparse.Namespace], int]:
    def run(_: argparse.Namespace) -> int:
        print(f"smallsize {name}: not built yet — {NOT_BUILT[name]}.", file=sys.stderr)
        return 3
    return run


def _match(args: argparse.Namespace) -> int:
    from host.match_options import run
    return run(args)


def _sim_run(args: argparse.Namespace) -> int:
    from host.scenario_cmd import run_scenarios
    return run_scenarios(args)


def _sim_serve(args: argparse.Namespace) -> int:
    from host.sim_cmd import serve_sim
    return serve_sim(args)


def _radio(args: argparse.Namespace) -> int:
    from host.radio_cmd import run_radio
    return run_radio(args)


def _bridge(args: argparse.Namespace) -> int:
    from host.radio_cmd import run_bridge
    return run_bridge(args)


def _router(args: argparse.Namespace) -> int:
    from host.radio_cmd import run_router
    return run_router(args)


def _ui(args: argparse.Namespace) -> int:
    from host.ui_cmd import run_ui
    return run_ui(args)


def _vision(args: argparse.Namespace) -> int:
    if args.ssl_vision or args.ssl_vision_out:
        from host.ssl_vision_cmd import run_ssl_vision
        return run_ssl_vision(args)
    from host.vision_cmd import run_vision
    return run_vision(args)


def _bench(args: argparse.Namespace) -> int:
    from host.bench import run_bench
    return run_bench(args)


def add_record_option(p: argparse.ArgumentParser) -> None:
    """``--record FILE`` of a command that runs a bus (``host/record_cmd.py`` does the work)."""
    p.add_argument("--record", metavar="FILE", default=None,
                   help="record every bus message into this MCAP file (docs/recording.md)")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="smallsize",
        description="RoboCup SSL team stack: vision, Ruckig planner, radio over Zenoh, pymunk sim.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True,
                                parser_class=Parser)

    p = sub.add_parser("match", help="the match host process (default: on the embedded simulator)")
    _common(p)
    p.add_argument("--headless", action="store_true",
                   help="do not serve the UI (default: serve it on ui.host:ui.port)")
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="stop after this much match time (default: run until Ctrl-C)")
    p.add_argument("--realtime", action="store_true",
                   help="pace the embedded simulator to the wall clock (default with the UI)")
    _camera_path(p)
    from host.match_options import add_arguments as add_match_arguments
    add_match_arguments(p)
    add_record_option(p)
    _match_game(p)
    p.set_defaults(func=_match)

    p = sub.add_parser("sim", help="the simulator: run scenarios, or serve as a process")
    sim_sub = p.add_subparsers(dest="sim_command", metavar="SIMCOMMAND", required=True,
                               parser_class=Parser)
    q = sim_sub.add_parser("run", help="run scenario TOML files headless; exit 1 if a check fails")
    _common(q)
    q.add_argument("scenarios", nargs="+", metavar="SCENARIO",
                   help="scenario file or name in sim/scenarios (e.g. paper_step)")
    q.add_argument("--report", metavar="DIR", default=None,
                   help="write a report folder (JSON + PNG plots) per scenario into DIR")
    _camera_path(q)
    add_record_option(q)
    q.set_defaults(func=_sim_run)
    q = sim_sub.add_parser("serve", help="run the simulator as its own process on the bus")
    _common(q)
    q.add_argument("--duration", type=float, default=None, metavar="SECONDS")
    q.add_argument("--speed", type=float, default=1.0,
                   help="× real time; 0 runs as fast as possible")
    q.add_argument("--headless", action="store_true",
                   help="do not serve the UI (default: serve it on ui.host:ui.port)")
    _camera_path(q)
    q.add_argument("--game", action="store_true",
                   help="both teams' robots in their kick-off formations, as a refereed game "
                        "starts (run smallsize referee internal beside it; docs/deployment.md)")
    q.add_argument("--wall-clock", action="store_true", dest="wall_clock",
                   help="stamp published messages on this machine's monotonic clock (for "
                        "tracker, planner and radio processes; docs/deployment.md)")
    add_record_option(q)
    q.set_defaults(func=_sim_serve)

    p = sub.add_parser("bench", help="benchmarks; one JSON object on stdout")
    _common(p)
    p.add_argument("name", choices=["control", "sim", "planner", "radio", "record", "ui",
                                    "vision", "loop", "games"])
    p.add_argument("--json", action="store_true", help="print only the JSON object")
    p.add_argument("--quick", action="store_true", help="fewer repeats (for smoke tests)")
    p.add_argument("--seeds", default=None, metavar="SEEDS",
                   help="games only: the seeds to play, e.g. 0-9 or 3,5,8 (default 0-5; each "
                        "seed is a 2-minute self-play game and one against a team standing "
                        "still)")
    p.set_defaults(func=_bench)

    p = sub.add_parser("radio", help="the radio link as its own process: planner commands → "
                                     "wheel packets, telemetry → robot status")
    _common(p)
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="stop after this long (default: run until Ctrl-C or SIGTERM)")
    p.set_defaults(func=_radio)

    p = sub.add_parser("bridge", help="Zenoh ↔ serial radio modem (COBS frames)")
    _common(p)
    p.add_argument("--serial", required=True, metavar="PORT",
                   help="serial device of the modem, e.g. /dev/serial/by-id/... (reopened by "
                        "name when it vanishes and returns)")
    p.add_argument("--baudrate", type=int, default=None,
                   help="baud rate (default: radio.bridge.DEFAULT_BAUDRATE, 115200)")
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="stop after this long (default: run until Ctrl-C or SIGTERM)")
    p.set_defaults(func=_bridge)

    p = sub.add_parser("ui", help="the web view as its own process (127.0.0.1:8090 unless ui.host "
                                  "/ ui.port say otherwise)")
    _common(p)
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="stop after this long (default: run until Ctrl-C or SIGTERM)")
    p.add_argument("--internal-referee", action="store_true",
                   help="the referee panel drives a referee of its own (no game controller)")
    p.add_argument("--game-referee", action="store_true",
                   help="the referee panel asks a simulated game's internal referee "
                        "(smallsize match --referee internal)")
    p.add_argument("--print-url", action="store_true",
                   help="print the URL alone on stdout once serving (for a parent process)")
    p.add_argument("--parent-pid", type=int, default=None, metavar="PID",
                   help="stop when process PID is no longer the parent")
    p.set_defaults(func=_ui)

    p = sub.add_parser("router", help="a Zenoh router for multi-machine setups (loopback unless "
                                      "bus.listen names other endpoints)")
    _common(p)
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="stop after this long (default: run until Ctrl-C or SIGTERM)")
    p.set_defaults(func=_router)

    from host.calibrate_cmd import add_parser as add_calibrate
    add_calibrate(sub, _common)

    p = sub.add_parser("vision", help="vision as its own process: our detector on a camera, "
                                      "footage, bus or sim frames; or the league's SSL-Vision "
                                      "in, our detections out as SSL-Vision packets")
    _common(p)
    from host.ssl_vision_cmd import add_arguments
    add_arguments(p)
    from host.vision_cmd import add_arguments as add_vision_arguments
    add_vision_arguments(p)
    p.set_defaults(func=_vision)

    from host.referee_cmd import add_parsers as add_referee
    add_referee(sub, _common)
    from host.ssl_log_cmd import add_parsers as add_ssl_log
    add_ssl_log(sub, _common)
    from host.record_cmd import add_parser as add_record
    add_record(sub, _common)
    from host.replay_cmd import add_parser as add_replay
    add_replay(sub, _common)
    from host.planner_cmd import add_parser as add_planner
    add_planner(sub, _common)
    from host.tracker_cmd import add_parser as add_tracker
    add_tracker(sub, _common)

    for name in NOT_BUILT:
        p = sub.add_parser(name, help=f"[not built yet] {NOT_BUILT[name]}")
        _common(p)
        p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
        p.set_defaults(func=_not_built(name))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        check_packages()
        args = build_parser().parse_args(argv)
        if getattr(args, "camera_path", None):
            args.overrides.append(f"sim_io.camera_path={args.camera_path}")
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"smallsize: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("smallsize: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader of our output went away (``| head``); nothing more to say to anyone
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


def run() -> None:
    """The ``smallsize`` command: ``main``, then the process ends without the interpreter's
    finalization. Every command has closed what it owns by then (buses, files, children).
    Zenoh's native threads outlive a closed session, and one that enters the finalizing
    interpreter is stopped by a forced unwind that aborts the process (SIGABRT, "FATAL:
    exception not rethrown", seen after a clean SIGTERM stop of ``smallsize ui``)."""
    rc = main()
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):     # a reader gone, a stream closed
            stream.flush()
    os._exit(rc)


if __name__ == "__main__":
    run()
