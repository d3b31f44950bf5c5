"""What a rig's calibration is worth: its parameters' covariance carried to the target poses it
will measure, as the systematic error every frame of a loop shares.

A wrong rig moves each measured pose by a smooth function of where the target is. A rigid motion
of all of them is absorbed by camera_from_base; what the best rigid alignment leaves (a depth
scale, a shear, a bend) the estimator would take for joint errors, and frames do not average it
away. Figures are over `poses` spread like a loop's (a cube of side `extent` at `distance`), as
linear propagation: d measured pose / d rig parameter by re-measuring noise-free corners with
each parameter moved, times the covariance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..io.config_file import ConfigError, load_yaml
from ..kinematics.se3 import hat, so3_log
from .bundle import RigParameters
from .charuco import Corners
from .rig import StereoRig
from .stereo import StereoPoseEstimator
from .target import CharucoTarget


@dataclass(frozen=True)
class RigUncertainty:
    """A rig calibration's covariance, as calibrate-rig writes it into the rig file."""

    parameters: RigParameters
    covariance: np.ndarray          # (p, p) in parameters.names' order
    sigma_px: float                 # the calibration's corner noise
    views: int

    @property
    def sd(self) -> np.ndarray:
        """Return each parameter's standard deviation (p,)."""
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))

    def to_dict(self) -> dict:
        return {"views": self.views, "sigma_px": self.sigma_px,
                "parameters": list(self.parameters.names),
                "covariance": [[float(v) for v in row] for row in self.covariance]}


def read_uncertainty(path, rig: StereoRig) -> RigUncertainty | None:
    """Return the `calibration` section of a rig file (None when it has none: a rig file
    written by hand or by another tool states no uncertainty)."""
    doc = load_yaml(path)
    if not doc.has("calibration"):
        return None
    section = doc.section("calibration")
    names = tuple(section.data.get("parameters") or ())
    for n_distortion in (4, 5):
        parameters = RigParameters(rig, n_distortion)
        if names == parameters.names:
            break
    else:
        expected = ", ".join(RigParameters(rig).names[:3])
        raise ConfigError(f"{section.where}.parameters: expected the names calibrate-rig writes "
                          f"({expected}, ...), got {list(names)[:4]}")
    p = parameters.size
    cov = section.array("covariance", (p, p))
    if not np.allclose(cov, cov.T, rtol=1e-6, atol=0) or np.linalg.eigvalsh(cov).min() < -1e-12 * (
            np.abs(cov).max()):
        raise ConfigError(f"{section.where}.covariance: not a symmetric positive semi-definite "
                          "matrix")
    return RigUncertainty(parameters, 0.5 * (cov + cov.T),
                          section.number("sigma_px", minimum=0.0),
                          section.integer("views", minimum=1))


@dataclass(frozen=True)
class SystematicError:
    """The rig calibration's share of every measurement over a loop (1 sd, m and rad)."""

    distance_m: float
    extent_m: float
    poses: int
    after_alignment_rms_m: float     # position RMS over the poses left by the best rigid motion
    scale_sd: float                  # isotropic scale (relative; the arm's size takes it)
    depth_scale_sd: float            # scale along the left optical axis alone (relative)
    position_sd_m: float             # before alignment (RMS over the poses; camera_from_base
    rotation_sd_rad: float           # absorbs most of it)
    frame_noise_m: float             # one frame's random position error (RMS over the poses)
    sigma_px: float                  # the corner noise that frame noise is for

    def to_dict(self) -> dict:
        return {"distance_m": self.distance_m, "extent_m": self.extent_m, "poses": self.poses,
                "after_alignment_rms_m": self.after_alignment_rms_m,
                "scale_sd": self.scale_sd, "depth_scale_sd": self.depth_scale_sd,
                "position_sd_m": self.position_sd_m, "rotation_sd_rad": self.rotation_sd_rad,
                "frame_noise_m": self.frame_noise_m, "sigma_px": self.sigma_px}

    def summary(self) -> str:
        return (f"over a {self.extent_m:.2f} m loop at {self.distance_m:.2f} m the rig's "
                f"calibration leaves {self.after_alignment_rms_m * 1e6:.1f} um RMS after the best "
                f"rigid alignment (1 sd; scale {self.scale_sd * 1e6:.0f} ppm, depth scale "
                f"{self.depth_scale_sd * 1e6:.0f} ppm), against one frame's noise of "
                f"{self.frame_noise_m * 1e6:.1f} um at {self.sigma_px:.3f} px")


