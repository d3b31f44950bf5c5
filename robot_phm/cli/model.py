"""`robot-phm urdf / calibrate / predict / assess`: the offline model jobs: calibrate from
readings, predict, assess, print the URDF."""

from __future__ import annotations

import argparse
import sys

from ..estimation import DEFAULT_SIGMA_JOINT, DEFAULT_SIGMA_POSITION, DEFAULT_SIGMA_ROTATION
from ..estimation import PRIOR_SIGMA
from .common import chebyshev_order, non_negative, positive


def _cmd_urdf(args) -> int:
    from ..kinematics import load_robot
    from ..kinematics.urdf import robot_to_urdf

    sys.stdout.write(robot_to_urdf(load_robot(args.robot, prefix=args.prefix)))
    return 0


def _fraction(text: str) -> float:
    value = float(text)
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"--holdout {text!r}: a fraction between 0 and 1")
    return value


def _print_selection(selection: dict) -> None:
    print(f"model chosen by {selection['rule']}:")
    print(f"  {'candidate':24s} {'parameters':>10s} {'CV RMS (mm)':>12s}")
    for row in selection["candidates"]:
        score = ("not fitted: " + row["reason"] if row["cv_rms_m"] is None
                 else f"{row['cv_rms_m'] * 1e3:12.4f}")
        mark = "  <- chosen" if row.get("chosen") else ""
        print(f"  {row['label']:24s} {row.get('parameters', ''):>10} {score}{mark}")


def _variance_line(group: str, vc: dict, given: tuple[float, str], chi2_per_dof: float) -> str:
    sigma, unit = given
    if vc["estimated"]:
        how = "estimated from the residuals"
    else:
        how = f"kept as given: {vc.get('kept_because') or 'not estimated'}"
        if chi2_per_dof > 1.5:
            # The misfit is then carried by the estimated groups alone: say what that changes.
            how += (f"; chi2/dof {chi2_per_dof:.1f} says the readings are noisier than given "
                    "overall and the other groups' factors carry all of it, so the share that "
                    "is this group's is not known")
    spread = "" if vc["factor_sd"] is None else f" +- {sigma * vc['factor_sd']:.2g}"
    return (f"sigma {group}: {sigma * vc['factor']:.3g} {unit}{spread} ({vc['factor']:.2f} x "
            f"given; {how}; redundancy {vc['redundancy']:.0f})")


