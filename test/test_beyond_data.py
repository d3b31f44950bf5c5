"""A model right beyond its data: the order chosen by the data, bounded and honest outside the
measured ranges, validated on poses it never saw (issue 37's "Why", line by line)."""

import re
from dataclasses import replace

import numpy as np
import pytest

from robot_phm.assessment.validation import validate
from robot_phm.cli import main
from robot_phm.estimation import fit_transforms
from robot_phm.estimation.selection import Candidate, kfold, one_standard_error
from robot_phm.io.csv_io import measurements_to_csv
from robot_phm.kinematics.se3 import make_transform, so3_exp
from robot_phm.model import ParameterLayout, joint_error_twists, loop_residual
from robot_phm.model.extrapolation import extrapolation_sigma
from robot_phm.monitoring.workflow import assess, calibrate, prediction_rms
from robot_phm.sim.synthetic import make_measurements, realistic_truth

NOISE = {"sigma_joint": 2e-5, "sigma_position": 1.5e-5, "sigma_rotation": 5e-5}


def _user_sets(robot, n=40, seed=4, kind="pose"):
    """A user's set: n poses in 40 % of each joint's range; another session's poses over the
    whole joint space, its instrument elsewhere."""
    lower, upper = np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi)
    truth = realistic_truth(robot, ParameterLayout.from_range(3, lower, upper), seed=seed)
    rng = np.random.default_rng(seed)
    centre = lower + (upper - lower) * rng.uniform(0.3, 0.7, size=robot.n_joints)
    q_cal = centre + 0.2 * (upper - lower) * (2 * rng.random((n, robot.n_joints)) - 1)
    cal = make_measurements(truth, q_cal, kind=kind, seed=seed + 1, **NOISE).measurements
    moved = replace(truth, camera_from_base=truth.camera_from_base @ make_transform(
        so3_exp(np.array([0.0, 0.1, 0.3])), np.array([0.1, 0.2, 0.0])))
    q_other = lower + (upper - lower) * rng.random((300, robot.n_joints))
    other = make_measurements(moved, q_other, kind=kind, seed=seed + 2, **NOISE).measurements
    return truth, cal, other


@pytest.fixture(scope="module")
def user_sets(kr6):
    return _user_sets(kr6)


@pytest.fixture(scope="module")
def csvs(user_sets, tmp_path_factory):
    _, cal, other = user_sets
    folder = tmp_path_factory.mktemp("sets")
    measurements_to_csv(folder / "cal.csv", cal.stamps, cal.joints, cal.measured)
    measurements_to_csv(folder / "other.csv", other.stamps, other.joints, other.measured)
    return folder


@pytest.fixture(scope="module")
def auto_model(csvs):
    """model.json of `calibrate` on its defaults, and what it printed."""
    import contextlib
    import io

    out, printed = csvs / "auto.json", io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["calibrate", str(csvs / "cal.csv"), "--robot", "kuka_kr6_r900.urdf",
                     "--out", str(out)]) == 0
    return out, printed.getvalue()


def test_the_default_model_predicts_another_session_better_than_the_nominal_arm(csvs, capsys,
                                                                               auto_model):
    """The default was K = 2 with 102 free parameters: worse than not calibrating at all."""
    out, printed = auto_model
    assert "<- chosen" in printed and "CV RMS" in printed           # the table and the choice
    assert main(["validate", str(out), str(csvs / "other.csv")]) == 0
    printed = capsys.readouterr().out
    rows = {tuple(line.split()[:2]): float(line.split()[3]) for line in printed.splitlines()
            if line.split()[:1] in (["model"], ["nominal"])
            and line.split()[1] in ("all", "inside", "outside")}
    assert rows[("model", "all")] < rows[("nominal", "all")]


def test_model_json_keeps_the_candidates_and_the_choice(auto_model):
    import json

    fit = json.loads(auto_model[0].read_text())["fit"]
    selection = fit["order_selection"]
    assert sum(row["chosen"] for row in selection["candidates"]) == 1
    assert Candidate.from_dict(selection["chosen"]).order == fit["order"]
    assert len(fit["validity_range_rad"]) == 6


def test_validate_exits_1_when_the_model_is_worse_than_nominal(csvs, capsys):
    out = csvs / "k2.json"
    main(["calibrate", str(csvs / "cal.csv"), "--robot", "kuka_kr6_r900.urdf", "--order", "2",
          "--out", str(out)])
    capsys.readouterr()
    assert main(["validate", str(out), str(csvs / "other.csv")]) == 1
    assert "worse than the nominal arm" in capsys.readouterr().err


