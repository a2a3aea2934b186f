"""Scenario files: orders are the bus messages (accepted exactly when ``core.msgs`` accepts them),
each robot may bring its own robot config (sim and firmware run it), and the report's figures
are numbers."""

from __future__ import annotations

import json
import math

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.config import RobotConfig
from control.kinematics import WheelLayout
from core import msgs
from core.config import ConfigError
from core.geometry import field
from core.packet import WheelPacket, encode_wheels
from host.config import StackConfig
from host.scenario_cmd import prepare, run_scenario
from sim import checks
from sim import scenario as sc
from sim.config import SimConfig
from sim.recording import Recording
from sim.report import json_numbers
from sim.world import SimWorld

BASE = """name = "t"
duration_s = 1.0
[[robots]]
id = 0
x_m = -1.0
y_m = -0.5
"""

VALUES = st.one_of(st.sampled_from([0.0, -0.0, -1.0, 1e-300, 1e300, math.inf, -math.inf]),
                   st.floats(-10, 10, allow_nan=False))


@settings(max_examples=60, derandomize=True, deadline=None)
@given(radius=VALUES, speed=VALUES, laps=VALUES, ccw=st.booleans())
def test_a_circle_order_loads_exactly_when_its_message_decodes(tmp_path_factory, radius, speed,
                                                              laps, ccw):
    path = tmp_path_factory.mktemp("circle") / "c.toml"
    fields = {"cx_m": 0.0, "cy_m": 0.0, "radius_m": radius, "speed_mps": speed, "laps": laps,
              "ccw": ccw}
    toml_fields = "".join(f"{k} = {_toml(v)}\n" for k, v in fields.items())
    path.write_text(BASE + f'[[orders]]\nkind = "circle"\nid = 0\nat_s = 0.5\n{toml_fields}')
    try:
        message = msgspec.convert({**fields, "theta_rad": 0.0}, msgs.CircleGoal)
    except (msgspec.ValidationError, ValueError):
        message = None
    if message is None:
        with pytest.raises(ConfigError, match=rf"{path}: .*key 'orders\[0\]\."):
            sc.load_scenario(str(path))
    else:
        order = sc.load_scenario(str(path)).orders[0]
        assert order.target == message and order.at_s == 0.5
        assert order.at(7) == msgs.MotionGoal(t_ns=7, robot_id=0, target=message)


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(v)


def test_orders_become_the_messages_of_core_msgs():
    scenario = sc.load_scenario("paper_step")
    (step,) = scenario.orders
    assert step.message == msgs.RobotCommand(t_ns=0, robot_id=0, vx_mps=0.85, vy_mps=0.0,
                                             omega_radps=0.0)
    goal = sc.load_scenario("goto_pose").orders[0].target
    assert goal == msgs.PoseGoal(x_m=1.0, y_m=0.3, theta_rad=math.radians(90.0))
    assert set(sc.GOAL_KINDS) == {"pose", "line", "circle", "waypoints", "stop"}


def test_robots_with_their_own_configs_each_follow_their_own_wheels():
    """A four-wheel and a three-wheel robot in one world: each firmware and drive uses its own
    layout, so the same body velocity, sent through each robot's own Jacobian, moves both."""
    four = RobotConfig()
    three = RobotConfig(wheel_angles_deg=(60.0, 180.0, 300.0), radius_m=0.085)
    world = SimWorld(SimConfig(), field("B"), {("blue", 0): four, ("blue", 1): three,
                                               ("yellow", 0): four},
                     [("blue", 0, -1.0, 0.0, 0.0), ("blue", 1, -1.0, 1.0, 0.0),
                      ("yellow", 0, 1.0, 0.0, 0.0)], seed=3)
    assert world.robot_configs[world.index("blue", 1)] == three
    layouts = {0: WheelLayout.from_config(four), 1: WheelLayout.from_config(three)}
    for step in range(600):
        if step % 10 == 0:
            for rid, layout in layouts.items():
                w = list(layout.wheel_speeds(np.array([0.6, 0.0, 0.0])))
                packet = encode_wheels(WheelPacket(
                    team="blue", robot_id=rid, seq=step // 10 + 1, host_time_ms=step,
                    wheel_speeds_radps=tuple(w + [0.0] * (4 - len(w)))))
                assert world.deliver_packet("blue", rid, packet) == (True, "accepted")
        world.step()
    for rid in (0, 1):
        assert world.body_velocity("blue", rid)[0] == pytest.approx(0.6, abs=0.03)
        assert world.packet_counts("blue", rid)["accepted"] == 60
    truth = {(r.team, r.robot_id): r for r in world.truth().robots}
    assert len(truth[("blue", 1)].wheel_speeds_radps) == 3
    assert len(truth[("blue", 0)].wheel_speeds_radps) == 4
    assert abs(truth[("yellow", 0)].vx_mps) < 1e-3          # no packets: its watchdog holds it
    with pytest.raises(KeyError, match="different configs"):
        world.firmware()


