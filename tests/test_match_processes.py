"""A refereed game with every stage in its own process, all Zenoh clients of one router on loopback.

``router``, ``sim serve --game --wall-clock`` (both teams in their kick-off formations, real
time), ``referee internal`` (the game controller's place: its own process, ruling on the sim's
truth, placing the ball through the sim-control queryable), and for blue ``tracker``, ``planner
--play`` and ``radio``; yellow has no stack and stands in its formation (both stacks at real time
need about 1.9 of this machine's 2 cores, our team's alone about 1.2: docs/deployment.md).

The game is run as at a real field: three of our robots are carried into the other half (sim
control), the referee starts the game (STOP), the operator halts it until our team's processes
are up (the UI's referee panel on ``{field}/referee/operator``), and the operator's STOP resumes
the referee's own flow. The test then checks the game on the simulator's truth and the
processes' own words: the referee's kick-off comes, our robots stand legally when it starts, the
kick-off is taken (no FORCE_START for a restart not taken), our robots touch and move the ball,
every referee command the game went through reached our planner process, and every process
exits cleanly.
"""

from __future__ import annotations

import json
import math
import time

import pytest
from support import endpoint, free_port, kickoff_legal, port_open, wait_for

from core import codec
from core.bus import Bus, BusConfig
from core.geometry import field
from core.keys import FieldKeys, TeamKeys
from core.msgs import (
    GameState,
    MotionGoal,
    RefCommand,
    SimControl,
    SimControlReply,
    SimTruth,
    StopGoal,
)
from host.config import load_stack
from ui.referee import GameRefereeLink

pytestmark = [pytest.mark.timeout(150), pytest.mark.alone]

FIELD = FieldKeys()
BLUE = TeamKeys("blue")
#: The test profile of the lock-step games (tests/test_match_game.py): the play is the same,
#: a simulated second costs half as much.
FAST = ["planner.tick_hz=50", "radio.rate_hz=50", "sim_camera.grid=[1,1]"]
#: Blue robots carried into yellow's half before the kick-off (blue defends −x).
OFFSIDE = {1: (1.0, 1.0), 2: (0.8, -0.8), 3: (2.0, 0.4)}
#: How long the operator's HALT is held once the planner process is up: ≥ 10 referee repeats
#: and ≥ 50 planner ticks, so the planner acts on it before the game resumes.
HALT_HOLD_S = 1.0
LIFETIME_S = 120          # every process stops on its own after this, whatever the test does


class Observer:
    """This test on the bus: the referee's states and the sim's truth in, operator commands and
    teleports out."""

    def __init__(self, router: str) -> None:
        self.bus = Bus(BusConfig(mode="client", listen=(), connect=(router,)))
        self._states = self.bus.queue(FIELD.referee, GameState, maxlen=10_000)
        self._truth = self.bus.queue(FIELD.sim_truth, SimTruth, maxlen=100_000)
        self._goals = self.bus.latest(BLUE.goal("*"), MotionGoal)
        self.states: list[GameState] = []
        self.truth: list[SimTruth] = []
        self.operator = GameRefereeLink(self.bus, FIELD)     # what the UI's referee panel runs

    def collect(self) -> None:
        self.states += [s for _, s in self._states.drain()]
        self.truth += [t for _, t in self._truth.drain()]

    def command(self) -> RefCommand | None:
        self.collect()
        return self.states[-1].command if self.states else None

    def first(self, command: RefCommand, after_ns: int = 0) -> GameState | None:
        self.collect()
        return next((s for s in self.states if s.command == command and s.t_ns >= after_ns),
                    None)

    def halted_robots(self) -> set[int]:
        """Our robots whose last goal is a stop."""
        return {g.robot_id for g in self._goals.values().values()
                if isinstance(g.target, StopGoal)}

    def order(self, command: RefCommand) -> None:
        self.operator.command(command, time.monotonic_ns(), time.time_ns())

    def teleport(self, rid: int, x: float, y: float, theta: float) -> None:
        reply = codec.decode(SimControlReply, self.bus.query(FIELD.sim_control, codec.encode(
            SimControl(op="teleport_robot", team="blue", robot_id=rid, x_m=x, y_m=y,
                       theta_rad=theta)), timeout_s=5)[0])
        assert reply.ok, reply.error

    def truth_at(self, t_ns: int) -> SimTruth:
        """The last truth stamped at or before ``t_ns``."""
        self.collect()
        return [t for t in self.truth if t.t_ns <= t_ns][-1]


def blue_touches(truth: SimTruth) -> int:
    return sum(r.ball_touches for r in truth.robots if r.team == "blue")


