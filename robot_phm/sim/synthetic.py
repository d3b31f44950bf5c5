"""Synthetic measurement sets from a chosen truth, for tests and benchmarks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..estimation.measurements import Measurements
from ..kinematics import RobotModel
from ..kinematics.se3 import invert, make_transform, so3_exp
from ..model import ERROR_COMPONENTS, JointErrorModel, ParameterLayout
from ..model.gauge import gauge_indices

# A camera 1 m in front of the UR3 at shoulder height, optical axis (z) towards the robot,
# image x along base y, image y down.
DEFAULT_CAMERA_FROM_BASE = invert(make_transform(
    np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), np.array([1.0, 0.0, 0.3])))
# A target plate 60 mm off the flange, tilted so that it is not on joint 6's axis.
DEFAULT_FLANGE_FROM_TARGET = make_transform(so3_exp(np.array([0.2, -0.1, 0.3])),
                                            np.array([0.03, -0.02, 0.06]))


@dataclass(frozen=True)
class SyntheticSet:
    """A measurement set and the truth it came from."""

    truth: JointErrorModel
    true_joints: np.ndarray
    measurements: Measurements
    outlier_indices: np.ndarray


def realistic_truth(robot: RobotModel, layout: ParameterLayout, *, seed: int = 0,
                    scale: float = 1.0) -> JointErrorModel:
    """Return a truth with joint errors of realistic size: ~50 um and ~0.1 mrad per term."""
    rng = np.random.default_rng(seed)
    c = np.zeros(layout.coefficient_shape)
    lin = np.array([ERROR_COMPONENTS.index(k) for k in ("dx", "dy", "dz")])
    c[:, lin, :] = rng.normal(scale=5e-5, size=(layout.n_joints, 3, layout.n_terms))
    c[:, 3:, :] = rng.normal(scale=1e-4, size=(layout.n_joints, 3, layout.n_terms))
    c[:, :, 1:] *= 0.5 ** np.arange(1, layout.n_terms)      # higher orders are smaller
    gauge = gauge_indices(robot, layout)
    flat = c.reshape(-1)
    flat[gauge[gauge < layout.n_coefficients]] = 0.0
    return JointErrorModel(robot, layout, scale * flat.reshape(c.shape),
                           DEFAULT_CAMERA_FROM_BASE, DEFAULT_FLANGE_FROM_TARGET)


def make_measurements(truth: JointErrorModel, joints, *, sigma_joint: float,
                      sigma_position: float, sigma_rotation: float | None, kind: str = "pose",
                      n_outliers: int = 0, outlier_size: float = 2e-3, seed: int = 0,
                      period: float = 2.0, true_poses=None) -> SyntheticSet:
    """Return measurements of `truth` at commanded joints (N, 6) with Gaussian noise.

    The robot stands at the true joints; the encoders read them with noise sigma_joint (rad);
    the instrument sees camera_from_target with noise (sigma_position m, sigma_rotation rad, camera
    frame) or only its position (kind='point'). n_outliers poses get an extra position error of
    outlier_size (m). Stamps are spaced by `period` (s). true_poses (N, 4, 4): what the camera
    would see without noise, when the truth changes over the loop (an arm warming); default
    truth's at the joints.
    """
    rng = np.random.default_rng(seed)
    true_joints = np.asarray(joints, dtype=float)
    n = len(true_joints)
    read = true_joints + rng.normal(scale=sigma_joint, size=true_joints.shape)
    poses = (truth.camera_from_target(true_joints) if true_poses is None
             else np.array(true_poses, dtype=float))
    poses[:, :3, 3] += rng.normal(scale=sigma_position, size=(n, 3))
    if kind == "pose":
        poses[:, :3, :3] = so3_exp(rng.normal(scale=sigma_rotation, size=(n, 3))) @ poses[:, :3, :3]
    outliers = rng.choice(n, size=n_outliers, replace=False) if n_outliers else np.zeros(0, int)
    for i in outliers:
        direction = rng.normal(size=3)
        poses[i, :3, 3] += outlier_size * direction / np.linalg.norm(direction)
    measured = poses if kind == "pose" else poses[:, :3, 3]
    meas = Measurements.isotropic(read, measured, sigma_joint=sigma_joint,
                                  sigma_position=sigma_position,
                                  sigma_rotation=sigma_rotation if kind == "pose" else None,
                                  stamps=np.arange(n) * period)
    return SyntheticSet(truth, true_joints, meas, np.sort(outliers))


def spread_joints(robot: RobotModel, n: int, *, seed: int = 0, half_range=np.pi) -> np.ndarray:
    """Return n joint vectors (n, 6) spread evenly (Latin hypercube) over +-half_range rad."""
    from scipy.stats import qmc

    unit = qmc.LatinHypercube(d=robot.n_joints, seed=seed).random(n)
    half = np.broadcast_to(np.asarray(half_range, dtype=float), (robot.n_joints,))
    return (2 * unit - 1) * half
