"""The rig as a user calibrates it: the joint bundle, what the calibration is worth, and its share
carried through the estimator into the accuracy figures (issue 29)."""

import json

import cv2
import numpy as np
import pytest
import yaml

from robot_phm.cli import main
from robot_phm.estimation import Measurements
from robot_phm.io.config_file import ConfigError, config_path
from robot_phm.kinematics import load_robot
from robot_phm.model import ParameterLayout
from robot_phm.monitoring.workflow import calibrate
from robot_phm.sensing.calibration import calibrate_rig
from robot_phm.sensing.render import StereoRenderer, random_target_poses
from robot_phm.sensing.rig import load_rig
from robot_phm.sensing.rig_error import (loop_poses, measured_poses, read_uncertainty,
                                         rigid_residual, systematic_error)
from robot_phm.sim.synthetic import make_measurements, realistic_truth, spread_joints
from robot_phm.storage.model_file import load_model, save_model


def _views(rig, target, seed, n=20):
    """n board views as a user takes them: 0.85-1.15 m, tilted up to 30 deg."""
    renderer = StereoRenderer(rig, target)
    poses = random_target_poses(rig, target, n, seed=seed, spread=0.15, max_tilt=np.radians(30))
    return [renderer.render(p, seed=100 * seed + i) for i, p in enumerate(poses)]


@pytest.fixture(scope="module")
def view_folder(tmp_path_factory, rig, target):
    folder = tmp_path_factory.mktemp("views")
    for i, (left, right) in enumerate(_views(rig, target, seed=1)):
        cv2.imwrite(str(folder / f"v{i:02d}_left.png"), left)
        cv2.imwrite(str(folder / f"v{i:02d}_right.png"), right)
    return folder


@pytest.fixture(scope="module")
def rig_file(tmp_path_factory, view_folder):
    """A rig file as calibrate-rig writes it from the views (with its calibration section)."""
    out = tmp_path_factory.mktemp("rig") / "rig.yaml"
    assert main(["calibrate-rig", str(view_folder), "--out", str(out),
                 "--max-systematic", "1e-3"]) == 0
    return out


def _aligned_error(user_rig, rig, target, poses) -> float:
    truth = poses[:, :3, :3] @ target.centre + poses[:, :3, 3]
    centres, _, _ = measured_poses(user_rig, rig, target, poses)
    return float(np.sqrt((rigid_residual(centres - truth, truth) ** 2).sum(axis=1).mean()))


def test_a_user_calibration_leaves_little_and_says_how_much(rig, target):
    """20 views of the shipped target at the working distance: the error left after the best
    rigid alignment over a 0.2 m loop at 1 m is <= 20 um, and the calibration's covariance
    predicts its size (per-camera intrinsics with the extrinsics fitted after them, as
    calibrate-rig did before the joint bundle, left 8-15 um here and stated nothing)."""
    poses = loop_poses(rig, target, 1.0, 0.2, n=15)
    actual, predicted = [], []
    for seed in (2, 3, 4):
        cal = calibrate_rig(_views(rig, target, seed), target)
        assert cal.bundle.rms_px < 0.05
        actual.append(_aligned_error(cal.rig, rig, target, poses))
        predicted.append(systematic_error(cal.rig, cal.uncertainty, target,
                                          poses=poses).after_alignment_rms_m)
    actual, predicted = np.array(actual), np.array(predicted)
    assert actual.max() <= 20e-6
    ratio = np.sqrt(np.mean(actual ** 2) / np.mean(predicted ** 2))
    assert 0.4 < ratio < 2.5, (actual, predicted)


def test_calibrate_rig_writes_the_covariance_and_warns_past_the_limit(tmp_path, view_folder,
                                                                     rig_file, capsys):
    header = rig_file.read_text().splitlines()[2]
    assert "after the best rigid alignment" in header          # what it printed, on record
    doc = yaml.safe_load(rig_file.read_text())
    assert doc["calibration"]["parameters"][0] == "left.fx"
    unc = read_uncertainty(rig_file, load_rig(rig_file))
    assert unc.covariance.shape == (22, 22) and unc.views == 20
    assert 0 < np.sqrt(unc.covariance[0, 0]) < 1.0            # fx to better than a pixel
    out = tmp_path / "rig.yaml"
    assert main(["calibrate-rig", str(view_folder), "--out", str(out),
                 "--max-systematic", "1e-7"]) == 0
    err = capsys.readouterr().err
    assert "more than --max-systematic" in err and "larger board" in err
    assert main(["calibrate-rig", str(view_folder), "--out", str(out), "--extent", "0"]) == 2
    assert "--extent must be positive" in capsys.readouterr().err


