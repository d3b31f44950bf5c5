"""Inverse kinematics: analytic for UR-type arms (standard DH, three parallel middle axes),
numerical (damped Newton from several seeds) for every other arm; `inverse_many` picks.

Numerical: seeds are the reference posture (the middle of the limits unless given) and a fixed
scrambled Sobol set over the limits; each seed is iterated with damped least squares to 1e-10 m
and rad and kept when reached, inside the limits (after whole turns), and not a root already
found (within 1e-6 rad). Redundancy rule (7 joints): of each root's self-motion, the
configuration nearest the reference posture, reached by the null-space gradient of
|wrap(q - reference)|^2 while the pose is held (its gain halved for a root whose distance grew:
a full step can cycle); so a redundant arm's solution is reproducible.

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

from .forward import joint_transforms, forward, jacobian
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


NUMERIC_SEEDS = 12
_NUMERIC_REACHED = 1e-10          # m and rad: a numerical root reaches its pose
_NUMERIC_SAME = 1e-6


def numeric_seeds(robot: RobotModel, reference=None, n: int = NUMERIC_SEEDS) -> np.ndarray:
    """Return the seeds (n, n_joints) of the numerical inverse: the reference posture first (the
    middle of the limits, wrapped into one turn, unless given), then a fixed Sobol set."""
    from scipy.stats import qmc

    lo, hi = np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi)
    ref = 0.5 * (lo + hi) if reference is None else np.asarray(reference, dtype=float)
    unit = qmc.Sobol(robot.n_joints, scramble=True, seed=12345).random_base2(
        int(np.ceil(np.log2(max(n, 2)))))[: n - 1]
    return np.vstack([ref, lo + unit * (hi - lo)])


def _null_space_pull(robot: RobotModel, target, q, reference, steps: int = 200):
    """Move q (M, n) along its self-motion towards `reference` ((n,) or one per row (M, n)),
    holding the pose: the redundancy rule (the projected gradient of |wrap(q - reference)|^2,
    the pose kept by its Newton step, a root's gain halved whenever its distance grew). Returns
    the moved q."""
    reference = np.broadcast_to(np.asarray(reference, dtype=float), q.shape)
    gain = np.full(len(q), 0.5)
    last = np.full(len(q), np.inf)
    active = np.ones(len(q), dtype=bool)
    for _ in range(steps):
        a = np.nonzero(active)[0]
        if not a.size:
            break
        jac = jacobian(robot, q[a])                                 # (M, 6, n)
        jt = np.swapaxes(jac, 1, 2)
        jjt = jac @ jt + 1e-12 * np.eye(6)
        pull = wrap_to_pi(reference[a] - q[a])[..., None]  # nearest in angle, whole turns aside
        null = (pull - jt @ np.linalg.solve(jjt, jac @ pull))[..., 0]
        distance = np.sum(pull[..., 0] ** 2, axis=1)
        grew = distance > last[a]
        gain[a[grew]] *= 0.5
        last[a] = distance
        gap = pose_gap(target[a], forward(robot, q[a]))[..., None]
        step = (jt @ np.linalg.solve(jjt, gap))[..., 0] + gain[a, None] * null
        step *= np.minimum(1.0, 0.1 / np.maximum(np.abs(step).max(axis=1), 1e-300))[:, None]
        q[a] += step
        active[a] = (np.abs(null).max(axis=1) > 1e-9) & (gain[a] > 1e-6)
    return q


def newton(robot: RobotModel, target, q, max_iterations: int = 60):
    """Return (q (M, n), the pose gap's largest entry (M,)): damped least squares from q (M, n)
    towards base_from_flange targets (M, 4, 4), each until 1e-10 m and rad or stuck."""
    q = np.array(q, dtype=float)
    damping = np.full(len(q), 1e-3)
    gap = pose_gap(target, forward(robot, q))
    err = np.abs(gap).max(axis=1)
    active = np.ones(len(q), dtype=bool)
    for _ in range(max_iterations):
        active &= err >= _NUMERIC_REACHED
        if not active.any():
            break
        a = np.nonzero(active)[0]
        jac = jacobian(robot, q[a])
        jjt = jac @ np.swapaxes(jac, 1, 2) + (damping[a] ** 2)[:, None, None] * np.eye(6)
        step = (np.swapaxes(jac, 1, 2) @ np.linalg.solve(jjt, gap[a][..., None]))[..., 0]
        step *= np.minimum(1.0, 0.5 / np.maximum(np.abs(step).max(axis=1), 1e-300))[:, None]
        trial = q[a] + step
        trial_gap = pose_gap(target[a], forward(robot, trial))
        trial_err = np.abs(trial_gap).max(axis=1)
        better = trial_err < err[a]
        take = a[better]
        q[take], gap[take], err[take] = trial[better], trial_gap[better], trial_err[better]
        damping[take] = np.maximum(damping[take] * 0.3, 1e-9)
        damping[a[~better]] *= 10.0
        active[a[~better & (damping[a] > 1e3)]] = False      # stuck: out of reach
    return q, err


def inverse_numeric(robot: RobotModel, poses, *, reference=None, n_seeds: int = NUMERIC_SEEDS,
                    max_iterations: int = 60):
    """Return (joints (N, S, n) rad, valid (N, S)) for base_from_flange poses (N, 4, 4): the
    distinct roots reached from S seeds (see the module's rule), inside the joint limits, the
    rest NaN and invalid. `reference`: one posture (n,) or one per pose (N, n): each pose's
    first seed and, for a redundant arm, the posture its roots are pulled towards."""
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses must have shape (N, 4, 4), got {poses.shape}")
    n, nj = len(poses), robot.n_joints
    refs = None if reference is None else np.asarray(reference, dtype=float)
    per_pose = refs is not None and refs.ndim == 2
    if per_pose and refs.shape != (n, nj):
        raise ValueError(f"reference: one posture ({nj},) or one per pose ({n}, {nj}), got "
                         f"{refs.shape}")
    seeds = numeric_seeds(robot, refs[0] if per_pose and n else refs, n_seeds)
    s = len(seeds)
    q = np.broadcast_to(seeds, (n, s, nj)).copy()
    if per_pose:
        q[:, 0] = refs
    first = q[:, 0].copy()
    q = q.reshape(-1, nj)
    target = np.repeat(poses, s, axis=0)
    q, err = newton(robot, target, q, max_iterations)
    reached = err < _NUMERIC_REACHED
    if nj > 6 and reached.any():
        ref = np.repeat(first, s, axis=0)                # each pose's own reference
        r = np.nonzero(reached)[0]
        moved = _null_space_pull(robot, target[r], q[r].copy(), ref[r])
        moved, gap = newton(robot, target[r], moved, 20)     # the last pull step's pose error
        still = gap < _NUMERIC_REACHED
        q[r[still]] = moved[still]
    q = wrap_to_pi(q)
    for _ in range(2):                       # whole turns into the limits where they allow
        q = np.where(q > robot.upper, q - 2 * np.pi, q)
        q = np.where(q < robot.lower, q + 2 * np.pi, q)
    valid = reached & robot.within_limits(q, LIMIT_SLACK)
    joints = q.reshape(n, s, nj)
    valid = valid.reshape(n, s)
    for k in range(1, s):                    # a root found from an earlier seed is not repeated
        same = np.zeros(n, dtype=bool)
        for m in range(k):
            same |= valid[:, m] & (np.abs(wrap_to_pi(joints[:, k] - joints[:, m])).max(axis=1)
                                   < _NUMERIC_SAME)
        valid[:, k] &= ~same
    joints[~valid] = np.nan
    return joints, valid


def inverse_many(robot: RobotModel, poses, q6_reference=0.0, *, reach_slack: float = 1e-10,
                 reference=None, n_seeds: int = NUMERIC_SEEDS):
    """Return the inverse's branches for many base_from_flange poses (N, 4, 4): for a UR-type
    arm the 8 analytic branches, else the numerical roots (`inverse_numeric`, from the
    `reference` posture and n_seeds fixed seeds; q6_reference and reach_slack are the analytic
    one's)."""
    if not robot.is_ur:
        return inverse_numeric(robot, poses, reference=reference, n_seeds=n_seeds)
    return inverse_analytic(robot, poses, q6_reference, reach_slack=reach_slack)


def inverse_analytic(robot: RobotModel, poses, q6_reference=0.0, *,
                     reach_slack: float = 1e-10):
    """Return the 8 analytic branches of a UR-type arm for many base_from_flange poses.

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
    a_all = joint_transforms(robot, q_partial)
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
    if not robot.is_ur:              # numerical roots carry no branch signs (0)
        roots, valid = inverse_numeric(robot, pose[None])
        rows = [combo for root in roots[0][valid[0]]
                for combo in itertools.product(*_representations(robot, root))]
        zeros = np.zeros(len(rows))
        return IKSolutions(np.array(rows).reshape(-1, robot.n_joints), zeros, zeros, zeros)
    # Seeds with a generous reach test, then a Newton polish: near a singularity the closed form
    # loses digits (q4 - q6 to eps / sin q5, q3 to sqrt(eps)) that a step or two restores.
    seeds, valid = inverse_analytic(robot, pose[None], q6_reference, reach_slack=1e-3)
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
