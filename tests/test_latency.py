"""The command latency measured by the radio and used by the planner: the estimator's bracket,
and the closed loop (sim, tracker, planner, radio) on circles and lines with the realistic preset
and with command latencies the planner is never told."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from support import free_port

from core.bus import Bus, BusConfig
from core.msgs import CircleGoal, LineGoal, MotionGoal
from host.config import StackConfig
from host.runtime import Task
from host.stack import build_embedded
from radio.latency import LatencyEstimator
from sim.realism import load_preset

MS = 1_000_000


def _echo_run(d_down_s, d_up_s, *, period_ms=10.0, tel_period_ms=10.0, loss=0.0, share=0.5,
              seed=0, seconds=2.0):
    """A link with the given one-way delays: packets every ``period_ms``, telemetry every
    ``tel_period_ms`` at a random phase echoing the last packet received."""
    rng = np.random.default_rng(seed)
    est = LatencyEstimator(window_s=1.0, uplink_share_frac=share, max_round_trip_s=0.5)
    sent = []
    t = 0.0
    while t < seconds:
        sent.append((t, len(sent) % 65536, rng.random() >= loss))
        t += period_ms / 1e3 * rng.uniform(0.9, 1.1)
    events = [(ts, "send", seq) for ts, seq, _ in sent]
    t = rng.uniform(0, tel_period_ms / 1e3)
    while t < seconds:
        got = [seq for ts, seq, ok in sent if ok and ts + d_down_s <= t]
        if got:
            events.append((t + d_up_s, "echo", got[-1]))
        t += tel_period_ms / 1e3
    for ts, kind, seq in sorted(events, key=lambda e: (e[0], e[1] == "echo")):
        if kind == "send":
            est.sent(3, seq, round(ts * 1e9))
        else:
            est.echoed(3, seq, round(ts * 1e9))
    return est.estimate(round(seconds * 1e9))


@pytest.mark.parametrize(("down_ms", "up_ms"), [(4.0, 4.0), (12.0, 3.0), (0.0, 0.0)])
def test_the_bracket_finds_the_round_trip_whatever_the_telemetry_phase(down_ms, up_ms):
    est = _echo_run(down_ms / 1e3, up_ms / 1e3, tel_period_ms=7.3, loss=0.03, seed=int(down_ms))
    assert est is not None and est.samples >= 50
    assert est.round_trip_s == pytest.approx((down_ms + up_ms) / 1e3, abs=1.5e-3)
    assert est.one_way_s == pytest.approx(0.5 * est.round_trip_s)


def test_the_uplink_share_splits_the_round_trip():
    est = _echo_run(0.008, 0.0, share=0.0)
    assert est.one_way_s == est.round_trip_s == pytest.approx(0.008, abs=1.5e-3)


def test_phase_locked_telemetry_gives_the_midpoint_and_its_uncertainty():
    """Packets and telemetry on one 10 ms grid (the lock-step sim): the echo only tells that the
    round trip lies in (0, 10] ms; the estimate is the middle, the spread half the width."""
    est = LatencyEstimator(window_s=1.0, uplink_share_frac=0.0, max_round_trip_s=0.5)
    for k in range(50):
        t = k * 10 * MS
        if k:
            est.echoed(0, k - 1, t)          # the packet sent a period ago had arrived
        est.sent(0, k, t)
    e = est.estimate(50 * 10 * MS)
    assert e.round_trip_s == pytest.approx(0.005) and e.spread_s == pytest.approx(0.005)


def test_echoes_of_unknown_or_ancient_sequence_numbers_are_not_samples():
    est = LatencyEstimator(window_s=1.0, uplink_share_frac=0.5, max_round_trip_s=0.1)
    est.sent(1, 10, 0)
    assert not est.echoed(1, 99, 5 * MS)               # from before a restart
    assert not est.echoed(2, 10, 5 * MS)               # a robot never sent to
    assert not est.echoed(1, 10, 500 * MS)             # round trip beyond the plausible
    assert est.echoes_unmatched == 3
    assert est.estimate(500 * MS) is None


# --- the closed loop ------------------------------------------------------------------------

def _track(target, start_xy, duration_s, *, sim_latency_s=None, seed=7):
    """Run the embedded stack (realistic preset) on one path goal; returns the truth (t, x, y)
    at 1 kHz, the planner's command latency at the end and the radio's last estimate. With
    ``sim_latency_s`` the simulator's command latency is changed after the stack is built, so
    the planner's prior stays the preset's and only the measurement can tell it."""
    cfg = StackConfig()
    cfg = msgspec.structs.replace(cfg, bus=BusConfig(listen=[f"tcp/127.0.0.1:{free_port()}"]),
                                  team=msgspec.structs.replace(cfg.team, robot_ids=(0,)))
    realism = load_preset("realistic")
    log = []
    with Bus(cfg.bus) as bus:
        emb = build_embedded(cfg, [("blue", 0, *start_xy, target.theta_rad)], bus,
                             realism=realism, seed=seed)
        if sim_latency_s is not None:
            emb.sim.realism = msgspec.structs.replace(realism, command_latency_s=sim_latency_s)
        emb.loop.tasks.append(Task("truth", emb.world.dt_ns,
                                   lambda t: log.append((t, *emb.world.robot_poses()[0, :2]))))
        emb.bus.publish(emb.team_keys.goal(0), MotionGoal(t_ns=0, robot_id=0, target=target))
        emb.loop.run(round(duration_s * 1e9))
    a = np.array(log)
    return a[:, 0] / 1e9, a[:, 1:], emb.planner.command_latency_s, emb.radio.last_latency


def _circle_rms(diameter_m, accel_mps2, **kw):
    r = diameter_m / 2
    speed = math.sqrt(accel_mps2 * r)
    lap_s = 2 * math.pi * r / speed
    goal = CircleGoal(cx_m=0.0, cy_m=0.0, radius_m=r, speed_mps=speed, theta_rad=0.0, laps=1.0)
    t, xy, used, est = _track(goal, (r, 0.0), 0.6 + lap_s, **kw)
    err = np.hypot(xy[:, 0], xy[:, 1]) - r
    return float(np.sqrt(np.mean(err[t >= 0.5] ** 2))), used, est


def _line_rms(speed_mps, direction_deg, length_m=1.2, theta_rad=0.0, **kw):
    d = math.radians(direction_deg)
    a = np.array([-math.cos(d), -math.sin(d)]) * length_m / 2
    goal = LineGoal(x0_m=float(a[0]), y0_m=float(a[1]), x1_m=float(-a[0]), y1_m=float(-a[1]),
                    theta_rad=theta_rad,
                    speed_mps=speed_mps)
    t, xy, used, est = _track(goal, tuple(a), 0.8 + length_m / speed_mps, **kw)
    u = -2 * a / length_m
    rel = xy - a
    along = rel @ u
    cross = rel @ np.array([-u[1], u[0]])
    keep = (t >= 0.5) & (along > 0.0) & (along < length_m)
    return float(np.sqrt(np.mean(cross[keep] ** 2))), used, est


# (diameter m, centripetal m/s²): the smallest and largest circles at the acceleration bar
@pytest.mark.slow
@pytest.mark.parametrize(("diameter_m", "accel_mps2"), [(0.1, 2.5), (2.0, 2.5)])
def test_circles_keep_2_mm_radial_rms_with_the_realistic_preset(diameter_m, accel_mps2):
    rms, used, est = _circle_rms(diameter_m, accel_mps2 * 0.99)
    assert rms <= 0.002, f"radial RMS {rms * 1e3:.2f} mm"
    assert est is not None and used == est.one_way_s          # the planner uses the measurement
    assert abs(used - 0.004) <= 0.0051                         # within the echo's resolution


@pytest.mark.slow
@pytest.mark.parametrize(("speed_mps", "direction_deg"), [(1.5, 30.0), (1.5, 240.0), (0.3, 135.0)])
def test_lines_keep_2_mm_cross_track_rms_with_the_realistic_preset(speed_mps, direction_deg):
    length = 1.2 if speed_mps > 1 else 0.4
    rms, _, _ = _line_rms(speed_mps, direction_deg, length_m=length)
    assert rms <= 0.002, f"cross-track RMS {rms * 1e3:.2f} mm"


# sim command latencies the planner is not told (its prior stays the preset's 4 ms): both ends of
# 0–20 ms and 9 ms, where the 10 ms echo grid leaves the largest error (the midpoint is 5 ms)
@pytest.mark.slow
@pytest.mark.parametrize("latency_ms", [0.0, 9.0, 20.0])
def test_a_latency_the_planner_is_not_told_is_measured_and_tracking_holds_3_mm(latency_ms):
    rms, used, _ = _circle_rms(1.0, 2.5 * 0.99, sim_latency_s=latency_ms / 1e3)
    assert rms <= 0.003, f"radial RMS {rms * 1e3:.2f} mm at {latency_ms} ms"
    assert abs(used - latency_ms / 1e3) <= 0.0051
    if latency_ms == 20.0:
        rms, used, _ = _line_rms(1.5, 75.0, sim_latency_s=latency_ms / 1e3)
        assert rms <= 0.003, f"cross-track RMS {rms * 1e3:.2f} mm at {latency_ms} ms"
