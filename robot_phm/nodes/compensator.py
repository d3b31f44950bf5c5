"""Compensator: a cell program's joint trajectory in, the identified arm's commands out.

Subscribes to the robot's active model (/phm/model, std_msgs/String model.json marked active by
an acceptance, latched: a candidate nobody accepted is refused and the model in use kept) and
to trajectory_msgs/JointTrajectory on /phm/compensate/request: each point's positions are joints
the nominal arm would be commanded to; the same trajectory comes back on
/phm/compensate/result with each point's positions compensated (velocities, accelerations and
times as they came: the corrections are arc-seconds). A trajectory that cannot be compensated
whole (no model yet, joint names that are not the arm's, a point outside the model's fitted
range or at a singularity) comes back with no points and the reason in the diagnostics: the
program must not move on an uncompensated trajectory it believes compensated. The model holds at
the joint temperatures of the loop it was fitted on (model.json's fit.conditions); with the
controller's present ones (/phm/joint_conditions, fresher than conditions_timeout_s) the arm is
compensated at those, through the thermal model (assessment.thermal.model_at).
"""

from __future__ import annotations

import json
import time

import numpy as np
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ..assessment.thermal import model_at, stored_sensitivity, temperatures_of
from ..io import topics
from ..io.messages import diagnostic_status, joint_order
from ..io.samples import conditions_record
from ..io.topics import local
from .common import (LATCHED_LISTENER, DiagnosticsPublisher, GraphNode, declare, declare_robot,
                     node_label, run)


