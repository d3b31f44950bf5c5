"""Stereo measurement: rig and target files, renderer, detection, pose, rejections, calibration."""

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from robot_phm.cli import main
from robot_phm.io.config_file import ConfigError, config_path
from robot_phm.kinematics.se3 import so3_log
from robot_phm.sensing.calibration import calibrate_rig
from robot_phm.sensing.charuco import CornerDetector
from robot_phm.sensing.monitor import MeasurementMonitor, MonitorThresholds
from robot_phm.sensing.render import RenderSettings, StereoRenderer, random_target_poses
from robot_phm.sensing.rig import load_rig
from robot_phm.sensing.stereo import StereoMeasurement, StereoPoseEstimator
from robot_phm.sensing.target import load_target
from robot_phm.sensing.xcorner import pixel_edge


@pytest.fixture(scope="module")
def renderer(rig, target):
    return StereoRenderer(rig, target)


@pytest.fixture(scope="module")
def estimator(rig, target):
    return StereoPoseEstimator(rig, target)


def _error(measured: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.r_[measured[:3, 3] - truth[:3, 3], so3_log(measured[:3, :3] @ truth[:3, :3].T)]


def test_default_rig_and_target_files(rig, target):
    assert rig.left.image_size == (1280, 1024) and rig.left.focal_length == pytest.approx(1800)
    assert rig.baseline == pytest.approx(0.3, abs=1e-6)
    assert target.squares_x * target.squares_y == 49 and len(target.chessboard_corners()) == 36


@pytest.mark.parametrize("edit, message", [
    (("camera_matrix: [[1800.0, 0.0, 639.5]", "camera_matrix: [[-1800.0, 0.0, 639.5]"),
     "cameras.left.camera_matrix"),
    (("image_size: [1280, 1024]", "image_size: [1280]"), "image_size: expected shape"),
    (("format: robot_phm.stereo_rig", "format: something_else"), "expected 'robot_phm.stereo_rig'"),
])
def test_bad_rig_files_name_the_key(tmp_path, edit, message):
    text = config_path("stereo_rig.yaml").read_text().replace(*edit, 1)
    (tmp_path / "rig.yaml").write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_rig(tmp_path / "rig.yaml")


def test_bad_target_file(tmp_path):
    text = config_path("charuco_target.yaml").read_text().replace("marker_length: 0.014",
                                                                  "marker_length: 0.03")
    (tmp_path / "t.yaml").write_text(text)
    with pytest.raises(ConfigError, match="must be smaller than square_length"):
        load_target(tmp_path / "t.yaml")


def test_renderer_is_deterministic_and_places_corners_exactly(rig, target, renderer, estimator):
    pose = random_target_poses(rig, target, 1, seed=4)[0]
    a, b = renderer.render(pose, seed=11), renderer.render(pose, seed=11)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0], renderer.render(pose, seed=12)[0])
    clean = StereoRenderer(rig, target, RenderSettings(read_noise=0.0, shot_noise=0.0,
                                                       gain_range=(1.0, 1.0)))
    left, _ = clean.render(pose)
    corners = estimator.detector.detect(left)
    truth = rig.left.project(target.chessboard_corners()[corners.ids] @ pose[:3, :3].T
                             + pose[:3, 3])
    assert len(corners) == 36
    # Without the (c + 0.5) s - 0.5 pixel-centre rule the renderer alone is ~0.3 px off.
    assert np.sqrt(np.mean(np.sum((corners.pixels - truth) ** 2, axis=1))) < 0.06


def test_pose_errors_agree_with_the_covariance(rig, target, renderer, estimator):
    poses = random_target_poses(rig, target, 24, seed=5)
    nees, errors = [], []
    for i, pose in enumerate(poses):
        m = estimator.measure(*renderer.render(pose, seed=i))
        assert m.accepted, m.reason
        e = _error(m.camera_from_target, pose)
        errors.append(e)
        nees.append(e @ np.linalg.solve(m.covariance, e))
    errors = np.array(errors)
    assert np.sqrt((errors[:, :3] ** 2).sum(axis=1).mean()) < 40e-6
    assert 0.5 < np.mean(nees) / 6 < 2.0
    assert abs(m.self_check["scale_error"]) < 2e-3