def test_robots_of_one_team_must_share_a_height():
    tall = RobotConfig(height_m=0.14)
    with pytest.raises(ValueError, match="height_m"):
        SimWorld(SimConfig(), field("B"), {("blue", 0): RobotConfig(), ("blue", 1): tall},
                 [("blue", 0, -1.0, 0.0, 0.0), ("blue", 1, -1.0, 1.0, 0.0)])


def test_a_scenario_robot_table_reaches_the_simulated_robot(tmp_path):
    """The opponents of a scenario run their own drive: a three-wheel yellow robot, pushed by
    nothing, while the blue robot drives to its pose through the whole stack."""
    path = tmp_path / "mixed.toml"
    path.write_text(BASE.replace("duration_s = 1.0", "duration_s = 1.5") + """
[[robots]]
team = "yellow"
id = 3
x_m = 1.5
y_m = 1.0
robot = { wheel_angles_deg = [60.0, 180.0, 300.0], radius_m = 0.08, front_cut_m = 0.05 }

[[orders]]
kind = "pose"
id = 0
at_s = 0.1
x_m = -0.5
y_m = -0.5

[[checks]]
kind = "no_collisions"
""")
    scenario = sc.load_scenario(str(path))
    run = prepare(scenario, StackConfig())
    assert run.robots[("yellow", 3)].wheel_angles_deg == (60.0, 180.0, 300.0)
    assert run.robots[("blue", 0)] == RobotConfig()
    result = run_scenario(run)
    world = result.embedded.world
    assert world.robot_configs[world.index("yellow", 3)].radius_m == 0.08
    assert len(world.wheel_speeds("yellow", 3)) == 3
    assert result.passed
    _, s = result.recording.truth_of("blue", 0)
    assert s[-1, 0] > -0.7                                  # it drove toward its goal


def test_every_check_reports_its_figures_as_numbers():
    rec = Recording()
    order = sc.Order(at_s=0.0, team="blue", id=0, message=msgs.MotionGoal(
        t_ns=0, robot_id=0, target=msgs.PoseGoal(x_m=1.0, y_m=0.0, theta_rad=0.5)))
    rec.orders.append((0.0, order))
    for t in range(5):
        rec.add_truth(msgs.SimTruth(t_ns=t * 10**8, robots=(msgs.TruthRobot(
            team="blue", robot_id=0, x_m=0.99, y_m=0.0, theta_rad=0.45, vx_mps=0.0, vy_mps=0.0,
            omega_radps=0.0),), ball=msgs.TruthBall(x_m=0, y_m=0, z_m=0, vx_mps=0, vy_mps=0)))
    final = checks.final_pose(rec, sc.FinalPoseCheck(id=0, x_m=1.0, y_m=0.0, theta_deg=30.0))
    assert final.figures["theta_err_deg"] == pytest.approx(30.0 - math.degrees(0.45))
    assert final.figures["pos_err_m"] == pytest.approx(0.01)
    arrival = checks.arrival(rec, sc.ArrivalCheck(id=0, max_s=1.0, max_plan_factor=1.5,
                                                  max_theta_err_deg=5.0))
    assert math.isnan(arrival.figures["planned_s"])         # the planner never planned it
    text = json.dumps(json_numbers({"checks": [final.figures, arrival.figures]}),
                      allow_nan=False)
    loaded = json.loads(text, parse_constant=lambda c: pytest.fail(f"bare {c} in the JSON"))
    assert loaded["checks"][1]["planned_s"] is None
    assert all(isinstance(v, int | float) for v in loaded["checks"][0].values())


