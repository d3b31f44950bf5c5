"""Pose deviation between commanded and attained poses, and its summary statistics."""

from __future__ import annotations

import numpy as np

from ..kinematics.se3 import rotation_angle


def pose_deviation(commanded, attained) -> tuple[np.ndarray, np.ndarray]:
    """Return position errors (N, 3) m in the base frame and orientation errors (N,) rad.

    commanded, attained: (N, 4, 4) base_from_tcp poses. Position error = attained - commanded;
    orientation error = angle of commanded^-1 attained.
    """
    commanded, attained = np.asarray(commanded), np.asarray(attained)
    position = attained[:, :3, 3] - commanded[:, :3, 3]
    rel = np.swapaxes(commanded[:, :3, :3], 1, 2) @ attained[:, :3, :3]
    return position, rotation_angle(rel)


def _stats(values: np.ndarray) -> dict[str, float]:
    return {"mean": float(np.mean(values)), "std": float(np.std(values)),
            "max": float(np.max(values)), "rms": float(np.sqrt(np.mean(values ** 2)))}


def deviation_statistics(position_error, orientation_error) -> dict[str, dict[str, float]]:
    """Return mean/std/max/rms per axis (signed x, y, z), of the 3-D norm (m) and orientation (rad)."""
    position_error = np.asarray(position_error)
    out = {axis: _stats(position_error[:, i]) for i, axis in enumerate("xyz")}
    out["position_3d"] = _stats(np.linalg.norm(position_error, axis=1))
    out["orientation"] = _stats(np.asarray(orientation_error))
    return out
