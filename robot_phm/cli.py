"""`robot-phm`: the command line of robot_phm."""

from __future__ import annotations

import argparse
import sys


def _cmd_demo(args) -> int:
    from . import demo

    demo.run()
    return 0


def _cmd_urdf(args) -> int:
    from .kinematics import load_robot
    from .kinematics.urdf import robot_to_urdf

    sys.stdout.write(robot_to_urdf(load_robot(args.robot, prefix=args.prefix)))
    return 0


def _cmd_bench(args) -> int:
    from . import bench

    getattr(bench, args.what)(robot_name=args.robot)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="robot-phm",
        description="Quick positional health assessment of robot arms (NIST method).")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demo", help="run the main job on built-in defaults")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("urdf", help="print a robot model as URDF (tool0 = flange)")
    p.add_argument("--robot", default="ur3", help="ur3 (default), ur3e, ur5, ur10")
    p.add_argument("--prefix", default="", help="prefix for joint names, like the UR driver's")
    p.set_defaults(func=_cmd_urdf)

    p = sub.add_parser("bench", help="print throughput and accuracy figures")
    p.add_argument("what", choices=["kinematics"])
    p.add_argument("--robot", default="ur3")
    p.set_defaults(func=_cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, OSError) as exc:
        print(f"robot-phm {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
