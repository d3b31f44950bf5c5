import json

import numpy as np
import pytest

from robot_phm.cli import main
from robot_phm.io.csv_io import CsvError, measurements_to_csv, read_measurement_csv
from robot_phm.kinematics import load_robot
from robot_phm.sim.synthetic import make_measurements, realistic_truth, spread_joints
from robot_phm.storage.model_file import load_model
from robot_phm.model import layout_from_data

ROBOT = load_robot("ur3")


@pytest.fixture(scope="module")
def measurement_csv(tmp_path_factory):
    q = spread_joints(ROBOT, 100, seed=1)
    truth = realistic_truth(ROBOT, layout_from_data(q, 2), seed=3)
    data = make_measurements(truth, q, sigma_joint=2e-5, sigma_position=2e-5,
                             sigma_rotation=5e-5, n_outliers=1, seed=2)
    path = tmp_path_factory.mktemp("data") / "meas.csv"
    m = data.measurements
    measurements_to_csv(path, m.stamps, m.joints, m.measured)
    return path, data


def test_calibrate_predict_assess_round_trip(measurement_csv, tmp_path, capsys):
    path, data = measurement_csv
    model_path = tmp_path / "model.json"
    assert main(["calibrate", str(path), "--robot", "ur3", "--order", "2", "--out",
                 str(model_path), "--sigma-pos", "2e-5", "--sigma-rot", "5e-5"]) == 0
    out = capsys.readouterr().out
    assert "chi2/dof" in out and "gross outliers excluded: 1" in out and "before" in out
    assert "sigma positions:" in out and "estimated from the residuals" in out
    doc = json.loads(model_path.read_text())
    assert doc["format"] == "robot_phm.joint_error_model" and doc["measurement"] == "pose"
    assert len(doc["joint_error_coefficients"]["elbow_joint"]["ez"]) == 3
    stored = load_model(model_path)
    assert stored.covariance.shape == (120, 120)

    pred = tmp_path / "pred.csv"
    assert main(["predict", str(model_path), str(path), "--out", str(pred)]) == 0
    rows = np.loadtxt(pred, delimiter=",", skiprows=1)
    assert rows.shape == (100, 7)
    truth_xyz = data.truth.camera_from_target(data.true_joints)[:, :3, 3]
    # Predictions at the noisy readings: within a few noise sigmas of the truth.
    assert np.sqrt(np.mean(np.sum((rows[:, :3] - truth_xyz) ** 2, 1))) < 1e-4

    report_dir = tmp_path / "report"
    assert main(["assess", str(model_path), "--out", str(report_dir)]) == 0
    report = json.loads((report_dir / "assessment.json").read_text())
    assert report["accuracy"]["position_3d"]["mean"] > 0
    assert (report_dir / "error_distribution.png").stat().st_size > 1000
    assert (report_dir / "joint_errors.png").stat().st_size > 1000


def test_point_csv_gives_a_point_model(measurement_csv, tmp_path):
    path, data = measurement_csv
    m = data.measurements
    pts = tmp_path / "points.csv"
    measurements_to_csv(pts, m.stamps, m.joints, m.measured[:, :3, 3])
    stamps, joints, measured = read_measurement_csv(pts)
    assert measured.shape == (100, 3)


