"""Realism presets: strict loading, and the statistics of noise, misses, drops and loss."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from support import REFERENCE

from core.config import ConfigError
from core.geometry import field
from core.msgs import SimTruth, TruthBall, TruthRobot
from sim import realism
from sim.camera import SimCameraConfig, overhead_rig

REF = REFERENCE


def truth(n_robots: int = 10, t_ns: int = 2_000_000_000) -> SimTruth:
    robots = tuple(TruthRobot(team="blue" if i % 2 else "yellow", robot_id=i // 2,
                              x_m=0.3 * i - 1.5, y_m=0.2 * i - 1.0, theta_rad=3.1 - 0.1 * i,
                              vx_mps=0.0, vy_mps=0.0, omega_radps=0.0)
                   for i in range(n_robots))
    return SimTruth(t_ns=t_ns, robots=robots,
                    ball=TruthBall(x_m=0.5, y_m=-0.4, z_m=0.0, vx_mps=0.0, vy_mps=0.0))


def many_frames(config, n_frames: int, seed: int = 0, **kw):
    rng = np.random.default_rng(seed)
    tr = truth()
    return tr, [realism.noisy_detections(tr, 0, k, tr.t_ns, config, rng, **kw)
                for k in range(n_frames)]


def test_presets_name_every_key_and_load():
    keys = set(realism.RealismConfig.__struct_fields__)
    assert {"none", "realistic"} <= set(realism.preset_names())
    for name in ("none", "realistic"):
        with open(realism.PRESETS_DIR / f"{name}.toml", "rb") as fh:
            assert set(tomllib.load(fh)) == keys, name
        assert isinstance(realism.load_preset(name), realism.RealismConfig)
    assert realism.load_preset("none") == realism.RealismConfig()


def test_realistic_holds_the_er_force_numbers():
    """The preset against the numbers quoted in the reference file."""
    text = (REF / "ssl-protocols.md").read_text().split("Realistic", 1)[1]
    cfg = realism.load_preset("realistic")
    assert "35 ms" in text and cfg.vision_delay_s == 0.035
    assert "processing 10 ms" in text and cfg.processing_delay_s == 0.010
    assert "1.3 mm (robots)" in text and cfg.robot_position_sigma_m == 0.0013
    assert "1.4 mm (ball)" in text and cfg.ball_position_sigma_m == 0.0014
    assert "heading 0.01 rad" in text and cfg.robot_heading_sigma_rad == 0.01
    assert "5 % ball and 2 % robot" in text
    assert (cfg.ball_miss_prob, cfg.robot_miss_prob) == (0.05, 0.02)
    assert "3 % command loss" in text and cfg.command_loss_prob == 0.03
    assert cfg.frame_drop_prob > 0


def test_preset_errors_name_file_and_key(tmp_path):
    bad = tmp_path / "mine.toml"
    bad.write_text("vision_delay_s = 0.01\nball_miss_prb = 0.1\n")
    with pytest.raises(ConfigError, match=r"mine\.toml.*ball_miss_prb"):
        realism.load_preset(bad)
    bad.write_text("ball_miss_prob = 1.5\n")
    with pytest.raises(ConfigError, match=r"mine\.toml.*ball_miss_prob"):
        realism.load_preset(bad)
    with pytest.raises(ConfigError, match="realistic"):
        realism.load_preset("no_such_preset")


def test_override_on_top_of_a_preset():
    cfg = realism.load_preset("realistic", ["frame_drop_prob=0.2"])
    assert cfg.frame_drop_prob == 0.2 and cfg.vision_delay_s == 0.035


def test_none_is_exact_and_immediate():
    tr, frames = many_frames(realism.load_preset("none"), 20)
    for k, f in enumerate(frames):
        assert f is not None and f.frame_number == k
        assert f.t_capture_ns == f.t_sent_ns == tr.t_ns
        assert [(r.x_m, r.y_m, r.theta_rad) for r in f.robots] == [
            (r.x_m, r.y_m, r.theta_rad) for r in tr.robots]
        assert [(b.x_m, b.y_m) for b in f.balls] == [(tr.ball.x_m, tr.ball.y_m)]


def test_delays():
    cfg = realism.load_preset("realistic")
    assert realism.detection_delay_ns(cfg) == 45_000_000
    assert realism.frame_delay_ns(cfg) == 35_000_000
    assert realism.command_latency_ns(cfg) == 4_000_000
    _, frames = many_frames(cfg, 50)
    assert all(f.t_sent_ns - f.t_capture_ns == 45_000_000 for f in frames if f is not None)


def binomial_tolerance(p: float, n: int) -> float:
    return 5 * math.sqrt(p * (1 - p) / n)


def test_noise_and_miss_statistics():
    cfg = realism.RealismConfig(robot_position_sigma_m=0.0013, robot_heading_sigma_rad=0.01,
                                ball_position_sigma_m=0.0014, robot_miss_prob=0.02,
                                ball_miss_prob=0.05)
    n_frames = 4000
    tr, frames = many_frames(cfg, n_frames, seed=3)
    true = {(r.team, r.robot_id): r for r in tr.robots}
    dx, dy, dth = [], [], []
    for f in frames:
        for r in f.robots:
            t = true[(r.team, r.robot_id)]
            dx.append(r.x_m - t.x_m)
            dy.append(r.y_m - t.y_m)
            dth.append(math.remainder(r.theta_rad - t.theta_rad, 2 * math.pi))
            assert -math.pi < r.theta_rad <= math.pi
    n_robot = len(tr.robots) * n_frames
    robot_seen = len(dx) / n_robot
    assert abs((1 - robot_seen) - 0.02) < binomial_tolerance(0.02, n_robot)
    ball_err = np.array([(b.x_m - tr.ball.x_m, b.y_m - tr.ball.y_m)
                         for f in frames for b in f.balls])
    ball_seen = len(ball_err) / n_frames
    assert abs((1 - ball_seen) - 0.05) < binomial_tolerance(0.05, n_frames)
    # A sample std of m normal draws has relative standard error 1/sqrt(2m); allow 5 of them.
    for values, sigma in ((dx, 0.0013), (dy, 0.0013), (dth, 0.01),
                          (ball_err[:, 0], 0.0014), (ball_err[:, 1], 0.0014)):
        v = np.asarray(values)
        assert abs(v.std() / sigma - 1) < 5 / math.sqrt(2 * len(v))
        assert abs(v.mean()) < 5 * sigma / math.sqrt(len(v))
    assert abs(np.corrcoef(dx, dy)[0, 1]) < 5 / math.sqrt(len(dx))


def test_frame_drop_rate():
    cfg = realism.RealismConfig(frame_drop_prob=0.1)
    n = 5000
    _, frames = many_frames(cfg, n, seed=4)
    dropped = sum(f is None for f in frames) / n
    assert abs(dropped - 0.1) < binomial_tolerance(0.1, n)


def test_command_loss_rate():
    cfg = realism.load_preset("realistic")
    rng = np.random.default_rng(5)
    n = 20000
    lost = sum(realism.drop_command(cfg, rng) for _ in range(n)) / n
    assert abs(lost - 0.03) < binomial_tolerance(0.03, n)
    assert not any(realism.drop_command(realism.RealismConfig(), rng) for _ in range(100))


def test_same_seed_same_detections():
    cfg = realism.load_preset("realistic")
    _, a = many_frames(cfg, 30, seed=9)
    _, b = many_frames(cfg, 30, seed=9)
    _, c = many_frames(cfg, 30, seed=10)
    assert a == b and a != c


def test_camera_restricts_to_its_view_and_pixels_follow_the_noisy_pose():
    geometry = field("B")
    cam = overhead_rig(geometry, SimCameraConfig())[3]  # the (+x, +y) quarter
    cfg = realism.RealismConfig(robot_position_sigma_m=0.01)
    tr = truth()
    f = realism.noisy_detections(tr, 3, 0, tr.t_ns, cfg, np.random.default_rng(0), camera=cam)
    seen = {(r.team, r.robot_id) for r in f.robots}
    inside = {(r.team, r.robot_id) for r in tr.robots if r.x_m > 0.3 and r.y_m > 0.3}
    assert seen and inside <= seen
    assert all(r.x_m > -0.3 and r.y_m > -0.3 for r in f.robots)
    for r in f.robots:
        expected = cam.field_to_image([[r.x_m, r.y_m, r.height_m]])[0]
        np.testing.assert_allclose((r.pixel_x, r.pixel_y), expected, atol=1e-9)
