"""The compensator node (issue 25): a program's joint trajectory in, the identified arm's commands
out, over DDS with standard message types; bad models and trajectories refused, the node lives."""

import json
from dataclasses import replace

import numpy as np
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from robot_phm.assessment.compensation import compensate
from robot_phm.assessment.thermal import model_at
from robot_phm.io import topics
from robot_phm.kinematics import UR_JOINT_NAMES, forward, load_robot
from robot_phm.model import ParameterLayout
from robot_phm.model.thermal import ThermalSensitivity
from robot_phm.nodes.common import LATCHED
from robot_phm.sim.synthetic import realistic_truth
from robot_phm.storage.model_file import StoredModel, active_document, model_to_dict

from ros_helpers import NodeProcess

RANGE = np.radians([170, 150, 150, 170, 150, 170])


def _trajectory(names, points):
    msg = JointTrajectory(joint_names=list(names))
    for i, q in enumerate(points):
        msg.points.append(JointTrajectoryPoint(positions=[float(v) for v in q],
                                               time_from_start=Duration(sec=i + 1)))
    return msg


def test_the_compensator_answers_with_the_models_commands(ros, tmp_path):
    model = realistic_truth(load_robot("ur3"), ParameterLayout.from_range(2, -RANGE, RANGE),
                            seed=4)
    candidate = model_to_dict(StoredModel(model, "pose",
                                          np.eye(model.layout.n_parameters) * 1e-12))
    doc = active_document(candidate, {"assessment_id": 7, "action": "accept",
                                      "decided_by": "test", "time": 0.0})
    proc = NodeProcess("compensator", {}, tmp_path)
    try:
        probe = ros.node("compensator_probe")
        model_pub = probe.create_publisher(String, topics.MODEL, LATCHED)
        request = probe.create_publisher(JointTrajectory, topics.COMPENSATE_REQUEST, 10)
        results, statuses = [], {}
        probe.create_subscription(JointTrajectory, topics.COMPENSATE_RESULT, results.append, 10)

        def on_diagnostics(msg):
            for s in msg.status:
                if s.name.endswith("compensation"):
                    statuses.update({"message": s.message, "level": s.level,
                                     **{v.key: v.value for v in s.values}})
        probe.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diagnostics, 10)
        assert ros.spin_until(lambda: request.get_subscription_count() > 0, 30.0), proc.tail()

        def ask(msg):
            count = len(results)
            request.publish(msg)
            assert ros.spin_until(lambda: len(results) > count, 10.0), proc.tail()
            return results[-1]

        q = np.radians([[10, -80, 70, -60, 45, 20], [-30, -100, 40, -20, 60, -50]])
        names = [UR_JOINT_NAMES[i] for i in (2, 0, 1, 5, 4, 3)] + ["gripper"]
        points = [np.r_[p[[2, 0, 1, 5, 4, 3]], 0.04] for p in q]
        assert len(ask(_trajectory(names, points)).points) == 0      # no model yet: refused
        model_pub.publish(String(data="{not json"))
        model_pub.publish(String(data=json.dumps(candidate)))    # nobody accepted it: refused
        assert ros.spin_until(lambda: "not an accepted, active model"
                              in statuses.get("message", ""), 15.0), statuses
        model_pub.publish(String(data=json.dumps(doc)))
        assert ros.spin_until(lambda: statuses.get("message", "").startswith("model"), 15.0)
        got = ask(_trajectory(names, points))
        expected = compensate(model, forward(model.robot, q), nominal=q).joints
        positions = np.array([p.positions for p in got.points])
        np.testing.assert_allclose(positions[:, [1, 2, 0, 5, 4, 3]], expected, atol=1e-12)
        c = model.joint_error_coefficients.copy()
        c[1, 2, 1] *= -1                                       # a wrong model: one sign flipped
        wrong = compensate(replace(model, joint_error_coefficients=c),
                           forward(model.robot, q), nominal=q).joints
        assert np.abs(positions[:, [1, 2, 0, 5, 4, 3]] - wrong).max() > 1e-6
        assert np.all(positions[:, 6] == 0.04)                      # the gripper passes through
        assert [p.time_from_start.sec for p in got.points] == [1, 2]
        assert np.abs(positions[:, :6] - np.array(points)[:, :6]).max() > 1e-6
        outside = [np.r_[np.radians([175, -80, 70, -60, 45, 20])[[2, 0, 1, 5, 4, 3]], 0.0]]
        assert len(ask(_trajectory(names, outside)).points) == 0
        assert len(ask(_trajectory(["a", "b"], [[0.0, 0.0]])).points) == 0
        assert ros.spin_until(lambda: statuses.get("refused") == "3"
                              and "joints missing" in statuses.get("message", ""), 10.0), statuses
        assert statuses["bad models"] == "2" and statuses["compensated"] == "1"
        assert len(ask(_trajectory(names, points)).points) == 2        # a good one again:
        assert ros.spin_until(lambda: statuses.get("compensated") == "2"
                              and "last refusal" not in statuses["message"]
                              and statuses["level"] == bytes([0]), 10.0), statuses  # WARN gone
        assert statuses["temperature"].startswith("at the model's own temperatures")
        # A model fitted at 20 degC, the arm now at 35: compensated at the present temperatures
        warm_doc = json.loads(json.dumps(doc))
        warm_doc["fit"]["conditions"] = {"joint_temperature_c": [20.0] * 6}
        model_pub.publish(String(data=json.dumps(warm_doc)))
        conditions = probe.create_publisher(String, topics.JOINT_CONDITIONS, 10)
        assert ros.spin_until(lambda: conditions.get_subscription_count() > 0, 10.0)
        now = [35.0, 38.0, 37.0, 34.0, 33.0, 33.0]
        conditions.publish(String(data=json.dumps({"stamp": 1.0, "joint_temperatures_c": now})))
        ros.spin_until(lambda: False, 1.0)
        positions = np.array([p.positions for p in ask(_trajectory(names, points)).points])
        at = model_at(model, np.full(6, 20.0), np.array(now), ThermalSensitivity.prior(6))
        expected_warm = compensate(at, forward(model.robot, q), nominal=q).joints
        np.testing.assert_allclose(positions[:, [1, 2, 0, 5, 4, 3]], expected_warm, atol=1e-12)
        assert np.abs(expected_warm - expected).max() > 1e-6          # the warm arm differs
        assert ros.spin_until(lambda: statuses.get("temperature", "").startswith(
            "at the arm's present temperatures (joints 35.0/38.0"), 10.0), statuses
        # conditions it cannot use: compensated at the model's own temperatures, and said
        warm_doc["fit"]["conditions"] = {"joint_temperature_c": [20.0, 20.0]}
        model_pub.publish(String(data=json.dumps(warm_doc)))
        assert ros.spin_until(lambda: statuses.get("models without usable conditions") == "1",
                              10.0), statuses
        positions = np.array([p.positions for p in ask(_trajectory(names, points)).points])
        np.testing.assert_allclose(positions[:, [1, 2, 0, 5, 4, 3]], expected, atol=1e-12)
        assert "2 loop temperatures for 6 joints" in statuses["temperature"]
        assert proc.alive()
    finally:
        proc.stop()
