"""Evaluation sets over an arm's working volume: commanded TCP poses and their nominal joints."""

from __future__ import annotations

import numpy as np

from ..kinematics import RobotModel, forward, inverse_many

# Tool z pointing down in the base frame, tool x along base x: the usual pick-and-place attitude.
TOOL_DOWN = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])


def reach(robot: RobotModel) -> float:
    """Return the largest distance (m) from the shoulder to the wrist centre (a UR arm's), or
    for any other arm an upper bound of the flange's (RobotModel.reach)."""
    if not robot.is_ur:
        return robot.reach()
    return float(abs(robot.a[1]) + abs(robot.a[2]))


def cartesian_grid(robot: RobotModel, *, spacing: float = 0.05, min_height: float = 0.0,
                   rotation: np.ndarray = TOOL_DOWN, inner_radius: float = 0.12):
    """Return commanded flange poses on a Cartesian grid and one nominal IK solution each.

    The grid fills a sphere around the shoulder, minus a cylinder of `inner_radius` (m) around the
    base axis, above `min_height` (m, base frame). Each pose is kept when IK reaches it within the
    joint limits; the first valid branch (lowest index, see kinematics.inverse) is used.
    Returns (poses (N, 4, 4), joints (N, n)).
    """
    shoulder = robot.shoulder()
    r = reach(robot)
    axis = np.arange(-r, r + 1e-9, spacing)
    xyz = np.stack(np.meshgrid(axis, axis, axis + shoulder[2], indexing="ij"), -1).reshape(-1, 3)
    keep = ((np.linalg.norm(xyz - shoulder, axis=1) <= r)
            & (np.hypot(xyz[:, 0], xyz[:, 1]) >= inner_radius) & (xyz[:, 2] >= min_height))
    poses = np.tile(np.eye(4), (int(keep.sum()), 1, 1))
    poses[:, :3, :3] = rotation
    poses[:, :3, 3] = xyz[keep]
    joints, valid = inverse_many(robot, poses, n_seeds=4)     # numerical: one root is enough
    valid &= robot.within_limits(np.nan_to_num(joints))
    has = valid.any(axis=1)
    first = np.argmax(valid, axis=1)
    q = joints[np.arange(len(poses)), first][has]
    return poses[has], q


def check_round_trip(robot: RobotModel, poses: np.ndarray, q: np.ndarray) -> float:
    """Return the largest position gap (m) between poses (N, 4, 4) and forward(q)."""
    return float(np.abs(forward(robot, q)[:, :3, 3] - poses[:, :3, 3]).max(initial=0.0))
