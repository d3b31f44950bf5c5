"""Health estimator node: joint states + camera poses + static windows -> assessments.

Subscribes /joint_states, /stereo/target_pose, /phm/static_window and /phm/loop_status; pairs
every camera frame with the joints at its stamp once the joint stream has passed it (waiting
`sync_wait_s` at most) and keeps it in the loop journal; when a loop completes and its frames
are in (or on ~/assess) runs the estimator and the assessment in a worker thread, stores the
result in the history (a SQLite file, or PostgreSQL for a fleet: parameter `history`; an
assessment it cannot store now waits in data_dir/outbox and is sent when the database is back),
and publishes /phm/assessment (JSON), /phm/joint_health
(Float64MultiArray) and /diagnostics. A check loop (its started event's loop_kind "check") gives
no model: it is tested against the accepted one (monitoring.assess.check_loop).

Over 450 lines on purpose: a thin adapter still declares ~40 parameters with their descriptions
and carries four duties of one process (pairing the streams, the assessment worker, the
history's outbox and the model decisions); what it computes and says is in monitoring/.

Threading: one single-threaded executor for every callback (it serves each ready subscription
once per cycle, so the 125-500 Hz joint stream cannot starve the camera poses, and a camera pose
that arrives before its joints waits for them in the monitor) and a worker thread for the
assessments. Measured with `robot-phm bench graph` at 500 Hz with one core busy, rclpy's
multi-threaded executor with a callback group per stream cost this node 60 % of a core and up
to 4.7 s of camera-to-journal latency; the single-threaded one 29-31 % and 25 ms at most.
"""

from __future__ import annotations

import json
import queue
import threading
import time
import traceback
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String
from std_srvs.srv import Trigger

from ..assessment.acceptance import failed_checks, model_checks
from ..io import topics
from ..io.config_file import config_path
from ..io.messages import (covariance_of, diagnostic_status, joint_order, pose_to_matrix,
                           stamp_to_seconds)
from ..monitoring.assess import ChangeSettings, assess_loop, check_loop
from ..monitoring.diagnostics import (HealthThresholds, active_model_status, check_status,
                                      describe_check, health_statuses,
                                      joint_figures)
from ..monitoring.journal import LoopJournal
from ..monitoring.monitor import HealthMonitor
from ..storage.history import History, HistoryError, Outbox, check_location
from ..storage.model_file import active_document, model_to_dict
from ..io.topics import local
from .common import (CAMERA_POSES, JOINT_STREAM, LATCHED, LATCHED_LISTENER,
                     DiagnosticsPublisher, GraphNode, declare, declare_choice, declare_order,
                     declare_robot, node_label, run)


