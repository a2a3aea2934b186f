"""Detections from several cameras (and the commands sent) → the tracked robots and ball.

ER-Force's shape: ``queue_frame`` and ``queue_command`` as they arrive, ``process(now_ns)``, then
``world(t_ns)`` for any instant. Time is always an argument; nothing here reads a clock.

Filter: per object and axis (robots x, y, θ; ball x, y) a Kalman filter on (position,
velocity, acceleration), discretised exactly (``transition``). Without a known command the
acceleration is a slowly fading random walk (white jerk), so curved and accelerating motion is
predicted without lag. With the robot's sent body velocity as control input the velocity follows
the command as a first-order lag in the robot's own frame (a drive holds the body velocity while
the robot turns), and the acceleration state only carries what the command does not explain, so
the prediction leads the camera instead of lagging it. All objects of a frame are predicted,
updated and gated in one call of a compiled kernel (``vision.tracker_kernels``, numba), which
walks the tracks row by row: the numpy form it replaced cost a few dozen calls per command piece
on ~22 rows (docs/vision.md "Tracker speed").

Time order: frames from several cameras arrive late by different amounts, so they wait in capture
order for ``reorder_window_s`` behind the newest capture. The **committed** state has fused every
frame older than that and never changes again; a snapshot after each waiting frame gives the
**head** state, and a frame that arrives out of order is fused at its own instant by re-fusing
the waiting frames from the snapshot before it. ``world(t)`` predicts a copy of the head to ``t``
(latency compensation) and never disturbs the filter.

Cameras are merged by uncertainty: every detection is one Kalman update with its own R (the
detection sigma over the detector's confidence), so overlapping cameras at one instant give the
inverse-variance weighted mean. A detection whose Mahalanobis distance from the prediction is
beyond the gate is rejected as an outlier; ``reset_after_outliers`` in a row restart the track
there (a robot that really moved, e.g. was carried). An object not seen is predicted for
``lost_after_s`` and then dropped.
"""

from __future__ import annotations

import bisect
import collections
import itertools
import math
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
from msgspec import Meta

from core.clock import NS_PER_S
from core.config import Section
from core.msgs import (
    BallState,
    DetectedRobot,
    DetectionFrame,
    RobotCommand,
    RobotState,
    Team,
    WorldState,
)
from vision.jit import tracker_kernels

Positive = Annotated[float, Meta(gt=0.0)]
NonNegative = Annotated[float, Meta(ge=0.0)]
#: One sigma of a new track's velocity (m/s, rad/s) and acceleration (m/s², rad/s²).
UNKNOWN_SPEED = 2.0
UNKNOWN_ACCEL = 4.0
#: Headings come in (−π, π]; beyond this a detection is garbage, not a wrapped angle.
MAX_ABS_ANGLE_RAD = 10.0
#: Commands no prediction needs any more are dropped once a robot has this many, looked for
#: every this long (committed time; dropping them sooner would change no prediction, only cost
#: a look at every robot's history every frame). A robot's whole history goes as soon as its
#: newest command is ``command_hold_s + lost_after_s`` old (that does change its predictions).
TRIM_COMMANDS = 16
TRIM_PERIOD_NS = 250_000_000
#: Body speeds beyond these are no command a robot could follow (m/s, rad/s): refused.
MAX_COMMAND_SPEED_MPS = 10.0
MAX_COMMAND_OMEGA_RADPS = 100.0
#: A commanded displacement of this many position sigmas is as much evidence as the prior that
#: the robot follows its commands (``TrackerConfig.command_trust_s``).
TRUST_PRIOR_SIGMAS = 2.0
#: A robot that makes this share of its commanded motion or more is taken to follow its
#: commands: the drive model's own error fits a free robot less than 1 (0.9-1 with a drive model
#: 5 ms off on the issue's rig, 0.67 while the simulated robot accelerated to 3 m/s), and a gain
#: below 1 there only mispredicts a robot that follows its commands; a held robot fits about 0.
TRUST_FULL = 0.5


