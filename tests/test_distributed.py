"""The stack as separate processes through one ``smallsize router`` on loopback.

``sim serve --wall-clock``, ``tracker``, ``planner`` and ``radio`` run as subprocesses, and with
the ``frames`` camera path ``smallsize vision`` too: the simulator then publishes rendered images
only (and its rig's calibrations on the geometry key), the vision process detects in them with
the calibrations it took from the bus, and the tracker tracks what it publishes. Each process and
this test's observer are Zenoh clients of the router, so all traffic goes through it and nobody
listens or scouts (asserted from /proc). ``goto_3m``'s order goes out, its checks are evaluated
on the simulator's truth; then a second goal, the planner is killed mid-way (every robot stops),
restarted, and the robot reaches the goal without anything else restarted.
"""

from __future__ import annotations

import math
import re
import signal
import time

import msgspec
import numpy as np
import pytest
from support import endpoint, free_port, port_open, process_sockets, remote_ports, wait_for

from core import codec
from core.bus import Bus, BusConfig
from core.keys import FieldKeys, TeamKeys
from core.msgs import (
    DetectionFrame,
    MotionGoal,
    PoseGoal,
    RobotPlan,
    SimControl,
    SimControlReply,
    SimTruth,
    WorldState,
)
from radio.config import RadioConfig
from sim import scenario as sc
from sim.checks import evaluate
from sim.recording import Recording

pytestmark = [pytest.mark.timeout(180), pytest.mark.alone]

TEAM = TeamKeys("blue")
FIELD = FieldKeys()
NS_PER_S = 1_000_000_000

#: The truth the checks read, per second of sim time (4 ms resolution; every truth costs the sim
#: a publication, and the loaded machine's CPU is what keeps the sim at real time).
TRUTH_RATE_HZ = 250

#: The rendered-frames rig this 2-core machine keeps at real time (docs/deployment.md, "The
#: simulator's cameras as images"): the default four cameras at 10 Hz, raw BGR on the bus.
FRAMES_FPS = 10
FRAMES_RIG = ["--set", 'sim_io.camera_path="frames"', "--set", 'sim_io.frame_encoding="bgr8"',
              "--set", "sim_camera.grid=[2, 2]", "--set", f"sim_camera.fps={FRAMES_FPS}"]


class Observer:
    """This test on the bus: scenario driver (goals, teleport) and recorder of the truth."""

    def __init__(self, router: str) -> None:
        self.bus = Bus(BusConfig(mode="client", listen=(), connect=(router,)))
        self._truth = self.bus.queue(FIELD.sim_truth, SimTruth, maxlen=200_000)
        self._world = self.bus.latest(TEAM.world, WorldState)
        self._plans = self.bus.queue(TEAM.plan("*"), RobotPlan, maxlen=10_000)
        self._detections = self.bus.queue(FIELD.detection("*"), DetectionFrame, maxlen=100_000)
        self.truth: list[SimTruth] = []
        self.plans: list[RobotPlan] = []
        self.detections: list[DetectionFrame] = []

    def collect(self) -> None:
        self.truth += [t for _, t in self._truth.drain()]
        self.plans += [p for _, p in self._plans.drain()]
        self.detections += [d for _, d in self._detections.drain()]

    def world(self) -> WorldState | None:
        return self._world.get(TEAM.world)

    def sim(self, **kw) -> SimControlReply:
        return codec.decode(SimControlReply, self.bus.query(
            FIELD.sim_control, codec.encode(SimControl(**kw)), timeout_s=5)[0])

    def goal(self, x: float, y: float, theta: float) -> int:
        t = time.monotonic_ns()
        self.bus.publish(TEAM.goal(0), MotionGoal(t_ns=t, robot_id=0, target=PoseGoal(
            x_m=x, y_m=y, theta_rad=theta)))
        return t

    def speed(self) -> float:
        r = self.truth[-1].robots[0]
        return math.hypot(r.vx_mps, r.vy_mps)


def recording_of(truth: list[SimTruth], t0_ns: int, order: sc.Order,
                 planned_s: float | None) -> Recording:
    """The scenario ``Recording`` the checks read: truth from ``t0_ns`` (scenario time 0 on
    the shared clock) on, the order at its scenario time, the planner's predicted duration."""
    rec = Recording()
    for t in truth:
        if t.t_ns >= t0_ns:
            rec.add_truth(msgspec.structs.replace(t, t_ns=t.t_ns - t0_ns))
    rec.orders.append((order.at_s, order))
    if planned_s is not None:
        rec.planned_s[0] = planned_s
    return rec


