"""Target pose from a stereo pair: triangulate, rigid fit, refine on reprojection, covariance.

METHOD.md section 6. Pose parameters and covariance follow the estimator's measurement
convention: x y z is the target origin in the left optical frame (m), rx ry rz a rotation vector
applied on the left of the rotation (rad, left frame): T = (exp(phi) R, t + rho).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from ..kinematics.se3 import hat, make_transform, quat_from_rotation, so3_exp
from .charuco import CornerDetector, Corners
from .rig import CameraModel, StereoRig
from .target import CharucoTarget


@dataclass(frozen=True)
class Acceptance:
    """When a frame is rejected rather than published."""

    min_corners: int = 8                 # seen in both views
    max_reprojection_px: float = 0.5     # RMS over both images after the refinement
    max_rigid_rms: float = 0.002         # m, triangulated corners against the board layout
    max_skew: float = 0.002              # s between the two exposures' mid-points


@dataclass
class StereoMeasurement:
    """One frame's result. If not accepted, `reason` says why and the pose fields are None."""

    accepted: bool
    reason: str | None = None
    stamp: float | None = None
    camera_from_target: np.ndarray | None = None     # (4, 4), left optical frame
    covariance: np.ndarray | None = None             # (6, 6) x y z rx ry rz
    corners_used: int = 0
    reprojection_rms_px: float | None = None
    sigma_px: float | None = None                    # a-posteriori corner noise
    skew: float | None = None
    self_check: dict = field(default_factory=dict)

    @property
    def rejection(self) -> str | None:
        """Return the kind of rejection (the reason without its figures), for counting."""
        return None if self.reason is None else self.reason.split(":")[0].split(" (")[0]

    @property
    def position(self) -> np.ndarray:
        return self.camera_from_target[:3, 3]

    @property
    def quaternion_xyzw(self) -> np.ndarray:
        return quat_from_rotation(self.camera_from_target[:3, :3])

    @property
    def rpy(self) -> np.ndarray:
        """Return REP-103 fixed-axis roll, pitch, yaw (rad): R = Rz(yaw) Ry(pitch) Rx(roll)."""
        return Rotation.from_matrix(self.camera_from_target[:3, :3]).as_euler("xyz")

    def to_dict(self) -> dict:
        """Return the JSON form (the `robot-phm measure` contract)."""
        out = {"accepted": self.accepted, "reason": self.reason, "stamp": self.stamp,
               "corners_used": int(self.corners_used),
               "reprojection_rms_px": self.reprojection_rms_px}
        if self.accepted:
            out.update({"frame": "left camera optical (x right, y down, z forward)",
                        "position": self.position.tolist(),
                        "quaternion_xyzw": self.quaternion_xyzw.tolist(),
                        "rpy": self.rpy.tolist(),
                        "covariance": self.covariance.tolist(),
                        "covariance_order": ["x", "y", "z", "rx", "ry", "rz"],
                        "sigma_px": self.sigma_px, "self_check": self.self_check})
        if self.skew is not None:
            out["skew_s"] = self.skew
        return out


def kabsch(model_points: np.ndarray, measured: np.ndarray, *, with_scale: bool = False):
    """Return (R, t, s) minimising |s R model + t - measured|^2 over points (n, 3) (Umeyama)."""
    mu_a, mu_b = model_points.mean(axis=0), measured.mean(axis=0)
    a, b = model_points - mu_a, measured - mu_b
    u, sing, vt = np.linalg.svd(b.T @ a)
    d = np.sign(np.linalg.det(u @ vt))
    fix = np.diag([1.0, 1.0, d])
    rot = u @ fix @ vt
    scale = float((sing * np.diag(fix)).sum() / (a ** 2).sum()) if with_scale else 1.0
    return rot, mu_b - scale * rot @ mu_a, scale


def _project(camera: CameraModel, points: np.ndarray):
    """Return pixels (n, 2) and d pixel / d point (n, 2, 3) for points (n, 3) in the camera frame."""
    pix, jac = cv2.projectPoints(points.reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                 camera.camera_matrix, camera.dist_coeffs)
    # Columns 3..5 of OpenCV's Jacobian are d/dtvec; with rvec = tvec = 0 that is d/dpoint.
    return pix.reshape(-1, 2), jac[:, 3:6].reshape(-1, 2, 3)


