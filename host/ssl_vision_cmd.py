"""``smallsize vision --ssl-vision [ADDR]`` (the league's SSL-Vision → bus) and
``--ssl-vision-out ADDR`` (our detections and geometry → SSL-Vision packets for league tools)."""

from __future__ import annotations

import argparse
import select
import time
from contextlib import ExitStack

from core.udp import SSL_VISION_ADDRESS

OUT_PERIOD_S = 0.002     # how often the sender forwards what arrived on the bus


def run_ssl_vision(args: argparse.Namespace) -> int:
    from core.bus import Bus, part_config
    from core.clocksync import EpochMap
    from core.config import ConfigError
    from core.geometry import field
    from core.ssl_vision import geometry_of
    from core.ssl_vision_out import SslVisionSender
    from core.udp import open_receiver, open_sender, parse_address
    from host.config import load_stack
    from host.process import StopFlag, say, stack_keys
    from vision.ssl_vision import SslVisionReceiver

    cfg = load_stack(args.config, args.overrides)
    field_keys, _ = stack_keys(cfg)
    source = parse_address(args.ssl_vision, "--ssl-vision", 10006) if args.ssl_vision else None
    target = (parse_address(args.ssl_vision_out, "--ssl-vision-out", 10006)
              if args.ssl_vision_out else None)
    if source is not None and source == target:
        raise ConfigError(f"--ssl-vision-out {target}: the address we receive from; our own "
                          "packets would come back in")
    try:
        geometry = field(cfg.field.division)
    except ValueError as exc:
        raise ConfigError(f"field.division: {exc}") from None
    with ExitStack() as stack, StopFlag(args.duration) as stop:
        bus = stack.enter_context(Bus(part_config(cfg.bus), identity="vision"))
        receiver = sender = None
        waits = []
        if source is not None:
            sock = stack.enter_context(open_receiver(source, "--ssl-vision"))
            receiver = SslVisionReceiver(bus, sock, field_keys)
            waits.append(sock)
            say("vision", f"SSL-Vision from {source} → {field_keys.detection('*')}, "
                          f"{field_keys.geometry}")
        if target is not None:
            sock = stack.enter_context(open_sender("--ssl-vision-out"))
            sender = SslVisionSender(bus, sock, target, EpochMap.now(), field_keys,
                                     geometry_of(geometry))
            say("vision", f"{field_keys.detection('*')} → SSL-Vision packets to {target}")
        while not stop():
            if waits:
                select.select(waits, [], [], OUT_PERIOD_S if sender else 0.1)
                receiver.poll()
            else:
                time.sleep(OUT_PERIOD_S)
            if sender is not None:
                sender.tick(time.monotonic_ns())
    parts = []
    if receiver is not None:
        parts.append(f"received {receiver.frames} frames, {receiver.geometries} geometries, "
                     f"rejected {receiver.rejects.counts or 0}")
    if sender is not None:
        parts.append(f"sent {sender.sent} packets")
    say("vision", f"stopped ({stop.signal_name or 'duration'}); " + "; ".join(parts))
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The SSL-Vision options of ``smallsize vision``."""
    p.add_argument("--ssl-vision", nargs="?", const=SSL_VISION_ADDRESS, default=None,
                   metavar="ADDR",
                   help=f"take detections from the league's SSL-Vision at HOST:PORT (default "
                        f"{SSL_VISION_ADDRESS})")
    p.add_argument("--ssl-vision-out", default=None, metavar="ADDR",
                   help="send our detections and geometry as SSL-Vision packets to HOST:PORT")
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS")
