"""``smallsize calibrate``: camera calibration from field points and lines; colour calibration.

``calibrate camera IMAGE --points FILE --out CAL.toml`` fits the pose from the listed points
(intrinsics assumed, or fitted with ``--intrinsics`` from the points of one or more frames),
refines every parameter of ``--model`` on the field lines of the first image (unless
``--no-lines``) and writes the calibration TOML (``tomli-w``); ``--overlay PNG`` draws the
fitted field lines on the image for a check by eye.

``calibrate colours IMAGE... (--mask PNG... | --clicks FILE...) --out PROFILE.toml`` learns a
colour profile from labelled samples (``vision.colour.learn_profile``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

# The command's work imports OpenCV and vision when it runs: ``build_parser`` imports this
# module for every ``smallsize`` command, and part processes should start fast.


def _read_image(path: str):
    import cv2

    from core.camera import CalibrationError
    image = cv2.imread(path, cv2.IMREAD_COLOR)
    if image is None:
        raise CalibrationError(f"{path}: not a readable image")
    return image


def _write(path: str, text: str) -> None:
    from core.camera import CalibrationError
    try:
        Path(path).write_text(text)
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot write: {exc.strerror}") from None


def run_calibrate_camera(args: argparse.Namespace) -> int:
    import tomli_w

    from core.camera import CalibrationError
    from core.geometry import field
    from host.config import load_stack
    from vision import calibration as cal
    from vision.detector import default_heights
    cfg = load_stack(args.config, args.overrides)
    geometry = field(args.division or cfg.field.division)
    images = [_read_image(p) for p in args.images]
    if len(args.points) != len(images):
        raise CalibrationError(f"--points: give one point file per image ({len(images)} "
                               f"images, {len(args.points)} point files)")
    views = [cal.read_points(p) for p in args.points]
    h, w = images[0].shape[:2]
    for path, image in zip(args.images, images, strict=True):
        if image.shape[:2] != (h, w):
            raise CalibrationError(f"{path}: {image.shape[1]}x{image.shape[0]}, the first image "
                                   f"is {w}x{h}")
    if args.intrinsics:
        camera = cal.fit_intrinsics(views, (w, h), args.camera_id)
    else:
        camera = cal.fit_pose(*views[0], (w, h), camera_id=args.camera_id)
    points = cal.point_report(camera, *views[0])
    print(f"camera {args.camera_id}: {points.count} points, {points.rms_px:.2f} px "
          f"({points.rms_mm:.1f} mm) RMS", file=sys.stderr)
    if not args.no_lines:
        camera, lines = cal.refine_on_lines(camera, images[0], geometry, args.model,
                                            points=views[0], height_m=args.camera_height_m)
        points = cal.point_report(camera, *views[0])
        print(f"camera {args.camera_id}: refined on {lines.count} line samples: "
              f"{lines.rms_px:.3f} px ({lines.rms_mm:.2f} mm) RMS; points now "
              f"{points.rms_px:.2f} px ({points.rms_mm:.1f} mm)", file=sys.stderr)
    heights = default_heights()
    doc = cal.calibration_document([camera], dict(heights.robot_height_m),
                                   heights.ball_height_m)
    _write(args.out, tomli_w.dumps(doc))
    if args.overlay:
        _write_overlay(args.overlay, images[0], camera, geometry)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


def _write_overlay(path: str, image, camera, geometry) -> None:
    import cv2
    import numpy as np

    from core.camera import CalibrationError
    from vision import calibration as cal
    out = image.copy()
    pts, _ = cal.line_samples(geometry, 0.02)
    px = camera.field_to_image(np.column_stack([pts, np.zeros(len(pts))]))
    px = np.round(px[np.isfinite(px).all(1)]).astype(int)
    h, w = out.shape[:2]
    px = px[(px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)]
    out[px[:, 1], px[:, 0]] = (0, 0, 255)
    if not cv2.imwrite(path, out):
        raise CalibrationError(f"{path}: cannot write the overlay image")


def run_calibrate_colours(args: argparse.Namespace) -> int:
    import tomli_w

    from vision.colour import (
        ColourProfileError,
        learn_profile,
        load_profile,
        read_clicked_pixels,
        read_label_mask,
    )
    images = [_read_image(p) for p in args.images]
    labels = args.mask or args.clicks
    if len(labels) != len(images):
        raise ColourProfileError(f"give one --mask or --clicks file per image ({len(images)} "
                                 f"images, {len(labels)} label files)")
    samples = []
    for image, path in zip(images, labels, strict=True):
        pixels = (read_label_mask(path, image.shape[:2]) if args.mask
                  else read_clicked_pixels(path))
        samples.append((image, pixels))
    profile = learn_profile(samples, base=load_profile(args.base),
                            radius_px=0 if args.mask else args.radius)
    _write(args.out, tomli_w.dumps(profile.to_toml()))
    learned = sorted({name for _, px in samples for name in px})
    print(f"learned {', '.join(learned)}; wrote {args.out}", file=sys.stderr)
    return 0


def add_parser(sub, common) -> None:
    """``calibrate camera`` and ``calibrate colours`` on the ``smallsize`` parser."""
    p = sub.add_parser("calibrate", help="camera calibration from field points and lines; "
                                         "colour calibration from labelled samples")
    cal_sub = p.add_subparsers(dest="calibrate_command", metavar="WHAT", required=True)
    q = cal_sub.add_parser("camera", help="fit a camera from listed field points, refine it on "
                                          "the field lines, write the calibration TOML")
    common(q)
    q.add_argument("images", nargs="+", metavar="IMAGE")
    q.add_argument("--points", action="append", required=True, metavar="FILE",
                   help="lines 'u, v, x_m, y_m[, z_m]' (one file per image, >= 4 points)")
    q.add_argument("--out", required=True, metavar="CAL.toml")
    q.add_argument("--model", choices=["ssl", "opencv"], default="ssl",
                   help="camera model refined on the lines (default: ssl)")
    q.add_argument("--camera-id", type=int, default=0)
    q.add_argument("--division", choices=["A", "B"], default=None,
                   help="field whose lines are in view (default: field.division)")
    q.add_argument("--intrinsics", action="store_true",
                   help="fit focal length, principal point and distortion from the points "
                        "(cv2.calibrateCamera) instead of assuming them")
    q.add_argument("--no-lines", action="store_true", help="skip the refinement on the lines")
    q.add_argument("--camera-height-m", type=float, default=None, metavar="M",
                   help="the camera's measured height above the field; without it the fit "
                        "cannot tell focal length from distance well (robot tops then miss)")
    q.add_argument("--overlay", metavar="PNG", default=None,
                   help="also draw the fitted field lines on the first image")
    q.set_defaults(func=run_calibrate_camera)
    q = cal_sub.add_parser("colours", help="learn a colour profile from labelled pixels")
    common(q)
    q.add_argument("images", nargs="+", metavar="IMAGE")
    labels = q.add_mutually_exclusive_group(required=True)
    labels.add_argument("--mask", action="append", metavar="PNG",
                        help="grey-level label image per frame: k = class k (1 field, 2 white, "
                             "3 orange, 4 blue, 5 yellow, 6 pink, 7 green, 8 black), 0 none")
    labels.add_argument("--clicks", action="append", metavar="FILE",
                        help="lines 'u, v, class' per frame")
    q.add_argument("--radius", type=int, default=1,
                   help="with --clicks: also take the pixels this close to each click")
    q.add_argument("--base", default=None, metavar="PROFILE",
                   help="profile whose unlabelled classes are kept (default: the default)")
    q.add_argument("--out", required=True, metavar="PROFILE.toml")
    q.set_defaults(func=run_calibrate_colours)