def _cmd_calibrate(args) -> int:
    from dataclasses import replace

    import numpy as np
    from threadpoolctl import threadpool_limits

    from ..assessment.validation import validate, validation_lines
    from ..estimation import Measurements
    from ..assessment.thermal import conditions_text
    from ..io.csv_io import read_conditions_csv, read_measurement_csv
    from ..kinematics import load_robot
    from ..model.extrapolation import describe_outside
    from ..monitoring.workflow import calibrate
    from ..storage.model_file import save_model

    robot = load_robot(args.robot)
    stamps, joints, measured = read_measurement_csv(args.measurements, robot=robot)
    temperatures, ambient = read_conditions_csv(args.measurements, robot.n_joints)
    six_d = measured.ndim == 3
    print(f"{args.measurements}: {len(joints)} {'6-D poses' if six_d else '3-D points'}"
          f"; given sigmas: joint {args.sigma_joint:g} rad, position {args.sigma_pos:g} m"
          + (f", rotation {args.sigma_rot:g} rad" if six_d else ""))
    meas = Measurements.isotropic(joints, measured, sigma_joint=args.sigma_joint,
                                  sigma_position=args.sigma_pos,
                                  sigma_rotation=args.sigma_rot if six_d else None,
                                  stamps=stamps)
    meas = replace(meas, temperatures=temperatures, ambient=ambient)
    held_out = None
    if args.holdout:
        rng = np.random.default_rng(0)
        held_out = np.zeros(len(meas), bool)
        held_out[rng.choice(len(meas), int(round(args.holdout * len(meas))), replace=False)] = True
        if held_out.sum() < 4 or (~held_out).sum() < 4:
            raise ValueError(f"--holdout {args.holdout:g} of {len(meas)} poses leaves fewer "
                             "than 4 on a side")
        print(f"held out {int(held_out.sum())} poses for validation; calibrating on "
              f"{int((~held_out).sum())}")
        meas = meas.subset(~held_out)
    # One BLAS thread, as the bench: these matrices are small, threads only add overhead.
    with threadpool_limits(limits=1):
        stored, result, summary = calibrate(robot, meas, args.order, compliance=args.compliance,
                                            prior_sigma=args.prior_sigma or None)
    save_model(args.out, stored)
    if summary["order_selection"]:
        _print_selection(summary["order_selection"])
    status = ("converged" if result.success else summary["status"])
    print(f"status: {status}: {summary['message']} ({summary['iterations']} Gauss-Newton "
          f"iterations over {summary['rounds']} fit(s) of the robust and variance reweighting)")
    given = {"joints": (args.sigma_joint, "rad"), "positions": (args.sigma_pos, "m"),
             "rotations": (args.sigma_rot, "rad")}
    for group, vc in summary["variance_factors"].items():
        print(_variance_line(group, vc, given[group], summary["chi2_per_dof"]))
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
        weak = list(summary["weakly_constrained"])
        print(f"weakly constrained, held by the prior: {len(weak)} parameter(s): "
              f"{', '.join(weak[:8])}{', ...' if len(weak) > 8 else ''}")
    print(f"gross outliers excluded: {len(summary['outliers'])}; poses downweighted by the "
          f"robust loss: {summary['downweighted_poses']}")
    for reason in summary["outliers"].values():
        print(f"  {reason}")
    print(f"prediction RMS at the measured poses: before {summary['prediction_rms_before_m'] * 1e3:.4f}"
          f" mm (nominal arm, camera and target transforms fitted on these poses), after "
          f"{summary['prediction_rms_after_m'] * 1e3:.4f} mm (the model, on its own poses)")
    ranges = np.degrees(np.array(summary["validity_range_rad"]))
    print("valid over the joint range the data span (+1 %; beyond it each error function is "
          "held at its edge and the uncertainty grows): "
          + ", ".join(f"j{j + 1} {lo:.0f}..{hi:.0f}" for j, (lo, hi) in enumerate(ranges))
          + " deg")
    if summary["conditions"]:
        print(f"conditions: {conditions_text(summary['conditions'])}; each pose moved to the "
              "loop's mean temperature (the material's thermal sensitivity) before the fit")
    for warning in summary["warnings"]:
        print(f"warning: {warning}")
    print(f"wrote {args.out}")
    if held_out is not None:
        report = validate(stored, joints[held_out], measured[held_out])
        print("validation on the held-out poses:")
        for line in validation_lines(report) + describe_outside(report["joints_outside"]):
            print(f"  {line}")
    return 0 if result.success else 1


def _alpha(text: str) -> float:
    value = float(text)
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"--alpha {text!r}: a false-alarm rate between 0 and 1")
    return value


