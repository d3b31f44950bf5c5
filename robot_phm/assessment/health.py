"""Positional health from an identified model (METHOD.md section 4).

Accuracy = attained - commanded: the controller runs nominal IK for a commanded pose, the arm
attains the identified model's FK at those joints. Frames: the base frame is fixed by the gauge
(joint 1's axis, with rotation about it and height along it as nominal), the flange by the nominal
last joint; so figures are absolute accuracy in that base frame, without the camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..kinematics import forward, jacobian
from ..kinematics.se3 import invert, pose_gap, so3_log
from ..model import ERROR_COMPONENTS, JointErrorModel, loop_residual
from ..model.chebyshev import basis, normalise
from .accuracy import deviation_statistics, pose_deviation


def flange_model(model: JointErrorModel) -> JointErrorModel:
    """Return the model seen from the base at the flange (no camera, no target)."""
    return JointErrorModel(model.robot, model.layout, model.joint_error_coefficients)


def position_error_jacobian(model: JointErrorModel, q) -> tuple[np.ndarray, np.ndarray]:
    """Return flange position errors (N, 3) m and their Jacobian (N, 3, n_coefficients)."""
    flange = flange_model(model)
    res = loop_residual(flange, q, forward(model.robot, q)[:, :3, 3])
    return res.f, res.d_parameters[:, :, : model.layout.n_coefficients]


def _covariance_root(cov: np.ndarray) -> np.ndarray:
    """Return L with L L' = cov for a positive semi-definite cov."""
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    return vecs * np.sqrt(np.clip(vals, 0.0, None))


def accuracy_over_volume(model: JointErrorModel, covariance: np.ndarray, q, *,
                         samples: int = 200, seed: int = 0) -> dict:
    """Return deviation statistics over evaluation joints q (N, 6) with their uncertainty.

    The uncertainty of each statistic is its standard deviation over `samples` draws of the
    coefficients from N(estimate, covariance), propagated linearly through the position Jacobian.
    """
    n_c = model.layout.n_coefficients
    commanded = forward(model.robot, q)
    position, orientation = pose_deviation(commanded, flange_model(model).base_from_flange(q))
    figures = deviation_statistics(position, orientation)
    _, jac = position_error_jacobian(model, q)
    root = _covariance_root(covariance[:n_c, :n_c])
    rng = np.random.default_rng(seed)
    draws = []
    for z in rng.standard_normal((samples, root.shape[1])):
        p = position + jac @ (root @ z)
        draws.append(deviation_statistics(p, orientation))
    for key in ("x", "y", "z", "position_3d"):
        for stat in ("mean", "std", "max", "rms"):
            figures[key][f"{stat}_sigma"] = float(np.std([d[key][stat] for d in draws]))
    point_sigma = np.sqrt(np.einsum("nic,cd,nid->n", jac, covariance[:n_c, :n_c], jac))
    figures["model_uncertainty_3d"] = {"mean": float(point_sigma.mean()),
                                       "max": float(point_sigma.max())}
    figures["n_poses"] = int(len(q))
    return figures


@dataclass(frozen=True)
class JointErrorFunction:
    """One component of one joint's identified error over its normalisation range."""

    joint: int                  # 1-based
    component: str
    angles: np.ndarray          # (n,) rad
    values: np.ndarray          # (n,) m or rad
    sigma: np.ndarray           # (n,)
    magnitude: float            # max |value| over the range
    significance: float         # magnitude / sigma there (inf if the term is fixed)


def joint_error_functions(model: JointErrorModel, covariance: np.ndarray,
                          n: int = 121) -> list[JointErrorFunction]:
    """Return every joint's six error functions sampled over the layout's range."""
    layout = model.layout
    out = []
    for j in range(layout.n_joints):
        angles = np.linspace(layout.joint_lower[j], layout.joint_upper[j], n)
        t = basis(normalise(angles, layout.joint_mid[j], layout.joint_half[j]), layout.order)
        for m, comp in enumerate(ERROR_COMPONENTS):
            idx = [layout.coefficient_index(j, m, k) for k in range(layout.n_terms)]
            values = t @ model.joint_error_coefficients[j, m]
            sigma = np.sqrt(np.clip(np.einsum("nk,kl,nl->n", t, covariance[np.ix_(idx, idx)], t),
                                    0.0, None))
            at = int(np.argmax(np.abs(values)))
            mag = float(abs(values[at]))
            sig = mag / sigma[at] if sigma[at] > 0 else float("inf")
            out.append(JointErrorFunction(j + 1, comp, angles, values, sigma, mag, sig))
    return out


