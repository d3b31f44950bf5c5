"""`robot-phm compensate / export-kinematics`: the remedy: joint commands that make the identified
arm reach its targets, and the model's constant part for ur_description and URDF readers."""

from __future__ import annotations

import sys


def _check_robot(stored, robot: str | None) -> None:
    if robot is None:
        return
    from ..kinematics import load_robot

    arm = load_robot(robot)
    fitted = stored.model.robot
    if arm.name != fitted.name:
        raise ValueError(f"the model is of a {fitted.name}, not a {arm.name} (--robot): it "
                         "cannot compensate another arm")
    if arm.chain_digest != fitted.chain_digest:
        raise ValueError(f"the model is of another {fitted.name} chain (digest "
                         f"{fitted.chain_digest}, --robot {robot}'s {arm.chain_digest}): it "
                         "cannot compensate another arm")


def _check_model(stored, accept_reason: str | None) -> None:
    """Refuse a model whose checks failed (assessment.acceptance: its fit's), unless the user
    says why it is used anyway; a model that states no fit (written by hand) is refused too."""
    from ..assessment.acceptance import model_checks

    if not stored.fit:
        failed = ["fit: the model states no fit (status, chi2/dof): it was not checked"]
    else:
        # the fit's own checks; a file has no change test to read (that is the history's)
        failed = [f"{c['name']}: {c['detail']}"
                  for c in model_checks({"fit": stored.fit})["checks"]
                  if not c["ok"] and c["name"] not in ("rig unchanged", "no change warning")]
    if failed and not accept_reason:
        raise ValueError("the model's checks failed: " + "; ".join(failed) + "; it moves no arm "
                         "unless --accept-failed-checks REASON says why")
    for line in failed:
        print(f"warning: check failed ({line}); used because: {accept_reason}", file=sys.stderr)


def _cmd_compensate(args) -> int:
    import time

    import numpy as np
    from threadpoolctl import threadpool_limits

    from ..assessment.compensation import compensate
    from ..assessment.health import extrapolation_lines
    from ..kinematics import forward
    from ..io.csv_io import compensation_to_csv, read_targets_csv
    from ..kinematics.se3 import invert, pose_from_xyz_quat
    from ..storage.model_file import load_model

    stored = load_model(args.model)
    _check_robot(stored, args.robot)
    _check_model(stored, args.accept_failed_checks)
    model = stored.model
    kind, targets, lines = read_targets_csv(args.targets, robot=model.robot)
    if args.near is not None and len(args.near) != model.robot.n_joints:
        raise ValueError(f"--near: {len(args.near)} joints, the {model.robot.name} has "
                         f"{model.robot.n_joints}")
    started = time.perf_counter()
    with threadpool_limits(limits=1):
        if kind == "joints":
            result = compensate(model, forward(model.robot, targets), nominal=targets,
                                covariance=stored.total_covariance,
                                allow_extrapolation=args.allow_extrapolation)
        else:
            if args.tool is not None:        # TCP targets: the flange pose that puts it there
                tool = pose_from_xyz_quat(np.array(args.tool[:3]), np.array(args.tool[3:]))
                targets = targets @ invert(tool)
            result = compensate(model, targets, near=args.near,
                                covariance=stored.total_covariance,
                                allow_extrapolation=args.allow_extrapolation)
    seconds = time.perf_counter() - started
    compensation_to_csv(args.out, lines, result)
    commands = result.joints[np.all(np.isfinite(result.joints), axis=1)]
    for line in extrapolation_lines(model, commands):
        print(line, file=sys.stderr)
    ok = result.ok
    print(f"{args.targets}: {len(lines)} {kind} targets compensated in {seconds:.2f} s; "
          f"{int(ok.sum())} ok")
    if ok.any():
        change = np.abs(result.joints[ok] - result.nominal[ok]).max(axis=1)
        print(f"joint corrections up to {np.degrees(change.max()) * 3600:.0f}\" (median "
              f"{np.degrees(np.median(change)) * 3600:.0f}\"); the model's uncertainty at the "
              f"commands {np.nanmean(result.uncertainty_m[ok]) * 1e6:.1f} um mean (1 sd)")
    bad = [(line, s) for line, s in zip(lines, result.status) if s != "ok"]
    for line, status in bad[:10]:
        print(f"{args.targets}:{line}: {status}", file=sys.stderr)
    if len(bad) > 10:
        print(f"... and {len(bad) - 10} more rows that are not ok (see {args.out})",
              file=sys.stderr)
    print(f"wrote {args.out}")
    return 1 if bad else 0


