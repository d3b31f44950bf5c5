"""Implicit-loop maximum-likelihood estimation (Gauss-Helmert), METHOD.md section 3.

Joint readings and instrument readings are both measurements with covariances. Per pose i the
loop constraint f_i(x_i + v_i, p) = 0 must hold; we minimise
    chi2 = sum_i v_i' S_x,i^-1 v_i + (p_c - 0)' S_p^-1 (p_c - 0)
over the parameters p and the corrections v. Each outer step linearises at the corrected readings
(x + v), uses Pope's misclosure w_i = f_i - B_i v_i, and takes a Levenberg-Marquardt step on the
reduced cost sum_i w_i' W_i w_i with W_i = (B_i S_x B_i')^-1. Work and memory are linear in the
number of poses: each pose contributes its own small blocks to the normal matrix.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import linalg, stats

from ..kinematics.se3 import so3_exp
from ..model.error_model import JointErrorModel, loop_residual, measurement_kind
from .initial import initial_transforms
from .observability import observability_indices


@dataclass(frozen=True)
class Measurements:
    """One loop's readings with their covariances.

    joints: (N, 6) rad; measured: (N, 4, 4) camera_from_target or (N, 3) points (m);
    joint_covariance: (N, 6, 6) rad^2; measurement_covariance: (N, m, m) in the order
    (x, y, z, rx, ry, rz), camera frame (m^2, rad^2); stamps: (N,) s.
    """

    joints: np.ndarray
    measured: np.ndarray
    joint_covariance: np.ndarray
    measurement_covariance: np.ndarray
    stamps: np.ndarray | None = None

    def __post_init__(self):
        kind = measurement_kind(self.measured)
        n, m = len(self.joints), (6 if kind == "pose" else 3)
        if np.shape(self.joints) != (n, 6) or len(self.measured) != n:
            raise ValueError(f"need (N, 6) joints and N measurements, got {np.shape(self.joints)}"
                             f" and {np.shape(self.measured)}")
        for name, cov, size in (("joint_covariance", self.joint_covariance, 6),
                                ("measurement_covariance", self.measurement_covariance, m)):
            if np.shape(cov) != (n, size, size):
                raise ValueError(f"{name} must have shape ({n}, {size}, {size}), "
                                 f"got {np.shape(cov)}")
            if not np.all(np.linalg.eigvalsh(0.5 * (cov + np.swapaxes(cov, 1, 2))) > 0):
                raise ValueError(f"{name} must be positive definite for every pose")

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
        return cls(joints, measured, np.tile(np.eye(6) * sigma_joint ** 2, (n, 1, 1)),
                   np.tile(np.diag(np.square(diag)), (n, 1, 1)), stamps)

    def subset(self, mask) -> "Measurements":
        return Measurements(self.joints[mask], self.measured[mask], self.joint_covariance[mask],
                            self.measurement_covariance[mask],
                            None if self.stamps is None else self.stamps[mask])


@dataclass
class EstimationResult:
    """What the estimator found; arrays follow the model's ParameterLayout.

    covariance: (P, P) on the identifiable subspace (zero rows/columns for fixed parameters);
    joint_corrections: (N, 6) rad; measurement_corrections: (N, m); pose_statistic: (N,) the
    per-pose w' W w (chi2 with m dof when the noise model is right); outliers: (N,) bool.
    """

    model: JointErrorModel
    covariance: np.ndarray
    free: np.ndarray
    fixed_reasons: dict[str, str]
    chi2: float
    dof: int
    joint_corrections: np.ndarray
    measurement_corrections: np.ndarray
    pose_statistic: np.ndarray
    outliers: np.ndarray
    outlier_reasons: dict[int, str]
    iterations: int
    status: str
    message: str
    observability: dict[str, float]
    start: JointErrorModel
    correlated_pairs: list[tuple[str, str, float]] = field(default_factory=list)

    @property
    def chi2_per_dof(self) -> float:
        return self.chi2 / self.dof if self.dof > 0 else float("nan")

    @property
    def success(self) -> bool:
        return self.status == "converged"

    def parameter_sigma(self) -> np.ndarray:
        """Return the standard deviation per parameter (P,), 0 for fixed ones."""
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))


def _apply_measurement_correction(measured: np.ndarray, v: np.ndarray) -> np.ndarray:
    if measured.ndim == 2:
        return measured + v
    out = measured.copy()
    out[:, :3, 3] += v[:, :3]
    out[:, :3, :3] = so3_exp(v[:, 3:]) @ measured[:, :3, :3]
    return out


@dataclass
class _Linearisation:
    a: np.ndarray          # (N, m, P_free)
    b_q: np.ndarray        # (N, m, 6)
    b_m: np.ndarray        # (N, m, m)
    w: np.ndarray          # (N, m) Pope's misclosure
    weight: np.ndarray     # (N, m, m)
    cost: float

    def whitened(self) -> tuple[np.ndarray, np.ndarray]:
        """Return (L' A stacked (N m, P_free), L' w stacked (N m,)) with W = L L'."""
        root_t = np.swapaxes(np.linalg.cholesky(self.weight), 1, 2)
        a = (root_t @ self.a).reshape(-1, self.a.shape[2])
        return a, np.einsum("nij,nj->ni", root_t, self.w).reshape(-1)

    def whitened_blocks(self) -> np.ndarray:
        """Return L_i' A_i per pose (N, m, P_free): pose i's rows of the whitened Jacobian."""
        return np.swapaxes(np.linalg.cholesky(self.weight), 1, 2) @ self.a

    def corrections(self, meas: Measurements, rhs: np.ndarray):
        """Return the ML corrections (v_q (N, 6), v_m (N, m)) = -S_x B' W rhs, per pose."""
        k = np.einsum("nij,nj->ni", self.weight, rhs)
        v_q = -np.einsum("nij,nkj,nk->ni", meas.joint_covariance, self.b_q, k)
        v_m = -np.einsum("nij,nkj,nk->ni", meas.measurement_covariance, self.b_m, k)
        return v_q, v_m


