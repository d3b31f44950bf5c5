"""Closed-form start for camera_from_base and flange_from_target from nominal kinematics.

M_i = X F_i Z with F_i = nominal base_from_flange. Target positions alone give
p_i = R_X (R_Fi z + t_Fi) + t_X: for a fixed z this is a rigid (Kabsch) fit of X, and for a fixed X
it is linear in z, so a few alternations converge from any start. For 6-D data the rotation of Z
then follows as the chordal mean of (R_X R_Fi)^T R_Mi.
"""

from __future__ import annotations

import numpy as np

from ..kinematics import RobotModel, forward
from ..kinematics.se3 import kabsch, make_transform


def initial_transforms(robot: RobotModel, q, measured, iterations: int = 20):
    """Return (camera_from_base (4, 4), flange_from_target (4, 4)) fitted on nominal FK.

    q: (N, 6) rad; measured: (N, 4, 4) camera_from_target poses or (N, 3) target points (m).
    For points, flange_from_target has identity rotation (its orientation is not observed).
    """
    q = np.asarray(q, dtype=float)
    measured = np.asarray(measured, dtype=float)
    flange = forward(robot, q)
    points = measured[:, :3, 3] if measured.ndim == 3 else measured
    if len(points) < 3:
        raise ValueError(f"need at least 3 measurements for a start, got {len(points)}")
    z = np.zeros(3)
    camera_from_base = np.eye(4)
    for _ in range(iterations):
        target_in_base = flange[:, :3, :3] @ z + flange[:, :3, 3]
        camera_from_base = kabsch(target_in_base, points)
        r_x, t_x = camera_from_base[:3, :3], camera_from_base[:3, 3]
        # p - R_X t_F - t_X = (R_X R_F) z, stacked over poses.
        a = (r_x @ flange[:, :3, :3]).reshape(-1, 3)
        b = (points - flange[:, :3, 3] @ r_x.T - t_x).reshape(-1)
        z_new = np.linalg.lstsq(a, b, rcond=None)[0]
        converged = np.linalg.norm(z_new - z) < 1e-12
        z = z_new
        if converged:
            break
    flange_from_target = make_transform(translation=z)
    if measured.ndim == 3:
        rel = np.swapaxes(camera_from_base[:3, :3] @ flange[:, :3, :3], 1, 2) @ measured[:, :3, :3]
        u, _, vt = np.linalg.svd(rel.sum(axis=0))
        r_z = u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt
        flange_from_target[:3, :3] = r_z
    return camera_from_base, flange_from_target
