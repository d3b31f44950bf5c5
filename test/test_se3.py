import numpy as np

from robot_phm.kinematics.se3 import (adjoint, invert, se3_exp, se3_left_jacobian, se3_log,
                                      se3_right_jacobian, so3_exp, so3_log)


def test_exp_log_round_trip_including_tiny_and_large_angles(rng):
    xi = rng.normal(size=(200, 6))
    xi[:50, 3:] *= 1e-7                      # tiny rotations use the Taylor branch
    xi[50:100, 3:] *= 3.1 / np.linalg.norm(xi[50:100, 3:], axis=1, keepdims=True)  # near pi
    xi[100:, 3:] *= 2.0 / np.linalg.norm(xi[100:, 3:], axis=1, keepdims=True)
    back = se3_log(se3_exp(xi))
    np.testing.assert_allclose(back, xi, atol=1e-9)


def test_rotation_matrices_stay_orthonormal(rng):
    r = so3_exp(rng.normal(size=(100, 3)))
    np.testing.assert_allclose(r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), r.shape),
                               atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-14)
    np.testing.assert_allclose(so3_exp(so3_log(r)), r, atol=1e-12)


def test_adjoint_moves_a_twist_through_a_transform(rng):
    t = se3_exp(rng.normal(size=6))
    xi = rng.normal(size=6) * 0.3
    np.testing.assert_allclose(t @ se3_exp(xi) @ invert(t), se3_exp(adjoint(t) @ xi),
                               atol=1e-12)


def test_se3_jacobians_match_finite_differences(rng):
    for scale in (1e-5, 0.5, 2.0):
        xi = rng.normal(size=6) * scale
        eps = 1e-6
        jl = se3_left_jacobian(xi)
        jr = se3_right_jacobian(xi)
        for i in range(6):
            d = np.zeros(6)
            d[i] = eps
            left = (se3_log(se3_exp(xi + d) @ invert(se3_exp(xi)))
                    - se3_log(se3_exp(xi - d) @ invert(se3_exp(xi)))) / (2 * eps)
            right = (se3_log(invert(se3_exp(xi)) @ se3_exp(xi + d))
                     - se3_log(invert(se3_exp(xi)) @ se3_exp(xi - d))) / (2 * eps)
            np.testing.assert_allclose(left, jl[:, i], atol=1e-8)
            np.testing.assert_allclose(right, jr[:, i], atol=1e-8)
