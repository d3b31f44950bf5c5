"""One loop's readings with their covariances, and the default noise of the instruments."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..model.error_model import measurement_kind

# The groups of readings whose variance factors the estimator can estimate (variance.py).
GROUPS = ("joints", "positions", "rotations")

DEFAULT_SIGMA_JOINT = 2e-5      # rad: a UR encoder's effective noise at rest
DEFAULT_SIGMA_POSITION = 5e-5   # m: a calibrated low-cost stereo rig near 1 m
DEFAULT_SIGMA_ROTATION = 1e-4   # rad


# Joint and room temperatures outside this (degC) are not temperatures: a unit or a typo.
TEMPERATURE_RANGE_C = (-50.0, 150.0)


@dataclass(frozen=True)
class Measurements:
    """One loop's readings with their covariances.

    joints: (N, n) rad; measured: (N, 4, 4) camera_from_target or (N, 3) points (m);
    joint_covariance: (N, 6, 6) rad^2; measurement_covariance: (N, m, m) in the order
    (x, y, z, rx, ry, rz), camera frame (m^2, rad^2); stamps: (N,) s.

    systematic: (k, N, m) errors every reading shares (e.g. the rig calibration's): k
    independent modes at 1 sd, each moving all readings at once (same units and order as
    measurement_covariance). The fit does not weight by them (they do not average out); its
    result states the parameters' share of them (EstimationResult.systematic_covariance).

    temperatures: (N, n) degC, the joints' temperatures the controller reported at each pose;
    ambient: (N,) degC, the room's (either None when not recorded): the loop's conditions.
    """

    joints: np.ndarray
    measured: np.ndarray
    joint_covariance: np.ndarray
    measurement_covariance: np.ndarray
    stamps: np.ndarray | None = None
    systematic: np.ndarray | None = None
    temperatures: np.ndarray | None = None
    ambient: np.ndarray | None = None

    def __post_init__(self):
        kind = measurement_kind(self.measured)
        n, m = len(self.joints), (6 if kind == "pose" else 3)
        if np.ndim(self.joints) != 2 or len(self.measured) != n:
            raise ValueError(f"need (N, n_joints) joints and N measurements, got "
                             f"{np.shape(self.joints)} and {np.shape(self.measured)}")
        nj = np.shape(self.joints)[1]
        for name, cov, size in (("joint_covariance", self.joint_covariance, nj),
                                ("measurement_covariance", self.measurement_covariance, m)):
            if np.shape(cov) != (n, size, size):
                raise ValueError(f"{name} must have shape ({n}, {size}, {size}), "
                                 f"got {np.shape(cov)}")
            if not np.all(np.linalg.eigvalsh(0.5 * (cov + np.swapaxes(cov, 1, 2))) > 0):
                raise ValueError(f"{name} must be positive definite for every pose")
        if self.systematic is not None and (np.ndim(self.systematic) != 3 or np.shape(
                self.systematic)[1:] != (n, m) or not np.all(np.isfinite(self.systematic))):
            raise ValueError(f"systematic must be finite modes of shape (k, {n}, {m}), got "
                             f"{np.shape(self.systematic)}")
        for name, shape in (("temperatures", (n, nj)), ("ambient", (n,))):
            value = getattr(self, name)
            if value is None:
                continue
            value = np.asarray(value, dtype=float)
            if value.shape != shape or not np.all(np.isfinite(value)):
                raise ValueError(f"{name} must be finite degC of shape {shape}, got "
                                 f"{np.shape(value)}")
            lo, hi = TEMPERATURE_RANGE_C
            if np.any(value < lo) or np.any(value > hi):
                raise ValueError(f"{name} must be degC ({lo:g}..{hi:g}), got {value.min():g}.."
                                 f"{value.max():g}")
            object.__setattr__(self, name, value)

    @property
    def kind(self) -> str:
        return measurement_kind(self.measured)

    @property
    def size(self) -> int:
        """Rows of one pose's residual: 6 for poses, 3 for points."""
        return 6 if self.kind == "pose" else 3

    def __len__(self) -> int:
        return len(self.joints)

    @classmethod
    def isotropic(cls, joints, measured, *, sigma_joint: float, sigma_position: float,
                  sigma_rotation: float | None = None, stamps=None) -> "Measurements":
        """Return measurements with diagonal covariances from standard deviations (rad, m)."""
        joints = np.asarray(joints, dtype=float)
        measured = np.asarray(measured, dtype=float)
        n = len(joints)
        diag = [sigma_position] * 3
        if measurement_kind(measured) == "pose":
            if sigma_rotation is None:
                raise ValueError("6-D poses need sigma_rotation")
            diag += [sigma_rotation] * 3
        joint_cov = np.eye(joints.shape[-1]) * sigma_joint ** 2
        return cls(joints, measured, np.tile(joint_cov, (n, 1, 1)),
                   np.tile(np.diag(np.square(diag)), (n, 1, 1)), stamps)

    def scaled(self, factors: dict[str, float]) -> "Measurements":
        """Return the readings with each group's standard deviations times factors[group]."""
        f_q = factors.get("joints", 1.0)
        d = np.array([factors.get("positions", 1.0)] * 3 + [factors.get("rotations", 1.0)] * 3)
        d = d[:self.size]
        return replace(self, joint_covariance=self.joint_covariance * f_q ** 2,
                       measurement_covariance=self.measurement_covariance * np.outer(d, d))

    def subset(self, mask) -> "Measurements":
        def rows(value):
            return None if value is None else value[mask]

        return Measurements(self.joints[mask], self.measured[mask], self.joint_covariance[mask],
                            self.measurement_covariance[mask], rows(self.stamps),
                            None if self.systematic is None else self.systematic[:, mask],
                            rows(self.temperatures), rows(self.ambient))


def group_slices(m: int, n_joints: int = 6) -> dict[str, slice]:
    """Where each group's readings sit in a pose's readings (the joints, then the measurement)."""
    out = {"joints": slice(0, n_joints), "positions": slice(n_joints, n_joints + 3)}
    if m == 6:
        out["rotations"] = slice(n_joints + 3, n_joints + 6)
    return out
