"""The tracker's compiled parts against plain Python: the angle wrap, the command store, and
that dropping old commands sooner or later never changes a prediction."""

from __future__ import annotations

import bisect
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import vision.tracker as tracker_module
from core.clock import NS_PER_MS
from core.geometry import wrap_angle
from core.msgs import DetectedRobot, DetectionFrame, RobotCommand
from vision.jit import tracker_kernels
from vision.tracker import Tracker, _Commands


def test_the_compiled_wrap_is_core_geometrys():
    angles = np.concatenate([np.linspace(-50.0, 50.0, 2001),
                             [math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 0.0, 1e-300]])
    got = np.array([tracker_kernels().wrap(a) for a in angles])
    np.testing.assert_array_equal(got, wrap_angle(angles))


@settings(max_examples=80, derandomize=True, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["insert", "drop", "remove"]), st.integers(0, 3),
                          st.integers(0, 60), st.floats(-5, 5)), max_size=120))
def test_the_command_store_holds_what_sorted_lists_hold(ops):
    store = _Commands()
    model: dict[tuple, list[tuple[int, float]]] = {}
    for op, robot, t, v in ops:
        key = ("blue", robot)
        if op == "insert":
            store.insert(key, t, (v, -v, 2 * v))
            held = model.setdefault(key, [])
            held.insert(bisect.bisect_right([h[0] for h in held], t), (t, v))
        elif key in model and op == "drop":
            k = min(t % 4, len(model[key]) - 1)
            store.drop_first(key, k)
            del model[key][:k]
        elif key in model:
            store.remove(key)
            del model[key]
    assert set(store.slot) == set(model)
    for key, held in model.items():
        s = store.slot[key]
        n = int(store.count[s])
        assert store.times(key).tolist() == [t for t, _ in held]
        assert store.u[s, :n].tolist() == [[v, -v, 2 * v] for _, v in held]
        assert store.last_ns[key] == held[-1][0]


def _commanded_run(seed: int) -> list:
    """Worlds of a tracker following two driven robots for 3 s (commands every 10 ms, frames
    at 60 Hz, one robot hidden for a while)."""
    rng = np.random.default_rng(seed)
    tracker = Tracker()
    worlds = []
    pose = np.zeros((2, 3))
    for k in range(300):
        t = k * 10 * NS_PER_MS
        for rid in range(2):
            vx, vy, w = rng.uniform(-1, 1, 3)
            tracker.queue_command("blue", RobotCommand(t_ns=t + 10 * NS_PER_MS, robot_id=rid,
                                                       vx_mps=vx, vy_mps=vy, omega_radps=w))
            pose[rid] += 0.01 * np.array([vx, vy, w])
        if k % 2 == 0:
            seen = [rid for rid in range(2) if not (rid == 1 and 100 <= k < 180)]
            tracker.queue_frame(DetectionFrame(
                camera_id=0, frame_number=k, t_capture_ns=t, t_sent_ns=t,
                robots=tuple(DetectedRobot(team="blue", robot_id=rid,
                                           x_m=float(pose[rid, 0] + rng.normal(0, 0.002)),
                                           y_m=float(pose[rid, 1] + rng.normal(0, 0.002)),
                                           theta_rad=float(wrap_angle(pose[rid, 2])),
                                           confidence=0.9) for rid in seen)))
        tracker.process(t)
        worlds.append(tracker.world(t + 25 * NS_PER_MS))
    return worlds


def test_dropping_old_commands_at_every_frame_changes_no_prediction(monkeypatch):
    lazy = _commanded_run(3)
    monkeypatch.setattr(tracker_module, "TRIM_COMMANDS", 1)
    monkeypatch.setattr(tracker_module, "TRIM_PERIOD_NS", 0)
    eager = _commanded_run(3)
    assert lazy == eager
    assert len(lazy[-1].robots) == 2
