"""Only the accepted model acts, live (issue 38): the estimator and the compensator as real
processes over a real history; a candidate moves nothing, an operator's acceptance reaches the
compensator, a rollback puts the old model back, a candidate sent on /phm/model is refused."""

import json

from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import String

from robot_phm.assessment.compensation import model_digest
from robot_phm.cli import main
from robot_phm.io import topics
from robot_phm.monitoring.assess import assess_loop
from robot_phm.monitoring.monitor import HealthMonitor
from robot_phm.nodes.common import LATCHED, LATCHED_LISTENER
from robot_phm.storage.history import History
from robot_phm.storage.model_file import model_from_dict

from ros_helpers import NodeProcess
from test_monitoring import feed_loop, load_world


def _two_assessments(db):
    """Two real assessments of robot r1 (the arm as is, then worn), candidates both."""
    robot, truth, loop = load_world()
    c = truth.joint_error_coefficients.copy()
    c[1, 5, 1] += 2e-4
    history, ids, digests = History(db), [], []
    for i, arm in enumerate((truth, truth.with_coefficients(c))):
        monitor = HealthMonitor(robot, order=2, min_poses=20)
        feed_loop(monitor, arm, loop, loop_id=f"L{i}", seed=i)
        record, stored = assess_loop(monitor, f"L{i}", robot_id="r1", history=history,
                                     now=1e9 + i)
        ids.append(record["assessment_id"])
        digests.append(model_digest(stored.model))
    history.close()
    return ids, digests


def test_an_operators_acceptance_and_rollback_reach_the_compensator(ros, tmp_path):
    db = str(tmp_path / "h.sqlite")
    (first, second), (digest_first, digest_second) = _two_assessments(db)
    estimator = NodeProcess("health_estimator", {"data_dir": str(tmp_path / "est"),
                                                 "history": db, "robot_id": "r1",
                                                 "history_retry_s": 0.5}, tmp_path)
    compensator = NodeProcess("compensator", {}, tmp_path)
    try:
        probe = ros.node("active_probe")
        models, statuses = [], {}
        probe.create_subscription(String, topics.MODEL,
                                  lambda m: models.append(json.loads(m.data)), LATCHED_LISTENER)

        def on_diagnostics(msg):
            for s in msg.status:
                statuses[s.name.split(": ", 1)[-1]] = (s.message,
                                                       {v.key: v.value for v in s.values})
        probe.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diagnostics, 10)
        assert ros.spin_until(lambda: "active model" in statuses and "compensation" in statuses,
                              60.0), estimator.tail() + compensator.tail()
        assert statuses["active model"][0].startswith("no accepted model")
        assert not models                                  # a candidate is not published

        def active_is(assessment_id, digest):
            return (models and models[-1]["acceptance"]["assessment_id"] == assessment_id
                    and statuses["compensation"][0].startswith(f"model {digest}"))

        # The worn arm's model fails "no change warning": accepted knowingly, with the reason.
        assert main(["model", "accept", str(second), "--db", db, "--by", "ann"]) == 2
        assert main(["model", "accept", str(second), "--db", db, "--by", "ann",
                     "--reason", "the arm changed; this model is its state now"]) == 0
        assert ros.spin_until(lambda: active_is(second, digest_second), 20.0), (
            models[-1:], statuses, estimator.tail())
        assert models[-1]["acceptance"]["decided_by"] == "ann"
        assert main(["model", "accept", str(first), "--db", db, "--by", "ann"]) == 0
        assert ros.spin_until(lambda: active_is(first, digest_first), 20.0), statuses
        assert main(["model", "activate", str(second), "--db", db, "--by", "bob",
                     "--reason", "roll back"]) == 0
        assert ros.spin_until(lambda: active_is(second, digest_second)
                              and statuses["active model"][1].get("decided_by") == "bob",
                              20.0), statuses
        # A candidate sent by anyone on /phm/model is refused; the active model stays in use.
        candidate = History(db, create=False, writable=False).record(first)[1]
        assert model_from_dict(candidate).model is not None
        pub = probe.create_publisher(String, topics.MODEL, LATCHED)
        pub.publish(String(data=json.dumps(candidate)))
        assert ros.spin_until(lambda: statuses["compensation"][1].get("bad models") == "1",
                              10.0), statuses
        assert statuses["compensation"][0].startswith(f"model {digest_second}")
        assert "not an accepted, active model" in statuses["compensation"][0]
        assert estimator.alive() and compensator.alive()
    finally:
        estimator.stop()
        compensator.stop()
