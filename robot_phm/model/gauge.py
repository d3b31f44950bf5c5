"""The gauge of the joint-error model: the directions that no loop measurement can see, for any
chain, found from the structure of the loop's Jacobian rather than listed by hand.

`structural_gauge` evaluates the Jacobian of the nominal model at generic poses spread over the
arm's joint limits (within +-pi; a fixed quasi-random set, far more equations than parameters;
generic instrument and target transforms), scales every column to unit length (metres and
radians weigh alike; whitening the rows by any full-rank noise leaves the null space as it is)
and walks the columns in a fixed order of preference, keeping each that adds a direction and
fixing each that lies (to 1e-8) in the span of those kept. What is fixed is then exactly the
structural null space: no set of poses can identify it. The order of preference keeps the target
transform, the angle-dependent terms and the compliances, then the joints' constants from the last
joint to the first, then the camera transform; for a UR arm this fixes the 18 constants of
METHOD.md's table (per axis a slide and a turn along it, the last joint's constant as the
target's): tested. Data-dependent rank loss is not here: the estimator's pivoted QR finds it per
fit.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..kinematics.robots import RobotModel
from ..kinematics.se3 import adjoint, invert, se3_exp
from .error_model import JointErrorModel, loop_residual
from .layout import ERROR_COMPONENTS, ParameterLayout

_SCREW = {"dz": np.array([0, 0, 1.0, 0, 0, 0]), "ez": np.array([0, 0, 0, 0, 0, 1.0])}
DEPENDENT = 1e-8                 # a unit column this close to the kept span adds nothing
# Generic instrument and target transforms: a target on the tool axis would hide more.
_GENERIC_CAMERA = se3_exp(np.array([0.3, -0.2, 1.1, 0.4, -0.3, 0.2]))
_GENERIC_TARGET = se3_exp(np.array([0.03, -0.04, 0.08, 0.3, 0.2, -0.1]))


@dataclass(frozen=True)
class Gauge:
    """The fixed parameters: flat indices (sorted), why each, and the Jacobian's null dimension."""

    indices: np.ndarray
    reasons: dict
    null_dimension: int


def preference_order(layout: ParameterLayout) -> np.ndarray:
    """Return the flat indices in the order the gauge search keeps them (see module)."""
    coeff = np.arange(layout.n_coefficients).reshape(layout.coefficient_shape)
    order = [np.arange(layout.flange_from_target_slice.start, layout.flange_from_target_slice.stop),
             coeff[:, :, 1:].reshape(-1),
             np.arange(layout.compliance_slice.start, layout.compliance_slice.stop)]
    order += [coeff[j, :, 0] for j in range(layout.n_joints - 1, -1, -1)]
    order.append(np.arange(layout.camera_from_base_slice.start, layout.camera_from_base_slice.stop))
    return np.concatenate(order).astype(int)


def generic_poses(robot: RobotModel, layout: ParameterLayout, n: int) -> np.ndarray:
    """Return n joint vectors (n, n_joints) spread over the layout's ranges (fixed Sobol set)."""
    from scipy.stats import qmc

    unit = qmc.Sobol(layout.n_joints, scramble=True, seed=2024).random_base2(
        int(np.ceil(np.log2(n))))[:n]
    return layout.joint_lower + unit * (layout.joint_upper - layout.joint_lower)


# (chain digest, order, compliance, kind) -> Gauge. The gauge is structural: it does not depend
# on the ranges a loop's data span, so one search on the arm's limits serves every fit.
_FOUND: dict = {}


def structural_gauge(robot: RobotModel, layout: ParameterLayout, kind: str = "pose") -> Gauge:
    """Return the gauge of `layout` on `robot` for 'pose' (6-D) or 'point' (3-D) loops."""
    if layout.n_joints != robot.n_joints:
        raise ValueError(f"the layout has {layout.n_joints} joints, the {robot.name} "
                         f"{robot.n_joints}")
    key = (robot.chain_digest, layout.order, layout.compliance, kind)
    if key not in _FOUND:
        lower = np.maximum(robot.lower, -np.pi)
        upper = np.minimum(robot.upper, np.pi)
        _FOUND[key] = _search(robot, ParameterLayout.from_range(
            layout.order, lower, upper, layout.compliance), kind)
    return _FOUND[key]


