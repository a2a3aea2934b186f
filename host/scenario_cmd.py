"""``smallsize sim run``: scenarios headless in lock-step, checks, metrics and report folders.

Everything a run needs is checked before the first scenario runs: every scenario file, the robot
configs and placements it gives with this stack config, and the report folder (writable, one
sub-folder per scenario name, inside it).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import msgspec
from tqdm import tqdm

from control.config import RobotConfig
from core.bus import Bus
from core.clock import NS_PER_S
from core.config import ConfigError
from core.msgs import BallState
from host.config import StackConfig, load_stack
from host.record_cmd import recording
from host.runtime import Task
from host.stack import Embedded, build_embedded, stack_robots
from sim import scenario as sc
from sim.checks import CheckResult, evaluate
from sim.director import Director
from sim.realism import load_preset
from sim.recording import Recording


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


@dataclass(frozen=True)
class Prepared:
    """A scenario with the stack config and robot configs it runs with, checked."""

    scenario: sc.Scenario
    cfg: StackConfig
    robots: dict[tuple[str, int], RobotConfig]


def prepare(scenario: sc.Scenario, base: StackConfig) -> Prepared:
    """The stack config a scenario runs with (its division, realism and our team's robots on top
    of ``base``) and each robot's config (the stack's, then the scenario's ``robot`` table);
    orders to a team whose stack does not run, or placements these configs make impossible, are
    a ConfigError naming the scenario."""
    team = base.team.color
    where = f"scenario {scenario.name}"
    ours = tuple(r.id for r in scenario.robots if r.team == team)
    if not ours:
        raise ConfigError(f"{where}: no {team} robots on the field for the {team} team stack "
                          f"(team.color)")
    for i, order in enumerate(scenario.orders):
        if order.team != team:
            raise ConfigError(f"{where}: orders[{i}]: the {order.team} robots have no team stack "
                              f"in this run (team.color is {team!r})")
    try:
        cfg = msgspec.structs.replace(
            base, realism=scenario.realism,
            field=msgspec.structs.replace(base.field, division=scenario.division),
            team=msgspec.structs.replace(base.team, robot_ids=ours))
        robots = scenario.robot_configs(stack_robots(cfg, scenario.spawns()))
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    problems = sc.placement_problems(scenario, robots, cfg.sim.ball.radius_m)
    if problems:
        raise ConfigError(f"{where}: " + "; ".join(problems))
    return Prepared(scenario, cfg, robots)


def run_scenario(scenario: sc.Scenario | Prepared, base: StackConfig | None = None,
                 record: str | Path | None = None) -> ScenarioResult:
    """Run one scenario to its end in lock-step and evaluate its checks; ``record``: an MCAP
    file that gets every bus message, stamped on the simulation clock."""
    run = scenario if isinstance(scenario, Prepared) else prepare(scenario, base or StackConfig())
    scenario, cfg = run.scenario, run.cfg
    b = scenario.ball
    ball = BallState(x_m=b.x_m, y_m=b.y_m, vx_mps=b.vx_mps, vy_mps=b.vy_mps)
    rec = Recording()
    director: Director | None = None

    def direct(t_ns: int) -> None:
        director.tick(t_ns)

    def planned(robot_id: int) -> tuple[int, float] | None:
        last = emb.planner.last
        if last is None:
            return None
        return last.t_eff_ns, float(last.eta_s[emb.planner.row[robot_id]])

    with Bus(cfg.bus, identity="host") as bus:
        emb = build_embedded(cfg, scenario.spawns(), bus, run.robots, ball,
                             load_preset(cfg.realism), scenario.seed,
                             extra_tasks=[Task("director", round(cfg.sim.physics.dt_s * NS_PER_S),
                                               direct)])
        director = Director(bus, scenario, emb.world, emb.team_keys, emb.field_keys,
                            emb.radio.period_ns, planned, rec)
        with recording(record, bus, cfg, emb.clock, "sim", "sim run", scenario=scenario.name,
                       seed=str(scenario.seed)):
            wall0 = time.perf_counter()
            emb.loop.run(round(scenario.duration_s * NS_PER_S))
            wall = time.perf_counter() - wall0
    return ScenarioResult(scenario, evaluate(rec, scenario.checks), rec, wall, emb)


def summary(result: ScenarioResult) -> dict:
    """Metrics of a run as a JSON-able dict; every check with all its figures as numbers."""
    sim_s = result.scenario.duration_s
    return {
        "scenario": result.scenario.name,
        "passed": result.passed,
        "sim_s": sim_s,
        "wall_s": round(result.wall_s, 3),
        "realtime_factor": round(sim_s / result.wall_s, 2) if result.wall_s > 0 else None,
        "commands_dropped": result.embedded.sim.commands_dropped,
        "checks": [{"name": c.name, "passed": c.passed, "value": c.value, "limit": c.limit,
                    "figures": c.figures, "detail": c.detail} for c in result.checks],
    }


def report_folders(root: str, names: list[str]) -> list[Path]:
    """One report folder per scenario inside ``root``, which must be (or become) a writable
    folder; names that would share a folder or leave ``root`` are a ConfigError."""
    base = Path(root)
    try:
        base.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=base):
            pass
    except OSError as exc:
        raise ConfigError(f"--report {root}: cannot write there: "
                          f"{exc.strerror or exc}") from None
    folders = []
    for name in names:
        folder = base / name
        if folder.resolve().parent != base.resolve():
            raise ConfigError(f"--report {root}: scenario name {name!r} is not a folder name")
        if folder in folders:
            raise ConfigError(f"--report {root}: two scenarios are named {name!r}; their "
                              f"reports would overwrite each other")
        folders.append(folder)
    return folders


def record_path(record: str | None, name: str, count: int) -> Path | None:
    """``--record FILE`` of one scenario is FILE; of several, FILE's stem + ``-{name}`` each."""
    if record is None:
        return None
    path = Path(record)
    return path if count == 1 else path.with_name(f"{path.stem}-{name}{path.suffix or '.mcap'}")


def run_scenarios(args: argparse.Namespace) -> int:
    base = load_stack(args.config, args.overrides)
    prepared = [prepare(sc.load_scenario(name), base) for name in args.scenarios]
    folders = (report_folders(args.report, [p.scenario.name for p in prepared]) if args.report
               else [None] * len(prepared))
    failed = 0
    say = tqdm.write  # prints above the progress bar instead of through it
    bar = tqdm(list(zip(prepared, folders, strict=True)), unit="scenario", leave=False,
               disable=len(prepared) < 2 or not sys.stderr.isatty())
    for run, folder in bar:
        scenario = run.scenario
        bar.set_description(scenario.name)
        result = run_scenario(run, record=record_path(args.record, scenario.name,
                                                      len(prepared)))
        info = summary(result)
        say(f"{scenario.name}: {'PASS' if result.passed else 'FAIL'} "
            f"({scenario.duration_s:g} s simulated in {result.wall_s:.2f} s, "
            f"{info['realtime_factor']}× real time)")
        for check in result.checks:
            say(f"  {check.line()}")
        if folder is not None:
            from sim.report import write_report
            try:
                write_report(folder, result.recording, scenario, result.checks, info)
            except OSError as exc:
                raise ConfigError(f"--report {folder}: cannot write the report: "
                                  f"{exc.strerror or exc}") from None
            say(f"  report: {folder}")
        failed += not result.passed
    return 1 if failed else 0
