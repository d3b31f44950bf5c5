"""Feed a recorded run (MCAP) through the health monitor as fast as it goes; print the result.

With a HealthRecording the replay also writes what the live graph would have published: the
inputs as read, the estimator's /diagnostics once a second of the recording's time and, after
each assessment, /phm/assessment and /phm/joint_health, all at their log times (so a bag of the
inputs alone fills every panel of the Foxglove layout).
"""

from __future__ import annotations

import json

import numpy as np

from ..assessment.accuracy import accuracy_text
from ..assessment.thermal import conditions_text
from ..io import topics
from ..io.bag import (BagError, BagReport, McapRecorder, diagnostic_array, float64_array,
                      read_messages, string_message)
from ..io.messages import covariance_of, joint_order, pose_to_matrix, stamp_to_seconds
from ..kinematics import RobotModel
from .assess import assess_loop, check_loop, describe_change
from .diagnostics import HealthThresholds, describe_check, health_statuses, joint_figures
from .monitor import HealthMonitor

INPUT_TYPES = {topics.JOINT_STATES: "sensor_msgs/msg/JointState",
               topics.TARGET_POSE: "geometry_msgs/msg/PoseWithCovarianceStamped",
               topics.STATIC_WINDOW: "std_msgs/msg/String", topics.LOOP_STATUS: "std_msgs/msg/String",
               topics.JOINT_CONDITIONS: "std_msgs/msg/String"}
INPUTS = set(INPUT_TYPES)


class HealthRecording:
    """Write a replay's inputs and the estimator's outputs to an MCAP file at their log times.

    The statuses are those the estimator node publishes (monitoring.diagnostics), named as a
    node `health_estimator` in the replayed cell's namespace; the period is the node's (1 s).
    """

    PERIOD_NS = 1_000_000_000

    def __init__(self, path, *, limits: HealthThresholds = HealthThresholds(),
                 threshold_m: float = 0.5e-3):
        self.path, self.limits, self.threshold = path, limits, threshold_m
        self.recorder = McapRecorder(path)
        self.namespace, self.node = "", "health_estimator"
        self.record, self.trend = None, None
        self.next_ns: int | None = None
        self.joint_seen = self.camera_seen = None      # log times (s) of the latest inputs
        self.clock = None                              # the latest joint stamp (the cell's clock)

    def start(self, namespace: str) -> None:
        self.namespace = namespace
        self.node = f"{namespace.strip('/')}/health_estimator" if namespace else "health_estimator"

    def input(self, bag_topic: str, topic: str, typename: str, msg, data: bytes,
              log_time_ns: int) -> None:
        """Copy an input message as it was recorded (its CDR bytes)."""
        self.recorder.write(bag_topic, typename, data, log_time_ns)
        if topic == topics.JOINT_STATES:
            self.joint_seen, self.clock = log_time_ns * 1e-9, stamp_to_seconds(msg.header.stamp)
        elif topic == topics.TARGET_POSE:
            self.camera_seen = log_time_ns * 1e-9

    def tick(self, monitor: HealthMonitor, log_time_ns: int, hardware_id: str) -> None:
        """Write /diagnostics for every period that has passed by log_time_ns."""
        if self.next_ns is None:
            self.next_ns = log_time_ns
        while log_time_ns >= self.next_ns:
            self._diagnostics(monitor, self.next_ns, hardware_id)
            self.next_ns += self.PERIOD_NS

    def _diagnostics(self, monitor: HealthMonitor, at_ns: int, hardware_id: str) -> None:
        now = at_ns * 1e-9
        inputs = {"joint_age_s": None if self.joint_seen is None else now - self.joint_seen,
                  "camera_age_s": None if self.camera_seen is None else now - self.camera_seen,
                  **monitor.loop_inputs()}
        statuses = health_statuses(self.record, self.trend, dict(monitor.counts), inputs,
                                   self.limits, dict(monitor.notes))
        rows = [(f"{self.node}: {name}", level, message, hardware_id, values)
                for name, level, message, values in statuses]
        stamp = self.clock if self.clock is not None else now
        self.recorder.write_message(topics.DIAGNOSTICS, diagnostic_array(stamp, rows), at_ns)

    def assessment(self, record: dict, log_time_ns: int, history=None) -> None:
        self.record = record
        if history is not None and "assessment_id" in record:
            self.trend = history.trend(record["robot_id"], threshold=self.threshold)
        self.recorder.write_message(self.namespace + topics.ASSESSMENT,
                                    string_message(json.dumps(record)), log_time_ns)
        self.recorder.write_message(self.namespace + topics.JOINT_HEALTH,
                                    float64_array(*joint_figures(record)), log_time_ns)

    def close(self) -> None:
        self.recorder.close()