def test_our_robots_each_with_their_own_config_drive_through_planner_radio_and_firmware(tmp_path):
    """A four-wheel and a three-wheel robot of our team: the planner, the radio and each firmware
    use each robot's own config, and both reach their poses."""
    path = tmp_path / "mixed_team.toml"
    path.write_text("""name = "mixed_team"
duration_s = 3.0
[[robots]]
id = 0
x_m = -1.0
y_m = -0.5
[[robots]]
id = 1
x_m = -1.0
y_m = 0.5
robot = { wheel_angles_deg = [60.0, 180.0, 300.0], radius_m = 0.085 }
[[orders]]
kind = "pose"
id = 0
at_s = 0.1
x_m = 0.0
y_m = -0.5
[[orders]]
kind = "pose"
id = 1
at_s = 0.1
x_m = 0.0
y_m = 0.5
theta_deg = 45.0
[[checks]]
kind = "final_pose"
id = 0
x_m = 0.0
y_m = -0.5
[[checks]]
kind = "final_pose"
id = 1
x_m = 0.0
y_m = 0.5
theta_deg = 45.0
""")
    result = run_scenario(sc.load_scenario(str(path)))
    emb = result.embedded
    three = (60.0, 180.0, 300.0)
    assert emb.robots[("blue", 1)].wheel_angles_deg == three
    assert emb.world.robot_configs[emb.world.index("blue", 1)].wheel_angles_deg == three
    assert [r.wheel_angles_deg for r in emb.planner.motion.robots] == [
        RobotConfig().wheel_angles_deg, three]
    assert len(emb.world.wheel_speeds("blue", 1)) == 3
    assert result.passed, [c.line() for c in result.checks if not c.passed]


def _sim_run_error(capsys, argv: list[str]) -> tuple[str, str]:
    """(the one error line, stdout) of a ``smallsize sim run`` that must refuse ``argv``."""
    from host.cli import main

    code = main(["sim", "run", *argv])
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("smallsize: error: "), \
        (argv, code, captured.err)
    return lines[0], captured.out


def _scenario_file(folder, name: str, body: str = "") -> str:
    path = folder / f"{len(list(folder.iterdir()))}.toml"
    path.write_text(BASE.replace('name = "t"', f"name = {json.dumps(name)}") + body)
    return str(path)


@pytest.mark.parametrize("name", ["../../x", "/tmp/smallsize-absolute-report", "a/b", "..", ".",
                                  ""])
def test_a_scenario_name_never_puts_its_report_outside_the_report_folder(tmp_path, capsys, name):
    """The first scenario is fine, the second's name would leave --report: its file is refused
    (a name is one folder name, by the schema) before the first runs, and nothing is written."""
    (tmp_path / "s").mkdir()
    good = _scenario_file(tmp_path / "s", "fine")
    bad = _scenario_file(tmp_path / "s", name)
    report = tmp_path / "deep" / "er" / "reports"
    line, out = _sim_run_error(capsys, [good, bad, "--report", str(report)])
    assert f"{bad}: key 'name'" in line, line
    assert "PASS" not in out and "FAIL" not in out                 # nothing ran
    assert not (tmp_path / "deep").exists() and not (tmp_path / "x").exists()
    assert not (tmp_path / "smallsize-absolute-report").exists()


def test_two_scenarios_of_one_name_would_share_a_report_folder(tmp_path, capsys):
    (tmp_path / "s").mkdir()
    first, second = (_scenario_file(tmp_path / "s", "same") for _ in range(2))
    line, out = _sim_run_error(capsys, [first, second, "--report", str(tmp_path / "r")])
    assert "two scenarios are named 'same'" in line and "PASS" not in out


def test_a_report_folder_that_cannot_be_written_is_refused_before_running(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    line, out = _sim_run_error(capsys, ["goto_pose", "--report", str(blocker / "reports")])
    assert f"--report {blocker / 'reports'}: cannot write there" in line and "PASS" not in out


@pytest.mark.parametrize(("body", "text"), [
    ("[[robots]]\nid = 1\nx_m = -1.0\ny_m = -0.45\n", "robots[1]: overlaps robots[0]"),
    ('[[robots]]\nteam = "yellow"\nid = 0\nx_m = -1.05\ny_m = -0.5\n',
     "robots[1]: overlaps robots[0]"),
    ("[[robots]]\nid = 1\nx_m = 9.0\ny_m = 0.0\n", "robots[1]: (9.0, 0.0) puts the robot outside"),
    ("[ball]\nx_m = 0.0\ny_m = 4.0\n", "ball: (0.0, 4.0) is outside"),
    ("[ball]\nx_m = -1.02\ny_m = -0.5\n", "ball: (-1.02, -0.5) lies inside robots[0]"),
    ("[[robots]]\nid = 1\nx_m = 0.0\ny_m = 0.0\n[robots.robot]\nradius_m = 1.2\n",
     "robots[1]: overlaps robots[0]"),
])
def test_placements_no_field_could_hold_are_one_error_naming_the_file(tmp_path, capsys, body,
                                                                       text):
    """Overlapping robots (their own radii counted), a robot or the ball outside the walls, the
    ball inside a robot: the scenario is refused with its file and the robots' indices."""
    (tmp_path / "s").mkdir()
    path = _scenario_file(tmp_path / "s", "placed", body)
    line, _ = _sim_run_error(capsys, [path])
    assert path in line and text in line, line
