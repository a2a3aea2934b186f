"""The Zenoh bus: the only module that imports zenoh.

Sessions are peers with multicast scouting off and explicit loopback endpoints unless a config names
others. Subscriptions fill inboxes (latest value per key, or a bounded queue): other sessions'
samples from Zenoh's threads, this session's own inside the ``put`` that sends them; the owning
node drains them in its own loop, so stage code never runs on a Zenoh thread.

Puts are reliable, express (no batching delay) and block under congestion instead of dropping:
Zenoh's default ``put`` drops messages under load, which a wheel-command stream must not do.
"""

from __future__ import annotations

import collections
import ipaddress
import json
import os
import re
import socket
import stat
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Generic, Literal, TypeVar

import msgspec
import zenoh
from msgspec import Meta

from core.codec import CodecError, decoder, encode
from core.config import KeyedError, Section
from core.errors import UserError
from core.keys import writer_patterns
from core.rejects import Rejects

T = TypeVar("T")

DEFAULT_PORT = 7447
#: Where the match host (``smallsize match``) or ``smallsize router`` listens, and so where part
#: processes connect when their config names no endpoint: the one home of that address.
HOST_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"


CREDENTIALS_ENV = "SMALLSIZE_BUS_CREDENTIALS"
_IDENTITY = r"[a-z][a-z0-9_-]{0,31}"
#: Who a session is on an authenticated bus: a Zenoh user name (lower case, digits, ``_``, ``-``).
Identity = Annotated[str, Meta(pattern=f"^{_IDENTITY}$")]


class BusAuthConfig(Section, kw_only=True):
    """Zenoh user/password authentication (``transport/auth/usrpwd``); see docs/bus-auth.md.

    ``credentials_file``: the team's ``user:password`` file, one line per identity (Zenoh's own
    dictionary format), mode 600; empty: the path in ``$SMALLSIZE_BUS_CREDENTIALS``. A session
    presents the line of its identity (``user``; empty: the command's role, e.g. ``radio``); a
    session that accepts connections (router, listening peer) takes the whole file as the
    dictionary of who may connect, and enforces ``bus.access``.
    """

    enabled: bool = False
    user: Annotated[str, Meta(pattern=f"^({_IDENTITY})?$")] = ""
    credentials_file: str = ""


class BusAccessConfig(Section, kw_only=True):
    """Which identities may write what on an authenticated bus (Zenoh access control, enforced
    on ingress by every session that accepts connections). Any other authenticated identity may
    publish and subscribe everything else; an unauthenticated session cannot connect at all."""

    goals: tuple[Identity, ...] = ("ui", "operator", "planner", "host")
    commands: tuple[Identity, ...] = ("planner", "host")
    wheels: tuple[Identity, ...] = ("radio", "host")
    telemetry: tuple[Identity, ...] = ("sim", "bridge", "host")
    operator: tuple[Identity, ...] = ("ui", "operator", "host")
    referee: tuple[Identity, ...] = ("referee", "host")
    sim_control: tuple[Identity, ...] = ("operator", "ui", "host")


class BusConfig(Section):
    """How a process joins the bus. Defaults keep all traffic on this machine's loopback."""

    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip_scouting: bool = True
    auth: BusAuthConfig = msgspec.field(default_factory=BusAuthConfig)
    access: BusAccessConfig = msgspec.field(default_factory=BusAccessConfig)

    def check(self) -> None:
        if self.mode != "client" and not self.listen:
            raise KeyedError("listen", f"a {self.mode} needs a listen endpoint (with none Zenoh "
                                       f"would listen on every interface)")


class BusError(UserError):
    """The bus could not be opened or a request failed."""


Priority = Literal["real_time", "interactive_high", "interactive_low", "data_high", "data",
                   "data_low", "background"]