def _search(robot: RobotModel, layout: ParameterLayout, kind: str) -> Gauge:
    model = JointErrorModel.nominal(robot, layout, _GENERIC_CAMERA, _GENERIC_TARGET)
    if layout.compliance:                # a compliance of 0 would hide its column's structure
        model = replace(model, joint_compliance=np.full(layout.n_joints, 1e-4))
    m = 6 if kind == "pose" else 3
    q = generic_poses(robot, layout, max(64, 3 * layout.n_parameters // m))
    predicted = model.camera_from_target(q)
    measured = predicted if kind == "pose" else predicted[:, :3, 3]
    jac = loop_residual(model, q, measured).d_parameters.reshape(-1, layout.n_parameters)
    norms = np.linalg.norm(jac, axis=0)
    cols = jac / np.where(norms > 0, norms, 1.0)
    names = layout.names()
    basis = np.zeros((len(jac), 0))
    kept, fixed = [], []
    for i in preference_order(layout):
        v = cols[:, i]
        for _ in range(2):                             # twice: Gram-Schmidt keeps its digits
            v = v - basis @ (basis.T @ v)
        size = np.linalg.norm(v)
        if norms[i] > 0 and size > DEPENDENT:
            basis = np.column_stack([basis, v / size])
            kept.append(i)
        else:
            fixed.append(i)
    reasons = {}
    kept_cols = cols[:, kept]
    for i in fixed:
        if norms[i] == 0:
            reasons[i] = f"{names[i]}: moves no {kind} measurement at any joint angle"
            continue
        weights = np.linalg.lstsq(kept_cols, cols[:, i], rcond=None)[0]
        top = np.argsort(-np.abs(weights))
        big = [kept[t] for t in top if abs(weights[t]) > 1e-3 * abs(weights[top[0]])]
        partners = ", ".join(names[k] for k in big[:3]) + (
            f" (and {len(big) - 3} more)" if len(big) > 3 else "")
        reasons[i] = (f"{names[i]}: what it does to every {kind} measurement, {partners} "
                      "does too (no loop can tell them apart)")
    # The null space's dimension, independently of the walk (a check the tests and the bench
    # print): singular values below 1e-6 of the largest (the fixed columns' are ~1e-15).
    singular = np.linalg.svd(cols, compute_uv=False)
    null = int(np.sum(singular < 1e-6 * singular[0]))
    return Gauge(np.array(sorted(fixed), dtype=int), reasons, null)


def gauge_indices(robot: RobotModel, layout: ParameterLayout, kind: str = "pose") -> np.ndarray:
    """Return the flat indices of the parameters no `kind` loop can identify (see module)."""
    return structural_gauge(robot, layout, kind).indices


def gauge_null_directions(model: JointErrorModel) -> np.ndarray:
    """Return the 2n + 6 null directions (2n + 6, P) of a 6-D loop's Jacobian at zero joint
    errors, written out: the closed form of what `structural_gauge` finds.

    Each row moves one gauge constant by 1 and its neighbour by the amount that leaves every
    predicted measurement unchanged to first order: a screw about joint j+1's axis commutes with
    Rz(q_{j+1}) and reappears as a constant twist of E_{j+1} (moved through origins_{j+1}); the
    camera's screw about joint 1's axis is one in the base frame moved through origins_0; the last
    joint's constant reappears in flange_from_target. With non-zero errors these hold to first
    order in the errors.
    """
    layout, robot = model.layout, model.robot
    rows = []
    base = layout.camera_from_base_slice.start
    ad_base = adjoint(robot.origins[0])
    for j in range(-1, robot.n_joints - 1):          # -1: camera_from_base, before joint 1
        for comp in ("dz", "ez"):
            v = np.zeros(layout.n_parameters)
            if j < 0:
                v[base:base + 6] = ad_base @ _SCREW[comp]
            else:
                v[layout.coefficient_index(j, comp, 0)] = 1.0
            moved = adjoint(invert(robot.origins[j + 2])) @ _SCREW[comp]
            for m, value in enumerate(moved):
                v[layout.coefficient_index(j + 1, m, 0)] -= value
            rows.append(v)
    last = robot.n_joints - 1
    ad_z_inv = adjoint(invert(model.flange_from_target))
    for m in range(len(ERROR_COMPONENTS)):
        v = np.zeros(layout.n_parameters)
        v[layout.coefficient_index(last, m, 0)] = 1.0
        v[layout.flange_from_target_slice] = -ad_z_inv[:, m]
        rows.append(v)
    return np.array(rows)
