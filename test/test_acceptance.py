"""Safe to act on (issue 38): a model moves the arm only once accepted; its checks, who decided,
rollback, and compensation that is whole or nothing."""

import json
import re

import numpy as np
import pytest

from robot_phm.assessment.acceptance import failed_checks, model_checks
from robot_phm.assessment.compensation import compensate_joints
from robot_phm.cli import main
from robot_phm.kinematics import load_robot
from robot_phm.model import layout_from_data
from robot_phm.sim.synthetic import realistic_truth, spread_joints
from robot_phm.storage.history import History, HistoryError
from robot_phm.storage.model_file import (StoredModel, active_document, model_of_robot,
                                          model_to_dict)


def _record(**fit):
    base = {"status": "converged", "message": "ok", "chi2_per_dof": 1.05, "condition": 60.0,
            "free_parameters": 84,
            "variance_factors": {"joints": {"factor": 0.9, "estimated": True},
                                 "positions": {"factor": 1.0, "estimated": False}}}
    return {"fit": {**base, **fit}, "change": None}


def test_a_good_fit_passes_and_each_bad_one_fails_its_check():
    assert model_checks(_record())["passed"]
    for fit, name in (({"status": "stalled"}, "converged"), ({"chi2_per_dof": 5.6}, "chi2/dof"),
                      ({"variance_factors": {"positions": {"factor": 5.5, "estimated": True}}},
                       "variance factors"), ({"condition": 5e4}, "identifiable")):
        checks = model_checks(_record(**fit))
        assert not checks["passed"]
        assert [line.split(":")[0] for line in failed_checks(checks)] == [name]
    estimated = {g: {"factor": 2.0, "estimated": True} for g in ("joints", "positions")}
    assert model_checks(_record(chi2_per_dof=4.0, variance_factors=estimated))["passed"]
    moved = _record()
    moved["change"] = {"vs_baseline": {"verdict": {"level": "WARN", "rig_moved": True,
                                                   "message": "the camera or the target moved"}}}
    assert {line.split(":")[0] for line in failed_checks(model_checks(moved))} == {
        "rig unchanged", "no change warning"}


def _model_doc():
    robot = load_robot("ur3")
    q = spread_joints(robot, 40, seed=1, half_range=2.5)
    model = realistic_truth(robot, layout_from_data(q, 2), seed=3)
    return model, q, model_to_dict(StoredModel(model, "pose",
                                               np.eye(model.layout.n_parameters) * 1e-12))


def test_a_candidate_nobody_accepted_moves_nothing():
    """The compensator and the executor used whatever /phm/model carried."""
    model, _, doc = _model_doc()
    with pytest.raises(ValueError, match="not an accepted, active model"):
        model_of_robot(json.dumps(doc), model.robot, "/phm/model")
    active = active_document(doc, {"assessment_id": 3, "action": "accept", "decided_by": "ann",
                                   "time": 1.0})
    assert model_of_robot(json.dumps(active), model.robot, "/phm/model").layout.order == 2


def test_a_loop_is_compensated_whole_or_not_at_all():
    """compensate_joints mixed compensated and nominal points in one loop."""
    model, q, _ = _model_doc()
    inside = q[:5]
    commands, done = compensate_joints(model, inside)
    assert done["applied"] and done["compensated"] == 5 and np.abs(commands - inside).max() > 0
    outside = inside.copy()
    outside[2, 0] = model.layout.joint_upper[0] + 0.3          # one target beyond the range
    commands, done = compensate_joints(model, outside)
    assert not done["applied"] and done["compensated"] == 0 and done["nominal"] == 5
    assert np.array_equal(commands, outside) and "target 2" in done["reason"]


def _history_with(tmp_path, records):
    history = History(tmp_path / "h.sqlite")
    _, _, doc = _model_doc()
    ids = []
    for i, fit in enumerate(records):
        record = {"uid": f"u{i}", "time": 1e9 + i, "stamp": float(i), "robot_id": "r1",
                  "loop_id": f"L{i}", "poses": 30, "accuracy": {
                      "position_3d": {"mean": 1e-4, "std": 1e-5, "max": 2e-4},
                      "orientation": {"mean": 1e-4, "max": 2e-4}},
                  "root_cause": [{"joint": 2}], **_record(**fit)}
        record["checks"] = model_checks(record)
        ids.append(history.add(record, doc))
    return history, ids


def test_accept_and_roll_back_with_who_and_when(tmp_path):
    history, (good, bad, later) = _history_with(tmp_path, [{}, {"status": "stalled"}, {}])
    assert history.active("r1") is None                        # nothing accepted yet
    with pytest.raises(HistoryError, match="never accepted"):
        history.decide(good, "activate", by="ann")
    assert history.decide(good, "accept", by="ann", now=10.0)["assessment_id"] == good
    assert history.decide(later, "accept", by="auto_accept: checks-pass")["assessment_id"] == \
        later
    active = history.decide(good, "activate", by="bob", reason="rolled back", now=30.0)
    assert active["assessment_id"] == good and active["decided_by"] == "bob"
    assert [(d["assessment_id"], d["action"], d["decided_by"])
            for d in history.decisions("r1")] == [(good, "accept", "ann"),
                                                   (later, "accept", "auto_accept: checks-pass"),
                                                   (good, "activate", "bob")]