def test_pixel_edge_is_the_pixel_average_of_a_blurred_step():
    from scipy.special import erf

    # Brute force: the mean of erf over a 400 x 400 grid of points in the pixel square.
    u = (np.arange(400) + 0.5) / 400 - 0.5
    gx, gy = np.meshgrid(u, u)
    for d, angle, sigma in [(0.3, 0.0, 0.1), (-0.2, 0.4, 0.05), (0.05, 0.785, 0.6),
                            (1.2, 1.3, 0.3)]:
        c, s = np.cos(angle), np.sin(angle)
        brute = erf((d + c * gx + s * gy) / (np.sqrt(2) * sigma)).mean()
        value, slope, spread = pixel_edge(np.array([d]), np.array([abs(c)]),
                                          np.array([max(abs(s), 1e-6)]), np.array([sigma]))
        assert value[0] == pytest.approx(brute, abs=2e-4)
        h = 1e-6
        assert slope[0] == pytest.approx((pixel_edge(np.array([d + h]), np.array([abs(c)]),
                                                     np.array([max(abs(s), 1e-6)]),
                                                     np.array([sigma]))[0][0] - value[0]) / h,
                                         rel=1e-3, abs=1e-5)
        assert np.isfinite(spread[0])


@pytest.fixture(scope="module")
def sharp_and_soft(rig, target):
    """Noise-free left images of three poses through sharp (blur 0) and soft (1 px) optics."""
    poses = random_target_poses(rig, target, 3, seed=21)
    out = {}
    for blur in (0.0, 1.0):
        r = StereoRenderer(rig, target, RenderSettings.optics(blur, read_noise=0.0,
                                                              shot_noise=0.0, gain_range=(1, 1)))
        out[blur] = [(pose, r.render_view(0, pose, np.random.default_rng(0))) for pose in poses]
    return out


def _corner_errors(detector, images, rig, target) -> np.ndarray:
    errors = []
    for pose, image in images:
        corners = detector.detect(image)
        assert len(corners) >= 30          # OpenCV misses a marker now and then at 1 px blur
        truth = rig.left.project(target.chessboard_corners()[corners.ids] @ pose[:3, :3].T
                                 + pose[:3, 3])
        errors.append(np.linalg.norm(corners.pixels - truth, axis=1))
    return np.concatenate(errors)


def test_model_corners_are_unbiased_on_sharp_and_soft_optics(rig, target, sharp_and_soft):
    model, subpix = CornerDetector(target), CornerDetector(target, "subpix")
    for blur, images in sharp_and_soft.items():
        # Noise-free images: what is left is the method's bias.
        assert _corner_errors(model, images, rig, target).mean() < 0.01, blur
        corners = model.detect(images[0][1])
        assert corners.model_fitted == len(corners)
        # The fitted blur is the optics' (with the texture's own 0.15 px ramp).
        assert np.median(corners.sigma_px) == pytest.approx(np.hypot(blur, 0.15), abs=0.05)
    # cornerSubPix locks onto the pixel grid on sharp optics: the reason for the model.
    assert _corner_errors(subpix, sharp_and_soft[0.0], rig, target).mean() > 0.03
    with pytest.raises(ValueError, match="unknown corner refinement 'fast'"):
        CornerDetector(target, "fast")


def test_model_corners_stay_unbiased_at_the_far_end_of_the_loop(rig, target):
    # At 1.5 m the markers' gap is 3.6 px wide in the image: the fit's window must still hold
    # enough pixels, or the corner keeps cornerSubPix's bias, which is fixed per view (the
    # frames of a static window do not average it; it made the loops' chi2/dof read 2).
    r = StereoRenderer(rig, target, RenderSettings(read_noise=0.0, shot_noise=0.0,
                                                   gain_range=(1, 1)))
    detector = CornerDetector(target)
    for pose in random_target_poses(rig, target, 2, seed=3, distance=1.5, spread=0.05):
        corners = detector.detect(r.render_view(0, pose, np.random.default_rng(0)))
        assert len(corners) >= 30
        assert corners.model_fitted == len(corners)
        truth = rig.left.project(target.chessboard_corners()[corners.ids] @ pose[:3, :3].T
                                 + pose[:3, 3])
        assert np.sqrt(((corners.pixels - truth) ** 2).sum(axis=1).mean()) < 0.01