def test_before_is_the_nominal_arm_with_its_transforms_fitted(user_sets, kr6):
    """"before" was the closed-form start: it flattered the model 3.5x on a real set."""
    _, cal, _ = user_sets
    stored, result, summary = calibrate(kr6, cal, 0)
    nominal = fit_transforms(cal, kr6)
    assert summary["prediction_rms_before_m"] == pytest.approx(
        prediction_rms(nominal, cal.joints, cal.measured))
    assert np.allclose(summary["nominal"]["flange_from_target"], nominal.flange_from_target)


def test_one_status_line_says_what_converged_means(csvs, capsys):
    main(["calibrate", str(csvs / "cal.csv"), "--robot", "kuka_kr6_r900.urdf", "--order", "0",
          "--out", str(csvs / "k0.json")])
    status = [line for line in capsys.readouterr().out.splitlines()
              if line.startswith("status:")]
    assert len(status) == 1
    assert re.fullmatch(r"status: converged: the Gauss-Newton step left moves the parameters "
                        r"by \S+ sigma, below 0\.001 \(\d+ Gauss-Newton iterations over \d+ "
                        r"fit\(s\) .*\)", status[0]), status[0]


def test_a_group_kept_at_its_given_sigma_says_why_and_what_it_changes(kr6):
    """"kept as given: these data cannot tell it from the other groups" while chi2/dof was 5."""
    from robot_phm.cli.model import _variance_line

    truth = realistic_truth(kr6, ParameterLayout.from_range(1, kr6.lower, kr6.upper))
    q = np.random.default_rng(0).uniform(-1, 1, (12, 6))
    meas = make_measurements(truth, q, kind="point", seed=1, **NOISE).measurements
    _, result, summary = calibrate(kr6, meas, 0)
    kept = {g: v for g, v in summary["variance_factors"].items() if not v["estimated"]}
    assert kept and all(v["kept_because"] for v in kept.values())
    group, vc = next(iter(kept.items()))
    line = _variance_line(group, vc, (1e-5, "m"), chi2_per_dof=5.5)
    assert vc["kept_because"] in line and "chi2/dof 5.5" in line and "not known" in line


def test_error_functions_are_held_at_the_edge_of_their_range(kr6):
    """Outside its range a Chebyshev term grew as a polynomial: (2u)^k / 2."""
    layout = ParameterLayout.from_range(3, -np.ones(6), np.ones(6))
    c = np.random.default_rng(1).normal(scale=1e-4, size=layout.coefficient_shape)
    edge = joint_error_twists(layout, c, np.ones((1, 6)))
    far = joint_error_twists(layout, c, 3 * np.ones((1, 6)))
    assert np.allclose(far, edge)
    # ... and the loop's Jacobian by the joints is that of the held function (finite
    # differences beyond the edge)
    from robot_phm.model import JointErrorModel

    model = JointErrorModel(kr6, layout, c)
    q = np.array([[1.5, -1.2, 1.3, 2.0, -1.5, 1.2]])
    target = model.camera_from_target(q)[:, :3, 3]
    jac = loop_residual(model, q, target).d_joints[0]
    step = 1e-6
    for j in range(6):
        dq = np.zeros((1, 6))
        dq[0, j] = step
        numeric = (loop_residual(model, q + dq, target, jacobians=False).f
                   - loop_residual(model, q - dq, target, jacobians=False).f)[0] / (2 * step)
        assert np.allclose(jac[:, j], numeric, atol=1e-7)


def test_the_extra_uncertainty_grows_with_the_distance_beyond_the_range():
    layout = ParameterLayout.from_range(2, -np.ones(6), np.ones(6))
    c = np.zeros(layout.coefficient_shape)
    c[1, 5, 1] = 1e-4                               # joint 2's ez: slope 1e-4 rad per rad
    q = np.zeros((4, 6))
    q[:, 1] = [0.5, 1.0, 1.5, 2.0]
    extra = extrapolation_sigma(layout, c, q)[:, 1, 5]
    assert np.allclose(extra, [0.0, 0.0, 0.5e-4, 1.0e-4])


def test_predict_names_the_joints_outside_how_far_and_the_extra_uncertainty(csvs, capsys,
                                                                           auto_model):
    joints = csvs / "joints.csv"
    joints.write_text("q1,q2,q3,q4,q5,q6\n0.5,-1.0,1.0,-1.0,0.2,0.0\n"
                      "0.5,-1.0,1.0,2.5,0.2,0.0\n")
    assert main(["predict", str(auto_model[0]), str(joints), "--out",
                 str(csvs / "p.csv")]) == 0
    err = capsys.readouterr().err
    assert "joint 4 (joint_a4): 1 row(s) beyond the model's range" in err
    assert re.search(r"up to \d+\.\d deg", err) and "extra position uncertainty" in err