@pytest.mark.slow
def test_a_refereed_game_with_one_process_per_stage(procs):
    cfg = load_stack([], [])
    geometry = field(cfg.field.division)
    port = free_port()
    router = endpoint(port)
    client = ["--set", 'bus.mode="client"', "--set", "bus.listen=[]",
              "--set", f'bus.connect=["{router}"]', *(a for o in FAST for a in ("--set", o))]
    life = ["--duration", str(LIFETIME_S)]
    t_start = time.monotonic()
    timings: dict[str, float] = {}
    hub = procs(["router", *life, "--set", f'bus.listen=["{router}"]'], "router")
    wait_for(lambda: port_open(port), 60, "the router")
    sim = procs(["sim", "serve", "--game", "--wall-clock", "--headless", *life, *client], "sim")
    obs = Observer(router)
    stack = []
    try:
        # three of our robots are carried into the other half before the game starts, so the
        # kick-off cannot start before they are back (or the referee's prepare_max_s is over)
        wait_for(lambda: obs.collect() or obs.truth, 60, "the simulator's truth")
        for rid, (x, y) in OFFSIDE.items():
            obs.teleport(rid, x, y, math.pi)
        referee = procs(["referee", "internal", *life, "--half", "100", *client], "referee")
        # the referee starts the game on the first truth it sees; the operator halts it while
        # our team's processes come up (robots stand still in HALT)
        wait_for(lambda: obs.command() is not None, 60, "the referee's first GameState")
        timings["referee_up_s"] = time.monotonic() - t_start
        assert obs.states[0].command == RefCommand.STOP, obs.states[0]
        obs.order(RefCommand.HALT)
        wait_for(lambda: obs.command() == RefCommand.HALT, 10, "the operator's HALT")
        assert obs.first(RefCommand.NORMAL_START) is None, "the game started before HALT"
        for stage in ("tracker", "radio", "planner"):
            stack.append(procs([stage, *(["--play"] if stage == "planner" else []), *life,
                                *client], stage))
        # the planner process is up: a stop for every robot (its play layer also stops them
        # before any referee state, so this alone does not say the HALT reached it)
        wait_for(lambda: obs.halted_robots() >= set(cfg.team.robot_ids), 60,
                 "the planner process's play layer to stop every blue robot")
        # its referee subscription was declared before those goals were sent, so the router
        # now routes the referee's HALT (repeated every game.repeat_s = 0.1 s) to it; the HALT
        # is held for HALT_HOLD_S (many repeats and planner ticks) before the game resumes
        time.sleep(HALT_HOLD_S)
        assert obs.command() == RefCommand.HALT, obs.states[-1]
        timings["stack_up_s"] = time.monotonic() - t_start

        t_stop = time.monotonic_ns()
        obs.order(RefCommand.STOP)        # the operator resumes: the referee's kick-off follows
        wait_for(lambda: obs.first(RefCommand.PREPARE_KICKOFF_BLUE, t_stop), 15,
                 "the referee's PREPARE_KICKOFF_BLUE")
        wait_for(lambda: obs.first(RefCommand.NORMAL_START, t_stop), 15,
                 "the referee's NORMAL_START")
        start = obs.first(RefCommand.NORMAL_START, t_stop)
        prepare = obs.first(RefCommand.PREPARE_KICKOFF_BLUE, t_stop)
        timings["prepare_to_start_s"] = (start.t_ns - prepare.t_ns) / 1e9
        at_start = obs.truth_at(start.t_ns)
        wrong = kickoff_legal(at_start, "blue", lambda t: -1 if t == "blue" else 1,
                              geometry.center_circle_radius_m, cfg.robot.radius_m)
        assert not wrong, wrong
        back = {r.robot_id: round(r.x_m, 2) for r in at_start.robots
                if r.team == "blue" and r.robot_id in OFFSIDE}
        assert all(x < OFFSIDE[rid][0] - 0.5 for rid, x in back.items()), back   # walked back
        timings["carried_robots_x_at_start_m"] = max(back.values())

        # play: our robots touch the ball and carry it away from the centre spot
        touches0 = blue_touches(at_start)

        def played() -> bool:
            obs.collect()
            t = obs.truth[-1]
            return blue_touches(t) > touches0 and math.hypot(t.ball.x_m, t.ball.y_m) > 0.5
        wait_for(played, 20, "blue to touch the ball and move it 0.5 m")
        timings["start_to_ball_moved_s"] = (obs.truth[-1].t_ns - start.t_ns) / 1e9
        time.sleep(3.0)                 # a little open play
        obs.collect()
        end = obs.truth[-1]
        timings["game_s"] = (end.t_ns - t_stop) / 1e9
        for proc in (sim, referee, *stack):
            assert proc.p.poll() is None, proc.output()
    finally:
        obs.bus.close()
    ended = (*stack, referee, sim, hub)
    codes = {p.out.stem: p.stop() for p in ended}
    assert all(rc == 0 for rc in codes.values()), (codes, [p.output() for p in ended])
    report = json.loads(referee.out.read_text().strip().splitlines()[-1])
    counts = report["counts"]
    assert counts.get("kickoffs", 0) >= 1, report
    assert counts.get("not_ready_at_start", 0) == 0, report
    assert counts.get("restart_timeouts", 0) == 0, report   # the kick-off was taken in time
    planner = stack[2].output()
    seen = planner.rsplit("referee commands seen: ", 1)[1].splitlines()[0]
    names = [item.split("×")[0] for item in seen.split(", ")]
    assert names[:4] == ["HALT", "STOP", "PREPARE_KICKOFF_BLUE", "NORMAL_START"], planner
    timings["total_s"] = time.monotonic() - t_start
    print("\nmulti-process game:", {k: round(v, 2) for k, v in timings.items()}, report)

