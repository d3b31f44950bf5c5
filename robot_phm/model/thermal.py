"""What temperature does to the chain, in the error model's terms (a first-order model).

Two effects per joint j, each linear in a temperature change (ISO 9283's thermal drift):
- the link after joint j (origins[j]: to joint j+1, for the last joint to the flange) grows
  by expansion_j (1/K) times its temperature change: its translation t_j becomes
  t_j (1 + expansion_j dT_link);
- joint j's zero turns by zero_offset_j (rad/K) times joint j's temperature change.

Both are constant in the joint angle, so they are T0 terms of E_j (which sits after A_j = Rz(q_j)
origins[j]): Rz(q + d) O' = Rz(q) O (O^-1 Rz(d) O'), to first order the twist
    [R_j' t_j, 0] expansion_j dT_link_j  +  Ad(O^-1) [0, 0, 0, 0, 0, 1] zero_offset_j dT_j.

Assumed, not measured: a link's temperature is the mean of the joints at its two ends (the last
link: the last joint's). A controller reports its joints' temperatures, not its links'. The
base's own growth (origins[0]) moves the whole arm as a camera move does; the rig absorbs it.

theta = [expansion_1..n (1/K), zero_offset_1..n (rad/K)], 2n values: the thermal sensitivity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..kinematics.robots import RobotModel
from ..kinematics.se3 import adjoint, invert
from .layout import ParameterLayout

REFERENCE_C = 20.0              # ISO 1's reference temperature, degC
ALUMINIUM_EXPANSION = 23e-6     # 1/K: the links of a UR (aluminium alloys 21-24e-6)
EXPANSION_SIGMA = 1.5e-6        # 1/K: the prior's spread, the range of aluminium alloys
ZERO_OFFSET_SIGMA = 2e-6        # rad/K: the prior's spread of a joint's zero per kelvin


def link_temperatures(joint_temperatures) -> np.ndarray:
    """Return each link's temperature (..., n) from the joints' (..., n): the mean of the
    joints at its two ends, the last link the last joint's (see module)."""
    t = np.asarray(joint_temperatures, dtype=float)
    out = t.copy()
    out[..., :-1] = 0.5 * (t[..., :-1] + t[..., 1:])
    return out


def _unit_twists(robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """Return E_j's twist per unit expansion and per unit zero turn, each (n, 6)."""
    origins = robot.origins[1:]
    grow = np.zeros((robot.n_joints, 6))
    grow[:, :3] = np.einsum("jba,jb->ja", origins[:, :3, :3], origins[:, :3, 3])
    turn = adjoint(invert(origins))[..., 5]
    return grow, turn


def thermal_jacobian(robot: RobotModel, layout: ParameterLayout, change) -> np.ndarray:
    """Return d(parameters)/d(theta), (P, 2n): the flat parameter increment per unit of each
    sensitivity for a change of the joints' temperatures `change` (n,) K."""
    change = np.asarray(change, dtype=float).reshape(-1)
    n = robot.n_joints
    if change.shape != (n,):
        raise ValueError(f"thermal_jacobian needs {n} joint temperature changes, got "
                         f"{change.shape}")
    grow, turn = _unit_twists(robot)
    links = link_temperatures(change)
    out = np.zeros((layout.n_parameters, 2 * n))
    for j in range(n):
        rows = [layout.coefficient_index(j, m, 0) for m in range(6)]
        out[rows, j] = grow[j] * links[j]
        out[rows, n + j] = turn[j] * change[j]
    return out


def thermal_increment(robot: RobotModel, layout: ParameterLayout, theta, change) -> np.ndarray:
    """Return the coefficient increment (n, 6, K+1) of sensitivities theta (2n,) for a change of
    the joints' temperatures (n,) K: thermal_jacobian(change) @ theta, without the matrix (the
    simulated cell asks it for every true pose)."""
    change = np.asarray(change, dtype=float).reshape(-1)
    theta = np.asarray(theta, dtype=float)
    n = robot.n_joints
    grow, turn = _unit_twists(robot)
    out = np.zeros(layout.coefficient_shape)
    out[:, :, 0] = (grow * (link_temperatures(change) * theta[:n])[:, None]
                    + turn * (change * theta[n:])[:, None])
    return out


@dataclass(frozen=True)
class ThermalSensitivity:
    """theta (2n,) and its covariance (2n, 2n); see the module for theta's order."""

    theta: np.ndarray
    covariance: np.ndarray

    @classmethod
    def prior(cls, n_joints: int, expansion: float = ALUMINIUM_EXPANSION,
              expansion_sigma: float = EXPANSION_SIGMA,
              zero_offset_sigma: float = ZERO_OFFSET_SIGMA) -> "ThermalSensitivity":
        """Return what the material says before any loop: every link aluminium, no zero turn."""
        theta = np.r_[np.full(n_joints, expansion), np.zeros(n_joints)]
        sd = np.r_[np.full(n_joints, expansion_sigma), np.full(n_joints, zero_offset_sigma)]
        return cls(theta, np.diag(sd ** 2))

    @property
    def n_joints(self) -> int:
        return len(self.theta) // 2

    @property
    def expansion(self) -> np.ndarray:
        return self.theta[:self.n_joints]

    @property
    def zero_offset(self) -> np.ndarray:
        return self.theta[self.n_joints:]

    def to_dict(self) -> dict:
        sd = np.sqrt(np.diag(self.covariance))
        n = self.n_joints
        return {"expansion_per_k": self.expansion.tolist(),
                "expansion_sigma_per_k": sd[:n].tolist(),
                "zero_offset_rad_per_k": self.zero_offset.tolist(),
                "zero_offset_sigma_rad_per_k": sd[n:].tolist(),
                "covariance": self.covariance.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> "ThermalSensitivity":
        theta = np.r_[np.asarray(data["expansion_per_k"], float),
                      np.asarray(data["zero_offset_rad_per_k"], float)]
        cov = np.asarray(data["covariance"], float)
        if cov.shape != (len(theta), len(theta)):
            raise ValueError(f"thermal covariance must be {len(theta)} x {len(theta)}, got "
                             f"{cov.shape}")
        return cls(theta, cov)