class TrackerConfig(Section, kw_only=True):
    """Noise model, gating, timing and the command model of the tracker (SI units).

    Detection sigmas fit SSL-Vision's typical noise. The process noise is a white jerk (how
    fast an object may change its acceleration unannounced); an acceleration nothing explains
    decays with ``*_accel_decay_s`` (so a lost object does not accelerate away). A sent command
    acts ``command_delay_s`` after its ``t_ns`` (the instant it was meant to take effect) and the
    velocity follows it as a first-order lag of ``command_tau_s`` (defaults fitted to our
    planner's commands on the simulated drive, docs/tracker.md; calibrate them for a real robot
    from its logged commands and vision); a command counts for ``command_hold_s`` (the robots'
    watchdog), after which the robot brakes to rest. ``reorder_window_s`` is how late a frame
    may be behind the newest capture and still be fused in order. ``max_position_m`` bounds
    believable coordinates.
    """

    robot_pos_sigma_m: Positive = 0.002
    robot_theta_sigma_rad: Positive = 0.02
    robot_jerk_sigma_mps3: Positive = 40.0
    robot_angular_jerk_sigma_radps3: Positive = 400.0
    robot_accel_decay_s: NonNegative = 0.3
    ball_pos_sigma_m: Positive = 0.003
    ball_jerk_sigma_mps3: Positive = 200.0
    ball_accel_decay_s: NonNegative = 0.2
    lost_after_s: Positive = 1.5
    reorder_window_s: NonNegative = 0.1
    gate_chi2_robot: Positive = 30.0
    gate_chi2_ball: Positive = 25.0
    reset_after_outliers: Annotated[int, Meta(ge=1)] = 3
    min_confidence: Annotated[float, Meta(ge=0.0, le=1.0)] = 0.05
    use_commands: bool = True
    command_tau_s: NonNegative = 0.01
    command_delay_s: NonNegative = 0.0
    command_hold_s: Positive = 0.1
    command_trust_s: NonNegative = 0.1
    max_position_m: Positive = 20.0


class _Bank:
    """Kalman filters of many objects with ``axes`` axes each.

    ``x`` (N, A, 3) state (position, velocity, acceleration) and ``P`` (N, A, 3, 3) its
    covariance, both valid at ``t_ns`` (N,);
    ``seen_ns`` the instant of the last fused detection and ``confidence`` its confidence;
    ``outliers`` rejected detections in a row, the newest at ``alt_z`` / ``alt_ns``;
    ``gain`` (N,) how much of its commanded translation a robot is predicted to make, fitted
    from ``trust`` (N, 2) (``vision.tracker_kernels.measure``; 1 for a new track).
    """

    _ARRAYS = ("x", "P", "t_ns", "seen_ns", "confidence", "outliers", "alt_z", "alt_ns", "gain",
               "trust")

    def __init__(self, axes: int) -> None:
        self.axes = axes
        self.keys: list[tuple] = []
        self.index: dict[tuple, int] = {}
        self.x = np.zeros((0, axes, 3))
        self.P = np.zeros((0, axes, 3, 3))
        self.t_ns = np.zeros(0, np.int64)
        self.seen_ns = np.zeros(0, np.int64)
        self.confidence = np.zeros(0)
        self.outliers = np.zeros(0, np.int64)
        self.alt_z = np.zeros((0, axes))
        self.alt_ns = np.zeros(0, np.int64)
        self.gain = np.zeros(0)
        self.trust = np.zeros((0, 2))

    def copy(self) -> _Bank:
        new = object.__new__(_Bank)  # not __init__: its empty arrays would be thrown away
        new.axes = self.axes
        new.keys = list(self.keys)
        new.index = dict(self.index)
        for name in self._ARRAYS:
            setattr(new, name, getattr(self, name).copy())
        return new

    def add(self, key: tuple, z: np.ndarray, R: np.ndarray, t_ns: int,
            confidence: float) -> None:
        """A new track at measurement ``z`` (A,) of variance ``R`` (A,), velocity unknown."""
        self.index[key] = len(self.keys)
        self.keys.append(key)
        x = np.zeros((1, self.axes, 3))
        x[0, :, 0] = z
        P = np.zeros((1, self.axes, 3, 3))
        P[0, :, 0, 0] = R
        P[0, :, 1, 1] = UNKNOWN_SPEED**2
        P[0, :, 2, 2] = UNKNOWN_ACCEL**2
        self.x = np.concatenate([self.x, x])
        self.P = np.concatenate([self.P, P])
        self.t_ns = np.append(self.t_ns, np.int64(t_ns))
        self.seen_ns = np.append(self.seen_ns, np.int64(t_ns))
        self.confidence = np.append(self.confidence, confidence)
        self.outliers = np.append(self.outliers, np.int64(0))
        self.alt_z = np.concatenate([self.alt_z, z[None]])
        self.alt_ns = np.append(self.alt_ns, np.int64(t_ns))
        self.gain = np.append(self.gain, 1.0)
        self.trust = np.concatenate([self.trust, np.zeros((1, 2))])

    def keep(self, mask: np.ndarray) -> None:
        """Drop the tracks where ``mask`` is False."""
        self.keys = [k for k, m in zip(self.keys, mask, strict=True) if m]
        self.index = {k: i for i, k in enumerate(self.keys)}
        for name in self._ARRAYS:
            setattr(self, name, getattr(self, name)[mask])


