"""The change test, its cause and the drift test: calibration, rig invariance, naming."""

from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from robot_phm.assessment.change import Fit, change_test, pooled, true_change_size, verdict
from robot_phm.assessment.drift import drift_test, remaining_life
from robot_phm.bench.detection import (CAMERA_SIGMA_POSITION, CAMERA_SIGMA_ROTATION, _fit,
                                       make_setup, sized, CASES)
from robot_phm.kinematics.se3 import make_transform, so3_exp
from robot_phm.model import ERROR_COMPONENTS, ParameterLayout
from robot_phm.model.gauge import gauge_null_directions

SIGMA = {"sigma_position": CAMERA_SIGMA_POSITION, "sigma_rotation": CAMERA_SIGMA_ROTATION}


@pytest.fixture(scope="module")
def fitted():
    """One fit of the 64-pose loop on the sim truth (the bench's setup)."""
    setup = make_setup()
    return setup, _fit((setup.truth, setup.q, setup.sigmas, 1))


def test_the_true_change_size_is_what_the_change_test_estimates(fitted):
    """bench coverage checks the size's interval against true_change_size: it must read zero
    for no change and lie in the test's interval for a known one (seeds fixed)."""
    setup, fit = fitted
    assert true_change_size(setup.truth, setup.truth, fit, fit, setup.q, **SIGMA) < 1e-9
    worn = sized(setup, CASES[0], 20e-6)
    after = _fit((worn, setup.q, setup.sigmas, 2))
    test = change_test(fit, after, setup.q, **SIGMA)
    true = true_change_size(setup.truth, worn, fit, after, setup.q, **SIGMA)
    low, high = test["arm"]["size_rms_95_m"]
    assert 5e-6 < true and low <= true <= high, (low, true, high)


def _moved(fit: Fit, delta: np.ndarray) -> Fit:
    return Fit(fit.model.retract(delta), fit.covariance)


def _coefficient(model, joint, comp, term, value) -> Fit:
    c = model.joint_error_coefficients.copy()
    c[joint - 1, ERROR_COMPONENTS.index(comp), term] += value
    return model.with_coefficients(c)


def test_p_values_are_uniform_when_the_fits_differ_by_their_noise(fitted):
    """Two fits of one arm differ by N(0, C_a + C_b): the arm's and the rig's p-values must be
    uniform. A wrong dof (e.g. counting near-null directions) or a wrong rig split fails this."""
    setup, fit = fitted
    root = np.linalg.cholesky(2 * fit.covariance + 1e-30 * np.eye(len(fit.covariance)))
    rng = np.random.default_rng(7)
    arm, rig, omnibus = [], [], []
    for _ in range(60):
        t = change_test(fit, _moved(fit, root @ rng.standard_normal(len(root))), setup.q,
                        **SIGMA)
        arm.append(t["arm"]["p_value"])
        omnibus.append(t["arm"]["omnibus_p_value"])
        rig.append(t["rig"]["p_value"])
    assert t["arm"]["dof"] + t["rig"]["dof"] == t["dof_total"]
    assert t["rig"]["dof"] == 12
    assert stats.kstest(omnibus, "uniform").pvalue > 0.01
    assert stats.kstest(rig, "uniform").pvalue > 0.01
    assert np.mean(np.array(arm) < 0.05) <= 0.12


def test_a_moved_camera_or_target_is_the_rig_not_a_joint(fitted):
    setup, fit = fitted
    bump = make_transform(so3_exp(np.array([1e-3, -5e-4, 2e-4])), np.array([1e-3, 0.0, -5e-4]))
    model = replace(fit.model, camera_from_base=bump @ fit.model.camera_from_base,
                    flange_from_target=fit.model.flange_from_target @ make_transform(
                        so3_exp(np.array([0.0, 1e-3, 0.0])), np.array([2e-4, 0.0, 0.0])))
    t = change_test(fit, Fit(model, fit.covariance), setup.q, **SIGMA)
    assert t["arm"]["statistic"] < 1.0          # nothing left for the arm (exact: no noise)
    assert not t["arm"]["changed"] and t["rig"]["p_value"] < 1e-10
    assert t["rig"]["camera_shift_m"] > 5e-4 and t["rig"]["target_turn_rad"] > 5e-4
    v = verdict(t)
    assert v["rig_moved"] and not v["arm_changed"] and v["level"] == "WARN"
    assert "camera or the target moved" in v["message"]


