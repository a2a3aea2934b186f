"""host.runtime: the garbage collection a lock-step stack runs between frames."""

from __future__ import annotations

import gc

import pytest

from host.runtime import collect_due


@pytest.fixture
def young_threshold():
    """A known threshold for the test (restored after), and no collection of its own between
    the steps it checks (the collector stays enabled: ``collect_due`` runs only if it is)."""
    saved = gc.get_threshold()
    gc.collect()
    gc.set_threshold(1000, 3, 2)
    yield 1000
    gc.set_threshold(*saved)


def _made(n: int) -> list:
    return [[] for _ in range(n)]          # n tracked objects, kept alive


def test_nothing_runs_until_the_young_generation_is_half_due(young_threshold):
    kept = _made(100)
    assert gc.get_count()[0] < young_threshold // 2
    assert collect_due() is None
    assert gc.get_count()[0] >= 100        # not collected
    kept += _made(young_threshold // 2)
    assert collect_due() == 0
    assert gc.get_count()[0] < 10


def test_the_older_generations_come_as_the_interpreter_would_pick_them(young_threshold):
    kept, picked = [], []
    for _ in range(20):
        kept += _made(young_threshold // 2 + 10)
        picked.append(collect_due())
    # every young collection counts toward generation 1 (threshold 3: collected when its count
    # is above 3, at every 5th call), each of those toward generation 2 (threshold 2: the
    # call after the third)
    assert picked == [0, 0, 0, 0, 1] * 3 + [2, 0, 0, 0, 0]
    assert gc.get_count()[1:] == (4, 0)


def test_a_disabled_collector_is_left_alone(young_threshold):
    gc.disable()
    try:
        kept = _made(young_threshold)
        assert collect_due() is None
        assert gc.get_count()[0] >= len(kept)      # nothing was collected
    finally:
        gc.enable()
