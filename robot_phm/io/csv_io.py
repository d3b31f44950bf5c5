"""Measurement CSV: `stamp,q1..qn,x,y,z[,qx,qy,qz,qw][,temp_j1..temp_jn][,ambient]`, SI units
(temperatures degC), one row per pose.

One joint column per joint of the arm (q1..q6 for a UR arm, q1..q7 for a 7-joint one); given the
robot, the columns must be exactly its joints'.

Joints in rad; x, y, z the measured target point (m) in the instrument frame; with the quaternion
(xyzw) the row is a 6-D camera_from_target pose, without it a 3-D point. temp_j1..temp_jn: the
joints' temperatures the controller reported at the pose, ambient: the room's (the loop's
conditions, read by read_conditions_csv). Extra columns are ignored. Errors name the file, the
row (1 = header) and the column. Given the robot, the readings
are also checked for what a person gets wrong: joints outside the robot's limits (a typo, or
degrees), positions whose size says millimetres, and repeated rows.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from ..estimation.measurements import TEMPERATURE_RANGE_C
from ..kinematics.se3 import pose_from_xyz_quat, quat_from_rotation
from ..storage.files import write_text_atomic



def joint_columns(n: int) -> tuple[str, ...]:
    """Return the joint columns of an n-joint arm: q1..qn."""
    return tuple(f"q{j + 1}" for j in range(n))


def _joints_in(path, header, robot) -> tuple[str, ...]:
    """Return the joint columns a header carries (q1..qk without a gap), checked against the
    robot's joint count when given."""
    k = 0
    while f"q{k + 1}" in header:
        k += 1
    if robot is not None:
        if k < robot.n_joints:
            raise CsvError(f"{path}:1: missing column q{k + 1}: the {robot.name} has "
                           f"{robot.n_joints} joints (q1..q{robot.n_joints})")
        if k > robot.n_joints:
            raise CsvError(f"{path}:1: column q{k}: the {robot.name} has {robot.n_joints} joints "
                           f"(q1..q{robot.n_joints}), the file {k}")
    elif k < 6:                 # the arms robot_phm models have 6 or 7 joints
        raise CsvError(f"{path}:1: missing column(s) {', '.join(joint_columns(6)[k:])} (joints, "
                       f"rad: q1..qn for an n-joint arm); the header has {','.join(header)}")
    return joint_columns(k)
POINT_COLUMNS = ("x", "y", "z")
QUAT_COLUMNS = ("qx", "qy", "qz", "qw")


class CsvError(ValueError):
    """A CSV file that cannot be read as measurements: says which file, row and column."""


# The fit's memory is linear in the poses: measured 1.35 GB peak for 20,000 3-D poses at order
# 2 (~60 kB a pose with its working copies, 29 s). A file larger than this (~3 GB) is refused
# up front rather than swapping the machine.
MAX_ROWS = 50_000
# A robot arm measured from a few metres away: target positions beyond this are not metres.
MAX_POSITION_M = 20.0


def _read_rows(path: Path, required: tuple[str, ...]):
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise CsvError(f"{path}: no such file") from None
    except UnicodeDecodeError:
        raise CsvError(f"{path}: not a text (UTF-8) file") from None
    lines = text.count("\n")
    if lines > MAX_ROWS + 1:
        raise CsvError(f"{path}: {lines - 1:,} rows; at most {MAX_ROWS:,} poses are fitted at once "
                       f"(memory grows by ~60 kB a pose); a loop needs tens to a few thousand: "
                       "subsample the file")
    reader = csv.reader(io.StringIO(text))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise CsvError(f"{path}: empty file, expected a header row with "
                       f"{','.join(required)}") from None
    seen = set()
    for col in header:
        if col in seen and col:
            raise CsvError(f"{path}:1: duplicate column {col!r} in the header")
        seen.add(col)
    missing = [c for c in required if c not in header]
    if missing:
        raise CsvError(f"{path}:1: missing column(s) {', '.join(missing)}; the header has "
                       f"{','.join(header)}")
    rows = [(i, row) for i, row in enumerate(reader, start=2) if any(c.strip() for c in row)]
    if not rows:
        raise CsvError(f"{path}: no data rows after the header")
    return header, rows


