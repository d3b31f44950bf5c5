"""The check loop: a short loop's measurements tested against the accepted model, and its plan."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from robot_phm.assessment.change import Fit, verdict
from robot_phm.assessment.change import component_hypotheses
from robot_phm.assessment.check import (check_test, detectable_changes, reading_covariance,
                                        tcp_per_unit)
from robot_phm.io.config_file import config_path
from robot_phm.kinematics.se3 import make_transform, so3_exp
from robot_phm.model import ERROR_COMPONENTS, layout_from_data
from robot_phm.monitoring.workflow import calibrate, evaluation_joints
from robot_phm.planning import PlanSettings, load_cell, load_loop
from robot_phm.planning.check_loop import ARRIVAL_S, CHECK_SIGMAS, plan_check, tour
from robot_phm.planning.collision import CollisionWorld
from robot_phm.planning.segments import Singularity, verify_loop
from robot_phm.sim.synthetic import make_measurements
from robot_phm.sim.truth import load_sim_truth

ROBOT_PHM = str(Path(sys.executable).parent / "robot-phm")
# The chain's noise per pose, as the check loop is planned for.
SIGMAS = dict(zip(("sigma_joint", "sigma_position", "sigma_rotation"), CHECK_SIGMAS))


@pytest.fixture(scope="module")
def bench():
    """The short loop's accepted models (fits of the sim truth) and a check loop of its poses."""
    full = load_loop(config_path("ur3_loop_short.yaml"))
    cell = load_cell(full.cell_path())
    q = full.joints
    truth = load_sim_truth(config_path("sim_truth.yaml"), cell).model(cell.robot).in_layout(
        layout_from_data(q, 2))
    # The readings' noise is known exactly here (stated as drawn): the statistic is chi2, and
    # its calibration is that of the model's covariance (an estimated noise scale makes it F:
    # bench check draws that case over many baselines).
    fits = []
    for seed in range(3):
        data = make_measurements(truth, q, seed=seed, **SIGMAS)
        stored, _, _ = calibrate(cell.robot, data.measurements, 2)
        fits.append(Fit(stored.model, stored.covariance, None))
    q_eval = evaluation_joints(truth)
    motion = PlanSettings().motion(cell)
    plan = plan_check(cell, full, 40.0, motion, q_eval)
    return {"full": full, "cell": cell, "truth": truth, "fits": fits, "plan": plan,
            "q_eval": q_eval, "motion": motion}


def _check(fit, truth, q, seed):
    return check_test(fit, make_measurements(truth, q, seed=seed, **SIGMAS).measurements)


def test_without_change_the_checks_p_values_are_uniform(bench):
    q = bench["plan"].loop.joints
    tests = [_check(fit, bench["truth"], q, 1000 + 100 * k + i)
             for k, fit in enumerate(bench["fits"]) for i in range(40)]
    omnibus = np.array([t["arm"]["omnibus_p_value"] for t in tests])
    rig = np.array([t["rig"]["p_value"] for t in tests])
    # The model's own uncertainty is in the statistic: without it (covariance zero) the
    # same checks would read the accepted fit's errors as changes.
    assert stats.kstest(omnibus, "uniform").pvalue > 1e-3, np.sort(omnibus)[:10]
    assert stats.kstest(rig, "uniform").pvalue > 1e-3, np.sort(rig)[:10]
    assert np.mean([t["arm"]["changed"] for t in tests]) <= 0.04
    assert tests[0]["kind"] == "check" and tests[0]["poses"] == len(q)
    blind = Fit(bench["fits"][0].model, 0 * bench["fits"][0].covariance,
                bench["fits"][0].noise_dof)
    blind_p = [_check(blind, bench["truth"], q, 5000 + i)["arm"]["omnibus_p_value"]
               for i in range(40)]
    assert stats.kstest(blind_p, "uniform").pvalue < stats.kstest(omnibus[:40],
                                                                  "uniform").pvalue