def replay_bag(path, robot: RobotModel, *, robot_id: str | None = None, history=None,
               order: int = 2, min_poses: int = 20, prefix: str = "",
               namespace: str = "", recording: HealthRecording | None = None,
               measurements: dict | None = None, systematic=None) -> tuple[list[dict], dict]:
    """Return (assessment records of the bag's completed loops, input counts).

    robot_id: the arm's id in the records (default: the one the bag's loop events name, else
    "ur3-sim" as in older recordings). A loop run on another robot model is refused.
    namespace: the cell's, for a recording of several cells ("/cell_a": its topics are
    /cell_a/joint_states, ...). recording: also write the inputs and what the estimator would
    have published (the caller closes it). measurements: a dict that gets each assessed loop's
    Measurements (the windows as the estimator formed them), by loop id. systematic: the
    rig calibration's modes at a loop's poses (HealthMonitor's; rig_error.rig_systematic).
    """
    namespace = "/" + namespace.strip("/") if namespace.strip("/") else ""
    recorded_as = {namespace + topic: topic for topic in INPUTS}     # bag topic -> input
    # The monitor's clock is the recording's log time: frames wait for their joints as they did
    # when they were recorded, however fast the replay runs.
    now = [0.0]
    monitor = HealthMonitor(robot, order=order, min_poses=min_poses, clock=lambda: now[0],
                            systematic=systematic)
    records, seen = [], dict.fromkeys(sorted(INPUTS), 0)

    recorded_ids: dict[str, str] = {}
    if recording is not None:
        recording.start(namespace)

    def arm_id(loop_id=None) -> str:
        """The arm's id for a loop's record; without a loop (the diagnostics' hardware_id),
        the one the recording named last."""
        if loop_id is None:
            return robot_id or next(reversed(recorded_ids.values()), "ur3-sim")
        return robot_id or recorded_ids.get(loop_id, "ur3-sim")

    def assess(loop_id):
        if measurements is not None:
            measurements[loop_id] = monitor.measurements(loop_id)[0]
        record = assess_loop(monitor, loop_id, robot_id=arm_id(loop_id), history=history)[0]
        if recording is not None:
            recording.assessment(record, int(now[0] * 1e9), history)
        return record

    checks: list[dict] = []

    def assess_ready():
        for loop_id in monitor.take_ready():
            if monitor.loops[loop_id].loop_kind == "check":
                checks.append(check(loop_id))
            else:
                records.append(assess(loop_id))

    def check(loop_id):
        """A check loop gives no model: tested against the history's accepted one, if any."""
        robot_id = arm_id(loop_id)
        if history is None or history.active(robot_id) is None:
            monitor.mark_assessed(loop_id)
            return {"loop_id": loop_id, "kind": "check",
                    "skipped": "not tested: a check loop is tested against an accepted model "
                               "(give --history with one)"}
        return check_loop(monitor, loop_id, robot_id=robot_id, history=history)

    report = BagReport()
    for bag_topic, typename, log_time, msg, data in read_messages(path, set(recorded_as), report,
                                                                raw=True):
        topic = recorded_as[bag_topic]
        if typename != INPUT_TYPES[topic]:
            raise BagError(f"{path}: topic {bag_topic} carries {typename}, expected "
                           f"{INPUT_TYPES[topic]}; not a recording of the robot_phm graph")
        seen[topic] += 1
        now[0] = log_time * 1e-9
        if recording is not None:
            recording.tick(monitor, log_time, arm_id())
            recording.input(bag_topic, topic, typename, msg, data, log_time)
        if topic == topics.JOINT_STATES:
            try:
                q = np.asarray(msg.position, dtype=float)[joint_order(list(msg.name),
                                                                      robot.joint_names, prefix)]
            except (ValueError, IndexError) as exc:
                monitor.counts[f"joint states: {exc}"] += 1
                continue
            monitor.on_joints(stamp_to_seconds(msg.header.stamp), q)
        elif topic == topics.TARGET_POSE:
            try:
                pose = pose_to_matrix(msg.pose.pose)
            except ValueError as exc:
                monitor.counts[f"camera pose: {exc}"] += 1
                continue
            monitor.on_camera(stamp_to_seconds(msg.header.stamp), pose, covariance_of(msg))
        else:
            try:
                info = json.loads(msg.data)
                if not isinstance(info, dict):
                    raise ValueError
            except ValueError:
                monitor.counts[f"{topic}: not a JSON object"] += 1
                continue
            if topic == topics.STATIC_WINDOW:
                monitor.on_window(info)
            elif topic == topics.JOINT_CONDITIONS:
                monitor.on_conditions(info)
            else:
                recorded = info.get("robot", robot.name)
                if recorded != robot.name:
                    raise BagError(f"{path}: loop {info.get('loop_id')} was run on a {recorded}; "
                                   f"replaying it with the {robot.name} model would assess the "
                                   f"wrong arm (use --robot {recorded})")
                chain = info.get("robot_chain", robot.chain_digest)
                if chain != robot.chain_digest:
                    raise BagError(f"{path}: loop {info.get('loop_id')} was run on another "
                                   f"{recorded} chain ({chain}, the --robot's "
                                   f"{robot.chain_digest}): its URDF is not this one")
                if "robot_id" in info:
                    recorded_ids[str(info.get("loop_id"))] = str(info["robot_id"])
                monitor.on_loop_status(info)
        monitor.poll()
        assess_ready()
    monitor.end_of_input("the recording ended before the joint states reached its stamp")
    assess_ready()
    if report.salvaged:
        # A killed recorder cut the loop in progress short: assess the windows it holds.
        for loop_id, data in monitor.loops.items():
            if data.status == "running" and len(data.windows) >= max(min_poses, 1):
                record = assess(loop_id)
                record["warning"] = (f"the recording ends inside loop {loop_id}: assessed from "
                                     f"its first {len(data.windows)} static windows")
                records.append(record)
    if recording is not None:          # the statuses of the last assessment, as a second later
        recording.tick(monitor, int(now[0] * 1e9) + recording.PERIOD_NS, arm_id())
    missing = [namespace + t for t in (topics.JOINT_STATES, topics.TARGET_POSE,
                                       topics.STATIC_WINDOW) if seen[t] == 0]
    if missing:
        raise BagError(f"{path}: no messages on {', '.join(missing)}; not a recording of the "
                       "robot_phm graph" + (" (or of no cell in this namespace)" if namespace
                                            else ""))
    if not records and not checks:
        raise BagError(f"{path}: no loop completed in this recording "
                       f"({len(monitor.loops)} started)")
    return records, {"messages": seen, "bad_inputs": dict(monitor.counts), "checks": checks,
                     "notes": dict(monitor.notes),
                     "salvaged": report.describe(path) if report.salvaged else ""}


