"""``smallsize bench games``: seeds parsed as written, the verdict follows the issue's game goals,
and a quick run plays real games whose scores are the referee's goals."""

from __future__ import annotations

import json
import subprocess

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support import REPO, SMALLSIZE

from core.errors import UserError
from host.games_bench import parse_seeds, verdict

pytestmark = pytest.mark.timeout(300)


@settings(max_examples=200, derandomize=True)
@given(st.lists(st.tuples(st.integers(0, 500), st.integers(0, 20)), min_size=1, max_size=6))
def test_seeds_as_ranges_and_single_seeds_parse_to_their_union(parts):
    text = ",".join(f"{a}-{a + n}" if n else str(a) for a, n in parts)
    expected = sorted({s for a, n in parts for s in range(a, a + n + 1)})
    assert list(parse_seeds(text)) == expected


@pytest.mark.parametrize("text", ["", "x", "3-1", "-2", "1,,2", "0-5000", "1.5", "٣"])
def test_bad_seeds_name_the_option(text):
    with pytest.raises(UserError, match="--seeds"):
        parse_seeds(text)


def report(seed, blue, yellow, playing=("blue", "yellow"), counts=None, left=()):
    return {"seed": seed, "playing": list(playing), "score": {"blue": blue, "yellow": yellow},
            "counts": counts or {}, "left_field": list(left)}


def test_verdict_holds_only_when_every_game_goal_holds():
    still = [report(0, 6, 0, ("blue",)), report(1, 5, 0, ("blue",))]
    even = [report(0, 2, 1), report(1, 0, 1), report(2, 0, 0)]
    good = verdict(even, still)
    assert good["goals_met"] and good["self_play_goals"] == {"blue": 2, "yellow": 2}
    assert good["self_play_winners"] == ["blue", "draw", "yellow"]
    assert good["stand_still_margins"] == [6, 5]
    broken = {
        "both_score": [report(0, 2, 0), report(1, 0, 0)],
        "neither_wins_every_seed": [report(0, 2, 1), report(1, 1, 0)],
    }
    for goal, games in broken.items():
        v = verdict(games, still)
        assert not v[goal] and not v["goals_met"], goal
    v = verdict(even, [report(0, 4, 0, ("blue",)), *still])
    assert not v["stand_still_margin_met"] and not v["goals_met"]
    v = verdict([*even, report(3, 1, 0, counts={"double_touch": 1, "goals_blue": 1})], still)
    assert not v["clean"] and v["unclean_games"][0]["fouls"] == {"double_touch": 1}
    v = verdict(even, [report(0, 7, 0, ("blue",), left=[("blue", 3)])])
    assert not v["clean"] and not v["goals_met"]


def test_bench_games_quick_plays_seed_0_both_ways_and_reports_the_referees_goals():
    out = subprocess.run([*SMALLSIZE, "bench", "games", "--quick", "--json"], cwd=REPO,
                         capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-2000:]
    result = json.loads(out.stdout)
    assert result["seeds"] == [0] and result["duration_s"] == 5.0
    for kind, teams in (("self_play", ("blue", "yellow")), ("stand_still", ("blue",))):
        row, = result[kind]
        for team in teams:
            assert row["score"][team] == row["counts"].get(f"goals_{team}", 0)
        assert row["counts"].get("kickoffs", 0) >= 1      # the game started
        assert row["cpu_s"] > 0
    assert set(result) >= {"both_score", "neither_wins_every_seed", "stand_still_margin_met",
                           "clean", "goals_met"}
    assert "seed 0, blue playing" in out.stderr and "seed 0, blue+yellow playing" in out.stderr
