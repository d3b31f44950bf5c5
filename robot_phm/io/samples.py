"""What a robot controller delivers, whatever the backend (simulated cell, ur_rtde, UR driver)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..estimation.measurements import TEMPERATURE_RANGE_C


@dataclass
class JointSample:
    """One controller sample: stamp (s), encoder reading q (6,) rad, velocity qd (6,) rad/s.

    true_camera_from_target (4, 4): the simulator's true target pose at this very stamp, when
    the backend is a simulation and was asked for it; None otherwise. temperatures (n,) degC:
    the joints' as the controller reports them; speed_scaling (0..1) and payload_kg: what the
    controller is set to (each None when the backend has none).
    """

    stamp: float
    q: np.ndarray
    qd: np.ndarray
    true_camera_from_target: np.ndarray | None = None
    temperatures: np.ndarray | None = None
    speed_scaling: float | None = None
    payload_kg: float | None = None


def conditions_record(info, n_joints: int) -> dict:
    """Return the controller's conditions of a /phm/joint_conditions message (its JSON object):
    {"stamp", "joint_temperatures_c" (n,) and, where numbers, "speed_scaling", "payload_kg"};
    a ValueError says what is wrong with it (every reader of the topic checks it here)."""
    if not isinstance(info, dict):
        raise ValueError("joint conditions: not a JSON object")
    try:
        stamp = float(info["stamp"])
        temps = np.asarray(info["joint_temperatures_c"], dtype=float)
    except (KeyError, TypeError, ValueError):
        raise ValueError("joint conditions without a stamp and temperatures") from None
    if temps.shape != (n_joints,) or not np.all(np.isfinite(temps)) or not np.isfinite(stamp):
        raise ValueError(f"joint conditions not {n_joints} finite temperatures")
    lo, hi = TEMPERATURE_RANGE_C
    if np.any(temps < lo) or np.any(temps > hi):
        raise ValueError(f"joint conditions out of {lo:g}..{hi:g} degC")
    return {"stamp": stamp, "joint_temperatures_c": temps.tolist(),
            **{k: info[k] for k in ("speed_scaling", "payload_kg")
               if isinstance(info.get(k), (int, float))}}
