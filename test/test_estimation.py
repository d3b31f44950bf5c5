import numpy as np
import pytest

from robot_phm.estimation import Measurements, estimate, observability_indices
from robot_phm.kinematics import load_robot
from robot_phm.kinematics.se3 import se3_exp
from robot_phm.model import JointErrorModel
from robot_phm.sim.synthetic import make_measurements, realistic_truth, spread_joints
from robot_phm.model import layout_from_data

ROBOT = load_robot("ur3")
Q_FIT = spread_joints(ROBOT, 120, seed=1)
LAYOUT = layout_from_data(Q_FIT, 2)
TRUTH = realistic_truth(ROBOT, LAYOUT, seed=3)
Q_HELD = LAYOUT.joint_lower + np.random.default_rng(7).uniform(size=(300, 6)) * (
    LAYOUT.joint_upper - LAYOUT.joint_lower)


def _data(joints=Q_FIT, **kw):
    args = dict(sigma_joint=2e-5, sigma_position=2e-5, sigma_rotation=5e-5, seed=11)
    args.update(kw)
    return make_measurements(TRUTH, joints, **args)


def _prediction_z_scores(result, q):
    """Return (N, 3) z-scores of predicted minus true target positions at q."""
    from robot_phm.model import loop_residual

    truth_points = TRUTH.camera_from_target(q)[:, :3, 3]
    res = loop_residual(result.model, q, truth_points)
    cov = np.einsum("nia,ab,njb->nij", res.d_parameters, result.covariance, res.d_parameters)
    sd = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
    return res.f / sd


def test_recovers_a_known_truth_within_its_reported_covariance():
    result = estimate(_data().measurements, robot=ROBOT, layout=LAYOUT)
    # LM iterations over all rounds of the variance components and the robust weights
    assert result.success and result.iterations <= 20
    z = _prediction_z_scores(result, Q_HELD)
    assert np.abs(z).max() < 4.5            # 900 correlated z-scores: 3 sigma nearly everywhere
    assert np.mean(np.abs(z) < 3) > 0.98
    assert len(result.free) == 102 and len(result.fixed_reasons) == 18
    assert 0.8 < result.chi2_per_dof < 1.2
    assert result.joint_corrections.shape == (120, 6)
    assert result.measurement_corrections.shape == (120, 6)
    assert not result.outliers.any()
    assert set(result.observability) >= {"O1", "O2", "O3", "O4", "O5", "condition"}


def test_chi2_flags_a_wrong_noise_model():
    data = _data(sigma_position=1e-4)         # the camera is 5x noisier than we claim below
    meas = data.measurements
    wrong = Measurements(meas.joints, meas.measured, meas.joint_covariance,
                         meas.measurement_covariance / 25)
    result = estimate(wrong, robot=ROBOT, layout=LAYOUT)
    assert result.chi2_per_dof > 5                       # against the given sigmas
    assert result.variance_factors["positions"]["factor"] == pytest.approx(5.0, rel=0.15)
    assert not result.outliers.any()                     # too small sigmas make no outliers


def test_noise_levels_are_estimated_from_the_data():
    """True noise 3x the given sigmas: the fit says so, excludes nobody, and its covariance
    is that of the true noise."""
    data = _data(sigma_joint=6e-5, sigma_position=6e-5, sigma_rotation=1.5e-4)
    meas = data.measurements
    claimed = Measurements(meas.joints, meas.measured, meas.joint_covariance / 9,
                           meas.measurement_covariance / 9)
    result = estimate(claimed, robot=ROBOT, layout=LAYOUT)
    honest = estimate(meas, robot=ROBOT, layout=LAYOUT, variance_components=False)
    assert result.success and not result.outliers.any()
    for group in ("positions", "rotations"):
        vc = result.variance_factors[group]
        assert vc["estimated"] and abs(vc["factor"] - 3.0) < max(3 * vc["factor_sd"], 0.3)
        assert 0 < vc["factor_sd"] < 0.2 * vc["factor"]
    joints = result.variance_factors["joints"]
    assert abs(joints["factor"] - 3.0) < 3 * joints["factor_sd"]
    # The same covariance as a fit told the true sigmas, within the factors' uncertainty.
    ratio = np.sqrt(np.diag(result.covariance)[result.free] / np.diag(honest.covariance)[
        honest.free])
    assert np.median(ratio) == pytest.approx(1.0, abs=0.15)
    without = estimate(claimed, robot=ROBOT, layout=LAYOUT, variance_components=False,
                       robust=False)
    assert np.median(np.sqrt(np.diag(without.covariance)[without.free]) /
                     np.sqrt(np.diag(honest.covariance)[honest.free])) < 0.5


