"""Camera and stereo-rig models in OpenCV conventions, and their YAML files.

A camera's optical frame: x right, y down, z along the optical axis (OpenCV, REP-103 `_optical`).
`right_from_left` maps points from the left optical frame to the right one, x_r = R x_l + T, which
is what cv2.stereoCalibrate returns as (R, T).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..io.config_file import ConfigError, Section, load_yaml, read_transform
from ..kinematics.se3 import invert, make_transform

RIG_FORMAT = "robot_phm.stereo_rig"
RIG_VERSION = 1


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera with OpenCV distortion; image_size is (width, height) px."""

    camera_matrix: np.ndarray      # (3, 3) px
    dist_coeffs: np.ndarray        # (5,) k1 k2 p1 p2 k3 (or OpenCV's longer forms)
    image_size: tuple[int, int]

    @property
    def focal_length(self) -> float:
        return float(0.5 * (self.camera_matrix[0, 0] + self.camera_matrix[1, 1]))

    def project(self, points_camera: np.ndarray) -> np.ndarray:
        """Return pixel coordinates (N, 2) of points (N, 3) m in this camera's optical frame."""
        pts = np.asarray(points_camera, dtype=np.float64).reshape(-1, 1, 3)
        pix, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.camera_matrix,
                                   self.dist_coeffs)
        return pix.reshape(-1, 2)

    def in_view(self, points_camera: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """Return (N,) bool: in front of the camera and inside the image by margin_px."""
        pts = np.asarray(points_camera, dtype=float).reshape(-1, 3)
        ahead = pts[:, 2] > 1e-3
        pix = self.project(np.where(ahead[:, None], pts, [0.0, 0.0, 1.0]))
        w, h = self.image_size
        inside = ((pix[:, 0] >= margin_px - 0.5) & (pix[:, 0] <= w - 0.5 - margin_px)
                  & (pix[:, 1] >= margin_px - 0.5) & (pix[:, 1] <= h - 0.5 - margin_px))
        return ahead & inside

    def differences(self, size, k, d, *, tolerance_px: float = 0.5,
                    tolerance_distortion: float = 1e-3) -> list[str]:
        """Say where another calibration of this camera (a driver's CameraInfo: size (w, h), K
        (9,), D) differs from this one: each figure beyond its tolerance, with both values; []
        when they agree. K all zero (an uncalibrated driver) has nothing to compare."""
        k = np.asarray(k, float).reshape(-1)
        found = []
        if tuple(int(v) for v in size) != tuple(self.image_size):
            found.append(f"image size {int(size[0])}x{int(size[1])} px against the rig file's "
                         f"{self.image_size[0]}x{self.image_size[1]}")
        if k.size != 9 or not np.any(k):
            return found
        mine = self.camera_matrix.reshape(-1)
        for name, i in (("fx", 0), ("fy", 4), ("cx", 2), ("cy", 5)):
            if abs(k[i] - mine[i]) > tolerance_px:
                found.append(f"{name} {k[i]:.2f} px against the rig file's {mine[i]:.2f} px")
        d = np.asarray(d, float).reshape(-1)
        ours = np.zeros(max(d.size, self.dist_coeffs.size))
        theirs = ours.copy()
        ours[:self.dist_coeffs.size], theirs[:d.size] = self.dist_coeffs.reshape(-1), d
        worst = int(np.argmax(np.abs(theirs - ours)))
        if abs(theirs[worst] - ours[worst]) > tolerance_distortion:
            names = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
            label = names[worst] if worst < len(names) else f"d[{worst}]"
            found.append(f"distortion {label} {theirs[worst]:.5f} against the rig file's "
                         f"{ours[worst]:.5f}")
        return found


@dataclass(frozen=True)
class StereoRig:
    """Two cameras and the transform between their optical frames."""

    left: CameraModel
    right: CameraModel
    right_from_left: np.ndarray    # (4, 4)

    @property
    def baseline(self) -> float:
        return float(np.linalg.norm(self.right_from_left[:3, 3]))

    def right_centre_in_left(self) -> np.ndarray:
        """Return the right camera's centre (3,) m in the left optical frame."""
        return invert(self.right_from_left)[:3, 3]


def _camera(section: Section) -> CameraModel:
    size = section.array("image_size", (2,))
    if np.any(size < 1) or np.any(size != np.round(size)):
        raise ConfigError(f"{section.where}.image_size: expected two positive integers")
    k = section.array("camera_matrix", (3, 3))
    if k[0, 0] <= 0 or k[1, 1] <= 0 or not np.allclose(k[2], [0, 0, 1]):
        raise ConfigError(f"{section.where}.camera_matrix: expected [[fx,0,cx],[0,fy,cy],[0,0,1]]"
                          " with positive focal lengths")
    dist = section.array("dist_coeffs", default=np.zeros(5)).reshape(-1)
    if dist.size not in (4, 5, 8, 12, 14):
        raise ConfigError(f"{section.where}.dist_coeffs: OpenCV takes 4, 5, 8, 12 or 14 values,"
                          f" got {dist.size}")
    return CameraModel(k, dist, (int(size[0]), int(size[1])))


def load_rig(path) -> StereoRig:
    """Return the stereo rig described by a robot_phm.stereo_rig YAML file."""
    doc = load_yaml(path, RIG_FORMAT)
    cameras = doc.section("cameras")
    return StereoRig(_camera(cameras.section("left")), _camera(cameras.section("right")),
                     read_transform(doc.section("right_from_left")))


def _camera_to_dict(camera: CameraModel) -> dict:
    return {"image_size": list(camera.image_size),
            "camera_matrix": [[float(v) for v in row] for row in camera.camera_matrix],
            "dist_coeffs": [float(v) for v in camera.dist_coeffs]}


def rig_to_dict(rig: StereoRig) -> dict:
    """Return the YAML document of a rig (OpenCV conventions)."""
    return {"format": RIG_FORMAT, "version": RIG_VERSION,
            "cameras": {"left": _camera_to_dict(rig.left), "right": _camera_to_dict(rig.right)},
            "right_from_left": {
                "rotation": [[float(v) for v in row] for row in rig.right_from_left[:3, :3]],
                "position": [float(v) for v in rig.right_from_left[:3, 3]]}}


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Return world_from_optical (4, 4) for a camera at eye looking at target, image y down."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: the viewing direction is parallel to `up`")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_transform(np.column_stack([x, y, z]), np.asarray(eye, float))
