"""The sim camera's images put every blob where the camera model says, and patterns decode."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support import blob_centres

from core import patterns
from core.config import ConfigError, load
from core.geometry import field
from core.msgs import SimTruth, TruthBall, TruthRobot
from sim.camera import (
    CameraRenderer,
    SimCameraConfig,
    bench_render,
    ground_truth_detections,
    overhead_rig,
)

GEOMETRY = field("B")
CLASSES = ["blue", "yellow", "pink", "green", "orange"]


def make_lut() -> np.ndarray:
    """3-D lookup (32^3, by BGR >> 3): class index + 1 for saturated nominal colours, else 0."""
    q = (np.arange(32) * 8 + 4).astype(np.float32)
    b, g, r = np.meshgrid(q, q, q, indexing="ij")
    px = np.stack([b, g, r], axis=-1).reshape(-1, 3)
    names = list(patterns.COLOURS_BGR)
    ref = np.array([patterns.COLOURS_BGR[n] for n in names], np.float32)
    nearest = ((px[:, None] - ref[None]) ** 2).sum(-1).argmin(1)
    saturated = px.max(1) - px.min(1) > 60
    lut = np.zeros(len(px), np.uint8)
    for k, name in enumerate(CLASSES):
        lut[(nearest == names.index(name)) & saturated] = k + 1
    return lut


LUT = make_lut()


def classify(image: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """Flat-field the image by the known lighting, then look every pixel up in the LUT."""
    flat = np.clip(image.astype(np.float32) / gain[..., None], 0, 255).astype(np.uint8) >> 3
    b, g, r = (flat[..., i].astype(np.int32) for i in range(3))
    idx = (b << 10) | (g << 5) | r
    return LUT[idx]


def class_blobs(labels: np.ndarray, name: str, min_area: float = 3.0) -> np.ndarray:
    return blob_centres(labels == CLASSES.index(name) + 1, min_area)


def nearest(blobs: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, float]:
    d = np.hypot(*(blobs - target).T)
    return blobs[d.argmin()], float(d.min())


def scene(camera, n_per_team: int, seed: int) -> SimTruth:
    """Robots spread without overlap inside the camera's view, ids 0..n-1 per team; a free ball."""
    rng = np.random.default_rng(seed)
    w, h = camera.size_px
    placed: list[tuple[float, float]] = []
    robots = []
    for team in ("blue", "yellow"):
        for rid in range(n_per_team):
            while True:
                u, v = rng.uniform(0.12 * w, 0.88 * w), rng.uniform(0.12 * h, 0.88 * h)
                x, y = camera.image_to_field([[u, v]], 0.15)[0]
                if all(math.hypot(x - a, y - b) > 0.3 for a, b in placed):
                    break
            placed.append((x, y))
            robots.append(TruthRobot(team=team, robot_id=rid, x_m=float(x), y_m=float(y),
                                     theta_rad=float(rng.uniform(-math.pi, math.pi)),
                                     vx_mps=0.0, vy_mps=0.0, omega_radps=0.0))
    while True:
        bx, by = camera.image_to_field([[rng.uniform(0.2 * w, 0.8 * w),
                                         rng.uniform(0.2 * h, 0.8 * h)]], 0.0215)[0]
        if all(math.hypot(bx - a, by - b) > 0.2 for a, b in placed):
            break
    ball = TruthBall(x_m=float(bx), y_m=float(by), z_m=0.0, vx_mps=0.0, vy_mps=0.0)
    return SimTruth(t_ns=1_000_000_000, robots=tuple(robots), ball=ball)


@pytest.fixture(scope="module", params=[(780, 580), (1920, 1200)], ids=["780x580", "1920x1200"])
def rendered(request):
    w, h = request.param
    cfg = SimCameraConfig(width_px=w, height_px=h, distortion=0.2)
    cam = overhead_rig(GEOMETRY, cfg)[3]  # off-centre: robots are seen at an angle
    renderer = CameraRenderer(cam, GEOMETRY, cfg, robot_height_m={"blue": 0.15, "yellow": 0.14})
    truth = scene(cam, 8, seed=w)
    frame = renderer.render(truth, rng=np.random.default_rng(1))
    return renderer, truth, frame, classify(frame.image, renderer.gain)


