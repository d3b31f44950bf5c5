"""Robot models as data: a serial chain of revolute joints, its names, limits and link sizes.

Every arm is a chain of constant transforms and turns about z (`RobotModel.origins`): the UR
shorthands (`ur3`, `ur3e`, `ur5`, `ur10`) are written from Universal Robots' published
standard-DH parameters (m, rad), any other arm is read from its URDF (kinematics/from_urdf.py).
For the UR shorthands the base frame is the DH base (UR's `base`, which is rotated 180 deg about z
from ROS' `base_link`) and the flange frame is UR's `tool0`.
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


def dh_constant(d: float, a: float, alpha: float) -> np.ndarray:
    """Return Tz(d) Tx(a) Rx(alpha) (4, 4): a standard-DH link's part after its joint's turn."""
    ca, sa = np.cos(alpha), np.sin(alpha)
    return np.array([[1, 0, 0, a], [0, ca, -sa, 0], [0, sa, ca, d], [0, 0, 0, 1.0]])


@dataclass(frozen=True)
class RobotModel:
    """A serial arm of n revolute joints, each turning about the z axis of its own frame.

    base_from_flange(q) = origins[0] Rz(q_1) origins[1] Rz(q_2) ... Rz(q_n) origins[n]:
    origins (n + 1, 4, 4) holds joint 1's frame in the base, then each next joint's frame in the
    previous one's (the last: the flange in joint n's frame). For a standard-DH arm origins[0] is
    the identity and origins[j] = Tz(d_j) Tx(a_j) Rx(alpha_j); `d`, `a`, `alpha` (n,) are then kept
    (the UR analytic inverse and ur_description's calibration format need them), else None.
    Arrays are (n,). Limits and speeds in rad and rad/s. `flange_from_tool` is the TCP offset
    (4, 4); identity means the TCP is the flange. `source` is what the model was loaded from (a
    shorthand or a URDF path), `urdf` the URDF text of a model read from one (its geometry and
    masses drive collisions, the simulated cell and gravity torques), `base_link` and `tip_link`
    the chain's ends in it, `root_from_base` the base link's pose in the URDF's root link.
    """

    name: str
    origins: np.ndarray
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    max_speed: np.ndarray
    link_radius: float
    link_masses: tuple[float, ...]
    flange_from_tool: np.ndarray = field(default_factory=lambda: np.eye(4))
    d: np.ndarray | None = None
    a: np.ndarray | None = None
    alpha: np.ndarray | None = None
    source: str = ""
    urdf: str | None = None
    base_link: str = "base_link"
    tip_link: str = "tool0"
    root_from_base: np.ndarray = field(default_factory=lambda: np.eye(4))

    @property
    def n_joints(self) -> int:
        return len(self.origins) - 1

    @property
    def is_ur(self) -> bool:
        """True for a UR-type standard-DH arm (three parallel middle axes): the analytic inverse
        applies."""
        return (self.d is not None and self.n_joints == 6
                and np.allclose(self.alpha, (np.pi / 2, 0, 0, np.pi / 2, -np.pi / 2, 0))
                and np.allclose(self.a[[0, 3, 4, 5]], 0) and np.allclose(self.d[[1, 2]], 0))

    @property
    def chain_digest(self) -> str:
        """Return a short digest of the kinematic chain (origins and joint names, to 1e-9): a
        model fitted on one chain is refused for another."""
        import hashlib

        h = hashlib.sha1(np.round(self.origins, 9).astype("<f8").tobytes())
        h.update("\0".join(self.joint_names).encode())
        return h.hexdigest()[:16]

    def shoulder(self) -> np.ndarray:
        """Return joint 2's origin in the base frame at zero joints (3,), m: the shoulder."""
        return (self.origins[0] @ self.origins[1])[:3, 3]

    def reach(self) -> float:
        """Return an upper bound (m) of the flange's distance from the shoulder: the lengths of
        the links from joint 2 on."""
        return float(np.linalg.norm(self.origins[2:, :3, 3], axis=1).sum())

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


def is_urdf_spec(name: str) -> bool:
    """True when a robot name is a URDF file (`FILE.urdf`, optionally `:tip` or `:base:tip`)."""
    return ".urdf" in str(name).lower()


def split_urdf_spec(spec: str) -> tuple[str, str]:
    """Return (the file, the rest: '' or ':tip' or ':base:tip') of a URDF robot spec."""
    text = str(spec)
    cut = text.lower().rindex(".urdf") + len(".urdf")
    return text[:cut], text[cut:]


def ur_robot(name: str = "ur3", *, prefix: str = "") -> RobotModel:
    """Return the UR shorthand `name` ('ur3', 'ur3e', 'ur5', 'ur10') from its DH table; any
    robot, a URDF too, is loaded by kinematics.load_robot (loading.py).

    `prefix` is prepended to the joint names, as the UR ROS 2 driver's tf_prefix does.
    """
    key = str(name).strip().lower()
    if key not in _UR_TABLE:
        raise ValueError(f"unknown robot {name!r}; known robots: {', '.join(ROBOT_NAMES)}, "
                         "or a URDF file (FILE.urdf[:base_link]:tip_link)")
    (d1, a2, a3, d4, d5, d6), radius, masses = _UR_TABLE[key]
    two_pi = np.full(6, 2 * np.pi)
    d = np.array([d1, 0.0, 0.0, d4, d5, d6])
    a = np.array([0.0, a2, a3, 0.0, 0.0, 0.0])
    alpha = np.array(_UR_ALPHA)
    origins = np.array([np.eye(4)] + [dh_constant(*row) for row in zip(d, a, alpha)])
    return RobotModel(
        name=key,
        origins=origins,
        d=d, a=a, alpha=alpha, source=key,
        joint_names=tuple(prefix + n for n in UR_JOINT_NAMES),
        lower=-two_pi,
        upper=two_pi.copy(),
        max_speed=np.array(_UR_MAX_SPEED[key]),
        link_radius=radius,
        link_masses=masses,
    )