def _write(tmp_path, text, name="bad.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


HEADER = "stamp,q1,q2,q3,q4,q5,q6,x,y,z\n"
ROW = "0,0.1,0.2,0.3,0.4,0.5,0.6,0.1,0.2,0.3\n"


@pytest.mark.parametrize("text, message", [
    ("stamp,q1,q2,q3,q4,q5,x,y,z\n" + ROW, r"bad.csv:1: missing column\(s\) q6"),
    (HEADER + ROW + "1,0.1,0.2,abc,0.4,0.5,0.6,0.1,0.2,0.3\n", r"bad.csv:3: column 'q3': 'abc'"),
    (HEADER + "1,0.1,0.2,nan,0.4,0.5,0.6,0.1,0.2,0.3\n", r"bad.csv:2: column 'q3': 'nan' is not a "
                                                        "finite"),
    ("stamp,q1,q1,q2,q3,q4,q5,q6,x,y,z\n", r"duplicate column 'q1'"),
    ("", "empty file"),
    (HEADER, "no data rows"),
    (HEADER.strip() + ",qx,qy\n" + ROW.strip() + ",0,0\n", "needs all of qx,qy,qz,qw"),
    (HEADER.strip() + ",qx,qy,qz,qw\n" + ROW.strip() + ",0,0,0,0\n", "unit quaternion"),
])
def test_bad_csv_names_file_row_and_column(tmp_path, text, message):
    with pytest.raises(CsvError, match=message):
        read_measurement_csv(_write(tmp_path, text))


def test_bad_input_on_the_command_line_exits_2_and_leaves_no_model(tmp_path, capsys):
    bad = _write(tmp_path, HEADER + ROW)
    out = tmp_path / "model.json"
    assert main(["calibrate", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "fewer than" in err or "distinct angles" in err or "do not move" in err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [bad]
    assert main(["predict", str(tmp_path / "missing.json"), str(bad), "--out", "x.csv"]) == 2
    assert "no such model file" in capsys.readouterr().err


def _variant(measurement_csv, tmp_path, change, name):
    """Write the module's measurements after change(stamps, joints, xyz_quat) -> same."""
    path, data = measurement_csv
    lines = path.read_text().splitlines()
    table = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    stamps, joints, rest = change(table[:, 0].copy(), table[:, 1:7].copy(), table[:, 7:].copy())
    out = tmp_path / name
    rows = np.column_stack([stamps, joints, rest])
    out.write_text(lines[0] + "\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n")
    return out


def _mm(stamps, joints, rest):
    rest[:, :3] *= 1000.0
    return stamps, joints, rest


def _degrees(stamps, joints, rest):
    return stamps, np.degrees(joints), rest


def _typo(stamps, joints, rest):
    joints[7, 0] = 100.0
    return stamps, joints, rest


def _doubled(stamps, joints, rest):
    return np.r_[stamps, stamps], np.r_[joints, joints], np.r_[rest, rest]


def _doubled_unstamped(stamps, joints, rest):
    return _doubled(np.zeros_like(stamps), joints, rest)


@pytest.mark.parametrize("change, message", [
    (_mm, r"meas_mm.csv:\d+: columns x,y,z: .* look like millimetres; positions must be in metres"),
    (_degrees, r"column 'q\d'.*outside the ur3's limits.*look like degrees"),
    (_typo, r"meas_typo.csv:9: column 'q1': 100 rad is outside the ur3's limits .*a typo\?"),
    (_doubled, r"meas_doubled.csv:102: column 'stamp': 0 repeats row 2; 100 repeated poses"),
    (_doubled_unstamped, r"meas_doubled_unstamped.csv:102: the same readings as row 2; 100 "
                         "repeated"),
])
def test_reading_mistakes_are_named(measurement_csv, tmp_path, capsys, change, message):
    name = f"meas_{change.__name__.lstrip('_')}.csv"
    path = _variant(measurement_csv, tmp_path, change, name)
    assert main(["calibrate", str(path), "--out", str(tmp_path / "m.json")]) == 2
    err = capsys.readouterr().err
    import re

    assert re.search(message, err), err
    assert not (tmp_path / "m.json").exists()


def test_bad_numbers_in_a_model_file_are_named(measurement_csv, tmp_path, capsys):
    path, _ = measurement_csv
    model_path = tmp_path / "model.json"
    assert main(["calibrate", str(path), "--order", "2", "--out", str(model_path)]) == 0
    capsys.readouterr()
    text = model_path.read_text()
    doc = json.loads(text)
    doc["joint_error_coefficients"]["elbow_joint"]["ez"][1] = float("nan")
    bad = tmp_path / "nan.json"
    bad.write_text(json.dumps(doc))
    assert main(["predict", str(bad), str(path), "--out", str(tmp_path / "p.csv")]) == 2
    assert "joint_error_coefficients.elbow_joint.ez: nan is not a finite number" in \
        capsys.readouterr().err
    doc = json.loads(text)
    doc["covariance"][3][3] = -1e-9
    bad.write_text(json.dumps(doc))
    assert main(["predict", str(bad), str(path), "--out", str(tmp_path / "p.csv")]) == 2
    assert "covariance[3][3] (joint1.dy.T0): variance -1e-09 is negative" in \
        capsys.readouterr().err


def test_negative_sigmas_are_refused(measurement_csv, tmp_path, capsys):
    path, _ = measurement_csv
    with pytest.raises(SystemExit) as exit_info:
        main(["calibrate", str(path), "--out", str(tmp_path / "m.json"), "--sigma-pos=-2e-5"])
    assert exit_info.value.code == 2
    assert "'-2e-5' must be a positive number" in capsys.readouterr().err


def test_a_file_too_large_to_fit_is_refused_up_front(tmp_path, monkeypatch):
    import robot_phm.io.csv_io as csv_io

    monkeypatch.setattr(csv_io, "MAX_ROWS", 10)
    path = _write(tmp_path, HEADER + ROW * 11, "big.csv")
    with pytest.raises(CsvError, match="big.csv: 11 rows; at most 10 poses"):
        read_measurement_csv(path)


def test_unused_stamps_are_no_duplicates(measurement_csv, tmp_path):
    path = _variant(measurement_csv, tmp_path, lambda st, q, r: (np.zeros_like(st), q, r),
                    "unstamped.csv")
    _, joints, _ = read_measurement_csv(path, robot=ROBOT)
    assert len(joints) == 100
