"""Compensation (issue 25): commands that make the identified arm reach its targets, and the
model's constant part exported as ur_description's calibration file and as a URDF."""

from dataclasses import replace

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from robot_phm.assessment.compensation import arm_model, compensate, constant_part
from robot_phm.cli import main
from robot_phm.kinematics import load_robot
from robot_phm.kinematics.forward import forward, jacobian
from robot_phm.kinematics.se3 import pose_gap
from robot_phm.model import ParameterLayout
from robot_phm.sim.synthetic import realistic_truth
from robot_phm.storage.model_file import StoredModel, save_model

RANGE = np.radians([170, 150, 150, 170, 150, 170])


@pytest.fixture(scope="module")
def truth():
    robot = load_robot("ur3")
    layout = ParameterLayout.from_range(2, -RANGE, RANGE)
    return realistic_truth(robot, layout, seed=4)


FIT = {"status": "converged", "message": "ok", "chi2_per_dof": 1.0, "condition": 50.0,
       "free_parameters": 84, "variance_factors": {}}


def _stored(model, sd=1e-6, **fit):
    n = model.layout.n_parameters
    return StoredModel(model, "pose", np.eye(n) * sd ** 2, {**FIT, **fit})


def _joints(n, seed):
    """Joints inside the fitted ranges and away from the UR's singularities (a program's)."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-0.9 * RANGE, 0.9 * RANGE, (4 * n, 6))
    fine = np.linalg.cond(jacobian(load_robot("ur3"), q)) < 300
    return q[fine][:n]


def _ur_description_fk(doc, q):
    """ur_description's chain from its definition: base_link_inertia, then per joint its
    origin (xyz, then R = Rz(yaw) Ry(pitch) Rx(roll)) and a turn about z; tool0 = wrist_3."""
    out = np.tile(np.eye(4), (len(q), 1, 1))
    for j, name in enumerate(("shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2",
                              "wrist_3")):
        e = doc["kinematics"][name]
        origin = np.eye(4)
        origin[:3, :3] = Rotation.from_euler("xyz", [e["roll"], e["pitch"], e["yaw"]]).as_matrix()
        origin[:3, 3] = [e["x"], e["y"], e["z"]]
        turn = np.tile(np.eye(4), (len(q), 1, 1))
        turn[:, :3, :3] = Rotation.from_euler("z", q[:, j:j + 1]).as_matrix()
        out = out @ origin @ turn
    return out


def test_the_nominal_export_is_ur_descriptions_default_layout(tmp_path, truth):
    nominal = replace(truth, joint_error_coefficients=np.zeros_like(
        truth.joint_error_coefficients))
    save_model(tmp_path / "model.json", _stored(nominal))
    assert main(["export-kinematics", str(tmp_path / "model.json"), "--out",
                 str(tmp_path / "k.yaml")]) == 0
    k = yaml.safe_load((tmp_path / "k.yaml").read_text())["kinematics"]
    # ur_description's config/ur3/default_kinematics.yaml
    assert k["shoulder"]["z"] == pytest.approx(0.1519)
    assert k["upper_arm"]["roll"] == pytest.approx(np.pi / 2)
    assert k["forearm"]["x"] == pytest.approx(-0.24365)
    assert (k["wrist_1"]["x"], k["wrist_1"]["z"]) == pytest.approx((-0.21325, 0.11235))
    assert (k["wrist_2"]["y"], k["wrist_2"]["roll"]) == pytest.approx((-0.08535, np.pi / 2))
    assert k["wrist_3"]["y"] == pytest.approx(0.0819)


def test_the_exported_kinematics_are_the_models_constant_part(tmp_path, truth):
    import pinocchio

    save_model(tmp_path / "model.json", _stored(truth))
    assert main(["export-kinematics", str(tmp_path / "model.json"), "--out",
                 str(tmp_path / "k.yaml")]) == 0
    assert main(["export-kinematics", str(tmp_path / "model.json"), "--format", "urdf",
                 "--out", str(tmp_path / "arm.urdf")]) == 0
    q = _joints(200, seed=1)
    expected = arm_model(constant_part(truth)).base_from_flange(q)
    got = _ur_description_fk(yaml.safe_load((tmp_path / "k.yaml").read_text()), q)
    assert np.abs(got[:, :3, 3] - expected[:, :3, 3]).max() < 1e-9
    assert np.abs(pose_gap(expected, got)[:, 3:]).max() < 1e-9
    model = pinocchio.buildModelFromUrdf(str(tmp_path / "arm.urdf"))
    data = model.createData()
    tool0 = model.getFrameId("tool0")
    for i in range(0, 200, 20):
        pinocchio.framesForwardKinematics(model, data, q[i])
        assert np.abs(data.oMf[tool0].homogeneous - expected[i]).max() < 1e-9
    # A wrong model (one constant's sign flipped) is seen, not absorbed.
    c = truth.joint_error_coefficients.copy()
    c[2, 0, 0] *= -1
    flipped = arm_model(constant_part(replace(truth, joint_error_coefficients=c)))
    assert np.abs(flipped.base_from_flange(q)[:, :3, 3] - got[:, :3, 3]).max() > 1e-5


def test_compensated_commands_reach_the_targets_on_the_arm(truth):
    q = _joints(500, seed=2)
    targets = forward(truth.robot, q)
    for kind in ("joints", "poses"):
        result = compensate(truth, targets, nominal=q if kind == "joints" else None,
                            near=q if kind == "poses" else None,
                            covariance=_stored(truth).covariance)
        assert result.ok.all(), kind
        reached = arm_model(truth).base_from_flange(result.joints)
        assert np.abs(pose_gap(targets, reached)).max() < 1e-8, kind
        assert np.abs(result.nominal - q).max() < 1e-8, kind    # the branch of the nominal
        assert np.all(result.uncertainty_m > 0)
    before = np.linalg.norm(targets[:, :3, 3] - arm_model(truth).base_from_flange(q)[:, :3, 3],
                            axis=1)
    assert before.mean() > 5e-5                                # there was something to remove
    c = truth.joint_error_coefficients.copy()
    c[1, 2, 1] *= -1                                           # joint 2 dz T1, sign flipped
    wrong = compensate(replace(truth, joint_error_coefficients=c), targets, nominal=q)
    left = np.linalg.norm(targets[:, :3, 3] - arm_model(truth).base_from_flange(
        wrong.joints)[:, :3, 3], axis=1)
    assert left.mean() > 1e-5


def _csv(path, header, rows):
    path.write_text(header + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return path


def test_compensate_cli_rows_and_bad_input(tmp_path, truth, capsys):
    model = tmp_path / "model.json"
    save_model(model, _stored(truth))
    q = _joints(5, seed=3)
    out = tmp_path / "out.csv"
    targets = _csv(tmp_path / "q.csv", "q1,q2,q3,q4,q5,q6", q)
    assert main(["compensate", str(model), str(targets), "--out", str(out)]) == 0
    rows = out.read_text().splitlines()
    assert rows[0].startswith("row,q1,q2") and len(rows) == 6 and rows[1].endswith(",1,ok")
    pose = forward(truth.robot, q[:1])[0]
    quat = Rotation.from_matrix(pose[:3, :3]).as_quat()
    far = [2.0, 0.0, 0.3, *quat]
    poses = _csv(tmp_path / "p.csv", "x,y,z,qx,qy,qz,qw", [[*pose[:3, 3], *quat], far])
    assert main(["compensate", str(model), str(poses), "--out", str(out)]) == 1
    assert "p.csv:3: unreachable" in capsys.readouterr().err
    outside = q[:1].copy()
    outside[0, 0] = np.radians(175)                            # beyond the fitted 170 deg
    _csv(targets, "q1,q2,q3,q4,q5,q6", outside)
    assert main(["compensate", str(model), str(targets), "--out", str(out)]) == 1
    assert "joint 1 outside the fitted range" in capsys.readouterr().err
    assert main(["compensate", str(model), str(targets), "--out", str(out),
                 "--allow-extrapolation"]) == 0
    for header, row, message in (
            ("q1,q2,q3,q4,q5", q[0][:5], "missing column q6: the ur3 has 6 joints"),
            ("x,y,z,qx,qy,qz", [0.3, 0.1, 0.2, 0, 0, 0], "missing column(s) qw"),
            ("q1,q2,q3,q4,q5,q6", [0.1, "nan", 0, 0, 0, 0], "2: column 'q2'"),
            ("x,y,z,qx,qy,qz,qw", [0.3, 0.1, 0.2, 0, 0, 0, 2.0], "2: columns qx,qy,qz,qw: norm")):
        _csv(targets, header, [row])
        assert main(["compensate", str(model), str(targets), "--out", str(out)]) == 2
        assert message in capsys.readouterr().err, message
    _csv(targets, "q1,q2,q3,q4,q5,q6", q)
    assert main(["compensate", str(model), str(targets), "--out", str(out), "--robot",
                 "ur5"]) == 2
    assert "the model is of a ur3, not a ur5" in capsys.readouterr().err


def test_compensate_refuses_a_model_whose_checks_failed(tmp_path, truth, capsys):
    """`calibrate` writes a model whatever its status; compensating with it took no check."""
    targets = _csv(tmp_path / "q.csv", "q1,q2,q3,q4,q5,q6", _joints(3, seed=4))
    out = tmp_path / "out.csv"
    for name, stored in (("stalled", _stored(truth, status="stalled")),
                         ("noisy", _stored(truth, chi2_per_dof=6.0, variance_factors={
                             "positions": {"factor": 1.0, "estimated": False}})),
                         ("bare", StoredModel(truth, "pose", _stored(truth).covariance))):
        model = save_model(tmp_path / f"{name}.json", stored)
        assert main(["compensate", str(model), str(targets), "--out", str(out)]) == 2
        assert "checks failed" in capsys.readouterr().err and not out.exists()
    assert main(["compensate", str(tmp_path / "noisy.json"), str(targets), "--out", str(out),
                 "--accept-failed-checks", "a noisy tracker; checked by hand"]) == 0
    assert "used because: a noisy tracker" in capsys.readouterr().err


def test_a_redundant_arm_takes_each_targets_own_posture_from_near(iiwa):
    """A 7-joint arm reaches a pose along a self-motion: `near` with one row per target
    resolves each target's redundancy towards its own row (all went towards the first)."""
    from robot_phm.assessment.compensation import nominal_solutions
    from robot_phm.model import layout_from_data
    from robot_phm.model.error_model import JointErrorModel

    rng = np.random.default_rng(4)
    mid = 0.5 * (iiwa.lower + iiwa.upper)
    q = mid + rng.uniform(-0.6, 0.6, (4, 7)) * (iiwa.upper - iiwa.lower) / 4
    model = JointErrorModel.nominal(iiwa, layout_from_data(q, 0))
    joints, status = nominal_solutions(model, forward(iiwa, q), near=q)
    assert status == ["ok"] * 4
    assert np.abs(joints - q).max() < 1e-6, np.abs(joints - q).max(axis=1)


def test_a_ur_arm_read_from_its_urdf_exports_its_calibration(tmp_path, truth):
    """`export-kinematics --format ur_description` of a UR model whose arm was read from a URDF
    (no DH table: a TypeError before) writes the kinematics of its constant part."""
    from robot_phm.kinematics.urdf import robot_to_urdf

    (tmp_path / "ur3.urdf").write_text(robot_to_urdf(truth.robot))
    arm = load_robot(f"{tmp_path / 'ur3.urdf'}:tool0")
    assert arm.d is None and arm.name.startswith("ur")
    model = replace(truth, robot=arm)
    save_model(tmp_path / "model.json", _stored(model))
    assert main(["export-kinematics", str(tmp_path / "model.json"), "--out",
                 str(tmp_path / "k.yaml")]) == 0
    q = _joints(100, seed=3)
    expected = arm_model(constant_part(model)).base_from_flange(q)
    got = _ur_description_fk(yaml.safe_load((tmp_path / "k.yaml").read_text()), q)
    assert np.abs(got[:, :3, 3] - expected[:, :3, 3]).max() < 1e-9
    assert np.abs(pose_gap(expected, got)[:, 3:]).max() < 1e-9
