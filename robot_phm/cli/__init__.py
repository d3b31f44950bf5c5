"""`robot-phm`: the command line of robot_phm, one module per command group.

Each module has the commands' functions and a `register(sub)` that adds their sub-parsers;
COMMAND_GROUPS is the one table of them, in the order `robot-phm --help` lists them. Adding a
command touches its module (or a new one and this table).
"""

from __future__ import annotations

import argparse
import sys

from ..io.process import single_blas_thread
from . import (bench, compensation, demo, history, launch, model, models, opcua, plan,
               replay, stereo)

COMMAND_GROUPS = (demo, launch, replay, history, model, models, compensation, plan, opcua,
                  stereo, bench)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="robot-phm",
        description="Quick positional health assessment of robot arms (NIST method).")
    sub = parser.add_subparsers(dest="command", required=True)
    for group in COMMAND_GROUPS:
        group.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    single_blas_thread()
    try:
        return args.func(args)
    except (ValueError, OSError, RuntimeError) as exc:
        print(f"robot-phm {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