def test_a_rig_files_calibration_section_is_checked(tmp_path, rig_file, rig):
    assert read_uncertainty(config_path("stereo_rig.yaml"), rig) is None
    good = rig_file
    doc = yaml.safe_load(good.read_text())
    doc["calibration"]["parameters"][3] = "left.skew"
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match="calibration.parameters"):
        read_uncertainty(bad, load_rig(bad))
    doc = yaml.safe_load(good.read_text())
    doc["calibration"]["covariance"][0][0] = -1.0
    bad.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match="calibration.covariance"):
        read_uncertainty(bad, load_rig(bad))


def test_the_estimator_carries_a_shared_error_into_the_parameters(tmp_path):
    """One mode, a 30 ppm depth scale of every reading: the parameters' systematic covariance
    is the outer product of what that mode moves the converged estimate by (Schmidt's
    consider covariance, first order); without modes there is none."""
    robot = load_robot("ur3")
    joints = spread_joints(robot, 40, seed=5, half_range=np.radians(150))
    layout = ParameterLayout.from_range(2, joints.min(axis=0), joints.max(axis=0))
    truth = realistic_truth(robot, layout, seed=2)
    data = make_measurements(truth, joints, sigma_joint=2e-5, sigma_position=2e-6,
                             sigma_rotation=2e-5, seed=1).measurements
    positions = data.measured[:, :3, 3]
    mode = np.zeros((1, len(joints), 6))
    mode[0, :, 2] = 30e-6 * (positions[:, 2] - positions[:, 2].mean())
    options = dict(robust=False, variance_components=False)
    plain, _, _ = calibrate(robot, data, 2, **options)
    assert plain.systematic_covariance is None
    carried, result, summary = calibrate(robot, Measurements(
        data.joints, data.measured, data.joint_covariance, data.measurement_covariance,
        systematic=mode), 2, **options)
    assert summary["systematic_modes"] == 1
    moved_measured = data.measured.copy()
    moved_measured[:, :3, 3] += mode[0, :, :3]
    moved, _, _ = calibrate(robot, Measurements(data.joints, moved_measured,
                                                data.joint_covariance,
                                                data.measurement_covariance), 2, **options)
    n_c = layout.n_coefficients
    shift = (moved.model.joint_error_coefficients - plain.model.joint_error_coefficients
             ).reshape(-1)[result.free[result.free < n_c]]
    predicted = carried.systematic_covariance[:n_c, :n_c][np.ix_(
        result.free[result.free < n_c], result.free[result.free < n_c])]
    assert np.abs(shift).max() > 1e-7                           # the mode does move the model
    np.testing.assert_allclose(predicted, np.outer(shift, shift),
                               atol=0.05 * np.abs(shift).max() ** 2)
    assert np.allclose(carried.covariance, plain.covariance, rtol=1e-6, atol=1e-20)
    save_model(tmp_path / "model.json", carried)
    loaded = load_model(tmp_path / "model.json")
    np.testing.assert_allclose(loaded.systematic_covariance, carried.systematic_covariance)
    doc = json.loads((tmp_path / "model.json").read_text())
    doc["systematic_covariance"] = [[0.0]]
    (tmp_path / "model.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="systematic_covariance must be"):
        load_model(tmp_path / "model.json")
    with pytest.raises(ValueError, match="systematic must be finite modes"):
        Measurements(data.joints, data.measured, data.joint_covariance,
                     data.measurement_covariance, systematic=mode[:, :5])


def test_replay_with_a_user_rig_includes_its_share(rig_file, capsys):
    capsys.readouterr()
    bag = config_path("stereo_rig.yaml").parents[1] / "bags" / "sample_run.mcap"
    assert main(["replay", str(bag), "--json", "--rig", str(rig_file)]) == 0
    printed = capsys.readouterr().out
    assert "include the rig calibration's share" in printed
    record = json.loads(printed[printed.index("{"):])["assessments"][0]
    with_rig, alone = record["accuracy"]["position_3d"], record["accuracy"]["random_only"]
    width = [p["mean_interval"][1] - p["mean_interval"][0] for p in (alone, with_rig)]
    assert width[1] > width[0]
    assert record["fit"]["systematic_modes"] == 22
