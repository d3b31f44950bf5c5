"""The joint-error model, its forward kinematics and the loop residual with analytic Jacobians.

Loop (METHOD.md section 2): camera_from_target = camera_from_base * origins_0 * prod_j [A_j(q_j)
E_j(q_j)] * flange_from_target, with A_j = Rz(q_j) origins_j (kinematics.RobotModel; a DH arm's
origins_0 is the identity), E_j = exp(xi_j(q_j)^) and xi_j = sum_k c_jk T_k(u_j). E_j sits in the
frame after A_j, whose z is joint j+1's axis (the last: the flange frame).

With a compliance term (layout.compliance) q_j is the link's angle, not the encoder's: the link
deflects under the gravity torque tau_j(q) by kappa_j tau_j (kappa, rad/Nm, one per joint), so
every joint function is evaluated at q + kappa tau(q). The readings' Jacobian leaves out
kappa d tau / d q (of order 1e-4 of the rest).

Measurement conventions
- 6-D: the measured pose M = camera_from_target (4, 4). A measurement correction (dt, dphi) moves it
  to (exp(dphi^) R, t + dt): position and rotation vector in the camera frame, the order and frame
  of a ROS PoseWithCovariance covariance. Residual f = log(M^-1 T) in R^6 (target frame).
- 3-D: the measured point m = the target origin in the camera frame (3,). Residual f = t(T) - m.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..kinematics.forward import joint_transforms
from ..kinematics.robots import RobotModel
from ..kinematics.se3 import adjoint, invert, se3_exp, se3_left_jacobian, se3_log, se3_right_jacobian
from .chebyshev import basis, held_basis, held_basis_derivative, normalise
from .layout import ParameterLayout


def joint_error_twists(layout: ParameterLayout, coefficients, q) -> np.ndarray:
    """Return xi_j(q_j), shape (..., 6 joints, 6 components), for joints q (..., 6) rad; held
    at the range's edge beyond it (model.chebyshev)."""
    u = normalise(q, layout.joint_mid, layout.joint_half)
    return np.einsum("jmk,...jk->...jm", coefficients, held_basis(u, layout.order))


