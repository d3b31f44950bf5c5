"""What a robot controller delivers, whatever the backend (simulated cell, ur_rtde, UR driver)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
