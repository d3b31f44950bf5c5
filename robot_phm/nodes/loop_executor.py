"""Fixed-loop executor: runs the loop file's poses on the robot and announces static windows.

Services (std_srvs/Trigger): ~/run (from the first pose), ~/resume (from where the last run
stopped), ~/abort. Optionally runs every `period_s`. Publishes trajectory_msgs/JointTrajectory
on /phm/joint_trajectory, std_msgs/String JSON on /phm/static_window (loop_id, pose_index,
pose_name, start, end, joints, frames) and, latched, /phm/loop_status (started / complete /
aborted with the reason and resume_from), and /diagnostics (state, progress, last error, matched
listeners). A window stays open
past its dwell until `min_frames` camera poses (/stereo/target_pose) have arrived in it, for at
most `max_dwell_factor` x the dwell.
"""

from __future__ import annotations

import json
import time

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from ..io import topics
from ..io.config_file import config_path
from ..io.messages import (diagnostic_status, joint_order, joint_trajectory, stamp_to_seconds)
from ..io.samples import conditions_record
from ..kinematics import load_robot
from ..planning import load_loop
from ..assessment.thermal import RATE_LIMIT_K_PER_H, TemperatureTrack
from ..planning.executor import ExecutionLimits, LoopExecutor, due_loop, warm_up_hold
from ..planning.segments import Motion
from ..io.topics import local
from .common import (CAMERA_POSES, LATCHED, LATCHED_LISTENER, DiagnosticsPublisher, GraphNode,
                     declare, node_label, now_seconds, run)


