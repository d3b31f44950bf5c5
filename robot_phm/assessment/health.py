"""Positional health from an identified model (METHOD.md section 4).

Accuracy = attained - commanded: the controller runs nominal IK for a commanded pose, the arm
attains the identified model's FK at those joints. Frames: the base frame is joint 1's axis, the
flange the nominal last joint's. What no loop can see (a base turn about and lift along joint 1's
axis, a constant flange transform) is aligned away before any figure (assessment.accuracy), so
the figures do not depend on how the estimator or a truth fixed those directions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..kinematics import forward
from ..kinematics.se3 import invert, so3_log
from ..model import ERROR_COMPONENTS, JointErrorModel, loop_residual
from ..model.chebyshev import basis, normalise
from ..model.extrapolation import (beyond_range, describe_outside, extrapolation_sigma,
                                   outside_joints)
from .accuracy import EXCLUDED, Alignment, align_deviation, deviation_statistics, pose_deviation


def flange_model(model: JointErrorModel) -> JointErrorModel:
    """Return the model seen from the base at the flange (no camera, no target; its compliance
    kept, as compensation keeps it: the arm deflects under gravity wherever it goes)."""
    return JointErrorModel(model.robot, model.layout, model.joint_error_coefficients,
                           joint_compliance=model.joint_compliance)


def position_error_jacobian(model: JointErrorModel, q) -> tuple[np.ndarray, np.ndarray]:
    """Return flange position errors (N, 3) m and their Jacobian (N, 3, n_coefficients)."""
    flange = flange_model(model)
    res = loop_residual(flange, q, forward(model.robot, q)[:, :3, 3])
    return res.f, res.d_parameters[:, :, : model.layout.n_coefficients]


def extrapolation_uncertainty(model: JointErrorModel, q) -> np.ndarray:
    """Return the extra 3-D standard deviation (N,) m of the TCP position at joints q (N, n)
    from the joints beyond the model's range (model.extrapolation), 0 inside it."""
    q = np.asarray(q, dtype=float)
    layout = model.layout
    sigma = extrapolation_sigma(layout, model.joint_error_coefficients, q)     # (N, n, 6)
    out = np.zeros(len(q))
    rows = np.any(sigma > 0, axis=(1, 2))
    if rows.any():
        _, jac = position_error_jacobian(model, q[rows])
        # T_0's column of (joint, component) is the TCP's derivative by that error twist.
        constant = jac.reshape(-1, 3, layout.n_joints, 6, layout.n_terms)[..., 0]
        out[rows] = np.sqrt(np.einsum("nijm,njm->n", constant ** 2, sigma[rows] ** 2))
    return out


def extrapolation_figures(model: JointErrorModel, q) -> dict:
    """Return which share of joints q (N, n) lies beyond the model's range, the joints that
    put it there, and the extra 3-D uncertainty there (m)."""
    distance = beyond_range(model.layout, q)
    outside = np.any(distance > 0, axis=1)
    out = {"poses": int(len(q)), "share_outside": float(outside.mean()),
           "joints": outside_joints(model.layout, q, model.robot.joint_names),
           "rule": "beyond its range each error function is held at the edge's value; the "
                   "extra uncertainty is |slope at the edge| x the distance beyond it"}
    if outside.any():
        extra = extrapolation_uncertainty(model, q[outside])
        out["extra_sigma_3d_m"] = {"mean": float(extra.mean()), "max": float(extra.max())}
    return out


def extrapolation_lines(model: JointErrorModel, q) -> list[str]:
    """Return warnings for people about the rows of q (N, n) beyond the model's range: how
    many, the extra uncertainty, and per joint how far (empty when all are inside)."""
    figures = extrapolation_figures(model, q)
    if not figures["joints"]:
        return []
    extra = figures.get("extra_sigma_3d_m", {"mean": 0.0, "max": 0.0})
    lines = [f"warning: {figures['share_outside'] * len(q):.0f} of {len(q)} row(s) lie beyond "
             "the model's joint range: extrapolation (error functions held at the edge); "
             f"extra position uncertainty there {extra['mean'] * 1e3:.4f} mm mean, "
             f"{extra['max'] * 1e3:.4f} mm max (1 sd)"]
    return lines + [f"  {line}" for line in describe_outside(figures["joints"])]


def _covariance_root(cov: np.ndarray) -> np.ndarray:
    """Return L with L L' = cov for a positive semi-definite cov."""
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    return vecs * np.sqrt(np.clip(vals, 0.0, None))


COVERAGE = 0.95


def _draw_statistics(values: np.ndarray) -> dict[str, np.ndarray]:
    """Return each statistic over axis 0 of values (N, S): one per draw."""
    return {"mean": values.mean(axis=0), "std": values.std(axis=0), "max": values.max(axis=0),
            "rms": np.sqrt(np.mean(values ** 2, axis=0))}


