"""``smallsize match`` on a real field: our cameras or the league's SSL-Vision, the tracker, the
planner and the radio in this process, the wheel packets on the bus and, with
``match.radio = "serial"``, through the serial bridge to the radio modem.

The same nodes as the embedded stack run on one loop of 1 ms steps paced to the monotonic clock
(``WallSteps``: the loop's instants are the grid points it wakes at, so a late turn is stamped
when it ran, and a turn more than a step late skips the missed points, counted), each node at its
period with ``Bus.settle`` between them, so the loop watch follows frames exactly as it does on
the simulator. A camera or footage source is read on a thread of its own (a camera's read
waits for the next frame), and so is the modem's telemetry (the serial bridge's read waits);
SSL-Vision's socket is drained each step. Until the play layer
drives them, our robots are sent to the formation of ``planner.formation``-style goals (the
keeper on our goal line, the rest in a wedge), as the embedded match does.

Every resource is owned by one ``ExitStack``: on Ctrl-C, SIGTERM, ``--duration`` or a failure,
the robots get halt packets, the vision thread stops, the serial port and sockets close, the
bus closes.
"""

from __future__ import annotations

import argparse
import functools
import sys
import threading
import time
from contextlib import ExitStack

from core.bus import Bus, host_config
from core.camera import load_calibration
from core.clock import NS_PER_S
from core.config import ConfigError
from core.geometry import field
from core.msgs import MotionGoal, PoseGoal
from host.config import StackConfig
from host.loop_status import StatusPrinter, watch_lockstep
from host.process import StopFlag, bus_line, check_duration, stack_keys
from host.runtime import Lockstep, Task
from host.stack import after_packets, period_ns
from planner.formation import formation
from planner.node import PlannerNode
from planner.referee import RefereeReceiver
from radio.node import RadioNode

STEP_NS = 1_000_000
#: How long a vision read waits for a frame before the thread checks for a stop.
READ_TIMEOUT_S = 0.05
#: After the final halt packets, how long the bus and the modem stay open so they leave.
FLUSH_S = 0.05


class WallSteps:
    """A stepped clock on the monotonic clock: ``advance`` sleeps to the next grid point (or
    jumps to the newest one passed when the caller is late, counting the points skipped)."""

    def __init__(self, step_ns: int, now_ns=time.monotonic_ns, sleep=time.sleep) -> None:
        self.step_ns = step_ns
        self._now = now_ns
        self._sleep = sleep
        self._t = now_ns() // step_ns * step_ns
        self.skipped = 0

    def now_ns(self) -> int:
        return self._t

    def advance(self, dt_ns: int) -> int:
        target = self._t + dt_ns
        now = self._now()
        if now < target:
            self._sleep((target - now) / NS_PER_S)
        elif now - target >= self.step_ns:
            late = (now - target) // self.step_ns
            self.skipped += late
            target += late * self.step_ns
        self._t = target
        return target


def _vision_thread(stack: ExitStack, cfg: StackConfig, bus: Bus, field_keys, geometry,
                   stopped: threading.Event):
    """Our detector on ``vision.source`` on a thread; returns the node."""
    from host.vision_cmd import heights_of, open_source
    from vision.node import VisionNode

    if not cfg.vision.calibration:
        raise ConfigError("vision.calibration: a match on our own cameras needs the cameras' "
                          "calibration (smallsize calibrate writes it)")
    calibration = load_calibration(cfg.vision.calibration)
    source, cameras = open_source(cfg, bus, field_keys, dict(calibration.cameras))
    stack.callback(source.close)
    node = VisionNode(bus, source, cameras, heights_of(calibration), cfg.vision.detector,
                      cfg.vision.colours, geometry, field_keys, read_timeout_s=READ_TIMEOUT_S)
    errors: list[BaseException] = []

    def run() -> None:
        try:
            while not stopped.is_set() and not source.finished:
                node.tick(time.monotonic_ns())
        except Exception as exc:   # the loop reports it and stops (no silent dead thread)
            errors.append(exc)

    thread = threading.Thread(target=run, name="vision", daemon=True)
    thread.start()
    stack.callback(thread.join, 2.0)
    stack.callback(stopped.set)
    return node, errors, source


