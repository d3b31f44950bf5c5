"""Pure-numpy kinematics of UR arms: models, batch FK, geometric Jacobian, analytic IK, URDF."""

from .forward import dh_transforms, forward, forward_tool, jacobian, joint_frames
from .inverse import IKSolutions, inverse, inverse_many, wrap_to_pi
from .robots import ROBOT_NAMES, UR_JOINT_NAMES, RobotModel, load_robot

__all__ = [
    "IKSolutions", "ROBOT_NAMES", "RobotModel", "UR_JOINT_NAMES", "dh_transforms", "forward",
    "forward_tool", "inverse", "inverse_many", "jacobian", "joint_frames", "load_robot",
    "wrap_to_pi",
]
