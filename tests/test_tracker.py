"""The tracker against independent computations: the filter's algebra, time order, camera merge,
gating, loss, commands as control input, and the issue's accuracy figures."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tracking_sim import CommandedRobot, Rig, drive, ellipse

from core.clock import NS_PER_MS, NS_PER_S
from core.msgs import DetectedBall, DetectedRobot, DetectionFrame, RobotCommand
from vision.tracker import Tracker, TrackerConfig, predict, transition

# --- the filter's algebra against textbook matrices ------------------------------------------


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (independent of the
    tracker's closed form)."""
    norm = np.abs(a).sum(axis=1).max()
    k = max(0, math.ceil(math.log2(norm)) + 4) if norm > 0 else 0
    m = a / 2**k
    out = np.eye(len(a))
    term = np.eye(len(a))
    for i in range(1, 20):
        term = term @ m / i
        out = out + term
    for _ in range(k):
        out = out @ out
    return out


@pytest.mark.parametrize("alpha", [0.0, 1 / 0.045, 1 / 0.3, 1e3])
@pytest.mark.parametrize("beta", [0.0, 1 / 0.3])
@pytest.mark.parametrize("h", [1e-9, 0.004, 0.0167, 0.25, 1.0])
def test_transition_is_the_exact_discretisation(alpha, beta, h):
    """F and B equal exp([[A, b], [0, 0]]·h) of p' = v, v' = a + α(u − v), a' = −βa."""
    aug = np.zeros((4, 4))
    aug[0, 1] = 1.0
    aug[1, 1], aug[1, 2], aug[1, 3] = -alpha, 1.0, alpha
    aug[2, 2] = -beta
    ref = expm(aug * h)
    F, B = transition(np.array([h]), alpha, beta)
    np.testing.assert_allclose(F[0], ref[:3, :3], rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(B[0], ref[:3, 3], rtol=1e-7, atol=1e-12)


def test_predict_propagates_mean_and_covariance_like_the_textbook():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(2, 3, 3))
    L = rng.normal(size=(2, 3, 3, 3))
    P = L @ L.swapaxes(-1, -2)
    q = np.array([4.0, 9.0, 25.0])
    u = rng.normal(size=(2, 3))
    dt = np.array([0.02, 0.005])
    has = np.array([True, False])
    x1, P1 = predict(x, P, dt, q, 0.3, u, has, 0.05)
    for n in range(2):
        alpha = 1 / 0.05 if has[n] else 0.0
        F, B = transition(dt[n:n + 1], alpha, 1 / 0.3)
        G = np.array([dt[n] ** 3 / 6, dt[n] ** 2 / 2, dt[n]])
        for a in range(3):
            want_x = F[0] @ x[n, a] + (B[0] * u[n, a] if has[n] else 0)
            want_P = F[0] @ P[n, a] @ F[0].T + np.outer(G, G) * q[a]
            np.testing.assert_allclose(x1[n, a], want_x, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(P1[n, a], want_P, rtol=1e-12, atol=1e-12)


def _textbook_track(zs, times_s, cfg: TrackerConfig, axis_sigma: float, jerk_sigma: float):
    """One axis of one robot through a plain Kalman filter with explicit matrices."""
    beta = 1 / cfg.robot_accel_decay_s
    R = axis_sigma**2
    x = np.array([zs[0], 0.0, 0.0])
    P = np.diag([R, 2.0**2, 4.0**2])
    H = np.array([[1.0, 0.0, 0.0]])
    for z, t0, t1 in zip(zs[1:], times_s[:-1], times_s[1:], strict=True):
        h = t1 - t0
        a = np.array([[0, 1, 0], [0, 0, 1], [0, 0, -beta]], float)
        F = expm(a * h)
        G = np.array([[h**3 / 6], [h**2 / 2], [h]])
        x = F @ x
        P = F @ P @ F.T + G @ G.T * jerk_sigma**2
        S = H @ P @ H.T + R
        K = P @ H.T / S
        x = x + (K * (z - H @ x)).ravel()
        P = (np.eye(3) - K @ H) @ P
    return x, P


def test_a_robot_track_equals_a_textbook_kalman_filter():
    cfg = TrackerConfig(reorder_window_s=0.0)
    tracker = Tracker(cfg)
    rng = np.random.default_rng(2)
    times = np.cumsum(rng.uniform(0.005, 0.03, 40))
    xs = 0.5 + 1.2 * times + rng.normal(size=40) * 0.002
    ys = -0.3 - 0.4 * times**2 + rng.normal(size=40) * 0.002
    for k, t in enumerate(times):
        tracker.queue_frame(_frame(0, t, [("blue", 1, xs[k], ys[k], 0.1)]))
        tracker.process(round(t * NS_PER_S) + 1)
    bank = tracker.head.robots
    i = bank.index[("blue", 1)]
    for axis, zs in ((0, xs), (1, ys)):
        x, P = _textbook_track(zs, times, cfg, cfg.robot_pos_sigma_m, cfg.robot_jerk_sigma_mps3)
        np.testing.assert_allclose(bank.x[i, axis], x, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(bank.P[i, axis], P, rtol=1e-6, atol=1e-12)


def _frame(cam: int, t_s: float, robots=(), balls=(), confidence: float = 1.0):
    t = round(t_s * NS_PER_S)
    return DetectionFrame(
        camera_id=cam, frame_number=0, t_capture_ns=t, t_sent_ns=t,
        robots=tuple(DetectedRobot(team=team, robot_id=rid, x_m=x, y_m=y, theta_rad=th,
                                   confidence=confidence) for team, rid, x, y, th in robots),
        balls=tuple(DetectedBall(x_m=x, y_m=y, confidence=c) for x, y, c in balls))


# --- time order, merging, gating, loss ----------------------------------------------------


def _frames_of_two_robots(n: int, seed: int):
    rng = np.random.default_rng(seed)
    frames = []
    for k in range(n):
        cam = k % 4
        t = 0.004 * k + 0.001 * cam
        frames.append(_frame(cam, t, [
            ("blue", 2, 0.8 * t + rng.normal() * 0.002, 0.1 + rng.normal() * 0.002, 0.3 * t),
            ("yellow", 5, -1.0, 0.5 - 1.5 * t + rng.normal() * 0.002, 3.1 + 0.5 * t)],
            [(0.2 + 2 * t, 0.0, 1.0)]))
    return frames


def _state(tracker: Tracker):
    head = tracker.head
    return {k: head.robots.x[i].copy() for k, i in head.robots.index.items()}, head.ball.x.copy()


def test_frames_out_of_order_are_fused_as_if_they_had_come_in_order():
    frames = _frames_of_two_robots(60, seed=1)
    in_order = Tracker()
    for f in frames:
        in_order.queue_frame(f)
        in_order.process(f.t_capture_ns)
    shuffled = Tracker()
    order = list(range(60))
    random.Random(3).shuffle(order)
    # each frame arrives up to 40 ms late, in an order of its own
    arrivals = sorted((frames[k].t_capture_ns + (k * 7919 % 40) * NS_PER_MS, k) for k in order)
    for t, k in arrivals:
        shuffled.queue_frame(frames[k])
        shuffled.process(t)
    a, ball_a = _state(in_order)
    b, ball_b = _state(shuffled)
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_allclose(a[key], b[key], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ball_a, ball_b, rtol=1e-9, atol=1e-12)
    assert shuffled.counts["frames_late"] == 0
    assert shuffled.counts["frames"] == in_order.counts["frames"] == 60


def test_without_a_reorder_window_frames_arriving_late_are_refused():
    """The window is what lets the late frames above in: with none, they are refused."""
    frames = _frames_of_two_robots(60, seed=1)
    no_window = Tracker(TrackerConfig(reorder_window_s=0.0))
    for k in [*range(0, 60, 2), *range(1, 60, 2)]:
        no_window.queue_frame(frames[k])
        no_window.process(frames[-1].t_capture_ns)
    assert no_window.counts["frames_late"] == 29  # every odd frame but the newest


def test_frames_later_than_the_window_are_refused_and_counted():
    tracker = Tracker(TrackerConfig(reorder_window_s=0.05))
    tracker.queue_frame(_frame(0, 1.0, [("blue", 0, 0.0, 0.0, 0.0)]))
    tracker.process(round(1.0 * NS_PER_S))
    tracker.queue_frame(_frame(1, 0.9, [("blue", 0, 5.0, 0.0, 0.0)]))
    tracker.queue_frame(_frame(2, 1.2, [("blue", 0, 0.0, 0.0, 0.0)]))  # from the future
    tracker.process(round(1.1 * NS_PER_S))
    assert tracker.counts["frames_late"] == 1
    assert tracker.counts["frames_future"] == 1
    assert abs(tracker.world().robots[0].x_m) < 1e-6


def test_two_cameras_at_one_instant_merge_by_their_uncertainty():
    """Sequential updates at one instant = the information-weighted mean of prior and both."""
    cfg = TrackerConfig()
    tracker = Tracker(cfg)
    tracker.queue_frame(_frame(0, 0.0, [("blue", 1, 0.0, 0.0, 0.0)]))
    tracker.process(0)
    i = tracker.head.robots.index[("blue", 1)]
    prior_var = tracker.head.robots.P[i, 0, 0, 0]
    hi = _frame(0, 0.0, [("blue", 1, 0.004, 0.0, 0.0)], confidence=1.0)
    lo = _frame(1, 0.0, [("blue", 1, -0.002, 0.0, 0.0)], confidence=0.25)
    # same instant as the first frame: prediction over dt = 0
    for f in (hi, lo):
        tracker.queue_frame(msgspec_replace(f, t_capture_ns=1))
    tracker.process(10)
    r_hi = cfg.robot_pos_sigma_m**2 / 1.0
    r_lo = cfg.robot_pos_sigma_m**2 / 0.25
    info = 1 / prior_var + 1 / r_hi + 1 / r_lo
    want = (0.0 / prior_var + 0.004 / r_hi - 0.002 / r_lo) / info
    got = tracker.head.robots.x[i, 0, 0]
    assert got == pytest.approx(want, abs=2e-6)
    assert tracker.head.robots.P[i, 0, 0, 0] == pytest.approx(1 / info, rel=1e-3)


def msgspec_replace(frame, **kw):
    import msgspec

    return msgspec.structs.replace(frame, **kw)


def _constant_velocity_track(tracker: Tracker, until_s: float, vx: float = 1.0):
    t = 0.0
    while t <= until_s:
        tracker.queue_frame(_frame(0, t, [("blue", 4, vx * t, 0.2, 0.5)], [(vx * t, 1.0, 1.0)]))
        tracker.process(round(t * NS_PER_S))
        t += 1 / 60
    return t


def test_an_outlier_is_gated_and_a_real_move_restarts_the_track():
    tracker = Tracker()
    t = _constant_velocity_track(tracker, 1.0)
    before = tracker.world(round(t * NS_PER_S)).robots[0]
    tracker.queue_frame(_frame(0, t, [("blue", 4, t + 0.5, 0.2, 0.5)]))  # 0.5 m off: an outlier
    tracker.process(round(t * NS_PER_S))
    after = tracker.world(round(t * NS_PER_S)).robots[0]
    assert tracker.counts["outliers"] == 1
    assert after.x_m == pytest.approx(before.x_m, abs=1e-4)
    # carried away: three detections in a row at the new place restart the track there
    for k in range(1, 4):
        tk = t + k / 60
        tracker.queue_frame(_frame(0, tk, [("blue", 4, -1.0, -1.0, 0.5)]))
        tracker.process(round(tk * NS_PER_S))
    r = tracker.world().robots[0]
    assert (r.x_m, r.y_m) == pytest.approx((-1.0, -1.0), abs=1e-3)
    assert tracker.counts["restarts"] == 1
    assert tracker.counts["outliers"] == 3


def test_asking_for_any_instant_never_changes_the_filter():
    a, b = Tracker(), Tracker()
    _constant_velocity_track(a, 0.5)
    _constant_velocity_track(b, 0.3)
    for t_ms in (100, 700, 350, 2000, -5):
        b.world(t_ms * NS_PER_MS)
    t = 0.3 + 1 / 60
    while t <= 0.5:
        b.queue_frame(_frame(0, t, [("blue", 4, t, 0.2, 0.5)], [(t, 1.0, 1.0)]))
        b.process(round(t * NS_PER_S))
        t += 1 / 60
    sa, sb = _state(a), _state(b)
    np.testing.assert_allclose(sa[0][("blue", 4)], sb[0][("blue", 4)], rtol=1e-12)


def test_prediction_to_later_instants_extrapolates_the_motion():
    tracker = Tracker()
    t = _constant_velocity_track(tracker, 1.0, vx=1.5)
    head_s = tracker.head.t_ns / NS_PER_S
    for ahead_s in (0.0, 0.035, 0.1):
        w = tracker.world(round((head_s + ahead_s) * NS_PER_S))
        assert w.t_ns == round((head_s + ahead_s) * NS_PER_S)
        assert w.robots[0].x_m == pytest.approx(1.5 * (head_s + ahead_s), abs=1e-3)
        assert w.ball.x_m == pytest.approx(1.5 * (head_s + ahead_s), abs=1e-3)
    assert t > head_s


def test_lost_objects_are_predicted_for_a_while_then_dropped():
    cfg = TrackerConfig(lost_after_s=0.5)
    tracker = Tracker(cfg)
    _constant_velocity_track(tracker, 0.5, vx=0.0)
    last_ns = tracker.head.t_ns
    # other cameras keep sending frames without the robot and the ball
    for k in range(1, 80):
        t = last_ns + k * NS_PER_S // 60
        tracker.queue_frame(DetectionFrame(camera_id=1, frame_number=k, t_capture_ns=t,
                                           t_sent_ns=t))
        tracker.process(t)
        w = tracker.world(t)
        hidden_s = (t - last_ns) / NS_PER_S
        assert bool(w.robots) == (hidden_s <= 0.5), hidden_s
        assert (w.ball is not None) == (hidden_s <= 0.5), hidden_s
    assert tracker.counts["tracks_dropped"] == 2
    assert not tracker.head.robots.keys


def test_a_heading_through_pi_stays_continuous():
    tracker = Tracker()
    t = 0.0
    out = []
    while t < 1.0:
        th = math.remainder(3.0 + 1.0 * t, math.tau)  # crosses +π at t ≈ 0.14 s
        tracker.queue_frame(_frame(0, t, [("blue", 0, 0.0, 0.0, th)]))
        tracker.process(round(t * NS_PER_S))
        out.append((t, tracker.world().robots[0].theta_rad))
        t += 1 / 60
    for (t, th) in out[10:]:
        assert abs(math.remainder(th - (3.0 + t), math.tau)) < 0.01
    assert tracker.world().robots[0].omega_radps == pytest.approx(1.0, abs=0.05)


def test_a_command_arriving_after_frames_it_acts_on_is_fused_as_if_it_had_come_first():
    def run(command_first: bool) -> Tracker:
        tracker = Tracker()
        cmd = RobotCommand(t_ns=round(0.55 * NS_PER_S), robot_id=4, vx_mps=1.0, vy_mps=0.0,
                           omega_radps=0.0)
        if command_first:
            tracker.queue_command("blue", cmd)
        t = 0.0
        while t <= 0.6:
            tracker.queue_frame(_frame(0, t, [("blue", 4, 0.0, 0.2, 0.0)]))
            t += 1 / 60
        tracker.process(round(0.62 * NS_PER_S))  # everything after 0.52 s still waits
        if not command_first:
            tracker.queue_command("blue", cmd)
            tracker.process(round(0.62 * NS_PER_S))
        return tracker

    first, late = run(True), run(False)
    np.testing.assert_allclose(_state(late)[0][("blue", 4)], _state(first)[0][("blue", 4)],
                               rtol=1e-12, atol=1e-15)
    # and the command did change the fused state
    plain = Tracker()
    t = 0.0
    while t <= 0.6:
        plain.queue_frame(_frame(0, t, [("blue", 4, 0.0, 0.2, 0.0)]))
        t += 1 / 60
    plain.process(round(0.62 * NS_PER_S))
    assert not np.allclose(_state(plain)[0][("blue", 4)], _state(first)[0][("blue", 4)])


#: How far ahead of its newest frame the planner asks for the world (latency compensation, s).
LOOK_AHEAD_S = 0.1


def _held_robot(cfg: TrackerConfig, heading: float, u: tuple[float, float], held_s: float,
                then_free_s: float = 0.0, seed: int = 0) -> list[tuple[float, float, float]]:
    """Blue 2 at (1, 0.5) commanded the body velocity ``u`` every 10 ms (stamped 10 ms ahead,
    as the planner does) and seen at 60 Hz with 2 mm of noise: held where it is for ``held_s``
    (against a wall), then following the command for ``then_free_s``. Per frame: (t, error of
    the pose predicted ``LOOK_AHEAD_S`` ahead against the truth then, whether it moves then)."""
    tracker = Tracker(cfg)
    rng = np.random.default_rng(seed)
    c, s = math.cos(heading), math.sin(heading)
    v = (c * u[0] - s * u[1], s * u[0] + c * u[1])

    def truth(t: float) -> tuple[float, float]:
        free = max(t - held_s, 0.0)
        return 1.0 + v[0] * free, 0.5 + v[1] * free
    out = []
    for k in range(round((held_s + then_free_s) * 100)):
        t = k / 100
        tracker.queue_command("blue", RobotCommand(t_ns=round((t + 0.01) * NS_PER_S), robot_id=2,
                                                   vx_mps=u[0], vy_mps=u[1], omega_radps=0.0))
        if k % 5 == 0 or k % 5 == 2:            # 60 Hz is every 16.7 ms: 10 ms, 20 ms, ...
            x, y = truth(t) + rng.normal(size=2) * 0.002
            tracker.queue_frame(_frame(0, t, [("blue", 2, x, y, heading)]))
            tracker.process(round(t * NS_PER_S))
            r = tracker.world(round((t + LOOK_AHEAD_S) * NS_PER_S)).robots[0]
            tx, ty = truth(t + LOOK_AHEAD_S)
            out.append((t, math.hypot(r.x_m - tx, r.y_m - ty), t + LOOK_AHEAD_S > held_s))
    return out


@settings(max_examples=15, deadline=None, derandomize=True)
@given(st.floats(-math.pi, math.pi), st.floats(0.5, 3.0), st.floats(-math.pi, math.pi))
def test_a_robot_held_still_while_commanded_to_move_is_tracked_where_the_camera_sees_it(
        heading, speed, direction):
    u = (speed * math.cos(direction), speed * math.sin(direction))
    run = _held_robot(TrackerConfig(), heading, u, held_s=1.0)
    late = [err for t, err, moving in run if t >= 0.3 and not moving]
    assert max(late) <= 0.02, max(late)
    # the commands alone would put it speed × look-ahead beyond the wall
    trusting = _held_robot(TrackerConfig(command_trust_s=0.0), heading, u, held_s=1.0)
    assert min(err for t, err, moving in trusting if t >= 0.3 and not moving) \
        > 0.5 * speed * LOOK_AHEAD_S


def test_a_robot_released_follows_its_commands_again_within_a_fraction_of_a_second():
    run = _held_robot(TrackerConfig(), 0.4, (1.5, 0.5), held_s=1.0, then_free_s=1.0)
    free = [err for t, err, _ in run if t >= 1.3]
    assert max(free) <= 0.01, max(free)


def test_the_ball_candidate_nearest_the_prediction_is_taken():
    tracker = Tracker()
    t = _constant_velocity_track(tracker, 0.5, vx=1.0)
    # a brighter false ball far away, the true one where it should be
    tracker.queue_frame(_frame(0, t, (), [(2.0, -1.5, 1.0), (t, 1.0, 0.6)]))
    tracker.process(round(t * NS_PER_S))
    assert tracker.world().ball.x_m == pytest.approx(t, abs=2e-3)
    assert tracker.counts["outliers"] == 0


def test_duplicates_low_confidence_and_absurd_values_are_counted_not_fused():
    tracker = Tracker()
    f = _frame(0, 0.1, [("blue", 1, 0.0, 0.0, 0.0), ("blue", 1, 0.01, 0.0, 0.0),
                        ("blue", 2, 1e300, 0.0, 0.0), ("blue", 3, 0.0, 0.0, 1e6)],
               [(1e30, 0.0, 1.0)])
    weak = _frame(1, 0.1, [("yellow", 4, 0.0, 0.0, 0.0)], confidence=0.01)
    for frame in (f, weak):
        tracker.queue_frame(frame)
    tracker.process(round(0.2 * NS_PER_S))
    counts = tracker.counts
    assert counts["duplicates"] == 1
    assert counts["out_of_range"] == 3
    assert counts["low_confidence"] == 1
    assert [(r.team, r.robot_id) for r in tracker.world().robots] == [("blue", 1)]
    assert tracker.world().ball is None


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.tuples(
    st.integers(0, 7), st.integers(-(10**10), 10**10),
    st.lists(st.tuples(st.sampled_from(["blue", "yellow"]), st.integers(0, 15),
                       st.floats(-1e300, 1e300), st.floats(-30, 30),
                       st.floats(-1e9, 1e9), st.floats(0, 1)), max_size=4),
    st.lists(st.tuples(st.floats(-1e300, 1e300), st.floats(-1e3, 1e3), st.floats(0, 1)),
             max_size=3),
    st.one_of(st.none(), st.tuples(st.integers(0, 15), st.floats(-1e6, 1e6),
                                   st.floats(-1e6, 1e6)))), max_size=25))
