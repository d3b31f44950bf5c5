"""The stereo rig's joint bundle adjustment: both cameras' intrinsics, their distortion, the
right_from_left transform and every board view's pose, fitted together to all the corners seen,
with the covariance of the rig's parameters (OpenCV's calibrateCamera gives marginal standard
deviations of one camera; what a rig's calibration is worth needs the rig's whole covariance).

The rig's parameter vector, in the order of RigParameters.names: per camera fx fy cx cy k1 k2 p1
p2 (and k3 when it is estimated), then right_from_left as a rotation vector applied on the left
(rad) and its translation (m).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares

from ..kinematics.se3 import hat, make_transform, so3_exp, so3_left_jacobian, so3_log
from .rig import CameraModel, StereoRig

CAMERA_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


@dataclass(frozen=True)
class RigParameters:
    """How a rig maps to a parameter vector and back; the other distortion terms stay fixed."""

    template: StereoRig
    n_distortion: int = 4              # k1 k2 p1 p2 (5: also k3)

    @property
    def per_camera(self) -> int:
        return 4 + self.n_distortion

    @property
    def names(self) -> tuple[str, ...]:
        cam = CAMERA_NAMES[:self.per_camera]
        return (tuple(f"left.{n}" for n in cam) + tuple(f"right.{n}" for n in cam)
                + tuple(f"right_from_left.{n}" for n in ("rx", "ry", "rz", "x", "y", "z")))

    @property
    def size(self) -> int:
        return 2 * self.per_camera + 6

    def vector(self, rig: StereoRig) -> np.ndarray:
        parts = []
        for cam in (rig.left, rig.right):
            k = cam.camera_matrix
            parts += [k[0, 0], k[1, 1], k[0, 2], k[1, 2], *cam.dist_coeffs[:self.n_distortion]]
        rl = rig.right_from_left
        return np.array([*parts, *so3_log(rl[:3, :3]), *rl[:3, 3]], float)

    def rig(self, x: np.ndarray) -> StereoRig:
        cams = []
        for i, cam in enumerate((self.template.left, self.template.right)):
            p = x[i * self.per_camera:(i + 1) * self.per_camera]
            k = np.array([[p[0], 0.0, p[2]], [0.0, p[1], p[3]], [0.0, 0.0, 1.0]])
            d = np.array(cam.dist_coeffs, float).copy()
            d[:self.n_distortion] = p[4:]
            cams.append(CameraModel(k, d, cam.image_size))
        e = x[2 * self.per_camera:]
        return StereoRig(cams[0], cams[1], make_transform(so3_exp(e[:3]), e[3:]))


@dataclass(frozen=True)
class View:
    """The corners of one board view: board points (n, 3) m and pixels (n, 2); a side the board
    was not found in has None."""

    left: tuple[np.ndarray, np.ndarray] | None
    right: tuple[np.ndarray, np.ndarray] | None


@dataclass(frozen=True)
class BundleResult:
    rig: StereoRig
    parameters: RigParameters
    covariance: np.ndarray           # (p, p) of the rig's parameters, board poses marginalised
    sigma_px: float                  # a-posteriori corner noise
    rms_px: float
    observations: int                # pixel coordinates fitted
    views: int


def _side(points_camera, camera: CameraModel, n_distortion: int):
    """Return pixels (2n,), d pixel / d point (n, 2, 3) and d pixel / d intrinsics (2n, k)."""
    pix, jac = cv2.projectPoints(points_camera.reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                 camera.camera_matrix, camera.dist_coeffs)
    # OpenCV's columns: rvec 3, tvec 3 (with both zero: d/d point), fx fy, cx cy, distortion.
    return pix.reshape(-1), jac[:, 3:6].reshape(-1, 2, 3), jac[:, 6:10 + n_distortion]


def adjust(rig: StereoRig, views: list[View], left_from_board: list[np.ndarray], *,
           n_distortion: int = 4) -> BundleResult:
    """Refine rig and board poses (views' left_from_board (4, 4), a start) on all corners."""
    params = RigParameters(rig, n_distortion)
    n_rig, pc = params.size, params.per_camera
    x0 = np.concatenate([params.vector(rig)] + [np.r_[so3_log(p[:3, :3]), p[:3, 3]]
                                                 for p in left_from_board])
    observed = np.concatenate([s[1].reshape(-1) for v in views for s in (v.left, v.right)
                               if s is not None])
    rows = observed.size

    def model(x):
        """Return the predicted pixels (rows,) and their Jacobian (rows, parameters)."""
        r = params.rig(x[:n_rig])
        e_rot, rl_rot, rl_t = x[2 * pc:2 * pc + 3], r.right_from_left[:3, :3], x[2 * pc + 3:n_rig]
        pred, jac, row = np.empty(rows), np.zeros((rows, x.size)), 0
        for i, view in enumerate(views):
            col = n_rig + 6 * i
            v, t = x[col:col + 3], x[col + 3:col + 6]
            rot, j_v = so3_exp(v), so3_left_jacobian(v)
            for side, s in ((0, view.left), (1, view.right)):
                if s is None:
                    continue
                rx = s[0] @ rot.T                          # R X, board points turned
                d_v = -hat(rx) @ j_v                       # d (R X + t) / d v
                if side == 0:
                    points, turn = rx + t, np.eye(3)
                else:
                    y = rx + t
                    points, turn = y @ rl_rot.T + rl_t, rl_rot
                pix, d_point, d_intr = _side(points, (r.left, r.right)[side], n_distortion)
                n = pix.size
                pred[row:row + n] = pix
                jac[row:row + n, side * pc:(side + 1) * pc] = d_intr
                jac[row:row + n, col:col + 3] = (d_point @ turn @ d_v).reshape(n, 3)
                jac[row:row + n, col + 3:col + 6] = (d_point @ turn).reshape(n, 3)
                if side == 1:
                    d_e = -hat(y @ rl_rot.T) @ so3_left_jacobian(e_rot)
                    jac[row:row + n, 2 * pc:2 * pc + 3] = (d_point @ d_e).reshape(n, 3)
                    jac[row:row + n, 2 * pc + 3:n_rig] = d_point.reshape(n, 3)
                row += n
        return pred, jac

    cache: dict = {}

    def evaluate(x):
        if cache.get("x") is None or not np.array_equal(cache["x"], x):
            cache["x"], (cache["pred"], cache["jac"]) = x.copy(), model(x)
        return cache["pred"], cache["jac"]

    fit = least_squares(lambda x: evaluate(x)[0] - observed, x0, jac=lambda x: evaluate(x)[1],
                        x_scale="jac", method="lm", xtol=1e-12, ftol=1e-12, gtol=1e-12)
    jac = evaluate(fit.x)[1]
    ssr = float(fit.fun @ fit.fun)
    dof = max(rows - x0.size, 1)
    sigma = np.sqrt(ssr / dof)
    # The rig block of the inverse normal matrix (the board poses marginalised), computed on
    # unit-norm columns: focal lengths (1e3 px) and distortion (1e-2) differ by 1e5 in scale.
    norms = np.linalg.norm(jac, axis=0)
    norms[norms == 0] = 1.0
    unit = jac / norms
    inverse = np.linalg.inv(unit.T @ unit) / np.outer(norms, norms)
    covariance = sigma ** 2 * inverse[:n_rig, :n_rig]
    return BundleResult(params.rig(fit.x[:n_rig]), params, covariance, float(sigma),
                        float(np.sqrt(ssr / (rows / 2))), rows, len(views))