def detection_error_m(truth: list[SimTruth], detections: list[DetectionFrame]) -> np.ndarray:
    """Distance of each detection of robot 0 from the truth interpolated to its capture time."""
    t = np.array([x.t_ns for x in truth], dtype=float)
    xy = np.array([(x.robots[0].x_m, x.robots[0].y_m) for x in truth])
    det = np.array([(d.t_capture_ns, r.x_m, r.y_m) for d in detections for r in d.robots
                    if r.robot_id == 0 and t[0] <= d.t_capture_ns <= t[-1]])
    return np.hypot(det[:, 1] - np.interp(det[:, 0], t, xy[:, 0]),
                    det[:, 2] - np.interp(det[:, 0], t, xy[:, 1]))


@pytest.mark.slow
@pytest.mark.parametrize("camera_path", ["detections", "frames"])
def test_stack_as_processes_through_a_router_runs_goto_3m_and_survives_a_planner_restart(
        procs, camera_path):
    frames = camera_path == "frames"
    scenario = sc.load_scenario("goto_3m")
    robot = scenario.robots[0]
    order = scenario.orders[0]
    port = free_port()
    router = endpoint(port)
    client = ["--set", 'bus.mode="client"', "--set", "bus.listen=[]",
              "--set", f'bus.connect=["{router}"]', "--set", "team.robot_ids=[0]"]
    timings: dict[str, float] = {}
    t_start = time.monotonic()
    procs(["router", "--duration", "170", "--set", f'bus.listen=["{router}"]'], "router")
    wait_for(lambda: port_open(port), 30, "the router")   # a client fails if it is not up
    sim = procs(["sim", "serve", "--wall-clock", "--headless", "--duration", "170", *client,
                 "--set", f'realism="{scenario.realism}"', "--set", f"sim.seed={scenario.seed}",
                 "--set", f"sim_io.truth_rate_hz={TRUTH_RATE_HZ}",
                 *(FRAMES_RIG if frames else [])], "sim")
    vision = (procs(["vision", "--calib", "bus", "--duration", "170", *client], "vision")
              if frames else None)
    tracker = procs(["tracker", "--duration", "170", *client], "tracker")
    planner_args = ["planner", "--duration", "170", *client]
    planner = procs(planner_args, "planner")
    radio = procs(["radio", "--duration", "170", *client], "radio")
    obs = None
    try:
        obs = Observer(router)
        wait_for(lambda: obs.world() is not None, 60, "world states from the tracker process")
        timings["start_s"] = time.monotonic() - t_start

        # no multicast anywhere, nobody but the router listens, every connection is to it
        others = [sim, tracker, radio, *([vision] if vision else [])]
        for proc in (*others, planner):
            tcp, udp = process_sockets(proc.p.pid)
            assert udp == [], (proc.out, udp)
            assert tcp == [], (proc.out, tcp)
            wait_for(lambda p=proc: remote_ports(p.p.pid), 30, f"{proc.out.stem} to connect")
            assert set(remote_ports(proc.p.pid)) == {port}, proc.out

        reply = obs.sim(op="teleport_robot", team="blue", robot_id=0, x_m=robot.x_m,
                        y_m=robot.y_m, theta_rad=math.radians(robot.theta_deg))
        assert reply.ok, reply.error
        # scenario time 0 is the robot standing at its start, known to the stack: the tracker
        # (a camera frame period and the vision delay behind) has seen the teleport
        wait_for(lambda: tracked_at(obs.world(), robot.x_m, robot.y_m), 10,
                 "the tracker to see the teleported robot")
        time.sleep(order.at_s)
        obs.collect()
        goal = order.target
        t_goal = obs.goal(goal.x_m, goal.y_m, goal.theta_rad)
        time.sleep(scenario.duration_s - order.at_s)
        obs.collect()
        plans = [p for p in obs.plans if p.t_ns >= t_goal and p.samples]
        planned_s = plans[0].samples[-1].dt_s if plans else None
        rec = recording_of(obs.truth, t_goal - round(order.at_s * NS_PER_S), order, planned_s)
        # without the planner's published plan (RobotPlan) the arrival check keeps its time
        # bar and drops only the comparison with Ruckig's prediction
        checks = [c if planned_s is not None or not isinstance(c, sc.ArrivalCheck)
                  else msgspec.structs.replace(c, max_plan_factor=None) for c in scenario.checks]
        results = evaluate(rec, checks)
        for r in results:
            print(r.line())
        # the simulator's pace over the run (truth at a fixed sim-time rate, stamped on the wall):
        # below 1 the machine could not give it the CPU it needs, and wall-clock control
        # loops and physics no longer agree
        window = [t for t in obs.truth if t.t_ns >= t_goal]
        timings["sim_real_time_factor"] = len(window) / TRUTH_RATE_HZ / max(
            (window[-1].t_ns - t_goal) / NS_PER_S, 1e-9) if window else 0.0
        assert all(r.passed for r in results), ([r.line() for r in results], timings)
        timings["goto_3m_s"] = scenario.duration_s
        if frames:
            # what the tracker tracked came from the vision process: the simulator publishes
            # no detections on this path, so every one is our detector's, in both cameras, on
            # the calibrations it took from the bus (a wrong model puts the robot elsewhere)
            seen = [d for d in obs.detections if d.t_capture_ns >= t_goal]
            assert {d.camera_id for d in seen if d.robots} >= {0, 1}   # y < 0: cameras 0, 1
            assert all(d.t_sent_ns >= d.t_capture_ns for d in seen)
            # (median: a lag reset of the loaded sim between a capture and its publication
            # shifts that frame's wall stamp against the truth's, an outlier of centimetres)
            err = detection_error_m(obs.truth, seen)
            timings["detections_of_robot"] = len(err)
            timings["detection_median_mm"] = float(np.median(err)) * 1e3
            timings["detection_rms_mm"] = float(np.sqrt(np.mean(err**2))) * 1e3
            assert len(err) > 0.5 * FRAMES_FPS * (scenario.duration_s - order.at_s), timings
            assert timings["detection_median_mm"] < 2, timings

        # the planner dies mid-way to a second goal: every robot stops ...
        obs.goal(-1.5, -0.5, 0.0)
        wait_for(lambda: obs.collect() or obs.speed() > 1.0, 10, "the robot to be under way")
        planner.stop(signal.SIGKILL)
        killed_ns = time.monotonic_ns()
        wait_for(lambda: obs.collect() or (obs.truth[-1].t_ns > killed_ns + 600_000_000), 10,
                 "time to pass after the kill")
        stop_ns = next(t.t_ns for t in obs.truth if t.t_ns > killed_ns
                       and math.hypot(t.robots[0].vx_mps, t.robots[0].vy_mps) < 0.05)
        timeout_s = RadioConfig().command_timeout_s
        timings["stopped_after_kill_ms"] = (stop_ns - killed_ns) / 1e6
        assert obs.speed() < 0.01
        assert (stop_ns - killed_ns) / NS_PER_S < timeout_s + 0.5
        held = obs.truth[-1].robots[0]

        # ... and a restarted planner resumes the run; nothing else was restarted
        t_restart = time.monotonic()
        restarted = procs(planner_args, "planner")
        wait_for(lambda: remote_ports(restarted.p.pid), 30, "the restarted planner")
        time.sleep(0.5)             # its subscriptions reach the router
        obs.goal(-1.5, -0.5, 0.0)   # goals are not retained on the bus: the driver repeats it
        wait_for(lambda: obs.collect() or at(obs.truth[-1], -1.5, -0.5, 0.0), 30,
                 "the robot at the second goal")
        timings["restart_to_goal_s"] = time.monotonic() - t_restart
        assert math.hypot(held.x_m + 1.5, held.y_m + 0.5) > 0.3   # it had stopped short of it
        for proc in others:
            assert proc.p.poll() is None, proc.output()
    finally:
        if obs is not None:
            obs.bus.close()
    assert all(proc.stop() == 0 for proc in others)
    if vision is not None:
        assert "rejected none" in vision.output(), vision.output()
    lag = re.search(r"(\d+) lag resets", sim.output())
    timings["sim_lag_resets"] = int(lag.group(1)) if lag else -1
    timings["total_s"] = time.monotonic() - t_start
    print("\ndistributed timings:", {k: round(v, 2) for k, v in timings.items()})