def _numbers(path, header, rows, columns) -> np.ndarray:
    index = [header.index(c) for c in columns]
    out = np.empty((len(rows), len(columns)))
    for r, (line, row) in enumerate(rows):
        if len(row) < len(header):
            raise CsvError(f"{path}:{line}: {len(row)} fields, the header has {len(header)}")
        for k, (col, i) in enumerate(zip(columns, index)):
            cell = row[i].strip()
            try:
                value = float(cell)
            except ValueError:
                raise CsvError(f"{path}:{line}: column {col!r}: {cell!r} is not a number") \
                    from None
            if not math.isfinite(value):
                raise CsvError(f"{path}:{line}: column {col!r}: {cell!r} is not a finite number")
            out[r, k] = value
    return out


def _check_limits(path, rows, joints, robot) -> None:
    """Refuse joints outside the robot's limits, naming the row and column (degrees? a typo?)."""
    line = [r[0] for r in rows]
    outside = ~((joints >= robot.lower) & (joints <= robot.upper))
    if outside.any():
        i, j = (int(v[0]) for v in np.nonzero(outside))
        col = f"q{j + 1}"
        hint = ""
        largest = np.abs(joints[:, j]).max()
        if 2 * np.pi < largest <= 400 and np.mean(np.abs(joints) > 2 * np.pi) > 0.05:
            hint = f"; column {col} reaches {largest:.1f}: the joints look like degrees, not rad"
        elif outside.sum() == 1:
            hint = "; the only such reading: a typo?"
        raise CsvError(f"{path}:{line[i]}: column {col!r}: {joints[i, j]:g} rad is outside the "
                       f"{robot.name}'s limits [{robot.lower[j]:g}, {robot.upper[j]:g}]{hint}")


def _check_readings(path, rows, stamps, joints, xyz, robot) -> None:
    """Refuse readings that are a unit mistake, outside the robot, or repeated."""
    line = [r[0] for r in rows]
    _check_limits(path, rows, joints, robot)
    size = np.linalg.norm(xyz, axis=1)
    if np.median(size) > MAX_POSITION_M:
        i = int(np.argmax(size))
        raise CsvError(f"{path}:{line[i]}: columns x,y,z: a target {size[i]:g} from the "
                       f"instrument, median {np.median(size):g}: these look like millimetres; "
                       "positions must be in metres")
    # A pose read twice (a file appended to itself) would count twice in the fit. Stamps left
    # all equal (unused) are no evidence: then identical readings are.
    keys = stamps[:, None] if np.ptp(stamps) > 0 else np.column_stack([joints, xyz])
    _, first, counts = np.unique(keys, axis=0, return_index=True, return_counts=True)
    if np.any(counts > 1):
        seen = np.zeros(len(stamps), bool)
        seen[first] = True
        b = int(np.argmax(~seen))
        a = int(np.nonzero(np.all(keys == keys[b], axis=1))[0][0])
        what = (f"column 'stamp': {stamps[b]:g} repeats row {line[a]}" if keys.shape[1] == 1
                else f"the same readings as row {line[a]}")
        raise CsvError(f"{path}:{line[b]}: {what}; {int(np.sum(counts - 1))} repeated poses: "
                       "every pose must be read once")