def _sized_coefficient(setup, fit, comp, term, tcp_m) -> float:
    """Return the amount of joint 2's coefficient (in fit's layout) that moves the TCP by tcp_m."""
    case = next(c for c in CASES if c.component == comp and c.term == term)
    truth = setup.truth.joint_error_coefficients
    amount = (sized(setup, case, tcp_m).joint_error_coefficients - truth)[
        1, ERROR_COMPONENTS.index(comp), term]
    return amount * (fit.model.layout.joint_half[1] / setup.truth.layout.joint_half[1]
                     if term else 1.0)


def test_a_large_arm_change_is_not_read_as_a_rig_move(fitted):
    """A changed arm's gap has a part along the rig's directions; fitted out first, it read as
    a moved camera (without noise: a rig statistic of 52 on 12 dof for 90 um of ez T1). The
    rig is then tested on what no arm change explains: nothing here."""
    setup, fit = fitted
    for comp in ("ez", "dx"):
        worn = _coefficient(fit.model, 2, comp, 1, _sized_coefficient(setup, fit, comp, 1, 90e-6))
        t = change_test(fit, Fit(worn, fit.covariance), setup.q, **SIGMA)
        assert t["arm"]["changed"]
        assert t["rig"]["statistic"] < 1.0 and not t["rig"]["changed"], (comp, t["rig"])
        assert t["rig"]["given_arm_change"]
        assert t["rig"]["dof"] == 10          # two rig directions are the arm's as well
        assert not verdict(t)["rig_moved"]


def test_a_bumped_camera_on_a_changed_arm_is_both(fitted):
    setup, fit = fitted
    worn = _coefficient(fit.model, 2, "ez", 1, _sized_coefficient(setup, fit, "ez", 1, 45e-6))
    bump = make_transform(so3_exp(np.array([1e-3, 0.0, 0.0])), np.array([0.0, 1e-3, 0.0]))
    t = change_test(fit, Fit(replace(worn, camera_from_base=bump @ worn.camera_from_base),
                             fit.covariance), setup.q, **SIGMA)
    v = verdict(t)
    assert v["arm_changed"] and v["cause"]["joint"] == 2 and v["rig_moved"]
    assert 0.5e-3 < t["rig"]["camera_turn_rad"] < 2e-3


@pytest.mark.parametrize("comp, term, joint, name", [
    ("ez", 1, 2, "ez T1"),
    ("dx", 1, 2, "dx T1"),
    ("ez", 0, 3, "zero offset"),      # E2's constant ez turns about joint 3's axis
])
def test_the_cause_names_the_joint_and_component_that_changed(fitted, comp, term, joint, name):
    setup, fit = fitted
    # sized to a clear change in a layout-independent way: 40 um of mean TCP on the setup
    changed = _coefficient(fit.model, 2, comp, term,
                           _sized_coefficient(setup, fit, comp, term, 40e-6))
    t = change_test(fit, Fit(changed, fit.covariance), setup.q, **SIGMA)
    v = verdict(t)
    assert t["arm"]["changed"] and v["arm_changed"] and not v["rig_moved"]
    assert v["cause"]["joint"] == joint and v["cause"]["component"].startswith(name)
    assert f"joint {joint}" in v["message"]