def test_any_sequence_of_frames_and_commands_leaves_a_finite_world(events):
    tracker = Tracker()
    now = 0
    for cam, t, robots, balls, cmd in events:
        now = max(now, t)
        tracker.queue_frame(DetectionFrame(
            camera_id=cam, frame_number=0, t_capture_ns=t, t_sent_ns=t,
            robots=tuple(DetectedRobot(team=tm, robot_id=i, x_m=x, y_m=y, theta_rad=th,
                                       confidence=c) for tm, i, x, y, th, c in robots),
            balls=tuple(DetectedBall(x_m=x, y_m=y, confidence=c) for x, y, c in balls)))
        if cmd is not None:
            tracker.queue_command("blue", RobotCommand(t_ns=t, robot_id=cmd[0], vx_mps=cmd[1],
                                                       vy_mps=cmd[2], omega_radps=0.0))
        tracker.process(now)
        world = tracker.world(now + 40 * NS_PER_MS)  # constructing it checks every float
        assert len(world.robots) <= 32
        for r in world.robots:
            assert abs(r.x_m) < 1e4 and abs(r.y_m) < 1e4
    counts = tracker.counts
    assert all(v >= 0 for v in counts.values())


# --- the issue's figures ---------------------------------------------------------------------

#: the camera rig of the issue: 35 ms vision delay and more, four cameras, 30 % dropped
RIG = Rig(delays_s=(0.035, 0.041, 0.048, 0.057), drop=0.3)
#: what the tests' robot does with a command sent at t (stamped t + 10 ms, as the planner does):
#: body velocity after a 25 ms dead time with a 40 ms lag. The tracker is told a slightly
#: different drive (as calibrated from a step response, never exact).
CALIBRATED = dict(command_delay_s=0.02, command_tau_s=0.035)


