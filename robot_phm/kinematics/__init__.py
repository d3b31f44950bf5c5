"""Pure-numpy kinematics of serial arms: models (UR shorthands, any URDF), batch FK, geometric
Jacobian, analytic (UR) and numerical IK, URDF export."""

from .forward import forward, forward_tool, jacobian, joint_frames, joint_transforms
from .inverse import (IKSolutions, inverse, inverse_analytic, inverse_many, inverse_numeric,
                      wrap_to_pi)
from .loading import load_robot
from .robots import ROBOT_NAMES, UR_JOINT_NAMES, RobotModel, is_urdf_spec

__all__ = [
    "IKSolutions", "ROBOT_NAMES", "RobotModel", "UR_JOINT_NAMES", "forward", "forward_tool",
    "inverse", "inverse_analytic", "inverse_many", "inverse_numeric", "is_urdf_spec", "jacobian",
    "joint_frames", "joint_transforms", "load_robot", "wrap_to_pi",
]