def test_a_real_refit_of_the_same_arm_is_not_a_change_and_wear_is(fitted):
    """Independent loops through the estimator (not the linear model): no false alarm in 6
    pairs, a 40 um joint 2 ez T1 change found and named each time."""
    setup, fit = fitted
    worn = sized(setup, CASES[0], 40e-6)
    same = [_fit((setup.truth, setup.q, setup.sigmas, 100 + i)) for i in range(6)]
    later = [_fit((worn, setup.q, setup.sigmas, 200 + i)) for i in range(3)]
    base = [_fit((setup.truth, setup.q, setup.sigmas, 300 + i)) for i in range(6)]
    null = [change_test(a, b, setup.q, **SIGMA) for a, b in zip(base, same)]
    ratio = np.mean([t["arm"]["statistic"] / t["arm"]["dof"] for t in null])
    assert sum(t["arm"]["changed"] or t["rig"]["changed"] for t in null) <= 1
    assert 0.8 < ratio < 1.25
    for a, b in zip(base, later):
        t = change_test(a, b, setup.q, **SIGMA)
        v = verdict(t)
        assert v["arm_changed"] and v["cause"]["joint"] == 2
        assert 20e-6 < t["arm"]["size_rms_95_m"][1] and t["arm"]["size_rms_95_m"][0] < 80e-6


def test_drift_finds_steady_wear_and_not_noise(fitted):
    setup, fit = fitted
    root = np.linalg.cholesky(fit.covariance + 1e-30 * np.eye(len(fit.covariance)))
    rng = np.random.default_rng(3)
    case = CASES[0]
    step = (sized(setup, case, 3e-6).joint_error_coefficients
            - setup.truth.joint_error_coefficients)[1, 5, 1] * (
        fit.model.layout.joint_half[1] / setup.truth.layout.joint_half[1])

    def series(rate):
        out = []
        for k in range(1, 9):
            worn = _coefficient(fit.model, 2, "ez", 1, rate * step * k)
            out.append((float(k), _moved(Fit(worn, fit.covariance),
                                         root @ rng.standard_normal(len(root)))))
        return out

    base = _moved(fit, root @ rng.standard_normal(len(root)))
    quiet = drift_test(base, series(0.0), setup.q, baseline_hours=0.0, **SIGMA)
    assert quiet["status"] == "tested" and not quiet["drifting"]
    wear = drift_test(base, series(1.0), setup.q, baseline_hours=0.0, **SIGMA)
    assert wear["drifting"] and wear["causes"][0]["joint"] == 2
    assert wear["rate_rms_95_m_per_hour"][0] > 0
    few = drift_test(base, series(1.0)[:1], setup.q, baseline_hours=0.0, **SIGMA)
    assert few["status"] == "not enough data" and not few["drifting"]


def test_drift_p_values_are_uniform_when_the_baseline_estimated_its_noise(fitted):
    """The trend is whitened by the baseline's covariance alone, so its noise scale is an
    estimate on the baseline's redundancy only (and every loop of a run shares it). Counting
    twice that redundancy, as for the sum of two fits' covariances, made the omnibus test fire
    about twice as often as its alpha here and the drift test 1.8 % of the bench's quiet loops
    at alpha 0.005."""
    setup, fit = fitted
    dof = 5
    root = np.linalg.cholesky(fit.covariance + 1e-30 * np.eye(len(fit.covariance)))
    rng = np.random.default_rng(11)

    def estimated():       # a fit of the same arm, its covariance scaled by its noise estimate
        moved = _moved(fit, root @ rng.standard_normal(len(root)))
        return Fit(moved.model, moved.covariance * rng.chisquare(dof) / dof, dof)

    omnibus = np.array([drift_test(estimated(), [(1.0, estimated()), (2.0, estimated())],
                                   setup.q, baseline_hours=0.0, **SIGMA)["omnibus_p_value"]
                        for _ in range(200)])
    # 200 draws: a calibrated test gives 10 % +- 2.1 % and 5 % +- 1.5 %; with twice the dof
    # the rates would be 21 % and 14 % (17 % and 11.5 % on these draws)
    assert 0.05 <= np.mean(omnibus < 0.1) <= 0.14
    assert np.mean(omnibus < 0.05) <= 0.08


def test_a_pooled_baseline_has_the_information_of_its_loops(fitted):
    setup, fit = fitted
    three = pooled([fit, fit, fit])
    free = np.diag(fit.covariance) > 0
    assert np.allclose(three.covariance[np.ix_(free, free)],
                       fit.covariance[np.ix_(free, free)] / 3, rtol=1e-6, atol=1e-20)
    assert np.allclose(three.model.camera_from_target(setup.q), fit.model.camera_from_target(
        setup.q), atol=1e-12)
    assert three.noise_dof == pytest.approx(3 * fit.noise_dof)