def test_frame_shape_and_instant(rendered):
    renderer, truth, frame, _ = rendered
    assert frame.image.shape == (renderer.height_px, renderer.width_px, 3)
    assert frame.image.dtype == np.uint8
    assert frame.t_capture_ns == truth.t_ns
    assert frame.camera_id == renderer.camera.camera_id


def test_ball_blob_at_its_projection(rendered):
    renderer, truth, _, labels = rendered
    b = truth.ball
    expected = renderer.camera.field_to_image([[b.x_m, b.y_m, patterns.BALL_RADIUS_M]])[0]
    _, err = nearest(class_blobs(labels, "orange"), expected)
    assert err < 1.0


def test_every_dot_blob_at_its_projection_at_robot_height(rendered):
    renderer, truth, _, labels = rendered
    cam = renderer.camera
    blobs = {name: class_blobs(labels, name) for name in CLASSES[:4]}
    worst = 0.0
    height_matters = 0.0
    for r in truth.robots:
        h = renderer.robot_height_m[r.team]
        dots = patterns.dot_positions(r.x_m, r.y_m, r.theta_rad)[0]
        expected = cam.field_to_image(np.column_stack([dots, np.full(5, h)]))
        colours = (r.team, *patterns.pattern(r.robot_id))
        for colour, target in zip(colours, expected, strict=True):
            _, err = nearest(blobs[colour], target)
            worst = max(worst, err)
        at_floor = cam.field_to_image([[r.x_m, r.y_m, 0.0]])[0]
        height_matters = max(height_matters, float(np.hypot(*(at_floor - expected[0]))))
    assert worst < 1.0, f"worst blob centre off by {worst:.2f} px"
    assert height_matters > 3.0  # projecting at the floor instead would fail the check above


def test_patterns_decode_to_their_ids(rendered):
    """Read each robot's four id-dot colours from the image alone (slots from the blob layout)."""
    renderer, truth, _, labels = rendered
    cam = renderer.camera
    centres = {t: class_blobs(labels, t, min_area=8) for t in ("blue", "yellow")}
    id_blobs = [(c, p) for c in ("pink", "green") for p in class_blobs(labels, c)]
    decoded = {}
    for team, found in centres.items():
        h = renderer.robot_height_m[team]
        for centre_px in found:
            centre = cam.image_to_field(centre_px[None], h)[0]
            pts = cam.image_to_field(np.array([p for _, p in id_blobs]), h)
            dist = np.hypot(*(pts - centre).T)
            near = np.argsort(dist)[:4]
            assert np.all(np.abs(dist[near] - patterns.ID_DOT_DISTANCE_M) < 0.01)
            rel = pts[near] - centre
            # Heading: the rotation that best lays the four dots onto the pattern's slots.
            thetas = np.linspace(-math.pi, math.pi, 1440, endpoint=False)
            c, s = np.cos(thetas)[:, None], np.sin(thetas)[:, None]
            local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]],
                             axis=-1)  # (angles, dots, 2)
            d = np.linalg.norm(local[:, :, None] - patterns.ID_DOT_OFFSETS_M[None, None], axis=-1)
            best = d.min(axis=2).sum(axis=1).argmin()
            theta = thetas[best]
            slots = d[best].argmin(axis=1)  # the slot of each found dot
            assert sorted(slots) == [0, 1, 2, 3]
            read = [None] * 4
            for k, slot in zip(near, slots, strict=True):
                read[slot] = id_blobs[k][0]
            decoded[(team, patterns.identify(read))] = (centre, theta)
    expected = {(r.team, r.robot_id): r for r in truth.robots}
    assert set(decoded) == set(expected)
    for key, (centre, theta) in decoded.items():
        r = expected[key]
        assert math.hypot(centre[0] - r.x_m, centre[1] - r.y_m) < 0.005
        assert abs(math.remainder(theta - r.theta_rad, 2 * math.pi)) < 0.05


