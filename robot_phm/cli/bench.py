"""`robot-phm bench`: print throughput and accuracy figures."""

from __future__ import annotations

from .common import at_least_one, positive


def _cmd_bench(args) -> int:
    from threadpoolctl import threadpool_limits

    # Figures are per core: BLAS threads only add overhead on these small matrices, and on a
    # 2-core machine they would also make the numbers depend on what else runs.
    with threadpool_limits(limits=1):
        if args.robot is None and args.what != "generalization":
            args.robot = "ur3"
        if args.what in ("graph", "soak"):
            from ..bench import graph

            options = {"poses": args.poses, "time_scale": args.time_scale}
            if args.what == "soak":
                options["loops"] = args.loops
            getattr(graph, args.what)(robot_name=args.robot, **{
                k: v for k, v in options.items() if v is not None})
        elif args.what == "stereo" and args.user_rig:
            from ..bench.user_rig import user_rig

            user_rig(calibrations=args.fits if args.fits != 200 else 6)
        elif args.what == "stereo":
            from ..bench.stereo import stereo

            stereo(**({} if args.poses is None else {"n_poses": args.poses}))
        elif args.what == "history":
            from ..bench.history import history

            history(**({} if args.total is None else {"total": args.total}))
        elif args.what == "detection":
            from ..bench.detection import chain_detection, detection

            options = {} if args.baseline_loops is None else {
                "baseline_loops": args.baseline_loops}
            if args.noise == "chain":
                chain_detection(repeats=args.repeats, **options)
            else:
                detection(robot_name=args.robot, repeats=args.repeats, **options)
        elif args.what == "coverage":
            from ..bench.coverage import coverage

            coverage(fits=args.fits, pairs=args.pairs, chain_loops=args.chain)
        elif args.what == "residuals":
            from ..bench.residuals import residuals

            if not args.bag:
                raise SystemExit("robot-phm bench residuals: needs --bag, a recording of the "
                                 "simulated cell with every topic (robot-phm demo)")
            residuals(args.bag, truth_file=args.truth)
        elif args.what == "compensation":
            from ..bench.compensation import compensation

            compensation(**({} if args.fits == 200 else {"fits": args.fits}),
                         cell=args.chain > 0)
        elif args.what == "generalization":
            from ..bench.generalization import generalization

            generalization(**({} if args.robot is None else {"robot_names": (args.robot,)}),
                           **({} if args.poses is None else {"sizes": (args.poses,)}))
        elif args.what == "check":
            from ..bench.check import check_bench

            check_bench(budget_s=args.budget, repeats=args.repeats)
        elif args.what == "thermal":
            from ..bench.thermal import thermal_bench

            thermal_bench(days=max(int(round(8 * args.repeats)), 1),
                          wear_days=max(int(round(20 * args.repeats)), 1))
        elif args.what == "kinematics":
            from ..bench.kinematics import kinematics

            kinematics(robot_name=args.robot)
        else:
            from ..bench.estimator import estimator

            estimator(robot_name=args.robot)
    return 0


def register(sub) -> None:
    p = sub.add_parser("bench", help="print throughput and accuracy figures")
    p.add_argument("what", choices=["kinematics", "estimator", "stereo", "graph", "soak",
                                    "detection", "history", "coverage", "residuals",
                                    "compensation", "generalization", "check", "thermal"])
    p.add_argument("--robot", help="ur3 (default), another shorthand or FILE.urdf; "
                                   "generalization: the KR6 and the UR3 unless given")
    p.add_argument("--poses", type=int, help="graph, soak: poses of the short loop (default 30); "
                                             "stereo: rendered poses (default 200)")
    p.add_argument("--time-scale", type=float,
                   help="graph, soak: simulation speed (default 1 and 4)")
    p.add_argument("--loops", type=int, help="soak: consecutive loops (default 20)")
    p.add_argument("--total", type=at_least_one,
                   help="history: stored assessments the queries run over (default 10000)")
    p.add_argument("--repeats", type=positive, default=1.0,
                   help="detection: factor on the Monte Carlo counts (default 1: 200 no-change "
                        "pairs, 100 per change; about 15 min); thermal: on the 8 plant days "
                        "without wear and 20 with (about 3.5 min)")
    p.add_argument("--baseline-loops", type=at_least_one,
                   help="detection: loops pooled into each baseline (default 3, as the "
                        "estimator's baseline_loops)")
    p.add_argument("--fits", type=at_least_one, default=200,
                   help="coverage: synthetic loops per noise setting (default 200); stereo "
                        "--user-rig: calibrations per setup (default 6); compensation: fits "
                        "(default 5)")
    p.add_argument("--user-rig", action="store_true",
                   help="stereo: the rig as a user calibrates it (calibrate-rig from rendered "
                        "views) against the perfect one, at the loop and through the estimator")
    p.add_argument("--pairs", type=at_least_one, default=100,
                   help="coverage: change-test pairs per noise setting (default 100)")
    p.add_argument("--chain", type=int, default=0, metavar="LOOPS",
                   help="coverage: also LOOPS loops through the full simulated chain (e.g. 10); "
                        "compensation: any LOOPS > 0 adds the simulated cell run compensated")
    p.add_argument("--noise", choices=["stand-in", "chain"], default="stand-in",
                   help="detection: the stand-in noise (20 um / 50\" per pose, default) or the "
                        "chain's (the sample run's windows times its fit's factors)")
    p.add_argument("--budget", type=positive, default=60.0,
                   help="check: the check loop's robot time in s (default 60)")
    p.add_argument("--bag", help="residuals: a recording of the simulated cell with every topic")
    p.add_argument("--truth", help="residuals: the sim truth the recording was made with "
                                   "(default config/sim_truth.yaml; `robot-phm demo --loops N` "
                                   "writes the one that ages between loops to "
                                   "OUT/demo/sim_truth.yaml)")
    p.set_defaults(func=_cmd_bench)
