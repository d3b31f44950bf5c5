"""Batch forward kinematics and the geometric Jacobian of standard-DH arms."""

from __future__ import annotations

import numpy as np

from .robots import RobotModel


def _check_joints(robot: RobotModel, q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (robot.n_joints,):
        raise ValueError(f"joints must have shape (..., {robot.n_joints}), got {q.shape}")
    return q


def dh_transforms(robot: RobotModel, q) -> np.ndarray:
    """Return the per-joint transforms A_j(q_j), shape (..., 6, 4, 4), for joints q (..., 6) rad."""
    q = _check_joints(robot, q)
    ct, st = np.cos(q), np.sin(q)
    ca, sa = np.cos(robot.alpha), np.sin(robot.alpha)
    out = np.zeros(q.shape + (4, 4))
    out[..., 0, 0] = ct
    out[..., 0, 1] = -st * ca
    out[..., 0, 2] = st * sa
    out[..., 0, 3] = robot.a * ct
    out[..., 1, 0] = st
    out[..., 1, 1] = ct * ca
    out[..., 1, 2] = -ct * sa
    out[..., 1, 3] = robot.a * st
    out[..., 2, 1] = sa
    out[..., 2, 2] = ca
    out[..., 2, 3] = robot.d
    out[..., 3, 3] = 1.0
    return out


def joint_frames(robot: RobotModel, q) -> np.ndarray:
    """Return base_from_frame_j for j = 0..6 (frame 0 = base), shape (..., 7, 4, 4)."""
    a = dh_transforms(robot, q)
    out = np.empty(a.shape[:-3] + (robot.n_joints + 1, 4, 4))
    out[..., 0, :, :] = np.eye(4)
    for j in range(robot.n_joints):
        out[..., j + 1, :, :] = out[..., j, :, :] @ a[..., j, :, :]
    return out


def forward(robot: RobotModel, q) -> np.ndarray:
    """Return base_from_flange poses (..., 4, 4) for joints q (..., 6) in rad."""
    q = _check_joints(robot, q)
    batch = q.shape[:-1]
    # Component-first (3, 3, N) arrays: large batches stay in cache, unlike (N, 6, 4, 4) stacks.
    qt = q.reshape(-1, robot.n_joints).T
    ct, st = np.cos(qt), np.sin(qt)
    ca, sa = np.cos(robot.alpha), np.sin(robot.alpha)
    zero, one = np.zeros_like(ct[0]), np.ones_like(ct[0])
    rot = trans = None
    for j in range(robot.n_joints):
        c, s = ct[j], st[j]
        rot_j = np.array([[c, -s * ca[j], s * sa[j]], [s, c * ca[j], -c * sa[j]],
                          [zero, sa[j] * one, ca[j] * one]])
        trans_j = np.array([robot.a[j] * c, robot.a[j] * s, robot.d[j] * one])
        if rot is None:
            rot, trans = rot_j, trans_j
        else:
            trans = trans + np.einsum("ijn,jn->in", rot, trans_j)
            rot = np.einsum("ijn,jkn->ikn", rot, rot_j)
    out = np.zeros((qt.shape[1], 4, 4))
    out[:, :3, :3] = rot.transpose(2, 0, 1)
    out[:, :3, 3] = trans.T
    out[:, 3, 3] = 1.0
    return out.reshape(batch + (4, 4))


def forward_tool(robot: RobotModel, q) -> np.ndarray:
    """Return base_from_tool (TCP) poses (..., 4, 4) for joints q (..., 6) in rad."""
    return forward(robot, q) @ robot.flange_from_tool


def jacobian(robot: RobotModel, q) -> np.ndarray:
    """Return the geometric Jacobian (..., 6, 6) of the flange in the base frame.

    Rows are (v_x, v_y, v_z, w_x, w_y, w_z): the linear velocity of the flange origin (m/s) and the
    angular velocity (rad/s), both in base coordinates, per unit joint speed (rad/s). This is
    pinocchio's LOCAL_WORLD_ALIGNED convention.
    """
    frames = joint_frames(robot, q)
    z = frames[..., :-1, :3, 2]                      # (..., 6, 3) joint axes
    origins = frames[..., :-1, :3, 3]                # (..., 6, 3) points on the axes
    p = frames[..., -1:, :3, 3]                      # (..., 1, 3) flange origin
    out = np.empty(frames.shape[:-3] + (6, robot.n_joints))
    out[..., :3, :] = np.swapaxes(np.cross(z, p - origins), -1, -2)
    out[..., 3:, :] = np.swapaxes(z, -1, -2)
    return out
