"""The identified model's constant part as other tools read a robot's kinematics: the
calibration file of ur_description (what ur_calibration writes and ur_robot_driver and MoveIt
load) and a URDF.

The URDF is written for any arm (each joint's origin followed by its constant error); the
ur_description file for UR arms. ur_description's chain: base_link_inertia (the DH base, the
controller's `base`) -> for each joint
its origin (x, y, z, then roll, pitch, yaw: R = Rz(yaw) Ry(pitch) Rx(roll)) -> rotation about the
joint's z; wrist_3_link -> flange -> tool0 is the identity. The model's chain,
prod_j Rz(q_j) Tz(d_j) Tx(a_j) Rx(alpha_j) E_j, is rewritten in that form with each joint's
constant error E_j = exp(xi_j(T0)) after its DH bracket and each Tz(d_j) moved in front of its
joint's rotation (they commute), so that the nominal arm gives ur_description's default
kinematics layout. An arm read from a URDF is written with its own joint origins (base: the URDF's
base link). The angle-dependent terms cannot be written in such a file: `robot-phm
compensate` applies them.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

from ..kinematics.se3 import se3_exp
from ..kinematics.urdf import rpy_from_rotation, robot_to_urdf
from ..model.error_model import JointErrorModel

UR_ENTRIES = ("shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2", "wrist_3")


def _tz(d: float) -> np.ndarray:
    out = np.eye(4)
    out[2, 3] = d
    return out


def constant_origins(model: JointErrorModel) -> np.ndarray:
    """Return the joints' origins (7, 4, 4) in ur_description's form (the last: tool0, the
    identity) holding the model's constant (T0) errors."""
    robot = model.robot
    if robot.d is None:                  # read from a URDF: its own origins, not a DH table
        return _urdf_constant_origins(model)
    constant = se3_exp(model.joint_error_coefficients[..., 0])          # (6, 4, 4)
    out = np.tile(np.eye(4), (robot.n_joints + 1, 1, 1))
    out[0] = _tz(robot.d[0])
    for j in range(robot.n_joints):
        ca, sa = np.cos(robot.alpha[j]), np.sin(robot.alpha[j])
        bracket = np.array([[1, 0, 0, robot.a[j]], [0, ca, -sa, 0], [0, sa, ca, 0],
                            [0, 0, 0, 1.0]]) @ constant[j]
        following = _tz(robot.d[j + 1]) if j + 1 < robot.n_joints else np.eye(4)
        out[j + 1] = bracket @ following
    if np.abs(out[-1] - np.eye(4)).max() > 1e-12:
        raise ValueError("the last joint's constant error is not zero: this model's gauge "
                         "cannot be written with ur_description's fixed tool0")
    return out


def _urdf_constant_origins(model: JointErrorModel) -> np.ndarray:
    """constant_origins of an arm read from a URDF: the chain's origins with the constant
    errors (chain_origins), its base the URDF's base link; the flange's origin moved in front of
    the last joint's rotation, which it must commute with (a turn about and a shift along that
    joint's axis), since ur_description's tool0 is the last joint's frame."""
    origins = chain_origins(model)
    last = origins[-1]
    commutes = (np.abs(last[:2, 3]).max() < 1e-9 and abs(last[2, 2] - 1.0) < 1e-9)
    if not commutes:
        raise ValueError("this arm's URDF puts the flange off the last joint's axis; "
                         "ur_description's tool0 cannot hold that (export --format urdf)")
    out = origins.copy()
    out[-2] = origins[-2] @ last
    out[-1] = np.eye(4)
    return out


def ur_description_calibration(model: JointErrorModel) -> dict:
    """Return the calibration document ({"kinematics": {...}}) of ur_description."""
    if model.robot.n_joints != 6 or not model.robot.name.startswith("ur"):
        raise ValueError(f"ur_description's calibration file is for UR arms; this model is of "
                         f"{model.robot.name!r}")
    origins = constant_origins(model)
    kinematics = {}
    for name, origin in zip(UR_ENTRIES, origins[:6]):
        roll, pitch, yaw = rpy_from_rotation(origin[:3, :3])
        kinematics[name] = {"x": float(origin[0, 3]), "y": float(origin[1, 3]),
                            "z": float(origin[2, 3]), "roll": roll, "pitch": pitch, "yaw": yaw}
    digest = hashlib.sha1(json.dumps(kinematics, sort_keys=True).encode()).hexdigest()[:16]
    # ur_robot_driver compares `hash` with the controller's factory calibration: this one is
    # ours, so the driver will say it does not match the robot's (it still loads the file).
    kinematics["hash"] = f"robot_phm_{digest}"
    return {"kinematics": kinematics}


def chain_origins(model: JointErrorModel) -> np.ndarray:
    """Return the joints' and the flange's origins (n + 1, 4, 4) of any chain with the model's
    constant (T0) errors: joint 1's is origins_0, joint j+1's origins_j E_j(T0), the flange's
    origins_n E_n(T0) (see RobotModel)."""
    constant = se3_exp(model.joint_error_coefficients[..., 0])
    out = np.array(model.robot.origins, dtype=float)
    out[1:] = out[1:] @ constant
    return out


def model_urdf(model: JointErrorModel) -> str:
    """Return a URDF of the model's constant part (nominal collision geometry), for any arm."""
    return robot_to_urdf(model.robot, origins=chain_origins(model))
