"""Compensation: the joint commands that make the identified arm reach what was asked of it.

A target is a flange pose in the base frame (what the nominal arm would reach at its nominal
inverse kinematics), or the joints the nominal arm would be commanded to. The identified arm's
forward kinematics (the model without camera and target) is inverted from the nominal solution
by Newton steps with the nominal geometric Jacobian (the errors are small against the arm), to a
stated tolerance. The base frame is the one the model's gauge fixes: what no loop can see (a
turn about joint 1, the base height, the last joint's constants) is not compensated, as it is
not in the accuracy figures.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..kinematics.forward import forward, jacobian
from ..kinematics.inverse import inverse_many
from ..kinematics.se3 import pose_gap
from ..model.error_model import JointErrorModel

TOLERANCE_M = 1e-9
TOLERANCE_RAD = 1e-9
DAMPING = 1e-7            # m or rad: below every step that matters away from a singularity
MAX_STEP_RAD = 0.1
NOMINAL_STEPS = 4


def arm_model(model: JointErrorModel) -> JointErrorModel:
    """Return the identified arm alone: no camera, no target (its compliance kept)."""
    return replace(model, camera_from_base=np.eye(4), flange_from_target=np.eye(4))


def constant_part(model: JointErrorModel) -> JointErrorModel:
    """Return the model with its angle-dependent terms set to zero: each joint's error is its
    Chebyshev T0 coefficient alone, a constant transform after the joint (what a kinematics
    file such as ur_description's can hold)."""
    c = np.zeros_like(model.joint_error_coefficients)
    c[..., 0] = model.joint_error_coefficients[..., 0]
    return replace(model, joint_error_coefficients=c)


@dataclass(frozen=True)
class Compensation:
    """Per target: the command, the nominal one, what the model predicts is left, and why not."""

    joints: np.ndarray                 # (N, 6) rad; NaN where the target cannot be reached
    nominal: np.ndarray                # (N, 6) rad, the nominal arm's joints for the target
    residual_position_m: np.ndarray    # (N,) the model's attained flange vs the target
    residual_rotation_rad: np.ndarray  # (N,)
    uncertainty_m: np.ndarray          # (N,) the model's 1-sd flange position uncertainty (3-D)
    in_range: np.ndarray               # (N,) bool: the command inside the fitted joint ranges
    status: list[str]                  # "ok" or what is wrong with the row

    @property
    def ok(self) -> np.ndarray:
        return np.array([s == "ok" for s in self.status])


def nominal_solutions(model: JointErrorModel, targets: np.ndarray,
                      near=None) -> tuple[np.ndarray, list]:
    """Return the nominal IK branch per target (N, n) and why not where there is none: inside
    the fitted ranges where one is, nearest to `near` (joints (n,) or (N, n), e.g. the arm's
    home; default the ranges' middle), each joint shifted by 2 pi towards it."""
    layout = model.layout
    n = model.robot.n_joints
    mid, half = layout.joint_mid, layout.joint_half
    centre = mid if near is None else np.asarray(near, dtype=float).reshape(-1, 1, n)
    # A numerical inverse starts from (and resolves redundancy towards) the same posture: each
    # target's own when `near` gives one per target.
    references = np.reshape(centre, (-1, n))
    branches, valid = inverse_many(model.robot, targets, reference=(
        references if len(references) == len(targets) > 1 else references[0]))
    shifted = branches - 2 * np.pi * np.round((branches - centre) / (2 * np.pi))
    inside = np.all((shifted >= layout.joint_lower - 1e-9)
                    & (shifted <= layout.joint_upper + 1e-9), axis=-1) & valid
    cost = np.where(inside, 0.0, 1e6) + np.nansum(((shifted - centre) / half) ** 2, axis=-1)
    cost = np.where(valid, cost, np.inf)
    best = np.argmin(cost, axis=1)
    out = shifted[np.arange(len(targets)), best]
    why = []
    for i in range(len(targets)):
        if not valid[i].any():
            why.append("unreachable: no inverse kinematics solution for this pose")
            out[i] = np.nan
        else:
            why.append("ok")
    return out, why


def solve_joints(model: JointErrorModel, targets: np.ndarray, start: np.ndarray, *,
                 tolerance_m: float = TOLERANCE_M, tolerance_rad: float = TOLERANCE_RAD,
                 iterations: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Return joints (N, 6) at which `model`'s arm reaches targets (N, 4, 4) base_from_flange,
    from `start` (N, 6), and the gap left (N, 6) (position m, rotation rad).

    Newton steps, damped (least squares with DAMPING) and at most MAX_STEP_RAD per joint, so
    that a pose near a singularity (a straight elbow, the wrist's q5 near 0) does not jump to
    another branch: with the nominal geometric Jacobian for NOMINAL_STEPS steps, then, for the
    targets still open (near a singularity the nominal Jacobian is too far from the identified
    arm's), with the model's own (central differences).
    """
    arm = arm_model(model)
    q = np.array(start, dtype=float)
    gaps = np.full((len(q), 6), np.nan)
    open_ = np.nonzero(np.all(np.isfinite(q), axis=1))[0]
    for step in range(iterations + 1):
        gaps[open_] = pose_gap(targets[open_], arm.base_from_flange(q[open_]))
        left = (np.abs(gaps[open_, :3]).max(axis=1) > tolerance_m) | (
            np.abs(gaps[open_, 3:]).max(axis=1) > tolerance_rad)
        open_ = open_[left]
        if not len(open_) or step == iterations:     # the gaps stay those of the q returned
            break
        jac = (jacobian(model.robot, q[open_]) if step < NOMINAL_STEPS
               else _model_jacobian(arm, q[open_]))
        jjt = jac @ np.swapaxes(jac, 1, 2) + DAMPING ** 2 * np.eye(6)
        dq = np.einsum("nji,nj->ni", jac, np.linalg.solve(jjt, gaps[open_][..., None])[..., 0])
        biggest = np.abs(dq).max(axis=1, keepdims=True)
        q[open_] += dq * np.minimum(1.0, MAX_STEP_RAD / np.maximum(biggest, 1e-300))
    return q, gaps


def _model_jacobian(arm: JointErrorModel, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Return d attained flange / d q (N, 6, 6) of the identified arm, in pose_gap's convention
    (position, rotation vector, base frame), by central differences."""
    out = np.empty((len(q), 6, q.shape[1]))
    for k in range(q.shape[1]):
        step = np.zeros(q.shape[1])
        step[k] = h
        out[:, :, k] = pose_gap(arm.base_from_flange(q + step),
                                arm.base_from_flange(q - step)) / (2 * h)
    return out


def compensate(model: JointErrorModel, targets, *, nominal=None, near=None, covariance=None,
               tolerance_m: float = TOLERANCE_M, tolerance_rad: float = TOLERANCE_RAD,
               allow_extrapolation: bool = False) -> Compensation:
    """Return the commands for targets (N, 4, 4) base_from_flange.

    nominal: (N, 6) the nominal arm's joints for them (joint targets); without it the nominal IK
    branch inside the fitted ranges nearest to `near` (nominal_solutions). covariance: the
    model's (P, P) (StoredModel's total), for each command's position uncertainty. A command
    outside the fitted ranges is extrapolation: its row says so and, unless allowed, is not ok.
    """
    targets = np.asarray(targets, dtype=float)
    if nominal is None:
        nominal, status = nominal_solutions(model, targets, near)
    else:
        nominal, status = np.array(nominal, dtype=float), ["ok"] * len(targets)
    q, gaps = solve_joints(model, targets, nominal, tolerance_m=tolerance_m,
                           tolerance_rad=tolerance_rad)
    layout = model.layout
    position, rotation = np.linalg.norm(gaps[:, :3], axis=1), np.linalg.norm(gaps[:, 3:], axis=1)
    low = q < layout.joint_lower - 1e-9
    high = q > layout.joint_upper + 1e-9
    in_range = ~(low | high).any(axis=1) & np.all(np.isfinite(q), axis=1)
    condition = np.full(len(q), np.nan)
    fine = np.all(np.isfinite(nominal), axis=1)
    condition[fine] = np.linalg.cond(jacobian(model.robot, nominal[fine]))
    for i, s in enumerate(status):
        if s != "ok":
            q[i] = np.nan
            continue
        # ok where the solver stopped: every component of the gap within its tolerance
        if not (np.abs(gaps[i, :3]).max() <= tolerance_m
                and np.abs(gaps[i, 3:]).max() <= tolerance_rad):
            status[i] = (f"not reached: {position[i]:.2e} m, {rotation[i]:.2e} rad left; the "
                         "target is beyond the identified arm's reach or near a singularity "
                         f"(the Jacobian's condition there {condition[i]:.0f}; elbow straight "
                         "or folded, q5 near 0, wrist centre over joint 1)")
        elif not in_range[i] and not allow_extrapolation:
            joints = ", ".join(str(j + 1) for j in np.nonzero(low[i] | high[i])[0])
            status[i] = (f"refused: joint {joints} outside the fitted range (extrapolation; "
                         "--allow-extrapolation to accept it)")
    return Compensation(q, nominal, position, rotation, _uncertainty(model, q, covariance),
                        in_range, status)


def _uncertainty(model: JointErrorModel, q: np.ndarray, covariance) -> np.ndarray:
    out = np.full(len(q), np.nan)
    if covariance is None:
        return out
    from .health import position_error_jacobian

    fine = np.all(np.isfinite(q), axis=1)
    if fine.any():
        n_c = model.layout.n_coefficients
        _, jac = position_error_jacobian(model, q[fine])
        # (J S) . J row by row: a matrix product, not einsum's loop over three indices
        out[fine] = np.sqrt(np.einsum("nic,nic->n", jac @ covariance[:n_c, :n_c], jac))
    return out


def compensation_errors(stored, q, *, samples: int = 200, seed: int = 0) -> dict:
    """Return what each way of using a stored model (model.json's) leaves of the flange
    position error at joints q (N, n), per pose (m), all three on one convention: the expected
    3-D error (base and tool aligned, as the accuracy figures) under the model's posterior,
    the mean over `samples` draws of the coefficients from N(estimate, covariance) of |what is
    left| when the arm is the drawn one and is commanded "before" (nominal, not compensated),
    with the constant part's commands ("constant") and with the full compensation's ("full").
    The model's compliance is in the arm throughout, as in compensation. "constant_of" is
    "before" at the poses both compensations reach (the share the constant part removes)."""
    from ..model.error_model import loop_residual
    from .accuracy import align_deviation
    from .health import _covariance_root

    model = stored.model
    arm = arm_model(model)
    commanded = forward(model.robot, q)
    constant = compensate(constant_part(model), commanded, nominal=q, allow_extrapolation=True)
    full = compensate(model, commanded, nominal=q, allow_extrapolation=True)
    fine = constant.ok & full.ok
    n_c = model.layout.n_coefficients
    # The drawn arm's deviation moves by J (c_s - c) at the commands (which differ from q by
    # arc-seconds: J at q serves all three).
    jac = loop_residual(arm, q, commanded[:, :3, 3]).d_parameters[:, :, :n_c]
    root = _covariance_root(stored.total_covariance[:n_c, :n_c])
    z = np.random.default_rng(seed).standard_normal((root.shape[1], samples))
    change = np.moveaxis(jac @ (root @ z), -1, 0)                      # (S, N, 3)
    out = {}
    for name, commands, rows in (("before", q, np.ones(len(q), bool)),
                                 ("constant", constant.joints, fine),
                                 ("full", full.joints, fine)):
        aligned = align_deviation(commanded[rows], arm.base_from_flange(commands[rows]),
                                  axis_frame=stored.model.robot.origins[0])
        drawn = aligned.position + aligned.project(change[:, rows])
        out[name] = np.linalg.norm(drawn, axis=2).mean(axis=0)
    out["constant_of"] = out["before"][fine]
    return out


def compensation_figures(stored, q) -> dict:
    """Return the summary of compensation_errors: means and maxima over the poses (m) of the
    expected error left after each, the share the constant part removes, and the convention."""
    e = compensation_errors(stored, q)
    return {"poses": int(len(q)), "before_m": float(e["before"].mean()),
            "before_max_m": float(e["before"].max()), "constant_m": float(e["constant"].mean()),
            "constant_max_m": float(e["constant"].max()),
            "constant_removes": float(1 - e["constant"].mean() / e["constant_of"].mean()),
            "full_m": float(e["full"].mean()), "full_max_m": float(e["full"].max()),
            "convention": "expected 3-D flange position error left (base and tool aligned) "
                          "under the model's posterior, compliance included; mean and max "
                          "over the evaluated poses"}


def model_digest(model: JointErrorModel) -> str:
    """Return a short id of a model's joint errors (which model compensated a loop)."""
    import hashlib

    return hashlib.sha1(np.ascontiguousarray(model.joint_error_coefficients).tobytes()
                        ).hexdigest()[:12]


def compensate_joints(model: JointErrorModel, joints) -> tuple[np.ndarray, dict]:
    """Return the commands (N, n) for joint targets and what was done: every target the
    nominal arm reaches at `joints` compensated when all of them can be (inside the model's
    fitted range, converged), else every one nominal (as given) with the reasons, as the
    compensator node refuses a trajectory it cannot compensate whole: a loop never runs half
    compensated."""
    joints = np.asarray(joints, dtype=float)
    result = compensate(model, forward(model.robot, joints), nominal=joints)
    ok = result.ok
    whole = bool(ok.all())
    commands = result.joints if whole else joints.copy()
    change = np.abs(commands - joints).max(axis=1)
    out = {"applied": whole, "model": model_digest(model),
           "compensated": int(len(joints)) if whole else 0,
           "nominal": 0 if whole else int(len(joints)),
           "not_compensated": {str(i): result.status[i] for i in np.nonzero(~ok)[0]},
           "largest_correction_rad": float(change.max(initial=0.0))}
    if not whole:
        first = int(np.argmin(ok))
        out["reason"] = (f"{int((~ok).sum())} of {len(joints)} targets cannot be compensated "
                         f"(target {first}: {result.status[first]}): the whole loop runs nominal")
    return commands, out