def test_a_robust_loss_instead_of_mass_exclusion():
    """5 % gross outliers in 3x-too-noisy data: the gross ones are excluded with reasons, the
    bulk is kept."""
    data = _data(sigma_joint=6e-5, sigma_position=6e-5, sigma_rotation=1.5e-4, n_outliers=6,
                 outlier_size=2e-3)
    meas = data.measurements
    claimed = Measurements(meas.joints, meas.measured, meas.joint_covariance / 9,
                           meas.measurement_covariance / 9)
    result = estimate(claimed, robot=ROBOT, layout=LAYOUT)
    flagged = set(np.nonzero(result.outliers)[0].tolist())
    assert flagged >= set(data.outlier_indices.tolist())
    assert len(flagged - set(data.outlier_indices.tolist())) <= 1
    assert all("standardised residual" in why for why in result.outlier_reasons.values())
    assert result.variance_factors["positions"]["factor"] == pytest.approx(3.0, rel=0.2)
    assert result.warnings and "gross outliers" in result.warnings[0]     # 5 % > 3 %


def test_a_direction_the_data_barely_see_is_held_and_listed():
    """3-D points 0.45 mm off joint 6's axis: the rotation about it is not identifiable, and
    the fit converges instead of letting it drift."""
    from robot_phm.kinematics.se3 import make_transform

    q = spread_joints(ROBOT, 300, seed=2)
    layout = layout_from_data(q, 2)
    base = realistic_truth(ROBOT, layout, seed=3)
    truth = JointErrorModel(ROBOT, layout, base.joint_error_coefficients,
                            base.camera_from_base,
                            make_transform(np.eye(3), np.array([0.00045, 0.0, 0.08])))
    data = make_measurements(truth, q, sigma_joint=2e-5, sigma_position=2e-5,
                             sigma_rotation=None, kind="point", seed=4)
    result = estimate(data.measurements, robot=ROBOT, layout=layout)
    assert result.success, result.message
    names = layout.names()
    assert "joint5.ez.T0" in result.fixed_reasons or "joint5.ez.T0" in result.weak
    coeffs = result.model.joint_error_coefficients.reshape(-1)
    assert np.abs(coeffs).max() < 1e-2                   # nothing drifted to radians
    assert all(names[i] in result.fixed_reasons for i in range(len(names))
               if i not in result.free)


def test_position_only_fit_uses_the_same_path_with_a_larger_null_space():
    q = spread_joints(ROBOT, 400, seed=2)
    layout = layout_from_data(q, 2)
    truth = realistic_truth(ROBOT, layout, seed=3)
    data = make_measurements(truth, q, sigma_joint=2e-5, sigma_position=2e-5,
                             sigma_rotation=None, kind="point", seed=4)
    result = estimate(data.measurements, robot=ROBOT, layout=layout)
    assert result.success
    assert len(result.free) == 93
    # All 27 are structural (no 3-D loop sees them), named as such by the gauge search.
    assert sum("point measurement" in why for why in result.fixed_reasons.values()) == 27
    pred = result.model.camera_from_target(Q_HELD)[:, :3, 3]
    rms = np.sqrt(np.mean(np.sum((pred - truth.camera_from_target(Q_HELD)[:, :3, 3]) ** 2, 1)))
    assert rms < 3e-5
    assert 0.8 < result.chi2_per_dof < 1.2


def test_outliers_are_found_excluded_and_explained():
    data = _data(n_outliers=3)
    result = estimate(data.measurements, robot=ROBOT, layout=LAYOUT)
    np.testing.assert_array_equal(np.nonzero(result.outliers)[0], data.outlier_indices)
    assert set(result.outlier_reasons) == set(data.outlier_indices.tolist())
    assert all("statistic" in why for why in result.outlier_reasons.values())
    assert not result.warnings                           # 3 of 120: a few, no alarm
    assert result.pose_statistic.shape == (120,)
    assert 0.8 < result.chi2_per_dof < 1.2


def test_converges_from_a_camera_far_from_the_guess_without_the_closed_form_start():
    bad = TRUTH.camera_from_base @ se3_exp(np.array([0.5, 0.3, -0.2, 0.0, 0.0, 1.7]))
    start = JointErrorModel.nominal(ROBOT, LAYOUT, bad, np.eye(4))
    result = estimate(_data().measurements, start, initialise=False)
    assert result.success
    assert 0.8 < result.chi2_per_dof < 1.2


def test_degrees_of_freedom_are_the_redundancy_of_the_readings():
    # A prior the data overrule costs a degree of freedom like no prior at all; one that holds
    # a parameter against the data gives it back.
    weak = estimate(_data().measurements, robot=ROBOT, layout=LAYOUT, prior_sigma=1e-2)
    none = estimate(_data().measurements, robot=ROBOT, layout=LAYOUT, prior_sigma=None)
    assert weak.success and none.success
    assert none.dof == 120 * 6 - 102 and abs(weak.dof - none.dof) <= 1
    strong = estimate(_data().measurements, robot=ROBOT, layout=LAYOUT, prior_sigma=1e-6)
    assert strong.dof > none.dof + 50 and len(strong.weak) > 50


