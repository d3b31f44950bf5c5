"""`robot-phm urdf / calibrate / predict / assess`: the offline model jobs: calibrate from
readings, predict, assess, print the URDF."""

from __future__ import annotations

import sys

from ..estimation import DEFAULT_SIGMA_JOINT, DEFAULT_SIGMA_POSITION, DEFAULT_SIGMA_ROTATION
from ..estimation import PRIOR_SIGMA
from .common import non_negative, positive


def _cmd_urdf(args) -> int:
    from ..kinematics import load_robot
    from ..kinematics.urdf import robot_to_urdf

    sys.stdout.write(robot_to_urdf(load_robot(args.robot, prefix=args.prefix)))
    return 0


def _cmd_calibrate(args) -> int:
    from threadpoolctl import threadpool_limits

    from ..estimation import Measurements
    from ..io.csv_io import read_measurement_csv
    from ..kinematics import load_robot
    from ..monitoring.workflow import calibrate
    from ..storage.model_file import save_model

    robot = load_robot(args.robot)
    stamps, joints, measured = read_measurement_csv(args.measurements, robot=robot)
    six_d = measured.ndim == 3
    print(f"{args.measurements}: {len(joints)} {'6-D poses' if six_d else '3-D points'}"
          f"; given sigmas: joint {args.sigma_joint:g} rad, position {args.sigma_pos:g} m"
          + (f", rotation {args.sigma_rot:g} rad" if six_d else ""))
    meas = Measurements.isotropic(joints, measured, sigma_joint=args.sigma_joint,
                                  sigma_position=args.sigma_pos,
                                  sigma_rotation=args.sigma_rot if six_d else None,
                                  stamps=stamps)
    # One BLAS thread, as the bench: these matrices are small, threads only add overhead.
    with threadpool_limits(limits=1):
        stored, result, summary = calibrate(robot, meas, args.order, compliance=args.compliance,
                                            prior_sigma=args.prior_sigma or None)
    save_model(args.out, stored)
    print(f"status: {summary['status']} ({summary['message']}), {summary['iterations']} "
          "iterations")
    given = {"joints": (args.sigma_joint, "rad"), "positions": (args.sigma_pos, "m"),
             "rotations": (args.sigma_rot, "rad")}
    for group, vc in summary["variance_factors"].items():
        sigma, unit = given[group]
        how = ("estimated from the residuals" if vc["estimated"] else
               "kept as given: these data cannot tell it from the other groups")
        spread = "" if vc["factor_sd"] is None else f" +- {sigma * vc['factor_sd']:.2g}"
        print(f"sigma {group}: {sigma * vc['factor']:.3g} {unit}{spread} ({vc['factor']:.2f} x "
              f"given; {how}, redundancy {vc['redundancy']:.0f})")
    print(f"chi2/dof against the given sigmas: {summary['chi2_per_dof']:.3f} "
          f"({summary['chi2']:.1f} / {summary['dof']})")
    print(f"condition: {summary['condition']:.1f}; free parameters {summary['free_parameters']}; "
          f"fixed {len(summary['fixed'])}")
    for j, c in enumerate(summary.get("joint_compliance_rad_per_Nm", [])):
        name = f"joint{j + 1}.compliance"
        state = "not identifiable" if name in summary["fixed"] else (
            f"{c['value']:.3g} +- {c['sigma']:.2g} rad/Nm")
        print(f"compliance of joint {j + 1}: {state}")
    if summary["weakly_constrained"]:
        print(f"weakly constrained, held by the prior (sigma {args.prior_sigma:g}): "
              f"{', '.join(summary['weakly_constrained'])}")
    print(f"gross outliers excluded: {len(summary['outliers'])}; poses downweighted by the "
          f"robust loss: {summary['downweighted_poses']}")
    for reason in summary["outliers"].values():
        print(f"  {reason}")
    print(f"prediction RMS at the measured poses: before {summary['prediction_rms_before_m'] * 1e3:.4f}"
          f" mm (nominal kinematics), after {summary['prediction_rms_after_m'] * 1e3:.4f} mm")
    for warning in summary["warnings"]:
        print(f"warning: {warning}")
    print(f"wrote {args.out}")
    return 0 if result.success else 1