def _cmd_compare(args) -> int:
    import numpy as np

    from ..assessment.change import Fit, change_test, verdict
    from ..assessment.thermal import conditions_text, stored_fit_at
    from ..io.csv_io import read_joints_csv
    from ..model import ParameterLayout
    from ..model.gauge import generic_poses
    from ..monitoring.workflow import evaluation_joints
    from ..storage.model_file import load_model

    before, after = load_model(args.baseline), load_model(args.new)
    robot = before.model.robot
    if after.model.robot.chain_digest != robot.chain_digest:
        raise ValueError(f"{args.new} is a model of another arm ({after.model.robot.name}) than "
                         f"{args.baseline} ({robot.name}): nothing to compare")
    if after.model.layout.n_parameters != before.model.layout.n_parameters:
        raise ValueError(f"{args.new} has {after.model.layout.n_parameters} parameters, "
                         f"{args.baseline} {before.model.layout.n_parameters}: fit both with one "
                         "--order (and --compliance or not)")
    if before.kind != "pose" or after.kind != "pose":
        raise ValueError("compare tests 6-D models (camera_from_target poses); a 3-D point "
                         "model's rotation is not measured")
    lower = np.maximum(before.model.layout.joint_lower, after.model.layout.joint_lower)
    upper = np.minimum(before.model.layout.joint_upper, after.model.layout.joint_upper)
    if np.any(lower >= upper):
        j = int(np.argmax(lower >= upper))
        raise ValueError(f"the two models share no range of joint {j + 1}: nothing to compare")
    if args.joints:
        q = read_joints_csv(args.joints, robot=robot)
        outside = np.any((q < lower - 1e-9) | (q > upper + 1e-9), axis=1)
        if outside.any():
            raise ValueError(f"{args.joints}: {int(outside.sum())} of {len(q)} poses lie beyond "
                             "the joint range both models share")
    else:
        q = generic_poses(robot, ParameterLayout.from_range(0, lower, upper), 64)
    base = Fit.of(before.model, before.covariance, before.fit)
    new = Fit.of(after.model, after.covariance, after.fit)
    c_b, c_a = before.fit.get("conditions"), after.fit.get("conditions")
    out: dict = {"baseline": str(args.baseline), "new": str(args.new), "poses": len(q),
                 "conditions": {"baseline": c_b, "new": c_a}, "thermal": None}
    print(f"baseline {args.baseline}: {conditions_text(c_b)}")
    print(f"new      {args.new}: {conditions_text(c_a)}")
    if c_b and c_a and not args.as_measured:
        base, out["thermal"] = stored_fit_at(base, before.fit, c_a["joint_temperature_c"],
                                             evaluation_joints(before.model))
        print(f"like with like: the baseline moved to the new loop's temperatures (the "
              f"sensitivity from {out['thermal']['sensitivity']}): the thermal part is "
              f"{out['thermal']['tcp_m'] * 1e6:.1f} um mean TCP change, left out of the test "
              "(its uncertainty carried)")
    elif args.as_measured or c_b or c_a:
        print("compared as measured" + (" (--as-measured)" if args.as_measured else
                                         ": only one of the two recorded its temperatures"))
    test = change_test(base, new, q, sigma_position=args.sigma_pos,
                       sigma_rotation=args.sigma_rot, alpha=args.alpha)
    v = verdict(test, practical_m=args.practical)
    arm = test["arm"]
    print(f"{v['level']}: {v['message']}")
    print(f"arm: chi2 {arm['statistic']:.1f} / {arm['dof']} dof, p = {arm['p_value']:.3g}, "
          f"change {arm['size_rms_m'] * 1e6:.1f} um RMS (95 % {arm['size_rms_95_m'][0] * 1e6:.1f}"
          f"-{arm['size_rms_95_m'][1] * 1e6:.1f}) at {len(q)} poses")
    for c in test["causes"][:3]:
        print(f"  joint {c['joint']} {c['component']}: chi2 {c['statistic']:.1f}, "
              f"p = {c['p_value']:.2g}")
    out.update({"verdict": v, "test": test})
    if args.json:
        from ..storage.files import write_json_atomic

        write_json_atomic(args.json, out)
        print(f"wrote {args.json}")
    return 1 if v["level"] == "WARN" else 0


def _cmd_validate(args) -> int:
    import json

    from ..assessment.validation import validate, validation_lines
    from ..io.csv_io import read_measurement_csv
    from ..model.extrapolation import describe_outside
    from ..storage.files import write_json_atomic
    from ..storage.model_file import load_model

    stored = load_model(args.model)
    _, joints, measured = read_measurement_csv(args.measurements, robot=stored.model.robot)
    report = validate(stored, joints, measured, registration=args.register)
    print(f"{args.measurements} against {args.model}:")
    for line in validation_lines(report) + describe_outside(report["joints_outside"]):
        print(line)
    if args.out:
        write_json_atomic(args.out, report)
        print(f"wrote {args.out}")
    if report["worse_than_nominal"]:
        print(f"FAIL: the model predicts worse than the nominal arm "
              f"({report['model']['all']['rms_m'] * 1e3:.4f} against "
              f"{report['nominal']['all']['rms_m'] * 1e3:.4f} mm RMS): do not use it",
              file=sys.stderr)
        return 1
    print(json.dumps({"verdict": "model better than nominal"}))
    return 0


def _cmd_predict(args) -> int:
    from ..assessment.health import extrapolation_lines
    from ..io.csv_io import predictions_to_csv, read_joints_csv
    from ..storage.model_file import load_model

    stored = load_model(args.model)
    model = stored.model
    joints = read_joints_csv(args.joints, robot=model.robot)
    predicted = model.camera_from_target(joints)
    predictions_to_csv(args.out, predicted if stored.kind == "pose" else predicted[:, :3, 3])
    for line in extrapolation_lines(model, joints):
        print(line, file=sys.stderr)
    print(f"wrote {len(joints)} predictions to {args.out}")
    return 0


