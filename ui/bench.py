"""``smallsize bench ui``: a full field streamed to a page; how old the drawn state is, and what
each streamed message costs the server.

The load (``Feed``): 22 robots (both teams of division A) in a WorldState at 60 Hz, and for the
11 of our team a 50-sample RobotPlan, a RobotCommand, a RobotStatus and a wheel packet each period.

- ours: ``python -m ui.bench serve`` is a UI server process (``UiServer`` on its own bus session,
  joined to the feed's), exactly what ``smallsize ui`` runs. One page is open: Chromium through
  Playwright when both are installed (the page measures, at every animation frame, the age of the
  state on screen: now minus the instant that state reached the server), else a plain websocket
  client. The server process's own CPU time over the window, over the frames it streamed, is the
  cost per streamed message: Zenoh receive, fold, frame build, JSON, websocket send.
- the floor: ``python -m ui.bench floor`` is a bare aiohttp websocket server that sends a prebuilt
  message of the same size at the same rate to one client: the transport alone.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from core import patterns
from core.bus import Bus, BusConfig, free_tcp_port
from core.clock import NS_PER_S
from core.geometry import field
from core.keys import FieldKeys, TeamKeys
from core.msgs import (
    PlanSample,
    RobotCommand,
    RobotPlan,
    RobotState,
    RobotStatus,
    WorldState,
)
from core.packet import WheelPacket, encode_wheels

CHROMIUM = "/usr/bin/chromium"
#: Debian's Chromium under Playwright here: no sandbox (root), no GPU, nothing phoned home.
CHROMIUM_ARGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync")
TEAM = "blue"
PER_TEAM = 11
RATE_HZ = 60.0
PLAN_SAMPLES = 50
PLAN_PHASES = 180
SPEED_MPS = 0.5
WARMUP_S = 1.0
REPLY_TIMEOUT_S = 30.0


def launch_chromium(playwright):
    """Debian's Chromium driven by Playwright (which cannot fetch a browser of its own here)."""
    return playwright.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))