def read_measurement_csv(path, robot=None):
    """Return (stamps (N,) s, joints (N, n) rad, measured (N, 4, 4) poses or (N, 3) points).

    robot: check the joints against its limits and the units (see the module's docstring).
    """
    path = Path(path)
    header, rows = _read_rows(path, ("stamp",) + POINT_COLUMNS)
    columns = _joints_in(path, header, robot)
    has_quat = [c in header for c in QUAT_COLUMNS]
    if any(has_quat) and not all(has_quat):
        absent = [c for c, h in zip(QUAT_COLUMNS, has_quat) if not h]
        raise CsvError(f"{path}:1: a quaternion needs all of qx,qy,qz,qw; missing "
                       f"{', '.join(absent)}")
    stamps = _numbers(path, header, rows, ("stamp",))[:, 0]
    joints = _numbers(path, header, rows, columns)
    xyz = _numbers(path, header, rows, POINT_COLUMNS)
    if robot is not None:
        _check_readings(path, rows, stamps, joints, xyz, robot)
    if not all(has_quat):
        return stamps, joints, xyz
    quat = _numbers(path, header, rows, QUAT_COLUMNS)
    norm = np.linalg.norm(quat, axis=1)
    bad = np.nonzero(np.abs(norm - 1) > 1e-3)[0]
    if bad.size:
        line = rows[bad[0]][0]
        raise CsvError(f"{path}:{line}: quaternion qx,qy,qz,qw has norm {norm[bad[0]]:.6g}, "
                       f"expected a unit quaternion")
    return stamps, joints, pose_from_xyz_quat(xyz, quat / norm[:, None])


def temperature_columns(n: int) -> tuple[str, ...]:
    """Return the joint temperature columns of an n-joint arm: temp_j1..temp_jn (degC)."""
    return tuple(f"temp_j{j + 1}" for j in range(n))


def read_conditions_csv(path, n_joints: int):
    """Return (temperatures (N, n) degC or None, ambient (N,) degC or None) of a measurement
    CSV's optional columns temp_j1..temp_jn and ambient (the loop's conditions)."""
    path = Path(path)
    header, rows = _read_rows(path, ())
    columns = temperature_columns(n_joints)
    present = [c for c in columns if c in header]
    temps = ambient = None
    if present and len(present) != len(columns):
        missing = [c for c in columns if c not in header]
        raise CsvError(f"{path}:1: joint temperatures need all of {','.join(columns)}; "
                       f"missing {', '.join(missing)}")
    for cols in ([columns] if present else []) + ([("ambient",)] if "ambient" in header else []):
        values = _numbers(path, header, rows, cols)
        lo, hi = TEMPERATURE_RANGE_C
        bad = np.argwhere((values < lo) | (values > hi))
        if bad.size:
            r, k = bad[0]
            raise CsvError(f"{path}:{rows[r][0]}: column {cols[k]!r}: {values[r, k]:g} is not a "
                           f"temperature in degC ({lo:g}..{hi:g})")
        if cols == ("ambient",):
            ambient = values[:, 0]
        else:
            temps = values
    return temps, ambient


def read_joints_csv(path, robot=None) -> np.ndarray:
    """Return the joints (N, n) rad of a CSV with columns q1..qn (others ignored); with a robot,
    every joint is checked against its limits."""
    path = Path(path)
    header, rows = _read_rows(path, ())
    joints = _numbers(path, header, rows, _joints_in(path, header, robot))
    if robot is not None:
        _check_limits(path, rows, joints, robot)
    return joints