def _with_interval(figure: dict, draws: dict[str, np.ndarray], *, non_negative: bool) -> None:
    """Turn figure's plug-in statistics into bias-corrected ones with their 95 % interval.

    A statistic f of the deviation (a mean of norms, a max) is non-linear in the model: f at the
    estimate is biased (noise inflates a norm). The draws f_d around the estimate show that bias
    (mean f_d - f); the corrected value is f - bias, and the interval is the basic bootstrap's
    [2 f - q_hi, 2 f - q_lo] of the draws' quantiles, which carries the same correction.
    """
    lo_q, hi_q = (1 - COVERAGE) / 2, (1 + COVERAGE) / 2
    for stat, values in draws.items():
        plug_in = figure[stat]
        bias = float(values.mean() - plug_in)
        lo, hi = 2 * plug_in - np.quantile(values, hi_q), 2 * plug_in - np.quantile(values, lo_q)
        value = plug_in - bias
        if non_negative:
            value, lo, hi = max(value, 0.0), max(lo, 0.0), max(hi, 0.0)
        figure.update({stat: float(value), f"{stat}_plug_in": float(plug_in),
                       f"{stat}_bias": bias, f"{stat}_sigma": float(values.std()),
                       f"{stat}_interval": [float(lo), float(hi)]})


def accuracy_over_volume(model: JointErrorModel, covariance: np.ndarray, q, *,
                         samples: int = 400, seed: int = 0) -> dict:
    """Return deviation statistics over evaluation joints q (N, 6) with their uncertainty.

    The deviation is attained - commanded after the best alignment of what no loop can see
    (`align_deviation`: base turn and lift about joint 1's axis, a constant flange transform).
    Each position statistic is bias-corrected and has a 95 % interval (`_with_interval`) from
    `samples` draws of the coefficients from N(estimate, covariance), propagated linearly
    through the position Jacobian and aligned the same way (to first order).
    """
    n_c = model.layout.n_coefficients
    figures, aligned = volume_figures(model, q)
    _, jac = position_error_jacobian(model, q)
    root = _covariance_root(covariance[:n_c, :n_c])
    z = np.random.default_rng(seed).standard_normal((root.shape[1], samples))
    change = np.moveaxis(jac @ (root @ z), -1, 0)                      # (S, N, 3)
    drawn = aligned.position + aligned.project(change)                 # (S, N, 3)
    for i, key in enumerate("xyz"):
        _with_interval(figures[key], _draw_statistics(drawn[..., i].T), non_negative=False)
    _with_interval(figures["position_3d"], _draw_statistics(np.linalg.norm(drawn, axis=2).T),
                   non_negative=True)
    point_sigma = np.sqrt(np.einsum("nic,cd,nid->n", jac, covariance[:n_c, :n_c], jac))
    figures["model_uncertainty_3d"] = {"mean": float(point_sigma.mean()),
                                       "max": float(point_sigma.max())}
    return figures


def volume_figures(model: JointErrorModel, q) -> tuple[dict, Alignment]:
    """Return the deviation statistics of a model (identified or true) over joints q (N, 6)
    after the best alignment of what no loop sees, and that alignment. The excluded part is
    given as information: the alignment's size and the mean 3-D deviation before it."""
    commanded = forward(model.robot, q)
    attained = flange_model(model).base_from_flange(q)
    unaligned, _ = pose_deviation(commanded, attained)
    aligned = align_deviation(commanded, attained, axis_frame=model.robot.origins[0])
    figures = deviation_statistics(aligned.position, aligned.orientation)
    figures["n_poses"] = int(len(q))
    figures["aligned"] = {**aligned.summary(), "unaligned_mean_3d_m": float(
        np.linalg.norm(unaligned, axis=1).mean()), "excluded": EXCLUDED}
    return figures, aligned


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
    """Rank joints by the TCP position deviation their errors alone cause over q (N, 6), each
    after the best alignment of what no loop sees (`align_deviation`).

    Returns one entry per joint, worst first: joint (1-based), name, mean and max 3-D deviation
    (m), largest orientation deviation (rad), share of the sum, and the dominant component with
    its own mean deviation.
    """
    commanded = forward(model.robot, q)
    flange = flange_model(model)
    axis = model.robot.origins[0]
    rows = []
    for j in range(model.robot.n_joints):
        only = np.zeros_like(model.joint_error_coefficients)
        only[j] = model.joint_error_coefficients[j]
        alone = align_deviation(commanded, flange.with_coefficients(only).base_from_flange(q),
                                axis_frame=axis)
        per_comp = []
        for m in range(6):
            single = np.zeros_like(only)
            single[j, m] = only[j, m]
            pc = align_deviation(commanded,
                                 flange.with_coefficients(single).base_from_flange(q),
                                 axis_frame=axis)
            per_comp.append(float(np.linalg.norm(pc.position, axis=1).mean()))
        norm, o = np.linalg.norm(alone.position, axis=1), alone.orientation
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
