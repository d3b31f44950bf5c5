"""`robot-phm`: the command line of robot_phm."""

from __future__ import annotations

import argparse
import sys

from .estimation.gauss_helmert import PRIOR_SIGMA
from .workflow import DEFAULT_SIGMA_JOINT, DEFAULT_SIGMA_POSITION, DEFAULT_SIGMA_ROTATION


def _positive(text: str) -> float:
    value = float(text)
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number")
    return value


def _non_negative(text: str) -> float:
    value = float(text)
    if not (value >= 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r} must be zero or a positive number")
    return value


def _at_least_one(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be a whole number >= 1")
    return value


def _cmd_demo(args) -> int:
    if args.offline:
        from . import demo

        demo.offline()
        return 0
    if args.fleet:
        from . import fleet_demo

        fleet_demo.run(out_dir=args.out, n_poses=args.poses, time_scale=args.time_scale,
                       loop_file=args.loop)
        return 0
    from . import graph_demo

    from .monitoring.replay import INPUTS

    graph_demo.run(out_dir=args.out, n_poses=args.poses, time_scale=args.time_scale,
                   record_topics=sorted(INPUTS) if args.record_inputs_only else None,
                   loop_file=args.loop, loops=args.loops)
    return 0


def _cmd_launch(args) -> int:
    from .launch import launch

    return launch(args.config, record=args.record,
                  allow_unknown_parameters=args.allow_unknown_parameters)


def _cmd_replay(args) -> int:
    import json

    from pathlib import Path

    from .kinematics import load_robot
    from .monitoring.replay import HealthRecording, format_record, replay_bag
    from .storage.history import History

    if args.record and Path(args.record).resolve() == Path(args.bag).resolve():
        raise ValueError(f"--record {args.record}: that is the bag being replayed; give "
                         "another file")
    # Opened (and checked writable) before the replay, not found unwritable at its end.
    history = History(args.history) if args.history else None
    recording = HealthRecording(args.record) if args.record else None
    try:
        records, counts = replay_bag(args.bag, load_robot(args.robot), robot_id=args.robot_id,
                                     history=history, min_poses=args.min_poses,
                                     namespace=args.namespace, recording=recording)
    finally:
        if recording is not None:
            recording.close()
    if args.json:
        print(json.dumps({"assessments": records, "inputs": counts}, indent=2))
    else:
        print(f"{args.bag}: {sum(counts['messages'].values())} messages read")
        if counts["salvaged"]:
            print(counts["salvaged"])
        for record in records:
            print("\n".join(format_record(record)))
        if counts["bad_inputs"]:
            print(f"bad inputs ignored: {counts['bad_inputs']}")
        if recording is not None:
            print(f"{args.record}: the inputs and the estimator's outputs, "
                  f"{recording.recorder.count} messages")
    failed = [r["history_error"] for r in records if "history_error" in r]
    for message in failed:
        print(f"robot-phm replay: error: {message}", file=sys.stderr)
    return 2 if failed else 0


def _cmd_history(args) -> int:
    from rich.console import Console

    from .history_view import print_arm, print_fleet
    from .storage.history import History

    history = History(args.db, create=False, writable=False)
    # Wide enough for the change column when printed to a file or pipe (no terminal width).
    console = Console(width=max(Console().width, 150))
    robots = [args.robot_id] if args.robot_id else history.robots()
    if args.fleet or len(robots) > 1:
        print_fleet(console, history, args.threshold)
    else:
        print_arm(console, history, args.robot_id, args.threshold)
    return 0


def _cmd_baseline(args) -> int:
    from .storage.history import History

    robot_id = History(args.db, create=False).set_baseline(args.id)
    print(f"baseline of {robot_id}: assessment {args.id}")
    return 0


def _cmd_db(args) -> int:
    from .storage.history import History

    if args.action == "migrate":
        history = History(args.db)          # creates the schema or brings it up to date
        print(f"{history.path}: schema version {history.schema_version()}")
        return 0
    if not (args.writer or args.reader):
        raise ValueError("db grant: give --writer ROLE --robot-id ID, or --reader ROLE")
    history = History(args.db, create=False, writable=False)
    if args.writer:
        history.grant(args.writer, robot_ids=args.robot_id)
        print(f"{args.writer} may add assessments of {', '.join(args.robot_id)}")
    if args.reader:
        history.grant(args.reader, reader=True)
        print(f"{args.reader} may read every assessment")
    return 0


def _cmd_urdf(args) -> int:
    from .kinematics import load_robot
    from .kinematics.urdf import robot_to_urdf

    sys.stdout.write(robot_to_urdf(load_robot(args.robot, prefix=args.prefix)))
    return 0


def _cmd_bench(args) -> int:
    from threadpoolctl import threadpool_limits

    from . import bench

    # Figures are per core: BLAS threads only add overhead on these small matrices, and on a
    # 2-core machine they would also make the numbers depend on what else runs.
    with threadpool_limits(limits=1):
        if args.what in ("graph", "soak"):
            from . import bench_graph

            options = {"poses": args.poses, "time_scale": args.time_scale}
            if args.what == "soak":
                options["loops"] = args.loops
            getattr(bench_graph, args.what)(robot_name=args.robot, **{
                k: v for k, v in options.items() if v is not None})
        elif args.what == "stereo":
            from . import bench_stereo

            bench_stereo.stereo(**({} if args.poses is None else {"n_poses": args.poses}))
        elif args.what == "history":
            from . import bench_history

            bench_history.history(**({} if args.total is None else {"total": args.total}))
        elif args.what == "detection":
            from . import bench_detection

            bench_detection.detection(robot_name=args.robot, repeats=args.repeats,
                                      **({} if args.baseline_loops is None else
                                         {"baseline_loops": args.baseline_loops}))
        else:
            getattr(bench, args.what)(robot_name=args.robot)
    return 0


def _plan_settings(args):
    from .io.config_file import load_yaml
    from .planning import PlanSettings, settings_from_section

    settings = PlanSettings()
    if args.config:
        settings = settings_from_section(load_yaml(args.config))
    overrides = {"n_poses": args.poses, "order": args.order, "speed_fraction": args.speed}
    from dataclasses import replace

    return replace(settings, **{k: v for k, v in overrides.items() if v is not None})


def _cmd_plan(args) -> int:
    from dataclasses import replace

    import numpy as np

    from .planning import default_cell_path, load_cell, load_loop, plan_loop, save_loop
    from .planning.collision import CollisionWorld
    from .planning.report import plot_loop, score_lines
    from .planning.scoring import loop_scores
    from .planning.segments import Singularity, verify_loop

    if args.show:
        loop = load_loop(args.show)
        cell_file = args.cell or loop.cell_path()
        if cell_file is None:
            raise ValueError(f"{args.show}: names no cell file; give --cell")
        cell = load_cell(cell_file)
        settings = _plan_settings(args)
        with CollisionWorld(cell) as world:
            problems, times = verify_loop(world, Singularity(), settings.motion(cell), loop.poses)
        scores = loop_scores(cell, loop.joints, times, np.array([p.dwell for p in loop.poses]),
                             [p.motion for p in loop.poses], int(loop.settings.get("order", 2)))
        print(f"{args.show}: {loop.robot} loop in cell {cell_file}")
        print("\n".join(score_lines(scores)))
        print(f"segments verified: {'all' if not problems else f'{len(problems)} FAILED'}")
        for problem in problems:
            print(f"  {problem}")
        if args.plot:
            plot_loop(cell, loop, args.plot)
            print(f"plot: {args.plot}")
        return 1 if problems else 0
    if not args.out:
        raise ValueError("give --out LOOP.yaml to plan, or --show LOOP.yaml to score a loop")
    cell_file = args.cell or default_cell_path(args.robot)
    if not args.cell and not cell_file.exists():
        raise ValueError(f"no default cell for {args.robot} ({cell_file}); give --cell CELL.yaml")
    cell = load_cell(cell_file)
    if cell.robot.name != args.robot and not args.cell:
        raise ValueError(f"{cell_file} is a {cell.robot.name} cell, not {args.robot}")
    if args.table_height is not None:
        cell = replace(cell, table_height=args.table_height)
    result = plan_loop(cell, _plan_settings(args), log=lambda msg: print(msg, flush=True))
    save_loop(result.loop, args.out)
    print(f"wrote {args.out}: {len(result.loop.poses)} poses")
    print("\n".join(score_lines(result.loop.scores, planning_s=result.seconds)))
    print(f"checked {result.counts['checked']} configurations for collisions and line of sight;"
          f" rejected: {result.counts['rejected']}")
    for reason in result.skipped:
        print(f"skipped {reason}")
    if args.plot:
        plot_loop(cell, result.loop, args.plot)
        print(f"plot: {args.plot}")
    return 0


def _cmd_opcua_user(args) -> int:
    import getpass

    from .servers.opcua import add_user

    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\n")
    else:
        password = getpass.getpass(f"password for {args.name}: ")
        if password != getpass.getpass("again: "):
            raise ValueError("the two passwords differ")
    add_user(args.users_file, args.name, password)
    print(f"{args.users_file}: user {args.name} added (PBKDF2-SHA256 hash, file mode 0600)")
    return 0


def _cmd_measure(args) -> int:
    import json

    from .sensing.calibration import read_grey
    from .sensing.rig import load_rig
    from .sensing.stereo import StereoPoseEstimator
    from .sensing.target import load_target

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
    from .sensing.calibration import calibrate_rig, image_pairs, read_grey
    from .sensing.rig import rig_to_dict
    from .sensing.target import load_target
    from .io.config_file import dump_yaml
    from .storage.files import write_text_atomic

    files = image_pairs(args.images)
    if not files:
        raise ValueError(f"{args.images}: no image pairs (left/ and right/ folders with the same "
                         "names, or NAME_left.png with NAME_right.png)")
    pairs = [(read_grey(left), read_grey(right)) for left, right in files]
    cal = calibrate_rig(pairs, load_target(args.target), names=[p[0].name for p in files],
                        fix_k3=not args.free_k3)
    header = (f"# Calibrated by robot-phm calibrate-rig from {len(files)} pairs in {args.images}:\n"
              f"# reprojection RMS left {cal.rms_left:.3f} px ({cal.views_left} views), right "
              f"{cal.rms_right:.3f} px ({cal.views_right}), stereo {cal.rms_stereo:.3f} px "
              f"({cal.views_stereo})\n")
    write_text_atomic(args.out, header + dump_yaml(rig_to_dict(cal.rig)))
    print(header.replace("# ", "").rstrip())
    print(f"baseline {cal.rig.baseline * 1e3:.2f} mm; focal lengths left "
          f"{cal.rig.left.focal_length:.1f} px, right {cal.rig.right.focal_length:.1f} px")
    for line in cal.skipped:
        print(f"skipped {line}")
    for line in cal.warnings():
        print(f"warning: {line}", file=sys.stderr)
    print(f"wrote {args.out}")
    return 0


def _cmd_calibrate(args) -> int:
    from threadpoolctl import threadpool_limits

    from .estimation import Measurements
    from .io.csv_io import read_measurement_csv
    from .kinematics import load_robot
    from .storage.model_file import save_model
    from .workflow import calibrate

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

    from .io.csv_io import predictions_to_csv, read_joints_csv
    from .storage.model_file import load_model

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
    from .storage.model_file import load_model
    from .workflow import write_assessment

    report = write_assessment(load_model(args.model), args.out)
    acc = report["accuracy"]["position_3d"]
    print(f"TCP position error over {report['evaluation_poses']} poses: mean "
          f"{acc['mean'] * 1e3:.4f} +- {acc['mean_sigma'] * 1e3:.4f} mm, max "
          f"{acc['max'] * 1e3:.4f} mm")
    print(report["verdict"])
    print(f"wrote {args.out}/assessment.json, error_distribution.png, joint_errors.png")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="robot-phm",
        description="Quick positional health assessment of robot arms (NIST method).")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demo", help="run the main job on built-in defaults")
    p.add_argument("--offline", action="store_true", help="the no-ROS demo of the error model")
    p.add_argument("--out", default="out", help="folder of the report, bag and history")
    p.add_argument("--loop", help="loop file (default config/ur3_loop.yaml)")
    p.add_argument("--poses", type=int, help="run only the first N poses of the loop")
    p.add_argument("--time-scale", type=float, default=2.0, help="simulated s per wall s")
    p.add_argument("--loops", type=_at_least_one, default=1,
                   help="run N loops back to back; with N > 1 the first is the baseline and the "
                        "arm wears fast (nominally 20 um of mean TCP error per loop) to show the "
                        "change and drift tests")
    p.add_argument("--fleet", action="store_true",
                   help="two simulated cells in one graph (namespaces /cell_a, /cell_b) writing "
                        "one PostgreSQL history on a throw-away local server; default loop "
                        "config/ur3_loop_short.yaml")
    p.add_argument("--record-inputs-only", action="store_true",
                   help="record only the estimator's inputs (how bags/sample_run.mcap was made)")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("launch", help="start the node graph of a launch file")
    p.add_argument("config", help="robot_phm.launch YAML, e.g. config/sim_cell_graph.yaml")
    p.add_argument("--record", metavar="DIR", help="record every topic to an MCAP bag in DIR")
    p.add_argument("--allow-unknown-parameters", action="store_true",
                   help="warn about a parameter no node declares instead of refusing the file")
    p.set_defaults(func=_cmd_launch)

    where = ("a SQLite file, or a postgresql://user@host:port/db URL (password from PGPASSWORD, "
             "PGPASSFILE / ~/.pgpass or a service file, never in the URL)")
    p = sub.add_parser("replay", help="feed a recorded MCAP bag through the estimator")
    p.add_argument("bag")
    p.add_argument("--json", action="store_true")
    p.add_argument("--robot", default="ur3")
    p.add_argument("--robot-id", help="the arm's id (default: the one recorded in the bag)")
    p.add_argument("--history", help="also store the assessments in this history: " + where)
    p.add_argument("--min-poses", type=int, default=20)
    p.add_argument("--record", metavar="OUT.mcap", help="also write the inputs and what the "
                   "estimator publishes (/diagnostics, /phm/assessment, /phm/joint_health) "
                   "at their log times, for Foxglove")
    p.add_argument("--namespace", default="", help="the cell to replay from a recording of "
                                                   "several (e.g. /cell_a)")
    p.set_defaults(func=_cmd_replay)

    p = sub.add_parser("history", help="list the assessments and trends of a history, or the "
                                       "fleet's (one line per robot)")
    p.add_argument("--db", default="out/demo/history.sqlite", help=where)
    p.add_argument("--robot-id", help="one arm's assessments (default: every robot; the fleet "
                                      "table when there are several)")
    p.add_argument("--fleet", action="store_true", help="the fleet table even for one robot")
    p.add_argument("--threshold", type=float, default=0.5e-3, help="mean error (m) for the RUL")
    p.set_defaults(func=_cmd_history)

    p = sub.add_parser("baseline", help="choose a robot's baseline assessment")
    p.add_argument("action", choices=["set"])
    p.add_argument("id", type=int)
    p.add_argument("--db", default="out/demo/history.sqlite", help=where)
    p.set_defaults(func=_cmd_baseline)

    p = sub.add_parser("db", help="set up a history: create or migrate its schema; on "
                                  "PostgreSQL, let roles write or read it")
    p.add_argument("action", choices=["migrate", "grant"])
    p.add_argument("--db", required=True, help=where)
    p.add_argument("--writer", metavar="ROLE", help="grant: a login role that may add (and read) "
                                                    "the assessments of --robot-id")
    p.add_argument("--robot-id", action="append", default=[], help="grant: a robot the writer "
                                                                   "writes (repeat for several)")
    p.add_argument("--reader", metavar="ROLE", help="grant: a login role that may read all")
    p.set_defaults(func=_cmd_db)

    p = sub.add_parser("urdf", help="print a robot model as URDF (tool0 = flange)")
    p.add_argument("--robot", default="ur3", help="ur3 (default), ur3e, ur5, ur10")
    p.add_argument("--prefix", default="", help="prefix for joint names, like the UR driver's")
    p.set_defaults(func=_cmd_urdf)

    p = sub.add_parser("calibrate", help="identify the joint-error model from a measurement CSV")
    p.add_argument("measurements", help="CSV: stamp,q1..q6,x,y,z[,qx,qy,qz,qw] (rad, m)")
    p.add_argument("--robot", default="ur3")
    p.add_argument("--order", type=int, default=2, help="Chebyshev order K (default 2)")
    p.add_argument("--out", required=True, help="model.json to write")
    p.add_argument("--sigma-joint", type=_positive, default=DEFAULT_SIGMA_JOINT,
                   help=f"encoder noise, rad (default {DEFAULT_SIGMA_JOINT:g}); a start: the "
                        "fit estimates it")
    p.add_argument("--sigma-pos", type=_positive, default=DEFAULT_SIGMA_POSITION,
                   help=f"instrument position noise, m (default {DEFAULT_SIGMA_POSITION:g})")
    p.add_argument("--sigma-rot", type=_positive, default=DEFAULT_SIGMA_ROTATION,
                   help=f"instrument rotation noise, rad (default {DEFAULT_SIGMA_ROTATION:g})")
    p.add_argument("--compliance", action="store_true",
                   help="also identify one compliance per joint times its gravity torque")
    p.add_argument("--prior-sigma", type=_non_negative, default=PRIOR_SIGMA,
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

    p = sub.add_parser("plan", help="design a fixed loop (or --show one): scores, YAML, plot")
    p.add_argument("--robot", default="ur3", help="robot of the default cell (config/ROBOT_cell.yaml)")
    p.add_argument("--cell", help="cell YAML (robot, table, obstacles, rig, target)")
    p.add_argument("--config", help="plan settings YAML (keys as in the README)")
    p.add_argument("--out", help="loop YAML to write")
    p.add_argument("--show", metavar="LOOP", help="score and verify an existing loop file")
    p.add_argument("--plot", help="PNG of the poses and paths in 3-D")
    p.add_argument("--poses", type=int, help="number of poses (default 64)")
    p.add_argument("--order", type=int, help="Chebyshev order K scored (default 2)")
    p.add_argument("--speed", type=float, help="fraction of the joint speed limits (default 0.5)")
    p.add_argument("--table-height", type=float, help="table top z in the base frame (m)")
    p.set_defaults(func=_cmd_plan)

    from .io.config_file import config_path

    p = sub.add_parser("opcua-user", help="add a user to the OPC UA server's users file")
    p.add_argument("users_file", help="robot_phm.opcua_users YAML (created if missing)")
    p.add_argument("name")
    p.add_argument("--password-stdin", action="store_true",
                   help="read the password from stdin (scripts) instead of asking twice")
    p.set_defaults(func=_cmd_opcua_user)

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
    p.add_argument("--target", default=str(config_path("charuco_target.yaml")))
    p.add_argument("--out", required=True, help="rig YAML to write")
    p.add_argument("--free-k3", action="store_true", help="also estimate k3 (default fixed at 0)")
    p.set_defaults(func=_cmd_calibrate_rig)

    p = sub.add_parser("bench", help="print throughput and accuracy figures")
    p.add_argument("what", choices=["kinematics", "estimator", "stereo", "graph", "soak",
                                    "detection", "history"])
    p.add_argument("--robot", default="ur3")
    p.add_argument("--poses", type=int, help="graph, soak: poses of the short loop (default 30); "
                                             "stereo: rendered poses (default 200)")
    p.add_argument("--time-scale", type=float,
                   help="graph, soak: simulation speed (default 1 and 4)")
    p.add_argument("--loops", type=int, help="soak: consecutive loops (default 20)")
    p.add_argument("--total", type=_at_least_one,
                   help="history: stored assessments the queries run over (default 10000)")
    p.add_argument("--repeats", type=_positive, default=1.0,
                   help="detection: factor on the Monte Carlo counts (default 1: 200 no-change "
                        "pairs, 100 per change; about 15 min)")
    p.add_argument("--baseline-loops", type=_at_least_one,
                   help="detection: loops pooled into each baseline (default 3, as the "
                        "estimator's baseline_loops)")
    p.set_defaults(func=_cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, OSError, RuntimeError) as exc:
        print(f"robot-phm {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