def _linearise(model, meas: Measurements, v_q, v_m, free, prior_inv, p_offset) -> _Linearisation:
    res = loop_residual(model, meas.joints + v_q,
                        _apply_measurement_correction(meas.measured, v_m))
    b_q, b_m = res.d_joints, res.d_measurement
    w = res.f - np.einsum("nij,nj->ni", b_q, v_q) - np.einsum("nij,nj->ni", b_m, v_m)
    cov = (b_q @ meas.joint_covariance @ np.swapaxes(b_q, 1, 2)
           + b_m @ meas.measurement_covariance @ np.swapaxes(b_m, 1, 2))
    weight = np.linalg.inv(cov)
    cost = float(np.einsum("ni,nij,nj->", w, weight, w))
    if prior_inv is not None:
        cost += float(p_offset @ prior_inv @ p_offset)
    return _Linearisation(res.d_parameters[:, :, free], b_q, b_m, w, weight, cost)


def _identifiable(model, meas: Measurements, candidates: np.ndarray, tolerance: float):
    """Return (kept, dropped) among candidate columns by pivoted QR on the whitened Jacobian."""
    lin = _linearise(model, meas, np.zeros_like(meas.joints),
                     np.zeros((len(meas), meas.size)), candidates, None, None)
    whitened, _ = lin.whitened()
    norms = np.linalg.norm(whitened, axis=0)
    seen = norms > 0                   # a column the data do not touch at all is dropped outright
    _, r, piv = linalg.qr(whitened[:, seen] / norms[seen], mode="economic", pivoting=True)
    diag = np.abs(np.diag(r))
    rank = int(np.sum(diag > tolerance * diag[0]))
    ranked = candidates[seen][piv]
    return np.sort(ranked[:rank]), np.sort(np.concatenate([ranked[rank:], candidates[~seen]]))


