"""Analytic inverse kinematics of UR-type arms (standard DH, three parallel middle axes).

Branches are labelled by three signs: shoulder (+1: q1 = phi + asin(d4/r), -1: the other root),
wrist (sign of sin q5) and elbow (sign of q3). Branch index = 4*(shoulder<0) + 2*(wrist<0) +
(elbow<0), so 0..7.

Singular poses get a documented rule instead of NaN or an exception:
- wrist (|sin q5| < WRIST_SINGULAR): q4 and q6 turn about the same line; q6 takes `q6_reference`
  and q4 absorbs the rest, so the pose is still reached exactly;
- shoulder (wrist centre on the cylinder r = d4 around the base axis): both shoulder roots coincide
  and are returned once;
- elbow (arm straight, |cos q3| = 1): both elbow roots coincide and are returned once.
A pose out of reach returns no solution.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from .forward import dh_transforms, forward, jacobian
from .robots import RobotModel
from .se3 import invert, pose_gap

WRIST_SINGULAR = 1e-10
# Branch roots closer than this (rad) are one configuration.
_SAME_ROOT = 1e-7
# Below this sine (or relative cosine) a shoulder or elbow root is taken as exactly singular.
_SNAP = 1e-7
# A root on a joint limit may land a rounding error outside it (near a singularity, a few
# nrad): such a root is kept as it is, so a solution may exceed a limit by this much (rad).
LIMIT_SLACK = 1e-8
# A polished root counts as reaching the pose when its gap is below this (m and rad).
_REACHED = 1e-9


def wrap_to_pi(q: np.ndarray) -> np.ndarray:
    """Wrap angles (rad) to (-pi, pi]."""
    q = np.asarray(q, dtype=float)
    out = np.mod(q + np.pi, 2 * np.pi) - np.pi
    return np.where(out == -np.pi, np.pi, out)


@dataclass(frozen=True)
class IKSolutions:
    """Joint solutions for one pose: joints (M, 6) rad and branch signs (M,) each in {+1, -1}."""

    joints: np.ndarray
    shoulder: np.ndarray
    elbow: np.ndarray
    wrist: np.ndarray

    @property
    def branch(self) -> np.ndarray:
        """Branch index 0..7 per solution, (M,)."""
        return branch_index(self.shoulder, self.wrist, self.elbow)

    def __len__(self) -> int:
        return len(self.joints)


def branch_index(shoulder, wrist, elbow) -> np.ndarray:
    """Return the branch index 0..7 from the three signs (each +1 or -1)."""
    return (4 * (np.asarray(shoulder) < 0) + 2 * (np.asarray(wrist) < 0)
            + (np.asarray(elbow) < 0)).astype(int)


_SIGNS = np.array([[s, w, e] for s in (1, -1) for w in (1, -1) for e in (1, -1)], dtype=float)


def inverse_many(robot: RobotModel, poses, q6_reference=0.0, *, reach_slack: float = 1e-10):
    """Return the 8 analytic branches for many base_from_flange poses.

    poses: (N, 4, 4). Returns (joints (N, 8, 6) rad wrapped to (-pi, pi], valid (N, 8) bool);
    invalid branches (out of reach) hold NaN. Limits are not applied here. `q6_reference` (scalar or
    (N,)) is q6 at a wrist singularity. `reach_slack` is the relative tolerance on the reach tests
    (a pose on the workspace boundary is kept and clipped onto it).
    """
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses must have shape (N, 4, 4), got {poses.shape}")
    n = len(poses)
    d4, d6 = robot.d[3], robot.d[5]
    a2, a3 = robot.a[1], robot.a[2]
    shoulder, wrist, elbow = _SIGNS[:, 0], _SIGNS[:, 1], _SIGNS[:, 2]

    rot = poses[:, :3, :3]
    p5 = poses[:, :3, 3] - d6 * rot[:, :, 2]                     # wrist-2 centre, (N, 3)
    r2 = p5[:, 0] ** 2 + p5[:, 1] ** 2
    phi = np.arctan2(p5[:, 1], p5[:, 0])
    c_sq = r2 - d4 * d4
    reach_shoulder = c_sq >= -reach_slack * max(d4 * d4, 1e-12)
    c = np.sqrt(np.clip(c_sq, 0.0, None))
    # Near the singularity q1 moves the wrist centre only to second order: snap the two roots
    # together so that they are returned once, exactly.
    c = np.where(c < _SNAP * d4, 0.0, c)
    q1 = phi[:, None] + np.arctan2(d4, shoulder[None, :] * c[:, None])   # (N, 8)

    z1 = np.stack([np.sin(q1), -np.cos(q1), np.zeros_like(q1)], axis=-1)  # (N, 8, 3)
    w = np.einsum("nji,nbj->nbi", rot, z1)                      # z1 in the flange frame
    s5_abs = np.hypot(w[..., 0], w[..., 1])
    singular = s5_abs < WRIST_SINGULAR
    q5 = np.arctan2(wrist[None, :] * np.where(singular, 0.0, s5_abs), w[..., 2])
    q6_ref = np.broadcast_to(np.asarray(q6_reference, dtype=float), (n,))[:, None]
    q6 = np.where(singular, q6_ref,
                  np.arctan2(-wrist[None, :] * w[..., 1], wrist[None, :] * w[..., 0]))

    q_partial = np.zeros((n, 8, 6))
    q_partial[..., 0], q_partial[..., 4], q_partial[..., 5] = q1, q5, q6
    a_all = dh_transforms(robot, q_partial)
    t14 = (invert(a_all[..., 0, :, :]) @ poses[:, None] @ invert(a_all[..., 5, :, :])
           @ invert(a_all[..., 4, :, :]))
    # Frame 3's origin sits d4 below frame 4's along the shared z of frames 1..3.
    x, y = t14[..., 0, 3], t14[..., 1, 3]
    c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2 * a2 * a3)
    reach_elbow = np.abs(c3) <= 1 + reach_slack
    c3 = np.clip(c3, -1.0, 1.0)
    s3_abs = np.sqrt(1 - c3 * c3)
    # A straight (or folded) elbow: q3 is known only to sqrt(eps), but the wrist centre moves with
    # q3 to second order, so snapping it to 0 (or pi) costs nothing and merges the two roots.
    s3_abs = np.where(s3_abs < _SNAP, 0.0, s3_abs)
    q3 = elbow[None, :] * np.arctan2(s3_abs, c3)
    s3 = np.sin(q3)
    q2 = np.arctan2(y, x) - np.arctan2(a3 * s3, a2 + a3 * c3)
    q4 = np.arctan2(t14[..., 1, 0], t14[..., 0, 0]) - q2 - q3

    joints = wrap_to_pi(np.stack([q1, q2, q3, q4, q5, q6], axis=-1))
    valid = reach_shoulder[:, None] & reach_elbow
    joints[~valid] = np.nan
    return joints, valid


def _polish(robot: RobotModel, pose: np.ndarray, q: np.ndarray, steps: int = 3):
    """Return (q refined by Gauss-Newton on the pose gap, the final gap's largest entry)."""
    gap = pose_gap(pose, forward(robot, q))
    for _ in range(steps):
        if np.abs(gap).max() < 1e-15:
            break
        step = np.linalg.lstsq(jacobian(robot, q), gap, rcond=1e-6)[0]
        trial = q + step
        trial_gap = pose_gap(pose, forward(robot, trial))
        if np.abs(trial_gap).max() >= np.abs(gap).max():
            break
        q, gap = trial, trial_gap
    return q, float(np.abs(gap).max())


def _representations(robot: RobotModel, q: np.ndarray) -> list[np.ndarray]:
    """Return every q + 2 pi k within the limits, per joint."""
    options = []
    for j, angle in enumerate(q):
        cands = angle + 2 * np.pi * np.arange(-2, 3)
        ok = (cands >= robot.lower[j] - LIMIT_SLACK) & (cands <= robot.upper[j] + LIMIT_SLACK)
        options.append(cands[ok])
    return options


def inverse(robot: RobotModel, pose, q6_reference: float = 0.0) -> IKSolutions:
    """Return every joint solution within the joint limits for one base_from_flange pose (4, 4).

    Includes every +-2 pi representation the limits allow (up to 8 x 64 = 512 with +-2 pi limits);
    a root on a limit may exceed it by the rounding slack LIMIT_SLACK.
    Coinciding branches (at a shoulder or elbow singularity) are returned once. An unreachable pose
    gives an empty result.
    """
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (4, 4):
        raise ValueError(f"pose must be a 4x4 transform, got shape {pose.shape}")
    # Seeds with a generous reach test, then a Newton polish: near a singularity the closed form
    # loses digits (q4 - q6 to eps / sin q5, q3 to sqrt(eps)) that a step or two restores.
    seeds, valid = inverse_many(robot, pose[None], q6_reference, reach_slack=1e-3)
    rows, signs, kept = [], [], []
    for b in np.nonzero(valid[0])[0]:
        root, gap = _polish(robot, pose, seeds[0, b])
        root = wrap_to_pi(root)
        # At a singularity two roots differ only by rounding (about sqrt(eps) rad): keep one.
        if gap >= _REACHED or any(np.abs(wrap_to_pi(root - k)).max() < _SAME_ROOT for k in kept):
            continue
        kept.append(root)
        for combo in itertools.product(*_representations(robot, root)):
            rows.append(combo)
            signs.append(_SIGNS[b])
    if not rows:
        empty = np.zeros((0,))
        return IKSolutions(np.zeros((0, robot.n_joints)), empty, empty, empty)
    signs = np.array(signs)
    return IKSolutions(np.array(rows), signs[:, 0], signs[:, 2], signs[:, 1])
