"""Assess a completed loop: estimate, evaluate over the volume, store in the history."""

from __future__ import annotations

import time

import numpy as np

from ..assessment.health import iso9283_pose
from ..storage.history import HistoryError
from ..storage.model_file import model_to_dict
from ..workflow import assess, calibrate
from .monitor import HealthMonitor


def leading_coefficients(stored, joint: int, count: int = 3) -> list[dict]:
    """Return the joint's largest Chebyshev coefficients (name, value in m or rad)."""
    layout = stored.model.layout
    names = layout.names()
    c = stored.model.joint_error_coefficients[joint]
    order = np.argsort(-np.abs(c).reshape(-1))[:count]
    out = []
    for flat in order:
        comp, k = divmod(int(flat), layout.n_terms)
        index = layout.coefficient_index(joint, comp, k)
        out.append({"name": names[index], "value": float(c[comp, k])})
    return out


def assess_loop(monitor: HealthMonitor, loop_id: str, *, robot_id: str, history=None,
                now: float | None = None) -> tuple[dict, object]:
    """Return (record, stored model) of a loop's assessment; store it in `history` if given."""
    meas, info = monitor.measurements(loop_id)
    stored, result, summary = calibrate(monitor.robot, meas, monitor.order)
    report = assess(stored)
    joints = []
    for row in sorted(report["root_cause"], key=lambda r: r["joint"]):
        joints.append({**row, "leading_coefficients": leading_coefficients(stored, row["joint"] - 1)})
    record = {
        "time": time.time() if now is None else now, "stamp": float(meas.stamps[-1]),
        "robot_id": robot_id, "loop_id": loop_id, "robot": monitor.robot.name,
        "poses": len(meas), "measurement": info, "fit": summary,
        "accuracy": report["accuracy"], "root_cause": report["root_cause"],
        "joints": joints, "joint_errors": report["joint_errors"], "verdict": report["verdict"],
        "after_compensation_3d_m": report["after_compensation_3d_m"],
    }
    record["iso9283"] = iso9283_pose(stored.model, meas.joints, meas.measured)["summary"]
    # Gauge-invariant: what the camera would see at the loop's commanded poses. Raw coefficients
    # depend on the gauge; these predictions do not, so they are what the trend compares.
    commanded = info.pop("commanded_joints")
    if commanded:
        keys = sorted(commanded, key=int)
        q = np.array([commanded[k] for k in keys], dtype=float)
        record["predictions_m"] = dict(zip(keys, stored.model.camera_from_target(q)[:, :3, 3]
                                           .round(9).tolist()))
    if not summary["status"].startswith("converged"):
        record["warning"] = f"the fit did not converge: {summary['message']}"
    model = model_to_dict(stored)
    if history is not None:
        try:
            record["assessment_id"] = history.add(record, model)
        except HistoryError as exc:           # the assessment itself still goes out
            record["history_error"] = str(exc)
    monitor.mark_assessed(loop_id)
    return record, stored