def root_cause(model: JointErrorModel, q) -> list[dict]:
    """Rank joints by the TCP position deviation their errors alone cause over q (N, 6).

    Returns one entry per joint, worst first: joint (1-based), name, mean and max 3-D deviation
    (m), largest orientation deviation (rad), share of the sum, and the dominant component with
    its own mean deviation.
    """
    commanded = forward(model.robot, q)
    flange = flange_model(model)
    rows = []
    for j in range(model.robot.n_joints):
        only = np.zeros_like(model.joint_error_coefficients)
        only[j] = model.joint_error_coefficients[j]
        p, o = pose_deviation(commanded, flange.with_coefficients(only).base_from_flange(q))
        per_comp = []
        for m in range(6):
            single = np.zeros_like(only)
            single[j, m] = only[j, m]
            pc, _ = pose_deviation(commanded, flange.with_coefficients(single).base_from_flange(q))
            per_comp.append(float(np.linalg.norm(pc, axis=1).mean()))
        norm = np.linalg.norm(p, axis=1)
        best = int(np.argmax(per_comp))
        rows.append({"joint": j + 1, "name": model.robot.joint_names[j],
                     "mean_m": float(norm.mean()), "max_m": float(norm.max()),
                     "orientation_max_rad": float(o.max()),
                     "dominant_component": ERROR_COMPONENTS[best],
                     "dominant_mean_m": per_comp[best]})
    total = sum(r["mean_m"] for r in rows) or 1.0
    for r in rows:
        r["share"] = r["mean_m"] / total
    return sorted(rows, key=lambda r: -r["mean_m"])


def compensate(model: JointErrorModel, commanded, q_start, *, iterations: int = 5):
    """Return joint commands (N, 6) that make the model attain the commanded flange poses.

    commanded: (N, 4, 4) base_from_flange; q_start: (N, 6), e.g. nominal IK of the commanded
    poses. Gauss-Newton with the nominal Jacobian (the errors are small). Also returns the
    remaining gap (N,) as the largest entry of (position m, rotation rad).
    """
    flange = flange_model(model)
    q = np.array(q_start, dtype=float)
    for _ in range(iterations):
        attained = flange.base_from_flange(q)
        gaps = pose_gap(commanded, attained)
        q = q + np.linalg.solve(jacobian(model.robot, q), gaps[..., None])[..., 0]
    attained = flange.base_from_flange(q)
    gaps = pose_gap(commanded, attained)
    return q, np.abs(gaps).max(axis=1)


def iso9283_pose(model: JointErrorModel, joints, measured, *, decimals: int = 4) -> dict:
    """Return ISO 9283 pose accuracy (AP) and, with repeated visits, repeatability (RP).

    Attained target poses come from the measurements brought into the base frame by the
    identified camera_from_base; commanded ones from nominal FK and the identified
    flange_from_target. Visits are grouped by their joint readings rounded to `decimals` rad.
    measured: (N, 4, 4) poses or (N, 3) points (then orientation figures are omitted).
    """
    base_from_camera = invert(model.camera_from_base)
    commanded = forward(model.robot, joints) @ model.flange_from_target
    if np.ndim(measured) == 3:
        attained = base_from_camera @ measured
        attained_p = attained[:, :3, 3]
    else:
        attained, attained_p = None, measured @ base_from_camera[:3, :3].T + base_from_camera[:3, 3]
    keys = [tuple(k) for k in np.round(joints, decimals)]
    groups: dict[tuple, list[int]] = {}
    for i, k in enumerate(keys):
        groups.setdefault(k, []).append(i)
    poses = []
    for members in groups.values():
        members = np.array(members)
        mean_p = attained_p[members].mean(axis=0)
        row = {"visits": int(len(members)),
               "AP_P_m": float(np.linalg.norm(mean_p - commanded[members[0], :3, 3]))}
        if attained is not None:
            rel = so3_log(np.swapaxes(commanded[members, :3, :3], 1, 2)
                          @ attained[members, :3, :3]).mean(axis=0)
            row.update({"AP_a_rad": float(rel[0]), "AP_b_rad": float(rel[1]),
                        "AP_c_rad": float(rel[2])})
        if len(members) >= 2:
            dist = np.linalg.norm(attained_p[members] - mean_p, axis=1)
            row["RP_l_m"] = float(dist.mean() + 3 * dist.std(ddof=1))
        poses.append(row)
    summary = {"poses": len(poses), "AP_P_max_m": max(r["AP_P_m"] for r in poses),
               "AP_P_mean_m": float(np.mean([r["AP_P_m"] for r in poses]))}
    rp = [r["RP_l_m"] for r in poses if "RP_l_m" in r]
    summary["RP_l_max_m"] = max(rp) if rp else None
    summary["repeated_poses"] = len(rp)
    return {"summary": summary, "per_pose": poses}
