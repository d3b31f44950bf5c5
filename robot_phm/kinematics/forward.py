"""Batch forward kinematics and the geometric Jacobian of serial revolute arms (RobotModel)."""

from __future__ import annotations

import numpy as np

from .robots import RobotModel


def _check_joints(robot: RobotModel, q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (robot.n_joints,):
        raise ValueError(f"joints must have shape (..., {robot.n_joints}), got {q.shape}")
    return q


def joint_transforms(robot: RobotModel, q) -> np.ndarray:
    """Return the per-joint transforms A_j(q_j) = Rz(q_j) origins[j] (..., n, 4, 4), for joints
    q (..., n) rad: base_from_flange = origins[0] A_1 ... A_n (see RobotModel)."""
    q = _check_joints(robot, q)
    ct, st = np.cos(q)[..., None], np.sin(q)[..., None]
    const = robot.origins[1:]                                 # (n, 4, 4)
    out = np.zeros(q.shape + (4, 4))
    # Rz(q) C: rows 0 and 1 of C turn, rows 2 and 3 stay.
    out[..., 0, :] = ct * const[:, 0] - st * const[:, 1]
    out[..., 1, :] = st * const[:, 0] + ct * const[:, 1]
    out[..., 2, :] = const[:, 2]
    out[..., 3, :] = const[:, 3]
    return out


def joint_frames(robot: RobotModel, q) -> np.ndarray:
    """Return base_from_frame for frame 0 (joint 1's, before it turns) and the frame after each
    joint j = 1..n (whose z is joint j+1's axis; the last is the flange), shape (..., n+1, 4, 4).
    For a DH arm frame 0 is the base."""
    a = joint_transforms(robot, q)
    out = np.empty(a.shape[:-3] + (robot.n_joints + 1, 4, 4))
    out[..., 0, :, :] = robot.origins[0]
    for j in range(robot.n_joints):
        out[..., j + 1, :, :] = out[..., j, :, :] @ a[..., j, :, :]
    return out


def forward(robot: RobotModel, q) -> np.ndarray:
    """Return base_from_flange poses (..., 4, 4) for joints q (..., n) in rad."""
    q = _check_joints(robot, q)
    batch = q.shape[:-1]
    # Component-first (3, 3, N) arrays: large batches stay in cache, unlike (N, n, 4, 4) stacks.
    qt = q.reshape(-1, robot.n_joints).T
    ct, st = np.cos(qt), np.sin(qt)
    base = robot.origins[0]
    rot = np.repeat(base[:3, :3, None], qt.shape[1], axis=2)
    trans = np.repeat(base[:3, 3, None], qt.shape[1], axis=1)
    for j in range(robot.n_joints):
        c, s = ct[j], st[j]
        # Rz(q) C = [c C0 - s C1; s C0 + c C1; C2] by rows of the constant C.
        const = robot.origins[j + 1]
        rows = const[:3, :, None]
        turned = np.array([c * rows[0] - s * rows[1], s * rows[0] + c * rows[1],
                           np.broadcast_to(rows[2], (4, len(c)))])          # (3, 4, N)
        trans = trans + np.einsum("ijn,jn->in", rot, turned[:, 3])
        rot = np.einsum("ijn,jkn->ikn", rot, turned[:, :3])
    out = np.zeros((qt.shape[1], 4, 4))
    out[:, :3, :3] = rot.transpose(2, 0, 1)
    out[:, :3, 3] = trans.T
    out[:, 3, 3] = 1.0
    return out.reshape(batch + (4, 4))


def forward_tool(robot: RobotModel, q) -> np.ndarray:
    """Return base_from_tool (TCP) poses (..., 4, 4) for joints q (..., n) in rad."""
    return forward(robot, q) @ robot.flange_from_tool


def jacobian(robot: RobotModel, q) -> np.ndarray:
    """Return the geometric Jacobian (..., 6, n) of the flange in the base frame.

    Rows are (v_x, v_y, v_z, w_x, w_y, w_z): the linear velocity of the flange origin (m/s) and the
    angular velocity (rad/s), both in base coordinates, per unit joint speed (rad/s). This is
    pinocchio's LOCAL_WORLD_ALIGNED convention.
    """
    frames = joint_frames(robot, q)
    # Joint j turns about the z of the frame before it: frame j-1's turned by Rz (same z axis).
    z = frames[..., :-1, :3, 2]                      # (..., n, 3) joint axes
    origins = frames[..., :-1, :3, 3]                # (..., n, 3) points on the axes
    p = frames[..., -1:, :3, 3]                      # (..., 1, 3) flange origin
    out = np.empty(frames.shape[:-3] + (6, robot.n_joints))
    out[..., :3, :] = np.swapaxes(np.cross(z, p - origins), -1, -2)
    out[..., 3:, :] = np.swapaxes(z, -1, -2)
    return out
