"""A small world for tracker tests: robots on curved paths seen by several late cameras.

Independent of ``vision.tracker``: the truth is integrated here, detections are drawn here, and
the tracker only ever sees DetectionFrames and RobotCommands.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from core.clock import NS_PER_MS, NS_PER_S
from core.msgs import DetectedRobot, DetectionFrame, RobotCommand

#: An ellipse of semi-axes 4/3 m and 0.8 m at 1.5 rad/s: speed up to 2 m/s, acceleration up to
#: 3 m/s², while the heading turns at a varying rate.
ELLIPSE_W = 1.5
ELLIPSE_AX = (4 / 3, 0.8)


def ellipse(t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Pose (x, y, θ) and field velocity (vx, vy, ω) on the ellipse at ``t_s``."""
    w, (a, b) = ELLIPSE_W, ELLIPSE_AX
    pose = np.array([a * math.cos(w * t_s), b * math.sin(w * t_s),
                     math.remainder(0.8 * t_s + 0.5 * math.sin(2 * t_s), math.tau)])
    vel = np.array([-a * w * math.sin(w * t_s), b * w * math.cos(w * t_s),
                    0.8 + math.cos(2 * t_s)])
    return pose, vel


@dataclass
class CommandedRobot:
    """A robot whose body velocity follows its commands after ``dead_s`` with lag ``tau_s``
    (integrated at 1 ms); the commands steer it along ``path`` with a velocity feed-forward of
    ``lead_s`` and a proportional pull of ``kp`` toward the path."""

    path: Callable[[float], tuple[np.ndarray, np.ndarray]]
    dead_s: float = 0.025
    tau_s: float = 0.04
    lead_s: float = 0.065
    kp: float = 4.0
    pose: np.ndarray = field(default=None)  # type: ignore[assignment]
    body: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sent: list[tuple[int, np.ndarray]] = field(default_factory=list)
    _acting: int = -1

    def __post_init__(self) -> None:
        if self.pose is None:
            p, v = self.path(0.0)
            self.pose = p.copy()
            c, s = math.cos(p[2]), math.sin(p[2])
            self.body = np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])

    def command(self, t_ns: int) -> np.ndarray:
        """The body command sent at ``t_ns`` (remembered for the plant)."""
        t = t_ns / NS_PER_S
        _, vel = self.path(t + self.lead_s)
        ref, _ = self.path(t)
        err = ref[:2] - self.pose[:2]
        err_th = math.remainder(ref[2] - self.pose[2], math.tau)
        v = np.array([vel[0] + self.kp * err[0], vel[1] + self.kp * err[1],
                      vel[2] + self.kp * err_th])
        c, s = math.cos(self.pose[2]), math.sin(self.pose[2])
        u = np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])
        self.sent.append((t_ns, u))
        return u

    def step(self, t_ns: int, dt_s: float = 0.001) -> None:
        """Integrate one step ending at ``t_ns``."""
        while (self._acting + 1 < len(self.sent)
               and self.sent[self._acting + 1][0] + self.dead_s * NS_PER_S <= t_ns):
            self._acting += 1
        u = self.sent[self._acting][1] if self._acting >= 0 else self.body
        self.body = self.body + (u - self.body) * (1 - math.exp(-dt_s / self.tau_s))
        th = self.pose[2] + self.body[2] * dt_s / 2
        c, s = math.cos(th), math.sin(th)
        self.pose = self.pose + dt_s * np.array([c * self.body[0] - s * self.body[1],
                                                 s * self.body[0] + c * self.body[1],
                                                 self.body[2]])
        self.pose[2] = math.remainder(self.pose[2], math.tau)


@dataclass(frozen=True)
class Rig:
    """Cameras at ``fps`` with their own phase and delay; frames dropped with ``drop``."""

    delays_s: Sequence[float] = (0.035, 0.041, 0.048, 0.057)
    phases_s: Sequence[float] = (0.0, 0.004, 0.009, 0.013)
    fps: float = 60.0
    drop: float = 0.3
    sigma_m: float = 0.0013
    sigma_rad: float = 0.01


@dataclass
class Run:
    """What a tracker run produced: per ms after ``settle_s`` the error of the pose predicted
    to that instant, and the tracker's counts."""

    t_s: np.ndarray
    pos_err_m: np.ndarray
    theta_err_rad: np.ndarray
    counts: dict
    jumps_m: list[float]
    ids_seen: set