def test_calibrate_says_the_range_is_the_datas_and_assess_the_share_beyond(csvs, capsys,
                                                                          user_sets, kr6):
    main(["calibrate", str(csvs / "cal.csv"), "--robot", "kuka_kr6_r900.urdf", "--order", "0",
          "--out", str(csvs / "k0b.json")])
    assert "valid over the joint range the data span" in capsys.readouterr().out
    _, cal, _ = user_sets
    stored, _, _ = calibrate(kr6, cal, Candidate(1, 1e-5).order,
                             candidate=Candidate(1, 1e-5))
    whole = assess(stored)["extrapolation"]["working_volume"]
    assert 0.9 < whole["share_outside"] <= 1.0 and whole["extra_sigma_3d_m"]["max"] > 0
    assert {e["joint"] for e in whole["joints"]} == set(range(1, 7))


def test_validation_registers_base_and_tool_again(user_sets, kr6):
    """The truth itself validates to the noise, whichever registration; a re-mounted target
    point is found again with base+tool."""
    from robot_phm.storage.model_file import StoredModel

    truth, _, other = user_sets
    remounted = replace(truth, flange_from_target=truth.flange_from_target @ make_transform(
        translation=np.array([0.004, -0.003, 0.002])))
    data = make_measurements(remounted, other.joints, kind="point", seed=9, **NOISE)
    stored = StoredModel(truth, "point", np.zeros((1, 1)))
    plain = validate(stored, data.measurements.joints, data.measurements.measured)
    refit = validate(stored, data.measurements.joints, data.measurements.measured,
                     registration="base+tool")
    assert plain["model"]["all"]["rms_m"] > 5e-4               # the old point is 5 mm off
    assert refit["model"]["all"]["rms_m"] < 4 * NOISE["sigma_position"]
    assert np.allclose(refit["model"]["tool_point_m"], remounted.flange_from_target[:3, 3],
                       atol=2e-5)


def test_calibrate_holdout_validates_on_the_poses_it_held_out(csvs, capsys):
    assert main(["calibrate", str(csvs / "cal.csv"), "--robot", "kuka_kr6_r900.urdf",
                 "--order", "0", "--holdout", "0.25", "--out", str(csvs / "h.json")]) == 0
    out = capsys.readouterr().out
    assert "held out 10 poses" in out and "validation on the held-out poses" in out
    assert re.search(r"model +all +\d", out) and re.search(r"nominal +all +\d", out)


def test_the_simplest_candidate_within_one_standard_error_wins():
    rng = np.random.default_rng(0)
    base = rng.random(40)
    squared = {Candidate(0): base + 0.001 + np.tile([0.05, -0.05], 20), Candidate(2, 1e-2): base,
               Candidate(1, 1e-5): base + 0.5}      # K = 0's lead: noise, K = 1's: real
    assert one_standard_error(squared) == Candidate(0)
    squared[Candidate(0)] = base + 0.3
    assert one_standard_error(squared) == Candidate(2, 1e-2)
    folds = kfold(23, 5)
    assert sorted(np.concatenate(folds).tolist()) == list(range(23))


def test_the_estimator_chooses_at_the_baseline_and_keeps_that_choice(tmp_path):
    """A history compares like with like: with order auto the baseline's choice is kept."""
    from test_monitoring import feed_loop, load_world

    from robot_phm.monitoring.assess import assess_loop
    from robot_phm.monitoring.monitor import HealthMonitor
    from robot_phm.storage.history import History

    robot, truth, loop = load_world()
    history = History(tmp_path / "h.sqlite")
    records = []
    for i in range(2):
        monitor = HealthMonitor(robot, order="auto", min_poses=20)
        feed_loop(monitor, truth, loop, loop_id=f"L{i}", seed=i)
        records.append(assess_loop(monitor, f"L{i}", robot_id="r1", history=history,
                                   now=1e9 + 3600 * i)[0])
    first, second = (r["fit"] for r in records)
    assert first["order_selection"] is not None                      # chosen at the baseline
    assert second["order_selection"] is None and second["candidate"] == first["candidate"]
    assert second["candidate_from"].startswith("the baseline, assessment")
    assert records[1]["change"]["vs_baseline"] is not None          # the same layout: compared
