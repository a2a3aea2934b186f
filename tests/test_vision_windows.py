"""The tracking-window path (one mosaic, compiled gather, lookup, tracing and mapping back)
against a straightforward reference that classifies and traces every window on its own with
OpenCV, in image coordinates, on the league's real frames and on rendered frames with robots
cut by the image border, windows overlapping and the ball beside a robot."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from support import REFERENCE

import vision.kernels as kernel_module
from core import patterns
from core.geometry import field
from core.msgs import SimTruth, TruthBall, TruthRobot
from sim.camera import CameraRenderer, SimCameraConfig, overhead_rig
from vision.blobs import X0, X1, Y0, Y1, blobs_from_contours
from vision.colour import GAIN_ONE, SHARED
from vision.detector import Detector, DetectorConfig, ObjectHeights

GEOMETRY = field("B")
HEIGHTS = {"blue": 0.15, "yellow": 0.14}
OBJECTS = ObjectHeights(HEIGHTS, patterns.BALL_RADIUS_M)


def reference_window_blobs(det: Detector, image: np.ndarray, windows: np.ndarray,
                           ball: np.ndarray):
    """``Detector._window_blobs`` window by window: each crop lit by its part of the gain map,
    classified through the tables by numpy indexing, its classes traced by
    ``cv2.findContours`` straight into image coordinates (orange in the ball's windows only,
    the other classes in one mask, an outline mixing them traced again per class inside it),
    blobs cut by a window side that is not the image's dropped, one of two equal blobs of
    overlapping windows kept."""
    table = det._table
    h, w = image.shape[:2]
    class_bits, class_of = table.blob_bits(), table.shared_class_of
    union = sum(cb for cb, sh in zip(class_bits, SHARED, strict=True) if sh)
    rows, labels_all = [], []
    for (x0, y0, x1, y1), is_ball in zip(windows.tolist(), ball.tolist(), strict=True):
        crop = image[y0:y1, x0:x1]
        if table.gain_map is not None:
            crop = cv2.multiply(crop, table.gain_map[y0:y1, x0:x1], scale=1.0 / GAIN_ONE)
        t = table.tables
        bits = t[0][crop[..., 0]] & t[1][crop[..., 1]] & t[2][crop[..., 2]]
        contours, labels = [], []
        for k, (cb, sh) in enumerate(zip(class_bits, SHARED, strict=True)):
            if not sh and is_ball:
                found = cv2.findContours(((bits & cb) != 0).astype(np.uint8),
                                         cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE,
                                         offset=(x0, y0))[0]
                contours += found
                labels += [k] * len(found)
        outlines = cv2.findContours(((bits & union) != 0).astype(np.uint8), cv2.RETR_EXTERNAL,
                                    cv2.CHAIN_APPROX_NONE)[0]
        for outline in outlines:
            kinds = {int(class_of[bits[y, x]]) for x, y in outline.reshape(-1, 2)}
            if len(kinds) == 1 and -1 not in kinds:
                contours.append(outline + np.int32([x0, y0]))
                labels.append(kinds.pop())
                continue
            inside = np.zeros(bits.shape, np.uint8)
            cv2.drawContours(inside, [outline], 0, 1, cv2.FILLED)
            for k, (cb, sh) in enumerate(zip(class_bits, SHARED, strict=True)):
                if sh:
                    found = cv2.findContours(((bits & cb) != 0).astype(np.uint8) & inside,
                                             cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE,
                                             offset=(x0, y0))[0]
                    contours += found
                    labels += [k] * len(found)
        blobs, label = blobs_from_contours(contours, np.array(labels, np.int64),
                                           det.cfg.min_blob_px)
        d = blobs.data
        cut = (((x0 > 0) & (d[:, X0] <= x0)) | ((y0 > 0) & (d[:, Y0] <= y0))
               | ((x1 < w) & (d[:, X1] >= x1 - 1)) | ((y1 < h) & (d[:, Y1] >= y1 - 1)))
        rows.append(d[~cut])
        labels_all.append(label[~cut])
    d, label = np.concatenate(rows), np.concatenate(labels_all)
    keep = [i for i in range(len(d)) if not any(
        label[j] == label[i] and abs(d[j, 0] - d[i, 0]) < 1 and abs(d[j, 1] - d[i, 1]) < 1
        for j in range(i))]
    d, label = d[keep], label[keep]
    border = (d[:, X0] <= 0) | (d[:, Y0] <= 0) | (d[:, X1] >= w - 1) | (d[:, Y1] >= h - 1)
    return d, label, border


def checked(det: Detector) -> list[dict]:
    """Compare every windowed frame's blobs of ``det`` with the reference's, as it runs: same
    blobs (class, centroid, area, shape, box within 1e-9 px), same border flags. Returns what
    each compared frame's windows looked like."""
    seen = []
    own = det._window_blobs

    def window_blobs(image, windows, ball):
        blobs, cls, border = own(image, windows, ball)
        want, want_cls, want_border = reference_window_blobs(det, image, windows, ball)
        a = np.lexsort((blobs.data[:, 1], blobs.data[:, 0], cls))
        b = np.lexsort((want[:, 1], want[:, 0], want_cls))
        assert cls[a].tolist() == want_cls[b].tolist()
        np.testing.assert_allclose(blobs.data[a], want[b], rtol=0, atol=1e-9)
        assert border[a].tolist() == want_border[b].tolist()
        h, w = image.shape[:2]
        x0, y0, x1, y1 = windows.T
        overlap = (x0[:, None] < x1) & (x0 < x1[:, None]) & (y0[:, None] < y1) \
            & (y0 < y1[:, None])
        seen.append({"blobs": len(cls), "overlapping": int(overlap.sum() - len(windows)),
                     "clipped": int(((x0 == 0) | (y0 == 0) | (x1 == w) | (y1 == h)).sum()),
                     "border_blobs": int(border.sum())})
        return blobs, cls, border

    det._window_blobs = window_blobs
    return seen