def loop_poses(rig: StereoRig, target: CharucoTarget, distance: float, extent: float,
               n: int = 30) -> np.ndarray:
    """Return n left_from_target poses spread like a loop's: a cube of side extent at distance,
    tilted up to 30 deg (the pose set the figures are over; fixed, so that they repeat)."""
    from .render import random_target_poses

    return random_target_poses(rig, target, n, seed=11, distance=distance, spread=extent / 2)


def measured_poses(rig: StereoRig, true_rig: StereoRig, target: CharucoTarget,
                   poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, list]:
    """Return (centres (n, 3), rotation errors (n, 3), measurements): the board centre and
    orientation that `rig` measures from the noise-free corners `true_rig` sees at `poses`."""
    estimator = StereoPoseEstimator(rig, target)
    layout = target.chessboard_corners()
    ids = np.arange(len(layout))
    centres, turns, found = [], [], []
    for pose in poses:
        points = layout @ pose[:3, :3].T + pose[:3, 3]
        right = points @ true_rig.right_from_left[:3, :3].T + true_rig.right_from_left[:3, 3]
        m = estimator.from_corners(Corners(ids, true_rig.left.project(points)),
                                   Corners(ids, true_rig.right.project(right)))
        if not m.accepted:
            raise ValueError(f"the rig cannot measure a loop pose: {m.reason}")
        est = m.camera_from_target
        centres.append(est[:3, :3] @ target.centre + est[:3, 3])
        turns.append(so3_log(est[:3, :3] @ pose[:3, :3].T))
        found.append(m)
    return np.array(centres), np.array(turns), found


def sensitivity(rig: StereoRig, parameters: RigParameters, target: CharucoTarget,
                poses: np.ndarray, steps: np.ndarray):
    """Return d measured pose / d rig parameter at `poses` as (n, 6, p) in the estimator's
    measurement order (target origin x y z, rotation vector on the left, left optical frame),
    the board centres' (3 n, p), the centres (n, 3) and the measurements at the rig itself.
    Finite differences of `steps` (p,) (the parameters' sd: the error is linear over it)."""
    base_c, base_r, found = measured_poses(rig, rig, target, poses)
    base_t = np.array([m.camera_from_target[:3, 3] for m in found])
    x0 = parameters.vector(rig)
    d_pose = np.zeros((len(poses), 6, x0.size))
    d_centre = np.zeros((base_c.size, x0.size))
    for k in range(x0.size):
        step = steps[k] if steps[k] > 0 else 1e-9
        x = x0.copy()
        x[k] += step
        c, r, moved = measured_poses(parameters.rig(x), rig, target, poses)
        t = np.array([m.camera_from_target[:3, 3] for m in moved])
        d_pose[:, :3, k], d_pose[:, 3:, k] = (t - base_t) / step, (r - base_r) / step
        d_centre[:, k] = (c - base_c).reshape(-1) / step
    return d_pose, d_centre, base_c, found


def systematic_modes(uncertainty: RigUncertainty, rig: StereoRig, target: CharucoTarget,
                     poses: np.ndarray) -> np.ndarray:
    """Return the rig calibration's error at `poses` as independent 1-sd modes (p, n, 6): every
    reading shares them (the estimator carries them as a systematic term)."""
    d_pose, _, _, _ = sensitivity(rig, uncertainty.parameters, target, poses, uncertainty.sd)
    vals, vecs = np.linalg.eigh(uncertainty.covariance)
    root = vecs * np.sqrt(np.clip(vals, 0.0, None))           # covariance = root root'
    return np.einsum("nik,km->mni", d_pose, root)


