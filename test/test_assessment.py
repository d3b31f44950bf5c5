import numpy as np
import pytest

from robot_phm.assessment.change import Fit, change_test
from robot_phm.assessment.compensation import compensate
from robot_phm.assessment.health import (accuracy_over_volume, iso9283_pose,
                                         joint_error_functions, root_cause)
from robot_phm.estimation import estimate
from robot_phm.kinematics import forward, load_robot
from robot_phm.model import ERROR_COMPONENTS
from robot_phm.sim.synthetic import make_measurements, realistic_truth, spread_joints
from robot_phm.model import layout_from_data

ROBOT = load_robot("ur3")
Q = spread_joints(ROBOT, 120, seed=1)
LAYOUT = layout_from_data(Q, 2)


def _worn_truth(wear: float):
    truth = realistic_truth(ROBOT, LAYOUT, seed=3, scale=0.2)
    c = truth.joint_error_coefficients.copy()
    c[1, ERROR_COMPONENTS.index("ez"), 1] += wear        # joint 2 positioning error grows
    return truth.with_coefficients(c)


def _fit(truth, seed):
    data = make_measurements(truth, Q, sigma_joint=2e-5, sigma_position=2e-5,
                             sigma_rotation=5e-5, seed=seed)
    return estimate(data.measurements, robot=ROBOT, layout=LAYOUT), data


@pytest.fixture(scope="module")
def worn():
    return _fit(_worn_truth(5e-4), seed=1)


def test_accuracy_over_volume_matches_the_truth_within_its_uncertainty(worn):
    result, _ = worn
    q_eval = spread_joints(ROBOT, 400, seed=9, half_range=LAYOUT.joint_half * 0.95)
    est = accuracy_over_volume(result.model, result.covariance, q_eval)
    true = accuracy_over_volume(_worn_truth(5e-4), np.zeros_like(result.covariance), q_eval)
    gap = abs(est["position_3d"]["mean"] - true["position_3d"]["mean"])
    assert gap < 4 * est["position_3d"]["mean_sigma"] + 1e-6
    assert est["position_3d"]["mean_sigma"] > 0
    assert true["position_3d"]["mean_sigma"] < 1e-15


def test_root_cause_names_the_worn_joint(worn):
    result, _ = worn
    ranking = root_cause(result.model, spread_joints(ROBOT, 300, seed=4))
    assert ranking[0]["joint"] == 2
    assert ranking[0]["dominant_component"] == "ez"
    assert abs(sum(r["share"] for r in ranking) - 1) < 1e-12
    functions = joint_error_functions(result.model, result.covariance)
    ez2 = [f for f in functions if f.joint == 2 and f.component == "ez"][0]
    assert ez2.significance > 10
    assert len(functions) == 36


def test_compensation_restores_the_commanded_poses(worn):
    result, _ = worn
    q = spread_joints(ROBOT, 50, seed=5, half_range=2.5)
    commanded = forward(ROBOT, q)
    comp = compensate(result.model, commanded, nominal=q, allow_extrapolation=True)
    gap = np.maximum(comp.residual_position_m, comp.residual_rotation_rad)
    assert gap[comp.ok].max() < 1e-9 and comp.ok.mean() > 0.9
    assert np.abs(comp.joints[comp.ok] - q[comp.ok]).max() > 1e-5     # it did move the joints


def test_baseline_comparison_sees_wear_and_not_noise():
    base, _ = _fit(_worn_truth(0.0), seed=1)
    again, _ = _fit(_worn_truth(0.0), seed=2)        # same arm, new noise
    worse, _ = _fit(_worn_truth(3e-4), seed=3)       # joint 2 wore
    fits = [Fit(r.model, r.covariance) for r in (base, again, worse)]
    same = change_test(fits[0], fits[1], Q, sigma_position=2e-5, sigma_rotation=5e-5)
    changed = change_test(fits[0], fits[2], Q, sigma_position=2e-5, sigma_rotation=5e-5)
    assert not same["arm"]["changed"] and same["arm"]["p_value"] > 0.01
    assert changed["arm"]["changed"] and changed["arm"]["size_rms_m"] > 2e-5


def test_iso9283_pose_accuracy_and_repeatability(worn):
    result, data = worn
    q = np.repeat(Q[:5], 4, axis=0)                   # 5 poses visited 4 times each
    rep = make_measurements(_worn_truth(5e-4), q, sigma_joint=1e-9, sigma_position=2e-5,
                            sigma_rotation=5e-5, seed=8).measurements
    iso = iso9283_pose(result.model, q, rep.measured)
    assert iso["summary"]["poses"] == 5 and iso["summary"]["repeated_poses"] == 5
    assert 2e-5 < iso["summary"]["RP_l_max_m"] < 2e-4     # ~ mean + 3 s of 20 um noise
    assert iso["summary"]["AP_P_max_m"] > 0
    single = iso9283_pose(result.model, Q[:5], rep.measured[::4, :3, 3])
    assert single["summary"]["RP_l_max_m"] is None