@pytest.mark.parametrize(("name", "least_blobs"), [
    *((f"frames/sslvision_wiki_calibration_step{k}.png", 10) for k in range(1, 6)),
    ("frames/sslvision_ssl-field-2008.jpg", 1)])  # no robot read there: the ball's window
def test_windows_match_the_reference_on_real_frames(name, least_blobs):
    image = cv2.imread(str(REFERENCE / name), cv2.IMREAD_COLOR)
    det = Detector(DetectorConfig(full_scan_every=4))
    seen = checked(det)
    frames = [det.detect(image, k * 16_666_667, k) for k in range(4)]
    assert det.window_scans == 3 and len(seen) == 3
    assert all(s["blobs"] >= least_blobs for s in seen)
    for frame in frames[1:]:  # the same image: the windows find what the full scan found
        assert [(r.team, r.robot_id) for r in frame.robots] == [
            (r.team, r.robot_id) for r in frames[0].robots]
        np.testing.assert_allclose([(r.pixel_x, r.pixel_y) for r in frame.robots],
                                   [(r.pixel_x, r.pixel_y) for r in frames[0].robots], atol=1e-9)


def robot_at(cam, team, rid, u, v, theta, vx=0.0, vy=0.0) -> TruthRobot:
    x, y = cam.image_to_field([[u, v]], HEIGHTS[team])[0]
    return TruthRobot(team=team, robot_id=rid, x_m=float(x), y_m=float(y), theta_rad=theta,
                      vx_mps=vx, vy_mps=vy, omega_radps=1.5)


def test_windows_match_the_reference_at_edges_overlaps_and_beside_the_ball():
    cfg = SimCameraConfig()
    cam = overhead_rig(GEOMETRY, cfg)[0]
    renderer = CameraRenderer(cam, GEOMETRY, cfg, robot_height_m=HEIGHTS, seed=5)
    w, h = cam.size_px
    robots = (robot_at(cam, "blue", 0, 8, 300, 0.3),  # windows clipped by the image sides
              robot_at(cam, "blue", 1, 400, h - 16, 2.0, 0.0, 0.1),
              robot_at(cam, "yellow", 2, w - 16, 15, -1.0),
              robot_at(cam, "blue", 3, 300, 200, 0.0, 1.2, 0.0),      # two abreast: windows
              robot_at(cam, "yellow", 4, 332, 205, 1.0, 1.2, 0.0),    # overlap
              robot_at(cam, "yellow", 5, 600, 420, -2.5, -2.5, 1.5),  # fast
              robot_at(cam, "blue", 6, 150, 480, 1.2))
    bx, by = cam.image_to_field([[177, 486]], patterns.BALL_RADIUS_M)[0]  # beside robot 6
    truth = SimTruth(t_ns=0, robots=robots, ball=TruthBall(
        x_m=float(bx), y_m=float(by), z_m=0.0, vx_mps=0.5, vy_mps=0.0))
    det = Detector(DetectorConfig(full_scan_every=8), camera=cam, heights=OBJECTS,
                   geometry=GEOMETRY)
    seen = checked(det)
    rng = np.random.default_rng(1)
    period = 16_666_667
    for k in range(8):
        det.detect(renderer.render(truth, k * period, rng).image, k * period, k)
    assert len(seen) >= 5
    assert min(s["overlapping"] for s in seen) >= 2  # robots 3 and 4, robot 6 and the ball
    assert min(s["clipped"] for s in seen) >= 3
    assert max(s["border_blobs"] for s in seen) >= 1


def test_colours_touching_in_one_outline_take_the_general_path(monkeypatch):
    """A green dot painted against a robot's pink dot makes one outline of two classes: the
    compiled mosaic pass gives it up, the per-class tracing inside it matches the reference,
    and the next windowed frames go to that path at once."""
    cfg = SimCameraConfig()
    cam = overhead_rig(GEOMETRY, cfg)[0]
    renderer = CameraRenderer(cam, GEOMETRY, cfg, robot_height_m=HEIGHTS, seed=2)
    robot = robot_at(cam, "blue", 0, 300, 250, 0.0)  # id 0: four pink dots
    bx, by = cam.image_to_field([[600, 450]], patterns.BALL_RADIUS_M)[0]
    truth = SimTruth(t_ns=0, robots=(robot,), ball=TruthBall(
        x_m=float(bx), y_m=float(by), z_m=0.0, vx_mps=0.0, vy_mps=0.0))
    dots = patterns.dot_positions(robot.x_m, robot.y_m, robot.theta_rad)[0]
    u, v = cam.field_to_image([[*dots[0], HEIGHTS["blue"]]])[0]
    given_up = []
    own = kernel_module.mosaic_blobs

    def mosaic_blobs(*args):
        out = own(*args)
        given_up.append(not out[3])
        return out

    monkeypatch.setattr(kernel_module, "mosaic_blobs", mosaic_blobs)
    det = Detector(DetectorConfig(full_scan_every=4), camera=cam, heights=OBJECTS)
    seen = checked(det)
    rng = np.random.default_rng(0)
    for k in range(3):
        image = renderer.render(truth, 0, rng).image
        cv2.circle(image, (round(u) + 5, round(v)), 3, (120, 235, 120), -1)  # light green
        det.detect(image, k * 16_666_667, k)
    assert len(seen) == 2 and given_up == [True]