def test_degenerate_corner_geometry_falls_back_instead_of_failing(rig, target, sharp_and_soft):
    from robot_phm.sensing.xcorner import refine_corners

    detector = CornerDetector(target)
    # Corners along one line (a board cut by the image edge): no homography to trust.
    ids = np.arange(6)
    line = np.column_stack([100.0 + 30 * ids, np.full(6, 200.0)])
    assert detector._local_axes(line, ids) is None
    pose, image = sharp_and_soft[0.0][0]
    corners = CornerDetector(target, "subpix").detect(image)
    axes = detector._local_axes(corners.pixels, corners.ids)
    axes[0] = [[36.0, 72.0], [18.0, 36.0]]                 # singular at one corner
    fit = refine_corners(image, corners.pixels, axes, 1.5e-3)
    assert not fit.ok[0] and fit.ok[1:].all()


def test_rig_self_check_is_judged_against_its_own_noise(rig, target):
    poses = random_target_poses(rig, target, 3, seed=22)
    r = StereoRenderer(rig, target, RenderSettings.optics(0.3))
    pairs = [r.render(pose, seed=10 * i + k) for i, pose in enumerate(poses) for k in range(2)]
    wrong_k1 = replace(rig, left=replace(rig.left, dist_coeffs=rig.left.dist_coeffs + [0.02, 0, 0,
                                                                                       0, 0]),
                       right=replace(rig.right, dist_coeffs=rig.right.dist_coeffs + [0.02, 0, 0,
                                                                                         0, 0]))
    wrong_baseline = replace(rig, right_from_left=rig.right_from_left.copy())
    t = wrong_baseline.right_from_left[:3, 3]
    t *= 1 + 0.5e-3 / np.linalg.norm(t)
    limits = MonitorThresholds()
    verdicts = {}
    for name, candidate in (("true", rig), ("k1", wrong_k1), ("baseline", wrong_baseline)):
        estimator = StereoPoseEstimator(candidate, target)
        monitor = MeasurementMonitor()
        z = []
        for k, (left, right) in enumerate(pairs):
            m = estimator.measure(left, right)
            assert m.accepted, m.reason
            z.append(m.self_check["scale_z"])
            monitor.record(m, float(k))
        level, message, values = monitor.status(float(len(pairs)), limits)
        verdicts[name] = (np.abs(z), level, message, values)
    z, level, message, values = verdicts["true"]
    assert z.max() < 4 and level == "OK" and values["rig_check"] == "consistent"
    for name in ("k1", "baseline"):
        z, level, message, values = verdicts[name]
        assert z.min() > 4, name
        assert level == "WARN" and values["rig_check"] == "inconsistent", name
        assert message.startswith("rig calibration inconsistent") and "ppm" in message
        assert values["rig_check_message"] == message


def test_rpy_is_rep103_fixed_axis(rig, target, renderer, estimator):
    pose = random_target_poses(rig, target, 1, seed=8)[0]
    m = estimator.measure(*renderer.render(pose, seed=1))
    roll, pitch, yaw = m.rpy
    rebuilt = (Rotation.from_euler("z", yaw) * Rotation.from_euler("y", pitch)
               * Rotation.from_euler("x", roll)).as_matrix()
    assert np.allclose(rebuilt, m.camera_from_target[:3, :3], atol=1e-12)
    assert np.allclose(Rotation.from_quat(m.quaternion_xyzw).as_matrix(), rebuilt, atol=1e-12)


