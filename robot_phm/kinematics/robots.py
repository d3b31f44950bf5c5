"""Robot models as data: the one place for DH tables, joint names, limits and link sizes.

All values are Universal Robots' published standard-DH parameters (m, rad). The base frame is the
DH base (UR's `base`, which is rotated 180 deg about z from ROS' `base_link`); the flange frame is
UR's `tool0`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

UR_JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)

_UR_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)

# name: (d1, a2, a3, d4, d5, d6), link radius for collision capsules (m), link masses (kg)
_UR_TABLE = {
    "ur3": ((0.1519, -0.24365, -0.21325, 0.11235, 0.08535, 0.0819), 0.045,
            (2.0, 3.42, 1.26, 0.8, 0.8, 0.35)),
    "ur3e": ((0.15185, -0.24355, -0.2132, 0.13105, 0.08535, 0.0921), 0.045,
             (1.98, 3.4445, 1.437, 0.871, 0.805, 0.261)),
    "ur5": ((0.089159, -0.425, -0.39225, 0.10915, 0.09465, 0.0823), 0.06,
            (3.7, 8.393, 2.275, 1.219, 1.219, 0.1879)),
    "ur10": ((0.1273, -0.612, -0.5723, 0.163941, 0.1157, 0.0922), 0.075,
             (7.1, 12.7, 4.27, 2.0, 2.0, 0.365)),
}

# Maximum joint speeds (rad/s) of the CB3/e-Series arms: the wrists of the small arms are faster.
_UR_MAX_SPEED = {
    "ur3": (np.pi, np.pi, np.pi, 2 * np.pi, 2 * np.pi, 2 * np.pi),
    "ur3e": (np.pi, np.pi, np.pi, 2 * np.pi, 2 * np.pi, 2 * np.pi),
    "ur5": (np.pi, np.pi, np.pi, np.pi, np.pi, np.pi),
    "ur10": (2 * np.pi / 3, 2 * np.pi / 3, np.pi, np.pi, np.pi, np.pi),
}

ROBOT_NAMES = tuple(_UR_TABLE)


@dataclass(frozen=True)
class RobotModel:
    """A serial arm in standard DH: A_j(q) = Rz(q) Tz(d_j) Tx(a_j) Rx(alpha_j).

    Arrays are (6,). Limits and speeds in rad and rad/s. `flange_from_tool` is the TCP offset
    (4, 4); identity means the TCP is the flange.
    """

    name: str
    d: np.ndarray
    a: np.ndarray
    alpha: np.ndarray
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    max_speed: np.ndarray
    link_radius: float
    link_masses: tuple[float, ...]
    flange_from_tool: np.ndarray = field(default_factory=lambda: np.eye(4))

    @property
    def n_joints(self) -> int:
        return len(self.d)

    def with_limits(self, lower, upper) -> "RobotModel":
        """Return a copy with other joint limits (rad), checked for shape and order."""
        lower = np.broadcast_to(np.asarray(lower, dtype=float), (self.n_joints,)).copy()
        upper = np.broadcast_to(np.asarray(upper, dtype=float), (self.n_joints,)).copy()
        bad = np.nonzero(~(lower < upper))[0]
        if bad.size:
            raise ValueError(f"{self.name}: joint limits need lower < upper; joints "
                             f"{[self.joint_names[i] for i in bad]} violate it")
        return replace(self, lower=lower, upper=upper)

    def within_limits(self, q: np.ndarray, tolerance: float = 1e-12) -> np.ndarray:
        """Return a mask (...,) of joint vectors q (..., 6) inside the limits."""
        q = np.asarray(q)
        return np.all((q >= self.lower - tolerance) & (q <= self.upper + tolerance), axis=-1)


def load_robot(name: str = "ur3", *, prefix: str = "") -> RobotModel:
    """Return the robot model called `name` ('ur3', 'ur3e', 'ur5', 'ur10').

    `prefix` is prepended to the joint names, as the UR ROS 2 driver's tf_prefix does.
    """
    key = str(name).strip().lower()
    if key not in _UR_TABLE:
        raise ValueError(f"unknown robot {name!r}; known robots: {', '.join(ROBOT_NAMES)}")
    (d1, a2, a3, d4, d5, d6), radius, masses = _UR_TABLE[key]
    two_pi = np.full(6, 2 * np.pi)
    return RobotModel(
        name=key,
        d=np.array([d1, 0.0, 0.0, d4, d5, d6]),
        a=np.array([0.0, a2, a3, 0.0, 0.0, 0.0]),
        alpha=np.array(_UR_ALPHA),
        joint_names=tuple(prefix + n for n in UR_JOINT_NAMES),
        lower=-two_pi,
        upper=two_pi.copy(),
        max_speed=np.array(_UR_MAX_SPEED[key]),
        link_radius=radius,
        link_masses=masses,
    )
