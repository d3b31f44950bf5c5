"""Scores of a fixed loop: joint coverage, Cartesian coverage, observability, run time."""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from ..estimation import (
    DEFAULT_SIGMA_JOINT,
    DEFAULT_SIGMA_POSITION,
    DEFAULT_SIGMA_ROTATION,
    Measurements,
    observability_indices,
    whitened_jacobian_blocks,
)
from ..kinematics import forward
from ..model import JointErrorModel, ParameterLayout, layout_from_data
from ..model.gauge import gauge_indices
from .cell import Cell

BIN = np.radians(10.0)


def joint_bins(q: np.ndarray) -> np.ndarray:
    """Return the 10-degree bin index of each angle (same shape as q, int)."""
    return np.floor(np.asarray(q) / BIN + 1e-9).astype(int)


def joint_coverage(joints: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> list[dict]:
    """Return per joint: range exercised, span, distinct 10-degree bins and evenness, in degrees.

    Evenness is the entropy of the bin histogram over the bins the span crosses, divided by its
    maximum: 1 when every crossed bin holds the same number of poses.
    """
    out = []
    for j in range(joints.shape[1]):
        q = joints[:, j]
        bins = joint_bins(q)
        crossed = bins.max() - bins.min() + 1
        counts = np.bincount(bins - bins.min(), minlength=crossed)
        p = counts[counts > 0] / len(q)
        entropy = float(-(p * np.log(p)).sum())
        out.append({"joint": j + 1,
                    "min_deg": float(np.degrees(q.min())), "max_deg": float(np.degrees(q.max())),
                    "span_deg": float(np.degrees(q.max() - q.min())),
                    "bins": int(np.count_nonzero(counts)),
                    "evenness": entropy / np.log(crossed) if crossed > 1 else 0.0,
                    "limits_deg": [float(np.degrees(lower[j])), float(np.degrees(upper[j]))]})
    return out


def cartesian_coverage(positions: np.ndarray) -> dict:
    """Return the spread of target positions (N, 3) m: span per axis, hull volume, spacing."""
    span = positions.max(axis=0) - positions.min(axis=0)
    try:
        volume = float(ConvexHull(positions).volume) if len(positions) >= 4 else 0.0
    except QhullError:
        volume = 0.0
    gaps = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    np.fill_diagonal(gaps, np.inf)
    return {"span_m": [float(v) for v in span], "hull_volume_m3": volume,
            "mean_neighbour_distance_m": float(np.min(gaps, axis=1).mean()) if len(positions) > 1
            else 0.0}


def nominal_model(cell: Cell, layout: ParameterLayout) -> JointErrorModel:
    """Return the error-free model of the cell (nominal X and Z) for a layout."""
    return JointErrorModel.nominal(cell.robot, layout, cell.camera_from_base,
                                   cell.target.flange_from_target)


def pose_information(cell: Cell, joints: np.ndarray, layout: ParameterLayout, *,
                     sigma_joint: float = DEFAULT_SIGMA_JOINT,
                     sigma_position: float = DEFAULT_SIGMA_POSITION,
                     sigma_rotation: float = DEFAULT_SIGMA_ROTATION) -> np.ndarray:
    """Return each pose's whitened Jacobian block (N, 6, P_free) over the identifiable columns.

    Evaluated at the nominal model with measurements equal to its predictions; the gauge's
    columns (model.gauge) are left out.
    """
    model = nominal_model(cell, layout)
    meas = Measurements.isotropic(joints, model.camera_from_target(joints), sigma_joint=sigma_joint,
                                  sigma_position=sigma_position, sigma_rotation=sigma_rotation)
    free = np.setdiff1d(np.arange(layout.n_parameters), gauge_indices(cell.robot, layout))
    return whitened_jacobian_blocks(model, meas, free)


def observability(cell: Cell, joints: np.ndarray, order: int, **sigmas) -> dict:
    """Return condition number and O1..O5 of the whitened, column-scaled, reduced Jacobian.

    The layout normalises each joint over the range the loop exercises, as the estimator will.
    """
    layout = layout_from_data(joints, order)
    blocks = pose_information(cell, joints, layout, **sigmas)
    indices = observability_indices(blocks.reshape(-1, blocks.shape[2]))
    return {"order": order, "parameters": int(blocks.shape[2]), **indices}


def loop_scores(cell: Cell, joints: np.ndarray, move_times: np.ndarray, dwell: np.ndarray,
                motions: list[str], order: int) -> dict:
    """Return the scores of a loop: coverage per joint, Cartesian spread, observability, time."""
    base_from_target = forward(cell.robot, joints) @ cell.target.flange_from_target
    centres = base_from_target[:, :3, :3] @ cell.target.centre + base_from_target[:, :3, 3]
    return {
        "poses": int(len(joints)),
        "linear_segments": int(sum(m == "linear" for m in motions[1:])),
        "joint_segments": int(sum(m == "joint" for m in motions[1:])),
        "run_time_s": float(np.sum(move_times) + np.sum(dwell)),
        "joints": joint_coverage(joints, cell.robot.lower, cell.robot.upper),
        "cartesian": cartesian_coverage(centres),
        "observability": observability(cell, joints, order),
    }
