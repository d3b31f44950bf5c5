"""`robot-phm demo`: the end-to-end demos: the simulated cell (what `make demo` runs), offline,
the fleet."""

from __future__ import annotations

from .common import at_least_one


def _cmd_demo(args) -> int:
    if args.offline:
        from ..demos import offline

        offline.offline()
        return 0
    if args.fleet:
        from ..demos import fleet

        fleet.run(out_dir=args.out, n_poses=args.poses, time_scale=args.time_scale,
                       loop_file=args.loop)
        return 0
    from ..demos import cell
    from ..monitoring.replay import INPUTS

    import signal

    # Set explicitly: a process started with SIGINT ignored (from a background shell, or by a
    # test runner's worker) inherits that, and Ctrl-C or `kill -INT` would not stop the demo.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        result = cell.run(out_dir=args.out, n_poses=args.poses, time_scale=args.time_scale,
                          record_topics=sorted(INPUTS) if args.record_inputs_only else None,
                          loop_file=args.loop, loops=args.loops, sim_truth=args.sim_truth)
    except KeyboardInterrupt:        # before the graph was up, or after it stopped
        print("stopped (Ctrl-C); what was stored is kept in", args.out)
        return 130
    return 130 if result.get("interrupted") else 0      # 128 + SIGINT, as shells report it


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the main job on built-in defaults")
    p.add_argument("--offline", action="store_true", help="the no-ROS demo of the error model")
    p.add_argument("--out", default="out", help="folder of the report, bag and history")
    p.add_argument("--loop", help="loop file (default config/ur3_loop.yaml)")
    p.add_argument("--poses", type=int, help="run only the first N poses of the loop")
    p.add_argument("--sim-truth", help="the simulated arm's hidden truth (default "
                   "config/sim_truth.yaml; e.g. config/sim_truth_iiwa14.yaml with "
                   "--loop config/kuka_iiwa14_loop.yaml)")
    p.add_argument("--time-scale", type=float, default=2.0, help="simulated s per wall s")
    p.add_argument("--loops", type=at_least_one, default=1,
                   help="run N loops back to back; with N > 1 the first is the baseline and the "
                        "arm ages fast between loops (nominally 20 um of mean TCP error per loop) "
                        "to show the change and drift tests")
    p.add_argument("--fleet", action="store_true",
                   help="two simulated cells in one graph (namespaces /cell_a, /cell_b) writing "
                        "one PostgreSQL history on a throw-away local server; default loop "
                        "config/ur3_loop_short.yaml")
    p.add_argument("--record-inputs-only", action="store_true",
                   help="record only the estimator's inputs (how bags/sample_run.mcap was made)")
    p.set_defaults(func=_cmd_demo)