def wait_js(page, expression: str, timeout_s: float, every_s: float = 0.05):
    """Poll a JavaScript expression until it is truthy and return its value (Playwright's own
    ``wait_for_function`` evaluates strings, which the page's CSP forbids)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = page.evaluate(expression)
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"page: {expression!r} still false after {timeout_s:g} s")
        time.sleep(every_s)


class Feed:
    """Publishes a moving full field on ``bus`` at ``rate_hz`` from a thread (``start``/``stop``).

    Robot k of each team drives a circle of its own radius around the centre spot at 0.5 m/s;
    ``publish(t)`` sends one period's messages for the instant ``t_ns`` (monotonic clock). The
    plans (the next 2 s of each circle) are built once for ``PLAN_PHASES`` points of the circle
    and the nearest is sent, so the feed's own cost stays small beside what it measures.
    """

    def __init__(self, bus: Bus, team_keys: TeamKeys, rate_hz: float = RATE_HZ,
                 per_team: int = PER_TEAM, plan_samples: int = PLAN_SAMPLES,
                 division: str = "A") -> None:
        self.bus = bus
        self.keys = team_keys
        self.period_s = 1.0 / rate_hz
        self.per_team = per_team
        self.plan_samples = plan_samples
        g = field(division)
        self.radius_m = np.linspace(0.4, min(g.half_width_m, g.half_length_m) - 0.3, per_team)
        self.published = 0
        dt_s = np.linspace(0.0, 2.0, plan_samples)
        self._plans = []
        for r in self.radius_m.tolist():
            a = 2 * math.pi * np.arange(PLAN_PHASES)[:, None] / PLAN_PHASES + SPEED_MPS * dt_s / r
            self._plans.append([tuple(PlanSample(dt_s=d, x_m=r * math.cos(b), y_m=r * math.sin(b),
                                                 theta_rad=math.remainder(b + math.pi / 2,
                                                                          2 * math.pi))
                                      for d, b in zip(dt_s.tolist(), row, strict=True))
                                for row in a.tolist()])
        self._stop = threading.Event()
        self._started = self._stopped = 0.0
        self._thread: threading.Thread | None = None
        self._seq = 0

    def poses(self, t_ns) -> np.ndarray:
        """(..., 2, per_team, 3) x, y, θ of every robot (blue, then yellow) at ``t_ns`` (a
        number or an array of instants)."""
        t = np.asarray(t_ns, dtype=float)[..., None] / NS_PER_S
        out = np.empty((*t.shape[:-1], 2, self.per_team, 3))
        for side, sign in enumerate((1.0, -1.0)):
            a = sign * SPEED_MPS * t / self.radius_m + side * math.pi
            out[..., side, :, 0] = self.radius_m * np.cos(a)
            out[..., side, :, 1] = self.radius_m * np.sin(a)
            out[..., side, :, 2] = np.remainder(a + sign * math.pi / 2 + math.pi,
                                                2 * math.pi) - math.pi
        return out

    def publish(self, t_ns: int) -> None:
        """One period's messages for the instant ``t_ns``."""
        pose = self.poses(t_ns)
        self.bus.publish(self.keys.world, WorldState(t_ns=t_ns, robots=tuple(
            RobotState(team=team, robot_id=k, x_m=x, y_m=y, theta_rad=th, vx_mps=SPEED_MPS,
                       omega_radps=0.1)
            for side, team in enumerate(("blue", "yellow"))
            for k, (x, y, th) in enumerate(pose[side].tolist()))))
        self._seq = (self._seq + 1) % 0x10000
        phase = (SPEED_MPS * t_ns / NS_PER_S / self.radius_m) % (2 * math.pi)
        nearest = np.rint(phase / (2 * math.pi) * PLAN_PHASES).astype(int) % PLAN_PHASES
        for k, j in enumerate(nearest.tolist()):
            self.bus.publish(self.keys.plan(k), RobotPlan(t_ns=t_ns, robot_id=k,
                                                          samples=self._plans[k][j]))
            self.bus.publish(self.keys.command(k), RobotCommand(
                t_ns=t_ns, robot_id=k, vx_mps=SPEED_MPS, vy_mps=0.0, omega_radps=0.1))
            self.bus.publish(self.keys.status(k), RobotStatus(
                t_ns=t_ns, team=TEAM, robot_id=k, battery_v=15.8,
                wheel_speeds_radps=(10.0, -10.0, -10.0, 10.0), ball_in_dribbler=False,
                kicker_charged=True, watchdog_tripped=False, halted=False, packet_loss=0.01,
                last_seq=self._seq))
            self.bus.put(self.keys.wheels(k), encode_wheels(WheelPacket(
                team=TEAM, robot_id=k, seq=self._seq, host_time_ms=t_ns // 1_000_000,
                wheel_speeds_radps=(10.0, -10.0, -10.0, 10.0))))
        self.published += 1

    def _run(self) -> None:
        next_s = time.monotonic()
        while not self._stop.is_set():
            self.publish(time.monotonic_ns())
            next_s += self.period_s
            late = time.monotonic() - next_s
            if late > self.period_s:
                next_s = time.monotonic()
            self._stop.wait(max(0.0, next_s - time.monotonic()))

    @property
    def elapsed_s(self) -> float:
        """Wall time since ``start`` (until ``stop``)."""
        return (self._stopped or time.monotonic()) - self._started

    def start(self) -> Feed:
        self._started = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="ui-feed", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        if not self._stop.is_set():
            self._stopped = time.monotonic()
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)


# --- child processes ----------------------------------------------------------------------


def _serve(connect: str) -> None:
    """Child: a UI server on its own bus joined to ``connect``; answers start/stop on stdin."""
    from ui.config import UiConfig
    from ui.protocol import Shapes
    from ui.server import UiServer, UiThread

    cfg = UiConfig(port=0)
    with Bus(BusConfig(connect=(connect,))) as bus:
        server = UiServer(bus, cfg, field("A"), Shapes(robot_radius_m=patterns.ROBOT_RADIUS_M,
                                                       robot_front_cut_m=0.055,
                                                       ball_radius_m=patterns.BALL_RADIUS_M),
                          TEAM, FieldKeys(), TeamKeys(TEAM))
        with UiThread(server) as thread:
            url = thread.start()
            _answer({"url": url}, lambda: server.frames_sent,
                    lambda: statistics.median(server.build_samples or [0.0]))