class _Commands:
    """The sent commands of every robot, stored as the kernels read them: robot ``slot[key]``'s
    first ``count[slot]`` entries of row ``slot`` of ``t_ns`` (K, cap) (effect instants, sorted)
    and ``u`` (K, cap, 3) (body commands vx, vy, ω). Commands nearly always arrive in time order,
    so an insert is an append; rows and capacity grow by doubling."""

    def __init__(self) -> None:
        self.slot: dict[tuple, int] = {}
        self.last_ns: dict[tuple, int] = {}  # per robot: its newest effect instant
        self._free: list[int] = []
        self.t_ns = np.zeros((0, 8), np.int64)
        self.u = np.zeros((0, 8, 3))
        self.count = np.zeros(0, np.int64)

    def insert(self, key: tuple, t_ns: int, u: tuple[float, float, float]) -> None:
        """Command ``u`` acting from ``t_ns`` (after any equal instant already held)."""
        s = self.slot.get(key)
        if s is None:
            if not self._free:
                self._grow(rows=True)
            s = self.slot[key] = self._free.pop()
        n = int(self.count[s])
        if n == self.t_ns.shape[1]:
            self._grow(rows=False)
        times, us = self.t_ns[s], self.u[s]
        k = n if n == 0 or t_ns >= times[n - 1] else int(np.searchsorted(times[:n], t_ns, "right"))
        if k < n:
            times[k + 1:n + 1] = times[k:n].copy()
            us[k + 1:n + 1] = us[k:n].copy()
        times[k] = t_ns
        us[k] = u
        self.count[s] = n + 1
        if k == n:
            self.last_ns[key] = t_ns

    def times(self, key: tuple) -> np.ndarray:
        """Robot ``key``'s effect instants (a view)."""
        s = self.slot[key]
        return self.t_ns[s, :self.count[s]]

    def drop_first(self, key: tuple, k: int) -> None:
        """Forget robot ``key``'s first ``k`` commands."""
        s = self.slot[key]
        n = int(self.count[s])
        self.t_ns[s, :n - k] = self.t_ns[s, k:n].copy()
        self.u[s, :n - k] = self.u[s, k:n].copy()
        self.count[s] = n - k

    def remove(self, key: tuple) -> None:
        """Forget robot ``key``'s commands."""
        s = self.slot.pop(key)
        del self.last_ns[key]
        self.count[s] = 0
        self._free.append(s)

    def _grow(self, rows: bool) -> None:
        k, cap = self.t_ns.shape
        new_k, new_cap = (max(2 * k, 8), cap) if rows else (k, 2 * cap)
        t = np.zeros((new_k, new_cap), np.int64)
        u = np.zeros((new_k, new_cap, 3))
        t[:k, :cap], u[:k, :cap] = self.t_ns, self.u
        self.t_ns, self.u = t, u
        if rows:
            self.count = np.concatenate([self.count, np.zeros(new_k - k, np.int64)])
            self._free.extend(range(new_k - 1, k - 1, -1))


@dataclass
class _State:
    """Everything the filter knows after fusing frames up to ``t_ns``; ``counts``: what the
    frame that made this state did (fused, outliers, ...), added to the totals once."""

    robots: _Bank
    ball: _Bank
    t_ns: int
    counts: collections.Counter = field(default_factory=collections.Counter)

    def copy(self) -> _State:
        return _State(self.robots.copy(), self.ball.copy(), self.t_ns)


