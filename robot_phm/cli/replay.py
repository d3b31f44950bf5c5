"""`robot-phm replay`: feed a recorded MCAP bag through the estimator."""

from __future__ import annotations

import sys

from ..io.config_file import config_path
from .common import HISTORY_WHERE, chebyshev_order


def _cmd_replay(args) -> int:
    import json
    from pathlib import Path

    from ..kinematics import load_robot
    from ..monitoring.replay import HealthRecording, format_check, format_record, replay_bag
    from ..storage.history import History

    if args.record and Path(args.record).resolve() == Path(args.bag).resolve():
        raise ValueError(f"--record {args.record}: that is the bag being replayed; give "
                         "another file")
    # Opened (and checked writable) before the replay, not found unwritable at its end.
    systematic = None
    if args.rig:
        from ..sensing.rig_error import rig_systematic

        systematic, message = rig_systematic(args.rig, args.target)
        print(message, file=sys.stderr if systematic is None else sys.stdout)
    history = History(args.history) if args.history else None
    recording = HealthRecording(args.record) if args.record else None
    try:
        records, counts = replay_bag(args.bag, load_robot(args.robot), robot_id=args.robot_id,
                                     history=history, min_poses=args.min_poses,
                                     order=args.order,
                                     namespace=args.namespace, recording=recording,
                                     systematic=systematic)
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
        for check in counts["checks"]:
            print(format_check(check))
        if counts["bad_inputs"]:
            print(f"bad inputs ignored: {counts['bad_inputs']}")
        if recording is not None:
            print(f"{args.record}: the inputs and the estimator's outputs, "
                  f"{recording.recorder.count} messages")
    failed = [r["history_error"] for r in records if "history_error" in r]
    for message in failed:
        print(f"robot-phm replay: error: {message}", file=sys.stderr)
    return 2 if failed else 0


def register(sub) -> None:
    p = sub.add_parser("replay", help="feed a recorded MCAP bag through the estimator")
    p.add_argument("bag")
    p.add_argument("--json", action="store_true")
    p.add_argument("--robot", default="ur3")
    p.add_argument("--robot-id", help="the arm's id (default: the one recorded in the bag)")
    p.add_argument("--history", help="also store the assessments in this history: " + HISTORY_WHERE)
    p.add_argument("--min-poses", type=int, default=20)
    p.add_argument("--order", type=chebyshev_order, default=2,
                   help="Chebyshev order K (default 2, as the estimator node), or auto: chosen "
                        "by cross-validation at the robot's baseline and kept for its history")
    p.add_argument("--rig", help="the camera's rig YAML: with the calibration calibrate-rig "
                                 "writes into it, the figures include the rig's share")
    p.add_argument("--target", default=str(config_path("charuco_target.yaml")),
                   help="target YAML (with --rig)")
    p.add_argument("--record", metavar="OUT.mcap", help="also write the inputs and what the "
                   "estimator publishes (/diagnostics, /phm/assessment, /phm/joint_health) "
                   "at their log times, for Foxglove")
    p.add_argument("--namespace", default="", help="the cell to replay from a recording of "
                                                   "several (e.g. /cell_a)")
    p.set_defaults(func=_cmd_replay)
