"""Has anything changed since the accepted model? A short check loop tested against its predictions.

A check loop gives no new model. Its measurements z_i (camera_from_target, with the joints q_i
read at each pose) are compared with what the accepted model predicts there, in the loop
residual the estimator uses:

    f_i = log(z_i^-1 X T(q_i; p) Z)   (N, 6)
    Cov f = J C J' + blockdiag(B_q,i S_q,i B_q,i' + B_m,i S_m,i B_m,i')

C is the accepted model's covariance (a model known from a loop or three is not known exactly)
and S the readings' covariances times the variance factors the accepted fit estimated: the
chain's noise as that fit found it. The statistic is the change test's (change.gap_test): the rig
fitted out first (a moved camera or target mount, 12 directions), the arm's omnibus chi2 and its
best single cause (change.component_hypotheses), one level-alpha decision; F- rather than
chi2-distributed when the accepted fit estimated its noise scale (its redundancy is the scale's
dof). Every direction of the gap is kept: the measurements' noise makes its covariance full.

What the check could have missed: for each single cause, the smallest change that the check
finds at 95 % (the single-cause test's family-wise threshold, the power of that one test, a lower
bound on the decision's), sized as the mean TCP position change it makes over the working
volume, as the benches size changes. Causes that move no TCP position (a turn of the flange
about itself: the last joint's angle terms) have no such size and are listed apart; the test
still looks for them.
"""

from __future__ import annotations

import numpy as np
from scipy import optimize, stats

from ..estimation.measurements import Measurements
from ..model import JointErrorModel, loop_residual
from .accuracy import mean_tcp_change
from .change import (DEFAULT_ALPHA, Fit, Whitening, null_draws, orthonormal, rig_indices,
                     component_hypotheses, gap_test)

DETECTION_POWER = 0.95
RANGE_TOLERANCE = 1e-3      # rad a check's joints may read beyond the model's range (encoders)


def reading_covariance(model: JointErrorModel, meas: Measurements) -> np.ndarray:
    """Return each pose's loop-residual covariance from its readings (N, 6, 6):
    B_q S_q B_q' + B_m S_m B_m' at the model."""
    res = loop_residual(model, meas.joints, meas.measured)
    b_q, b_m = res.d_joints, res.d_measurement
    return (b_q @ meas.joint_covariance @ np.swapaxes(b_q, 1, 2)
            + b_m @ meas.measurement_covariance @ np.swapaxes(b_m, 1, 2))


def _gap_whitening(accepted: Fit, q, per_pose: np.ndarray) -> Whitening:
    res = loop_residual(accepted.model, q, accepted.model.camera_from_target(q))
    jac = res.d_parameters.reshape(res.f.size, -1)
    cov = jac @ accepted.covariance @ jac.T
    n = len(q)
    for i in range(n):
        cov[6 * i:6 * i + 6, 6 * i:6 * i + 6] += per_pose[i]
    return Whitening.of(cov, 1.0 / np.sqrt(np.diag(cov)), keep_fraction=0.0)


def _checked(accepted: Fit, meas: Measurements) -> None:
    if meas.kind != "pose":
        raise ValueError("a check loop needs 6-D target poses (camera_from_target), got points")
    if len(meas) < 3:
        raise ValueError(f"a check loop needs at least 3 poses (the rig takes 12 dof), got "
                         f"{len(meas)}")
    if meas.joints.shape[1] != accepted.model.robot.n_joints:
        raise ValueError(f"the check loop's joints have {meas.joints.shape[1]} columns, the "
                         f"accepted model's arm {accepted.model.robot.n_joints} joints")
    # The model says nothing beyond the range it was fitted on (a check of another loop's poses).
    layout = accepted.model.layout
    below = layout.joint_lower - meas.joints.min(axis=0)
    above = meas.joints.max(axis=0) - layout.joint_upper
    beyond = np.maximum(below, above)
    if np.any(beyond > RANGE_TOLERANCE):
        j = int(np.argmax(beyond))
        raise ValueError(f"the check loop reaches joint {j + 1} {beyond[j]:.3f} rad beyond the "
                         f"range the accepted model was fitted on ({layout.joint_lower[j]:.3f}.."
                         f"{layout.joint_upper[j]:.3f} rad): plan the check from that model's "
                         "loop (robot-phm plan --check --loop)")


def check_test(accepted: Fit, meas: Measurements, *, alpha: float = DEFAULT_ALPHA,
               q_eval=None) -> dict:
    """Test a check loop's measurements against the accepted model; see the module docstring.
    The readings' covariances are scaled by the variance factors the accepted fit estimated
    (accepted.factors). Returns the change test's dict (arm, rig, causes; change.verdict reads
    it); with q_eval, also what it could have missed ("detectable": detectable_changes')."""
    _checked(accepted, meas)
    meas = meas.scaled(accepted.factors)
    white = _gap_whitening(accepted, meas.joints, reading_covariance(accepted.model, meas))
    out = gap_test(accepted, meas.joints, meas.measured, white, scale_dof=accepted.noise_dof,
                   alpha=alpha)
    out["kind"] = "check"
    if q_eval is not None:
        out["detectable"] = _detectable(accepted, white, meas.joints, q_eval, alpha,
                                        DETECTION_POWER)
    return out