@dataclass(frozen=True)
class JointErrorModel:
    """An arm's identified (or hypothesised) errors: what the estimator estimates.

    joint_error_coefficients: (6, 6, K+1), m and rad per unit Chebyshev term;
    camera_from_base, flange_from_target: (4, 4) rigid transforms.
    """

    robot: RobotModel
    layout: ParameterLayout
    joint_error_coefficients: np.ndarray
    camera_from_base: np.ndarray = field(default_factory=lambda: np.eye(4))
    flange_from_target: np.ndarray = field(default_factory=lambda: np.eye(4))
    joint_compliance: np.ndarray | None = None       # (6,) rad/Nm with layout.compliance

    def __post_init__(self):
        c = np.asarray(self.joint_error_coefficients, dtype=float)
        if c.shape != self.layout.coefficient_shape:
            raise ValueError(f"joint_error_coefficients must have shape "
                             f"{self.layout.coefficient_shape}, got {c.shape}")
        object.__setattr__(self, "joint_error_coefficients", c)
        n = self.layout.n_compliances
        kappa = np.zeros(n) if self.joint_compliance is None else np.asarray(
            self.joint_compliance, dtype=float).reshape(-1)
        if kappa.shape != (n,):
            raise ValueError(f"joint_compliance needs {n} values for this layout, got "
                             f"{kappa.shape}")
        object.__setattr__(self, "joint_compliance", kappa)

    @classmethod
    def nominal(cls, robot: RobotModel, layout: ParameterLayout, camera_from_base=None,
                flange_from_target=None) -> "JointErrorModel":
        """Return the model with zero joint errors."""
        return cls(robot, layout, np.zeros(layout.coefficient_shape),
                   np.eye(4) if camera_from_base is None else np.asarray(camera_from_base, float),
                   np.eye(4) if flange_from_target is None else np.asarray(flange_from_target,
                                                                          float))

    def retract(self, delta) -> "JointErrorModel":
        """Return the model moved by a flat increment (P,): coefficients add, transforms compose."""
        dc, dx, dz = self.layout.split(delta)
        return replace(self, joint_error_coefficients=self.joint_error_coefficients + dc,
                       camera_from_base=self.camera_from_base @ se3_exp(dx),
                       flange_from_target=self.flange_from_target @ se3_exp(dz),
                       joint_compliance=self.joint_compliance + self.layout.compliances(delta))

    def gravity_torques(self, q) -> np.ndarray | None:
        """Return the gravity torques (..., 6) Nm at q with a compliance term, else None."""
        if not self.layout.compliance:
            return None
        from ..kinematics.dynamics import gravity_torques

        return gravity_torques(self.robot, q)

    def link_angles(self, q, torques=None) -> np.ndarray:
        """Return the links' angles (..., 6) at joint readings q: q + kappa tau(q)."""
        q = np.asarray(q, dtype=float)
        if not self.layout.compliance:
            return q
        torques = self.gravity_torques(q) if torques is None else torques
        return q + self.joint_compliance * torques

    def joint_errors(self, q) -> np.ndarray:
        """Return the error twists xi_j(q_j), shape (..., 6, 6), at joints q (..., 6)."""
        return joint_error_twists(self.layout, self.joint_error_coefficients, q)

    def base_from_flange(self, q) -> np.ndarray:
        """Return the attained base_from_flange poses (..., 4, 4) at joint readings q (..., 6)."""
        q = self.link_angles(q)
        g = joint_transforms(self.robot, q) @ se3_exp(self.joint_errors(q))
        out = self.robot.origins[0] @ g[..., 0, :, :]
        for j in range(1, self.robot.n_joints):
            out = out @ g[..., j, :, :]
        return out

    def camera_from_target(self, q) -> np.ndarray:
        """Return the predicted measured poses (..., 4, 4) at joints q (..., 6)."""
        return self.camera_from_base @ self.base_from_flange(q) @ self.flange_from_target

    def with_coefficients(self, coefficients) -> "JointErrorModel":
        return replace(self, joint_error_coefficients=np.asarray(coefficients, dtype=float))

    def in_layout(self, layout: ParameterLayout) -> "JointErrorModel":
        """Return the same error functions written on another layout (its normalisation range
        and order): a least-squares fit on each joint's new range, exact when the new order is
        at least the old one and the new range inside the old (a polynomial stays a polynomial;
        beyond the old range its functions are held at the edge, which no polynomial is)."""
        if layout.n_compliances != self.layout.n_compliances:
            raise ValueError("in_layout keeps the compliance terms: both layouts need them or not")
        c = np.zeros(layout.coefficient_shape)
        for j in range(layout.n_joints):
            angles = np.linspace(layout.joint_lower[j], layout.joint_upper[j],
                                 4 * max(layout.n_terms, self.layout.n_terms))
            old = held_basis(normalise(angles, self.layout.joint_mid[j],
                                       self.layout.joint_half[j]),
                             self.layout.order) @ self.joint_error_coefficients[j].T   # (n, 6)
            new = basis(normalise(angles, layout.joint_mid[j], layout.joint_half[j]), layout.order)
            c[j] = np.linalg.lstsq(new, old, rcond=None)[0].T
        return replace(self, layout=layout, joint_error_coefficients=c)


@dataclass(frozen=True)
class LoopResidual:
    """Loop residuals and their Jacobians for N poses.

    f: (N, m) with m = 6 (pose) or 3 (point); d_parameters: (N, m, P); d_joints: (N, m, 6);
    d_measurement: (N, m, m) with respect to the measurement correction (see module docstring).
    """

    f: np.ndarray
    d_parameters: np.ndarray | None = None
    d_joints: np.ndarray | None = None
    d_measurement: np.ndarray | None = None