def run_field_match(args: argparse.Namespace, cfg: StackConfig) -> int:
    mc = cfg.match
    geometry = field(cfg.field.division)
    field_keys, team_keys = stack_keys(cfg)
    team = cfg.team.color
    robots = cfg.robot_configs()
    side = -1 if team == "blue" else 1
    goals = dict(zip(robots, formation(geometry, len(robots), side), strict=True))
    duration_s = check_duration(args.duration)
    with ExitStack() as stack, StopFlag(duration_s) as stop:
        bus = stack.enter_context(Bus(host_config(cfg.bus), identity="host"))
        tasks: list[Task] = []
        vision_errors: list[BaseException] = []
        source = None
        if mc.vision == "camera":
            stopped = threading.Event()
            _, vision_errors, source = _vision_thread(stack, cfg, bus, field_keys, geometry,
                                                      stopped)
            seen_by = f"our detector on {cfg.vision.source} {cfg.vision.path}"
        else:
            from core.udp import open_receiver, parse_address
            from vision.ssl_vision import SslVisionReceiver

            sock = stack.enter_context(open_receiver(
                parse_address(mc.ssl_vision, "match.ssl_vision", 10006), "match.ssl_vision"))
            receiver = SslVisionReceiver(bus, sock, field_keys)
            tasks.append(Task("ssl-vision", STEP_NS, lambda t: receiver.poll()))
            seen_by = f"SSL-Vision at {mc.ssl_vision}"
        if cfg.referee.listen:
            referee = RefereeReceiver.listen(cfg.referee.listen, bus, field_keys)
            stack.callback(referee.close)
            tasks.append(Task("referee", STEP_NS, lambda t: referee.poll()))
        from vision.node import TrackerNode
        tracker = TrackerNode(bus, team_keys, cfg.tracker, field_keys)
        planner = PlannerNode(bus, cfg.planner, robots, team, geometry, field_keys, team_keys)
        radio = RadioNode(bus, team, robots, cfg.radio, field_keys, team_keys)
        sent: list[int] = []

        def send_goals(t_ns: int) -> None:
            if not sent:
                sent.append(t_ns)
                for rid, (x, y, th) in goals.items():
                    bus.publish(team_keys.goal(rid), MotionGoal(
                        t_ns=t_ns, robot_id=rid, target=PoseGoal(x_m=x, y_m=y, theta_rad=th)))

        planner_ns = period_ns(cfg.planner.tick_hz, STEP_NS, "planner.tick_hz")
        radio_ns = period_ns(cfg.radio.rate_hz, STEP_NS, "radio.rate_hz")
        tasks += [Task("goals", 100 * STEP_NS, send_goals),
                  Task("tracker", STEP_NS, functools.partial(tracker.tick, commands=False)),
                  Task("planner", planner_ns, functools.partial(planner.tick, plans=False)),
                  Task("radio", radio_ns, functools.partial(radio.tick, telemetry=False)),
                  *after_packets(tracker, planner, radio, STEP_NS, planner_ns, radio_ns)]
        link = None
        if mc.radio == "serial":
            from radio.bridge import DEFAULT_BAUDRATE, RadioBridge, SerialLink

            link = SerialLink(mc.serial_port, baudrate=mc.serial_baudrate or DEFAULT_BAUDRATE)
            stack.callback(link.close)
            bridge = RadioBridge(link, team)
            bus.subscribe(team_keys.wheels("*"), lambda key, data: bridge.send_wheels(data, key))
            relay_stop = threading.Event()
            relay = threading.Thread(target=bridge.run, name="bridge", daemon=True, args=(
                relay_stop, lambda item: bus.put(team_keys.telemetry(item.telemetry.robot_id),
                                                 item.data)))
            relay.start()
            stack.callback(relay.join, 2.0)
            stack.callback(relay_stop.set)
        clock = WallSteps(STEP_NS)
        loop = Lockstep(bus, clock, STEP_NS, tasks)
        watcher = watch_lockstep(loop, bus, field_keys, team_keys, tracker, planner, radio)
        printer = StatusPrinter(watcher)
        loop.tasks.append(Task("status", 10 * STEP_NS, printer))
        stack.callback(printer.close)
        stack.callback(time.sleep, FLUSH_S)       # the halt packets leave before the port closes
        stack.callback(lambda: radio.stop_all(time.monotonic_ns()))
        radio_to = (f"serial modem {mc.serial_port} "
                    f"({'open' if link.connected else 'absent, retrying'})" if link else "the bus")
        print(f"smallsize match: {len(robots)} {team} robots on a real field, seen by {seen_by}, "
              f"packets to {radio_to}; bus {bus_line(bus.config)}; "
              f"{'until Ctrl-C' if duration_s is None else f'{duration_s:g} s'}", flush=True)
        if not args.headless:
            from host.ui_cmd import UiProcess
            stack.enter_context(UiProcess(args, bus.config, "match", internal_referee=False))
        loop.run(2**62, should_stop=lambda: stop() or bool(vision_errors))
        if vision_errors:
            raise vision_errors[0]
        end = stop.signal_name or "duration"
    print(f"smallsize match: stopped ({end}); {radio.packets_sent} packets sent, "
          f"{tracker.frames_in} frames tracked, {clock.skipped} late steps skipped"
          f"{', footage ended' if source is not None and source.finished else ''}",
          file=sys.stderr)
    return 0