class CompensatorNode(GraphNode):
    def __init__(self, **kwargs):
        super().__init__("compensator", **kwargs)
        _, self.robot = declare_robot(self)
        self.prefix = declare(self, "joint_prefix", "", "prefix of the joint names")
        self.hardware_id = declare(self, "hardware_id", "ur3-sim", "diagnostics hardware_id")
        self.allow_extrapolation = declare(self, "allow_extrapolation", False,
                                           "compensate points outside the fitted ranges too")
        self.model = None
        self.model_id = ""
        # The model holds at the temperatures of the loop it was fitted on; the arm is
        # compensated at its present ones (the controller's, /phm/joint_conditions)
        self.model_temperatures = None
        self.sensitivity = None
        self.present: tuple[float, np.ndarray] | None = None    # (arrival, temperatures)
        self.conditions_timeout = declare(self, "conditions_timeout_s", 30.0, "joint "
                                          "temperatures older than this (s) are not present")
        self.temperature_note = "at the model's own temperatures (no joint temperatures yet)"
        self.counts = {"requests": 0, "compensated": 0, "refused": 0, "bad models": 0}
        self.last_refusal = ""
        self.result_pub = self.create_publisher(JointTrajectory, local(topics.COMPENSATE_RESULT),
                                                10)
        self.create_subscription(String, local(topics.MODEL), self._on_model, LATCHED_LISTENER)
        self.create_subscription(String, local(topics.JOINT_CONDITIONS), self._on_conditions, 10)
        self.create_subscription(JointTrajectory, local(topics.COMPENSATE_REQUEST),
                                 self._on_request, 10)
        self.diagnostics = DiagnosticsPublisher(self, self._statuses)

    def _on_model(self, msg: String) -> None:
        from ..assessment.compensation import model_digest
        from ..storage.model_file import model_of_robot

        try:
            model = model_of_robot(msg.data, self.robot, topics.MODEL)
        except (ValueError, TypeError) as exc:    # the model in use, if any, stays in use
            self.counts["bad models"] += 1
            self.last_refusal = f"model refused: {exc}"[:200]
            return
        self.model, self.model_id = model, model_digest(model)
        self.model_temperatures, self.sensitivity = None, None
        try:
            summary = json.loads(msg.data).get("fit") or {}
            temps = temperatures_of(summary)
            if temps is not None and temps.shape != (self.robot.n_joints,):
                raise ValueError(f"{temps.size} loop temperatures for {self.robot.n_joints} "
                                 "joints")
            self.sensitivity = stored_sensitivity(summary, self.robot.n_joints)[0]
            self.model_temperatures = temps
        except (ValueError, TypeError, KeyError, AttributeError) as exc:
            # compensated at its own temperatures, and said so
            self.counts["models without usable conditions"] = \
                self.counts.get("models without usable conditions", 0) + 1
            self.temperature_note = f"at the model's own temperatures (its conditions: {exc})"

    def _on_conditions(self, msg: String) -> None:
        try:
            record = conditions_record(json.loads(msg.data), self.robot.n_joints)
        except ValueError:                     # json's errors are ValueErrors too
            self.counts["bad conditions"] = self.counts.get("bad conditions", 0) + 1
            return
        self.present = (time.monotonic(), np.array(record["joint_temperatures_c"]))

    def _model_now(self):
        """Return the active model at the arm's present temperatures when both are known."""
        fresh = self.present is not None and \
            time.monotonic() - self.present[0] <= self.conditions_timeout
        if self.model_temperatures is None or not fresh:
            if self.sensitivity is not None:       # else the note says what was wrong
                self.temperature_note = (
                    "at the model's own temperatures ("
                    + ("its loop recorded none" if self.model_temperatures is None else
                       "no present joint temperatures") + ")")
            return self.model
        now = self.present[1]
        self.temperature_note = ("at the arm's present temperatures (joints "
                                 + "/".join(f"{t:.1f}" for t in now) + " degC; the model's "
                                 + "/".join(f"{t:.1f}" for t in self.model_temperatures) + ")")
        return model_at(self.model, self.model_temperatures, now, self.sensitivity)

    def _refuse(self, msg: JointTrajectory, why: str) -> None:
        self.counts["refused"] += 1
        self.last_refusal = why
        self.result_pub.publish(JointTrajectory(header=msg.header, joint_names=msg.joint_names))

    def _on_request(self, msg: JointTrajectory) -> None:
        from ..assessment.compensation import compensate
        from ..kinematics import forward

        self.counts["requests"] += 1
        if self.model is None:
            return self._refuse(msg, "no model yet (the estimator publishes one per loop)")
        try:
            order = joint_order(list(msg.joint_names), self.robot.joint_names, self.prefix)
            q = np.array([np.asarray(p.positions, dtype=float)[order] for p in msg.points])
        except (ValueError, IndexError) as exc:
            return self._refuse(msg, f"joint names or positions: {exc}")
        if q.size == 0 or not np.all(np.isfinite(q)):
            return self._refuse(msg, "no points, or positions that are not finite numbers")
        try:
            model = self._model_now()
            result = compensate(model, forward(model.robot, q), nominal=q,
                                allow_extrapolation=self.allow_extrapolation)
        except Exception as exc:            # noqa: BLE001 - refused and said, the node lives on
            return self._refuse(msg, f"compensation failed: {type(exc).__name__}: {exc}"[:200])
        if not result.ok.all():
            i = int(np.argmin(result.ok))
            return self._refuse(msg, f"point {i}: {result.status[i]}")
        out = JointTrajectory(header=msg.header, joint_names=msg.joint_names)
        for point, joints in zip(msg.points, result.joints):
            positions = np.array(point.positions, dtype=float)   # other joints (a gripper) kept
            positions[order] = joints
            out.points.append(JointTrajectoryPoint(
                positions=[float(v) for v in positions], velocities=point.velocities,
                accelerations=point.accelerations, effort=point.effort,
                time_from_start=point.time_from_start))
        self.counts["compensated"] += 1
        self.last_refusal = ""                  # the WARN is of the latest request; counts stay
        self.result_pub.publish(out)

    def _statuses(self):
        level = "OK" if self.model is not None else "STALE"
        message = (f"model {self.model_id}" if self.model is not None else "no model yet")
        if self.last_refusal:
            level = "WARN" if level == "OK" else level
            message += f"; last refusal: {self.last_refusal}"
        yield diagnostic_status(f"{node_label(self)}: compensation", level, message,
                                self.hardware_id, {**self.counts,
                                                   "temperature": self.temperature_note})


def main(args=None) -> None:
    run(CompensatorNode, args)


if __name__ == "__main__":
    main()