def _chain(model: JointErrorModel, q):
    """Return per-pose (xi (N,6,6), suffix (N,7,4,4)): suffix[:, j] = G_{j+1} .. G_6 Z."""
    xi = model.joint_errors(q)
    g = joint_transforms(model.robot, q) @ se3_exp(xi)
    n_j = model.robot.n_joints
    suffix = np.empty(q.shape[:-1] + (n_j + 1, 4, 4))
    suffix[..., n_j, :, :] = model.flange_from_target
    for j in range(n_j - 1, -1, -1):
        suffix[..., j, :, :] = g[..., j, :, :] @ suffix[..., j + 1, :, :]
    return xi, suffix


def measurement_kind(measured) -> str:
    """Return 'pose' for (N, 4, 4) measurements and 'point' for (N, 3)."""
    shape = np.shape(measured)
    if len(shape) == 3 and shape[1:] == (4, 4):
        return "pose"
    if len(shape) == 2 and shape[1] == 3:
        return "point"
    raise ValueError(f"measurements must be (N, 4, 4) poses or (N, 3) points, got shape {shape}")


def loop_residual(model: JointErrorModel, q, measured, *, jacobians: bool = True) -> LoopResidual:
    """Return the loop residual f(q, measured; p) and its analytic Jacobians.

    q: (N, 6) joint readings (rad); measured: (N, 4, 4) camera_from_target poses or (N, 3) target
    points in the camera frame (m).
    """
    q = np.asarray(q, dtype=float)
    measured = np.asarray(measured, dtype=float)
    kind = measurement_kind(measured)
    if q.ndim != 2 or len(q) != len(measured):
        raise ValueError(f"need one joint vector per measurement: q {q.shape}, "
                         f"measured {measured.shape}")
    torques = model.gravity_torques(q)
    q = model.link_angles(q, torques)
    xi, suffix = _chain(model, q)
    base_from_target = model.robot.origins[0] @ suffix[:, 0]
    predicted = model.camera_from_base @ base_from_target
    if kind == "pose":
        f = se3_log(invert(measured) @ predicted)
    else:
        f = predicted[:, :3, 3] - measured
    if not jacobians:
        return LoopResidual(f)

    n, layout = len(q), model.layout
    # Every source of change is first written as a right perturbation of the predicted pose.
    ad_suffix_inv = adjoint(invert(suffix))                            # (N, 7, 6, 6)
    jr = se3_right_jacobian(xi)                                        # (N, 6, 6, 6)
    per_joint = ad_suffix_inv[:, 1:] @ jr                              # (N, 6, 6, 6)
    u = normalise(q, layout.joint_mid, layout.joint_half)
    t_k = held_basis(u, layout.order)                                  # (N, 6, K+1)
    d_coeff = np.einsum("njam,njk->najmk", per_joint, t_k).reshape(n, 6, -1)
    dxi_dq = (np.einsum("jmk,njk->njm", model.joint_error_coefficients,
                        held_basis_derivative(u, layout.order)) / layout.joint_half[:, None])
    d_q = (ad_suffix_inv[:, :-1, :, 5]
           + np.einsum("njam,njm->nja", per_joint, dxi_dq))            # (N, 6 joints, 6)
    d_q = np.swapaxes(d_q, 1, 2)
    parts = [d_coeff, adjoint(invert(base_from_target)), np.broadcast_to(np.eye(6), (n, 6, 6))]
    if torques is not None:
        parts.append(d_q * torques[:, None, :])                        # d / d kappa_j
    d_end = np.concatenate(parts, axis=2)
    if kind == "pose":
        to_f = np.linalg.inv(se3_right_jacobian(f))
        r_m = measured[:, :3, :3]
        g = np.zeros((n, 6, 6))
        g[:, :3, :3] = np.swapaxes(r_m, 1, 2)
        g[:, 3:, 3:] = np.swapaxes(r_m, 1, 2)
        d_meas = -np.linalg.inv(se3_left_jacobian(f)) @ g
    else:
        to_f = np.zeros((n, 3, 6))
        to_f[:, :, :3] = predicted[:, :3, :3]
        d_meas = np.broadcast_to(-np.eye(3), (n, 3, 3)).copy()
    return LoopResidual(f, to_f @ d_end, to_f @ d_q, d_meas)