def ball_scene(vx: float, x: float = 2.4, y: float = 1.65) -> SimTruth:
    return SimTruth(t_ns=0, robots=(), ball=TruthBall(x_m=x, y_m=y, z_m=0.0, vx_mps=vx,
                                                      vy_mps=0.0))


def test_motion_blur_streaks_around_the_mid_exposure_position():
    cfg = SimCameraConfig(exposure_s=0.008, noise_sigma=0.0, distortion=0.2)
    cam = overhead_rig(GEOMETRY, cfg)[3]
    renderer = CameraRenderer(cam, GEOMETRY, cfg)
    still_img = renderer.render(ball_scene(0.0)).image
    t_ns = 20_000_000  # render 20 ms after the truth's instant: extrapolated with the velocity
    moving_img = renderer.render(ball_scene(6.5), t_ns=t_ns).image
    moving = classify(moving_img, renderer.gain)
    mid = cam.field_to_image([[2.4 + 6.5 * 0.02, 1.65, patterns.BALL_RADIUS_M]])[0]
    start = cam.field_to_image([[2.4 + 6.5 * 0.016, 1.65, patterns.BALL_RADIUS_M]])[0]
    streak_px = 2 * float(np.hypot(*(mid - start)))
    assert streak_px > 5.0
    _, err = nearest(class_blobs(moving, "orange"), mid)
    assert err < 0.5

    def extent(image):
        """Extent of the pixels near the ball holding >= ~10 % orange over carpet (R - G > -50)."""
        u, v = np.round(mid).astype(int)
        win = image[v - 20:v + 21, u - 20:u + 21].astype(int)
        ys, xs = np.nonzero(win[..., 2] - win[..., 1] > -50)
        return xs.max() - xs.min(), ys.max() - ys.min()

    (w0, h0), (w1, h1) = extent(still_img), extent(moving_img)
    assert w1 >= w0 + 0.6 * streak_px  # longer along the motion
    assert abs(h1 - h0) <= 1  # not across it


def test_same_rng_same_frame_and_noise_varies():
    cfg = SimCameraConfig()
    cam = overhead_rig(GEOMETRY, cfg)[0]
    renderer = CameraRenderer(cam, GEOMETRY, cfg)
    truth = scene(cam, 2, seed=5)
    a = renderer.render(truth, rng=np.random.default_rng(7)).image
    b = renderer.render(truth, rng=np.random.default_rng(7)).image
    c = renderer.render(truth, rng=np.random.default_rng(8)).image
    assert np.array_equal(a, b)
    diff = a.astype(int) - c.astype(int)
    assert 0.5 * cfg.noise_sigma * math.sqrt(2) < diff.std() < 2 * cfg.noise_sigma * math.sqrt(2)


_CULL_RENDERER = CameraRenderer(overhead_rig(GEOMETRY, SimCameraConfig())[1], GEOMETRY,
                                SimCameraConfig())


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-math.pi, math.pi),
                          st.floats(-6.0, 6.0), st.floats(-6.0, 6.0), st.floats(-20.0, 20.0)),
                min_size=1, max_size=12),
       st.integers(-8_000_000, 8_000_000))
def test_robots_left_out_of_view_would_have_drawn_nothing(robots, dt_ns):
    """Skipping the robots outside a camera's view box changes no pixel, wherever they are."""
    renderer = _CULL_RENDERER
    ex, ey = GEOMETRY.outer_extent_m()
    moving = [TruthRobot(team=("blue", "yellow")[k % 2], robot_id=k // 2, x_m=fx * ex,
                         y_m=fy * ey, theta_rad=th, vx_mps=vx, vy_mps=vy, omega_radps=w)
              for k, (fx, fy, th, vx, vy, w) in enumerate(robots)]
    far = TruthRobot(team="blue", robot_id=15, x_m=-0.9 * ex, y_m=0.9 * ey, theta_rad=0.0,
                     vx_mps=0.0, vy_mps=0.0, omega_radps=0.0)  # far from this camera
    truth = SimTruth(t_ns=0, robots=(*moving, far),
        ball=TruthBall(x_m=9.0, y_m=9.0, z_m=0.0, vx_mps=0.0, vy_mps=0.0))
    culled = renderer.render(truth, dt_ns, np.random.default_rng(3)).image
    box = renderer._view_box
    try:
        renderer._view_box = (-math.inf, -math.inf, math.inf, math.inf)
        full = renderer.render(truth, dt_ns, np.random.default_rng(3)).image
    finally:
        renderer._view_box = box
    assert np.array_equal(culled, full)
    assert renderer._robot_out_of_view(truth.robots[-1], dt_ns / 1e9)


