"""``smallsize replay`` of footage (video or image folder) → detector → tracker → poses; annotated
output; bad input gives one error line, exit status 2, and keeps the poses of the frames read."""

from __future__ import annotations

import math
import subprocess
import sys

import cv2
import numpy as np
import pytest
from footage import BLUE_ID, FPS, YELLOW_ID, make_footage
from support import REPO

from host.cli import main
from vision.poses import COLUMNS, read_poses


@pytest.fixture(scope="module")
def footage():
    return make_footage(10)


@pytest.fixture(scope="module")
def files(footage, tmp_path_factory):
    d = tmp_path_factory.mktemp("footage")
    return {"video": footage.write_video(d / "game.avi"),
            "folder": footage.write_folder(d / "imgs"),
            "calib": footage.write_calibration(d / "cal.toml"), "dir": d}


def _run(capsys, *argv) -> tuple[int, str]:
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


def _check_poses(records, footage, frames: int):
    robots = [r for r in records if r.kind == "robot"]
    assert {(r.team, r.id) for r in robots} == {("blue", BLUE_ID), ("yellow", YELLOW_ID)}
    assert sorted({r.frame for r in records}) == list(range(frames))
    for r in records:
        truth = footage.truths[r.frame]
        assert r.t_s == pytest.approx(r.frame / FPS, abs=1e-9)
        if r.kind == "ball":
            assert (r.team, r.id, r.theta_rad) == (None, None, None)
            want = (truth.ball.x_m, truth.ball.y_m)
        else:
            t = next(t for t in truth.robots if (t.team, t.robot_id) == (r.team, r.id))
            want = (t.x_m, t.y_m)
            assert abs(math.remainder(r.theta_rad - t.theta_rad, math.tau)) < math.radians(2)
        assert math.hypot(r.x_m - want[0], r.y_m - want[1]) < 0.01, r
        assert 0.5 < r.confidence <= 1.0


def test_a_video_gives_tracked_poses_as_csv_and_an_annotated_video(files, footage, capsys):
    out, seen = files["dir"] / "poses.csv", files["dir"] / "seen.mp4"
    code, err = _run(capsys, "replay", files["video"], "--calib", files["calib"], "--out", out,
                     "--annotate", seen)
    assert code == 0, err
    assert out.read_text().splitlines()[0] == ",".join(COLUMNS)
    _check_poses(read_poses(out), footage, 10)
    cap = cv2.VideoCapture(str(seen))
    assert cap.get(cv2.CAP_PROP_FRAME_COUNT) == 10
    ok, first = cap.read()
    cap.release()
    assert ok and first.shape == footage.frames[0].shape
    assert np.abs(first.astype(int) - footage.frames[0]).sum() > 0  # something was drawn


def test_an_image_folder_gives_json_and_pngs(files, footage, capsys):
    out, pngs = files["dir"] / "poses.json", files["dir"] / "pngs"
    code, err = _run(capsys, "replay", files["folder"], "--fps", FPS, "--calib", files["calib"],
                     "--out", out, "--annotate", pngs)
    assert code == 0, err
    _check_poses(read_poses(out), footage, 10)
    assert len(list(pngs.glob("*.png"))) == 10
    drawn = cv2.imread(str(pngs / "frame_000000.png"))
    blue = np.all(drawn == (255, 140, 0), axis=2)  # the blue team's marker colour
    assert blue.sum() > 20


def test_raw_detections_instead_of_tracks(files, capsys):
    out = files["dir"] / "raw.csv"
    code, _ = _run(capsys, "replay", files["video"], "--calib", files["calib"], "--out", out,
                   "--detections")
    assert code == 0
    assert len([r for r in read_poses(out) if r.kind == "robot"]) == 20


def _error(capsys, *argv) -> str:
    code, err = _run(capsys, *argv)
    lines = [line for line in err.splitlines() if line.startswith("smallsize: error:")]
    assert code == 2, err
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_unreadable_video(files, capsys):
    bad = files["dir"] / "bad.mp4"
    bad.write_bytes(b"not a video" * 100)
    line = _error(capsys, "replay", bad, "--calib", files["calib"], "--out",
                  files["dir"] / "x.csv")
    assert str(bad) in line and "video" in line


def test_truncated_video_keeps_the_poses_of_the_frames_read(files, capsys):
    cut = files["dir"] / "cut.avi"
    data = files["video"].read_bytes()
    cut.write_bytes(data[:len(data) // 2])
    out = files["dir"] / "cut.csv"
    line = _error(capsys, "replay", cut, "--calib", files["calib"], "--out", out)
    assert str(cut) in line and "truncated" in line
    frames = {r.frame for r in read_poses(out)}
    assert frames and frames == set(range(len(frames))) and len(frames) < 10


def test_empty_folder(files, capsys):
    empty = files["dir"] / "empty"
    empty.mkdir()
    line = _error(capsys, "replay", empty, "--fps", "30", "--out", files["dir"] / "e.csv")
    assert str(empty) in line and "no images" in line


def test_folder_without_a_frame_rate(files, capsys):
    line = _error(capsys, "replay", files["folder"], "--calib", files["calib"])
    assert "--fps" in line


def test_missing_and_malformed_calibration(files, capsys):
    missing = files["dir"] / "nope.toml"
    assert str(missing) in _error(capsys, "replay", files["video"], "--calib", missing)
    broken = files["dir"] / "broken.toml"
    broken.write_text("[[camera]]\ncamera_id = 0\nfocal_length = 'wide'\n")
    line = _error(capsys, "replay", files["video"], "--calib", broken)
    assert str(broken) in line and "focal_length" in line
    garbage = files["dir"] / "garbage.toml"
    garbage.write_text("[[camera\n")
    assert "invalid TOML" in _error(capsys, "replay", files["video"], "--calib", garbage)


def test_frame_size_differs_from_the_calibration(files, footage, capsys):
    small = files["dir"] / "small"
    small.mkdir()
    cv2.imwrite(str(small / "a.png"), cv2.resize(footage.frames[0], (640, 480)))
    out = files["dir"] / "small.csv"
    line = _error(capsys, "replay", small, "--fps", "30", "--calib", files["calib"], "--out", out)
    assert "a.png" in line and "640x480" in line and "780x580" in line
    assert out.read_text().splitlines() == [",".join(COLUMNS)]  # written, with no frame read


def test_a_camera_the_calibration_lacks(files, capsys):
    line = _error(capsys, "replay", files["video"], "--calib", files["calib"], "--camera-id", "5")
    assert "no camera 5" in line and str(files["calib"]) in line


def test_a_poses_file_of_unknown_kind(files, capsys):
    line = _error(capsys, "replay", files["video"], "--out", files["dir"] / "poses.xlsx")
    assert ".csv or .json" in line


def test_the_command_line_exits_2_with_one_line(files):
    missing = files["dir"] / "nothing-here.avi"
    proc = subprocess.run([sys.executable, "-m", "host.cli", "replay", str(missing)], cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"smallsize: error: {missing}: no such file or folder"]
