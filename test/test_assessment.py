import numpy as np
import pytest

from robot_phm.assessment.change import Fit, change_test
from robot_phm.assessment.health import (accuracy_over_volume, compensate,
                                         iso9283_pose, joint_error_functions, root_cause)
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
    q_comp, gap = compensate(result.model, commanded, q)
    assert gap.max() < 1e-9
    assert np.abs(q_comp - q).max() > 1e-5          # it did move the joints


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
