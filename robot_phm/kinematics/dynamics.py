"""Gravity torques of an arm at rest, from its mass model: pinocchio's RNEA on its URDF.

The mass model is the URDF's, or for a UR shorthand the one `robot_to_urdf` writes: each link's
mass (robots.py, UR's published figures) at the middle of its DH segments. Good to a few per cent
of the torque, which is what a compliance term needs: its stiffness is identified, the torque only
gives the shape.
"""

from __future__ import annotations

import numpy as np

from .robots import RobotModel
from .urdf import robot_to_urdf

_MODELS: dict = {}
GRAVITY = 9.81     # m/s^2, along -z of the base (the arm stands upright)


def _model(robot: RobotModel):
    key = (robot.chain_digest, tuple(robot.link_masses), robot.urdf is None)
    if key not in _MODELS:
        import pinocchio as pin

        model = pin.buildModelFromXML(robot.urdf or robot_to_urdf(robot))
        # Only the chain's joints move: every other joint of the URDF (a gripper's) is locked.
        chain = [model.getJointId(n) for n in robot.joint_names]
        if len(chain) != model.njoints - 1:
            others = [j for j in range(1, model.njoints) if j not in chain]
            model = pin.buildReducedModel(model, others, pin.neutral(model))
        # Gravity along -z of the chain's base link (the arm stands upright on it).
        up = robot.root_from_base[:3, :3] @ np.array([0.0, 0.0, -GRAVITY])
        model.gravity.linear = up
        _MODELS[key] = (pin, model, model.createData())
    return _MODELS[key]


def gravity_torques(robot: RobotModel, q) -> np.ndarray:
    """Return the joint torques (..., n) Nm that hold the arm still at joints q (..., n) rad."""
    pin, model, data = _model(robot)
    q = np.asarray(q, dtype=float)
    flat = q.reshape(-1, robot.n_joints)
    out = np.array([pin.computeGeneralizedGravity(model, data, row) for row in flat])
    return out.reshape(q.shape)
