"""Validation on poses a model never saw: another session's measurements against the model's
predictions and the nominal arm's, side by side (METHOD.md, "Beyond the data").

Another session has its own instrument placement, so its base is registered by the best rigid
transform of the predicted target positions onto the measured ones (Kabsch), for the model and
for the nominal arm alike; with `base+tool` the target point on the flange is fitted again too
(a re-mounted reflector). What is left are the residuals the model cannot explain: their mean,
RMS and max length, and ISO 9283's position accuracy AP_P per commanded pose (the distance of
the mean attained position from the mean predicted one over the pose's visits; one visit: its
residual), inside and outside the model's joint range separately.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from ..kinematics import forward
from ..kinematics.se3 import kabsch, se3_exp
from ..model.extrapolation import beyond_range, outside_joints

REGISTRATIONS = ("base", "base+tool")


def register(base_from_flange: np.ndarray, tool_point: np.ndarray, measured: np.ndarray, *,
             fit_tool: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Return the residuals (N, 3) m of measured points after the best rigid registration of
    the predicted ones (base_from_flange (N, 4, 4) applied to tool_point (3,)), and the tool
    point used (fitted again with `fit_tool`)."""
    def predicted(tool):
        return base_from_flange[:, :3, :3] @ tool + base_from_flange[:, :3, 3]

    fitted = kabsch(predicted(tool_point), measured)
    r, t = fitted[:3, :3], fitted[:3, 3]
    if not fit_tool:
        return predicted(tool_point) @ r.T + t - measured, tool_point
    start = np.concatenate([np.zeros(6), tool_point])

    def residual(x):
        pose = se3_exp(x[:6])
        rot, trans = pose[:3, :3] @ r, pose[:3, :3] @ t + pose[:3, 3]
        return (predicted(x[6:]) @ rot.T + trans - measured).reshape(-1)

    x = least_squares(residual, start, method="lm", xtol=1e-15, ftol=1e-15).x
    return residual(x).reshape(-1, 3), x[6:]


def residual_statistics(residuals: np.ndarray, pose_keys: np.ndarray) -> dict | None:
    """Return mean, RMS and max residual length (m) and ISO 9283 AP_P (m) per commanded pose
    (rows with one key are visits of one pose), or None for no rows."""
    if len(residuals) == 0:
        return None
    length = np.linalg.norm(residuals, axis=1)
    keys, groups = np.unique(pose_keys, return_inverse=True)
    ap = np.array([np.linalg.norm(residuals[groups == g].mean(axis=0))
                   for g in range(len(keys))])
    return {"rows": int(len(residuals)), "mean_m": float(length.mean()),
            "rms_m": float(np.sqrt(np.mean(length ** 2))), "max_m": float(length.max()),
            "iso9283_ap_p_mean_m": float(ap.mean()), "iso9283_ap_p_max_m": float(ap.max()),
            "commanded_poses": int(len(keys))}


def nominal_tool(stored) -> tuple[np.ndarray, str]:
    """Return the nominal arm's target point on the flange (3,) m and where it came from: the
    nominal fit of the calibration's own data (model.json fit.nominal), else the model's."""
    nominal = (stored.fit or {}).get("nominal") or {}
    if "flange_from_target" in nominal:
        return (np.asarray(nominal["flange_from_target"], dtype=float)[:3, 3],
                "the nominal arm's fit on the calibration data")
    return (stored.model.flange_from_target[:3, 3],
            "the model's target point (this model.json has no nominal fit)")


def validate(stored, joints, measured, *, registration: str = "base") -> dict:
    """Return the model's and the nominal arm's residuals on another session's measurements.

    joints: (N, n) rad; measured: (N, 4, 4) poses or (N, 3) points in the instrument's frame
    (m; poses are compared by their positions). registration: 'base' or 'base+tool'.
    """
    if registration not in REGISTRATIONS:
        raise ValueError(f"registration must be one of {', '.join(REGISTRATIONS)}, "
                         f"got {registration!r}")
    model = stored.model
    joints = np.asarray(joints, dtype=float)
    points = measured[:, :3, 3] if np.ndim(measured) == 3 else np.asarray(measured, float)
    if len(joints) < 4:
        raise ValueError(f"validation needs at least 4 poses to register a base, got "
                         f"{len(joints)}")
    fit_tool = registration == "base+tool"
    inside = ~np.any(beyond_range(model.layout, joints) > 0, axis=1)
    keys = np.array([" ".join(f"{v:.4f}" for v in row) for row in joints])
    tool, tool_source = nominal_tool(stored)
    arms = {"model": (model.base_from_flange(joints), model.flange_from_target[:3, 3]),
            "nominal": (forward(model.robot, joints), tool)}
    out = {"registration": registration, "poses": int(len(joints)),
           "inside_range": int(inside.sum()), "outside_range": int((~inside).sum()),
           "joints_outside": outside_joints(model.layout, joints, model.robot.joint_names),
           "nominal_tool_from": tool_source}
    for name, (flange, point) in arms.items():
        residuals, used = register(flange, point, points, fit_tool=fit_tool)
        out[name] = {"all": residual_statistics(residuals, keys),
                     "inside": residual_statistics(residuals[inside], keys[inside]),
                     "outside": residual_statistics(residuals[~inside], keys[~inside]),
                     "tool_point_m": used.tolist()}
    out["worse_than_nominal"] = bool(out["model"]["all"]["rms_m"] > out["nominal"]["all"]["rms_m"])
    return out


def validation_lines(report: dict) -> list[str]:
    """Return the validation report as a table for people (mm)."""
    tool = " and its tool point fitted again" if report["registration"] == "base+tool" else ""
    lines = [f"{report['poses']} poses ({report['inside_range']} inside the model's joint "
             f"range, {report['outside_range']} outside); each arm's base registered by the "
             f"best rigid transform{tool}",
             f"{'arm':8s} {'poses':>8s} {'mean':>8s} {'RMS':>8s} {'max':>8s} {'AP_P max':>9s} (mm)"]
    for arm in ("nominal", "model"):
        for part in ("all", "inside", "outside"):
            s = report[arm][part]
            if s is None:
                continue
            lines.append(f"{arm:8s} {part:>8s} {s['mean_m'] * 1e3:8.4f} {s['rms_m'] * 1e3:8.4f} "
                         f"{s['max_m'] * 1e3:8.4f} {s['iso9283_ap_p_max_m'] * 1e3:9.4f}")
    lines.append(f"nominal arm's tool point: {report['nominal_tool_from']}")
    return lines