class LoopExecutorNode(GraphNode):
    def __init__(self, **kwargs):
        super().__init__("loop_executor", **kwargs)
        loop_file = declare(self, "loop_file", str(config_path("ur3_loop.yaml")), "loop YAML")
        self.prefix = declare(self, "joint_prefix", "", "prefix of the joint names")
        self.hardware_id = declare(self, "hardware_id", "ur3-sim", "diagnostics hardware_id")
        speed = declare(self, "speed_fraction", 0.5, "fraction of the joint speed limits")
        limits = ExecutionLimits(
            position_tolerance=declare(self, "position_tolerance_rad", 2e-3, "arrival tolerance"),
            rest_speed=declare(self, "rest_speed_rad_s", 5e-3, "at rest below this joint speed"),
            settle_time=declare(self, "settle_time_s", 0.3, "at rest this long before a window"),
            stale_after=declare(self, "stale_after_s", 0.5, "abort without joint states (s)"),
            timeout_factor=declare(self, "timeout_factor", 3.0, "motion timeout / predicted"),
            min_frames=declare(self, "min_frames", 5, "camera poses a static window waits for "
                               "after its dwell (0: dwell only)"),
            max_dwell_factor=declare(self, "max_dwell_factor", 3.0, "a window waiting for "
                                     "camera poses closes after this x the dwell when the "
                                     "camera has gone silent"),
            lagging_dwell_factor=declare(self, "lagging_dwell_factor", 20.0, "... and after "
                                         "this x the dwell while camera poses keep coming"),
            camera_patience=declare(self, "camera_patience_s", 2.0, "the camera counts as "
                                    "delivering when a pose arrived this recently (s, wall)"))
        self.period = declare(self, "period_s", 0.0, "run the loop every period (0: on ~/run only)")
        self.min_listeners = declare(self, "min_listeners", 1, "a periodic run starts only when "
                                     "this many subscribers hear the static windows")
        declare(self, "resume_from", -1, "pose index ~/resume starts at (-1: where the last run "
                "stopped); may be set while running", read_only=False)
        self.loop = load_loop(loop_file)
        self.loop_name = declare(self, "loop_name", self.loop.source.stem, "loop id prefix")
        check_file = declare(self, "check_loop_file", "", "a check loop (robot-phm plan "
                             "--check): run on ~/check and every check_period_s")
        self.check_loop = load_loop(check_file) if check_file else None
        self.check_period = declare(self, "check_period_s", 0.0, "run the check loop every "
                                    "period (0: on ~/check only)")
        self.full_on_change = declare(self, "full_on_change", True, "run the full loop at once "
                                      "when a check finds a change")
        self.pending_full = ""           # why the full loop is due now (a check fired)
        # A periodic loop may wait until the arm's temperatures settle (like with like)
        self.wait_for_warm_up = declare(self, "wait_for_warm_up", False, "a periodic loop "
                                        "waits while the joints warm faster than "
                                        "warm_up_rate_k_per_h (from /phm/joint_conditions)")
        self.warm_up = TemperatureTrack(declare(
            self, "warm_up_rate_k_per_h", RATE_LIMIT_K_PER_H, "a loop is comparable when no "
            "joint's temperature changes faster (K/h)"))
        self.max_warm_up_wait = declare(self, "max_warm_up_wait_s", 7200.0, "the longest a "
                                        "periodic loop waits for the warm-up (s)")
        self.warm_up_wait_since: float | None = None
        self.hold = ""
        self.last_check_start = None
        self.compensated = declare(self, "compensated", False, "command each pose compensated "
                                   "by the latest model the estimator published (/phm/model)")
        self.model = None               # the latest model heard, with compensated
        self.model_note = "no model heard yet"
        self.robot = load_robot(self.loop.robot)
        self.runner = LoopExecutor(self.loop, self.robot,
                                     Motion(self.robot.max_speed * speed), limits,
                                     check_loop=self.check_loop)
        self.runs = 0
        self.last_run_start = None
        self.bad_inputs: dict[str, int] = {}
        self.command_pub = self.create_publisher(JointTrajectory, local(topics.JOINT_COMMAND), 10)
        self.window_pub = self.create_publisher(String, local(topics.STATIC_WINDOW), 100)
        self.status_pub = self.create_publisher(String, local(topics.LOOP_STATUS), LATCHED)
        self.create_subscription(JointState, local(topics.JOINT_STATES), self._on_joints, 50)
        self.create_subscription(String, local(topics.ROBOT_STATE), self._on_robot_state, 10)
        self.frames_heard = 0
        self.create_subscription(PoseWithCovarianceStamped, local(topics.TARGET_POSE),
                                 self._on_frame, CAMERA_POSES)
        if self.wait_for_warm_up:
            self.create_subscription(String, local(topics.JOINT_CONDITIONS), self._on_conditions,
                                     10)
        if self.compensated:
            self.create_subscription(String, local(topics.MODEL), self._on_model,
                                     LATCHED_LISTENER)
        self.create_service(Trigger, "~/run", lambda req, res: self._start(res, 0))
        self.create_service(Trigger, "~/check", lambda req, res: self._start(res, 0, "check"))
        if self.check_loop is not None and self.full_on_change:
            self.create_subscription(String, local(topics.ASSESSMENT), self._on_assessment, 10)
        self.create_service(Trigger, "~/resume", self._on_resume)
        self.create_service(Trigger, "~/abort", self._on_abort)
        # A steady timer: simulated time stops when the simulator dies, and that must be seen.
        self.create_timer(0.02, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.diagnostics = DiagnosticsPublisher(self, self._statuses)
        self.get_logger().info(f"ready: {len(self.loop.poses)} poses from {loop_file}")

    def _on_joints(self, msg: JointState) -> None:
        try:
            order = joint_order(msg.name, self.robot.joint_names, self.prefix)
            q = np.array(msg.position, dtype=float)[order]
            qd = (np.array(msg.velocity, dtype=float)[order] if len(msg.velocity) == len(msg.name)
                  else np.zeros(len(q)))
        except (ValueError, IndexError) as exc:
            self._bad(f"joint states: {exc}")
            return
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            self._bad("joint states: non-finite values")
            return
        self.runner.on_joints(stamp_to_seconds(msg.header.stamp), q, qd, time.monotonic())

    def _on_robot_state(self, msg: String) -> None:
        try:
            self.runner.on_robot_state(json.loads(msg.data))
        except (ValueError, TypeError):
            self._bad("robot state: not JSON")

    def _on_conditions(self, msg: String) -> None:
        try:
            record = conditions_record(json.loads(msg.data), self.robot.n_joints)
        except ValueError as exc:              # json's errors are ValueErrors too
            self._bad(str(exc))
            return
        self.warm_up.add(record["stamp"], record["joint_temperatures_c"])

    def _on_model(self, msg: String) -> None:
        from ..storage.model_file import model_of_robot

        try:
            self.model = model_of_robot(msg.data, self.robot, topics.MODEL)
        except (ValueError, TypeError) as exc:
            self._bad(f"model: {exc}"[:120])
            return
        from ..assessment.compensation import model_digest

        self.model_note = f"model {model_digest(self.model)}"   # the compensator's words

    def _on_assessment(self, msg: String) -> None:
        try:
            record = json.loads(msg.data)
            check = record.get("check") if isinstance(record, dict) else None
            level = check["verdict"]["level"] if isinstance(check, dict) else None
        except (ValueError, TypeError, KeyError):
            self._bad("assessment: not an assessment record")
            return
        if level == "WARN" and record.get("loop_id", "").startswith(self.check_name):
            self.pending_full = f"check {record['loop_id']}: {check['verdict']['message']}"
            self.get_logger().warning(f"{self.pending_full}; the full loop runs next")

    @property
    def check_name(self) -> str:
        return self.check_loop.source.stem if self.check_loop is not None else ""

    def _bad(self, reason: str) -> None:
        self.bad_inputs[reason] = self.bad_inputs.get(reason, 0) + 1

    def _start(self, response, from_index: int, kind: str = "full"):
        now = now_seconds(self)
        name = self.check_name if kind == "check" else self.loop_name
        loop_id = f"{name}-{self.runs + 1:04d}-{now:.1f}"
        commands, compensation = None, None
        # A check loop tests the model's predictions at the joints read: it runs nominal.
        if self.compensated and kind == "full":
            if self.model is None:
                compensation = {"applied": False, "reason": self.model_note}
            else:
                from ..assessment.compensation import compensate_joints, model_digest

                commands, compensation = compensate_joints(self.model, self.loop.joints)
                compensation["model"] = model_digest(self.model)   # which model moved the arm
                if not compensation["applied"]:
                    commands = None             # nominal, whole: said in the started event
        try:
            actions = self.runner.start(now, loop_id, from_index, time.monotonic(),
                                        commands=commands, compensation=compensation, kind=kind)
        except ValueError as exc:
            response.success, response.message = False, str(exc)
            return response
        self.runs += 1
        if kind == "check":
            self.last_check_start = now
        else:
            self.last_run_start, self.pending_full = now, ""
        self._carry_out(actions)
        response.success, response.message = True, f"{loop_id}: {len(self.runner.loop.poses)} poses"
        return response

    def _on_resume(self, request, response):
        chosen = self.get_parameter("resume_from").value
        kind = self.runner.kind                  # the loop that ran last: full or check
        if chosen >= 0:
            return self._start(response, chosen, kind)
        if self.runner.state != "aborted":
            response.success, response.message = False, f"nothing to resume ({self.runner.state})"
            return response
        return self._start(response, self.runner.index, kind)

    def _on_abort(self, request, response):
        actions = self.runner.abort(now_seconds(self), "aborted on request")
        self._carry_out(actions)
        response.success = bool(actions)
        response.message = "aborted" if actions else f"not running ({self.runner.state})"
        return response

    def _due(self, now: float) -> str | None:
        """Return which loop is due now (planning.executor.due_loop), when one can start."""
        if self.runner.state not in ("idle", "done") or self.runner.q is None \
                or self.window_pub.get_subscription_count() < self.min_listeners:
            return None
        due = due_loop(now, full_period=self.period, check_period=self.check_period,
                       last_full=self.last_run_start, last_check=self.last_check_start,
                       full_pending=bool(self.pending_full),
                       has_check=self.check_loop is not None)
        if due is None or not self.wait_for_warm_up:
            return due
        if self.warm_up_wait_since is None:
            self.warm_up_wait_since = now
        self.hold = warm_up_hold(self.warm_up.advice(), now - self.warm_up_wait_since,
                                 self.max_warm_up_wait) or ""
        if self.hold:
            return None
        self.warm_up_wait_since = None
        return due

    def _tick(self) -> None:
        now = now_seconds(self)
        due = self._due(now)
        if due is not None:
            self._start(Trigger.Response(), 0, due)
        self._carry_out(self.runner.tick(now, time.monotonic()))

    def _carry_out(self, actions) -> None:
        names = [self.prefix + n for n in self.robot.joint_names]
        for action in actions:
            if action.kind == "command":
                self.command_pub.publish(joint_trajectory(names, action.points, action.times))
            elif action.kind == "stop":
                self.command_pub.publish(joint_trajectory(names, np.zeros((0, len(names))), []))
            elif action.kind == "window":
                self.window_pub.publish(String(data=json.dumps(action.info)))
            elif action.kind == "loop":
                if action.info["event"] == "started":     # which arm, on record in every bag
                    action.info["robot_id"] = self.hardware_id
                self.status_pub.publish(String(data=json.dumps(action.info)))
                text = (f"loop {action.info['loop_id']} {action.info['event']}"
                        + (f": {action.info['reason']}" if "reason" in action.info else ""))
                # rclpy ties a severity to each logging call site: one call per severity.
                if action.info["event"] == "aborted":
                    self.get_logger().warning(text)
                else:
                    self.get_logger().info(text)

    def _on_frame(self, msg: PoseWithCovarianceStamped) -> None:
        self.frames_heard += 1
        self.runner.on_frame(stamp_to_seconds(msg.header.stamp), time.monotonic())

    def _statuses(self):
        ex = self.runner
        level = {"aborted": "ERROR", "idle": "OK", "done": "OK"}.get(ex.state, "OK")
        if ex.q is None:
            level, message = "STALE", "no joint states yet"
        else:
            message = ex.state + (f": {ex.last_error}" if ex.last_error else "")
            if self.hold and ex.state in ("idle", "done"):
                message += f"; {self.hold}"
        values = {"state": ex.state, "progress": ex.progress, "loop_id": ex.loop_id,
                  "last_error": ex.last_error, "runs": self.runs,
                  # Matched subscriptions: 0 means no estimator hears the windows.
                  "window listeners": self.window_pub.get_subscription_count(),
                  "status listeners": self.status_pub.get_subscription_count(),
                  # Windows count camera poses: 0 means the camera is not heard (yet).
                  "camera poses heard": self.frames_heard,
                  **({"compensated": self.model_note} if self.compensated else {}),
                  **({"warm-up": self.warm_up.advice()["message"], "waiting": self.hold or "no"}
                     if self.wait_for_warm_up else {}),
                  **({"loop kind": ex.kind, "check loop": f"{len(self.check_loop.poses)} poses",
                      "full loop due": self.pending_full or "no"}
                     if self.check_loop is not None else {}),
                  **{f"bad input {k}": v for k, v in self.bad_inputs.items()}}
        yield diagnostic_status(f"{node_label(self)}: loop", level, message, self.hardware_id,
                                values)


def main(args=None) -> None:
    run(LoopExecutorNode, args)


if __name__ == "__main__":
    main()
