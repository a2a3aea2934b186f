"""``smallsize sim run``: scenarios headless in lock-step, checks, metrics and report folders."""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import msgspec
from tqdm import tqdm

from core.msgs import BallState, DetectionFrame, GameState, MotionGoal, RobotCommand
from host.config import StackConfig, load_stack
from host.record_cmd import recording
from host.runtime import Task
from host.stack import Embedded, build_embedded
from sim import scenario as sc
from sim.checks import CheckResult, evaluate
from sim.realism import load_preset
from sim.recording import Recording

NS_PER_S = 1_000_000_000


@dataclass
class ScenarioResult:
    scenario: sc.Scenario
    checks: list[CheckResult]
    recording: Recording
    wall_s: float
    embedded: Embedded

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)


class Director:
    """Publishes a scenario's orders and referee commands when their time comes.

    Velocity orders stand in for the planner: they are re-published every ``repeat_ns`` so the
    radio keeps them fresh.
    """

    def __init__(self, emb: Embedded, scenario: sc.Scenario, rec: Recording,
                 repeat_ns: int) -> None:
        self.emb = emb
        self.rec = rec
        self.pending = sorted(((round(o.at_s * NS_PER_S), i, o)
                               for i, o in enumerate(scenario.orders)), key=lambda x: x[:2])
        self.referee = sorted((round(e.at_s * NS_PER_S), e) for e in scenario.referee)
        self.counter = 0
        self.velocity: dict[tuple[str, int], sc.VelocityOrder] = {}
        self.repeat_ns = repeat_ns
        self._awaiting_plan: dict[int, tuple[int, int]] = {}
        self._detections = emb.bus.queue(emb.field_keys.detection("*"), DetectionFrame,
                                         maxlen=100_000)

    def tick(self, t_ns: int) -> None:
        bus, keys = self.emb.bus, self.emb.team_keys
        while self.pending and self.pending[0][0] <= t_ns:
            _, _, order = self.pending.pop(0)
            self.rec.orders.append((t_ns / NS_PER_S, order))
            if isinstance(order, sc.VelocityOrder):
                self.velocity[(order.team, order.id)] = order
            else:
                self.velocity.pop((order.team, order.id), None)
                msg = sc.order_to_message(order, t_ns)
                assert isinstance(msg, MotionGoal)
                bus.publish(keys.goal(order.id), msg)
                if order.team == self.emb.planner.team:
                    self._awaiting_plan[len(self.rec.orders) - 1] = (t_ns, order.id)
        while self.referee and self.referee[0][0] <= t_ns:
            _, event = self.referee.pop(0)
            self.counter += 1
            self.rec.referee.append((t_ns / NS_PER_S, event.command))
            bus.publish(self.emb.field_keys.referee,
                        GameState(t_ns=t_ns, command=event.ref_command(),
                                  command_counter=self.counter))
        if t_ns % self.repeat_ns == 0:
            for (_, rid), order in self.velocity.items():
                cmd = sc.order_to_message(order, t_ns)
                assert isinstance(cmd, RobotCommand)
                bus.publish(keys.command(rid), cmd)
        self._note_planned()
        self.rec.add_truth(self.emb.world.truth())
        for _, frame in self._detections.drain():
            self.rec.add_detection(frame)


    def _note_planned(self) -> None:
        """Record the planner's predicted duration of each new order at its first plan."""
        last = self.emb.planner.last
        if last is None:
            return
        for index, (t_order, rid) in list(self._awaiting_plan.items()):
            if last.t_eff_ns > t_order:
                self.rec.planned_s[index] = float(last.eta_s[self.emb.planner.row[rid]])
                del self._awaiting_plan[index]


def scenario_config(scenario: sc.Scenario, base: StackConfig) -> StackConfig:
    """The stack config a scenario runs with: its division and realism on top of ``base``."""
    fields = msgspec.structs.replace(base.field, division=scenario.division)
    return msgspec.structs.replace(base, field=fields, realism=scenario.realism)


def run_scenario(scenario: sc.Scenario, base: StackConfig | None = None,
                 record: str | Path | None = None) -> ScenarioResult:
    """Run one scenario to its end in lock-step and evaluate its checks; ``record``: an MCAP
    file that gets every bus message, stamped on the simulation clock."""
    cfg = scenario_config(scenario, base or StackConfig())
    spawns = [(r.team, r.id, r.x_m, r.y_m, math.radians(r.theta_deg)) for r in scenario.robots]
    ball = BallState(x_m=scenario.ball.x_m, y_m=scenario.ball.y_m, vx_mps=scenario.ball.vx_mps,
                     vy_mps=scenario.ball.vy_mps)
    rec = Recording()
    holder: list[Director] = []
    director_task = Task("director", round(cfg.sim.physics.dt_s * NS_PER_S),
                         lambda t: holder[0].tick(t))
    emb = build_embedded(cfg, spawns, ball, load_preset(cfg.realism), scenario.seed,
                         extra_tasks=[director_task])
    repeat_ns = emb.radio.period_ns
    holder.append(Director(emb, scenario, rec, repeat_ns))
    wall0 = time.perf_counter()
    try:
        with recording(record, emb.bus, cfg, emb.clock, "sim", "sim run",
                       scenario=scenario.name, seed=str(scenario.seed)):
            emb.loop.run(round(scenario.duration_s * NS_PER_S))
    finally:
        emb.bus.close()
    wall = time.perf_counter() - wall0
    return ScenarioResult(scenario, evaluate(rec, scenario.checks), rec, wall, emb)


def summary(result: ScenarioResult) -> dict:
    """Metrics of a run as a JSON-able dict."""
    sim_s = result.scenario.duration_s
    return {
        "scenario": result.scenario.name,
        "passed": result.passed,
        "sim_s": sim_s,
        "wall_s": round(result.wall_s, 3),
        "realtime_factor": round(sim_s / result.wall_s, 2) if result.wall_s > 0 else None,
        "commands_dropped": result.embedded.sim.commands_dropped,
        "checks": [{"name": c.name, "passed": c.passed, "value": c.value, "limit": c.limit,
                    "detail": c.detail} for c in result.checks],
    }


def record_path(record: str | None, name: str, count: int) -> Path | None:
    """``--record FILE`` of one scenario is FILE; of several, FILE's stem + ``-{name}`` each."""
    if record is None:
        return None
    path = Path(record)
    return path if count == 1 else path.with_name(f"{path.stem}-{name}{path.suffix or '.mcap'}")


def run_scenarios(args: argparse.Namespace) -> int:
    base = load_stack(args.config, args.overrides)
    scenarios = [sc.load_scenario(name) for name in args.scenarios]
    failed = 0
    say = tqdm.write  # prints above the progress bar instead of through it
    bar = tqdm(scenarios, unit="scenario", leave=False,
               disable=len(scenarios) < 2 or not sys.stderr.isatty())
    for scenario in bar:
        bar.set_description(scenario.name)
        result = run_scenario(scenario, base, record_path(args.record, scenario.name,
                                                          len(scenarios)))
        info = summary(result)
        say(f"{scenario.name}: {'PASS' if result.passed else 'FAIL'} "
              f"({scenario.duration_s:g} s simulated in {result.wall_s:.2f} s, "
              f"{info['realtime_factor']}× real time)")
        for check in result.checks:
            say(f"  {check.line()}")
        if args.report:
            from sim.report import write_report
            folder = Path(args.report) / scenario.name
            write_report(folder, result.recording, scenario, result.checks, info)
            say(f"  report: {folder}")
        failed += not result.passed
    return 1 if failed else 0