def test_sensor_noise_is_a_saturating_signed_add():
    cfg = SimCameraConfig(noise_sigma=40.0)
    renderer = CameraRenderer(overhead_rig(GEOMETRY, cfg)[0], GEOMETRY, cfg)
    truth = scene(renderer.camera, 2, seed=5)
    noisy = renderer.render(truth, rng=np.random.default_rng(7)).image
    dy, dx = np.random.default_rng(7).integers(0, 64, size=2)
    up, down = renderer._noise
    renderer._noise = None
    clean = renderer.render(truth, rng=np.random.default_rng(7)).image
    h, w = clean.shape[:2]
    signed = up[dy:dy + h, dx:dx + w].astype(int) - down[dy:dy + h, dx:dx + w]
    expected = np.clip(clean.astype(int) + signed, 0, 255)
    assert np.array_equal(noisy, expected)
    assert (expected == 0).any() and (expected == 255).any()  # both saturations exercised


def test_lighting_is_uneven_but_smooth():
    cfg = SimCameraConfig(noise_sigma=0.0)
    renderer = CameraRenderer(overhead_rig(GEOMETRY, cfg)[0], GEOMETRY, cfg)
    g = renderer.gain
    assert g.max() - g.min() > 0.2
    assert np.abs(np.diff(g, axis=1)).max() < 0.01 and np.abs(np.diff(g, axis=0)).max() < 0.01


def test_field_lines_are_drawn_where_projected():
    """Sample the halfway line of a camera that sees it: the pixels there are white-ish."""
    cfg = SimCameraConfig(noise_sigma=0.0, width_px=1920, height_px=1200, optics_blur_px=0.0)
    cam = overhead_rig(GEOMETRY, cfg)[3]
    renderer = CameraRenderer(cam, GEOMETRY, cfg)
    ys = np.linspace(0.3, 2.8, 30)
    on = cam.field_to_image(np.column_stack([np.zeros(30), ys, np.zeros(30)]))
    off = cam.field_to_image(np.column_stack([np.full(30, 0.1), ys, np.zeros(30)]))
    img = renderer.background.astype(float) / renderer.gain[..., None]
    sample = lambda px: img[np.round(px[:, 1]).astype(int), np.round(px[:, 0]).astype(int)]  # noqa: E731
    assert sample(on).min(axis=1).min() > 150  # white: every channel bright
    assert np.all(sample(off)[:, 1] > sample(off)[:, 0] + 30)  # carpet green


def test_capture_times_follow_fps_and_phase():
    cfg = SimCameraConfig(fps=60.0, phase_s=0.004)
    t = cfg.capture_times_ns(0, 1_000_000_000)
    assert len(t) == 60 and t[0] == 4_000_000
    np.testing.assert_allclose(np.diff(t), 1e9 / 60, atol=1)
    assert len(cfg.capture_times_ns(t[3], t[3] + 1)) == 1


def test_bad_camera_config_names_the_key():
    with pytest.raises(ValueError, match="exposure_s"):
        SimCameraConfig(fps=100.0, exposure_s=0.02)
    for item, key in (("fps=0", "fps"), ("grid=[0, 2]", "grid"), ("vignette=1.0", "vignette"),
                      ("exposure_s=0.5", "exposure_s"), ("widht_px=5", "widht_px")):
        with pytest.raises(ConfigError, match=key):
            load(SimCameraConfig, overrides=[item])


