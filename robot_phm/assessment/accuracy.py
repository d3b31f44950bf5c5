"""Pose deviation between commanded and attained poses, and its summary statistics.

What no loop can see. The camera and the target are unknown, so a loop measures the arm only up
to a turn of its base about joint 1's axis with a lift along it (they look like a moved camera)
and a constant flange-side transform (it looks like a moved target mount). A tool and base
calibration absorbs both in any cell. So every figure over the volume is of the deviation that
remains after the best alignment of those 8 directions (`align_deviation`): the same function
for an identified model and for a truth, whatever convention fixed those directions in either.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..kinematics.se3 import hat, rotation_angle

_Z = np.array([0.0, 0.0, 1.0])

EXCLUDED = ("a turn of the base about joint 1's axis, a lift along it and a constant flange "
            "transform: no loop with an unknown camera and target sees them, and a base and tool "
            "calibration absorbs them in any cell")
# What the figures mean, for the report and the README: two sentences a plant engineer reads.
ACCURACY_MEANING = (
    "The accuracy figures are the TCP error the arm has after a base and tool calibration: a "
    "turn of the base about joint 1's axis, a lift along it and a constant tool transform are "
    "aligned away first, since no loop with an unknown camera and target can see them and any "
    "cell's base and tool calibration absorbs them. What remains is the error the joints cause "
    "over the working volume, which no base or tool calibration removes; each figure is "
    "corrected for its bias and given with its 95 % interval.")


def pose_deviation(commanded, attained) -> tuple[np.ndarray, np.ndarray]:
    """Return position errors (N, 3) m in the base frame and orientation errors (N,) rad.

    commanded, attained: (N, 4, 4) base_from_tcp poses. Position error = attained - commanded;
    orientation error = angle of commanded^-1 attained.
    """
    commanded, attained = np.asarray(commanded), np.asarray(attained)
    position = attained[:, :3, 3] - commanded[:, :3, 3]
    rel = np.swapaxes(commanded[:, :3, :3], 1, 2) @ attained[:, :3, :3]
    return position, rotation_angle(rel)


@dataclass(frozen=True)
class Alignment:
    """The best alignment of what no loop can see, and the deviation that remains.

    base_turn_rad, base_lift_m: Rz(turn) Tz(lift) applied to the attained poses in joint 1's
    frame (about and along its axis); flange: the constant flange-side transform (4, 4)
    applied on their right. position (N, 3) m and orientation (N,) rad: the aligned deviation.
    basis (3N, 5): d(aligned positions) / d(turn, lift, flange shift) at the solution, to align
    small changes of the attained positions to first order (`project`).
    """

    base_turn_rad: float
    base_lift_m: float
    flange: np.ndarray
    position: np.ndarray
    orientation: np.ndarray
    basis: np.ndarray

    def project(self, change: np.ndarray) -> np.ndarray:
        """Return position changes (..., N, 3) with their best alignment taken out (linear)."""
        flat = change.reshape(change.shape[:-2] + (-1,))
        coef = np.linalg.lstsq(self.basis, np.moveaxis(flat, -1, 0), rcond=None)[0]
        return (flat - np.moveaxis(self.basis @ coef, 0, -1)).reshape(change.shape)

    def summary(self) -> dict:
        """Return the excluded part as information (not accuracy): the alignment's size."""
        rotation = self.flange[:3, :3]
        return {"base_turn_rad": self.base_turn_rad, "base_lift_m": self.base_lift_m,
                "flange_shift_m": self.flange[:3, 3].tolist(),
                "flange_turn_rad": float(rotation_angle(rotation[None])[0])}