def _rate(tau_s: float) -> float:
    """1/τ of a first-order lag, 0 for τ = 0 (no lag: ``*_accel_decay_s`` = 0 never decays)."""
    return 1.0 / tau_s if tau_s > 0 else 0.0


def _drive_rate(tau_s: float) -> float:
    """α of the commanded drive: 1/τ, and for τ = 0 a lag far below any frame period."""
    return 1.0 / tau_s if tau_s > 0 else 1e6


def transition(h_s: np.ndarray, alpha: float, beta: float) -> tuple[np.ndarray, np.ndarray]:
    """F (N, 3, 3) and B (N, 3) of the exact discretisation over ``h_s`` (N,) of

    p' = v,  v' = a + α·(u − v),  a' = −β·a

    (position, velocity, acceleration; u the commanded velocity, α = 1/τ of the drive when a
    command is known and 0 otherwise, β = 1/τ of the unexplained acceleration's decay).
    """
    h = np.asarray(h_s, float).reshape(-1)
    F, B = tracker_kernels().transition_rows(h, float(alpha), float(beta))
    return F.reshape(-1, 3, 3), B


def predict(x: np.ndarray, P: np.ndarray | None, dt_s, q: np.ndarray, decay_s: float,
            u: np.ndarray | None = None, has_u: np.ndarray | None = None,
            tau_s: float = 0.0) -> tuple[np.ndarray, np.ndarray | None]:
    """One Kalman prediction of (N, A, 3) states and (N, A, 3, 3) covariances over ``dt_s`` (N,).

    Where ``has_u`` (N,) the velocity follows the control ``u`` (N, A) as a first-order lag of
    ``tau_s``; elsewhere it changes only by the acceleration state, which decays with
    ``decay_s`` (0: never). ``q`` (A,) is the variance of the white jerk noise (x and P times
    F, P plus Q = G Gᵀ q with G = (dt³/6, dt²/2, dt): a jerk constant over the step). With
    ``P`` None only the state is predicted.
    """
    x = np.asarray(x, float)
    n, axes = x.shape[:2]
    dt = np.broadcast_to(np.asarray(dt_s, float).reshape(-1), (n,))
    if u is None or has_u is None:
        u, has_u = np.zeros((n, axes)), np.zeros(n, bool)
    with_p = P is not None
    x_new, P_new = tracker_kernels().predict_rows(
        x, np.asarray(P, float) if with_p else _NO_COVARIANCE[axes], with_p, dt,
        np.asarray(q, float), _rate(decay_s), np.asarray(u, float), np.asarray(has_u, bool),
        _drive_rate(tau_s))
    return x_new, (P_new if with_p else None)


