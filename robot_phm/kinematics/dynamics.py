"""Gravity torques of an arm at rest, from its mass model: pinocchio's RNEA on our URDF.

The mass model is the one `robot_to_urdf` writes: each link's mass (robots.py, UR's published
figures) at the middle of its DH segments. Good to a few per cent of the torque, which is what a
compliance term needs: its stiffness is identified, the torque only gives the shape.
"""

from __future__ import annotations

import numpy as np

from .robots import RobotModel
from .urdf import robot_to_urdf

_MODELS: dict = {}
GRAVITY = 9.81     # m/s^2, along -z of the base (the arm stands upright)


def _model(robot: RobotModel):
    key = (robot.name, robot.d.tobytes(), robot.a.tobytes(), tuple(robot.link_masses))
    if key not in _MODELS:
        import pinocchio as pin

        model = pin.buildModelFromXML(robot_to_urdf(robot))
        model.gravity.linear = np.array([0.0, 0.0, -GRAVITY])
        _MODELS[key] = (pin, model, model.createData())
    return _MODELS[key]


def gravity_torques(robot: RobotModel, q) -> np.ndarray:
    """Return the joint torques (..., 6) Nm that hold the arm still at joints q (..., 6) rad."""
    pin, model, data = _model(robot)
    q = np.asarray(q, dtype=float)
    flat = q.reshape(-1, robot.n_joints)
    out = np.array([pin.computeGeneralizedGravity(model, data, row) for row in flat])
    return out.reshape(q.shape)