@dataclass(frozen=True)
class Qos:
    """How a put travels. ``express``: sent at once, never held back to batch with others;
    ``congestion``: "block" waits for room in the transmit queue, "drop" discards the sample;
    ``priority``: Zenoh's lane (one queue per lane; higher lanes are served first).
    The default is the bus's choice for every put (measured in docs/radio.md)."""

    express: bool = True
    congestion: Literal["block", "drop"] = "block"
    priority: Priority = "real_time"

    def __post_init__(self) -> None:
        if self.congestion not in ("block", "drop"):
            raise BusError(f"qos.congestion must be 'block' or 'drop', got {self.congestion!r}")
        if not hasattr(zenoh.Priority, self.priority.upper()):
            raise BusError(f"qos.priority {self.priority!r} is not a Zenoh priority")


#: Camera images: a lower lane than control traffic (a wheel packet waits behind at most one
#: 64 KB batch of a frame, not the whole frame) and dropped rather than waited for when the link
#: is full: a late image is worth nothing and must never stall its publisher (the simulator's
#: physics loop). Measured delivering every frame of 47 KB and 1.4 MB on loopback (docs/sim.md).
IMAGE_QOS = Qos(express=False, congestion="drop", priority="data")


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that nobody listens on right now (for a listen endpoint that other
    processes must be told; it could be taken before it is used)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def endpoint_host(endpoint: str) -> str:
    """The host part of a ``proto/host:port`` endpoint (brackets of IPv6 removed)."""
    _, _, rest = endpoint.partition("/")
    rest = rest.split("#", 1)[0]
    host, _, _ = rest.rpartition(":")
    return host.strip("[]")


def is_loopback_endpoint(endpoint: str) -> bool:
    """True when the endpoint's host is a loopback address (127.0.0.0/8 or ::1)."""
    try:
        return ipaddress.ip_address(endpoint_host(endpoint)).is_loopback
    except ValueError:
        return endpoint_host(endpoint) == "localhost"


def zenoh_config(cfg: BusConfig, identity: str = "") -> dict[str, Any]:
    """The Zenoh configuration a ``BusConfig`` stands for, as a JSON-able dict.

    Every key Zenoh would otherwise default to all interfaces or multicast is written out. With
    ``bus.auth.enabled`` the session authenticates as ``bus.auth.user`` (or ``identity``, the
    command's role) and, unless it is a client, requires the same of every session that connects
    to it and enforces ``bus.access``.
    """
    out: dict[str, Any] = {
        "mode": cfg.mode,
        "listen": {"endpoints": list(cfg.listen)},
        "connect": {"endpoints": list(cfg.connect)},
        "scouting": {
            "multicast": {"enabled": cfg.multicast_scouting},
            "gossip": {"enabled": cfg.gossip_scouting},
        },
    }
    if cfg.auth.enabled:
        path, users = read_credentials(credentials_path(cfg.auth))
        user = cfg.auth.user or identity
        if not user:
            raise BusError("bus.auth.user: empty, and this command has no role to take the name "
                           "of; set bus.auth.user")
        if user not in users:
            raise BusError(f"bus.auth: {path} has no line for user {user!r}")
        usrpwd = {"user": user, "password": users[user]}
        if cfg.mode != "client":
            usrpwd["dictionary_file"] = str(path)
            out["access_control"] = access_control(cfg.access, sorted(users))
        out["transport"] = {"auth": {"usrpwd": usrpwd}}
    return out


def credentials_path(auth: BusAuthConfig) -> Path:
    """The credentials file ``auth`` names (``~`` expanded), else ``$SMALLSIZE_BUS_CREDENTIALS``."""
    text = auth.credentials_file or os.environ.get(CREDENTIALS_ENV, "")
    if not text:
        raise BusError(f"bus.auth.credentials_file: not set and ${CREDENTIALS_ENV} is empty; "
                       "name the user:password file (docs/bus-auth.md)")
    return Path(text).expanduser()


_CREDENTIAL_LINE = re.compile(rf"({_IDENTITY})\s*:\s*(\S+)")


