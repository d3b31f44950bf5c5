"""The gauge of the joint-error model: the 18 directions that no 6-D loop measurement can see."""

from __future__ import annotations

import numpy as np

from ..kinematics.se3 import adjoint, invert
from .error_model import JointErrorModel
from .layout import ERROR_COMPONENTS

_SCREW = {"dz": np.array([0, 0, 1.0, 0, 0, 0]), "ez": np.array([0, 0, 0, 0, 0, 1.0])}


def _dh_constant(robot, j: int) -> np.ndarray:
    """Return Tz(d_j) Tx(a_j) Rx(alpha_j), the part of A_j that does not turn with joint j."""
    ca, sa = np.cos(robot.alpha[j]), np.sin(robot.alpha[j])
    return np.array([[1, 0, 0, robot.a[j]], [0, ca, -sa, 0], [0, sa, ca, robot.d[j]],
                     [0, 0, 0, 1.0]])


def gauge_null_directions(model: JointErrorModel) -> np.ndarray:
    """Return the 18 null directions (18, P) of the loop Jacobian at zero joint errors.

    Each row moves one gauge constant by 1 and its neighbour by the amount that leaves every
    predicted measurement unchanged to first order: a screw about joint j+1's axis commutes with
    Rz(q_{j+1}) and reappears as a constant twist of E_{j+1}; E_6's constant reappears in
    flange_from_target. With non-zero errors these hold to first order in the errors.
    """
    layout, robot = model.layout, model.robot
    rows = []
    base = layout.camera_from_base_slice.start
    for j in range(-1, robot.n_joints - 1):          # -1: camera_from_base, before joint 1
        for comp in ("dz", "ez"):
            v = np.zeros(layout.n_parameters)
            if j < 0:
                v[base + ERROR_COMPONENTS.index(comp)] = 1.0
            else:
                v[layout.coefficient_index(j, comp, 0)] = 1.0
            moved = adjoint(invert(_dh_constant(robot, j + 1))) @ _SCREW[comp]
            for m, value in enumerate(moved):
                v[layout.coefficient_index(j + 1, m, 0)] -= value
            rows.append(v)
    last = robot.n_joints - 1
    ad_z_inv = adjoint(invert(model.flange_from_target))
    for m in range(6):
        v = np.zeros(layout.n_parameters)
        v[layout.coefficient_index(last, m, 0)] = 1.0
        v[layout.flange_from_target_slice] = -ad_z_inv[:, m]
        rows.append(v)
    return np.array(rows)
