"""`robot-phm plan`: design or verify a fixed loop."""

from __future__ import annotations


def _plan_settings(args):
    from ..io.config_file import load_yaml
    from ..planning import PlanSettings, settings_from_section

    settings = PlanSettings()
    if args.config:
        settings = settings_from_section(load_yaml(args.config))
    overrides = {"n_poses": args.poses, "order": args.order, "speed_fraction": args.speed}
    from dataclasses import replace

    return replace(settings, **{k: v for k, v in overrides.items() if v is not None})


def _cmd_plan(args) -> int:
    from dataclasses import replace

    import numpy as np

    from ..kinematics import load_robot
    from ..planning import default_cell_path, load_cell, load_loop, plan_loop, save_loop
    from ..planning.collision import CollisionWorld
    from ..planning.report import plot_loop, score_lines
    from ..planning.scoring import loop_scores
    from ..planning.segments import Singularity, verify_loop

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
    if args.check:
        return _plan_check(args)
    cell_file = args.cell or default_cell_path(args.robot)
    if not args.cell and not cell_file.exists():
        raise ValueError(f"no default cell for {args.robot} ({cell_file}); give --cell CELL.yaml")
    cell = load_cell(cell_file)
    if not args.cell and cell.robot.chain_digest != load_robot(args.robot).chain_digest:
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


def _plan_check(args) -> int:
    from ..demos.check import plan_check_of
    from ..io.config_file import config_path
    from ..planning import load_cell, load_loop, save_loop

    full_file = args.loop or config_path(f"{args.robot}_loop.yaml")
    full = load_loop(full_file)
    cell_file = args.cell or full.cell_path()
    if cell_file is None:
        raise ValueError(f"{full_file}: names no cell file; give --cell")
    noise = {} if args.sigmas is None else {"sigmas": tuple(args.sigmas)}
    plan = plan_check_of(load_cell(cell_file), full, args.budget, speed_fraction=args.speed,
                         log=lambda msg: print(msg, flush=True), **noise)
    save_loop(plan.loop, args.out)
    found = plan.detectable
    print(f"wrote {args.out}: a check loop of {len(plan.loop.poses)} of {full_file}'s "
          f"{plan.candidates} poses, {plan.robot_time_s:.1f} s of robot time (budget "
          f"{args.budget:g} s; moves, settling and dwell, the tour closed)")
    print(f"finds at 95 % (alpha {found['alpha']:g}) a change of any single cause from "
          f"{found['worst_tcp_m'] * 1e6:.1f} um mean TCP (the worst: "
          f"{plan.loop.scores['detectable_95_tcp_m']['worst_cause']}); median cause "
          f"{plan.loop.scores['detectable_95_tcp_m']['median'] * 1e6:.1f} um")
    for cause in found["causes"][:5]:
        print(f"  joint {cause['joint']} {cause['component']}: {cause['tcp_m'] * 1e6:.1f} um")
    print(f"planned in {plan.seconds:.1f} s")
    return 0


def register(sub) -> None:
    p = sub.add_parser("plan", help="design a fixed loop (or --show one): scores, YAML, plot")
    p.add_argument("--robot", default="ur3", help="robot of the default cell "
                   "(config/ROBOT_cell.yaml; a URDF: config/STEM_cell.yaml)")
    p.add_argument("--cell", help="cell YAML (robot, table, obstacles, rig, target)")
    p.add_argument("--config", help="plan settings YAML (keys as in docs/reference.md)")
    p.add_argument("--out", help="loop YAML to write")
    p.add_argument("--show", metavar="LOOP", help="score and verify an existing loop file")
    p.add_argument("--plot", help="PNG of the poses and paths in 3-D")
    p.add_argument("--poses", type=int, help="number of poses (default 64)")
    p.add_argument("--order", type=int, help="Chebyshev order K scored (default 2)")
    p.add_argument("--speed", type=float, help="fraction of the joint speed limits (default 0.5)")
    p.add_argument("--table-height", type=float, help="table top z in the base frame (m)")
    p.add_argument("--check", action="store_true", help="plan a check loop: a few of a full "
                   "loop's poses, most power to find a change within --budget")
    p.add_argument("--budget", type=float, default=60.0,
                   help="check loop: robot time in s (moves, settling, dwell; default 60)")
    p.add_argument("--loop", help="check loop: the full loop it draws from "
                   "(default config/ROBOT_loop.yaml)")
    p.add_argument("--sigmas", type=float, nargs=3,
                   metavar=("JOINT_RAD", "POSITION_M", "ROTATION_RAD"),
                   help="check loop: the noise per pose of your cell's windows (default the "
                        "simulated chain's, 4.9e-6 rad, 0.75e-6 m, 1.1e-5 rad)")
    p.set_defaults(func=_cmd_plan)