def update(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray,
           wrap_axis: int = -1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One Kalman update of (N, A, 3) states with position measurements ``z`` (N, A) of
    variance ``R`` (N, A) (H = [1, 0, 0]: the camera measures position only); returns (x, P,
    d²) with d² the Mahalanobis distance² (N,) of the innovation. The angle on ``wrap_axis``
    (−1: none) uses the short way round."""
    return tracker_kernels().update(x, P, z, R, wrap_axis)


def mahalanobis2(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray,
                 wrap_axis: int = -1) -> np.ndarray:
    """d² (N,) of measurements ``z`` (N, A) against predicted states (N, A, 3)."""
    return update(x, P, z, R, wrap_axis)[2]


#: What stands in for the covariances when only states are predicted, per number of axes.
_NO_COVARIANCE = {axes: np.zeros((0, axes, 3, 3)) for axes in (2, 3)}
#: The ball's (empty) command history: counts, instants, commands.
_NO_COMMANDS = (np.zeros(0, np.int64), np.zeros((0, 1), np.int64), np.zeros((0, 1, 3)))
#: The robots' heading axis, wrapped to (−π, π].
THETA_AXIS = 2


#: What the tracker counts (``Tracker.counts``): input refused, and what became of detections.
COUNTS = ("frames", "frames_late", "frames_future", "detections", "outliers", "restarts",
          "low_confidence", "duplicates", "out_of_range", "tracks_dropped", "commands",
          "commands_late", "commands_refused")


class Tracker:
    """Fuses detection frames (and optionally sent commands) into tracked robots and the ball."""

    def __init__(self, cfg: TrackerConfig | None = None) -> None:
        self.cfg = c = cfg or TrackerConfig()
        self._r_robot = np.array([c.robot_pos_sigma_m, c.robot_pos_sigma_m,
                                  c.robot_theta_sigma_rad]) ** 2
        self._q_robot = np.array([c.robot_jerk_sigma_mps3, c.robot_jerk_sigma_mps3,
                                  c.robot_angular_jerk_sigma_radps3]) ** 2
        self._r_ball = np.full(2, c.ball_pos_sigma_m) ** 2
        self._q_ball = np.full(2, c.ball_jerk_sigma_mps3) ** 2
        self._window_ns = round(c.reorder_window_s * NS_PER_S)
        self._lost_ns = round(c.lost_after_s * NS_PER_S)
        self._hold_ns = round(c.command_hold_s * NS_PER_S)
        self._cmd_delay_ns = round(c.command_delay_s * NS_PER_S)
        self._trust_rate = _rate(c.command_trust_s) if c.use_commands else 0.0
        #: Σ e·e of a commanded displacement in the noise (2 σ): the fit's prior weight (m²)
        self._trust_prior = (TRUST_PRIOR_SIGMAS * c.robot_pos_sigma_m) ** 2
        self.committed = _State(_Bank(3), _Bank(2), -(2**62))
        self._inbox: list[DetectionFrame] = []
        self._pending: list[tuple[int, int, int, DetectionFrame]] = []  # (t, cam, seq, frame)
        self._snapshots: list[_State] = []
        self._dirty = 0  # first pending frame whose snapshot must be recomputed
        self._seq = 0
        self._newest_ns = -(2**62)
        self._commands = _Commands()
        self._trim_ns = -(2**62)  # the committed instant of the next look for old commands
        self._counts: collections.Counter = collections.Counter()
        # robots (3 axes) and ball (2): (head, t_ns, x, t0_ns) of the last ``world`` answer
        self._coast_cache: dict[int, tuple] = {}
        # the kernels' model arguments after the command history (``_model``)
        self._ball_model = (*_NO_COMMANDS, self._hold_ns, self._q_ball,
                            _rate(c.ball_accel_decay_s), _drive_rate(c.command_tau_s), -1)
        self._robot_model = (self._hold_ns, self._q_robot, _rate(c.robot_accel_decay_s),
                             _drive_rate(c.command_tau_s), THETA_AXIS)

    @property
    def counts(self) -> dict[str, int]:
        """Every name of ``COUNTS``: frames fused (committed or waiting), frames refused as too
        late or from the future, detections fused, rejected and why, commands queued."""
        total = collections.Counter(self._counts)
        for snap in self._snapshots:
            total.update(snap.counts)
        return {name: total[name] for name in COUNTS}

    # --- input ------------------------------------------------------------------------

    def queue_frame(self, frame: DetectionFrame) -> None:
        """Hold one camera frame for the next ``process``."""
        self._inbox.append(frame)

    def queue_command(self, team: Team, cmd: RobotCommand) -> None:
        """Hold one sent command (robot-frame body velocity, meant to act from ``cmd.t_ns``)."""
        if not self.cfg.use_commands:
            return
        if (math.hypot(cmd.vx_mps, cmd.vy_mps) > MAX_COMMAND_SPEED_MPS
                or abs(cmd.omega_radps) > MAX_COMMAND_OMEGA_RADPS):
            self._counts["commands_refused"] += 1
            return
        key = (team, cmd.robot_id)
        t = cmd.t_ns + self._cmd_delay_ns
        if t < self.committed.t_ns:
            self._counts["commands_late"] += 1  # kept, but committed frames stay as fused
        self._commands.insert(key, t, (cmd.vx_mps, cmd.vy_mps, cmd.omega_radps))
        self._counts["commands"] += 1
        if any(t < cached[1] for cached in self._coast_cache.values()):
            self._coast_cache.clear()  # it changes a prediction already made
        # waiting frames after the effect instant were fused without it: fuse them again
        if self._pending and t < self._pending[-1][0]:
            first = bisect.bisect_right(self._pending, t, key=lambda p: p[0])
            self._dirty = min(self._dirty, first)

    # --- processing -------------------------------------------------------------------

    def process(self, now_ns: int) -> None:
        """Fuse the queued frames in capture order; commit what left the reorder window.

        ``now_ns`` is the instant of this call; a frame captured after it is refused.
        """
        for frame in self._inbox:
            t = frame.t_capture_ns
            if t > now_ns:
                self._counts["frames_future"] += 1
                continue
            if t <= self.committed.t_ns or t < self._newest_ns - self._window_ns:
                self._counts["frames_late"] += 1
                continue
            item = (t, frame.camera_id, self._seq, frame)
            self._seq += 1
            k = bisect.bisect_right(self._pending, item[:3], key=lambda p: p[:3])
            self._pending.insert(k, item)
            self._snapshots.insert(k, self.committed)  # placeholder, recomputed below
            self._dirty = min(self._dirty, k)
            self._newest_ns = max(self._newest_ns, t)
        self._inbox.clear()
        for k in range(self._dirty, len(self._pending)):
            base = self._snapshots[k - 1] if k else self.committed
            self._snapshots[k] = self._fuse(base.copy(), self._pending[k][3])
        self._dirty = len(self._pending)
        horizon = self._newest_ns - self._window_ns
        while self._pending and self._pending[0][0] < horizon:
            self._pending.pop(0)
            self.committed = self._snapshots.pop(0)
            self._counts.update(self.committed.counts)
            self.committed.counts = collections.Counter()
            self._dirty -= 1
        self._forget(self.committed.t_ns)

    def _forget(self, t_commit_ns: int) -> None:
        """Drop tracks lost before the committed instant and commands nobody needs any more."""
        for name in ("robots", "ball"):
            head = getattr(self.head, name)
            gone = np.flatnonzero(head.seen_ns < t_commit_ns - self._lost_ns)
            if not len(gone):
                continue
            lost = {head.keys[i] for i in gone}
            self._counts["tracks_dropped"] += len(lost)
            for state in (self.committed, *self._snapshots):
                bank = getattr(state, name)
                bank.keep(np.array([k not in lost for k in bank.keys], bool))
        robots = self.committed.robots
        commands = self._commands
        expiry_ns = t_commit_ns - self._hold_ns - self._lost_ns  # newest command before: gone
        if not commands.slot or (t_commit_ns < self._trim_ns
                                 and min(commands.last_ns.values()) >= expiry_ns):
            return
        self._trim_ns = t_commit_ns + TRIM_PERIOD_NS
        keys = list(commands.slot)
        slots = np.fromiter(commands.slot.values(), np.int64, len(keys))
        # keep what acts after the robot's committed instant (its last update, which lies back
        # when it was last seen): the command in effect then and everything after. Keeping
        # more changes no prediction: every later prediction starts at or after that instant,
        # so it reads the command in effect there and later ones, and an older command's
        # watchdog expiry is never a cut (the command in effect came after it)
        index = robots.index
        rows = np.array([index.get(k, -1) for k in keys])  # −1: the appended commit instant
        since = np.minimum(np.append(robots.t_ns, t_commit_ns)[rows], t_commit_ns)
        count = commands.count[slots]
        times = commands.t_ns[slots]
        held = np.arange(times.shape[1])[None, :] < count[:, None]
        first = ((times <= since[:, None]) & held).sum(axis=1) - 1
        expired = times[np.arange(len(keys)), count - 1] < expiry_ns
        for j in np.flatnonzero(expired | (first >= TRIM_COMMANDS)).tolist():
            if expired[j]:
                commands.remove(keys[j])
            else:
                commands.drop_first(keys[j], int(first[j]))

    @property
    def head(self) -> _State:
        """The state after every frame fused so far (committed plus the reorder window)."""
        return self._snapshots[-1] if self._snapshots else self.committed

    # --- the filter steps -------------------------------------------------------------

    def _fuse(self, state: _State, frame: DetectionFrame) -> _State:
        """``state`` (a copy) with ``frame`` fused; its ``counts`` say what the frame did."""
        t = frame.t_capture_ns
        c = self.cfg
        n = state.counts
        n["frames"] += 1
        robots: dict[tuple, DetectedRobot] = {}
        for r in frame.robots:
            if self._refused(r.confidence, r.x_m, r.y_m, n, r.theta_rad):
                continue
            key = (r.team, r.robot_id)
            if key in robots:
                n["duplicates"] += 1
                if robots[key].confidence >= r.confidence:
                    continue
            robots[key] = r
        if robots:
            found = robots.values()
            # fromiter over flat values: np.array of a list of tuples costs several times more
            z = np.fromiter(itertools.chain.from_iterable((r.x_m, r.y_m, r.theta_rad)
                                                          for r in found),
                            float, 3 * len(found)).reshape(-1, 3)
            conf = np.fromiter((r.confidence for r in found), float, len(found))
            self._measure(state.robots, list(robots), z, conf, t, self._r_robot,
                          c.gate_chi2_robot, n)
        balls = [b for b in frame.balls if not self._refused(b.confidence, b.x_m, b.y_m, n)]
        if balls:
            z = np.fromiter(itertools.chain.from_iterable((b.x_m, b.y_m) for b in balls), float,
                            2 * len(balls)).reshape(-1, 2)
            conf = np.fromiter((b.confidence for b in balls), float, len(balls))
            bank = state.ball
            best = int(np.argmax(conf))
            if bank.keys and len(z) > 1:
                # the candidate nearest the prediction in Mahalanobis distance
                x, P = self._predicted(bank, [0], t)
                d2 = mahalanobis2(np.repeat(x, len(z), 0), np.repeat(P, len(z), 0), z,
                                  self._r_ball / conf[:, None])
                best = int(np.argmin(d2))
            self._measure(bank, [("ball",)], z[best:best + 1], conf[best:best + 1], t,
                          self._r_ball, c.gate_chi2_ball, n)
        state.t_ns = t
        return state

    def _refused(self, confidence: float, x_m: float, y_m: float, n: collections.Counter,
                 theta_rad: float = 0.0) -> bool:
        """True (and counted) for a detection too unsure or too far out to believe."""
        if confidence < self.cfg.min_confidence:
            n["low_confidence"] += 1
            return True
        lim = self.cfg.max_position_m
        if abs(x_m) > lim or abs(y_m) > lim or abs(theta_rad) > MAX_ABS_ANGLE_RAD:
            n["out_of_range"] += 1
            return True
        return False

    def _model(self, axes: int, keys: list[tuple]) -> tuple:
        """What the kernels need to predict tracks ``keys`` of a bank with ``axes`` axes: each
        one's command slot (−1: none), the command history (``_Commands``), the jerk variances,
        the acceleration's decay rate, the drive's rate and the wrapped axis (the constants
        made once, in ``__init__``)."""
        if axes == 2:
            return (np.full(len(keys), -1, np.int64), *self._ball_model)
        cmds = self._commands
        slot = cmds.slot
        return (np.array([slot.get(k, -1) for k in keys], np.int64), cmds.count, cmds.t_ns, cmds.u,
                *self._robot_model)

    def _predicted(self, bank: _Bank, rows, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """States and covariances of tracks ``rows`` predicted to ``t_ns`` (bank unchanged)."""
        rows = np.asarray(rows, int)
        return self._propagate(bank.axes, [bank.keys[i] for i in rows], bank.x[rows],
                               bank.P[rows], bank.t_ns[rows], t_ns, bank.gain[rows])

    def _propagate(self, axes: int, keys: list[tuple], x: np.ndarray, P: np.ndarray | None,
                   t0_ns: np.ndarray, t_ns: int, gain: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray | None]:
        """States ``x`` (and ``P`` unless None) valid at ``t0_ns`` (N,) predicted to ``t_ns``.

        Robots with a command history follow ``gain`` (N,) of its translation
        (``vision.tracker_kernels.propagate``: the interval cut at every command and watchdog
        expiry, commanded robots driven in their own frame, the heading wrapped); the ball and
        robots without commands coast.
        """
        with_p = P is not None
        slots, *model = self._model(axes, keys)
        x, P = tracker_kernels().propagate(
            x, P if with_p else _NO_COVARIANCE[axes], with_p, np.asarray(t0_ns, np.int64),
            int(t_ns), slots, gain, *model)
        return x, (P if with_p else None)

    def _measure(self, bank: _Bank, keys: list[tuple], z: np.ndarray, conf: np.ndarray,
                 t_ns: int, r: np.ndarray, gate: float, n: collections.Counter) -> None:
        """Predict the tracks of ``keys`` to ``t_ns``, gate and fuse ``z``; start new tracks.

        The known tracks in one kernel call (``vision.tracker_kernels.measure``): a detection whose
        Mahalanobis distance² exceeds ``gate`` is an outlier, ``reset_after_outliers`` in a row
        restart the track there, moving as the outliers did.
        """
        R = r[None, :] / conf[:, None]  # R: measurement variance, larger when less confident
        index = bank.index
        rows = [index.get(k, -1) for k in keys]
        known = [j for j, i in enumerate(rows) if i >= 0]
        if known:
            if len(known) == len(keys):  # the usual case: every object already tracked
                z_k, R_k, conf_k, keys_k = z, R, conf, keys
            else:
                js = np.array(known)
                z_k, R_k, conf_k, keys_k = z[js], R[js], conf[js], [keys[j] for j in known]
                rows = [rows[j] for j in known]
            slots, *model = self._model(bank.axes, keys_k)
            outliers, restarts = tracker_kernels().measure(
                bank.x, bank.P, bank.t_ns, bank.seen_ns, bank.confidence, bank.outliers,
                bank.alt_z, bank.alt_ns, bank.gain, bank.trust, np.array(rows, np.int64), z_k,
                R_k, conf_k, int(t_ns), float(gate), self.cfg.reset_after_outliers, slots,
                *model, UNKNOWN_SPEED, UNKNOWN_ACCEL, self._trust_rate, self._trust_prior,
                TRUST_FULL)
            n["detections"] += len(known) - outliers
            if outliers:
                n["outliers"] += outliers
            if restarts:
                n["restarts"] += restarts
        if len(known) < len(keys):
            for j, k in enumerate(keys):
                if k not in index:
                    bank.add(k, z[j].copy(), R[j], t_ns, float(conf[j]))
                    n["detections"] += 1

    # --- output -----------------------------------------------------------------------

    def world(self, t_ns: int | None = None) -> WorldState:
        """The field predicted to ``t_ns`` (default: the newest capture fused, 0 before any).

        Objects not seen for ``lost_after_s`` before ``t_ns`` are left out; the filter itself
        is not changed.
        """
        head = self.head
        t = (max(head.t_ns, 0) if t_ns is None else int(t_ns))
        robots: tuple[RobotState, ...] = ()
        x = self._coasted(head, head.robots, t)
        alive = head.robots.seen_ns >= t - self._lost_ns
        if alive.any():
            # each robot's (x, vx, y, vy, θ, ω) as one flat row, unpacked in the loop
            rows = x[:, :, :2].reshape(len(x), 6).tolist()
            robots = tuple(
                RobotState(team=team, robot_id=rid, x_m=px, y_m=py, theta_rad=th, vx_mps=vx,
                           vy_mps=vy, omega_radps=om)
                for (team, rid), (px, vx, py, vy, th, om), ok
                in zip(head.robots.keys, rows, alive.tolist(), strict=True) if ok)
        ball = None
        if head.ball.keys and head.ball.seen_ns[0] >= t - self._lost_ns:
            b = self._coasted(head, head.ball, t)[0]
            ball = BallState(x_m=float(b[0, 0]), y_m=float(b[1, 0]), vx_mps=float(b[0, 1]),
                             vy_mps=float(b[1, 1]))
        return WorldState(t_ns=t, robots=robots, ball=ball)

    def _coasted(self, head: _State, bank: _Bank, t_ns: int) -> np.ndarray:
        """Every track's state (mean only) predicted to ``t_ns``.

        Asked again for a later instant with the same head, the prediction continues from the
        previous answer, so an object hidden for a while costs one step per call, not the
        whole way from where it was last seen.
        """
        key = bank.axes  # one entry per kind of bank: an older head's answer is no use
        cached = self._coast_cache.get(key)
        if cached is not None and cached[0] is head and cached[1] <= t_ns:
            _, _, x0, t0 = cached
        else:
            x0, t0 = bank.x, bank.t_ns
        x, _ = self._propagate(bank.axes, bank.keys, x0, None, t0, t_ns, bank.gain)
        self._coast_cache[key] = (head, t_ns, x, np.maximum(t0, t_ns))
        return x

    def last_seen(self) -> dict[tuple, tuple[int, float]]:
        """(instant of the last fused detection, its confidence) per tracked robot ((team, id))
        and for the ball (``("ball",)``)."""
        out = {}
        for bank in (self.head.robots, self.head.ball):
            for i, key in enumerate(bank.keys):
                out[key] = (int(bank.seen_ns[i]), float(bank.confidence[i]))
        return out
