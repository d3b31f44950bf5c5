"""Only the accepted model moves the arm, measured live (issue 38): the estimator, the
compensator, the simulated bridge and the compensated loop executor as real processes over a real
history. A loop whose target mount was knocked half-way is assessed and refused (its checks fail,
the automatic policy and the service both refuse it); the compensator and the executor keep the
active model; an operator accepts a good one and the next compensated loop commands it; a
rollback puts the old one back on /phm/model and in the compensator; a candidate sent on /phm/model by anyone is refused.
Check loops (issue 42) against the accepted model, live: the arm as it is passes, a worn joint 2
(joint 3's zero offset) is found and named, both stored; the executor runs its check loop nominal and, when a check
fires, the full loop at once."""

import json
from dataclasses import replace

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import String
from std_srvs.srv import Trigger

from robot_phm.assessment.acceptance import failed_checks
from robot_phm.assessment.compensation import compensate_joints, model_digest
from robot_phm.cli import main
from robot_phm.io import topics
from robot_phm.monitoring.assess import assess_loop
from robot_phm.monitoring.monitor import HealthMonitor
from robot_phm.nodes.common import LATCHED, LATCHED_LISTENER
from robot_phm.planning import save_loop
from robot_phm.storage.history import History
from robot_phm.storage.model_file import model_from_dict

from ros_helpers import LoopFeed, NodeProcess
from test_cell_graph import GraphProbe, _bridge, _executor
from test_monitoring import feed_loop, load_world


def _good_assessments(db, robot, truth, loop):
    """Two real assessments of robot r1's arm as it is (candidates); the models and ids."""
    history, out = History(db), []
    for i in range(2):
        monitor = HealthMonitor(robot, order=2, min_poses=20)
        feed_loop(monitor, truth, loop, loop_id=f"L{i}", seed=i)
        record, stored = assess_loop(monitor, f"L{i}", robot_id="r1", history=history,
                                     now=1e9 + i)
        assert failed_checks(record["checks"]) == [], record["checks"]
        out.append((record["assessment_id"], stored.model))
    history.close()
    return out