def estimate(measurements: Measurements, model: JointErrorModel | None = None, *,
             robot=None, layout=None, prior_sigma=None, max_iterations: int = 100,
             outlier_alpha: float = 0.01, max_outlier_rounds: int = 10,
             rank_tolerance: float = 1e-3, initialise: bool = True) -> EstimationResult:
    """Identify the joint-error model from one loop's measurements.

    model: the start (robot, layout, transforms). Without it, `robot` and `layout` must be given.
    With `initialise`, camera_from_base and flange_from_target start from the closed-form fit on
    nominal kinematics and the coefficients from zero. prior_sigma: None, a scalar or (n_coeff,)
    standard deviations of a zero-mean Gaussian prior on the joint-error coefficients.
    Outliers: a pose whose statistic w' W w exceeds the chi2 quantile 1 - outlier_alpha / N (a
    family-wise false-alarm rate of outlier_alpha) is suspect. Each round excludes the suspects
    within a factor 3 of the worst (a gross outlier inflates everyone's residuals, so the worst go
    first) and refits, at most max_outlier_rounds times. Excluded poses are listed with the reason,
    never dropped silently.
    """
    meas = measurements
    if model is None:
        if robot is None or layout is None:
            raise ValueError("estimate needs a start model, or robot and layout")
        model = JointErrorModel.nominal(robot, layout)
    layout = model.layout
    n_params = layout.n_parameters
    if initialise:
        x0, z0 = initial_transforms(model.robot, meas.joints, meas.measured)
        model = JointErrorModel.nominal(model.robot, layout, x0, z0)
    start = model

    names = layout.names()
    fixed_reasons: dict[str, str] = {}
    candidates = np.arange(n_params)
    if meas.kind == "pose":
        gauge = layout.gauge_indices()
        fixed_reasons.update({names[i]: why for i, why in layout.gauge_reasons().items()})
        candidates = np.setdiff1d(candidates, gauge)
    _check_spread(meas, layout)

    active = np.ones(len(meas), dtype=bool)
    outlier_reasons: dict[int, str] = {}
    for _round in range(max_outlier_rounds + 1):
        sub = meas.subset(active)
        if len(sub) * sub.size < len(candidates):
            raise ValueError(f"{len(sub)} poses give {len(sub) * sub.size} equations, fewer than "
                             f"the {len(candidates)} parameters of order {layout.order}; "
                             f"measure more poses or lower the order")
        free, dropped = _identifiable(model, sub, candidates, rank_tolerance)
        reasons = dict(fixed_reasons)
        for i in dropped:
            reasons[names[i]] = (f"{names[i]}: not identifiable from these data "
                                 f"(pivoted QR, tolerance {rank_tolerance:g})")
        fit = _solve(model, sub, free, prior_sigma, max_iterations)
        model = fit["model"]
        if active.all():
            stat_all, vq_all, vm_all = fit["statistic"], fit["v_q"], fit["v_m"]
        else:
            stat_all, vq_all, vm_all = _evaluate_all(model, meas)
        threshold = stats.chi2.ppf(1 - outlier_alpha / len(meas), meas.size)
        worst = stat_all[active].max()
        new_out = active & (stat_all > threshold) & (stat_all > worst / 3)
        if not new_out.any() or _round == max_outlier_rounds:
            break
        for i in np.nonzero(new_out)[0]:
            outlier_reasons[int(i)] = (f"pose {i}: statistic {stat_all[i]:.1f} > {threshold:.1f} "
                                       f"(chi2 with {meas.size} dof, family-wise alpha "
                                       f"{outlier_alpha:g}); excluded in round {_round + 1}")
        active &= ~new_out
        if active.sum() < 3:
            break

    cov_free = fit["covariance"]
    covariance = np.zeros((n_params, n_params))
    covariance[np.ix_(free, free)] = cov_free
    # Every parameter without a prior costs one degree of freedom (METHOD.md: r = 6N - rank).
    unconstrained = len(free) if prior_sigma is None else int(np.sum(free >= layout.n_coefficients))
    dof = int(active.sum()) * meas.size - unconstrained
    observability = observability_indices(fit["whitened"])
    return EstimationResult(
        model=fit["model"], covariance=covariance, free=free, fixed_reasons=reasons,
        chi2=fit["chi2"], dof=dof, joint_corrections=vq_all, measurement_corrections=vm_all,
        pose_statistic=stat_all, outliers=~active, outlier_reasons=outlier_reasons,
        iterations=fit["iterations"], status=fit["status"], message=fit["message"],
        observability=observability, start=start,
        correlated_pairs=_correlated_pairs(cov_free, [names[i] for i in free]))


def _check_spread(meas: Measurements, layout) -> None:
    """Raise if a joint is exercised at too few distinct angles to carry its Chebyshev terms."""
    need = 2 * layout.order + 2
    if layout.order == 0:
        return
    for j in range(6):
        distinct = len(np.unique(np.round(meas.joints[:, j], 3)))
        if distinct < need:
            raise ValueError(f"joint {j + 1} is measured at {distinct} distinct angles; order "
                             f"{layout.order} needs at least {need} well spread angles")