def test_a_changed_joint_is_found_and_named_and_a_moved_camera_is_the_rig(bench):
    q, truth, fit = bench["plan"].loop.joints, bench["truth"], bench["fits"][0]
    c = truth.joint_error_coefficients.copy()
    c[1, ERROR_COMPONENTS.index("ez"), 1] += 5e-5          # joint 2's ez T1: ~10 um at the TCP
    worn = truth.with_coefficients(c)
    test = _check(fit, worn, q, 7)
    v = verdict(test)
    assert test["arm"]["changed"] and v["arm_changed"], test["arm"]
    assert v["cause"]["joint"] == 2 and v["cause"]["component"].startswith("ez T1"), v
    bump = make_transform(so3_exp(np.array([1e-3, 0.0, 0.0])), np.array([0.0, 1e-3, 0.0]))
    moved = truth.__class__(truth.robot, truth.layout, truth.joint_error_coefficients,
                            bump @ truth.camera_from_base, truth.flange_from_target)
    test = _check(fit, moved, q, 8)
    v = verdict(test)
    assert v["rig_moved"] and not v["arm_changed"], v["message"]
    # Poses beyond the range the model was fitted on: refused, with the joint and the way out.
    far = q.copy()
    far[:, 0] += 0.5
    with pytest.raises(ValueError, match="reaches joint 1 .* beyond the range"):
        _check(fit, truth, far, 9)


def test_a_check_loop_fits_its_budget_and_every_move_is_verified(bench):
    plan, cell = bench["plan"], bench["cell"]
    loop = plan.loop
    assert 3 <= len(loop.poses) < len(bench["full"].poses)
    assert loop.settings["kind"] == "check" and loop.scores["closed_tour"]
    assert plan.robot_time_s <= 40.0
    # Every pose is one of the full loop's, joints literally (the model's angles).
    full_q = bench["full"].joints
    assert all(np.min(np.abs(full_q - p.joints).max(axis=1)) < 1e-12 for p in loop.poses)
    # The time is the executor's: moves + settle + dwell, the move to the first from the last.
    closed = [loop.poses[-1], *loop.poses]
    full = bench["full"].poses
    with CollisionWorld(cell) as world:
        problems, times = verify_loop(world, Singularity(), bench["motion"], closed)
        # ... entered from where a full loop leaves the arm, left to where the next one starts
        # (a check in the demo was once stopped by a collision on the way in).
        entry, _ = verify_loop(world, Singularity(), bench["motion"], [full[-1], loop.poses[0]])
        leave, _ = verify_loop(world, Singularity(), bench["motion"], [loop.poses[-1], full[0]])
    assert not problems, problems
    assert loop.settings["entered_from"] and not entry, entry
    assert loop.settings["leaves_to"] and not leave, leave
    assert np.allclose(times[1:], [p.move_time for p in loop.poses], atol=1e-3)
    inward = max(loop.poses[0].move_time,
                 bench["motion"].joint_move_time(full[-1].joints, loop.poses[0].joints))
    assert plan.robot_time_s == pytest.approx(
        inward + sum(p.move_time for p in loop.poses[1:])
        + sum(p.dwell + 0.3 + ARRIVAL_S for p in loop.poses), abs=1e-6)
    # What it could miss, per cause, from the same statistic as the check.
    found = plan.detectable
    assert found["worst_tcp_m"] == max(c["tcp_m"] for c in found["causes"])
    assert 0 < found["causes"][-1]["tcp_m"] < found["worst_tcp_m"] < 1e-3