def format_check(record: dict) -> str:
    """Return a replayed check loop's line: its verdict, or why it was not tested."""
    if "skipped" in record:
        return f"check {record['loop_id']}: {record['skipped']}"
    return describe_check(record)


def format_record(record: dict) -> list[str]:
    """Return the printed summary of an assessment (live, replay and demo print the same)."""
    acc = record["accuracy"]
    p, o = acc["position_3d"], acc["orientation"]
    fit = record["fit"]
    lines = [f"loop {record['loop_id']} ({record['robot_id']}): {record['poses']} poses, "
             f"{record['measurement']['frames']} camera frames "
             f"({record['measurement']['frame_outliers']} outliers)",
             f"fit: {fit['status']}, chi2/dof {fit['chi2_per_dof']:.2f}, condition "
             f"{fit['condition']:.0f}",
             f"TCP position error over the volume (base and tool aligned): "
             f"{accuracy_text(p)}; orientation mean {o['mean'] * 1e3:.3f} mrad, max "
             f"{o['max'] * 1e3:.3f} mrad",
             f"largest error: {record['verdict']}"]
    if record.get("conditions"):
        lines.insert(2, f"conditions: {conditions_text(record['conditions'])}")
        ref = record.get("at_reference")
        if ref:
            lines.insert(4, f"  at {ref['reference_c']:g} degC (every joint; the thermal "
                            f"sensitivity from {ref['sensitivity']}): "
                            f"{accuracy_text(ref['position_3d'])}")
    if "random_only" in acc:
        lines.insert(3, f"  (the intervals include the rig calibration's share; the readings' "
                        f"noise alone: {accuracy_text(acc['random_only'])})")
    for row in sorted(record["joints"], key=lambda r: r["joint"]):
        lines.append(f"  joint {row['joint']}: {row['mean_m'] * 1e3:.3f} mm mean, "
                     f"{row['max_m'] * 1e3:.3f} mm max, share {100 * row['share']:.0f}%, "
                     f"mostly {row['dominant_component']}")
    if "change" in record:
        lines += describe_change(record["change"])
    if "warning" in record:
        lines.append(f"warning: {record['warning']}")
    return lines