def _solve(model, meas: Measurements, free, prior_sigma, max_iterations):
    layout = model.layout
    n, m = len(meas), meas.size
    prior_inv = None
    is_coeff = free < layout.n_coefficients
    if prior_sigma is not None:
        sig = np.broadcast_to(np.asarray(prior_sigma, dtype=float), (layout.n_coefficients,))
        diag = np.zeros(len(free))
        diag[is_coeff] = 1.0 / sig[free[is_coeff]] ** 2
        prior_inv = np.diag(diag)

    def prior_offset(mod):
        """Return p - p0 over the free parameters (zero where there is no prior)."""
        if prior_inv is None:
            return None
        out = np.zeros(len(free))
        out[is_coeff] = mod.joint_error_coefficients.reshape(-1)[free[is_coeff]]
        return out

    v_q, v_m = np.zeros((n, 6)), np.zeros((n, m))
    lin = _linearise(model, meas, v_q, v_m, free, prior_inv, prior_offset(model))
    lam, status, message, it = 1e-3, "max_iterations", "iteration limit reached", 0
    for it in range(1, max_iterations + 1):
        a_w, w_w = lin.whitened()
        normal, grad = a_w.T @ a_w, a_w.T @ w_w
        if prior_inv is not None:
            normal = normal + prior_inv
            grad = grad + prior_inv @ prior_offset(model)
        accepted = False
        while lam < 1e12:
            damped = normal + lam * np.diag(np.diag(normal))
            dp = -linalg.solve(damped, grad, assume_a="pos")
            delta = np.zeros(layout.n_parameters)
            delta[free] = dp
            cand = model.retract(delta)
            cand_vq, cand_vm = lin.corrections(meas, lin.w + np.einsum("nia,a->ni", lin.a, dp))
            cand_lin = _linearise(cand, meas, cand_vq, cand_vm, free, prior_inv,
                                  prior_offset(cand))
            if np.isfinite(cand_lin.cost) and cand_lin.cost <= lin.cost * (1 + 1e-12):
                accepted = True
                break
            lam *= 10
        if not accepted:
            status, message = "stalled", "no step lowered the cost (lambda exhausted)"
            break
        sigma = np.sqrt(np.clip(np.diag(linalg.inv(normal)), 1e-300, None))
        model, v_q, v_m, lin = cand, cand_vq, cand_vm, cand_lin
        lam = max(lam / 10, 1e-9)
        if np.max(np.abs(dp) / sigma) < 1e-6:
            status, message = "converged", f"steps below 1e-6 sigma after {it} iterations"
            break
    whitened, _ = lin.whitened()
    normal = whitened.T @ whitened
    if prior_inv is not None:
        normal = normal + prior_inv
    chi2 = float(np.einsum("ni,nij,nj->", v_q, np.linalg.inv(meas.joint_covariance), v_q)
                 + np.einsum("ni,nij,nj->", v_m, np.linalg.inv(meas.measurement_covariance),
                             v_m))
    if prior_inv is not None:
        po = prior_offset(model)
        chi2 += float(po @ prior_inv @ po)
    statistic = np.einsum("ni,nij,nj->n", lin.w, lin.weight, lin.w)
    return {"model": model, "covariance": linalg.inv(normal), "chi2": chi2, "iterations": it,
            "status": status, "message": message, "whitened": whitened, "v_q": v_q, "v_m": v_m,
            "statistic": statistic}


def _evaluate_all(model, meas: Measurements):
    """Return per-pose statistic, joint and measurement corrections for every pose (N,)."""
    n, m = len(meas), meas.size
    v_q, v_m = np.zeros((n, 6)), np.zeros((n, m))
    for _ in range(3):   # Pope's iteration of the corrections at fixed parameters
        lin = _linearise(model, meas, v_q, v_m, np.arange(0), None, None)
        v_q, v_m = lin.corrections(meas, lin.w)
    statistic = np.einsum("ni,nij,nj->n", lin.w, lin.weight, lin.w)
    return statistic, v_q, v_m


def cramer_rao_covariance(model: JointErrorModel, meas: Measurements, free) -> np.ndarray:
    """Return the Cramer-Rao bound (len(free), len(free)) on the free parameters at `model`.

    I = sum_i A_i' (B_i S_x B_i')^-1 A_i at the uncorrected readings; its pseudo-inverse bounds the
    covariance of any unbiased estimate (METHOD.md section 3). Evaluate it at the truth.
    """
    whitened = whitened_jacobian_blocks(model, meas, free).reshape(-1, len(free))
    return np.linalg.pinv(whitened.T @ whitened, rcond=1e-12, hermitian=True)


def whitened_jacobian_blocks(model: JointErrorModel, meas: Measurements, free) -> np.ndarray:
    """Return each pose's rows of the whitened Jacobian (N, m, len(free)) at the raw readings.

    Rows are whitened by W_i = (B_i S_x B_i')^-1, so that the information of a set of poses is
    the sum of block' block; loop design (planning/) scores candidate poses with it.
    """
    lin = _linearise(model, meas, np.zeros_like(meas.joints), np.zeros((len(meas), meas.size)),
                     np.asarray(free), None, None)
    return lin.whitened_blocks()


def _correlated_pairs(cov: np.ndarray, names: list[str], threshold: float = 0.95):
    sd = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
    corr = cov / np.outer(sd, sd)
    i, j = np.nonzero(np.triu(np.abs(corr) > threshold, k=1))
    pairs = [(names[a], names[b], float(corr[a, b])) for a, b in zip(i, j)]
    return sorted(pairs, key=lambda p: -abs(p[2]))
