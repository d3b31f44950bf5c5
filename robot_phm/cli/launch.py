"""`robot-phm launch`: start the node graph of a launch file."""

from __future__ import annotations


def _cmd_launch(args) -> int:
    from ..launch import launch

    return launch(args.config, record=args.record,
                  allow_unknown_parameters=args.allow_unknown_parameters)


def register(sub) -> None:
    p = sub.add_parser("launch", help="start the node graph of a launch file")
    p.add_argument("config", help="robot_phm.launch YAML, e.g. config/sim_cell_graph.yaml")
    p.add_argument("--record", metavar="DIR", help="record every topic to an MCAP bag in DIR")
    p.add_argument("--allow-unknown-parameters", action="store_true",
                   help="warn about a parameter no node declares instead of refusing the file")
    p.set_defaults(func=_cmd_launch)
