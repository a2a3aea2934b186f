"""The web view's server (aiohttp): one static page, and a websocket per open page.

From the first page on, the server subscribes to what an operator looks at
(``ui.stream.subscriptions``), keeps the newest payload of each key as it arrives (arrival times
kept, nothing decoded on Zenoh's threads) and, at up to ``ui.rate_hz``, folds them into
``ui.stream.StreamState`` and sends one JSON ``Frame`` to every page: the same bytes to all, built
once. A page that cannot keep up gets the newest frame when it is ready again (older ones are
dropped and counted), so no page slows another or the stack. When nothing changed a frame still
goes out every ``HEARTBEAT_NS`` so a page can tell a quiet stack from a dead link.

Actions from the page are checked by ``ui.protocol.parse_action`` and carried out on the bus:
goals on ``{team}/planner/goal/{id}``, our team's stop on ``{team}/operator``, referee commands
through the internal referee hook or to a game's internal referee (when there is one), simulator
and replay control as queries to their queryables. Every action gets a ``Reply``; a rejected one
carries the reason.

Security: the server listens on 127.0.0.1 unless configured otherwise; with a token (always when
listening elsewhere) the websocket needs ``?token=``; a websocket opened by a page of another
origin is refused, so no web page in the operator's browser can drive the robots.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import contextlib
import errno
import hmac
import ipaddress
import logging
import os
import secrets
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web

from core import codec
from core.bus import Bus, BusError
from core.clock import NS_PER_S
from core.config import ConfigError
from core.geometry import FieldGeometry, wrap_angle
from core.keys import FieldKeys, TeamKeys
from core.msgs import (
    MotionGoal,
    OperatorCommand,
    PoseGoal,
    RefCommand,
    ReplayControl,
    ReplayState,
    SimControl,
    SimControlReply,
    Team,
)
from ui.config import UiConfig
from ui.protocol import (
    MAX_ACTION_BYTES,
    AnyAction,
    FieldCheck,
    GoalAction,
    Hello,
    OperatorAction,
    RefereeAction,
    Rejected,
    ReplayAction,
    Reply,
    Shapes,
    SimAction,
    encode,
    parse_action,
)
from ui.referee import GameRefereeLink, InternalReferee
from ui.stream import WORLD_FRESH_NS, StreamState, subscriptions

log = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "static"
HEARTBEAT_NS = NS_PER_S // 2
IDLE_NS = NS_PER_S // 10
QUERY_TIMEOUT_S = 0.5
ACTIONS_PER_S = 50.0          # per page; bursts up to ACTION_BURST
ACTION_BURST = 100.0
LOG_EVERY_S = 5.0
HEADERS = {"Cache-Control": "no-cache", "X-Frame-Options": "DENY",
           "Content-Security-Policy": "default-src 'self'; img-src 'self' data:"}


def is_loopback_host(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def resolve_token(cfg: UiConfig, environ: dict[str, str] | os._Environ = os.environ) -> str | None:
    """The token pages must present: from ``cfg.token_env`` if set there, else a random one when
    the server listens beyond loopback, else None (loopback needs none)."""
    token = environ.get(cfg.token_env, "") if cfg.token_env else ""
    if token:
        return token
    return None if is_loopback_host(cfg.host) else secrets.token_urlsafe(18)


class _RateLog:
    """Logs the first event and then at most one line per ``LOG_EVERY_S`` with the count."""

    def __init__(self, what: str) -> None:
        self.what = what
        self.count = 0
        self._logged = 0
        self._next = 0.0

    def __call__(self, reason: str) -> None:
        self.count += 1
        now = time.monotonic()
        if now >= self._next:
            log.warning("ui: %s (%d since start, %d since last line): %s", self.what, self.count,
                        self.count - self._logged, reason)
            self._logged = self.count
            self._next = now + LOG_EVERY_S


@dataclass(eq=False)
class _Page:
    """One connected page: its socket, the newest frame waiting for it, its action budget."""

    ws: web.WebSocketResponse
    ready: asyncio.Event = field(default_factory=asyncio.Event)
    pending: str | None = None
    sent: int = 0
    dropped: int = 0
    budget: float = ACTION_BURST
    budget_t: float = field(default_factory=time.monotonic)

    def offer(self, data: str) -> None:
        if self.pending is not None:
            self.dropped += 1
        self.pending = data
        self.ready.set()

    def spend(self) -> bool:
        """Take one action from the budget (refilled at ACTIONS_PER_S); False when empty."""
        now = time.monotonic()
        self.budget = min(ACTION_BURST, self.budget + (now - self.budget_t) * ACTIONS_PER_S)
        self.budget_t = now
        if self.budget < 1.0:
            return False
        self.budget -= 1.0
        return True


class UiServer:
    """The server of one team's view; ``serve`` runs it, ``UiThread`` runs it beside a loop.

    ``bus`` may be shared with the stages of the same process (``smallsize match``): the server
    only puts from its own thread and reads through callbacks that copy bytes.
    """

    def __init__(self, bus: Bus, cfg: UiConfig, geometry: FieldGeometry, shapes: Shapes,
                 team: Team, field_keys: FieldKeys, team_keys: TeamKeys,
                 referee: InternalReferee | GameRefereeLink | None = None,
                 token: str | None = None) -> None:
        if not is_loopback_host(cfg.host) and not token:
            raise ConfigError(f"ui.host {cfg.host!r} is not a loopback address: serving the "
                              f"field's network needs a token (set {cfg.token_env or 'a token'})")
        self.bus = bus
        self.cfg = cfg
        self.geometry = geometry
        self.shapes = shapes
        self.team = team
        self.field_keys = field_keys
        self.team_keys = team_keys
        self.referee = referee
        self.token = token
        self.state = StreamState(team=team, plan_points=cfg.plan_points)
        self.port = cfg.port
        self.port_note = ""
        self.frames_sent = 0
        self.build_samples: collections.deque[float] = collections.deque(maxlen=2000)
        self.reject_log = _RateLog("rejected page action")
        self.bad_payload_log = _RateLog("dropped bus payload")
        self.pages: set[_Page] = set()
        self._hello = encode(Hello(
            team=team, geometry=geometry,
            lines=tuple((a[0], a[1], b[0], b[1]) for _, a, b in geometry.line_segments()),
            shapes=shapes, internal_referee=referee is not None,
            rate_hz=cfg.rate_hz)).decode()
        self._lock = threading.Lock()
        self._incoming: dict[str, tuple[str, bytes, int, int]] = {}
        self._world_rx_mono_ns = -WORLD_FRESH_NS - 1
        self._loop: asyncio.AbstractEventLoop | None = None
        self._new_state: asyncio.Event | None = None
        self._subscribed = False
        self._queries = concurrent.futures.ThreadPoolExecutor(2, thread_name_prefix="ui-query")

    @property
    def url(self) -> str:
        """The address to open (with the token when one is needed)."""
        host = self.cfg.host
        shown = f"[{host}]" if ":" in host else host
        query = f"?token={self.token}" if self.token else ""
        return f"http://{shown}:{self.port}/{query}"

    # --- bus in ---------------------------------------------------------------------------

    def _subscribe(self) -> None:
        """Subscribe when the first page opens: a view nobody watches costs the stack nothing."""
        if not self._subscribed:
            self._subscribed = True
            for name, key in subscriptions(self.field_keys, self.team_keys).items():
                self.bus.subscribe(key, self._receiver(name))

    def _receiver(self, name: str):
        def receive(key: str, payload: bytes) -> None:
            mono = time.monotonic_ns()
            stamp = (name, payload, time.time_ns(), mono)
            with self._lock:
                self._incoming[key] = stamp
            if name == "world":
                self._world_rx_mono_ns = mono
            # a new drawn state goes out at once (rate permitting); truth is drawn without a world
            if name == "world" or (name == "truth"
                                   and mono - self._world_rx_mono_ns > WORLD_FRESH_NS):
                self._wake()
        return receive

    def _wake(self) -> None:
        loop, event = self._loop, self._new_state
        if loop is not None and event is not None:
            with contextlib.suppress(RuntimeError):      # the loop is closing
                loop.call_soon_threadsafe(event.set)

    def _fold(self) -> None:
        """Hand the newest payload of every key that arrived since the last call to the state."""
        with self._lock:
            incoming, self._incoming = self._incoming, {}
        for key, (name, payload, wall, mono) in incoming.items():
            if not self.state.offer(name, key, payload, wall, mono):
                self.bad_payload_log(self.state.last_error)

    # --- the stream -----------------------------------------------------------------------

    def tick(self, now_wall_ns: int, now_mono_ns: int, last_sent_mono_ns: int) -> bool:
        """One stream period: fold the bus, repeat the referee, send a frame if due; True if
        one was sent."""
        t0 = time.perf_counter()
        if self.referee is not None:
            self.referee.tick(now_wall_ns)
        if not self.pages:      # nobody looks: the newest payload per key waits, undecoded
            return False
        self._fold()
        if not (self.state.changed
                                  or now_mono_ns - last_sent_mono_ns >= HEARTBEAT_NS):
            return False
        data = encode(self.state.frame(now_wall_ns, now_mono_ns, len(self.pages))).decode()
        for page in self.pages:
            page.offer(data)
        self.frames_sent += 1
        self.state.build_us = (time.perf_counter() - t0) * 1e6
        self.build_samples.append(self.state.build_us)
        return True

    async def _stream(self) -> None:
        """Send a frame when a new drawn state arrives, at most ``rate_hz`` often, and at least
        every ``IDLE_NS`` while anything else changes (or a heartbeat is due)."""
        period_ns = round(NS_PER_S / self.cfg.rate_hz)
        event = self._new_state = asyncio.Event()
        last_sent = 0
        while True:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(event.wait(), IDLE_NS / NS_PER_S)
            event.clear()
            wait_ns = last_sent + period_ns - time.monotonic_ns()
            if wait_ns > 0:
                await asyncio.sleep(wait_ns / NS_PER_S)
            now = time.monotonic_ns()
            if self.tick(time.time_ns(), now, last_sent):
                last_sent = now

    async def _poll(self) -> None:
        """Ask the simulator's and a replay's state every ``control_poll_s``."""
        loop = asyncio.get_running_loop()
        while True:
            sim, replay = await asyncio.gather(
                loop.run_in_executor(self._queries, self._ask_sim, SimControl(op="state")),
                loop.run_in_executor(self._queries, self._ask_replay,
                                     ReplayControl(op="state")))
            if sim != self.state.sim:
                self.state.sim = sim
                self.state.changed = True
            self.state.set_replay(replay, time.monotonic_ns())
            await asyncio.sleep(self.cfg.control_poll_s)

    def _ask(self, key: str, request, kind):
        try:
            return codec.decode(kind, self.bus.query(key, codec.encode(request),
                                                     timeout_s=QUERY_TIMEOUT_S)[0])
        except (BusError, codec.CodecError):
            return None

    def _ask_sim(self, request: SimControl) -> SimControlReply | None:
        return self._ask(self.field_keys.sim_control, request, SimControlReply)

    def _ask_replay(self, request: ReplayControl) -> ReplayState | None:
        return self._ask(self.field_keys.replay_control, request, ReplayState)

    # --- actions --------------------------------------------------------------------------

    def _field_check(self) -> FieldCheck:
        world, truth = self.state.world, self.state.truth
        robots = (world.robots if world is not None
                  else truth.robots if truth is not None else ())
        return FieldCheck(geometry=self.geometry, robot_radius_m=self.shapes.robot_radius_m,
                          team=self.team,
                          on_field=frozenset(r.robot_id for r in robots if r.team == self.team))

    async def act(self, text: str) -> Reply:
        """Carry out one action from a page; the reply says whether it was done and why not."""
        kind, req = "?", 0
        try:
            action = parse_action(text, self._field_check())
            kind, req = type(action).__struct_config__.tag, action.req
            await self._do(action)
        except Rejected as exc:
            self.reject_log(str(exc))
            return Reply(req=req, action=kind, ok=False, reason=str(exc))
        return Reply(req=req, action=kind, ok=True)

    async def _do(self, action: AnyAction) -> None:
        t_ns = self.state.ref_ns
        if isinstance(action, GoalAction):
            goal = MotionGoal(t_ns=t_ns, robot_id=action.robot_id, target=PoseGoal(
                x_m=action.x_m, y_m=action.y_m, theta_rad=wrap_angle(action.theta_rad)))
            self.bus.publish(self.team_keys.goal(action.robot_id), goal)
        elif isinstance(action, OperatorAction):
            self.bus.publish(self.team_keys.operator, OperatorCommand(t_ns=t_ns,
                                                                      stop=action.stop))
        elif isinstance(action, RefereeAction):
            if self.referee is None:
                raise Rejected("no internal referee here: the game controller referees this "
                               "field")
            game = self.referee.command(RefCommand[action.command], t_ns, time.time_ns())
            if game is not None:         # a game's referee publishes its ruling itself
                self.state.game = game
                self.state.changed = True
        elif isinstance(action, SimAction):
            request = SimControl(op=action.op, steps=action.steps, speed=action.speed)
            reply = await self._query(self._ask_sim, request, self.field_keys.sim_control,
                                      "simulator")
            if action.op == "reset" and self.referee is not None:
                self.referee.restart(t_ns)      # a game's referee starts it over too
            self.state.sim = reply
            self.state.changed = True
        elif isinstance(action, ReplayAction):
            request = ReplayControl(op=action.op, position_s=action.position_s,
                                    speed=action.speed)
            reply = await self._query(self._ask_replay, request,
                                      self.field_keys.replay_control, "replay")
            self.state.set_replay(reply, time.monotonic_ns())

    async def _query(self, ask, request, key: str, what: str):
        reply = await asyncio.get_running_loop().run_in_executor(self._queries, ask, request)
        if reply is None:
            raise Rejected(f"no {what} answers on {key}")
        if not reply.ok:
            raise Rejected(f"the {what} refused {request.op}: {reply.error}")
        return reply

    # --- http -----------------------------------------------------------------------------

    def _allowed(self, request: web.Request) -> str:
        """Why this websocket request is refused ('' when it is not)."""
        if self.token is not None and not hmac.compare_digest(
                request.query.get("token", "").encode(), self.token.encode()):
            return "missing or wrong token"
        origin = request.headers.get("Origin")
        if origin is not None and urlsplit(origin).netloc != request.host:
            return f"page of another origin ({origin})"
        return ""

    async def _index(self, _request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / "index.html", headers=HEADERS)

    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        refused = self._allowed(request)
        if refused:
            self.reject_log(f"websocket refused: {refused}")
            status = 401 if "token" in refused else 403
            return web.Response(status=status, text=f"smallsize ui: {refused}\n")
        # no permessage-deflate: at 60 frames/s it costs the server more than the stream itself
        ws = web.WebSocketResponse(heartbeat=5.0, max_msg_size=MAX_ACTION_BYTES * 4,
                                   compress=False)
        await ws.prepare(request)
        self._subscribe()
        await ws.send_str(self._hello)
        page = _Page(ws)
        sender = asyncio.create_task(self._send_loop(page))
        self.pages.add(page)
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    reply = (await self.act(msg.data) if page.spend() else
                             self._refuse(f"more than {ACTIONS_PER_S:g} actions per second"))
                elif msg.type == WSMsgType.BINARY:
                    reply = self._refuse("binary message: actions are JSON text")
                else:
                    break
                await ws.send_str(encode(reply).decode())
        finally:
            self.pages.discard(page)
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await sender
        return ws

    def _refuse(self, reason: str) -> Reply:
        self.reject_log(reason)
        return Reply(req=0, action="?", ok=False, reason=reason)

    async def _send_loop(self, page: _Page) -> None:
        with contextlib.suppress(ConnectionError, RuntimeError):
            while not page.ws.closed:
                await page.ready.wait()
                page.ready.clear()
                data, page.pending = page.pending, None
                if data is not None:
                    await page.ws.send_str(data)
                    page.sent += 1

    def app(self) -> web.Application:
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._websocket)
        app.router.add_static("/static/", STATIC, append_version=False)
        return app

    async def _listen(self, runner: web.AppRunner) -> None:
        """Listen on ``ui.host``:``ui.port``; a port in use gives way to a free one (said in
        ``port_note``), since the printed URL is what an operator opens."""
        for port in (self.cfg.port, 0) if self.cfg.port else (0,):
            site = web.TCPSite(runner, self.cfg.host, port)
            try:
                await site.start()
            except OSError as exc:
                if port and exc.errno == errno.EADDRINUSE:
                    self.port_note = f"port {port} is in use, took a free one"
                    continue
                raise ConfigError(f"ui.host/ui.port: cannot listen on {self.cfg.host}:{port}: "
                                  f"{exc.strerror or exc}") from None
            self.port = runner.addresses[0][1]
            return

    async def serve(self, stop: asyncio.Event, ready=lambda: None) -> None:
        """Listen, stream and poll until ``stop`` is set; ``ready()`` once listening."""
        runner = web.AppRunner(self.app(), access_log=None, handle_signals=False)
        await runner.setup()
        try:
            await self._listen(runner)
            self._loop = asyncio.get_running_loop()
            ready()
            tasks = [asyncio.create_task(self._stream()), asyncio.create_task(self._poll())]
            try:
                await stop.wait()
            finally:
                for task in tasks:
                    task.cancel()
                await asyncio.gather(*tasks, return_exceptions=True)
                for page in list(self.pages):
                    await page.ws.close(code=1001, message=b"server stopping")
        finally:
            await runner.cleanup()
            self._queries.shutdown(wait=False, cancel_futures=True)


class UiThread:
    """Runs a ``UiServer`` on its own asyncio loop in a thread beside the caller's loop."""

    def __init__(self, server: UiServer) -> None:
        self.server = server
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

    def start(self, timeout_s: float = 10.0) -> str:
        """Start serving; returns the URL once listening (raises what stopped it starting)."""
        self._thread = threading.Thread(target=self._main, name="ui", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise ConfigError(f"ui: the server did not start within {timeout_s:g} s")
        if self._error is not None:
            raise self._error
        return self.server.url

    def _main(self) -> None:
        asyncio.run(self._run())

    async def _run(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        try:
            await self.server.serve(self._stop, self._ready.set)
        except BaseException as exc:  # handed to the starting thread
            self._error = exc
        finally:
            self._ready.set()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop serving and wait for the thread (at most ``timeout_s``)."""
        if self._loop is not None and self._stop is not None and not self._loop.is_closed():
            with contextlib.suppress(RuntimeError):
                self._loop.call_soon_threadsafe(self._stop.set)
        if self._thread is not None:
            self._thread.join(timeout_s)

    def __enter__(self) -> UiThread:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
