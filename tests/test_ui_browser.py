"""The page in real Chromium (Debian's, driven by Playwright): against ``smallsize match`` on the
embedded simulator, and against a full field streamed at 60 Hz.

Positions are checked in the canvas pixels the page drew, found by colour, against the sim's truth
at the instant the page says it drew, through this file's own field-to-pixel mapping (the page's
contract: the area inside the boundary walls fitted to the canvas and centred, +x right, +y up).
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
from support import REPO, free_port
from test_ui_server import FakeReplay, wait_for

from control.config import RobotConfig
from core.bus import Bus, BusConfig, wait_for_peers
from core.geometry import FieldGeometry, field
from core.keys import FieldKeys, TeamKeys
from core.msgs import GameState, MotionGoal, OperatorCommand, PoseGoal, RefCommand, SimTruth
from sim.formation import line_up
from ui.bench import CHROMIUM, Child, Feed, launch_chromium, wait_js

pytestmark = [pytest.mark.slow, pytest.mark.alone]

FIELD = FieldKeys()
KEYS = TeamKeys("blue")
ROBOT = RobotConfig()
VIEWPORT = {"width": 1400, "height": 800}
FIELD_PX = 1000                         # errors are stated for a field drawn 1000 px wide
ARTIFACTS = Path(os.environ.get("SMALLSIZE_ARTIFACTS", REPO / "reports" / "artifacts"))
# fill colours of the page (ui/static/app.js COLOR), BGR
BLUE_BGR = (255, 123, 47)
YELLOW_BGR = (26, 211, 255)
HALT_BAR_S = 2.0                        # sim/scenarios/referee_halt.toml: halted within 2 s
HALT_SPEED_MPS = 0.01                   # sim.scenario.HaltCheck's default bar


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists():
        message = (f"{CHROMIUM} is missing: `apt-get install -y chromium` (make test installs "
                   "it)")
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    from playwright.sync_api import sync_playwright
    with sync_playwright() as pw:
        b = launch_chromium(pw)
        yield b
        b.close()


def new_page(browser, url: str):
    """A page in a context of its own (its own renderer, as another laptop would be)."""
    page = browser.new_page(viewport=VIEWPORT, device_scale_factor=1)
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.errors = errors
    page.goto(url)
    wait_js(page, "window.smallsize && smallsize.drawn && smallsize.drawn.robots.length > 0",
            20)
    return page


# --- the field as this test maps it ----------------------------------------------------------


@dataclass(frozen=True)
class View:
    """The page's layout contract, computed here independently of the page's code."""

    geometry: FieldGeometry
    width: int
    height: int

    @property
    def scale(self) -> float:
        ox, oy = self.geometry.outer_extent_m()
        return min(self.width / (2 * ox), self.height / (2 * oy))

    def to_px(self, x_m: float, y_m: float) -> tuple[float, float]:
        return self.width / 2 + x_m * self.scale, self.height / 2 - y_m * self.scale

    def per_1000(self, px: float) -> float:
        """A distance in canvas pixels as pixels of a field drawn 1000 px wide."""
        return px * FIELD_PX / (2 * self.geometry.outer_extent_m()[0] * self.scale)


def robot_blobs(image: np.ndarray, bgr: tuple[int, int, int], radius_px: float) -> np.ndarray:
    """Centres (N, 2) of robot-sized shapes of one fill colour: the centre of each shape's
    smallest enclosing circle, which is the robot circle (the flat front cuts < half of it)."""
    mask = np.all(np.abs(image.astype(int) - bgr) <= 40, axis=2).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out = []
    for c in contours:
        (cx, cy), r = cv2.minEnclosingCircle(c)
        if 0.75 * radius_px <= r <= 1.3 * radius_px:
            out.append((cx, cy))
    return np.array(out).reshape(-1, 2)


def snapshot(page) -> tuple[np.ndarray, dict]:
    """The canvas and the state it shows, read in one JavaScript turn (so they agree)."""
    snap = page.evaluate("smallsize.snapshot()")
    png = np.frombuffer(__import__("base64").b64decode(snap["png"].split(",", 1)[1]), np.uint8)
    return cv2.imdecode(png, cv2.IMREAD_COLOR), snap


class Truth:
    """Every SimTruth of the run, and the pose of each robot at any instant between them."""

    def __init__(self, bus: Bus) -> None:
        self._queue = bus.queue(FIELD.sim_truth, SimTruth, maxlen=100_000)
        self.samples: list[SimTruth] = []

    def collect(self) -> list[SimTruth]:
        self.samples.extend(m for _, m in self._queue.drain())
        return self.samples

    @property
    def last(self) -> SimTruth:
        wait_for(self.collect, 10, "sim truth")
        return self.samples[-1]

    def at(self, t_ns: int) -> dict[tuple[str, int], tuple[float, float]]:
        """(x, y) of every robot at ``t_ns``, linear between the two samples around it."""
        samples = wait_for(lambda: [s for s in self.collect() if s.t_ns >= t_ns] and
                           self.samples, 5, f"truth past {t_ns}")
        after = next(k for k, s in enumerate(samples) if s.t_ns >= t_ns)
        b = samples[after]
        a = samples[after - 1] if after and b.t_ns > t_ns else b
        f = 0.0 if b.t_ns == a.t_ns else (t_ns - a.t_ns) / (b.t_ns - a.t_ns)
        pa = {(r.team, r.robot_id): (r.x_m, r.y_m) for r in a.robots}
        return {(r.team, r.robot_id): (pa[(r.team, r.robot_id)][0] * (1 - f) + r.x_m * f,
                                       pa[(r.team, r.robot_id)][1] * (1 - f) + r.y_m * f)
                for r in b.robots}

    def speeds(self, since_ns: int) -> list[tuple[int, float]]:
        """(t_ns, fastest robot's speed) of every sample from ``since_ns`` on."""
        return [(s.t_ns, max(math.hypot(r.vx_mps, r.vy_mps) for r in s.robots))
                for s in self.collect() if s.t_ns >= since_ns]


@dataclass
class Match:
    proc: subprocess.Popen
    url: str
    bus: Bus
    truth: Truth
    geometry: FieldGeometry
    log: list[str]

    def send(self, robot_id: int, x: float, y: float, theta: float = 0.0) -> None:
        self.bus.publish(KEYS.goal(robot_id), MotionGoal(
            t_ns=self.truth.last.t_ns, robot_id=robot_id,
            target=PoseGoal(x_m=x, y_m=y, theta_rad=theta)))


@pytest.fixture(scope="class")
def match():
    ep = f"tcp/127.0.0.1:{free_port()}"
    # exact detections: what is measured is the page's drawing, not the tracker's noise
    proc = subprocess.Popen([sys.executable, "-m", "host.cli", "match", "--set",
                             f'bus.listen=["{ep}"]', "--set", "ui.port=0",
                             "--set", "realism=none"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    log: list[str] = []
    threading.Thread(target=lambda: log.extend(proc.stderr), daemon=True).start()
    threading.Thread(target=lambda: log.extend(proc.stdout), daemon=True).start()
    bus = Bus(BusConfig(connect=(ep,)))
    try:
        line = wait_for(lambda: next((x for x in log if "UI at http://" in x), None), 30,
                        "the match to print its UI's URL")
        url = re.search(r"(http://\S+)", line).group(1)
        wait_for_peers([bus], 1, timeout_s=10)
        m = Match(proc, url, bus, Truth(bus), field("B"), log)
        wait_for(m.truth.collect, 10, "sim truth")
        yield m
    finally:
        bus.close()
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture(scope="class")
def page(browser, match):
    p = new_page(browser, match.url)
    yield p
    assert not p.errors, p.errors
    p.close()


def canvas_view(page, geometry: FieldGeometry) -> tuple[View, dict]:
    box = page.evaluate("(() => { const r = document.getElementById('field')"
                        ".getBoundingClientRect(); const c = document.getElementById('field');"
                        " return {left: r.left, top: r.top, w: c.width, h: c.height}; })()")
    return View(geometry, box["w"], box["h"]), box


def click_field(page, box: dict, view: View, x: float, y: float) -> None:
    px, py = view.to_px(x, y)
    page.mouse.click(box["left"] + px, box["top"] + py)


def wait_still(match: Match, timeout_s: float = 15.0) -> None:
    t0 = match.truth.last.t_ns
    wait_for(lambda: (s := match.truth.speeds(t0)) and s[-1][1] < 0.02 and
             s[-1][0] - t0 > 200_000_000, timeout_s, "every robot to stand")


# --- against the match ----------------------------------------------------------------------


class TestAgainstTheMatch:
    """One ``smallsize match`` (torn down before the full field runs)."""

    def test_the_page_draws_the_field_and_the_robots_where_the_sim_has_them(self, page, match):
        view, _ = canvas_view(page, match.geometry)
        for rid, (x, y) in enumerate(line_up(match.geometry, 6, -1, 0.5)):    # set them moving
            match.send(rid, x, -y)
        t0 = match.truth.last.t_ns
        wait_for(lambda: any(v > 0.5 for _, v in match.truth.speeds(t0)), 10, "robots moving")
        radius_px = ROBOT.radius_m * view.scale
        errors, seen_t, moving = [], [], 0
        for _ in range(6):
            image, snap = snapshot(page)
            drawn = snap["drawn"]
            assert drawn["source"] == "world" and (snap["width"], snap["height"]) == (
                view.width, view.height)
            truth = match.truth.at(drawn["t_ns"])
            blobs = {"blue": robot_blobs(image, BLUE_BGR, radius_px),
                     "yellow": robot_blobs(image, YELLOW_BGR, radius_px)}
            assert len(blobs["blue"]) == 6 and len(blobs["yellow"]) == 6, {
                k: len(v) for k, v in blobs.items()}
            for (team, _rid), (x, y) in truth.items():
                d = np.hypot(*(blobs[team] - view.to_px(x, y)).T).min()
                errors.append(view.per_1000(d))
            speeds = [math.hypot(r.vx_mps, r.vy_mps) for r in match.truth.samples[-1].robots]
            moving += max(speeds) > 0.3
            seen_t.append(drawn["t_ns"])
            time.sleep(0.12)
        assert len(errors) == 6 * 12
        print(f"\ndrawn vs truth, px of a 1000-px field: median {np.median(errors):.2f}, "
              f"max {max(errors):.2f}")
        assert max(errors) <= 3.0, f"drawn vs truth, px of a 1000-px field: max {max(errors):.2f}"
        assert moving >= 3 and len(set(seen_t)) == 6 and seen_t == sorted(seen_t)
        # the field itself: carpet inside the walls, a white halfway line, blue's goal at -x
        image, _ = snapshot(page)
        cx, cy = view.to_px(0.0, 0.0)
        gx, gy = view.to_px(-match.geometry.half_length_m - match.geometry.goal_depth_m, 0.0)
        hx, hy = view.to_px(0.0, match.geometry.half_width_m * 0.6)
        assert tuple(image[round(cy) + 80, round(cx) + 80]) == (58, 115, 38)     # #26733a
        assert image[round(hy), round(hx) - 1:round(hx) + 2].min(axis=1).max() > 180
        assert np.abs(image[round(gy) - 3:round(gy) + 4, round(gx) - 3:round(gx) + 4].astype(int)
                      - BLUE_BGR).max(axis=2).min() < 40


    def test_click_a_robot_then_a_field_point_and_it_drives_there(self, page, match):
        wait_still(match)
        view, box = canvas_view(page, match.geometry)
        goals = match.bus.queue(KEYS.goal(1), MotionGoal)
        x0, y0 = match.truth.at(match.truth.last.t_ns)[("blue", 1)]
        click_field(page, box, view, x0, y0)
        wait_for(lambda: "blue 1" in page.inner_text("#robot-name"), 8, "robot 1 selected")
        target = (0.8, -1.3)
        click_field(page, box, view, *target)
        sent = wait_for(goals.drain, 8, "the goal on the bus")[-1][1].target
        assert math.hypot(sent.x_m - target[0], sent.y_m - target[1]) < 0.01    # < 1 px off

        def robot_1():
            return next(r for r in match.truth.last.robots if (r.team, r.robot_id) == ("blue", 1))

        wait_for(lambda: math.hypot(robot_1().x_m - x0, robot_1().y_m - y0) > 0.5, 20,
                 "robot 1 on its way")
        wait_for(lambda: math.hypot(robot_1().vx_mps, robot_1().vy_mps) < 0.005, 20,
                 "robot 1 at rest")
        r = robot_1()
        error_m = math.hypot(r.x_m - target[0], r.y_m - target[1])
        print(f"\nrobot 1 at rest {error_m * 1000:.1f} mm from the clicked point")
        assert error_m <= 0.02
        # press, drag up and release: the heading points along the drag
        px, py = view.to_px(0.8, 0.0)
        page.mouse.move(box["left"] + px, box["top"] + py)
        page.mouse.down()
        page.mouse.move(box["left"] + px, box["top"] + py - 60, steps=4)
        page.mouse.up()
        dragged = wait_for(goals.drain, 8, "the dragged goal")[-1][1].target
        assert math.hypot(dragged.x_m - 0.8, dragged.y_m) < 0.01
        assert dragged.theta_rad == pytest.approx(math.pi / 2, abs=1e-6)


    def test_the_halt_button_stops_every_robot_within_the_referee_halt_bar(self, page, match):
        referee = match.bus.queue(FIELD.referee, GameState)
        for rid, (x, y) in enumerate(line_up(match.geometry, 6, 1, 0.3)):      # across the field
            match.send(rid, x, y)
        t0 = match.truth.last.t_ns
        wait_for(lambda: any(v > 0.8 for _, v in match.truth.speeds(t0)), 10, "robots fast")
        page.click("button[data-ref=HALT]")
        halt = wait_for(referee.drain, 8, "HALT on the referee key")[0][1]
        assert halt.command == RefCommand.HALT
        end = halt.t_ns + round((HALT_BAR_S + 0.5) * 1e9)
        wait_for(lambda: match.truth.last.t_ns >= end, 20, "sim time to pass the bar")
        speeds = match.truth.speeds(halt.t_ns)
        moving = [t for t, v in speeds if v > HALT_SPEED_MPS]
        stopped_after_s = ((max(moving) - halt.t_ns) / 1e9) if moving else 0.0
        assert stopped_after_s <= HALT_BAR_S, f"still moving {stopped_after_s:.2f} s after HALT"
        assert speeds[0][1] > 0.5                   # they were moving when the button was pressed
        wait_for(lambda: "HALT" in page.inner_text("#clock"), 8, "the page showing HALT")
        page.click("button[data-ref=FORCE_START]")
        go = wait_for(lambda: next((m for _, m in referee.drain()
                                    if m.command == RefCommand.FORCE_START), None), 8,
                      "FORCE_START")
        assert go.command_counter == halt.command_counter + 1
        wait_for(lambda: any(v > 0.2 for _, v in match.truth.speeds(go.t_ns)), 10,
                 "robots driving again")


    def test_an_invalid_message_is_rejected_with_its_reason_and_the_stream_goes_on(self, page,
                                                                                  match):
        bad = ['{"type":"warp","robot_id":1}',
               '{"type":"goal","robot_id":2,"x_m":9.5,"y_m":0,"theta_rad":0}',
               '{"type":"goal","robot_id":2,"x_m":NaN,"y_m":0,"theta_rad":0}',
               '{"type":"goal","robot_id":11,"x_m":0,"y_m":0,"theta_rad":0}']
        for text in bad:
            page.evaluate("t => smallsize.sendRaw(t)", text)
        shown = wait_for(lambda: (t := page.inner_text("#messages")).count("rejected") >= 4 and t,
                         5, "four rejections on the page")
        for reason in ("unknown message type", "is outside the field", "not valid JSON",
                       "blue robot 11 is not on the field"):
            assert reason in shown, shown
        t1 = page.evaluate("smallsize.drawn.t_ns")
        wait_for(lambda: page.evaluate("smallsize.drawn.t_ns") > t1, 5, "new frames after them")
        assert page.evaluate("smallsize.linkState()")[1] == "LIVE"


    def test_the_loop_panel_shows_robots_seen_and_the_frame_to_packets_latency(self, page,
                                                                                  match):
        shown = wait_for(lambda: (t := page.inner_text("#loopstats")) and "latency" in t
                         and " ms /" in t and t, 10, "the loop watch's figures on the page")
        assert re.search(r"robots seen\s+12", shown), shown
        p50, p99 = map(float, re.search(r"latency p50 / p99\s+([\d.]+) ms / ([\d.]+) ms",
                                        shown).groups())
        # exact, undelayed detections (realism none): what is left is the wait for the next
        # planner and radio ticks, 10 ms each at most
        assert 0.0 <= p50 <= p99 <= 20.0, shown
        for stage in ("tracker", "planner", "radio"):
            assert re.search(rf"{stage}\s+[\d.]+ ms p50", shown), shown

    def test_a_second_page_sees_the_same_state(self, browser, page, match):
        other = new_page(browser, match.url)
        try:
            def both():
                a = {d["seq"]: d for d in page.evaluate("smallsize.history")}
                b = {d["seq"]: d for d in other.evaluate("smallsize.history")}
                return (a, b) if len(set(a) & set(b)) >= 10 else None
            a, b = wait_for(both, 30, "ten frames drawn by both pages")
            for seq in sorted(set(a) & set(b)):
                assert a[seq] == b[seq]
            assert other.inner_text("#clock").split("\n")[-1] == page.inner_text(
                "#clock").split("\n")[-1]                           # the referee line
            assert not other.errors, other.errors
        finally:
            other.close()


    def test_team_stop_and_resume_go_out_on_our_team_key(self, page, match):
        stops = match.bus.queue(KEYS.operator, OperatorCommand)
        yellow = match.bus.queue(TeamKeys("yellow").operator, OperatorCommand)
        page.click("#team-stop")
        assert wait_for(stops.drain, 8, "the stop")[0][1].stop is True
        wait_for(lambda: "STOPPED" in page.inner_text("#team-state"), 8, "the page showing it")
        page.click("#team-resume")
        assert wait_for(stops.drain, 8, "the resume")[0][1].stop is False
        wait_for(lambda: "STOPPED" not in page.inner_text("#team-state"), 8, "running again")
        assert yellow.drain() == []


    def test_pause_step_speed_and_reset_drive_the_simulator(self, page, match):
        def sim():
            return page.evaluate("smallsize.frame.sim")
        page.click("#sim-pause")
        wait_for(lambda: sim()["paused"], 8, "paused")
        t_paused = sim()["t_ns"]
        truth_t = match.truth.last.t_ns
        time.sleep(0.6)
        assert sim()["t_ns"] == t_paused and match.truth.last.t_ns == truth_t <= t_paused
        assert page.evaluate("smallsize.linkState()")[1] == "PAUSED"
        page.click("#sim-reset")
        page.click("#sim-step")
        wait_for(lambda: sim()["t_ns"] == t_paused + 10_000_000, 8, "one 10 ms step")
        assert t_paused < match.truth.last.t_ns <= t_paused + 10_000_000
        start = dict(zip([("blue", i) for i in range(6)], line_up(match.geometry, 6, -1, 0.15),
                         strict=True))
        start |= dict(zip([("yellow", i) for i in range(6)], line_up(match.geometry, 6, 1, 0.4),
                          strict=True))
        for r in match.truth.last.robots:
            sx, sy = start[(r.team, r.robot_id)]
            assert math.hypot(r.x_m - sx, r.y_m - sy) < 0.005, (r, sx, sy)
        page.select_option("#sim-speed", "2")
        wait_for(lambda: sim()["speed"] == 2.0, 8, "speed ×2")
        page.select_option("#sim-speed", "1")
        page.click("#sim-pause")
        wait_for(lambda: not sim()["paused"] and sim()["speed"] == 1.0, 8, "running at ×1")
        wait_for(lambda: match.truth.last.t_ns > t_paused + 200_000_000, 10, "sim time on")


    def test_a_screenshot_of_the_running_page_is_kept(self, page, match):
        view, box = canvas_view(page, match.geometry)
        for rid, (x, y) in enumerate(line_up(match.geometry, 6, -1, 0.6)):
            match.send(rid, x, y, math.pi / 2)
        x, y = match.truth.at(match.truth.last.t_ns)[("blue", 2)]
        click_field(page, box, view, x, y)
        time.sleep(1.5)
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        path = ARTIFACTS / "ui-match.png"
        page.screenshot(path=str(path))
        image = cv2.imread(str(path))
        assert image.shape[:2] == (VIEWPORT["height"], VIEWPORT["width"])
        print(f"\nscreenshot: {path}")




# --- a full field at 60 Hz ------------------------------------------------------------------


@dataclass
class Field:
    stack: Bus
    feed: Feed
    server: Child
    url: str


@pytest.fixture(scope="class")
def full_field():
    ep = f"tcp/127.0.0.1:{free_port()}"
    with Bus(BusConfig(listen=(ep,))) as stack:
        feed = Feed(stack, KEYS).start()
        server = Child("serve", "--connect", ep)     # what ``smallsize ui`` runs, own process
        try:
            yield Field(stack, feed, server, server.hello["url"])
        finally:
            feed.stop()
            server.close()


class TestAFullField:
    """22 robots at 60 Hz from a feed, a UI server process, no simulator."""

    def test_with_22_robots_at_60_hz_the_page_never_falls_behind(self, browser, full_field):
        page = new_page(browser, full_field.url)
        try:
            wait_js(page, "smallsize.drawn.robots.length === 22", 10)
            time.sleep(0.5)
            page.evaluate("smallsize.resetAges()")
            c0, f0 = page.evaluate("smallsize.counts()"), full_field.feed.published
            time.sleep(3.0)
            ages = page.evaluate("smallsize.ageStats()")
            c1, f1 = page.evaluate("smallsize.counts()"), full_field.feed.published
            ARTIFACTS.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "ui-full-field.png"))
            print(f"\n22 robots at 60 Hz: drawn-state age {ages}, "
                  f"frames {c1['received'] - c0['received']} for {f1 - f0} feed periods")
            assert ages["n"] >= 60                          # animation frames measured
            assert ages["p95"] < 100.0, ages
            assert c1["received"] - c0["received"] >= 0.8 * (f1 - f0)
            assert len(page.evaluate("Object.keys(smallsize.frame.plans)")) == 11
            assert not page.errors, page.errors
        finally:
            page.close()


    def test_a_replay_gets_a_timeline_with_pause_and_seek(self, browser, full_field):
        fake = FakeReplay(full_field.stack)
        page = new_page(browser, full_field.url)
        try:
            wait_js(page, "!document.getElementById('replay').hidden", 10)
            assert page.is_hidden("#sim") and page.is_hidden("#referee")
            page.click("#replay-play")
            wait_for(lambda: any(c.op == "pause" for c in fake.seen), 8, "pause at the replay")
            page.evaluate("(() => { const s = document.getElementById('replay-seek'); s.value = "
                          "'500'; s.dispatchEvent(new Event('input')); "
                          "s.dispatchEvent(new Event('change')); })()")       # a drag to the middle
            wait_for(lambda: any(c.op == "seek" for c in fake.seen), 8, "a seek")
            seek = next(c for c in fake.seen if c.op == "seek")
            assert seek.position_s == 5.0                     # half way through its 10 s
            wait_for(lambda: "5.000 s / 10.000 s" in page.inner_text("#replay-time"), 8,
                     "the timeline at the seek")
            page.evaluate("smallsize.sendRaw('{\"type\":\"referee\",\"command\":\"HALT\"}')")
            wait_for(lambda: "no internal referee here" in page.inner_text("#messages"), 8,
                     "the refusal")
        finally:
            fake.close()
            page.close()


    def test_the_link_indicator_shows_when_data_stops_and_when_the_server_goes(self, browser,
                                                                               full_field):
        page = new_page(browser, full_field.url)
        try:
            assert page.inner_text("#link") == "LIVE"
            full_field.feed.stop()
            wait_for(lambda: page.inner_text("#link").startswith("NO DATA"), 8, "NO DATA")
            full_field.server.close()
            wait_for(lambda: page.inner_text("#link") == "OFFLINE", 8, "OFFLINE")
        finally:
            page.close()