def test_the_command_line_refuses_a_failed_model_without_a_reason(tmp_path, capsys):
    history, (good, bad) = _history_with(tmp_path, [{}, {"chi2_per_dof": 6.0}])
    db = str(tmp_path / "h.sqlite")
    assert main(["model", "accept", str(bad), "--db", db, "--by", "ann"]) == 2
    assert "checks failed: chi2/dof" in capsys.readouterr().err
    assert main(["model", "accept", str(good), "--db", db, "--by", "ann"]) == 0
    assert main(["model", "accept", str(bad), "--db", db, "--by", "ann",
                 "--reason", "the tracker was noisy that day"]) == 0
    assert main(["model", "activate", str(good), "--db", db, "--by", "bob"]) == 0
    capsys.readouterr()
    assert main(["model", "list", "--db", db]) == 0
    out = capsys.readouterr().out
    assert f"active model assessment {good} (activate by bob)" in out
    assert re.search(rf"{bad} +L1 +accepted +checks FAILED", out)
    assert main(["model", "show", str(bad), "--db", db]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["decisions"][0]["reason"] == "the tracker was noisy that day"


def test_the_auto_accept_policy_accepts_only_models_whose_checks_pass(tmp_path):
    from test_monitoring import feed_loop, load_world

    from robot_phm.monitoring.assess import assess_loop
    from robot_phm.monitoring.monitor import HealthMonitor

    robot, truth, loop = load_world()
    history = History(tmp_path / "h.sqlite")
    records = []
    for i, policy in enumerate(("off", "checks-pass")):
        monitor = HealthMonitor(robot, order=2, min_poses=20)
        feed_loop(monitor, truth, loop, loop_id=f"L{i}", seed=i)
        records.append(assess_loop(monitor, f"L{i}", robot_id="r1", history=history,
                                   now=1e9 + i, accept_policy=policy)[0])
    assert all(r["checks"]["passed"] for r in records), [failed_checks(r["checks"])
                                                          for r in records]
    assert "acceptance" not in records[0]
    assert records[1]["acceptance"]["assessment_id"] == records[1]["assessment_id"]
    assert history.active("r1")["decided_by"] == "auto_accept: checks-pass"



def test_the_three_compensation_figures_are_one_kind_of_number():
    """'full' was the model's 1-sd uncertainty, the other two the estimate's deviation: an arm
    with nothing to compensate read 0 mm before and 0.02 mm after."""
    from dataclasses import replace

    from robot_phm.assessment.compensation import compensation_figures

    model, q, _ = _model_doc()
    flat = replace(model, joint_error_coefficients=np.zeros_like(
        model.joint_error_coefficients))
    n = model.layout.n_parameters
    stored = StoredModel(flat, "pose", np.eye(n) * (2e-5) ** 2)
    figures = compensation_figures(stored, q[:200])
    assert figures["before_m"] > 1e-5
    assert figures["full_m"] == pytest.approx(figures["before_m"], rel=0.05)
    assert figures["constant_m"] == pytest.approx(figures["before_m"], rel=0.05)
    worn = compensation_figures(StoredModel(model, "pose", np.eye(n) * (2e-5) ** 2), q[:200])
    assert worn["full_m"] == pytest.approx(figures["full_m"], rel=0.1)
    assert worn["full_m"] < worn["before_m"]


def test_the_accuracy_figures_keep_the_compliance_compensation_keeps():
    """The figures dropped the model's compliance: an arm that sags 0.1 mrad/Nm read 0 mm."""
    from robot_phm.assessment.health import volume_figures
    from robot_phm.model import JointErrorModel, ParameterLayout

    robot = load_robot("ur3")
    layout = ParameterLayout.from_range(1, -np.pi * np.ones(6), np.pi * np.ones(6),
                                        compliance=True)
    sagging = JointErrorModel(robot, layout, np.zeros(layout.coefficient_shape),
                              joint_compliance=np.full(6, 1e-4))
    q = spread_joints(robot, 50, seed=2, half_range=2.5)
    assert volume_figures(sagging, q)[0]["position_3d"]["mean"] > 1e-5


def test_the_dashboards_show_the_active_model():
    from robot_phm.servers.health_view import HealthBoard
    from robot_phm.servers.opcua import flatten

    board = HealthBoard()
    board.update("health_estimator: active model", 0, "assessment 12: accept by ann", "ur3-a",
                 {"assessment_id": "12", "age_s": "3600.0", "decided_by": "ann",
                  "checks_passed": "true"})
    health = board.snapshot()["ur3-a"]
    assert health.active_model["assessment_id"] == 12 and health.active_model["age"] == 3600
    flat = flatten(health)
    assert flat["ActiveModel.AssessmentId"] == 12 and flat["ActiveModel.ChecksPassed"] is True
    assert flat["ActiveModel.DecidedBy"] == "ann"