def _rz(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _aligned_positions(x, a, r_a, target):
    """Return aligned positions' deviation (N, 3) and its Jacobian (N, 3, 5) at x = (turn,
    lift, flange shift)."""
    rz = _rz(x[0])
    turned = (a + r_a @ x[2:]) @ rz.T                   # flange positions turned, not lifted
    jac = np.empty((len(a), 3, 5))
    jac[:, :, 0] = turned @ hat(_Z).T                   # d/d turn: z x p
    jac[:, :, 1] = _Z
    jac[:, :, 2:] = rz @ r_a
    return turned + x[1] * _Z - target, jac


def align_deviation(commanded, attained, *, axis_frame=None,
                    iterations: int = 20) -> Alignment:
    """Return the deviation of attained from commanded poses (N, 4, 4) after the best alignment
    of a base turn about and lift along joint 1's axis and a constant flange-side transform.

    axis_frame: joint 1's frame in the base (4, 4; its z the axis: RobotModel.origins[0]), by
    default the base frame itself (a UR's or any DH arm's). Positions decide the turn, the lift
    and the flange shift (least squares, Gauss-Newton to machine precision: linear but for the
    turn); with them the flange rotation is the rotation that best aligns the orientations
    (chordal mean, closed form). Two attained sets that differ only by such a base and flange
    transform give the same aligned deviation, whatever frame the base is given in.
    """
    commanded, attained = np.asarray(commanded, float), np.asarray(attained, float)
    if axis_frame is not None:                 # aligned in joint 1's frame, reported in the base
        frame = np.asarray(axis_frame, float)
        inverse = np.linalg.inv(frame)
        local = align_deviation(inverse @ commanded, inverse @ attained, iterations=iterations)
        rot = frame[:3, :3]
        basis = (rot @ local.basis.reshape(len(commanded), 3, 5)).reshape(-1, 5)
        return replace(local, position=local.position @ rot.T, basis=basis)
    target, a, r_a = commanded[:, :3, 3], attained[:, :3, 3], attained[:, :3, :3]
    x = np.zeros(5)
    for _ in range(iterations):
        residual, jac = _aligned_positions(x, a, r_a, target)
        step = np.linalg.lstsq(jac.reshape(-1, 5), -residual.reshape(-1), rcond=None)[0]
        x += step
        if np.max(np.abs(step)) < 1e-15:
            break
    position, jac = _aligned_positions(x, a, r_a, target)
    turned = _rz(x[0]) @ r_a                            # (N, 3, 3)
    # max sum tr(C_i' T_i R) over rotations R: R = U V' from the SVD of sum T_i' C_i.
    u, _, vt = np.linalg.svd(np.einsum("nji,njk->ik", turned, commanded[:, :3, :3]))
    r_f = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    rel = np.swapaxes(commanded[:, :3, :3], 1, 2) @ turned @ r_f
    flange = np.eye(4)
    flange[:3, :3], flange[:3, 3] = r_f, x[2:]
    return Alignment(float(x[0]), float(x[1]), flange, position, rotation_angle(rel),
                     jac.reshape(-1, 5))


def mean_tcp_change(before, after, q) -> float:
    """Return the mean flange position change (m) from model `before` to `after` over joints q
    (N, n), base and tool aligned as the figures are (what no loop sees is no change)."""
    dev = align_deviation(before.base_from_flange(q), after.base_from_flange(q),
                          axis_frame=before.robot.origins[0])
    return float(np.linalg.norm(dev.position, axis=1).mean())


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


def accuracy_text(figure: dict, *, digits: int = 3) -> str:
    """Return "mean 0.201 mm (95 % 0.197-0.205), std ..., max ..." for a position figure (m)."""
    def one(stat: str) -> str:
        text = f"{stat} {figure[stat] * 1e3:.{digits}f}"
        interval = figure.get(f"{stat}_interval")
        if interval:
            text += f" (95 % {interval[0] * 1e3:.{digits}f}-{interval[1] * 1e3:.{digits}f})"
        return text
    return ", ".join(one(stat) for stat in ("mean", "std", "max")) + " mm"


def covers(figure: dict, value: float, stat: str = "mean") -> str:
    """Return whether `value` (m) lies in figure's 95 % interval of `stat`, as words."""
    interval = figure.get(f"{stat}_interval")
    if not interval:
        return "no interval"
    inside = interval[0] <= value <= interval[1]
    return f"{'inside' if inside else 'OUTSIDE'} the identified 95 % interval"
