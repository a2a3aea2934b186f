"""Key expressions come out exactly as DESIGN.md's table writes them."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.keys import FieldKeys, TeamKeys, camera_frame_id, key_id


def test_field_keys():
    f = FieldKeys()
    assert f.camera_frame(0) == "smallsize/field/camera/0/frame"
    assert f.detection(3) == "smallsize/field/vision/detection/3"
    assert f.detection("*") == "smallsize/field/vision/detection/*"
    assert f.referee == "smallsize/field/referee"
    assert f.sim_truth == "smallsize/field/sim/truth"
    assert f.sim_control == "smallsize/field/sim/control"
    assert camera_frame_id(FieldKeys("lab/f2").camera_frame(12)) == 12
    assert camera_frame_id(f.detection(3)) is None
    assert camera_frame_id("smallsize/field/camera/x/frame") is None


@pytest.mark.parametrize("team", ["blue", "yellow"])
def test_team_keys(team):
    k = TeamKeys(team)
    assert k.world == f"smallsize/{team}/world"
    assert k.goal(4) == f"smallsize/{team}/planner/goal/4"
    assert k.command(4) == f"smallsize/{team}/planner/command/4"
    assert k.wheels(11) == f"smallsize/{team}/radio/wheels/11"
    assert k.telemetry(0) == f"smallsize/{team}/radio/telemetry/0"
    assert key_id(k.wheels(11)) == 11


@pytest.mark.parametrize("prefix", ["", "a//b", "a/*/b", "a/**", "x/$y"])
def test_bad_prefixes_rejected(prefix):
    with pytest.raises(ValueError, match="prefix"):
        FieldKeys(prefix) if prefix else TeamKeys("blue", prefix="a//")


def test_bad_team_rejected():
    with pytest.raises(ValueError, match="team"):
        TeamKeys("red")
    assert key_id("smallsize/blue/world") is None


@pytest.mark.parametrize("tail", ["²", "٣", "３", "0x3", "+3", "-3", "03", "3 ", " 3", "3.0", "",
                                  "1" * 10, "*", "**", "3a", "\u0663\u0663"])
def test_key_id_takes_only_the_spelling_keys_builds(tail):
    """Non-ASCII digits (``str.isdigit`` accepts ``²``, on which ``int`` raises, and ``٣``,
    which ``int`` reads as 3) and other spellings name no id."""
    assert key_id(f"smallsize/blue/radio/wheels/{tail}") is None


@settings(derandomize=True, max_examples=300, deadline=None)
@given(st.text(), st.integers(0, 999_999_999))
def test_key_id_never_raises_and_round_trips(text, n):
    got = key_id(f"smallsize/blue/planner/goal/{text}")
    assert got is None or (isinstance(got, int) and str(got) == text)
    assert key_id(TeamKeys("yellow").goal(n)) == n
