"""Every bundled scenario passes its checks in the closed loop (sim, tracker, planner, radio)."""

from __future__ import annotations

import pytest

from host.scenario_cmd import run_scenario
from sim import scenario as sc
from sim.checks import identify_step

BUNDLED = sorted(p.stem for p in sc.SCENARIO_DIR.glob("*.toml"))


def test_the_paper_experiments_are_bundled():
    assert {"paper_step", "paper_line", "paper_circle", "goto_3m", "referee_halt",
            "referee_stop"} <= set(BUNDLED)


@pytest.mark.slow
@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_scenario_passes(name):
    scenario = sc.load_scenario(name)
    assert scenario.checks, f"{name} has no checks, so it could never fail"
    result = run_scenario(scenario)
    failed = [c.line() for c in result.checks if not c.passed]
    assert not failed, failed


@pytest.mark.slow
def test_paper_step_reads_like_the_papers_fig5():
    """Robot + radio as seen on the camera: a first-order response of L + τ ≈ 90 ms."""
    result = run_scenario(sc.load_scenario("paper_step"))
    ident = identify_step(result.recording, "blue", 0)
    assert 0.075 <= ident.dead_time_vision_s + ident.tau_vision_s <= 0.105
    assert ident.gain_vision == pytest.approx(1.0, abs=0.05)
    assert abs(ident.tau_vision_s - ident.tau_truth_s) <= 0.10 * ident.tau_truth_s
    # the host receives the evidence later by the vision delay of the realistic preset (45 ms)
    assert ident.overall_t63_s - (ident.dead_time_vision_s + ident.tau_vision_s) == (
        pytest.approx(0.045, abs=0.002))