class StereoPoseEstimator:
    """Turn a stereo pair (or the corners found in it) into a StereoMeasurement."""

    def __init__(self, rig: StereoRig, target: CharucoTarget,
                 acceptance: Acceptance | None = None, *, iterations: int = 6,
                 refinement: str = "model"):
        self.rig = rig
        self.target = target
        self.acceptance = acceptance or Acceptance()
        self.detector = CornerDetector(target, refinement)
        self.layout = target.chessboard_corners()
        self.iterations = iterations
        rot = rig.right_from_left
        self._proj_left = np.hstack([np.eye(3), np.zeros((3, 1))])
        self._proj_right = rot[:3, :]

    def measure(self, left: np.ndarray, right: np.ndarray, *, stamp_left: float | None = None,
                stamp_right: float | None = None, exposure: float = 0.0) -> StereoMeasurement:
        """Detect and estimate from two grey images; stamps are exposure starts (s)."""
        return self.from_corners(self.detector.detect(left), self.detector.detect(right),
                                 stamp_left=stamp_left, stamp_right=stamp_right,
                                 exposure=exposure)

    def from_corners(self, left: Corners, right: Corners, *, stamp_left: float | None = None,
                     stamp_right: float | None = None, exposure: float = 0.0) -> StereoMeasurement:
        acc = self.acceptance
        stamp, skew = None, None
        if stamp_left is not None and stamp_right is not None:
            mid_l, mid_r = stamp_left + exposure / 2, stamp_right + exposure / 2
            stamp, skew = 0.5 * (mid_l + mid_r), abs(mid_l - mid_r)
            if skew > acc.max_skew:
                return StereoMeasurement(False, f"views out of sync: skew {skew * 1e3:.2f} ms > "
                                         f"{acc.max_skew * 1e3:.2f} ms", stamp, skew=skew)
        common, il, ir = np.intersect1d(left.ids, right.ids, return_indices=True)
        if len(common) < acc.min_corners:
            return StereoMeasurement(False, f"too few corners seen in both views ({len(common)} < "
                                     f"{acc.min_corners}; left {len(left)}, right {len(right)})",
                                     stamp, corners_used=len(common), skew=skew)
        pl, pr = left.pixels[il], right.pixels[ir]
        model = self.layout[common]
        points = self.triangulate(pl, pr)
        rot, trans, scale = kabsch(model, points, with_scale=True)
        rigid = points - (scale * model @ rot.T + trans)
        rigid_rms = float(np.sqrt((rigid ** 2).sum(axis=1).mean()))
        self_check = {"scale_error": scale - 1.0, "rigid_rms_m": rigid_rms,
                      "distance_error_rms_m": self._distance_error(model, points)}
        if rigid_rms > acc.max_rigid_rms or not np.isfinite(rigid_rms):
            return StereoMeasurement(False, f"target rigid-body check failed: triangulated corners "
                                     f"deviate {rigid_rms * 1e3:.2f} mm RMS from the board layout",
                                     stamp, corners_used=len(common), skew=skew,
                                     self_check=self_check)
        rot, trans, _ = kabsch(model, points)
        pose, residual, jac, scale_column = self._refine(make_transform(rot, trans), model, pl, pr)
        n_obs = residual.size
        ssr = float(residual @ residual)
        rms = float(np.sqrt(ssr / (n_obs / 2)))
        if rms > acc.max_reprojection_px:
            return StereoMeasurement(False, f"reprojection error too high: {rms:.3f} px RMS > "
                                     f"{acc.max_reprojection_px} px", stamp,
                                     corners_used=len(common), reprojection_rms_px=rms, skew=skew,
                                     self_check=self_check)
        sigma = max(np.sqrt(ssr / max(n_obs - 6, 1)), 1e-3)
        cov = sigma ** 2 * np.linalg.inv(jac.T @ jac)
        self_check.update(_scale_check(jac, scale_column, residual, sigma))
        return StereoMeasurement(True, None, stamp, pose, cov, len(common), rms, float(sigma),
                                 skew, self_check)

    def triangulate(self, pixels_left: np.ndarray, pixels_right: np.ndarray) -> np.ndarray:
        """Return points (n, 3) in the left optical frame from matched pixels (n, 2) (DLT)."""
        norm_l = cv2.undistortPoints(pixels_left.reshape(-1, 1, 2), self.rig.left.camera_matrix,
                                     self.rig.left.dist_coeffs).reshape(-1, 2)
        norm_r = cv2.undistortPoints(pixels_right.reshape(-1, 1, 2),
                                     self.rig.right.camera_matrix,
                                     self.rig.right.dist_coeffs).reshape(-1, 2)
        hom = cv2.triangulatePoints(self._proj_left, self._proj_right, norm_l.T, norm_r.T)
        return (hom[:3] / hom[3]).T

    def _refine(self, pose: np.ndarray, model: np.ndarray, pl: np.ndarray, pr: np.ndarray):
        """Gauss-Newton on (rho, phi), minimising reprojection error in both images (px)."""
        rl = self.rig.right_from_left
        for _ in range(self.iterations):
            p_left = model @ pose[:3, :3].T + pose[:3, 3]
            p_right = p_left @ rl[:3, :3].T + rl[:3, 3]
            proj_l, jl = _project(self.rig.left, p_left)
            proj_r, jr = _project(self.rig.right, p_right)
            # d p_left / d(rho, phi) = [I, -hat(R P)] for T = (exp(phi) R, t + rho).
            rp = model @ pose[:3, :3].T
            d_point = np.concatenate([np.broadcast_to(np.eye(3), (len(model), 3, 3)), -hat(rp)],
                                     axis=2)
            jac = np.concatenate([jl @ d_point, jr @ rl[:3, :3] @ d_point]).reshape(-1, 6)
            # d pixels / d board scale: the points s R P + t move along R P.
            scale_column = np.concatenate([(jl @ rp[:, :, None])[..., 0],
                                           (jr @ rl[:3, :3] @ rp[:, :, None])[..., 0]]).reshape(-1)
            residual = np.concatenate([proj_l - pl, proj_r - pr]).reshape(-1)
            step = np.linalg.lstsq(jac, -residual, rcond=None)[0]
            pose = make_transform(so3_exp(step[3:]) @ pose[:3, :3], pose[:3, 3] + step[:3])
            if np.max(np.abs(step)) < 1e-12:
                break
        p_left = model @ pose[:3, :3].T + pose[:3, 3]
        p_right = p_left @ rl[:3, :3].T + rl[:3, 3]
        residual = np.concatenate([_project(self.rig.left, p_left)[0] - pl,
                                   _project(self.rig.right, p_right)[0] - pr]).reshape(-1)
        return pose, residual, jac, scale_column

    @staticmethod
    def _distance_error(model: np.ndarray, points: np.ndarray) -> float:
        """Return the RMS (m) of corner-to-corner distances against the layout's (self-check)."""
        i, j = np.triu_indices(len(model), 1)
        d_model = np.linalg.norm(model[i] - model[j], axis=1)
        d_meas = np.linalg.norm(points[i] - points[j], axis=1)
        return float(np.sqrt(np.mean((d_meas - d_model) ** 2)))


def _scale_check(jac: np.ndarray, scale_column: np.ndarray, residual: np.ndarray,
                 sigma: float) -> dict:
    """Return the board's scale as both views see it, against its own uncertainty.

    One Gauss-Newton step from the fitted pose with the board's scale freed: the scale that the
    two images agree on. A right rig calibration gives scale_error within its sd (z ~ N(0, 1));
    a wrong baseline or distortion makes the views disagree on depth and shows as scale, many sd
    out. (A board printed at the wrong size shows the same way.)
    """
    full = np.column_stack([jac, scale_column])
    try:
        inverse = np.linalg.inv(full.T @ full)
    except np.linalg.LinAlgError:
        return {}
    scale_error = float(-(inverse @ full.T @ residual)[6])
    sd = float(sigma * np.sqrt(inverse[6, 6]))
    return {"scale_error": scale_error, "scale_sd": sd, "scale_z": scale_error / sd}