def test_a_pooled_baseline_puts_its_fits_in_one_gauge(fitted):
    """Each fit holds the camera's z and rz at its own start; a fit moved along those null
    directions predicts the same, and so must the pool of both (averaging the free partners
    of the held values alone moves the predictions: 27 um here)."""
    setup, fit = fitted
    slid = fit.model.retract(1e-4 * gauge_null_directions(fit.model)[1]
                             + 4e-5 * gauge_null_directions(fit.model)[0])
    predicted = fit.model.camera_from_target(setup.q)
    assert np.abs(slid.camera_from_target(setup.q) - predicted).max() < 1e-8
    both = pooled([fit, Fit(slid, fit.covariance, fit.noise_dof)])
    assert np.abs(both.model.camera_from_target(setup.q)[:, :3, 3]
                  - predicted[:, :3, 3]).max() < 1e-7


def test_the_noise_scale_dof_of_two_fits(fitted):
    """Two fits that estimated their noise carry a scale on about twice the smaller redundancy;
    one that took its sigmas as given adds nothing: the other's redundancy alone."""
    from robot_phm.assessment.change import _scale_dof

    _, fit = fitted
    given, estimated = Fit(fit.model, fit.covariance), Fit(fit.model, fit.covariance, 50.0)
    assert _scale_dof(estimated, Fit(fit.model, fit.covariance, 80.0)) == 100.0
    assert _scale_dof(given, estimated) == 50.0 and _scale_dof(estimated, given) == 50.0
    assert _scale_dof(given, given) is None


def test_remaining_life_has_a_band_or_says_why_not():
    hours = np.arange(6.0)
    life = remaining_life(hours, 1e-4 + 1e-6 * hours + np.array([0, 2, -1, 1, -2, 0]) * 1e-7,
                          2e-4)
    assert life["status"] == "estimated"
    low, high = life["hours_95"]
    assert low < life["hours"] < high
    assert remaining_life(hours[:2], [1e-4, 1.1e-4], 2e-4)["status"] == "not enough data"
    flat = remaining_life(hours, 1e-4 + np.array([0, 2, -1, 1, -2, 0]) * 1e-7, 2e-4)
    assert flat["status"] == "no significant wear" and flat["hours"] is None


def test_remaining_life_is_printed_with_the_precision_it_has(tmp_path):
    from robot_phm.assessment.drift import duration_text
    from robot_phm.assessment.plots import plot_trend

    # Before: "1 h (95 % 1-1 h)", a band that says nothing.
    assert duration_text(1.2, (0.9, 1.4)) == "1.2 h (95 % 0.9-1.4 h)"
    assert duration_text(0.4, (0.2, 0.9)) == "24 min (95 % 12-54 min)"
    assert duration_text(500.0, (300.0, 2000.0)) == "21 days (95 % 12-83 days)"
    hours = np.arange(6.0)
    values = 1e-4 + 1e-6 * hours + np.array([0, 2, -1, 1, -2, 0]) * 1e-7
    life = remaining_life(hours, values, 2e-4)
    assert life["message"].endswith("days)") and "95 %" in life["message"]
    path = plot_trend(hours, values, [(v - 2e-7, v + 2e-7) for v in values],
                      tmp_path / "trend.png", threshold=2e-4, life=life)
    assert path.stat().st_size > 5000


def test_a_model_keeps_its_errors_on_another_layout(ur3, rng):
    old = ParameterLayout.from_range(2, -np.pi * np.ones(6), np.pi * np.ones(6))
    new = ParameterLayout.from_range(3, -1.0 * np.ones(6), 2.0 * np.ones(6))
    from robot_phm.model import JointErrorModel

    model = JointErrorModel(ur3, old, rng.normal(scale=1e-4, size=old.coefficient_shape))
    q = rng.uniform(-1.0, 2.0, (20, 6))
    moved = model.in_layout(new)
    assert moved.layout is new
    np.testing.assert_allclose(moved.joint_errors(q), model.joint_errors(q), atol=1e-15)