def test_rig_covers_the_carpet_with_overlap():
    cfg = SimCameraConfig()
    cams = overhead_rig(GEOMETRY, cfg)
    assert [c.camera_id for c in cams] == [0, 1, 2, 3]
    ex, ey = GEOMETRY.outer_extent_m()
    x, y = np.meshgrid(np.linspace(-ex, ex, 41), np.linspace(-ey, ey, 31))
    pts = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    seen = np.stack([c.contains(c.field_to_image(pts)) for c in cams])
    assert seen.any(axis=0).all()
    assert seen[:, np.abs(pts[:, 0]) < 0.15].sum(axis=0).min() >= 2  # overlap at the halfway line


@pytest.mark.parametrize("grid", [(1, 1), (2, 2), (3, 1)])
def test_rig_sees_a_robots_top_up_to_the_walls(grid):
    """As SSL-Vision's do, the cameras see the field and its run-off up to the walls: a robot's
    top (its pattern, ``ROBOT_HEIGHT_M`` high) anywhere its body fits inside them, e.g. behind
    the goal line beside a goal (one camera fitted to the carpet's floor lost it there)."""
    cfg = SimCameraConfig(grid=grid)
    cams = overhead_rig(GEOMETRY, cfg)
    ex, ey = (e - patterns.ROBOT_RADIUS_M for e in GEOMETRY.outer_extent_m())
    x, y = np.meshgrid(np.linspace(-ex, ex, 41), np.linspace(-ey, ey, 31))
    pts = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, patterns.ROBOT_HEIGHT_M)])
    seen = np.stack([c.contains(c.field_to_image(pts)) for c in cams])
    assert seen.any(axis=0).all(), pts[~seen.any(axis=0)][:5]


# --- ground-truth detections ----------------------------------------------------------------

def test_ground_truth_detections_match_the_model():
    cfg = SimCameraConfig()
    cam = overhead_rig(GEOMETRY, cfg)[3]
    truth = scene(cam, 3, seed=11)
    far = TruthRobot(team="blue", robot_id=9, x_m=-3.0, y_m=-2.0, theta_rad=0.0, vx_mps=0.0,
                     vy_mps=0.0, omega_radps=0.0)
    truth = SimTruth(t_ns=truth.t_ns, robots=(*truth.robots, far), ball=truth.ball)
    det = ground_truth_detections(truth, cam, frame_number=5, t_sent_ns=truth.t_ns + 7,
                                  robot_height_m=0.15)
    assert det.camera_id == 3 and det.frame_number == 5
    assert det.t_capture_ns == truth.t_ns and det.t_sent_ns == truth.t_ns + 7
    assert {(r.team, r.robot_id) for r in det.robots} == {
        (r.team, r.robot_id) for r in truth.robots[:-1]}
    for d in det.robots:
        expected = cam.field_to_image([[d.x_m, d.y_m, 0.15]])[0]
        np.testing.assert_allclose((d.pixel_x, d.pixel_y), expected, atol=1e-9)
    (ball,) = det.balls
    assert (ball.x_m, ball.y_m) == (truth.ball.x_m, truth.ball.y_m)


def test_ball_under_a_robot_is_not_seen():
    cfg = SimCameraConfig()
    cam = overhead_rig(GEOMETRY, cfg)[3]
    robot = TruthRobot(team="yellow", robot_id=1, x_m=2.4, y_m=1.65, theta_rad=0.0, vx_mps=0.0,
                       vy_mps=0.0, omega_radps=0.0)
    hidden = SimTruth(t_ns=0, robots=(robot,), ball=TruthBall(x_m=2.41, y_m=1.65, z_m=0.0,
                                                              vx_mps=0.0, vy_mps=0.0))
    free = SimTruth(t_ns=0, robots=(robot,), ball=TruthBall(x_m=2.7, y_m=1.65, z_m=0.0,
                                                            vx_mps=0.0, vy_mps=0.0))
    assert ground_truth_detections(hidden, cam).balls == ()
    assert len(ground_truth_detections(free, cam).balls) == 1


def test_bench_render_reports_positive_medians():
    out = bench_render(resolutions=((320, 240),), frames=2)
    assert set(out) == {"320x240"}
    assert 0 < out["320x240"]["median_ms"] < 1000