def read_credentials(path: Path) -> tuple[Path, dict[str, str]]:
    """(absolute path, {user: password}) of a credentials file, checked as strictly as Zenoh
    reads it (``user:password`` per line, blank lines allowed) and readable only by its owner.
    Errors name the file and line, never a password."""
    try:
        info = path.stat()
        if not stat.S_ISREG(info.st_mode):
            raise BusError(f"bus.auth: {path}: not a regular file")
        if info.st_mode & 0o077:
            raise BusError(f"bus.auth: {path}: readable by others (mode "
                           f"{stat.S_IMODE(info.st_mode):o}); chmod 600 it")
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise BusError(f"bus.auth: cannot read {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise BusError(f"bus.auth: {path}: not UTF-8 text") from None
    users: dict[str, str] = {}
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        m = _CREDENTIAL_LINE.fullmatch(line.strip())
        if m is None:
            raise BusError(f"bus.auth: {path} line {number}: expected user:password (user: "
                           f"{_IDENTITY}, password without spaces)")
        if m.group(1) in users:
            raise BusError(f"bus.auth: {path} line {number}: user {m.group(1)!r} twice")
        users[m.group(1)] = m.group(2)
    if not users:
        raise BusError(f"bus.auth: {path}: no user:password line")
    return path.resolve(), users


#: What each class of restricted key may not receive from identities outside its writers.
_PUTS = ["put", "delete"]
_RESTRICTED_MESSAGES = {"goals": _PUTS, "commands": _PUTS, "wheels": _PUTS, "telemetry": _PUTS,
                        "operator": _PUTS, "referee": _PUTS, "sim_control": ["query"]}


def access_control(access: BusAccessConfig, users: list[str]) -> dict[str, Any]:
    """Zenoh ``access_control`` for ``access``: for each restricted key class, a deny rule on
    ingress for every known user that is not one of its writers (an explicit deny beats the
    default allow). Users unknown to the credentials file cannot connect at all."""
    rules, subjects, policies = [], [], []
    patterns = writer_patterns()
    for what, messages in _RESTRICTED_MESSAGES.items():
        denied = [u for u in users if u not in getattr(access, what)]
        if not denied:
            continue
        rules.append({"id": f"no-{what}", "permission": "deny", "flows": ["ingress"],
                      "messages": messages, "key_exprs": [patterns[what]]})
        subjects.append({"id": f"not-{what}-writers", "usernames": denied})
        policies.append({"id": f"deny-{what}", "rules": [f"no-{what}"],
                         "subjects": [f"not-{what}-writers"]})
    return {"enabled": bool(policies), "default_permission": "allow", "rules": rules,
            "subjects": subjects, "policies": policies}


def _ephemeral_only(endpoints: Iterable[str]) -> bool:
    """True when every endpoint listens on port 0 (an ephemeral port nobody can know)."""
    return all(ep.split("#", 1)[0].rpartition(":")[2] == "0" for ep in endpoints)


def part_config(cfg: BusConfig) -> BusConfig:
    """The bus of a part process (``smallsize radio``, ``bridge``, ``sim serve``).

    A peer that connects nowhere and listens only on an ephemeral port can never be reached
    (multicast scouting is off), so such a config, the default one included, is completed with a
    connection to the match host or router at ``HOST_ENDPOINT``. A config naming any endpoint
    (a ``connect``, or a fixed ``listen`` port) is used exactly as given.
    """
    if cfg.connect or not _ephemeral_only(cfg.listen):
        return cfg
    return msgspec.structs.replace(cfg, connect=(HOST_ENDPOINT,))


def host_config(cfg: BusConfig) -> BusConfig:
    """The bus of the match host: it listens on ``HOST_ENDPOINT`` so part processes and the UI
    can join, unless ``cfg`` names a fixed listen endpoint or connects elsewhere."""
    if cfg.connect or not _ephemeral_only(cfg.listen):
        return cfg
    return msgspec.structs.replace(cfg, listen=(HOST_ENDPOINT,))


def router_config(cfg: BusConfig) -> BusConfig:
    """The bus of ``smallsize router``: router mode, listening on ``HOST_ENDPOINT`` unless ``cfg``
    names a fixed listen endpoint, and not connecting to its own endpoints (a profile shared with
    the clients names them in ``connect``); scouting stays as configured (multicast off by
    default)."""
    listen = (HOST_ENDPOINT,) if _ephemeral_only(cfg.listen) else cfg.listen
    connect = tuple(ep for ep in cfg.connect if ep not in listen)   # a shared profile's clients
    return msgspec.structs.replace(cfg, mode="router", listen=listen, connect=connect)


#: Payloads that no inbox could decode, in every session of this process (logged at a bounded rate).
decode_rejects = Rejects("smallsize.bus")


def _raw(payload: bytes) -> bytes:
    """What an inbox without a message type keeps: the payload itself."""
    return payload


class _Inbox:
    """Common part of inboxes: decoding and counters."""

    def __init__(self, kind: type | None) -> None:
        self.kind = kind
        self.received = 0
        self.decode_errors = 0
        self.last_error = ""
        self._lock = threading.Lock()
        self._decode: Callable[[bytes], Any] = _raw if kind is None else decoder(kind)

    def _offer(self, key: str, payload: bytes, decoded: dict | None = None) -> None:
        """Decode ``payload`` and store it. ``decoded``: what this payload gave inboxes of each
        kind it was already offered to (one put delivered to several local inboxes decodes
        once per message type; a decoded message is immutable, so they can share it)."""
        kind = self.kind
        if decoded is not None and kind in decoded:
            value = decoded[kind]
        else:
            try:
                value = self._decode(payload)
            except CodecError as exc:
                value = exc
            if decoded is not None:
                decoded[kind] = value
        if isinstance(value, CodecError):
            with self._lock:
                self.decode_errors += 1
                self.last_error = f"{key}: {value}"
            decode_rejects("decode", self.last_error)
            return
        with self._lock:
            self.received += 1
            self._store(key, value)

    def _store(self, key: str, value: Any) -> None:
        raise NotImplementedError


#: Distinct keys a wildcard ``Latest`` without a key set keeps at most; samples on further new
#: keys are dropped (counted in ``rejected_keys``), so junk on made-up keys cannot grow memory.
MAX_LATEST_KEYS = 256


class Latest(_Inbox, Generic[T]):
    """Keeps the newest value per key; ``take`` returns what changed since the last take.

    ``keys``: the only concrete keys kept (say, the goal keys of the robots on the field);
    samples on any other key are dropped and counted in ``rejected_keys``. Without ``keys`` at
    most ``MAX_LATEST_KEYS`` distinct keys are kept, the first ones seen. Either way the store is
    bounded whatever arrives.
    """

    def __init__(self, kind: type | None, keys: Iterable[str] | None = None) -> None:
        super().__init__(kind)
        self._values: dict[str, Any] = {}
        self._fresh: dict[str, Any] = {}
        self._keys = frozenset(keys) if keys is not None else None
        self.rejected_keys = 0

    def _accepts(self, key: str) -> bool:
        if self._keys is not None:
            return key in self._keys
        return key in self._values or len(self._values) < MAX_LATEST_KEYS

    def _offer(self, key: str, payload: bytes, decoded: dict | None = None) -> None:
        if self._accepts(key):
            _Inbox._offer(self, key, payload, decoded)
            return
        with self._lock:
            self.rejected_keys += 1

    def _store(self, key: str, value: Any) -> None:
        if not self._accepts(key):          # the cap filled up while this one was decoded
            self.rejected_keys += 1
            return
        self._values[key] = value
        self._fresh[key] = value

    def take(self) -> dict[str, T]:
        """Values that arrived since the previous call, newest per key."""
        with self._lock:
            fresh, self._fresh = self._fresh, {}
        return fresh

    def get(self, key: str) -> T | None:
        """The newest value seen on ``key`` (None if nothing arrived yet)."""
        with self._lock:
            return self._values.get(key)

    def values(self) -> dict[str, T]:
        """The newest value of every key seen so far."""
        with self._lock:
            return dict(self._values)


class Queue(_Inbox, Generic[T]):
    """Keeps every value in arrival order, up to ``maxlen`` (oldest dropped and counted)."""

    def __init__(self, kind: type | None, maxlen: int) -> None:
        super().__init__(kind)
        self._items: collections.deque[tuple[str, Any]] = collections.deque()
        self._arrived = threading.Condition(self._lock)
        self._waiters = 0       # threads in ``wait`` (a notify without one costs ~1 us a value)
        self.maxlen = maxlen
        self.overflowed = 0

    def _store(self, key: str, value: Any) -> None:
        if len(self._items) >= self.maxlen:
            self._items.popleft()
            self.overflowed += 1
        self._items.append((key, value))
        if self._waiters:
            self._arrived.notify_all()

    def wait(self, timeout_s: float) -> bool:
        """Block until something is waiting to be drained or ``timeout_s`` passed; whether it is."""
        with self._arrived:
            self._waiters += 1
            try:
                return self._arrived.wait_for(lambda: bool(self._items), timeout_s)
            finally:
                self._waiters -= 1

    def drain(self) -> list[tuple[str, T]]:
        """Everything that arrived since the previous drain, as (key, value) in arrival order."""
        with self._lock:
            items = list(self._items)
            self._items.clear()
        return items


class Request:
    """A query waiting in a ``Requests`` inbox; answer it once with ``reply``."""

    def __init__(self, query: Any) -> None:
        self._query = query
        self.key = str(query.key_expr)
        raw = query.payload
        self.payload = raw.to_bytes() if raw is not None else b""

    def reply(self, payload: bytes) -> None:
        """Send the answer and finish the query."""
        self._query.reply(self.key, payload)
        self._query.drop()


class Requests:
    """Queries to a queryable, held until the owner's loop answers them."""

    def __init__(self) -> None:
        self._items: collections.deque[Request] = collections.deque()

    def _offer(self, query: Any) -> None:
        self._items.append(Request(query))

    def drain(self) -> list[Request]:
        items = []
        while self._items:
            items.append(self._items.popleft())
        return items


_OPEN: set[Bus] = set()
_OPEN_LOCK = threading.Lock()


def close_open_buses() -> int:
    """Close every bus still open; returns how many were. Runs when the main thread ends."""
    with _OPEN_LOCK:
        buses = list(_OPEN)
    for bus in buses:
        bus.close()
    return len(buses)


def open_buses() -> int:
    """How many buses of this process are open."""
    with _OPEN_LOCK:
        return len(_OPEN)


# Zenoh delivers to Python callbacks on non-daemon threads that live as long as their session:
# a session left open keeps the interpreter waiting for them forever after the main thread ends
# (an error the code did not catch, a forgotten close). Closing every session as the main thread
# ends, before the interpreter joins its threads, lets such a process exit. Commands close their
# buses themselves; this is the backstop.
threading._register_atexit(close_open_buses)


class Bus:
    """One Zenoh session with publisher caching, inboxes and a local-delivery barrier.

    ``qos`` is how every put travels unless a put names its own; it may be reassigned (later puts
    declare publishers with the new setting). Use it as a context manager (or ``close`` it in a
    ``finally``): an open session's delivery threads keep a process alive.
    """

    def __init__(self, cfg: BusConfig | None = None, qos: Qos | None = None,
                 identity: str = "") -> None:
        self.config = cfg or BusConfig()
        self._qos = qos or Qos()
        self.callback_errors = 0
        self.last_callback_error = ""
        config = zenoh_config(self.config, identity)
        try:
            self._session = zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
        except zenoh.ZError as exc:
            raise BusError(f"cannot open the Zenoh session: {exc}") from None
        # what was asked of Zenoh, for inspection, without the password
        auth = config.get("transport", {}).get("auth", {}).get("usrpwd")
        if auth is not None:
            auth["password"] = "<redacted>"
        self.zenoh_config = config
        self._publishers: dict[tuple[str, Qos], Any] = {}
        self._default_pubs: dict[str, Any] = {}     # the publishers of ``qos``, by key
        self._inboxes: list[tuple[Any, _Inbox]] = []
        self._routes: dict[str, tuple[_Inbox, ...]] = {}   # key → the local inboxes it reaches
        self._direct: list[tuple[Any, Callable[[str, bytes], None]]] = []
        self._direct_routes: dict[str, list[Callable[[str, bytes], None]]] = {}
        self._declared: list[Any] = []
        self._delivery = threading.Lock()
        self._cond = threading.Condition(self._delivery)
        self._undelivered = 0   # local deliveries under way (settle)
        self._settling = 0      # threads in ``settle`` (a notify without one costs ~0.5 us)
        self._closed = False
        with _OPEN_LOCK:
            _OPEN.add(self)

    @property
    def qos(self) -> Qos:
        """How puts that name no qos travel."""
        return self._qos

    @qos.setter
    def qos(self, qos: Qos) -> None:
        self._qos = qos
        self._default_pubs = {}

    # --- publishing -------------------------------------------------------------------

    def put(self, key: str, payload: bytes, qos: Qos | None = None) -> None:
        """Publish raw bytes on ``key``, reliable, with ``qos`` (default: the bus's ``qos``)."""
        q = qos or self._qos
        # the bus's own qos is looked up by key alone (hashing a Qos costs ~1 us a put)
        pub = (self._default_pubs.get(key) if q is self._qos
               else self._publishers.get((key, q)))
        if pub is None:
            pub = self._session.declare_publisher(
                key, express=q.express,
                congestion_control=(zenoh.CongestionControl.BLOCK if q.congestion == "block"
                                    else zenoh.CongestionControl.DROP),
                reliability=zenoh.Reliability.RELIABLE,
                priority=getattr(zenoh.Priority, q.priority.upper()))
            self._publishers[(key, q)] = pub
            if q is self._qos:
                self._default_pubs[key] = pub
        pub.put(payload)            # Zenoh: other sessions' subscribers only
        local = self._routes.get(key)
        if local is None:
            local = self._local_route(key)
        if local:
            self._deliver(local, key, payload)
        direct = self._direct_routes.get(key)
        if direct is None:
            ke = zenoh.KeyExpr(key)
            direct = self._direct_routes[key] = [cb for expr, cb in self._direct
                                                 if expr.intersects(ke)]
        for callback in direct:
            self._dispatch(callback, key, payload)

    def publish(self, key: str, msg: Any, qos: Qos | None = None) -> None:
        """Encode a message with ``core.codec`` and publish it (``qos`` as for ``put``)."""
        self.put(key, encode(msg), qos)

    def _local_route(self, key: str) -> tuple[_Inbox, ...]:
        ke = zenoh.KeyExpr(key)
        route = self._routes[key] = tuple(inbox for expr, inbox in self._inboxes
                                          if expr.intersects(ke))
        return route

    def _deliver(self, inboxes: tuple[_Inbox, ...], key: str, payload: bytes) -> None:
        """This session's own sample into its inboxes, in the publisher's thread, decoded once
        per message type. Counted in ``_undelivered`` meanwhile, so that ``settle`` on another
        thread waits for a delivery under way; an inbox's failure is counted, never raised."""
        lock = self._delivery
        with lock:
            self._undelivered += 1
        try:
            decoded: dict = {}
            for inbox in inboxes:
                try:
                    inbox._offer(key, payload, decoded)
                except Exception as exc:  # a publisher must not see it
                    self.callback_errors += 1
                    self.last_callback_error = f"{key}: {type(exc).__name__}: {exc}"
        finally:
            with lock:
                self._undelivered -= 1
                if self._undelivered <= 0 and self._settling:
                    self._cond.notify_all()

    # --- subscribing ------------------------------------------------------------------

    def _subscribe(self, key: str, inbox: _Inbox) -> None:
        """Other sessions' samples reach ``inbox`` through a Zenoh subscriber, called on a
        thread of Zenoh's; this session's own are handed to it by the ``put`` that sends them
        (``_deliver``, in the publisher's thread: no Zenoh callback, no thread hand-off,
        docs/decisions.md), so a stage's output is in the next stage's inbox when its tick
        returns."""
        def on_remote(sample: Any) -> None:
            inbox._offer(str(sample.key_expr), sample.payload.to_bytes())

        self._declared.append(self._session.declare_subscriber(
            key, on_remote, allowed_origin=zenoh.Locality.REMOTE))
        self._inboxes.append((zenoh.KeyExpr(key), inbox))
        self._routes.clear()

    def latest(self, key: str, kind: type[T] | None = None,
               keys: Iterable[str] | None = None) -> Latest[T]:
        """Subscribe ``key`` (wildcards allowed), keeping the newest value per concrete key;
        with ``keys``, only those concrete keys (see ``Latest``)."""
        inbox: Latest[T] = Latest(kind, keys)
        self._subscribe(key, inbox)
        return inbox

    def queue(self, key: str, kind: type[T] | None = None, maxlen: int = 10_000) -> Queue[T]:
        """Subscribe ``key`` keeping every value in order (bounded by ``maxlen``)."""
        inbox: Queue[T] = Queue(kind, maxlen)
        self._subscribe(key, inbox)
        return inbox

    def subscribe(self, key: str, callback: Callable[[str, bytes], None]) -> None:
        """Call ``callback(key, payload)`` for every sample on ``key``, as soon as it arrives.

        For forwarding and latency-critical paths (serial bridge, radio forwarding, benchmarks).
        Samples from other sessions arrive on a Zenoh thread. Samples this session puts are handed
        over synchronously inside ``put``, in the publisher's thread, once they have left for
        remote subscribers: no thread hand-off, so a process that publishes and forwards (planner
        and radio in one match host) adds no scheduling delay. So the callback must be short and
        thread-safe, must not wait for a lock its own publishers may hold, and ``settle`` does not
        wait for it. An exception it raises is counted in ``callback_errors`` (message in
        ``last_callback_error``), never printed.
        """
        def on_sample(sample: Any) -> None:
            self._dispatch(callback, str(sample.key_expr), sample.payload.to_bytes())

        self._declared.append(self._session.declare_subscriber(
            key, on_sample, allowed_origin=zenoh.Locality.REMOTE))
        self._direct.append((zenoh.KeyExpr(key), callback))
        self._direct_routes.clear()

    def _dispatch(self, callback: Callable[[str, bytes], None], key: str, payload: bytes) -> None:
        try:
            callback(key, payload)
        except Exception as exc:  # neither a Zenoh thread nor a publisher may see it
            self.callback_errors += 1
            self.last_callback_error = f"{key}: {type(exc).__name__}: {exc}"

    def settle(self, timeout_s: float = 2.0) -> None:
        """Wait until every message this session published has reached its local inboxes.

        Lock-step simulation uses this after each stage so the next stage sees exactly what was
        sent, whatever Zenoh's delivery threads do.
        """
        if self._undelivered <= 0:     # the usual case: delivered inside put
            return
        deadline = time.monotonic() + timeout_s
        with self._cond:
            self._settling += 1
            try:
                while self._undelivered > 0:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise BusError(
                            f"bus.settle: local delivery did not finish in {timeout_s} s")
                    self._cond.wait(left)
            finally:
                self._settling -= 1

    # --- queries ----------------------------------------------------------------------

    def queryable(self, key: str) -> Requests:
        """Declare a queryable on ``key``; its queries wait in the returned inbox."""
        requests = Requests()
        self._declared.append(self._session.declare_queryable(key, requests._offer))
        return requests

    def query(self, key: str, payload: bytes, timeout_s: float = 2.0) -> list[bytes]:
        """Send a query and collect the answers' payloads (raises BusError on none)."""
        replies = self._session.get(key, payload=payload, timeout=timeout_s)
        out = []
        for reply in replies:
            if reply.ok is None:
                raise BusError(f"query {key}: error reply {reply.err.payload.to_string()}")
            out.append(reply.ok.payload.to_bytes())
        if not out:
            raise BusError(f"query {key}: no answer within {timeout_s} s")
        return out

    # --- lifetime ---------------------------------------------------------------------

    def peers(self) -> list[str]:
        """Zenoh ids of the peers this session is connected to."""
        return [str(z) for z in self._session.info.peers_zid()]

    def close(self) -> None:
        """Undeclare everything and close the session (its delivery threads end); idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            for entity in self._declared:
                entity.undeclare()
            for pub in self._publishers.values():
                pub.undeclare()
        finally:
            self._session.close()
            with _OPEN_LOCK:
                _OPEN.discard(self)

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def wait_for_peers(buses: Iterable[Bus], count: int, timeout_s: float = 5.0) -> None:
    """Block until each bus sees at least ``count`` peers (used when processes start up)."""
    deadline = time.monotonic() + timeout_s
    for bus in buses:
        while len(bus.peers()) < count:
            if time.monotonic() > deadline:
                raise BusError(f"bus: fewer than {count} peers after {timeout_s} s")
            time.sleep(0.01)

