import numpy as np
import pytest

from robot_phm.kinematics import forward, load_robot
from robot_phm.kinematics.se3 import se3_exp, so3_exp
from robot_phm.model import (ERROR_COMPONENTS, JointErrorModel, ParameterLayout, gauge_indices,
                             gauge_null_directions, loop_residual, structural_gauge)


@pytest.fixture
def layout():
    return ParameterLayout.from_range(2, -np.pi * np.ones(6), np.pi * np.ones(6))


def _model(robot, layout, rng, scale=1e-3):
    return JointErrorModel(robot, layout, rng.normal(size=layout.coefficient_shape) * scale,
                           se3_exp(rng.normal(size=6)), se3_exp(rng.normal(size=6) * 0.3))


def test_zero_coefficients_give_nominal_kinematics(ur3, layout, rng):
    model = JointErrorModel.nominal(ur3, layout)
    q = rng.uniform(-6, 6, (50, 6))
    np.testing.assert_allclose(model.base_from_flange(q), forward(ur3, q), atol=1e-15)


def test_angular_positioning_error_acts_like_a_joint_offset(ur3, layout, rng):
    c = np.zeros(layout.coefficient_shape)
    c[1, ERROR_COMPONENTS.index("ez"), 0] = 1e-3
    q = rng.uniform(-3, 3, (20, 6))
    model = JointErrorModel(ur3, layout, c)
    # E_2 = Rz(1e-3) sits after A_2, so it turns about z_2 = joint 3's axis: q3 + 1e-3.
    q3 = q.copy()
    q3[:, 2] += 1e-3
    np.testing.assert_allclose(model.base_from_flange(q), forward(ur3, q3), atol=1e-14)


def _numeric(fn, x, eps=1e-6):
    cols = []
    for i in range(len(x)):
        d = np.zeros(len(x))
        d[i] = eps
        cols.append((fn(x + d) - fn(x - d)) / (2 * eps))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("kind", ["pose", "point"])
def test_analytic_jacobians_match_finite_differences(ur3, layout, rng, kind):
    model = _model(ur3, layout, rng, scale=1e-2)
    q = rng.uniform(-3, 3, (6, 6))
    truth = model.retract(rng.normal(size=layout.n_parameters) * 1e-2).camera_from_target(q)
    measured = truth if kind == "pose" else truth[:, :3, 3]
    res = loop_residual(model, q, measured)
    f_params = _numeric(lambda p: loop_residual(model.retract(p), q, measured,
                                                jacobians=False).f, np.zeros(layout.n_parameters))
    np.testing.assert_allclose(res.d_parameters, f_params, atol=1e-8)
    for j in range(6):
        def by_joint(x, j=j):
            qq = q.copy()
            qq[:, j] += x[0]
            return loop_residual(model, qq, measured, jacobians=False).f
        np.testing.assert_allclose(res.d_joints[:, :, j], _numeric(by_joint, np.zeros(1))[..., 0],
                                   atol=1e-8)

    def by_measurement(x):
        if kind == "point":
            return loop_residual(model, q, measured + x, jacobians=False).f
        m = measured.copy()
        m[:, :3, 3] += x[:3]
        m[:, :3, :3] = so3_exp(x[3:]) @ m[:, :3, :3]
        return loop_residual(model, q, m, jacobians=False).f
    n = 6 if kind == "pose" else 3
    np.testing.assert_allclose(res.d_measurement, _numeric(by_measurement, np.zeros(n)),
                               atol=1e-8)


def test_residual_vanishes_at_the_truth(ur3, layout, rng):
    model = _model(ur3, layout, rng)
    q = rng.uniform(-3, 3, (10, 6))
    res = loop_residual(model, q, model.camera_from_target(q))
    assert np.abs(res.f).max() < 1e-12


def test_gauge_has_exactly_18_null_directions_and_they_are_the_documented_ones(ur3, layout, rng):
    model = JointErrorModel.nominal(ur3, layout, se3_exp(rng.normal(size=6)),
                                    se3_exp(rng.normal(size=6) * 0.3))
    q = rng.uniform(-np.pi, np.pi, (150, 6))
    jac = loop_residual(model, q, model.camera_from_target(q)).d_parameters.reshape(
        -1, layout.n_parameters)
    s = np.linalg.svd(jac, compute_uv=False)
    assert (s < 1e-10 * s[0]).sum() == 18
    assert np.abs(jac @ gauge_null_directions(model).T).max() < 1e-12
    keep = np.setdiff1d(np.arange(layout.n_parameters), gauge_indices(ur3, layout))
    assert len(keep) == 30 + 36 * layout.order
    assert np.linalg.matrix_rank(jac[:, keep], tol=1e-10 * s[0]) == len(keep)


