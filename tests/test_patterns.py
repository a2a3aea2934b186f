"""The pattern table, dot geometry and colour classes against the league's own reference files."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support import REFERENCE, blob_centres

from core import patterns

REF = REFERENCE
LETTER = {"P": "pink", "G": "green"}


def reference_table() -> dict[int, tuple[str, ...]]:
    """Parse the two-column pattern table in ssl-protocols.md into {id: (FL, FR, BL, BR)}."""
    text = (REF / "ssl-protocols.md").read_text()
    section = text.split("## Standard robot pattern", 1)[1].split("\n## ", 1)[0]
    table: dict[int, tuple[str, ...]] = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        for start in (0, 6):
            chunk = cells[start:start + 5]
            if len(chunk) == 5 and chunk[0].isdigit():
                table[int(chunk[0])] = tuple(LETTER[c] for c in chunk[1:])
    return table


def reference_offsets_m() -> np.ndarray:
    """The four dot centres (FL, FR, BL, BR) quoted in ssl-protocols.md, in metres."""
    text = (REF / "ssl-protocols.md").read_text()
    line = next(s for s in text.splitlines() if s.startswith("- Dot centres"))
    pairs = re.findall(r"\(([−+-][\d.]+), ([−+-][\d.]+)\)", line)
    return np.array([[float(a.replace("−", "-")), float(b.replace("−", "-"))]
                     for a, b in pairs]) / 1000.0


def test_table_matches_reference():
    table = reference_table()
    assert sorted(table) == list(range(16))
    for robot_id, colours in table.items():
        assert patterns.pattern(robot_id) == colours
        assert patterns.identify(colours) == robot_id


def test_offsets_match_reference_and_lie_65mm_out():
    np.testing.assert_allclose(patterns.ID_DOT_OFFSETS_M, reference_offsets_m(), atol=1e-9)
    radii = np.hypot(*patterns.ID_DOT_OFFSETS_M.T)
    np.testing.assert_allclose(radii, patterns.ID_DOT_DISTANCE_M, atol=5e-6)
    # Every id dot fits inside the 85 mm circle and behind the 55 mm front cut.
    assert np.all(radii + patterns.ID_DOT_DIAMETER_M / 2 <= patterns.PATTERN_RADIUS_M + 1e-9)
    front = patterns.ID_DOT_OFFSETS_M[:, 0] + patterns.ID_DOT_DIAMETER_M / 2
    assert np.all(front <= patterns.PATTERN_FRONT_CUT_M + 1e-9)


def test_patterns_are_unique_and_unknown_is_none():
    assert len(set(patterns.PATTERNS)) == 16
    assert patterns.identify(("pink", "pink", "pink")) is None
    assert patterns.identify(("pink", "pink", "blue", "pink")) is None


@pytest.mark.parametrize("bad", [-1, 16, 2.0, "3"])
def test_pattern_rejects_bad_id(bad):
    with pytest.raises(ValueError, match="robot_id"):
        patterns.pattern(bad)


@settings(derandomize=True, max_examples=50, deadline=None)
@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(-4, 4))
def test_dot_positions_rotate_the_offsets(x, y, theta):
    dots = patterns.dot_positions(x, y, theta)[0]
    np.testing.assert_allclose(dots[0], (x, y))
    rel = dots[1:] - dots[0]
    # Back into the robot frame: rotate by -theta.
    c, s = np.cos(theta), np.sin(theta)
    back = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], axis=1)
    np.testing.assert_allclose(back, patterns.ID_DOT_OFFSETS_M, atol=1e-12)


def classify_nearest(image_bgr: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Label every pixel with the nearest nominal colour (index into the returned names)."""
    names = list(patterns.COLOURS_BGR)
    ref = np.array([patterns.COLOURS_BGR[n] for n in names], dtype=np.float32)
    px = image_bgr.reshape(-1, 3).astype(np.float32)
    d = ((px[:, None, :] - ref[None, :, :]) ** 2).sum(axis=2)
    return d.argmin(axis=1).reshape(image_bgr.shape[:2]), names


def test_official_sheet_decodes_cell_k_as_id_k():
    sheet = cv2.imread(str(REF / "patterns" / "sslvision_standard2010_16.png"), cv2.IMREAD_COLOR)
    assert sheet is not None
    labels, names = classify_nearest(sheet)
    cell_h, cell_w = sheet.shape[0] // 4, sheet.shape[1] // 4
    for k in range(16):
        r, c = divmod(k, 4)
        cell = labels[r * cell_h:(r + 1) * cell_h, c * cell_w:(c + 1) * cell_w]
        centre = blob_centres(cell == names.index("blue"), 200)
        assert len(centre) == 1, f"cell {k}: {len(centre)} blue centre blobs"
        found = {colour: blob_centres(cell == names.index(colour), 200)
                 for colour in ("pink", "green")}
        dots = np.concatenate([found["pink"], found["green"]])
        colours = ["pink"] * len(found["pink"]) + ["green"] * len(found["green"])
        assert len(dots) == 4, f"cell {k}: {len(dots)} id dots"
        # Scale from the 65 mm ring; the sheet draws the robot facing up (forward = -v, left = -u).
        scale_px_per_m = np.hypot(*(dots - centre[0]).T).mean() / patterns.ID_DOT_DISTANCE_M
        predicted = centre[0] + scale_px_per_m * np.stack(
            [-patterns.ID_DOT_OFFSETS_M[:, 1], -patterns.ID_DOT_OFFSETS_M[:, 0]], axis=1)
        dist = np.hypot(*(dots[:, None, :] - predicted[None, :, :]).transpose(2, 0, 1))
        slot = dist.argmin(axis=1)
        assert sorted(slot) == [0, 1, 2, 3], f"cell {k}: dots do not fill the four slots"
        assert dist.min(axis=1).max() < 2.0, f"cell {k}: dot off its slot by {dist.min(1)} px"
        read = [None] * 4
        for colour, s in zip(colours, slot, strict=True):
            read[s] = colour
        assert patterns.identify(read) == k, f"cell {k} reads {read}"