def _cause_columns(model: JointErrorModel, white: Whitening, q) -> tuple[list, np.ndarray,
                                                                          np.ndarray]:
    """Return (every single cause, its whitened column with the rig projected out (r, H), zero
    where the poses do not see it, the rig's orthonormal whitened directions (r, k)) at q."""
    layout = model.layout
    res = loop_residual(model, q, model.camera_from_target(q))
    wj = white.w @ res.d_parameters.reshape(res.f.size, -1)
    q_rig = orthonormal(wj[:, rig_indices(layout)])
    hyps = [h for joint in range(1, layout.n_joints + 1)
            for h in component_hypotheses(layout, joint)]
    cols = wj[:, [h.indices[0] for h in hyps]]
    cols = cols - q_rig @ (q_rig.T @ cols)
    cols[:, np.linalg.norm(cols, axis=0) <= 1e-6 * np.linalg.norm(wj)] = 0.0
    return hyps, cols, q_rig


def family_threshold(columns: np.ndarray, q_rig: np.ndarray, level: float,
                     scale_dof: float | None) -> float:
    """Return t with P(max over the single causes of (g_h' y)^2 / |g_h|^2 >= t) = level for y
    without change (the change test's own null draws, change.null_draws)."""
    z = null_draws(columns.shape[0], q_rig, scale_dof)
    norms = np.linalg.norm(columns, axis=0)
    unit = columns[:, norms > 0] / norms[norms > 0]
    return float(np.quantile(np.max((z @ unit) ** 2, axis=1), 1.0 - level))


def noncentrality_for_power(threshold: float, power: float, scale_dof: float | None) -> float:
    """Return the noncentrality at which a 1-dof test with this threshold has this power."""
    def short(lam):
        if scale_dof is None:
            return stats.ncx2.sf(threshold, 1, lam) - power
        return stats.ncf.sf(threshold, 1, scale_dof, lam) - power
    return float(optimize.brentq(short, 1e-9, 1e4))


def tcp_per_unit(model: JointErrorModel, hyps: list, q_eval, unit: float = 1e-6) -> np.ndarray:
    """Return per cause the mean TCP (flange) position change (m) over q_eval per unit of its
    coefficient, base and tool aligned as the figures are (what no loop sees is no change)."""
    out = []
    for hyp in hyps:
        delta = np.zeros(model.layout.n_parameters)
        delta[hyp.indices[0]] = unit
        out.append(mean_tcp_change(model, model.retract(delta), q_eval) / unit)
    return np.array(out)


def detectable_changes(accepted: Fit, q, per_pose: np.ndarray, q_eval, *,
                       alpha: float = DEFAULT_ALPHA, power: float = DETECTION_POWER) -> dict:
    """Return what a check at joints q (N, n) with per-pose residual covariances (N, 6, 6) finds:
    per single cause the smallest change found with `power`, as mean TCP change over q_eval (m),
    sorted worst first, and the worst (the size the check could miss)."""
    return _detectable(accepted, _gap_whitening(accepted, q, per_pose), q, q_eval, alpha, power)


def _detectable(accepted: Fit, white: Whitening, q, q_eval, alpha: float, power: float) -> dict:
    hyps, cols, q_rig = _cause_columns(accepted.model, white, q)
    seen = np.linalg.norm(cols, axis=0)
    if not np.any(seen):
        raise ValueError("the check loop sees no single cause (too few or too alike poses)")
    # The decision takes the single-cause test at alpha / 2 (change._arm_decision).
    threshold = family_threshold(cols, q_rig, alpha / 2, accepted.noise_dof)
    lam = noncentrality_for_power(threshold, power, accepted.noise_dof)
    amplitude = np.where(seen > 0, np.sqrt(lam) / np.where(seen > 0, seen, 1.0), np.inf)
    t_unit = tcp_per_unit(accepted.model, hyps, q_eval)
    moving = positional(t_unit)
    sizes = np.where(moving, amplitude * np.where(moving, t_unit, 1.0), np.inf)
    order = [i for i in np.argsort(-sizes) if moving[i]]
    causes = [{"joint": hyps[i].joint, "component": hyps[i].name,
               "tcp_m": float(sizes[i])} for i in order]
    return {"power": power, "alpha": alpha, "threshold": threshold, "noncentrality": lam,
            "worst_tcp_m": causes[0]["tcp_m"], "causes": causes,
            "not_moving_the_tcp": [f"joint {h.joint} {h.name}" for h, m in zip(hyps, moving)
                                   if not m]}


def positional(t_unit: np.ndarray) -> np.ndarray:
    """Return which causes move the TCP's position over the volume: the others turn the flange
    about itself (the last joint's angle terms) or are what the alignment takes out, and move it
    only through the model's other errors, by less than a thousandth of what the most visible
    cause does per unit (measured on the UR3: < 4e-5 against 0.03-1); they have no size in TCP
    terms."""
    return t_unit > 1e-3 * t_unit.max()
