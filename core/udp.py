"""UDP sockets of the league protocol edges (SSL-Vision, game controller, simulation protocol).

Addresses are ``HOST:PORT`` (IPv4). A multicast group (224.0.0.0/4) is joined for receiving, as on
a real field (SSL-Vision 224.5.23.2:10006, the game controller 224.5.23.1:10003); any other host is
bound as given, so tests use unicast loopback. Sockets are non-blocking: a node drains them from
its own loop, stamping each datagram with its clock as it is read.

Each edge counts what it refuses in a ``core.rejects.Rejects`` (by reason, each reason logged at
most once per 5 s), so a flood of bad packets costs a counter increment, not a log line each.
"""

from __future__ import annotations

import ipaddress
import logging
import socket
from collections.abc import Callable
from dataclasses import dataclass

from core.errors import UserError
from core.rejects import Rejects

MAX_DATAGRAM = 65_535
#: The league's addresses on a real field (ssl-protocols.md); tests and defaults that send use
#: loopback instead.
SSL_VISION_ADDRESS = "224.5.23.2:10006"
REFEREE_ADDRESS = "224.5.23.1:10003"
log = logging.getLogger(__name__)


class UdpError(UserError):
    """An address that cannot be used (bad syntax, port, or a socket that cannot be opened)."""


@dataclass(frozen=True)
class Address:
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.host}:{self.port}"

    @property
    def multicast(self) -> bool:
        return ipaddress.ip_address(self.host).is_multicast

    @property
    def loopback(self) -> bool:
        return ipaddress.ip_address(self.host).is_loopback


def parse_address(text: str, what: str, default_port: int | None = None) -> Address:
    """``HOST:PORT`` (or ``HOST`` with ``default_port``) → Address; errors name ``what``."""
    host, sep, port_text = str(text).strip().rpartition(":")
    if not sep:
        host, port_text = port_text, ""
    if not port_text:
        if default_port is None:
            raise UdpError(f"{what}: {text!r} has no port (expected HOST:PORT)")
        port_text = str(default_port)
    try:
        port = int(port_text)
    except ValueError:
        raise UdpError(f"{what}: port {port_text!r} of {text!r} is not a number") from None
    if not 0 < port < 65_536:
        raise UdpError(f"{what}: port {port} of {text!r} is outside 1..65535")
    try:
        ip = ipaddress.IPv4Address(host or "0.0.0.0")
    except ValueError:
        raise UdpError(f"{what}: host {host!r} of {text!r} is not an IPv4 address") from None
    return Address(str(ip), port)


def open_receiver(addr: Address, what: str) -> socket.socket:
    """A non-blocking socket receiving ``addr``: a multicast group joined on the default
    interface, or ``addr`` bound as given. Address reuse lets several programs on one machine
    listen to the same group, as league tools do."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if addr.multicast:
            sock.bind(("", addr.port))
            mreq = socket.inet_aton(addr.host) + socket.inet_aton("0.0.0.0")
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        else:
            sock.bind((addr.host, addr.port))
        sock.setblocking(False)
    except OSError as exc:
        sock.close()
        raise UdpError(f"{what}: cannot listen on {addr}: {exc.strerror or exc}") from None
    return sock


def open_sender(what: str, bind: Address | None = None) -> socket.socket:
    """A non-blocking socket for sending; ``bind`` fixes its own address (replies come there).
    Multicast leaves with TTL 1: league packets stay on the field's network segment."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        if bind is not None:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((bind.host, bind.port))
        sock.setblocking(False)
    except OSError as exc:
        sock.close()
        raise UdpError(f"{what}: cannot open a socket on {bind}: {exc.strerror or exc}") from None
    return sock


def drain(sock: socket.socket, now_ns: Callable[[], int],
          limit: int = 10_000) -> list[tuple[bytes, tuple[str, int], int]]:
    """Every datagram waiting on ``sock`` (up to ``limit``) as (data, sender, receive t_ns)."""
    out = []
    for _ in range(limit):
        try:
            data, sender = sock.recvfrom(MAX_DATAGRAM)
        except (BlockingIOError, InterruptedError):
            break
        except ConnectionRefusedError:
            continue   # an ICMP error from an earlier reply; nothing to read from it
        out.append((data, sender, now_ns()))
    return out


def send(sock: socket.socket, data: bytes, addr: Address | tuple[str, int]) -> bool:
    """Send one datagram; False (not raised) when the network refuses it right now."""
    target = (addr.host, addr.port) if isinstance(addr, Address) else addr
    try:
        sock.sendto(data, target)
    except (BlockingIOError, InterruptedError, ConnectionRefusedError):
        return False
    except OSError as exc:
        log.warning("udp: cannot send to %s:%s: %s", target[0], target[1], exc)
        return False
    return True


class DatagramReceiver:
    """Base of the receiving edges: ``poll`` drains the socket, stamping each datagram with
    ``now_ns`` as it is read, and hands it to ``handle``, which must never raise (it counts what
    it refuses in ``rejects``)."""

    def __init__(self, sock: socket.socket | None, now_ns: Callable[[], int], name: str) -> None:
        self.sock = sock
        self.now_ns = now_ns
        self.rejects = Rejects(name)

    def poll(self) -> int:
        """Handle every datagram waiting on the socket; returns how many there were."""
        batch = drain(self.sock, self.now_ns)
        for data, _, t_ns in batch:
            self.handle(data, t_ns)
        return len(batch)

    def handle(self, data: bytes, received_ns: int) -> None:
        raise NotImplementedError

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
