"""`robot-phm model list|show|accept|activate`: which assessment's model may move the arm, and
who decided. Every assessment's model is a candidate with its checks; accepting one makes it
its robot's active model (what /phm/model carries, what compensation uses); activating an earlier
accepted one rolls back. Each decision is kept in the history with who and when."""

from __future__ import annotations

import getpass
import json

from .common import HISTORY_WHERE


def _rows(history, robot_id):
    rows = history.rows(robot_id)
    if not rows:
        raise ValueError(f"{history.path}: no assessments" + (f" of {robot_id}" if robot_id
                                                              else ""))
    return rows


def _checks(history, assessment_id: int) -> dict:
    from ..assessment.acceptance import model_checks

    record, _ = history.record(assessment_id)
    return record.get("checks") or model_checks(record)     # stored before checks existed


def _cmd_model(args) -> int:
    from ..assessment.acceptance import failed_checks
    from ..storage.history import History

    history = History(args.db, create=False, writable=args.action in ("accept", "activate"))
    if args.action == "list":
        rows = _rows(history, args.robot_id)
        for robot_id in sorted({r["robot_id"] for r in rows}):
            active = history.active(robot_id)
            accepted = {d["assessment_id"] for d in history.decisions(robot_id)
                        if d["action"] == "accept"}
            print(f"{robot_id}: active model "
                  + (f"assessment {active['assessment_id']} ({active['action']} by "
                     f"{active['decided_by']})" if active else "none (nothing compensates)"))
            for row in (r for r in rows if r["robot_id"] == robot_id):
                checks = _checks(history, row["id"])
                state = ("active" if active and active["assessment_id"] == row["id"] else
                         "accepted" if row["id"] in accepted else "candidate")
                print(f"  {row['id']:5d} {row['loop_id']:28s} {state:9s} checks "
                      f"{'passed' if checks['passed'] else 'FAILED'}")
        return 0
    if args.id is None:
        raise ValueError(f"model {args.action}: give the assessment id")
    checks = _checks(history, args.id)
    if args.action == "show":
        record, _ = history.record(args.id)
        print(json.dumps({"assessment_id": args.id, "robot_id": record["robot_id"],
                          "loop_id": record["loop_id"], "checks": checks,
                          "decisions": [d for d in history.decisions(record["robot_id"])
                                        if d["assessment_id"] == args.id]}, indent=2))
        return 0
    failed = failed_checks(checks)
    if args.action == "accept" and failed and not args.reason:
        raise ValueError(f"assessment {args.id}: checks failed: {'; '.join(failed)}; accept it "
                         "anyway only with --reason saying why")
    by = args.by or getpass.getuser()
    reason = args.reason or ("every check passed" if not failed else "")
    active = history.decide(args.id, args.action, by=by, reason=reason)
    print(f"{active['robot_id']}: active model is assessment {active['assessment_id']} "
          f"({args.action} by {by}); the estimator publishes it within its history_retry_s")
    return 0


def register(sub) -> None:
    p = sub.add_parser("model", help="the models that may move the arm: list candidates and "
                                     "their checks, show one, accept one, activate (roll back)")
    p.add_argument("action", choices=["list", "show", "accept", "activate"])
    p.add_argument("id", type=int, nargs="?", help="the assessment whose model it is")
    p.add_argument("--db", default="out/demo/history.sqlite", help=HISTORY_WHERE)
    p.add_argument("--robot-id", help="list: one arm's models")
    p.add_argument("--by", help="accept, activate: who decides (default: the login name)")
    p.add_argument("--reason", help="accept: why, required to accept a model whose checks "
                                    "failed; activate: why roll back")
    p.set_defaults(func=_cmd_model)