def test_frames_are_rejected_with_reasons(rig, target, renderer, estimator):
    pose = random_target_poses(rig, target, 1, seed=9)[0]
    left, right = renderer.render(pose, seed=2)
    blank = np.full_like(left, 60)
    m = estimator.measure(left, blank)
    assert not m.accepted and m.reason.startswith("too few corners seen in both views")
    assert m.camera_from_target is None
    m = estimator.measure(left, right, stamp_left=10.0, stamp_right=10.005, exposure=0.004)
    assert not m.accepted and "views out of sync: skew 5.00 ms" in m.reason
    # A rig whose baseline is 10 % wrong triangulates a board 10 % too large.
    wrong = replace(rig, right_from_left=rig.right_from_left.copy())
    wrong.right_from_left[:3, 3] *= 1.1
    m = StereoPoseEstimator(wrong, target).measure(left, right)
    assert not m.accepted
    assert m.reason.startswith(("target rigid-body check failed", "reprojection error too high"))
    assert m.self_check["scale_error"] == pytest.approx(0.1, abs=0.03)


def test_occluded_board_still_measures_or_says_why(rig, target, estimator):
    occluding = StereoRenderer(rig, target, RenderSettings(occlusion_probability=1.0))
    poses = random_target_poses(rig, target, 6, seed=10)
    results = [estimator.measure(*occluding.render(p, seed=i)) for i, p in enumerate(poses)]
    assert all(isinstance(r, StereoMeasurement) for r in results)
    for r, pose in zip(results, poses):
        if r.accepted:
            assert r.corners_used < 36
            assert np.linalg.norm(r.position - pose[:3, 3]) < 2e-4
        else:
            assert r.reason


def test_calibrate_rig_recovers_the_rig(tmp_path, rig, target, renderer):
    poses = random_target_poses(rig, target, 14, seed=3, spread=0.2, max_tilt=np.radians(45))
    for i, pose in enumerate(poses):
        left, right = renderer.render(pose, seed=100 + i)
        cv2.imwrite(str(tmp_path / f"v{i:02d}_left.png"), left)
        cv2.imwrite(str(tmp_path / f"v{i:02d}_right.png"), right)
    out = tmp_path / "rig.yaml"
    assert main(["calibrate-rig", str(tmp_path), "--out", str(out)]) == 0
    got = load_rig(out)
    assert got.left.focal_length == pytest.approx(rig.left.focal_length, rel=5e-3)
    assert got.right.focal_length == pytest.approx(rig.right.focal_length, rel=5e-3)
    assert np.linalg.norm(got.right_from_left[:3, 3] - rig.right_from_left[:3, 3]) < 1e-3
    assert np.degrees(np.linalg.norm(so3_log(got.right_from_left[:3, :3]
                                             @ rig.right_from_left[:3, :3].T))) < 0.05
    pairs = [(np.full((1024, 1280), 60, np.uint8), np.full((1024, 1280), 60, np.uint8))]
    with pytest.raises(ValueError, match="found in only 0 left images"):
        calibrate_rig(pairs, target)


def test_measure_cli_contract(tmp_path, rig, target, renderer, capsys):
    pose = random_target_poses(rig, target, 1, seed=12)[0]
    left, right = renderer.render(pose, seed=3)
    cv2.imwrite(str(tmp_path / "l.png"), left)
    cv2.imwrite(str(tmp_path / "r.png"), right)
    assert main(["measure", str(tmp_path / "l.png"), str(tmp_path / "r.png"),
                 "--rig", str(config_path("stereo_rig.yaml")),
                 "--target", str(config_path("charuco_target.yaml"))]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["accepted"] and doc["corners_used"] == 36
    assert np.linalg.norm(np.array(doc["position"]) - pose[:3, 3]) < 2e-4
    assert np.array(doc["covariance"]).shape == (6, 6) and len(doc["quaternion_xyzw"]) == 4
    assert len(doc["rpy"]) == 3 and doc["reprojection_rms_px"] < 0.2
    cv2.imwrite(str(tmp_path / "blank.png"), np.full_like(left, 60))
    assert main(["measure", str(tmp_path / "l.png"), str(tmp_path / "blank.png")]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert not doc["accepted"] and "too few corners" in doc["reason"]
    cv2.imwrite(str(tmp_path / "small.png"), left[:500])
    assert main(["measure", str(tmp_path / "small.png"), str(tmp_path / "r.png")]) == 2
    assert "the rig's left camera is 1280x1024" in capsys.readouterr().err