def test_the_predicted_detectable_size_is_what_the_check_finds(bench):
    """A cause changed by its predicted 95 % size is found in about 95 % of checks (at least:
    the prediction is a lower bound), and at half that size in fewer. Against a model known
    exactly: against a fitted one the power depends on that fit's own error along the cause
    (the prediction is the power over fits; bench check measures that)."""
    plan, truth, fit = bench["plan"], bench["truth"], bench["fits"][0]
    exact = Fit(truth, fit.covariance * 1e-8, None)
    q = plan.loop.joints
    meas = make_measurements(truth, q, seed=0, **SIGMAS).measurements
    found = detectable_changes(exact, q, reading_covariance(truth, meas), bench["q_eval"])
    hyps = [h for j in range(1, 7) for h in component_hypotheses(truth.layout, j)]
    units = dict(zip(((h.joint, h.name) for h in hyps), tcp_per_unit(truth, hyps,
                                                                      bench["q_eval"])))
    for cause in (found["causes"][0], found["causes"][len(found["causes"]) // 2]):
        hyp = next(h for h in hyps if (h.joint, h.name) == (cause["joint"], cause["component"]))
        rates = []
        for factor in (1.0, 0.5):
            c = truth.joint_error_coefficients.copy().reshape(-1)
            c[hyp.indices[0]] += factor * cause["tcp_m"] / units[hyp.joint, hyp.name]
            changed = truth.with_coefficients(c.reshape(truth.joint_error_coefficients.shape))
            rates.append(np.mean([_check(exact, changed, q, 9000 + i)["arm"]["changed"]
                                  for i in range(40)]))
        assert rates[0] >= 0.85 and rates[1] < rates[0], (cause, rates)


def test_a_tour_is_closed_and_never_longer_than_nearest_neighbour():
    rng = np.random.default_rng(3)
    points = rng.uniform(size=(12, 2))
    times = np.linalg.norm(points[:, None] - points[None], axis=2)
    order, length = tour(times)
    assert sorted(order) == list(range(12))
    assert length == pytest.approx(sum(times[order[k - 1], order[k]] for k in range(12)))
    nn, left = [0], set(range(1, 12))
    while left:
        nn.append(min(left, key=lambda j: times[nn[-1], j]))
        left.remove(nn[-1])
    assert length <= sum(times[nn[k - 1], nn[k]] for k in range(12)) + 1e-12
    edge = (order[0], order[1])
    times[edge] = times[edge[::-1]] = np.inf          # a move that collides
    order, length = tour(times)
    used = {frozenset((order[k - 1], order[k])) for k in range(12)}
    assert frozenset(edge) not in used and np.isfinite(length)


def test_plan_check_from_the_command_line(tmp_path):
    out = tmp_path / "check.yaml"
    done = subprocess.run([ROBOT_PHM, "plan", "--check", "--budget", "30", "--loop",
                           str(config_path("ur3_loop_short.yaml")), "--out", str(out),
                           "--sigmas", "2e-5", "2e-5", "2.4e-4"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "s of robot time (budget 30 s" in done.stdout and "finds at 95 %" in done.stdout
    loop = load_loop(out)
    assert loop.settings["kind"] == "check" and loop.scores["run_time_s"] <= 30
    assert loop.settings["sigmas"]["position_m"] == 2e-5
    bad = subprocess.run([ROBOT_PHM, "plan", "--check", "--budget", "2", "--loop",
                          str(config_path("ur3_loop_short.yaml")), "--out", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "at least 3 poses" in bad.stderr, bad.stderr


def test_checks_run_often_and_the_full_loop_when_due_or_when_a_check_fired():
    from robot_phm.planning.executor import due_loop

    def due(now, last_full, last_check, pending=False, has_check=True, full=3600.0):
        return due_loop(now, full_period=full, check_period=300.0, last_full=last_full,
                        last_check=last_check, full_pending=pending, has_check=has_check)

    assert due(0.0, None, None) == "full"                 # nothing run yet: the full loop
    assert due(100.0, 0.0, None) == "check"
    assert due(200.0, 0.0, 100.0) is None                 # the check ran 100 s ago
    assert due(400.0, 0.0, 100.0) == "check"
    assert due(410.0, 0.0, 400.0, pending=True) == "full"  # a check fired: at once
    assert due(3700.0, 0.0, 3600.0) == "full"             # the full loop's period wins
    assert due(100.0, 0.0, None, has_check=False) is None
    assert due(100.0, None, None, full=0.0) == "check"    # checks only; full loops on request


def test_a_recorded_check_loop_replays_against_the_historys_accepted_model(tmp_path):
    """The sample run's loop, recorded as a check loop: replay tests it against the history's
    accepted model, or says why it cannot; it never becomes an assessment."""
    import json as json_

    from robot_phm.io import topics
    from robot_phm.io.bag import McapRecorder, read_messages, typestore
    from robot_phm.io.config_file import sample_bag
    from robot_phm.kinematics import load_robot
    from robot_phm.monitoring.replay import replay_bag
    from robot_phm.storage.history import History

    robot = load_robot("ur3")
    history = History(tmp_path / "h.sqlite")
    (record,), _ = replay_bag(sample_bag(), robot, robot_id="ur3-sim", history=history)
    store = typestore()
    bag = tmp_path / "check.mcap"
    writer = McapRecorder(bag)
    for topic, typename, log_time, msg, data in read_messages(sample_bag(), None, raw=True):
        if topic == topics.LOOP_STATUS:
            event = json_.loads(msg.data)
            if event["event"] == "started":
                event["loop_kind"] = "check"
            msg.data = json_.dumps(event)
            data = bytes(store.serialize_cdr(msg, typename))
        writer.write(topic, typename, data, log_time)
    writer.close()
    records, info = replay_bag(bag, robot, robot_id="ur3-sim")     # no history: not tested
    assert records == [] and "give --history" in info["checks"][0]["skipped"]
    history.decide(record["assessment_id"], "accept", by="test")
    records, info = replay_bag(bag, robot, robot_id="ur3-sim", history=history)
    assert records == []
    (check,) = info["checks"]
    assert check["kind"] == "check" and check["check"]["assessment_id"] == record["assessment_id"]
    assert check["poses"] == record["poses"]
    assert [c["loop_id"] for c in history.checks("ur3-sim")] == [check["loop_id"]]