def drive(tracker, duration_s: float, rig: Rig = Rig(), seed: int = 1,
          robot: CommandedRobot | None = None, send_commands: bool = False,
          hidden: tuple[float, float] | None = None, settle_s: float = 0.2,
          command_period_s: float = 0.01, command_latency_s: float = 0.01) -> Run:
    """Run ``tracker`` for ``duration_s`` on one blue robot 3 (on the ellipse, or ``robot``).

    Frames reach the tracker when their camera's delay has passed; ``tracker.process(now)`` runs
    each ms something arrived and ``world(now)`` is compared with the truth at ``now``.
    ``hidden`` (t0, t1): no detection of the robot in that capture interval; ``jumps_m`` holds
    the change of the filtered pose at ``now`` caused by each of the first frames after it.
    Commands are stamped with ``t_ns`` = send time + ``command_latency_s`` (as the planner does).
    """
    rng = np.random.default_rng(seed)
    truth_log: dict[int, np.ndarray] = {}
    inflight: list[tuple[int, DetectionFrame]] = []
    period_ns = round(NS_PER_S / rig.fps)
    next_capture = [round(p * NS_PER_S) for p in rig.phases_s]
    frame_no = [0] * len(rig.delays_s)
    cmd_period_ns = round(command_period_s * NS_PER_S)
    ts, errs, th_errs, jumps = [], [], [], []
    ids = set()
    returned = 0
    for ms in range(round(duration_s * 1000) + 1):
        now = ms * NS_PER_MS
        t = now / NS_PER_S
        if robot is not None:
            if ms and now % cmd_period_ns == 0:
                u = robot.command(now)
                if send_commands:
                    tracker.queue_command("blue", RobotCommand(
                        t_ns=now + round(command_latency_s * NS_PER_S), robot_id=3,
                        vx_mps=float(u[0]), vy_mps=float(u[1]), omega_radps=float(u[2])))
            if ms:
                robot.step(now)
            pose = robot.pose.copy()
        else:
            pose, _ = ellipse(t)
        truth_log[now] = pose

        def truth_at(t_ns: int) -> np.ndarray:
            if robot is None:
                return ellipse(t_ns / NS_PER_S)[0]
            k0 = t_ns // NS_PER_MS * NS_PER_MS
            a, b = truth_log[k0], truth_log.get(k0 + NS_PER_MS, truth_log[k0])
            f = (t_ns - k0) / NS_PER_MS
            out = a + f * (b - a)
            out[2] = a[2] + f * math.remainder(b[2] - a[2], math.tau)
            return out
        for cam, delay in enumerate(rig.delays_s):
            if now < next_capture[cam]:
                continue
            capture = next_capture[cam]
            next_capture[cam] += period_ns
            frame_no[cam] += 1
            if rng.random() < rig.drop:
                continue
            robots = ()
            if hidden is None or not hidden[0] <= capture / NS_PER_S < hidden[1]:
                p = truth_at(capture)
                z = p + rng.normal(size=3) * (rig.sigma_m, rig.sigma_m, rig.sigma_rad)
                robots = (DetectedRobot(team="blue", robot_id=3, x_m=float(z[0]),
                                        y_m=float(z[1]),
                                        theta_rad=math.remainder(float(z[2]), math.tau)),)
            sent = capture + round(delay * NS_PER_S)
            inflight.append((sent, DetectionFrame(
                camera_id=cam, frame_number=frame_no[cam], t_capture_ns=capture, t_sent_ns=sent,
                robots=robots)))
        due = [f for s, f in inflight if s <= now]
        if due:
            inflight = [(s, f) for s, f in inflight if s > now]
            before = tracker.world(now)
            for f in due:
                tracker.queue_frame(f)
            tracker.process(now)
            if hidden is not None and returned < 3 and any(
                    f.robots and f.t_capture_ns >= hidden[1] * NS_PER_S for f in due):
                returned += 1
                a = {(r.team, r.robot_id): r for r in before.robots}.get(("blue", 3))
                b = {(r.team, r.robot_id): r for r in tracker.world(now).robots}.get(("blue", 3))
                jumps.append(math.inf if a is None or b is None
                             else math.hypot(a.x_m - b.x_m, a.y_m - b.y_m))
        if t >= settle_s:
            world = tracker.world(now)
            for r in world.robots:
                ids.add((r.team, r.robot_id))
            mine = [r for r in world.robots if (r.team, r.robot_id) == ("blue", 3)]
            ts.append(t)
            if mine:
                r = mine[0]
                errs.append(math.hypot(r.x_m - pose[0], r.y_m - pose[1]))
                th_errs.append(abs(math.remainder(r.theta_rad - pose[2], math.tau)))
            else:
                errs.append(math.inf)
                th_errs.append(math.inf)
    return Run(np.array(ts), np.array(errs), np.array(th_errs), tracker.counts, jumps, ids)