class HealthEstimatorNode(GraphNode):
    def __init__(self, **kwargs):
        super().__init__("health_estimator", **kwargs)
        _, self.robot = declare_robot(self)
        self.robot_id = declare(self, "robot_id", "ur3-sim", "robot id in the history")
        self.hardware_id = declare(self, "hardware_id", self.robot_id, "diagnostics hardware_id")
        self.prefix = declare(self, "joint_prefix", "", "prefix of the joint names")
        data = Path(declare(self, "data_dir", "out", "folder of the journal and the history"))
        self.threshold = declare(self, "rul_threshold_m", 0.5e-3,
                                 "mean TCP error (m) the remaining useful life is counted to")
        self.limits = HealthThresholds(
            warn_mean_error_m=declare(self, "warn_mean_error_m", 0.3e-3, "accuracy WARN (m)"),
            error_mean_error_m=declare(self, "error_mean_error_m", 0.6e-3, "accuracy ERROR (m)"),
            warn_joint_mean_m=declare(self, "warn_joint_mean_m", 0.15e-3, "joint WARN (m)"),
            error_joint_mean_m=declare(self, "error_joint_mean_m", 0.3e-3, "joint ERROR (m)"),
            warn_chi2_per_dof=declare(self, "warn_chi2_per_dof", 3.0, "fit WARN"),
            warn_hours_to_threshold=declare(self, "warn_hours_to_threshold", 500.0, "RUL WARN (h)"),
            input_timeout_s=declare(self, "input_timeout_s", 5.0, "inputs STALE after (s)"))
        rig_file = declare(self, "rig_file", "", "the camera's rig YAML: with the calibration "
                           "calibrate-rig writes into it, the figures include the rig's share")
        target_file = declare(self, "target_file", str(config_path("charuco_target.yaml")),
                              "target YAML (with rig_file)")
        self.monitor = HealthMonitor(
            # 2, the method's order: auto's tight priors shrink the angle-dependent wear that
            # the root cause names (README, "Beyond the data"); `order: auto` on request.
            self.robot, order=declare_order(self, 2),
            journal=LoopJournal(data / "journal"),
            min_poses=declare(self, "min_poses", 20, "poses to assess"),
            sync_wait_s=declare(self, "sync_wait_s", 10.0, "a camera frame waits this long (s, "
                                "wall) for the joint states of its stamp"),
            systematic=self._rig_systematic(rig_file, target_file))
        self.change = ChangeSettings(
            alpha=declare(self, "change_alpha", 0.01, "false alarms per change test"),
            practical_m=declare(self, "change_practical_m", 10e-6, "an arm change below this "
                                "RMS size (m) is not reported"),
            rig_practical_m=declare(self, "rig_practical_m", 1e-4, "camera/target shift (m) "
                                    "reported as moved"),
            rig_practical_rad=declare(self, "rig_practical_rad", 1e-4, "camera/target turn (rad) "
                                      "reported as moved"),
            drift_alpha=declare(self, "drift_alpha", ChangeSettings.drift_alpha,
                                "false alarms per drift test (it runs after every loop)"),
            drift_window=declare(self, "drift_window", 20, "assessments the drift test uses"),
            baseline_loops=declare(self, "baseline_loops", ChangeSettings.baseline_loops,
                                   "the baseline and the loops after it that are pooled into "
                                   "the reference of the change test"))
        self.keep_loops = declare(self, "journal_keep_loops", 100, "assessed loops whose journal "
                                  "is kept (0: all)")
        self.keep_days = declare(self, "journal_keep_days", 0.0, "assessed journals older than "
                                 "this are deleted (days; 0: no age limit)")
        self.history_location = declare(
            self, "history", str(data / "history.sqlite"),
            "the history: a SQLite file or a postgresql://user@host:port/db URL (password from "
            "PGPASSWORD / PGPASSFILE / a service file, never here)")
        self.history_retry_s = declare(self, "history_retry_s", 10.0, "while the history cannot "
                                       "be reached, try again this often (s); decisions taken "
                                       "on the history (robot-phm model) are heard as often")
        self.auto_accept = declare_choice(
            self, "auto_accept", "off", ("off", "checks-pass"),
            "which models become active without an operator: none (off), or each whose checks "
            "all pass")
        check_location(self.history_location)      # a password in it: refuse to start
        from ..storage.backends import tls_warning

        if tls_warning(self.history_location):
            self.get_logger().warning(tls_warning(self.history_location))
        self.outbox = Outbox(data / "outbox")
        self.history: History | None = None
        self.history_error = ""
        self.lock = threading.Lock()
        self.queue: queue.Queue = queue.Queue()      # loops to assess, one after the other
        self.accept_requests: queue.Queue = queue.Queue()   # from ~/accept_latest
        self.busy = False
        self.record, self.trend, self.last_error = None, None, ""
        self.check_record: dict | None = None     # the latest check loop's record
        self.joint_seen, self.camera_seen = None, None
        self.assess_pub = self.create_publisher(String, local(topics.ASSESSMENT), 10)
        self.figures_pub = self.create_publisher(Float64MultiArray, local(topics.JOINT_HEALTH), 10)
        # The robot's active model, for the compensator and a compensated loop (model.json
        # marked active, latched); a new assessment's model is a candidate until accepted.
        self.model_pub = self.create_publisher(String, local(topics.MODEL), LATCHED)
        self.active: dict | None = None            # the active model's decision and checks
        self.create_subscription(JointState, local(topics.JOINT_STATES), self._on_joints,
                                 JOINT_STREAM)
        self.create_subscription(PoseWithCovarianceStamped, local(topics.TARGET_POSE),
                                 self._on_camera, CAMERA_POSES)
        self.create_subscription(String, local(topics.STATIC_WINDOW), self._on_window, 100)
        self.create_subscription(String, local(topics.JOINT_CONDITIONS), self._on_conditions, 10)
        self.create_subscription(String, local(topics.LOOP_STATUS), self._on_loop,
                                 LATCHED_LISTENER)
        self.create_service(Trigger, "~/assess", self._on_assess)
        self.create_service(Trigger, "~/accept_latest", self._on_accept)
        self.create_timer(0.1, self._poll)
        # The camera's running self-check (board scale from the rig) is relayed into the
        # measurement status, so a drifting rig is seen beside the health figures.
        namespace = self.get_namespace().strip("/")
        camera = f"{namespace}/stereo_camera" if namespace else "stereo_camera"   # this cell's
        self.camera_status = declare(self, "camera_status_name", f"{camera}: measurement",
                                     "diagnostics status of the camera node to relay")
        self.rig_check: dict = {}
        self.camera_warning: str | None = None
        self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics, 10)
        self.diagnostics = DiagnosticsPublisher(self, self._statuses)
        for loop_id in self.monitor.restored_ready():     # completed before a restart
            self.queue.put(loop_id)
        self.worker = threading.Thread(target=self._work, daemon=True)
        self.worker.start()
        self.get_logger().info(f"ready: {self.robot_id}, history {self.history_location}, "
                               f"{len(self.monitor.loops)} loops in the journal")

    def _on_joints(self, msg: JointState) -> None:
        try:
            order = joint_order(msg.name, self.robot.joint_names, self.prefix)
            q = np.array(msg.position, dtype=float)[order]
        except (ValueError, IndexError) as exc:
            self._count(f"joint states: {exc}")
            return
        with self.lock:
            self.monitor.on_joints(stamp_to_seconds(msg.header.stamp), q)
        self.joint_seen = time.monotonic()

    def _on_camera(self, msg: PoseWithCovarianceStamped) -> None:
        try:
            pose = pose_to_matrix(msg.pose.pose)
        except ValueError as exc:
            self._count(f"camera pose: {exc}")
            return
        with self.lock:
            self.monitor.on_camera(stamp_to_seconds(msg.header.stamp), pose, covariance_of(msg))
        self.camera_seen = time.monotonic()

    def _json(self, msg: String, what: str):
        try:
            value = json.loads(msg.data)
            if not isinstance(value, dict):
                raise ValueError
            return value
        except ValueError:
            self._count(f"{what}: not a JSON object")
            return None

    def _on_window(self, msg: String) -> None:
        info = self._json(msg, "static window")
        if info is not None:
            with self.lock:
                self.monitor.on_window(info)

    def _on_conditions(self, msg: String) -> None:
        info = self._json(msg, "joint conditions")
        if info is not None:
            with self.lock:
                self.monitor.on_conditions(info)

    def _on_loop(self, msg: String) -> None:
        info = self._json(msg, "loop status")
        if info is None:
            return
        with self.lock:
            self.monitor.on_loop_status(info)
        self._poll()

    def _poll(self) -> None:
        with self.lock:
            self.monitor.poll()
            ready = self.monitor.take_ready()
        for loop_id in ready:
            self.queue.put(loop_id)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == self.camera_status:
                values = {kv.key: kv.value for kv in status.values}
                self.rig_check = {f"rig {k}": values[k] for k in (
                    "rig_check", "rig_check_z", "rig_check_scale_error", "rig_check_frames",
                    "self_check_distance_rms_m", "detection_rate", "reprojection_rms_px")
                    if k in values}
                self.camera_warning = values.get("rig_check_message") or None

    def _count(self, reason: str) -> None:
        with self.lock:
            self.monitor.counts[reason] += 1

    def _on_assess(self, request, response):
        with self.lock:
            candidates = [k for k, d in self.monitor.loops.items() if d.windows]
        if not candidates:
            response.success, response.message = False, "no loop with static windows yet"
            return response
        if self.busy or not self.queue.empty():
            response.success, response.message = False, "an assessment is already running"
            return response
        self.queue.put(candidates[-1])
        response.success, response.message = True, f"assessing {candidates[-1]}"
        return response

    def _open_history(self) -> bool:
        """Open the history if it is not open; return whether it is (the error is kept)."""
        if self.history is None:
            try:
                self.history = History(self.history_location, outbox=self.outbox.folder)
            except HistoryError as exc:
                self._history_failed(exc)
        return self.history is not None

    def _history_failed(self, exc: Exception) -> None:
        if str(exc) != self.history_error:
            self.get_logger().error(f"history: {exc}")
        self.history_error = str(exc)

    def _load_latest(self) -> None:
        """Take the latest assessment and trend of this robot from the history, and publish
        its active model."""
        try:
            rows = self.history.rows(self.robot_id)
            if rows:
                record, _ = self.history.record(rows[-1]["id"])
                trend = self.history.trend(self.robot_id, threshold=self.threshold, rows=rows)
                self.record, self.trend = record, trend
        except HistoryError as exc:
            self._history_failed(exc)
        self._publish_active()

    def _publish_active(self) -> None:
        """Publish the robot's active model when the history's decision on it changed."""
        if self.history is None:
            return
        try:
            decision = self.history.active(self.robot_id)
            if decision is None or (self.active and self.active["id"] == decision["id"]):
                return
            record, model = self.history.record(decision["assessment_id"])
        except HistoryError as exc:
            self._history_failed(exc)
            return
        self.model_pub.publish(String(data=json.dumps(
            active_document(model, decision, record.get("checks")))))
        self.active = {**decision, "checks": record.get("checks")}
        self.get_logger().info(f"active model: assessment {decision['assessment_id']} "
                               f"({decision['action']} by {decision['decided_by']})")

    def _on_accept(self, request, response):
        """Accept the latest assessment's model (refused when a check failed: an operator
        accepts such a model with `robot-phm model accept ID --reason ...`)."""
        record = self.record
        if not record or "assessment_id" not in record:
            response.success, response.message = False, "no stored assessment to accept"
            return response
        failed = failed_checks(record.get("checks") or model_checks(record))
        if failed:
            response.success = False
            response.message = (f"assessment {record['assessment_id']}: checks failed: "
                                + "; ".join(failed))
            return response
        self.accept_requests.put(record["assessment_id"])
        self.queue.put("accept")                    # the worker thread stores it
        response.success = True
        response.message = f"assessment {record['assessment_id']}: accepted (ROS service)"
        return response

    def _flush(self) -> None:
        """Send what waits in the outbox (after the database was away)."""
        if not self.outbox.pending() or not self._open_history():
            return
        try:
            stored = self.history.flush()
        except HistoryError as exc:
            self._history_failed(exc)
            return
        self.history_error = ""
        self.get_logger().info(f"history: {stored} waiting assessment(s) stored")
        self._load_latest()

    def _work(self) -> None:
        """Assess loops one after the other; between them, send what waits in the outbox. The
        history is used from this thread only."""
        if self._open_history():
            self._flush()
            self._load_latest()
        while True:
            try:
                loop_id = self.queue.get(timeout=self.history_retry_s)
            except queue.Empty:
                self._flush()
                self._decide()
                continue
            if loop_id == "accept":
                self._decide()
                continue
            if loop_id is None:
                return
            self.busy = True
            try:
                self._assess(loop_id)
            finally:
                self.busy = False

    def _decide(self) -> None:
        """Store the service's acceptances, then publish the active model if it changed (the
        history is used from the worker thread only)."""
        while not self.accept_requests.empty():
            assessment_id = self.accept_requests.get()
            if self._open_history():
                try:
                    self.history.decide(assessment_id, "accept", by="ROS service accept_latest",
                                        reason="every check passed")
                except HistoryError as exc:
                    self._history_failed(exc)
        self._publish_active()

    def _check(self, loop_id: str) -> None:
        """A check loop: tested against the accepted model, published on the assessment topic
        (record "kind": "check") and in the check status; no model of its own."""
        try:
            record = check_loop(self.monitor, loop_id, robot_id=self.robot_id,
                                history=self.history, change=self.change)
        except Exception as exc:            # noqa: BLE001 - reported in diagnostics, node lives on
            self.check_record = {"loop_id": loop_id, "error": f"check {loop_id} failed: {exc}"}
            self.get_logger().error(f"{self.check_record['error']}\n{traceback.format_exc()}")
            self.assess_pub.publish(String(data=json.dumps(self.check_record)))
            return
        self.check_record = record
        if "history_error" in record:
            self._history_failed(record["history_error"])
        self.assess_pub.publish(String(data=json.dumps(record)))
        self.get_logger().info(describe_check(record))

    def _assess(self, loop_id: str) -> None:
        self._open_history()
        with self.lock:
            data = self.monitor.loops.get(loop_id)
        if data is not None and data.loop_kind == "check":
            self._check(loop_id)
            return
        try:
            record, stored = assess_loop(self.monitor, loop_id, robot_id=self.robot_id,
                                         history=self.history, change=self.change,
                                         accept_policy=self.auto_accept)
            if self.history is None:          # kept on disk until the history can be opened
                self.outbox.put(record, model_to_dict(stored))
                record["history_queued"] = (f"{self.history_error}; the assessment waits in "
                                            f"{self.outbox.folder}")
        except Exception as exc:            # noqa: BLE001 - reported in diagnostics, node lives on
            self.last_error = f"assessment of {loop_id} failed: {exc}"
            self.get_logger().error(f"{self.last_error}\n{traceback.format_exc()}")
            self.assess_pub.publish(String(data=json.dumps({"loop_id": loop_id,
                                                            "error": self.last_error})))
            return
        with self.lock:
            self.monitor.prune_journal(self.keep_loops, self.keep_days)
        self.record, self.last_error = record, ""
        if "history_queued" in record or "history_error" in record:
            self._history_failed(record.get("history_queued") or record["history_error"])
        else:
            self.history_error = ""
            try:
                self.trend = self.history.trend(self.robot_id, threshold=self.threshold)
            except HistoryError as exc:
                self._history_failed(exc)
        # The model first (if this one became active): who hears the assessment may start a
        # compensated loop with it.
        self._publish_active()
        self.assess_pub.publish(String(data=json.dumps(record)))
        labels, values = joint_figures(record)
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(label=";".join(labels), size=len(values),
                                              stride=len(values))]
        msg.data = values
        self.figures_pub.publish(msg)
        self.get_logger().info(f"assessed {loop_id}: {record['verdict']}")

    def _rig_systematic(self, rig_file: str, target_file: str):
        """Return the rig calibration's modes at a loop's poses as a function, or None."""
        if not rig_file:
            return None
        from ..sensing.rig_error import rig_systematic

        systematic, message = rig_systematic(rig_file, target_file)
        (self.get_logger().info if systematic else self.get_logger().warning)(message)
        return systematic

    def _statuses(self):
        now = time.monotonic()
        with self.lock:
            counts, notes = dict(self.monitor.counts), dict(self.monitor.notes)
            inputs = {"joint_age_s": None if self.joint_seen is None else now - self.joint_seen,
                      "camera_age_s": None if self.camera_seen is None else now - self.camera_seen,
                      **self.monitor.loop_inputs(), "camera_warning": self.camera_warning}
        for name, level, message, values in health_statuses(self.record, self.trend, counts,
                                                            inputs, self.limits, notes):
            if name == "positional accuracy" and self.last_error:
                message = f"{message}; last: {self.last_error}"
            if name == "measurement":
                values = {**values, **self.rig_check}
            if name == "trend":
                waiting = len(self.outbox.pending())
                values = {**values, "history_waiting": waiting}
                if waiting or self.history_error:
                    level = "WARN" if level == "OK" else level
                    message = (f"{message}; history: {waiting} assessment(s) waiting"
                               + (f" ({self.history_error})" if self.history_error else ""))
            yield diagnostic_status(f"{node_label(self)}: {name}", level, message,
                                    self.hardware_id, values)
        yield self._active_status()
        yield self._check_status()

    def _check_status(self):
        level, message, values = check_status(self.check_record)
        return diagnostic_status(f"{node_label(self)}: check", level, message, self.hardware_id,
                                 values)

    def _active_status(self):
        level, message, values = active_model_status(self.active, self.auto_accept)
        return diagnostic_status(f"{node_label(self)}: active model", level, message,
                                 self.hardware_id, values)

    def destroy_node(self):
        self.queue.put(None)
        return super().destroy_node()


def main(args=None) -> None:
    run(HealthEstimatorNode, args)


if __name__ == "__main__":
    main()
