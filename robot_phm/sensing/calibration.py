"""Stereo rig calibration from ChArUco views: cv2.calibrateCamera per camera and
cv2.stereoCalibrate with the intrinsics fixed give the start; the joint bundle adjustment
(bundle.py) refines both cameras, the extrinsics and the views together and states the rig's
covariance, which rig_error.py turns into what the calibration is worth over a loop."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..kinematics.se3 import make_transform
from .bundle import BundleResult, View, adjust
from .charuco import CornerDetector
from .rig import CameraModel, StereoRig
from .target import CharucoTarget

POOR_RMS_PX = 0.5          # reprojection RMS above this: the calibration should not be trusted
MIN_CORNERS = 8


@dataclass
class RigCalibration:
    rig: StereoRig
    rms_left: float
    rms_right: float
    rms_stereo: float
    views_left: int
    views_right: int
    views_stereo: int
    skipped: list[str]
    bundle: BundleResult | None = None

    @property
    def uncertainty(self):
        """Return the rig's covariance as the rig file carries it (rig_error.RigUncertainty)."""
        from .rig_error import RigUncertainty

        b = self.bundle
        if b is None:
            raise ValueError("a calibration without the joint bundle (joint=False) states no "
                             "covariance")
        return RigUncertainty(b.parameters, b.covariance, b.sigma_px, b.views)

    def warnings(self) -> list[str]:
        out = []
        for name, rms in (("left", self.rms_left), ("right", self.rms_right),
                          ("stereo", self.rms_stereo)):
            if rms > POOR_RMS_PX:
                out.append(f"{name} reprojection RMS {rms:.3f} px is poor (> {POOR_RMS_PX} px): "
                           "check focus, board flatness and the views' spread")
        if self.views_stereo < 8:
            out.append(f"only {self.views_stereo} stereo views; 10-20 views with varied tilt are "
                       "recommended")
        return out


def image_pairs(folder) -> list[tuple[Path, Path]]:
    """Return (left, right) image files: left/ and right/ sub-folders with the same file names,
    or NAME_left.EXT and NAME_right.EXT side by side."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder of calibration images")
    exts = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm"}
    if (folder / "left").is_dir() and (folder / "right").is_dir():
        lefts = {p.name: p for p in (folder / "left").iterdir() if p.suffix.lower() in exts}
        rights = {p.name: p for p in (folder / "right").iterdir() if p.suffix.lower() in exts}
        names = sorted(set(lefts) & set(rights))
        return [(lefts[n], rights[n]) for n in names]
    pairs = []
    for left in sorted(folder.iterdir()):
        if left.suffix.lower() in exts and left.stem.endswith("_left"):
            right = left.with_name(left.stem[:-5] + "_right" + left.suffix)
            if right.exists():
                pairs.append((left, right))
    return pairs


def read_grey(path) -> np.ndarray:
    """Return an image file as 8-bit grey (H, W); unreadable files raise a ValueError."""
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ValueError(f"{path}: cannot read the image")
    return image


def calibrate_rig(pairs: list[tuple[np.ndarray, np.ndarray]], target: CharucoTarget, *,
                  names: list[str] | None = None, fix_k3: bool = True,
                  joint: bool = True) -> RigCalibration:
    """Return intrinsics and extrinsics from grey (left, right) image pairs of the board.

    joint=False stops at OpenCV's per-camera intrinsics and the stereo extrinsics with them
    fixed (no bundle, no covariance): what calibrate-rig did before the joint bundle; measured
    by `bench stereo --user-rig` it leaves 2-4 x the joint bundle's error."""
    if not pairs:
        raise ValueError("no image pairs to calibrate from")
    names = names or [f"pair {i}" for i in range(len(pairs))]
    detector = CornerDetector(target)
    layout = target.chessboard_corners().astype(np.float32)
    size = pairs[0][0].shape[::-1]
    views = {"left": ([], []), "right": ([], [])}
    stereo_obj, stereo_l, stereo_r, skipped, seen = [], [], [], [], []
    for name, (left, right) in zip(names, pairs):
        if left.shape[::-1] != size or right.shape[::-1] != size:
            raise ValueError(f"{name}: image size differs from the first pair's {size}")
        found = {}
        for side, image in (("left", left), ("right", right)):
            corners = detector.detect(image)
            if len(corners) >= MIN_CORNERS and not detector.board.checkCharucoCornersCollinear(
                    corners.ids.reshape(-1, 1)):
                found[side] = corners
                views[side][0].append(layout[corners.ids])
                views[side][1].append(corners.pixels.astype(np.float32))
        if found:
            seen.append(found)
        if len(found) < 2:
            skipped.append(f"{name}: board not found in both images")
            continue
        common, il, ir = np.intersect1d(found["left"].ids, found["right"].ids,
                                        return_indices=True)
        if len(common) >= MIN_CORNERS:
            stereo_obj.append(layout[common])
            stereo_l.append(found["left"].pixels[il].astype(np.float32))
            stereo_r.append(found["right"].pixels[ir].astype(np.float32))
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    cams, rms = {}, {}
    for side in ("left", "right"):
        obj, img = views[side]
        if len(obj) < 3:
            raise ValueError(f"the board was found in only {len(obj)} {side} images; need >= 3 "
                             "(10-20 recommended)")
        rms[side], k, d, _, _ = cv2.calibrateCamera(obj, img, size, None, None, flags=flags)
        cams[side] = CameraModel(k, d.reshape(-1), (int(size[0]), int(size[1])))
    if len(stereo_obj) < 1:
        raise ValueError("no pair shows enough common corners for the stereo calibration")
    rms_stereo, *_, rot, trans, _, _ = cv2.stereoCalibrate(
        stereo_obj, stereo_l, stereo_r, cams["left"].camera_matrix, cams["left"].dist_coeffs,
        cams["right"].camera_matrix, cams["right"].dist_coeffs, size,
        flags=cv2.CALIB_FIX_INTRINSIC,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-10))
    start = StereoRig(cams["left"], cams["right"], make_transform(rot, trans.reshape(-1)))
    if not joint:
        return RigCalibration(start, float(rms["left"]), float(rms["right"]),
                              float(rms_stereo), len(views["left"][0]), len(views["right"][0]),
                              len(stereo_obj), skipped)
    bundle = adjust(start, *_bundle_views(start, seen, layout.astype(float)),
                    n_distortion=4 if fix_k3 else 5)
    return RigCalibration(bundle.rig, float(rms["left"]), float(rms["right"]), float(rms_stereo),
                          len(views["left"][0]), len(views["right"][0]), len(stereo_obj), skipped,
                          bundle)


def _bundle_views(rig: StereoRig, seen: list[dict], layout: np.ndarray):
    """Return the bundle's views and each one's left_from_board start (solvePnP in the left
    image, or in the right one carried through the extrinsics)."""
    views, poses = [], []
    left_from_right = np.linalg.inv(rig.right_from_left)
    for found in seen:
        sides = {side: (layout[c.ids], c.pixels.astype(float)) for side, c in found.items()}
        side = "left" if "left" in sides else "right"
        camera = rig.left if side == "left" else rig.right
        _, rvec, tvec = cv2.solvePnP(sides[side][0], sides[side][1], camera.camera_matrix,
                                      camera.dist_coeffs)
        pose = make_transform(cv2.Rodrigues(rvec)[0], tvec.reshape(-1))
        poses.append(pose if side == "left" else left_from_right @ pose)
        views.append(View(sides.get("left"), sides.get("right")))
    return views, poses