def _cmd_export(args) -> int:
    from ..assessment.compensation import compensation_figures
    from ..assessment.export import model_urdf, ur_description_calibration
    from ..io.config_file import dump_yaml
    from ..monitoring.workflow import evaluation_joints
    from ..storage.files import write_text_atomic
    from ..storage.model_file import load_model

    stored = load_model(args.model)
    _check_robot(stored, args.robot)
    _check_model(stored, args.accept_failed_checks)
    if args.format == "ur_description":
        text = ("# The constant part of a robot_phm model, as ur_calibration writes a robot's "
                "calibration\n# (ur_description's kinematics_params); the angle-dependent part "
                "is applied by `robot-phm compensate`.\n"
                + dump_yaml(ur_description_calibration(stored.model)))
    else:
        text = model_urdf(stored.model)
    write_text_atomic(args.out, text)
    figures = compensation_figures(stored, evaluation_joints(stored.model))
    print(f"expected TCP position error over the fitted volume (under the model's posterior, "
          f"base and tool aligned): {figures['before_m'] * 1e3:.3f} mm mean, "
          f"{figures['before_max_m'] * 1e3:.3f} mm max not compensated")
    print(f"with this file's constant part: {figures['constant_m'] * 1e3:.3f} mm mean "
          f"({100 * figures['constant_removes']:.0f} % removed); with the angle-dependent "
          f"compensation as well (robot-phm compensate): {figures['full_m'] * 1e3:.3f} mm mean")
    print(f"wrote {args.out}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("compensate", help="joint commands that make the identified arm reach "
                                          "the targets")
    p.add_argument("model")
    p.add_argument("targets", help="CSV: q1..q6 (where the nominal arm would be, rad) or "
                                   "x,y,z,qx,qy,qz,qw (flange, or TCP with --tool, in the base "
                                   "frame, m)")
    p.add_argument("--out", required=True, help="CSV to write: the commands per row")
    p.add_argument("--robot", help="refuse a model of another robot")
    p.add_argument("--tool", type=float, nargs=7, metavar=("X", "Y", "Z", "QX", "QY", "QZ", "QW"),
                   help="flange_from_tcp (m, quaternion xyzw): pose targets are TCP poses")
    p.add_argument("--near", type=float, nargs="+", metavar="Q",
                   help="pose targets: the inverse kinematics branch nearest these joints (rad, "
                        "one per joint; default the middle of the fitted ranges)")
    p.add_argument("--allow-extrapolation", action="store_true",
                   help="accept commands outside the model's fitted joint ranges (flagged)")
    p.add_argument("--accept-failed-checks", metavar="REASON",
                   help="use a model whose checks failed (not converged, chi2/dof or a sigma "
                        "factor beyond its limit, not identifiable), saying why")
    p.set_defaults(func=_cmd_compensate)
    p = sub.add_parser("export-kinematics", help="the model's constant part as ur_description's "
                                                 "calibration file or a URDF")
    p.add_argument("model")
    p.add_argument("--format", choices=["ur_description", "urdf"], default="ur_description")
    p.add_argument("--out", required=True)
    p.add_argument("--robot", help="refuse a model of another robot")
    p.add_argument("--accept-failed-checks", metavar="REASON",
                   help="export a model whose checks failed, saying why")
    p.set_defaults(func=_cmd_export)