# METHOD.md's table of a UR arm's gauge, by hand: per axis a slide and a turn along it (the constant
# dz, ez of E_1..E_5, the camera's z and rz for joint 1), and E_6's constant as the target's.
UR_GAUGE_TABLE = ([f"joint{j}.{c}.T0" for j in range(1, 6) for c in ("dz", "ez")]
                  + [f"joint6.{c}.T0" for c in ("dx", "dy", "dz", "ex", "ey", "ez")]
                  + ["camera_from_base.z", "camera_from_base.rz"])


def test_the_gauge_found_from_the_jacobian_is_the_tables_for_a_ur_arm(ur3, layout):
    gauge = structural_gauge(ur3, layout)
    names = layout.names()
    assert sorted(names[i] for i in gauge.indices) == sorted(UR_GAUGE_TABLE)
    assert gauge.null_dimension == len(gauge.indices) == 18
    assert set(gauge.reasons) == set(gauge.indices)
    # The same span: the closed-form null directions are the Jacobian's whole null space, and
    # none of them leaves the fixed parameters alone (fixing them removes every one).
    null = gauge_null_directions(JointErrorModel.nominal(ur3, layout))
    assert np.linalg.matrix_rank(null) == 18
    assert np.linalg.matrix_rank(null[:, gauge.indices]) == 18
    reason = gauge.reasons[names.index("joint6.dx.T0")]
    assert "flange_from_target" in reason


def test_a_seven_joint_arms_gauge_is_found_the_same_way(iiwa):
    layout = ParameterLayout.from_range(2, 0.5 * iiwa.lower, 0.5 * iiwa.upper)
    gauge = structural_gauge(iiwa, layout)
    assert gauge.null_dimension == len(gauge.indices) == 2 * 7 + 6
    model = JointErrorModel.nominal(iiwa, layout)
    q = 0.5 * np.random.default_rng(3).uniform(iiwa.lower, iiwa.upper, (200, 7))
    jac = loop_residual(model, q, model.camera_from_target(q)).d_parameters.reshape(
        -1, layout.n_parameters)
    assert np.abs(jac @ gauge_null_directions(model).T).max() < 1e-12
    keep = np.setdiff1d(np.arange(layout.n_parameters), gauge.indices)
    s = np.linalg.svd(jac[:, keep] / np.linalg.norm(jac[:, keep], axis=0), compute_uv=False)
    assert s[-1] > 1e-6 * s[0]


def test_position_only_loops_have_a_larger_null_space(ur3, layout, rng):
    # The target sits off the flange axis, as a reflector on a tool would.
    model = JointErrorModel.nominal(ur3, layout, se3_exp(rng.normal(size=6)),
                                    se3_exp(np.array([0.03, -0.02, 0.05, 0.3, 0.2, 0.1])))
    q = rng.uniform(-np.pi, np.pi, (300, 6))
    jac = loop_residual(model, q, model.camera_from_target(q)[:, :3, 3]).d_parameters.reshape(
        -1, layout.n_parameters)
    rank = np.linalg.matrix_rank(jac, tol=1e-9 * np.linalg.norm(jac, 2))
    assert rank < 102
    assert rank == 93      # as METHOD.md reports for simulated position-only data


def test_layout_names_split_join_and_errors(layout):
    names = layout.names()
    assert len(names) == layout.n_parameters == 6 * 6 * 3 + 12
    assert names[layout.coefficient_index(1, "ez", 2)] == "joint2.ez.T2"
    assert names[layout.camera_from_base_slice][3] == "camera_from_base.rx"
    v = np.arange(layout.n_parameters, dtype=float)
    c, x, z = layout.split(v)
    np.testing.assert_array_equal(layout.join(c, x, z), v)
    with pytest.raises(ValueError, match="entries"):
        layout.split(np.zeros(3))
    with pytest.raises(ValueError, match="order"):
        ParameterLayout(-1, np.zeros(6), np.ones(6))
    with pytest.raises(ValueError, match="half-range"):
        ParameterLayout(2, np.zeros(6), np.zeros(6))


def test_measurement_shape_is_checked(ur3, layout):
    model = JointErrorModel.nominal(ur3, layout)
    with pytest.raises(ValueError, match="measurements"):
        loop_residual(model, np.zeros((2, 6)), np.zeros((2, 5)))
    with pytest.raises(ValueError, match="one joint vector per measurement"):
        loop_residual(model, np.zeros((3, 6)), np.zeros((2, 3)))


def test_other_models_load_with_their_tables():
    assert load_robot("ur5").a[1] == -0.425
