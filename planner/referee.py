"""The game controller as our referee: UDP Referee packets in, GameState on ``{field}/referee``.

Every packet that parses is published (the planner and radio read the newest), valid at its
``packet_timestamp`` mapped onto our ``t_ns`` by a ``RemoteClock`` (the game controller runs on
another computer). The command counter decides what is a new command (``core.referee
.CommandTracker``): a repeated packet, or one that reuses the counter with another command, leaves
the command in force as it was. Anything else that arrives is counted and logged, never raised.
"""

from __future__ import annotations

import logging
import socket
import time
from collections.abc import Callable

from core.bus import Bus
from core.clocksync import RemoteClock, fits_t_ns
from core.codec import CodecError
from core.config import Section
from core.keys import FieldKeys
from core.msgs import GameState
from core.referee import CommandTracker, decode_referee, game_state
from core.udp import DatagramReceiver, open_receiver, parse_address

NS_PER_US = 1000
log = logging.getLogger(__name__)


class RefereeConfig(Section):
    """``[referee]``: where ``smallsize match`` takes the game controller's packets from.

    ``listen``: HOST:PORT (the league's 224.5.23.1:10003 on a real field, 127.0.0.1:10003 for
    ``smallsize referee send``); empty: no game controller, the planner plays as under FORCE_START.
    """

    listen: str = ""


class RefereeReceiver(DatagramReceiver):
    """Turns game-controller datagrams into GameState on the bus; ``poll`` drains the socket."""

    def __init__(self, bus: Bus, sock: socket.socket | None = None,
                 field_keys: FieldKeys | None = None,
                 now_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self.bus = bus
        self.key = (field_keys or FieldKeys()).referee
        super().__init__(sock, now_ns, "referee in")
        self.clock = RemoteClock()
        self.tracker = CommandTracker()
        self.packets = 0

    @classmethod
    def listen(cls, address: str, bus: Bus, field_keys: FieldKeys | None = None,
               now_ns: Callable[[], int] = time.monotonic_ns,
               what: str = "referee.listen") -> RefereeReceiver:
        """A receiver on its own socket at ``address`` (HOST:PORT); ``close`` releases it."""
        sock = open_receiver(parse_address(address, what, default_port=10003), what)
        return cls(bus, sock, field_keys, now_ns)

    @property
    def state(self) -> GameState | None:
        """The last GameState published."""
        return self.tracker.state

    def handle(self, data: bytes, received_ns: int) -> None:
        """One datagram received at our ``received_ns``."""
        try:
            ref = decode_referee(data)
            packet_ns = ref.packet_timestamp * NS_PER_US
            if not fits_t_ns(packet_ns, ref.command_timestamp * NS_PER_US):
                raise CodecError(f"Referee: timestamps {ref.packet_timestamp} / "
                                 f"{ref.command_timestamp} µs are not clock readings")
            self.clock.observe(packet_ns, received_ns)
            t_ns = self.clock.to_local(packet_ns)
            command_t_ns = self.clock.to_local(ref.command_timestamp * NS_PER_US)
            if not fits_t_ns(t_ns, command_t_ns):
                raise CodecError(f"Referee: timestamps {ref.packet_timestamp} / "
                                 f"{ref.command_timestamp} µs do not map onto our clock")
            new = game_state(ref, t_ns, command_t_ns)
        except CodecError as exc:
            self.rejects("malformed", str(exc))
            return
        state, fresh = self.tracker.update(new)
        if fresh:
            log.info("referee: %s (counter %d)", state.command.name, state.command_counter)
        self.bus.publish(self.key, state)
        self.packets += 1