@pytest.mark.slow
def test_prediction_to_now_within_10_mm_on_the_issues_rig_without_commands():
    run = drive(Tracker(), 3.0, RIG, seed=13)  # the worst of seeds 11-15
    assert np.isfinite(run.pos_err_m).all()
    assert run.pos_err_m.max() <= 0.010, run.pos_err_m.max()
    assert run.counts["frames_late"] == 0 and run.counts["restarts"] == 0


@pytest.mark.slow
def test_prediction_to_now_within_10_mm_with_the_sent_commands():
    run = drive(Tracker(TrackerConfig(**CALIBRATED)), 3.0, RIG, seed=11,  # the worst of 11-15
                robot=CommandedRobot(ellipse), send_commands=True)
    assert run.pos_err_m.max() <= 0.010, run.pos_err_m.max()
    assert run.counts["commands"] > 250


@pytest.mark.slow
def test_a_robot_hidden_for_a_second_comes_back_on_its_track():
    run = drive(Tracker(TrackerConfig(**CALIBRATED)), 3.2, RIG, seed=15,  # the worst of 11-15
                robot=CommandedRobot(ellipse), send_commands=True, hidden=(1.5, 2.5))
    assert run.ids_seen == {("blue", 3)}
    assert np.isfinite(run.pos_err_m).all()  # reported throughout, never dropped
    assert run.counts["restarts"] == 0 and run.counts["tracks_dropped"] == 0
    assert len(run.jumps_m) == 3 and max(run.jumps_m) <= 0.020, run.jumps_m