def test_a_refused_model_moves_nothing_and_the_accepted_one_does(ros, tmp_path):
    robot, truth, loop = load_world()
    db = str(tmp_path / "h.sqlite")
    (first, first_model), (second, second_model) = _good_assessments(db, robot, truth, loop)
    assert main(["model", "accept", str(first), "--db", db, "--by", "ann"]) == 0

    short = replace(loop, poses=[replace(p, dwell=0.3) for p in loop.poses[:3]])
    short.cell = str(loop.cell_path().resolve())
    loop_file = save_loop(short, tmp_path / "check_loop.yaml")
    procs = [NodeProcess("health_estimator", {"data_dir": str(tmp_path / "est"), "history": db,
                                              "robot_id": "r1", "min_poses": 20,
                                              "auto_accept": "checks-pass",
                                              "history_retry_s": 0.5}, tmp_path, "estimator"),
             NodeProcess("compensator", {}, tmp_path)]
    try:
        probe = GraphProbe(ros)
        feed = LoopFeed(ros, probe.node, robot.joint_names)
        models, statuses, records = [], {}, []
        probe.node.create_subscription(String, topics.MODEL,
                                       lambda m: models.append(json.loads(m.data)),
                                       LATCHED_LISTENER)
        probe.node.create_subscription(String, topics.ASSESSMENT,
                                       lambda m: records.append(json.loads(m.data)), 10)

        def on_diagnostics(msg):
            for s in msg.status:
                statuses[s.name.split(": ", 1)[-1]] = (s.message,
                                                       {v.key: v.value for v in s.values})
        probe.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diagnostics, 10)

        def active_is(assessment_id, model):
            return (models and models[-1]["acceptance"]["assessment_id"] == assessment_id
                    and statuses.get("compensation", ("",))[0].startswith(
                        f"model {model_digest(model)}"))

        def compensated_loop(model):
            """Run the executor's compensated loop; assert it commanded `model`'s joints."""
            assert ros.spin_until(lambda: statuses.get("loop", ("", {}))[1].get(
                "compensated") == f"model {model_digest(model)}", 30.0), statuses.get("loop")
            probe.events.clear()
            probe.windows.clear()
            result = probe.call(ros, "/loop_executor/run")
            assert result.success, result.message + procs[3].tail()
            assert ros.spin_until(lambda: probe.event("complete") or probe.event("aborted"),
                                  60.0), procs[3].tail()
            assert probe.event("complete"), probe.events
            compensation = probe.event("started")["compensation"]
            assert compensation["applied"] and compensation["model"] == model_digest(model)
            expected, _ = compensate_joints(model, short.joints)
            assert np.abs(expected - short.joints).max() > 1e-5      # it moves the arm
            np.testing.assert_allclose([w["joints"] for w in probe.windows], expected,
                                       atol=1e-12)
            np.testing.assert_allclose([w["nominal_joints"] for w in probe.windows],
                                       short.joints, atol=1e-12)

        assert ros.spin_until(lambda: active_is(first, first_model) and feed.connected()
                              and "active model" in statuses, 60.0), (
            "".join(p.tail() for p in procs))
        assert statuses["active model"][0].startswith(f"assessment {first}: accept by ann")

        # The target mount is knocked (2 mm) half-way through a loop: assessed, then refused.
        knocked_target = truth.flange_from_target.copy()
        knocked_target[:3, 3] += [2e-3, 0.0, 0.0]
        knocked = replace(truth, flange_from_target=knocked_target)
        feed.event("started", "K1", 0.0)
        t = 0.5
        for i, pose in enumerate(loop.poses):
            arm = truth if i < len(loop.poses) // 2 else knocked
            t = feed.window("K1", i, pose.joints, arm.camera_from_target(pose.joints[None])[0], t)
        feed.event("complete", "K1", t)
        assert ros.spin_until(lambda: any(r.get("loop_id") == "K1" for r in records), 90.0), \
            procs[0].tail()
        record = next(r for r in records if r.get("loop_id") == "K1")
        assert "checks" in record, (record, procs[0].tail())
        failed = {c["name"] for c in record["checks"]["checks"] if not c["ok"]}
        assert {"rig unchanged", "variance factors"} <= failed, record["checks"]
        service = probe.node.create_client(Trigger, "/health_estimator/accept_latest")
        assert ros.spin_until(service.service_is_ready, 10.0)
        future = service.call_async(Trigger.Request())
        assert ros.spin_until(future.done, 10.0)
        assert not future.result().success
        assert "checks failed" in future.result().message
        ros.spin_until(lambda: False, 1.5)              # three of the estimator's polls
        assert active_is(first, first_model), (models[-1:], statuses)

        # Check loops: ten of the loop's poses tested against the accepted model (first).
        worn = truth.joint_error_coefficients.copy()
        worn[1, 5, 0] += 2e-4                # E2 ez T0: joint 3's zero offset, ~0.1 mm at the TCP
        for loop_id, arm, t in (("C1", truth, 100.0), ("C2", truth.with_coefficients(worn),
                                                       200.0)):
            feed.event("started", loop_id, t, loop_kind="check")
            for i, pose in enumerate(loop.poses[:10]):
                t = feed.window(loop_id, i, pose.joints,
                                arm.camera_from_target(pose.joints[None])[0], t + 0.1)
            feed.event("complete", loop_id, t)
            assert ros.spin_until(lambda: any(r.get("loop_id") == loop_id for r in records),
                                  60.0), procs[0].tail()
        c1, c2 = (next(r for r in records if r.get("loop_id") == k) for k in ("C1", "C2"))
        assert c1["kind"] == "check" and c1["poses"] == 10, c1
        assert c1["check"]["assessment_id"] == first and c1["check"]["verdict"]["level"] == "OK"
        assert c2["check"]["verdict"]["level"] == "WARN", c2["check"]["verdict"]
        cause = c2["check"]["verdict"]["cause"]
        assert cause["component"].startswith("zero offset") and 3 in [
            cause["joint"], *cause["or_joints"]], cause
        assert 0 < c1["detectable_95_tcp_m"] < 1e-3
        assert ros.spin_until(lambda: statuses.get("check", ("", {}))[1].get(
            "check_loop_id") == "C2", 10.0), statuses.get("check")
        assert "joint 3" in statuses["check"][0]
        stored = History(db, create=False, writable=False).checks("r1")
        assert [(c["loop_id"], c["level"]) for c in stored] == [("C1", "OK"), ("C2", "WARN")]
        # A check gives no model: the active one and the assessments are as they were.
        assert active_is(first, first_model)

        # The cell's arm starts only now: its joint states must not mix with the loop above's.
        check = replace(short, settings={**short.settings, "kind": "check"})
        check_file = save_loop(check, tmp_path / "a_check.yaml")
        procs += [_bridge(tmp_path, short.poses[0].joints),
                  _executor(tmp_path, loop_file, compensated=True,
                            check_loop_file=str(check_file))]
        assert ros.spin_until(lambda: probe.joints, 60.0), procs[2].tail() + procs[3].tail()
        # The refused model moves nothing: the executor would compensate with the active one.
        assert ros.spin_until(lambda: statuses.get("loop", ("", {}))[1].get(
            "compensated") == f"model {model_digest(first_model)}", 30.0), statuses.get("loop")

        # An operator accepts the other good model; the next compensated loop commands it.
        assert main(["model", "accept", str(record["assessment_id"]), "--db", db]) == 2
        assert main(["model", "accept", str(second), "--db", db, "--by", "bob"]) == 0
        assert ros.spin_until(lambda: active_is(second, second_model), 20.0), (
            models[-1:], statuses, procs[0].tail())
        assert models[-1]["acceptance"]["decided_by"] == "bob"
        compensated_loop(second_model)

        # The executor's check loop runs nominal (it tests the model at the joints read); a
        # check that fires makes the full loop run at once.
        probe.events.clear()
        result = probe.call(ros, "/loop_executor/check")
        assert result.success and result.message.startswith("a_check-"), result.message
        assert ros.spin_until(lambda: probe.event("complete") or probe.event("aborted"),
                              60.0), procs[3].tail()
        started = probe.event("started")
        assert started["loop_kind"] == "check" and started["loop_file"] == "a_check.yaml"
        assert started["compensation"] is None and probe.event("complete")
        probe.events.clear()
        fired = probe.node.create_publisher(String, topics.ASSESSMENT, 10)
        assert ros.spin_until(lambda: fired.get_subscription_count() >= 2, 10.0)
        fired.publish(String(data=json.dumps({
            "kind": "check", "loop_id": started["loop_id"],
            "check": {"verdict": {"level": "WARN", "message": "joint 2 changed"}}})))
        assert ros.spin_until(lambda: probe.event("started"), 30.0), procs[3].tail()
        assert probe.event("started")["loop_kind"] == "full"

        # Rollback: the old model is back on /phm/model, in the compensator (the executor
        # takes what /phm/model carries, as the step above showed).
        assert main(["model", "activate", str(first), "--db", db, "--by", "cy",
                     "--reason", "roll back"]) == 0
        assert ros.spin_until(lambda: active_is(first, first_model)
                              and statuses["active model"][1].get("decided_by") == "cy",
                              20.0), statuses

        # A candidate sent by anyone on /phm/model is refused; the active model stays in use.
        candidate = History(db, create=False, writable=False).record(second)[1]
        assert model_from_dict(candidate).model is not None
        pub = probe.node.create_publisher(String, topics.MODEL, LATCHED)
        pub.publish(String(data=json.dumps(candidate)))
        assert ros.spin_until(lambda: statuses["compensation"][1].get("bad models") == "1",
                              10.0), statuses
        assert statuses["compensation"][0].startswith(f"model {model_digest(first_model)}")
        assert "not an accepted, active model" in statuses["compensation"][0]
        assert all(p.alive() for p in procs)
    finally:
        for proc in procs:
            proc.stop()