def _cmd_predict(args) -> int:
    import numpy as np

    from ..io.csv_io import predictions_to_csv, read_joints_csv
    from ..storage.model_file import load_model

    stored = load_model(args.model)
    joints = read_joints_csv(args.joints, robot=stored.model.robot)
    layout = stored.model.layout
    outside = np.any((joints < layout.joint_lower) | (joints > layout.joint_upper), axis=1)
    predicted = stored.model.camera_from_target(joints)
    predictions_to_csv(args.out, predicted if stored.kind == "pose" else predicted[:, :3, 3])
    if outside.any():
        print(f"warning: {int(outside.sum())} row(s) lie outside the model's joint range: "
              "extrapolation", file=sys.stderr)
    print(f"wrote {len(joints)} predictions to {args.out}")
    return 0


def _cmd_assess(args) -> int:
    from ..assessment.accuracy import accuracy_text
    from ..monitoring.workflow import write_assessment
    from ..storage.model_file import load_model

    report = write_assessment(load_model(args.model), args.out)
    acc = report["accuracy"]["position_3d"]
    print(f"TCP position error over {report['evaluation_poses']} poses (base and tool "
          f"aligned): {accuracy_text(acc, digits=4)}")
    print(report["verdict"])
    print(f"wrote {args.out}/assessment.json, error_distribution.png, joint_errors.png")
    return 0


def register(sub) -> None:
    p = sub.add_parser("urdf", help="print a robot model as URDF (tool0 = flange)")
    p.add_argument("--robot", default="ur3",
                   help="ur3 (default), ur3e, ur5, ur10 or FILE.urdf[:base]:tip")
    p.add_argument("--prefix", default="", help="prefix for joint names, like the UR driver's")
    p.set_defaults(func=_cmd_urdf)
    p = sub.add_parser("calibrate", help="identify the joint-error model from a measurement CSV")
    p.add_argument("measurements", help="CSV: stamp,q1..q6,x,y,z[,qx,qy,qz,qw] (rad, m)")
    p.add_argument("--robot", default="ur3")
    p.add_argument("--order", type=int, default=2, help="Chebyshev order K (default 2)")
    p.add_argument("--out", required=True, help="model.json to write")
    p.add_argument("--sigma-joint", type=positive, default=DEFAULT_SIGMA_JOINT,
                   help=f"encoder noise, rad (default {DEFAULT_SIGMA_JOINT:g}); a start: the "
                        "fit estimates it")
    p.add_argument("--sigma-pos", type=positive, default=DEFAULT_SIGMA_POSITION,
                   help=f"instrument position noise, m (default {DEFAULT_SIGMA_POSITION:g})")
    p.add_argument("--sigma-rot", type=positive, default=DEFAULT_SIGMA_ROTATION,
                   help=f"instrument rotation noise, rad (default {DEFAULT_SIGMA_ROTATION:g})")
    p.add_argument("--compliance", action="store_true",
                   help="also identify one compliance per joint times its gravity torque")
    p.add_argument("--prior-sigma", type=non_negative, default=PRIOR_SIGMA,
                   help=f"prior sigma of every joint-error coefficient, m or rad (default "
                        f"{PRIOR_SIGMA:g}; 0: no prior)")
    p.set_defaults(func=_cmd_calibrate)
    p = sub.add_parser("predict", help="predict measurements from joints with a model")
    p.add_argument("model")
    p.add_argument("joints", help="CSV with columns q1..q6 (rad)")
    p.add_argument("--out", required=True, help="CSV to write: x,y,z[,qx,qy,qz,qw]")
    p.set_defaults(func=_cmd_predict)
    p = sub.add_parser("assess", help="accuracy over the volume, joint errors, root cause")
    p.add_argument("model")
    p.add_argument("--out", required=True, help="folder for assessment.json and plots")
    p.set_defaults(func=_cmd_assess)