def test_aligned_deviation_ignores_a_base_turn_and_lift_and_a_flange_transform():
    from robot_phm.assessment.accuracy import align_deviation, pose_deviation
    from robot_phm.kinematics.se3 import make_transform, se3_exp, so3_exp

    truth = _worn_truth(5e-4)
    q = spread_joints(ROBOT, 300, seed=5)
    commanded, attained = forward(ROBOT, q), truth.base_from_flange(q)
    base = make_transform(so3_exp(np.array([0.0, 0.0, 3e-3])), np.array([0.0, 0.0, 2e-3]))
    flange = se3_exp(np.array([1e-3, -2e-3, 3e-3, 0.01, -0.02, 5e-3]))
    one, two = align_deviation(commanded, attained), align_deviation(commanded,
                                                                    base @ attained @ flange)
    assert np.abs(one.position - two.position).max() < 1e-12
    assert np.abs(one.orientation - two.orientation).max() < 1e-12
    assert two.base_turn_rad == pytest.approx(one.base_turn_rad - 3e-3, abs=1e-12)
    # The best alignment: the mean square deviation is the least of any such move.
    raw, _ = pose_deviation(commanded, base @ attained @ flange)
    assert np.mean(one.position ** 2) < np.mean(raw ** 2)
    # A base tilt is no such move: it stays in the figures.
    tilt = make_transform(so3_exp(np.array([1e-3, 0.0, 0.0])))
    three = align_deviation(commanded, tilt @ attained)
    assert np.abs(three.position - one.position).max() > 1e-4


def test_volume_figures_do_not_depend_on_what_no_loop_sees():
    """Two models that differ only along the gauge (the 18 directions no loop measurement sees:
    base turn and lift, flange constants, and each joint's zero and axial offset on either side
    of it) read the same figures to 1e-9 m; the plain attained - commanded figures differ by
    more than 100 times that already for these small moves. (Gauge directions in the
    coefficients hold to first order, so the moves are small: 1e-5 m and rad.)"""
    from robot_phm.assessment.health import volume_figures
    from robot_phm.model.gauge import gauge_null_directions

    one = _worn_truth(5e-4)
    two = one.retract(1e-5 * np.random.default_rng(2).standard_normal(18)
                      @ gauge_null_directions(one))
    q = spread_joints(ROBOT, 400, seed=9, half_range=LAYOUT.joint_half * 0.95)
    (a, _), (b, _) = volume_figures(one, q), volume_figures(two, q)
    for key in ("x", "y", "z", "position_3d"):
        for stat in ("mean", "std", "max", "rms"):
            assert abs(a[key][stat] - b[key][stat]) < 1e-9, (key, stat)
    assert abs(a["orientation"]["mean"] - b["orientation"]["mean"]) < 1e-9
    assert abs(a["aligned"]["unaligned_mean_3d_m"] - b["aligned"]["unaligned_mean_3d_m"]) > 1e-7


def test_a_noise_free_fit_of_the_sim_truth_reads_the_truths_figures():
    """The estimator fixes what no loop sees one way (zero), the sim truth was written another:
    the figures agree only when both are aligned (before: 0.201 mm identified, 0.167 mm true)."""
    from robot_phm.assessment.health import volume_figures
    from robot_phm.io.config_file import config_path
    from robot_phm.monitoring.workflow import assess, calibrate, evaluation_joints
    from robot_phm.planning import load_cell, load_loop
    from robot_phm.sim.truth import load_sim_truth

    cell = load_cell(config_path("ur3_cell.yaml"))
    truth = load_sim_truth(config_path("sim_truth.yaml"), cell).model(cell.robot, 0.0)
    loop = load_loop(config_path("ur3_loop_short.yaml"))
    data = make_measurements(truth, loop.joints, sigma_joint=1e-9, sigma_position=1e-9,
                             sigma_rotation=1e-9)
    stored, _, _ = calibrate(cell.robot, data.measurements, 2)
    identified = assess(stored)["accuracy"]
    true, _ = volume_figures(truth, evaluation_joints(stored.model))
    for stat in ("mean", "std", "max"):
        assert identified["position_3d"][stat] == pytest.approx(true["position_3d"][stat],
                                                                abs=1e-8), stat
    # What was aligned away is large and differs between the two conventions.
    assert abs(identified["aligned"]["unaligned_mean_3d_m"]
               - true["aligned"]["unaligned_mean_3d_m"]) > 1e-5


def test_volume_figures_are_bias_corrected_with_an_interval(worn):
    result, _ = worn
    q_eval = spread_joints(ROBOT, 400, seed=9, half_range=LAYOUT.joint_half * 0.95)
    est = accuracy_over_volume(result.model, result.covariance, q_eval)["position_3d"]
    for stat in ("mean", "std", "max"):
        lo, hi = est[f"{stat}_interval"]
        assert lo < est[stat] < hi and hi - lo > 2 * est[f"{stat}_sigma"]
        assert est[stat] == pytest.approx(est[f"{stat}_plug_in"] - est[f"{stat}_bias"])
    # Noise inflates a mean of norms: the plug-in value is biased up.
    assert est["mean_bias"] > 0
    # A model with no uncertainty has no bias and a point interval.
    true = accuracy_over_volume(result.model, np.zeros_like(result.covariance), q_eval)
    assert true["position_3d"]["mean_interval"] == pytest.approx([true["position_3d"]["mean"]] * 2,
                                                                 abs=1e-15)
    assert true["position_3d"]["mean_bias"] == pytest.approx(0.0, abs=1e-15)
