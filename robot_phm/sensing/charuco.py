"""ChArUco corner detection (OpenCV >= 4.7 object API, also 5.x) and sub-pixel refinement.

OpenCV finds the markers and interpolates the chessboard corners; cv2.cornerSubPix brings them
within about 0.1 px; the X-junction model fit (xcorner.py) then removes cornerSubPix's
pixel-locking bias, which on sharp optics is 0.04-0.09 px per corner.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .target import CharucoTarget
from .xcorner import refine_corners

# Refinement stops when a corner moves less than 1e-4 px (default criteria stop at ~1e-2 px).
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
REFINEMENTS = ("model", "subpix")
# The model fit uses pixels at least this far (px, on each board axis) inside the markers' gap,
# so that the blurred marker edges stay out of its window; where the gap is too narrow in the
# image for a window of MIN_HALF_WINDOW_PX either side of the corner (the plate far away or
# foreshortened) the margin shrinks towards MIN_GAP_MARGIN_PX. Measured on noise-free renders at
# 1.5 m (gap 3.6 px): a 2 px margin left fewer than the fit's 12 pixels at 95 % of the corners,
# which then kept cornerSubPix's 0.05 px bias (fixed per view: frames do not average it).
GAP_MARGIN_PX = 2.0
MIN_GAP_MARGIN_PX = 0.75
MIN_HALF_WINDOW_PX = 2.0


def make_board(target: CharucoTarget):
    """Return the cv2.aruco.CharucoBoard of a target description."""
    name = target.dictionary
    if not hasattr(cv2.aruco, name):
        raise ValueError(f"unknown ArUco dictionary {name!r} (OpenCV names like DICT_4X4_50)")
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    return cv2.aruco.CharucoBoard((target.squares_x, target.squares_y), target.square_length,
                                  target.marker_length, dictionary)


@dataclass(frozen=True)
class Corners:
    """Chessboard corners found in one image: ids (n,) int and pixels (n, 2) float64.

    sigma_px: the optical blur fitted at each corner (nan where the model fit was not used);
    model_fitted: how many corners the model fit refined (the others keep cornerSubPix's).
    """

    ids: np.ndarray
    pixels: np.ndarray
    sigma_px: np.ndarray | None = None
    model_fitted: int = 0

    def __len__(self) -> int:
        return len(self.ids)


class CornerDetector:
    """Find a ChArUco board's inner corners in 8-bit grey images.

    refinement "model" (default): cornerSubPix, then the X-junction model fit, unbiased to
    ~0.01 px on sharp and soft images; "subpix": cornerSubPix alone (0.02-0.09 px bias).
    """

    def __init__(self, target: CharucoTarget, refinement: str = "model"):
        if refinement not in REFINEMENTS:
            raise ValueError(f"unknown corner refinement {refinement!r}; choose one of "
                             f"{', '.join(REFINEMENTS)}")
        self.target = target
        self.refinement = refinement
        self.board = make_board(target)
        detector_params = cv2.aruco.DetectorParameters()
        detector_params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        # Two adaptive-threshold scales, 7 and 17 px, suit markers of 15-60 px (the plate at
        # 0.5-1.5 m); OpenCV's default adds 3 and 23 px and doubles the detection time.
        detector_params.adaptiveThreshWinSizeMin = 7
        detector_params.adaptiveThreshWinSizeMax = 17
        self.detector = cv2.aruco.CharucoDetector(self.board, cv2.aruco.CharucoParameters(),
                                                  detector_params)
        self.object_points = target.chessboard_corners()

    def detect(self, image: np.ndarray) -> Corners:
        """Return the corners in a grey (H, W) uint8 image; none found gives empty arrays."""
        if image.ndim == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        corners, ids, _, _ = self.detector.detectBoard(image)
        if corners is None or ids is None or len(ids) == 0:
            return Corners(np.zeros(0, dtype=int), np.zeros((0, 2)))
        corners = corners.astype(np.float32).reshape(-1, 1, 2)
        ids = ids.reshape(-1).astype(int)
        order = np.argsort(ids)
        ids, corners = ids[order], np.ascontiguousarray(corners[order])
        axes = self._local_axes(corners.reshape(-1, 2), ids)
        # The window must stay inside the corner's own two squares: the markers start
        # gap = (square - marker) / 2 from the corner, so take a bit less than that in pixels.
        gap = 0.5 * (self.target.square_length - self.target.marker_length)
        if axes is None:
            win = 2
        else:
            px_per_m = np.linalg.norm(axes, axis=1).min()      # the foreshortened axis
            win = int(np.clip(np.floor(0.8 * gap * px_per_m), 2, 10))
        cv2.cornerSubPix(image, corners, (win, win), (-1, -1), SUBPIX_CRITERIA)
        pixels = corners.reshape(-1, 2).astype(np.float64)
        sigma = np.full(len(ids), np.nan)
        if self.refinement == "subpix" or axes is None:
            return Corners(ids, pixels, sigma)
        scale = np.linalg.norm(axes, axis=1).min(axis=1)          # px per m, each corner
        margin = np.clip(gap * scale - MIN_HALF_WINDOW_PX, MIN_GAP_MARGIN_PX, GAP_MARGIN_PX)
        half_gap = gap - margin / scale
        fit = refine_corners(image, pixels, axes, half_gap)
        pixels[fit.ok] = fit.pixels[fit.ok]
        sigma[fit.ok] = fit.sigma_px[fit.ok]
        return Corners(ids, pixels, sigma, int(fit.ok.sum()))

    def _local_axes(self, pixels: np.ndarray, ids: np.ndarray) -> np.ndarray | None:
        """Return each corner's image directions of the board's x and y (n, 2, 2) px per m.

        From the board-to-image homography of the detected corners (lens distortion bends it
        only slightly over the plate); None when too few corners for one.
        """
        if len(ids) < 4:
            return None
        obj = self.object_points[ids][:, :2]
        hom, _ = cv2.findHomography(obj, pixels)
        if hom is None:
            return None
        step = 1e-4
        pts = np.concatenate([obj, obj + [step, 0.0], obj + [0.0, step]])
        img = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), hom).reshape(3, -1, 2)
        axes = np.stack([(img[1] - img[0]) / step, (img[2] - img[0]) / step], axis=-1)
        # Corners in a line (a board cut by the image edge) give a degenerate homography.
        lengths = np.linalg.norm(axes, axis=1)
        area = np.abs(np.linalg.det(axes))
        if not np.all(np.isfinite(axes)) or np.any(area < 0.2 * lengths.prod(axis=1)) or (
                np.any(lengths < 1.0)):
            return None
        return axes