def read_targets_csv(path, robot=None) -> tuple[str, np.ndarray, list[int]]:
    """Return (kind, targets, line numbers) of a compensation target CSV: columns q1..qn (the
    nominal arm's joints, rad; kind "joints", (N, n)) or x,y,z,qx,qy,qz,qw (a flange pose in the
    base frame, m; kind "poses", (N, 4, 4)). Quaternions must be unit (to 1e-3)."""
    path = Path(path)
    header, rows = _read_rows(path, ())
    if "q1" in header:
        joints = _numbers(path, header, rows, _joints_in(path, header, robot))
        if robot is not None:
            _check_limits(path, rows, joints, robot)
        return "joints", joints, [r[0] for r in rows]
    wanted = POINT_COLUMNS + QUAT_COLUMNS
    if not any(c in header for c in wanted):
        raise CsvError(f"{path}:1: expected columns q1..qn (joints) or x,y,z,qx,qy,qz,qw (flange "
                       f"poses); the header has {','.join(header)}")
    missing = [c for c in wanted if c not in header]
    if missing:
        raise CsvError(f"{path}:1: missing column(s) {', '.join(missing)} of a flange pose "
                       "x,y,z,qx,qy,qz,qw")
    xyz = _numbers(path, header, rows, POINT_COLUMNS)
    quat = _numbers(path, header, rows, QUAT_COLUMNS)
    norm = np.linalg.norm(quat, axis=1)
    bad = np.nonzero(np.abs(norm - 1) > 1e-3)[0]
    if bad.size:
        raise CsvError(f"{path}:{rows[bad[0]][0]}: columns qx,qy,qz,qw: norm {norm[bad[0]]:.6g}, "
                       "expected a unit quaternion")
    if np.median(np.linalg.norm(xyz, axis=1)) > MAX_POSITION_M:
        raise CsvError(f"{path}: columns x,y,z: these look like millimetres; positions must be "
                       "in metres")
    return "poses", pose_from_xyz_quat(xyz, quat / norm[:, None]), [r[0] for r in rows]


def compensation_to_csv(path, lines, result) -> Path:
    """Write one row per target: its input line, the command q1..qn (rad, empty where none), the
    largest change from the nominal joints, the model's predicted residual, its uncertainty,
    whether inside the fitted ranges, and the status ("ok" or why not)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["row", *joint_columns(result.joints.shape[1]), "correction_max_rad",
                     "residual_position_m", "residual_rotation_rad", "uncertainty_m", "in_range",
                     "status"])

    def number(v):
        return "" if not math.isfinite(v) else repr(float(v))

    for i, line in enumerate(lines):
        q = result.joints[i]
        writer.writerow([line, *(number(v) for v in q),
                         number(float(np.abs(q - result.nominal[i]).max())),
                         number(result.residual_position_m[i]),
                         number(result.residual_rotation_rad[i]), number(result.uncertainty_m[i]),
                         int(bool(result.in_range[i])), result.status[i]])
    return write_text_atomic(path, buf.getvalue())


def _measurement_columns(measured) -> tuple[list[str], np.ndarray]:
    """Return the x,y,z[,qx,qy,qz,qw] header and values (N, 3 or 7) of poses or points."""
    measured = np.asarray(measured, dtype=float)
    if measured.ndim == 2:
        return list(POINT_COLUMNS), measured
    values = np.concatenate([measured[:, :3, 3], quat_from_rotation(measured[:, :3, :3])], 1)
    return list(POINT_COLUMNS + QUAT_COLUMNS), values


def _write_table(path, header: list[str], values: np.ndarray) -> Path:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows([repr(float(v)) for v in row] for row in values)
    return write_text_atomic(path, buf.getvalue())


def measurements_to_csv(path, stamps, joints, measured, temperatures=None,
                        ambient=None) -> Path:
    """Write a measurement CSV (atomically); measured (N, 4, 4) poses or (N, 3) points; with
    the joints' temperatures (N, n) and the room's (N,), degC, their columns."""
    cols, values = _measurement_columns(measured)
    joints = np.asarray(joints, dtype=float)
    header = ["stamp", *joint_columns(joints.shape[1]), *cols]
    parts = [np.asarray(stamps, dtype=float), joints, values]
    if temperatures is not None:
        header += temperature_columns(joints.shape[1])
        parts.append(np.asarray(temperatures, dtype=float))
    if ambient is not None:
        header.append("ambient")
        parts.append(np.asarray(ambient, dtype=float))
    return _write_table(path, header, np.column_stack(parts))


def predictions_to_csv(path, measured) -> Path:
    """Write predicted x,y,z (and qx,qy,qz,qw for poses), one row per input row (atomically)."""
    return _write_table(path, *_measurement_columns(measured))