def _rigid_motions(points: np.ndarray) -> np.ndarray:
    """Return how a small rigid motion (translation, rotation vector) moves points (3 n, 6)."""
    return np.concatenate([np.broadcast_to(np.eye(3), (len(points), 3, 3)), -hat(points)],
                          axis=2).reshape(-1, 6)


def rigid_residual(errors: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Return position errors (n, 3) less the small rigid motion that fits them best."""
    g = _rigid_motions(points)
    e = errors.reshape(-1)
    return (e - g @ np.linalg.lstsq(g, e, rcond=None)[0]).reshape(-1, 3)


def systematic_error(rig: StereoRig, uncertainty: RigUncertainty, target: CharucoTarget, *,
                     distance: float = 1.0, extent: float = 0.2,
                     poses: np.ndarray | None = None) -> SystematicError:
    """Propagate the rig calibration's covariance to a loop's poses: left_from_target (n, 4, 4),
    by default loop_poses at distance and extent (given poses: their own median distance and
    largest extent are reported)."""
    if poses is None:
        poses = loop_poses(rig, target, distance, extent)
    covariance = uncertainty.covariance
    d_pose, d_c, base_c, found = sensitivity(rig, uncertainty.parameters, target, poses,
                                             uncertainty.sd)
    distance = float(np.median(np.linalg.norm(base_c, axis=1)))
    extent = float(np.ptp(base_c, axis=0).max())
    d_r = d_pose[:, 3:, :].reshape(-1, covariance.shape[0])
    cov_c = d_c @ covariance @ d_c.T
    n = len(poses)
    centred = base_c - base_c.mean(axis=0)
    g = _rigid_motions(base_c)
    residual = np.eye(3 * n) - g @ np.linalg.pinv(g)
    after = residual @ cov_c @ residual.T

    def scale_sd(direction: np.ndarray) -> float:
        design = np.column_stack([g, direction.reshape(-1)])
        row = np.linalg.pinv(design)[-1]
        return float(np.sqrt(row @ cov_c @ row))

    depth = np.zeros_like(centred)
    depth[:, 2] = centred[:, 2]
    noise = []
    for m in found:
        # The frame's covariance scaled to the corner noise stated (noise-free corners: 1e-3 px).
        lever = np.hstack([np.eye(3), -hat(m.camera_from_target[:3, :3] @ target.centre)])
        cov = m.covariance * (uncertainty.sigma_px / m.sigma_px) ** 2
        noise.append(np.trace(lever @ cov @ lever.T))
    return SystematicError(
        distance, extent, n, float(np.sqrt(np.trace(after) / n)), scale_sd(centred),
        scale_sd(depth), float(np.sqrt(np.trace(cov_c) / n)),
        float(np.sqrt(np.trace(d_r @ covariance @ d_r.T) / n)),
        float(np.sqrt(np.mean(noise))), uncertainty.sigma_px)


def rig_systematic(rig_file, target_file):
    """Return (a function of a loop's measured poses (N, 4, 4) giving the rig calibration's
    modes (k, N, 6), or None; what to tell the user) for the estimator, from a rig file."""
    from functools import partial

    from .rig import load_rig
    from .target import load_target

    rig = load_rig(rig_file)
    uncertainty = read_uncertainty(rig_file, rig)
    if uncertainty is None:
        return None, (f"{rig_file} states no calibration uncertainty (not written by "
                      "calibrate-rig): the accuracy figures leave the rig's share out")
    return (partial(systematic_modes, uncertainty, rig, load_target(target_file)),
            f"{rig_file}: the accuracy figures include the rig calibration's share "
            f"({uncertainty.views} views)")