def test_too_few_poses_and_unspread_joints_are_clear_errors():
    few = _data(joints=Q_FIT[:10])
    with pytest.raises(ValueError, match="fewer than"):
        estimate(few.measurements, robot=ROBOT, layout=LAYOUT)
    flat = Q_FIT.copy()
    flat[:, 3] = np.round(flat[:, 3] / (np.pi / 2)) * (np.pi / 2)   # joint 4: five angles
    data = make_measurements(TRUTH, flat, sigma_joint=2e-5, sigma_position=2e-5,
                             sigma_rotation=5e-5)
    with pytest.raises(ValueError, match="joint 4 is measured at"):
        estimate(data.measurements, robot=ROBOT, layout=LAYOUT)


def test_measurement_covariances_are_validated():
    meas = _data().measurements
    with pytest.raises(ValueError, match="positive definite"):
        Measurements(meas.joints, meas.measured, meas.joint_covariance,
                     -meas.measurement_covariance)
    with pytest.raises(ValueError, match="joint_covariance must have shape"):
        Measurements(meas.joints, meas.measured, meas.joint_covariance[:, :3, :3],
                     meas.measurement_covariance)


def test_observability_indices_of_a_known_matrix():
    # Columns are scaled to unit norm first, so only their angle (60 deg) matters:
    # singular values sqrt(1 +- cos 60).
    jac = np.array([[3.0, 0.5], [0.0, np.sqrt(3) / 2]])
    o = observability_indices(jac)
    assert o["condition"] == pytest.approx(np.sqrt(3))
    assert o["O2"] == pytest.approx(1 / np.sqrt(3))
    assert o["O1"] == pytest.approx(0.75 ** 0.25 / np.sqrt(2))
    assert o["O4"] == pytest.approx(0.5 / np.sqrt(1.5))


def test_joint_compliance_is_recovered_and_costs_nothing_without_it():
    """Gravity deflection injected in the truth: the compliance term finds the stiffnesses;
    on data without it, the term does not make predictions worse."""
    from robot_phm.model import loop_residual

    layout_c = layout_from_data(Q_FIT, 2, compliance=True)
    kappa = np.array([0.0, 1.0e-4, 1.5e-4, 2.0e-4, 2.0e-4, 0.0])      # rad/Nm
    truth = JointErrorModel(ROBOT, layout_c, TRUTH.joint_error_coefficients,
                            TRUTH.camera_from_base, TRUTH.flange_from_target, kappa)
    # The analytic Jacobian of the compliance against a central difference.
    res = loop_residual(truth, Q_FIT[:5], truth.camera_from_target(Q_FIT[:5]))
    for j in (1, 2):
        step = np.zeros(layout_c.n_parameters)
        step[layout_c.compliance_slice.start + j] = 1e-7
        plus = loop_residual(truth.retract(step), Q_FIT[:5], truth.camera_from_target(Q_FIT[:5]),
                             jacobians=False).f
        minus = loop_residual(truth.retract(-step), Q_FIT[:5],
                              truth.camera_from_target(Q_FIT[:5]), jacobians=False).f
        np.testing.assert_allclose(res.d_parameters[:, :, layout_c.compliance_slice.start + j],
                                   (plus - minus) / 2e-7, rtol=1e-3, atol=1e-9)
    data = make_measurements(truth, Q_FIT, sigma_joint=2e-5, sigma_position=2e-5,
                             sigma_rotation=5e-5, seed=11)
    fit = estimate(data.measurements, robot=ROBOT, layout=layout_c)
    assert fit.success
    sd = fit.parameter_sigma()[layout_c.compliance_slice]
    for j in (1, 2, 3):
        assert abs(fit.model.joint_compliance[j] - kappa[j]) < 4 * sd[j] + 1e-12, j
        assert sd[j] < 0.25 * kappa[j]                      # identified, not just bounded
    assert "joint1.compliance" in fit.fixed_reasons          # no gravity torque on joint 1
    plain = estimate(_data().measurements, robot=ROBOT, layout=LAYOUT)
    extra = estimate(_data().measurements, robot=ROBOT, layout=layout_c)

    def rms(model):
        gap = model.camera_from_target(Q_HELD)[:, :3, 3] - TRUTH.camera_from_target(Q_HELD)[:, :3, 3]
        return np.sqrt(np.mean(np.sum(gap ** 2, axis=1)))
    assert rms(extra.model) < 1.1 * rms(plain.model)
