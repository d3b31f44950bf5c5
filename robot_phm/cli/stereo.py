"""`robot-phm measure / calibrate-rig`: the stereo instrument: one measurement, the rig
calibration."""

from __future__ import annotations

import sys

from ..io.config_file import config_path


def _cmd_measure(args) -> int:
    import json

    from ..sensing.calibration import read_grey
    from ..sensing.rig import load_rig
    from ..sensing.stereo import StereoPoseEstimator
    from ..sensing.target import load_target

    estimator = StereoPoseEstimator(load_rig(args.rig), load_target(args.target))
    left, right = read_grey(args.left), read_grey(args.right)
    for name, image, camera in (("left", left, estimator.rig.left),
                                ("right", right, estimator.rig.right)):
        if image.shape[::-1] != tuple(camera.image_size):
            raise ValueError(f"{getattr(args, name)}: image is {image.shape[1]}x{image.shape[0]}, "
                             f"the rig's {name} camera is {camera.image_size[0]}x"
                             f"{camera.image_size[1]}")
    result = estimator.measure(left, right, stamp_left=args.stamp_left,
                               stamp_right=args.stamp_right, exposure=args.exposure)
    print(json.dumps(result.to_dict(), indent=2))
    return 0 if result.accepted else 1


def _cmd_calibrate_rig(args) -> int:
    import numpy as np

    from ..io.config_file import dump_yaml
    from ..sensing.calibration import calibrate_rig, image_pairs, read_grey
    from ..sensing.rig_error import systematic_error
    from ..sensing.rig import rig_to_dict
    from ..sensing.target import load_target
    from ..storage.files import write_text_atomic

    for name in ("distance", "extent", "max_systematic"):
        if not getattr(args, name) > 0:
            raise ValueError(f"--{name.replace('_', '-')} must be positive, got "
                             f"{getattr(args, name)}")
    files = image_pairs(args.images)
    if not files:
        raise ValueError(f"{args.images}: no image pairs (left/ and right/ folders with the same "
                         "names, or NAME_left.png with NAME_right.png)")
    pairs = [(read_grey(left), read_grey(right)) for left, right in files]
    cal = calibrate_rig(pairs, load_target(args.board or args.target),
                        names=[p[0].name for p in files], fix_k3=not args.free_k3)
    worth = systematic_error(cal.rig, cal.uncertainty, load_target(args.target),
                             distance=args.distance, extent=args.extent)
    header = (f"# Calibrated by robot-phm calibrate-rig from {len(files)} pairs in {args.images}:\n"
              f"# reprojection RMS left {cal.rms_left:.3f} px ({cal.views_left} views), right "
              f"{cal.rms_right:.3f} px ({cal.views_right}), stereo {cal.rms_stereo:.3f} px "
              f"({cal.views_stereo}); joint bundle {cal.bundle.rms_px:.3f} px\n"
              f"# {worth.summary()}\n")
    doc = rig_to_dict(cal.rig)
    doc["calibration"] = {**cal.uncertainty.to_dict(), "systematic": worth.to_dict()}
    write_text_atomic(args.out, header + dump_yaml(doc))
    print(header.replace("# ", "").rstrip())
    sd = dict(zip(cal.uncertainty.parameters.names, np.sqrt(np.diag(cal.bundle.covariance))))
    print(f"baseline {cal.rig.baseline * 1e3:.3f} mm; focal lengths left "
          f"{cal.rig.left.focal_length:.2f} +- {sd['left.fx']:.2f} px, right "
          f"{cal.rig.right.focal_length:.2f} +- {sd['right.fx']:.2f} px (1 sd)")
    sd_baseline = np.sqrt(sum(sd[f"right_from_left.{k}"] ** 2 for k in "xyz"))
    sd_turn = np.sqrt(sum(sd[f"right_from_left.r{k}"] ** 2 for k in "xyz"))
    print(f"1 sd: principal points +- {sd['left.cx']:.2f} / {sd['right.cx']:.2f} px, k1 +- "
          f"{sd['left.k1']:.5f} / {sd['right.k1']:.5f}, right_from_left +- "
          f"{sd_baseline * 1e6:.0f} um, {np.degrees(sd_turn) * 3600:.1f}\"; over the loop before "
          f"the rigid alignment (camera_from_base absorbs it) {worth.position_sd_m * 1e6:.0f} "
          f"um, {np.degrees(worth.rotation_sd_rad) * 3600:.1f}\" RMS")
    for line in cal.skipped:
        print(f"skipped {line}")
    warnings = cal.warnings()
    if worth.after_alignment_rms_m > args.max_systematic:
        warnings.append(
            f"the calibration leaves {worth.after_alignment_rms_m * 1e6:.1f} um over the loop, "
            f"more than --max-systematic {args.max_systematic * 1e6:.0f} um: the accuracy "
            "figures will be limited by the rig (their intervals include it when the estimator "
            "is given this rig file). To lower it: a larger board that fills a third of the "
            "image or more (any ChArUco board file, --board), views spread over the whole "
            "field and over the loop's depth, tilts up to 30-45 deg, more views")
    for line in warnings:
        print(f"warning: {line}", file=sys.stderr)
    print(f"wrote {args.out}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("measure", help="target pose from one stereo pair, as JSON")
    p.add_argument("left")
    p.add_argument("right")
    p.add_argument("--rig", default=str(config_path("stereo_rig.yaml")), help="rig YAML")
    p.add_argument("--target", default=str(config_path("charuco_target.yaml")),
                   help="target YAML")
    p.add_argument("--stamp-left", type=float, help="exposure start of the left image (s)")
    p.add_argument("--stamp-right", type=float, help="exposure start of the right image (s)")
    p.add_argument("--exposure", type=float, default=0.0, help="exposure time (s)")
    p.set_defaults(func=_cmd_measure)
    p = sub.add_parser("calibrate-rig", help="intrinsics and extrinsics from board image pairs")
    p.add_argument("images", help="folder: left/ and right/ with equal names, or *_left/*_right")
    p.add_argument("--target", default=str(config_path("charuco_target.yaml")),
                   help="the measured target (and the board in the images unless --board)")
    p.add_argument("--board", help="target YAML of the board in the images, when it is not the "
                                   "measured target (a larger calibration board)")
    p.add_argument("--out", required=True, help="rig YAML to write")
    p.add_argument("--free-k3", action="store_true", help="also estimate k3 (default fixed at 0)")
    p.add_argument("--distance", type=float, default=1.1,
                   help="where the loop measures: the target's distance from the rig (m)")
    p.add_argument("--extent", type=float, default=0.5,
                   help="the loop's extent: side of the cube its target positions fill (m)")
    p.add_argument("--max-systematic", type=float, default=20e-6,
                   help="warn when the calibration leaves more than this over the loop after "
                        "the best rigid alignment (m, 1 sd RMS)")
    p.set_defaults(func=_cmd_calibrate_rig)