def _floor(connect: str, size: int, rate_hz: float) -> None:
    """Child: the same subscriptions with callbacks that do nothing, and a bare websocket server
    sending a prebuilt ``size``-byte message at ``rate_hz``: what the server is built on."""
    from aiohttp import web

    from ui.stream import subscriptions

    bus = Bus(BusConfig(connect=(connect,)))
    for key in subscriptions(FieldKeys(), TeamKeys(TEAM)).values():
        bus.subscribe(key, lambda _key, _payload: None)

    payload = "x" * size
    sent = [0]
    ready = threading.Event()
    port = [0]

    async def ws_handler(request):
        ws = web.WebSocketResponse(compress=False)
        await ws.prepare(request)
        period = 1.0 / rate_hz
        next_t = time.monotonic()
        while not ws.closed:
            await ws.send_str(payload)
            sent[0] += 1
            next_t += period
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
        return ws

    async def main():
        app = web.Application()
        app.router.add_get("/ws", ws_handler)
        runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await runner.setup()
        site = web.TCPSite(runner, "127.0.0.1", 0)
        await site.start()
        port[0] = runner.addresses[0][1]
        ready.set()
        await asyncio.Event().wait()

    threading.Thread(target=lambda: asyncio.run(main()), daemon=True).start()
    ready.wait(10)
    try:
        _answer({"url": f"http://127.0.0.1:{port[0]}/"}, lambda: sent[0], lambda: 0.0)
    finally:
        bus.close()


def _answer(hello: dict, frames, build_us) -> None:
    """The child side of the protocol: hello line, then one reply per 'start' / 'stop' line."""
    print(json.dumps(hello), flush=True)
    for line in sys.stdin:
        print(json.dumps({"cpu_s": time.process_time(), "frames": frames(),
                          "build_us": build_us()}), flush=True)
        if line.strip() == "stop":
            return