def at(truth: SimTruth, x: float, y: float, theta: float) -> bool:
    r = truth.robots[0]
    return (math.hypot(r.x_m - x, r.y_m - y) < 0.01 and abs(r.theta_rad - theta) < 0.02
            and math.hypot(r.vx_mps, r.vy_mps) < 0.01)


def tracked_at(world: WorldState | None, x: float, y: float) -> bool:
    r = next((r for r in world.robots if r.robot_id == 0), None) if world else None
    return r is not None and math.hypot(r.x_m - x, r.y_m - y) < 0.005 and \
        math.hypot(r.vx_mps, r.vy_mps) < 0.05


@pytest.mark.slow
def test_planner_and_tracker_processes_fail_in_set_up_in_one_line_within_5_s(capsys):
    from support import SMALLSIZE, base_env

    from host.cli import main
    assert main(["planner", "--set", 'field.division="Z"']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("smallsize: error: ") and "field.division" in err[0]
    nowhere = endpoint(free_port())
    for stage in ("planner", "tracker"):
        t0 = time.monotonic()
        import subprocess
        r = subprocess.run([*SMALLSIZE, stage, "--set", 'bus.mode="client"', "--set",
                            "bus.listen=[]", "--set", f'bus.connect=["{nowhere}"]'],
                           env=base_env(), capture_output=True, text=True, timeout=30)
        assert r.returncode == 2 and time.monotonic() - t0 < 5 + 3   # + interpreter start-up
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "cannot open the Zenoh session" in lines[0], r.stderr
