"""`robot-phm history / baseline / db`: the assessment history: list it, choose a baseline, set up
a database."""

from __future__ import annotations

from .common import HISTORY_WHERE


def _cmd_history(args) -> int:
    from rich.console import Console

    from ..monitoring.history_view import print_arm, print_fleet
    from ..storage.history import History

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
    from ..storage.history import History

    robot_id = History(args.db, create=False).set_baseline(args.id)
    print(f"baseline of {robot_id}: assessment {args.id}")
    return 0


def _cmd_db(args) -> int:
    from ..storage.history import History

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


def register(sub) -> None:
    p = sub.add_parser("history", help="list the assessments and trends of a history, or the "
                                       "fleet's (one line per robot)")
    p.add_argument("--db", default="out/demo/history.sqlite", help=HISTORY_WHERE)
    p.add_argument("--robot-id", help="one arm's assessments (default: every robot; the fleet "
                                      "table when there are several)")
    p.add_argument("--fleet", action="store_true", help="the fleet table even for one robot")
    p.add_argument("--threshold", type=float, default=0.5e-3, help="mean error (m) for the RUL")
    p.set_defaults(func=_cmd_history)
    p = sub.add_parser("baseline", help="choose a robot's baseline assessment")
    p.add_argument("action", choices=["set"])
    p.add_argument("id", type=int)
    p.add_argument("--db", default="out/demo/history.sqlite", help=HISTORY_WHERE)
    p.set_defaults(func=_cmd_baseline)
    p = sub.add_parser("db", help="set up a history: create or migrate its schema; on "
                                  "PostgreSQL, let roles write or read it")
    p.add_argument("action", choices=["migrate", "grant"])
    p.add_argument("--db", required=True, help=HISTORY_WHERE)
    p.add_argument("--writer", metavar="ROLE", help="grant: a login role that may add (and read) "
                                                    "the assessments of --robot-id")
    p.add_argument("--robot-id", action="append", default=[], help="grant: a robot the writer "
                                                                   "writes (repeat for several)")
    p.add_argument("--reader", metavar="ROLE", help="grant: a login role that may read all")
    p.set_defaults(func=_cmd_db)
