"""ChArUco corner detection (OpenCV >= 4.7 object API, also 5.x) with tight sub-pixel refinement."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .target import CharucoTarget

# Refinement stops when a corner moves less than 1e-4 px (default criteria stop at ~1e-2 px).
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)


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
    """Chessboard corners found in one image: ids (n,) int and pixels (n, 2) float64."""

    ids: np.ndarray
    pixels: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)


class CornerDetector:
    """Find a ChArUco board's inner corners in 8-bit grey images, refined to ~0.01-0.05 px."""

    def __init__(self, target: CharucoTarget):
        self.target = target
        self.board = make_board(target)
        detector_params = cv2.aruco.DetectorParameters()
        detector_params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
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
        # The window must stay inside the corner's own two squares: the markers start
        # (square - marker) / 2 from the corner, so take a bit less than that gap in pixels.
        win = self._window(corners.reshape(-1, 2), ids)
        cv2.cornerSubPix(image, corners, (win, win), (-1, -1), SUBPIX_CRITERIA)
        order = np.argsort(ids)
        return Corners(ids[order], corners.reshape(-1, 2)[order].astype(np.float64))

    def _window(self, pixels: np.ndarray, ids: np.ndarray) -> int:
        """Return the half-size of the refinement window from the board's smallest image scale.

        A homography from board to image gives the scale along each board axis; a tilted board
        is foreshortened along one of them, and that one bounds the window.
        """
        if len(ids) < 4:
            return 2
        obj = self.object_points[ids][:, :2]
        hom, _ = cv2.findHomography(obj, pixels)
        if hom is None:
            return 2
        centre = obj.mean(axis=0)
        step = 1e-3
        pts = np.array([centre, centre + [step, 0], centre + [0, step]], dtype=np.float64)
        img = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), hom).reshape(-1, 2)
        px_per_m = min(np.linalg.norm(img[1] - img[0]), np.linalg.norm(img[2] - img[0])) / step
        gap_px = 0.5 * (self.target.square_length - self.target.marker_length) * px_per_m
        return int(np.clip(np.floor(0.8 * gap_px), 2, 10))
