"""Synthetic stereo images of the ChArUco plate, for the simulated rig, tests and benchmarks.

Each output pixel is the average of s x s sub-pixels; a sub-pixel at supersampled index c_s sits
at image coordinate (c_s + 0.5) / s - 0.5 (pixel centres at integers, as OpenCV's corners are).
A sub-pixel is traced back through the lens: its ideal (undistorted) position comes from a
per-camera map computed once with cv2.undistortPoints and interpolated bilinearly (distortion is
smooth), then the plate's homography gives the texture coordinate. Only the plate's bounding box
is traced; the rest of the frame is background. The optics (a Gaussian blur and a defocus disc)
act on the sub-pixels, before the pixel's area average, so that blur below a pixel is real. Then
exposure gain, shot and read noise and an optional occluding band; everything random comes from
the seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .charuco import make_board
from .rig import CameraModel, StereoRig
from .target import CharucoTarget

UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-12)


@dataclass(frozen=True)
class RenderSettings:
    """Image formation: grey levels are of an 8-bit mono sensor."""

    supersample: int = 3
    texture_px_per_square: int = 120
    texture_blur_texels: float = 1.5
    black: float = 30.0
    white: float = 220.0
    background: float = 60.0
    blur_sigma_px: float = 0.6          # optics: Gaussian sd, px
    defocus_px: float = 0.0             # optics: radius of the defocus disc, px
    read_noise: float = 1.5             # grey levels
    shot_noise: float = 0.02            # variance per grey level
    gain_range: tuple[float, float] = (0.85, 1.15)
    occlusion_probability: float = 0.0  # chance of a dark band across part of the plate

    @classmethod
    def optics(cls, blur_sigma_px: float, defocus_px: float = 0.0, **noise) -> RenderSettings:
        """Return settings that render the given optics faithfully down to sharp (blur 0).

        8 x 8 sub-pixels and a texture whose own edge ramp is 0.15 px at 1 m: the defaults'
        texture ramp (0.45 px) would blur every image by that much whatever the lens.
        """
        return cls(supersample=8, texture_px_per_square=360, texture_blur_texels=1.5,
                   blur_sigma_px=blur_sigma_px, defocus_px=defocus_px, **noise)

    @property
    def reach_px(self) -> float:
        """Return how far (px) the optics spread a point."""
        return 4.0 * self.blur_sigma_px + self.defocus_px


def _ideal_map(camera: CameraModel) -> np.ndarray:
    """Return the ideal (pinhole) pixel (H, W, 2) float32 of every distorted pixel centre."""
    w, h = camera.image_size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pts = np.stack([u, v], axis=-1).reshape(-1, 1, 2)
    ideal = cv2.undistortPoints(pts, camera.camera_matrix, camera.dist_coeffs, None,
                                camera.camera_matrix, criteria=UNDISTORT_CRITERIA)
    return ideal.reshape(h, w, 2).astype(np.float32)


class StereoRenderer:
    """Render left and right images of the target at a pose in the left optical frame."""

    def __init__(self, rig: StereoRig, target: CharucoTarget,
                 settings: RenderSettings | None = None):
        self.rig = rig
        self.target = target
        self.settings = settings or RenderSettings()
        s = self.settings
        px = s.texture_px_per_square
        board = make_board(target)
        image = board.generateImage((target.squares_x * px, target.squares_y * px), marginSize=0,
                                    borderBits=1)
        self.border_px = int(round(target.plate_margin / target.square_length * px))
        image = cv2.copyMakeBorder(image, *(4 * [self.border_px]), cv2.BORDER_CONSTANT, value=255)
        # A sharp texel step sampled at sub-pixels quantises edge positions; a ramp a few texels
        # wide is sampled without that bias (the optics blur comes later, in pixels).
        image = cv2.GaussianBlur(image.astype(np.float32) / 255.0, (0, 0), s.texture_blur_texels)
        self.texture = s.black + (s.white - s.black) * image
        self.px_per_m = px / target.square_length
        self._maps = [_ideal_map(rig.left), _ideal_map(rig.right)]
        self._last_trace: dict = {}
        # Background read noise is cut from one fixed field at a random offset per frame: white
        # within a frame, and drawing 1.3 M normals per image would halve the frame rate.
        w = max(rig.left.image_size[0], rig.right.image_size[0])
        h = max(rig.left.image_size[1], rig.right.image_size[1])
        self._noise_field = np.random.default_rng(0).standard_normal((2 * h, 2 * w),
                                                                     dtype=np.float32)

    def render(self, left_from_target: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Return (left, right) uint8 (H, W) images of the target at left_from_target (4, 4)."""
        rng = np.random.default_rng(seed)
        right_from_target = self.rig.right_from_left @ left_from_target
        return (self.render_view(0, left_from_target, rng),
                self.render_view(1, right_from_target, rng))

    def _plate_outline(self) -> np.ndarray:
        w, h = self.target.size
        m = self.target.plate_margin
        return np.array([[-m, -m, 0], [w + m, -m, 0], [w + m, h + m, 0], [-m, h + m, 0]], float)

    def render_view(self, which: int, camera_from_target: np.ndarray,
                    rng: np.random.Generator) -> np.ndarray:
        camera = (self.rig.left, self.rig.right)[which]
        s = self.settings
        w, h = camera.image_size
        gain = rng.uniform(*s.gain_range)
        level = s.background * gain
        oy, ox = rng.integers(0, h), rng.integers(0, w)
        out = level + np.sqrt(s.read_noise ** 2 + s.shot_noise * level) * self._noise_field[
            oy:oy + h, ox:ox + w]
        corners = self._plate_outline() @ camera_from_target[:3, :3].T + camera_from_target[:3, 3]
        normal_towards_camera = camera_from_target[:3, 2] @ camera_from_target[:3, 3] > 0
        if np.all(corners[:, 2] > 0.01) and normal_towards_camera:
            pix = camera.project(corners)
            pad = int(np.ceil(s.reach_px)) + 2
            x0, y0 = np.floor(pix.min(axis=0)).astype(int) - pad
            x1, y1 = np.ceil(pix.max(axis=0)).astype(int) + pad
            x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
            if x1 > x0 and y1 > y0:
                # A robot at rest shows the same pose frame after frame: trace it once.
                key = (which, camera_from_target.tobytes())
                if self._last_trace.get(which, (None,))[0] != key:
                    self._last_trace[which] = (key, self._trace(which, camera, camera_from_target,
                                                                x0, y0, x1, y1))
                roi = self._last_trace[which][1] * gain
                if s.occlusion_probability > 0 and rng.uniform() < s.occlusion_probability:
                    self._occlude(roi, pix - [x0, y0], rng)      # drawn antialiased, unblurred
                sigma = np.sqrt(s.read_noise ** 2 + s.shot_noise * np.maximum(roi, 0.0))
                out[y0:y1, x0:x1] = roi + sigma * rng.standard_normal(roi.shape, dtype=np.float32)
        np.clip(out, 0.0, 255.0, out=out)
        return (out + 0.5).astype(np.uint8)

    def _trace(self, which, camera, camera_from_target, x0, y0, x1, y1) -> np.ndarray:
        """Return the supersampled-and-averaged plate image over pixels [y0:y1, x0:x1]."""
        s = self.settings.supersample
        crop = self._maps[which][y0:y1, x0:x1]
        # INTER_LINEAR resizing samples the source at (c_s + 0.5) / s - 0.5: the same convention
        # as the sub-pixel positions, so this interpolates the ideal map at the sub-pixels.
        ideal = cv2.resize(crop, ((x1 - x0) * s, (y1 - y0) * s), interpolation=cv2.INTER_LINEAR)
        # Texture pixel (u, v) <-> board point ((u + 0.5) / ppm - margin, (v + 0.5) / ppm - margin).
        k = camera.camera_matrix
        r, t = camera_from_target[:3, :3], camera_from_target[:3, 3]
        board_to_ideal = k @ np.column_stack([r[:, 0], r[:, 1], t])
        ppm, m = self.px_per_m, self.border_px / self.px_per_m
        texture_to_board = np.array([[1 / ppm, 0, 0.5 / ppm - m], [0, 1 / ppm, 0.5 / ppm - m],
                                     [0, 0, 1]])
        ideal_to_texture = np.linalg.inv(board_to_ideal @ texture_to_board)
        map_uv = cv2.perspectiveTransform(ideal.reshape(-1, 1, 2), ideal_to_texture).reshape(
            ideal.shape)
        fine = cv2.remap(self.texture, map_uv, None, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=self.settings.background)
        return cv2.resize(self._optics(fine), (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)

    def _optics(self, fine: np.ndarray) -> np.ndarray:
        """Blur the sub-pixel image by the lens: Gaussian, then the defocus disc."""
        s = self.settings
        if s.blur_sigma_px > 0:
            fine = cv2.GaussianBlur(fine, (0, 0), s.blur_sigma_px * s.supersample,
                                    borderType=cv2.BORDER_REPLICATE)
        if s.defocus_px > 0:
            radius = s.defocus_px * s.supersample
            r = int(np.ceil(radius))
            yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
            disc = (xx ** 2 + yy ** 2 <= radius ** 2).astype(np.float32)
            fine = cv2.filter2D(fine, -1, disc / disc.sum(), borderType=cv2.BORDER_REPLICATE)
        return fine

    def _occlude(self, image: np.ndarray, plate_pix: np.ndarray, rng) -> None:
        """Draw a dark band (a cable, a hand) across a random part of the plate."""
        centre = plate_pix.mean(axis=0) + rng.uniform(-0.3, 0.3, 2) * np.ptp(plate_pix, axis=0)
        angle = rng.uniform(0, np.pi)
        length = 2 * np.ptp(plate_pix, axis=0).max()
        width = rng.uniform(0.08, 0.2) * np.ptp(plate_pix, axis=0).min()
        d = np.array([np.cos(angle), np.sin(angle)])
        n = np.array([-d[1], d[0]])
        poly = np.array([centre - d * length / 2 - n * width / 2, centre + d * length / 2 - n * width / 2,
                         centre + d * length / 2 + n * width / 2, centre - d * length / 2 + n * width / 2])
        cv2.fillPoly(image, [np.round(poly * 16).astype(np.int32)], float(self.settings.black * 0.6),
                     lineType=cv2.LINE_AA, shift=4)


def random_target_poses(rig: StereoRig, target: CharucoTarget, n: int, *, seed: int = 0,
                        distance: float = 1.0, spread: float = 0.1,
                        max_tilt: float = np.radians(30.0)) -> np.ndarray:
    """Return n left_from_target poses (n, 4, 4) facing the rig around `distance` m from it.

    The board centre is uniform in a cube of side 2 * spread around the point where the optical
    axes meet at `distance`; the board faces the rig's middle, tilted by up to max_tilt about a
    random in-plane axis and spun freely about its normal.
    """
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    right_centre = rig.right_centre_in_left()
    right_axis = rig.right_from_left[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    meet = 0.5 * (np.array([0.0, 0.0, distance]) + right_centre + distance * right_axis)
    rig_middle = 0.5 * right_centre
    out = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        centre = meet + rng.uniform(-spread, spread, 3)
        z = centre - rig_middle
        z /= np.linalg.norm(z)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        facing = np.column_stack([x, np.cross(z, x), z])
        axis_angle = rng.uniform(0, 2 * np.pi)
        tilt = max_tilt * np.sqrt(rng.uniform())
        tilt_vec = tilt * np.array([np.cos(axis_angle), np.sin(axis_angle), 0.0])
        rot = facing @ Rotation.from_rotvec(tilt_vec).as_matrix() @ Rotation.from_euler(
            "z", rng.uniform(-np.pi, np.pi)).as_matrix()
        out[i, :3, :3] = rot
        out[i, :3, 3] = centre - rot @ target.centre
    return out