def _cmd_assess(args) -> int:
    from ..assessment.accuracy import accuracy_text
    from ..model.extrapolation import describe_outside
    from ..monitoring.workflow import write_assessment
    from ..storage.model_file import load_model

    report = write_assessment(load_model(args.model), args.out)
    acc = report["accuracy"]["position_3d"]
    print(f"TCP position error over {report['evaluation_poses']} poses (base and tool "
          f"aligned): {accuracy_text(acc, digits=4)}")
    print(report["verdict"])
    whole = report["extrapolation"]["working_volume"]
    extra = whole.get("extra_sigma_3d_m")
    print(f"these figures cover the model's joint range; {whole['share_outside'] * 100:.0f} % of "
          "the arm's joint space lies beyond it (extrapolated: error functions held at the edge"
          + (f", extra uncertainty {extra['mean'] * 1e3:.4f} mm mean, {extra['max'] * 1e3:.4f} "
             "mm max" if extra else "") + ")")
    for line in describe_outside(whole["joints"]):
        print(f"  {line}")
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
    p.add_argument("--order", type=chebyshev_order, default="auto",
                   help="Chebyshev order K, or auto (default): the order and the prior's "
                        "strength chosen by prediction on poses left out (5-fold)")
    p.add_argument("--holdout", type=_fraction, metavar="FRACTION",
                   help="hold out this share of the poses (seeded) and validate on them")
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
                   help=f"with a fixed --order: prior sigma of every joint-error coefficient, "
                        f"m or rad (default {PRIOR_SIGMA:g}; 0: no prior)")
    p.set_defaults(func=_cmd_calibrate)
    p = sub.add_parser("compare", help="has the arm changed between two stored models? "
                                       "(like with like in temperature; exit 1 on a change)")
    p.add_argument("baseline", help="model.json of the baseline")
    p.add_argument("new", help="model.json to compare with it")
    p.add_argument("--joints", help="CSV with q1..qn: the poses to compare at (default 64 "
                                    "spread over the range both models share)")
    p.add_argument("--sigma-pos", type=positive, default=2e-5,
                   help="per-pose position noise, m, weighing positions against rotations "
                        "(default 2e-5; the test's covariance is the models')")
    p.add_argument("--sigma-rot", type=positive, default=2.5e-4,
                   help="per-pose rotation noise, rad (default 2.5e-4)")
    p.add_argument("--alpha", type=_alpha, default=0.01,
                   help="false-alarm rate of the test (default 0.01)")
    p.add_argument("--practical", type=non_negative, default=10e-6,
                   help="an arm change below this RMS size (m) is not reported (default 1e-5)")
    p.add_argument("--as-measured", action="store_true",
                   help="compare without the thermal model even when both recorded "
                        "temperatures")
    p.add_argument("--json", help="compare.json to write (the test and its verdict)")
    p.set_defaults(func=_cmd_compare)
    p = sub.add_parser("validate", help="test a model on another session's measurements "
                                        "against the nominal arm (exit 1 when worse)")
    p.add_argument("model")
    p.add_argument("measurements", help="CSV as calibrate reads it: stamp,q1..qn,x,y,z[,quat]")
    p.add_argument("--register", choices=["base", "base+tool"], default="base",
                   help="what is fitted again for this session: its base (default), or its "
                        "base and the target point on the flange")
    p.add_argument("--out", help="validation.json to write")
    p.set_defaults(func=_cmd_validate)
    p = sub.add_parser("predict", help="predict measurements from joints with a model")
    p.add_argument("model")
    p.add_argument("joints", help="CSV with columns q1..q6 (rad)")
    p.add_argument("--out", required=True, help="CSV to write: x,y,z[,qx,qy,qz,qw]")
    p.set_defaults(func=_cmd_predict)
    p = sub.add_parser("assess", help="accuracy over the volume, joint errors, root cause")
    p.add_argument("model")
    p.add_argument("--out", required=True, help="folder for assessment.json and plots")
    p.set_defaults(func=_cmd_assess)
