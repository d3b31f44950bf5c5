"""Parameter layout of the joint-error model: names, flat vector <-> structured arrays.

The flat parameter vector p (P,) = [joint_error_coefficients (n * 6 * (K+1)), camera_from_base
increment (6), flange_from_target increment (6), and with `compliance` one joint compliance per
joint (n, rad/Nm: the link deflects by compliance x the gravity torque at the joint)].
Coefficients are ordered joint-major, then component (dx, dy, dz, ex, ey, ez), then Chebyshev
order k. The two transform increments are twists
(x, y, z, rx, ry, rz) applied on the right: camera_from_base <- camera_from_base exp(dX^), which
acts in the base frame, and flange_from_target <- flange_from_target exp(dZ^), in the target frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ERROR_COMPONENTS = ("dx", "dy", "dz", "ex", "ey", "ez")
# E_j sits after A_j, in DH frame j, whose z axis is joint j+1's axis: its dz and ez move along
# and about the NEXT joint's axis (their constants are joint j+1's axial and zero offset).
ERROR_COMPONENT_MEANING = {
    "dx": "shift along frame j's x (m)", "dy": "shift along frame j's y (m)",
    "dz": "shift along joint j+1's axis (m)", "ex": "tilt about frame j's x (rad)",
    "ey": "tilt about frame j's y (rad)", "ez": "turn about joint j+1's axis (rad)",
}
TRANSFORM_COMPONENTS = ("x", "y", "z", "rx", "ry", "rz")
TRANSFORM_NAMES = ("camera_from_base", "flange_from_target")


@dataclass(frozen=True)
class ParameterLayout:
    """Where each parameter lives in the flat vector, and the Chebyshev normalisation per joint.

    order: K, the highest Chebyshev order; joint_mid, joint_half: (n_joints,) rad, the range
    [mid - half, mid + half] over which each joint's angle is normalised to [-1, 1];
    compliance: also a stiffness term per joint (its inverse, rad/Nm) times the gravity torque.
    """

    order: int
    joint_mid: np.ndarray
    joint_half: np.ndarray
    compliance: bool = False

    def __post_init__(self):
        if int(self.order) != self.order or self.order < 0:
            raise ValueError(f"Chebyshev order must be a whole number >= 0, got {self.order!r}")
        mid = np.asarray(self.joint_mid, dtype=float).reshape(-1)
        half = np.asarray(self.joint_half, dtype=float).reshape(-1)
        if mid.shape != half.shape:
            raise ValueError("joint_mid and joint_half need one value per joint")
        if np.any(~(half > 0)):
            raise ValueError(f"each joint's normalisation half-range must be > 0 rad, got {half}")
        object.__setattr__(self, "order", int(self.order))
        object.__setattr__(self, "joint_mid", mid)
        object.__setattr__(self, "joint_half", half)

    @classmethod
    def from_range(cls, order: int, lower, upper, compliance: bool = False) -> "ParameterLayout":
        """Return a layout normalising each joint over [lower_j, upper_j] (rad)."""
        lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        return cls(order, 0.5 * (lower + upper), 0.5 * (upper - lower), compliance)

    @property
    def n_joints(self) -> int:
        return len(self.joint_mid)

    @property
    def n_terms(self) -> int:
        """Chebyshev terms per component, K + 1."""
        return self.order + 1

    @property
    def coefficient_shape(self) -> tuple[int, int, int]:
        return (self.n_joints, len(ERROR_COMPONENTS), self.n_terms)

    @property
    def n_coefficients(self) -> int:
        return int(np.prod(self.coefficient_shape))

    @property
    def n_compliances(self) -> int:
        return self.n_joints if self.compliance else 0

    @property
    def n_parameters(self) -> int:
        return self.n_coefficients + 12 + self.n_compliances

    @property
    def compliance_slice(self) -> slice:
        return slice(self.n_coefficients + 12, self.n_parameters)

    @property
    def camera_from_base_slice(self) -> slice:
        return slice(self.n_coefficients, self.n_coefficients + 6)

    @property
    def flange_from_target_slice(self) -> slice:
        return slice(self.n_coefficients + 6, self.n_coefficients + 12)

    @property
    def joint_lower(self) -> np.ndarray:
        return self.joint_mid - self.joint_half

    @property
    def joint_upper(self) -> np.ndarray:
        return self.joint_mid + self.joint_half

    def coefficient_index(self, joint: int, component: str | int, k: int) -> int:
        """Return the flat index of coefficient c[joint, component, k]; joint is 0-based."""
        m = ERROR_COMPONENTS.index(component) if isinstance(component, str) else int(component)
        return int(np.ravel_multi_index((joint, m, k), self.coefficient_shape))

    def names(self) -> list[str]:
        """Return a readable name per parameter, e.g. 'joint2.ez.T1', 'camera_from_base.rx'."""
        out = [f"joint{j + 1}.{c}.T{k}" for j in range(self.n_joints)
               for c in ERROR_COMPONENTS for k in range(self.n_terms)]
        for name in TRANSFORM_NAMES:
            out += [f"{name}.{c}" for c in TRANSFORM_COMPONENTS]
        return out + [f"joint{j + 1}.compliance" for j in range(self.n_compliances)]

    def units(self) -> list[str]:
        """Return the SI unit of each parameter ('m', 'rad' or 'rad/Nm')."""
        per_twist = ["m", "m", "m", "rad", "rad", "rad"]
        return ([u for _ in range(self.n_joints) for u in per_twist for _ in range(self.n_terms)]
                + per_twist * 2 + ["rad/Nm"] * self.n_compliances)

    def split(self, vector) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (coefficients (6, 6, K+1), camera_from_base twist (6,), flange_from_target (6,))."""
        vector = np.asarray(vector, dtype=float)
        if vector.shape != (self.n_parameters,):
            raise ValueError(f"parameter vector must have {self.n_parameters} entries, "
                             f"got shape {vector.shape}")
        return (vector[: self.n_coefficients].reshape(self.coefficient_shape),
                vector[self.camera_from_base_slice], vector[self.flange_from_target_slice])

    def compliances(self, vector) -> np.ndarray:
        """Return the compliance part (n_compliances,) of a flat vector (P,)."""
        return np.asarray(vector, dtype=float)[self.compliance_slice]

    def join(self, coefficients, camera_twist=None, target_twist=None) -> np.ndarray:
        """Return the flat vector (P,) from structured parts (missing twists are zero)."""
        coefficients = np.asarray(coefficients, dtype=float)
        if coefficients.shape != self.coefficient_shape:
            raise ValueError(f"coefficients must have shape {self.coefficient_shape}, "
                             f"got {coefficients.shape}")
        return np.concatenate([coefficients.reshape(-1),
                               np.zeros(6) if camera_twist is None else camera_twist,
                               np.zeros(6) if target_twist is None else target_twist,
                               np.zeros(self.n_compliances)])


def layout_from_data(joints: np.ndarray, order: int, margin: float = 0.01,
                     compliance: bool = False) -> ParameterLayout:
    """Return a layout normalising each joint over the range its readings span (+ margin);
    compliance: with a joint compliance term (see model.error_model)."""
    lo, hi = joints.min(axis=0), joints.max(axis=0)
    span = hi - lo
    flat = np.nonzero(span < 1e-6)[0]
    if order > 0 and flat.size:
        raise ValueError(f"joint(s) {', '.join(str(j + 1) for j in flat)} do not move in the data;"
                         f" their error functions of order {order} cannot be identified")
    span = np.maximum(span, 1e-6)
    return ParameterLayout.from_range(order, lo - margin * span, hi + margin * span, compliance)
