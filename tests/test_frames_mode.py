"""Vision in the sim loop: with ``sim_io.camera_path = "frames"`` the sim renders every camera and
the real detector reads the images; the paper's scenarios pass their checks that way too."""

from __future__ import annotations

import numpy as np
import pytest

from host.config import load_stack
from host.scenario_cmd import run_scenario
from sim import scenario as sc


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper_step", "paper_line", "paper_circle", "goto_3m"])
def test_scenario_passes_with_the_real_detector_in_the_loop(name):
    base = load_stack([], ["sim_io.camera_path=frames"])
    result = run_scenario(sc.load_scenario(name), base)
    failed = [c.line() for c in result.checks if not c.passed]
    assert not failed, failed
    emb = result.embedded
    cameras = len(emb.sim.cameras)
    # every rendered frame of every camera went through the detector, nothing was refused
    assert emb.vision.frames_detected >= cameras * (emb.sim.frame_number - 3)
    assert not emb.vision.rejects.counts
    # what the tracker fused came from the detector: it matches the truth at capture time
    rec = result.recording
    det = rec.detections_of("blue", 0)
    t, truth = rec.truth_of("blue", 0)
    x = np.interp(det[:, 0], t, truth[:, 0])
    y = np.interp(det[:, 0], t, truth[:, 1])
    err = np.hypot(det[:, 2] - x, det[:, 3] - y)
    assert len(det) > cameras and np.sqrt(np.mean(err**2)) < 0.004, np.sqrt(np.mean(err**2))