class Child:
    """``python -m ui.bench ROLE ...`` as a child process: its hello, then marks on request."""

    def __init__(self, *args: str) -> None:
        self.p = subprocess.Popen([sys.executable, "-m", "ui.bench", *args],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                  cwd=Path(__file__).resolve().parents[1])
        self.hello = self._read()

    def _read(self) -> dict:
        got: list[str] = []
        reader = threading.Thread(target=lambda: got.append(self.p.stdout.readline()),
                                  daemon=True)
        reader.start()
        reader.join(REPLY_TIMEOUT_S)
        if not got or not got[0]:
            self.close()
            raise RuntimeError(f"bench ui: child {self.p.args[3:]} did not answer")
        return json.loads(got[0])

    def ask(self, what: str) -> dict:
        self.p.stdin.write(what + "\n")
        self.p.stdin.flush()
        return self._read()

    def close(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
        self.p.wait()


def _per_message_us(a: dict, b: dict) -> tuple[float, int]:
    frames = b["frames"] - a["frames"]
    return (round((b["cpu_s"] - a["cpu_s"]) / frames * 1e6, 1) if frames else math.inf), frames


# --- the two measurements ------------------------------------------------------------------


async def _client_window(url: str, seconds: float, box: dict) -> None:
    """A plain websocket client on ``url`` for ``seconds``, counting frames into ``box``."""
    import aiohttp

    box.update(frames_received=0, frame_bytes=0)
    async with aiohttp.ClientSession() as session, session.ws_connect(url + "ws") as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                msg = await asyncio.wait_for(ws.receive(), timeout=1.0)
            except TimeoutError:
                continue
            if msg.type.name != "TEXT":
                break
            box["frames_received"] += 1
            box["frame_bytes"] = len(msg.data)


def _browser():
    """(playwright context manager, browser) or (None, reason) when no browser can run."""
    if not Path(CHROMIUM).exists():
        return None, f"no {CHROMIUM}"
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return None, "playwright is not installed (dev extra)"
    pw = sync_playwright().start()
    return pw, launch_chromium(pw)


def run(seconds: float = 5.0, quick: bool = False, browser: bool = True) -> dict:
    """One JSON-able result: the page's view and the server's cost, beside the floor's.

    ``browser`` False (or no Chromium / Playwright) puts a plain websocket client in the page's
    place: the cost figures stand, the page-age figures are None.
    """
    if quick:
        seconds = 1.5
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    result: dict = {"robots": 2 * PER_TEAM, "rate_hz": RATE_HZ, "seconds": seconds,
                    "plan_samples": PLAN_SAMPLES}
    pw, browser = _browser() if browser else (None, "not asked for")
    if pw is None:
        print(f"bench ui: no browser ({browser}); a plain websocket client stands in for the "
              "page, so there is no page-age figure", file=sys.stderr)
    try:
        with Bus(BusConfig(listen=(endpoint,))) as bus:
            feed = Feed(bus, TeamKeys(TEAM)).start()
            child = Child("serve", "--connect", endpoint)
            try:
                url = child.hello["url"]
                if pw is not None:
                    seen: dict = {}
                    a, b = _page_window_measured(url, seconds, browser, child, seen)
                else:
                    a, b, seen = _client_measured(url, seconds, child)
                child.ask("stop")
            finally:
                child.close()
            floor = Child("floor", "--connect", endpoint, "--bytes", str(seen["frame_bytes"]),
                           "--rate", str(RATE_HZ))
            try:
                fa, fb, _ = _client_measured(floor.hello["url"], seconds, floor)
                floor.ask("stop")
            finally:
                floor.close()
                feed.stop()
        ours_us, frames = _per_message_us(a, b)
        floor_us, _ = _per_message_us(fa, fb)
    finally:
        if pw is not None:
            browser.close()
            pw.stop()
    ages = seen.get("ages") or {}
    result.update({
        "page": f"chromium {browser.version}" if pw is not None else "websocket client",
        "page_age_ms_p50": _r(ages.get("p50")), "page_age_ms_p95": _r(ages.get("p95")),
        "page_age_ms_max": _r(ages.get("max")), "page_age_samples": ages.get("n", 0),
        "frame_bytes": seen["frame_bytes"],
        "frames_streamed_per_s": round(frames / seconds, 1),
        "frames_received_per_s": round(seen["frames_received"] / seconds, 1),
        "frame_build_us_median": round(b["build_us"], 1),
        "server_cpu_us_per_message": ours_us, "floor_cpu_us_per_message": floor_us,
        "ratio_to_floor": round(ours_us / floor_us, 2) if floor_us else None,
        "feed_hz": round(feed.published / feed.elapsed_s, 1),
    })
    return result


def _r(v: float | None) -> float | None:
    return None if v is None else round(v, 1)


def _page_window_measured(url: str, seconds: float, browser, child: Child, seen: dict):
    """A Chromium page on ``url``: the child's CPU marks around the measured window."""
    page = browser.new_page(viewport={"width": 1366, "height": 768})
    try:
        page.goto(url)
        wait_js(page, "window.smallsize && smallsize.drawn && smallsize.drawn.robots.length > 0",
                15.0)
        time.sleep(min(WARMUP_S, seconds))
        page.evaluate("smallsize.resetAges()")
        c0 = page.evaluate("smallsize.counts()")
        a = child.ask("start")
        time.sleep(seconds)
        b = child.ask("mark")
        c1 = page.evaluate("smallsize.counts()")
        seen.update(ages=page.evaluate("smallsize.ageStats()"),
                    frames_received=c1["received"] - c0["received"],
                    frame_bytes=page.evaluate("smallsize.frameBytes"))
        return a, b
    finally:
        page.close()


def _client_measured(url: str, seconds: float, child: Child):
    """A websocket client on ``url`` (in a thread): the child's CPU marks around the window."""
    box: dict = {}
    warmup = min(WARMUP_S, seconds)
    thread = threading.Thread(target=lambda: asyncio.run(
        _client_window(url, seconds + warmup + 0.5, box)), daemon=True)
    thread.start()
    time.sleep(warmup)
    a, n0 = child.ask("start"), box.get("frames_received", 0)
    time.sleep(seconds)
    b, n1 = child.ask("mark"), box.get("frames_received", 0)
    thread.join(seconds + 10)
    return a, b, {"frames_received": n1 - n0, "frame_bytes": box.get("frame_bytes", 0)}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m ui.bench")
    sub = parser.add_subparsers(dest="role", required=True)
    p = sub.add_parser("serve")
    p.add_argument("--connect", required=True)
    p = sub.add_parser("floor")
    p.add_argument("--connect", required=True)
    p.add_argument("--bytes", type=int, required=True)
    p.add_argument("--rate", type=float, default=RATE_HZ)
    args = parser.parse_args(argv)
    if args.role == "serve":
        _serve(args.connect)
    else:
        _floor(args.connect, args.bytes, args.rate)


if __name__ == "__main__":
    main()
