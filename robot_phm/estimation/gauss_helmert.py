"""Implicit-loop maximum-likelihood estimation (Gauss-Helmert), METHOD.md section 3.

Joint readings and instrument readings are both measurements with covariances. Per pose i the
loop constraint f_i(x_i + v_i, p) = 0 must hold; we minimise
    chi2 = sum_i v_i' S_x,i^-1 v_i + (p_c - 0)' S_p^-1 (p_c - 0)
over the parameters p and the corrections v. Each outer step linearises at the corrected readings
(x + v), uses Pope's misclosure w_i = f_i - B_i v_i, and takes a Levenberg-Marquardt step on the
reduced cost sum_i w_i' W_i w_i with W_i = (B_i S_x B_i')^-1. Work and memory are linear in the
number of poses: each pose contributes its own small blocks to the normal matrix.

Real data do not keep the promises of their data sheets, so around that fit:
- variance components (Forstner's iteration): the a-posteriori variance factor of each group of
  readings (joints, measured positions, measured rotations) is estimated from the residuals and
  their redundancy; the given sigmas are only the start;
- a robust loss: Huber weights on each pose's standardised residual (IRLS), so that a handful of
  bad poses lose their pull without rounds of exclusion; only gross outliers (far beyond the
  robust scale) are excluded, each with its reason;
- a weak Gaussian prior on every joint-error coefficient (PRIOR_SIGMA, 10 mm / 10 mrad: an arm
  with larger joint errors is broken, not worn) keeps directions the data barely see (e.g. a
  rotation about joint 6's axis seen by a point on it) where physics puts them; such parameters
  are listed as weakly constrained;
- identifiability judged on the whitened Jacobian in physical units (every parameter at 1 mm or
  1 mrad), so a column whose whole effect is below the noise is not kept just because it is
  independent of the others.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import linalg, stats

from ..kinematics.se3 import so3_exp
from ..model.error_model import JointErrorModel, loop_residual, measurement_kind
from .initial import initial_transforms
from .observability import observability_indices

# Prior standard deviation of every joint-error coefficient (m or rad): physically generous.
PRIOR_SIGMA = 1e-2
GROUPS = ("joints", "positions", "rotations")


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

    def scaled(self, factors: dict[str, float]) -> "Measurements":
        """Return the readings with each group's standard deviations times factors[group]."""
        f_q = factors.get("joints", 1.0)
        d = np.array([factors.get("positions", 1.0)] * 3 + [factors.get("rotations", 1.0)] * 3)
        d = d[:self.size]
        return Measurements(self.joints, self.measured, self.joint_covariance * f_q ** 2,
                            self.measurement_covariance * np.outer(d, d), self.stamps)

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
    # a-posteriori sigma factor per group (1: the given sigmas were right), its standard
    # deviation, and the group's redundancy
    variance_factors: dict[str, dict] = field(default_factory=dict)
    pose_weights: np.ndarray | None = None          # (N,) Huber weights, 0 for excluded
    weak: dict[str, str] = field(default_factory=dict)   # parameters held by the prior
    warnings: list[str] = field(default_factory=list)

    @property
    def chi2_per_dof(self) -> float:
        """The overall a-posteriori variance factor against the given sigmas."""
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
    weight: np.ndarray     # (N, m, m) W_i = (B_i S_x B_i')^-1
    cost: float            # sum_i omega_i w_i' W_i w_i (+ prior)
    omega: np.ndarray      # (N,) pose weights of the robust loss

    @property
    def weighted(self) -> np.ndarray:
        return self.omega[:, None, None] * self.weight

    def whitened(self) -> tuple[np.ndarray, np.ndarray]:
        """Return (L' A stacked (N m, P_free), L' w stacked (N m,)) with omega W = L L'."""
        root_t = np.swapaxes(np.linalg.cholesky(self.weight), 1, 2) * np.sqrt(
            self.omega)[:, None, None]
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


def _linearise(model, meas: Measurements, v_q, v_m, free, prior_inv, p_offset,
               omega=None) -> _Linearisation:
    res = loop_residual(model, meas.joints + v_q,
                        _apply_measurement_correction(meas.measured, v_m))
    b_q, b_m = res.d_joints, res.d_measurement
    w = res.f - np.einsum("nij,nj->ni", b_q, v_q) - np.einsum("nij,nj->ni", b_m, v_m)
    cov = (b_q @ meas.joint_covariance @ np.swapaxes(b_q, 1, 2)
           + b_m @ meas.measurement_covariance @ np.swapaxes(b_m, 1, 2))
    weight = np.linalg.inv(cov)
    omega = np.ones(len(meas)) if omega is None else omega
    cost = float(np.einsum("n,ni,nij,nj->", omega, w, weight, w))
    if prior_inv is not None:
        cost += float(p_offset @ prior_inv @ p_offset)
    return _Linearisation(res.d_parameters[:, :, free], b_q, b_m, w, weight, cost, omega)


def _identifiable(model, meas: Measurements, candidates: np.ndarray, tolerance: float):
    """Return (kept, dropped) among candidate columns by pivoted QR on the whitened Jacobian.

    Columns are in physical units (every parameter, m or rad, at the same 1e-3: what a 1 mm or
    1 mrad error does to the whitened residuals), not normalised: a parameter whose whole effect
    is a thousandth of the strongest one's is not identifiable from these data, however
    independent of the others its direction is.
    """
    lin = _linearise(model, meas, np.zeros_like(meas.joints),
                     np.zeros((len(meas), meas.size)), candidates, None, None)
    whitened, _ = lin.whitened()
    # A compliance (rad/Nm) at its physical size: 1 mrad of deflection at the largest torque.
    torques = model.gravity_torques(meas.joints)
    if torques is not None:
        peak = np.abs(torques).max(axis=0)
        is_kappa = candidates >= model.layout.compliance_slice.start
        joint = candidates[is_kappa] - model.layout.compliance_slice.start
        # a joint gravity does not load (joint 1 of an upright arm) has nothing to show
        loaded = peak[joint] > 1e-3
        whitened[:, is_kappa] *= np.where(loaded, 1.0 / np.maximum(peak[joint], 1e-3), 0.0)
    norms = np.linalg.norm(whitened, axis=0)
    seen = norms > 0                   # a column the data do not touch at all is dropped outright
    _, r, piv = linalg.qr(whitened[:, seen], mode="economic", pivoting=True)
    diag = np.abs(np.diag(r))
    rank = int(np.sum(diag > tolerance * diag[0]))
    ranked = candidates[seen][piv]
    return np.sort(ranked[:rank]), np.sort(np.concatenate([ranked[rank:], candidates[~seen]]))


def estimate(measurements: Measurements, model: JointErrorModel | None = None, *,
             robot=None, layout=None, prior_sigma=PRIOR_SIGMA, max_iterations: int = 100,
             variance_components: bool = True, robust: bool = True,
             outlier_alpha: float = 0.01, huber_quantile: float = 0.95,
             gross_factor: float = 4.0, rank_tolerance: float = 1e-3,
             initialise: bool = True) -> EstimationResult:
    """Identify the joint-error model from one loop's measurements.

    model: the start (robot, layout, transforms). Without it, `robot` and `layout` must be given.
    With `initialise`, camera_from_base and flange_from_target start from the closed-form fit on
    nominal kinematics and the coefficients from zero. prior_sigma: None (no prior), a scalar or
    (n_coeff,) standard deviations of a zero-mean Gaussian prior on the joint-error coefficients.

    variance_components: estimate each group's variance factor (the given covariances are the
    start). robust: Huber weights on each pose's standardised residual s_i, sqrt(w'Ww / r_i)
    (r_i its redundancy) over a robust scale (see _standardised), kinked at the chi2
    huber_quantile; a pose is a gross outlier and is excluded when s_i^2 exceeds gross_factor x
    the chi2 quantile 1 - outlier_alpha / N (per residual dof). Excluded poses are listed with
    the reason, never dropped silently.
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
    if len(meas) * meas.size < len(candidates):
        raise ValueError(f"{len(meas)} poses give {len(meas) * meas.size} equations, fewer than "
                         f"the {len(candidates)} parameters of order {layout.order}; "
                         f"measure more poses or lower the order")
    free, dropped = _identifiable(model, meas, candidates, rank_tolerance)
    for i in dropped:
        fixed_reasons[names[i]] = (f"{names[i]}: not identifiable from these data (its effect "
                                   f"is below {rank_tolerance:g} of the strongest parameter's, "
                                   "or a combination of others; pivoted QR in physical units)")
    prior = _prior_diagonal(layout, free, prior_sigma)

    groups = [g for g in GROUPS if g != "rotations" or meas.size == 6]
    factors = dict.fromkeys(groups, 1.0)
    kept: set[str] = set()              # groups whose factor these data cannot estimate
    omega = np.ones(len(meas))
    m = meas.size
    huber = np.sqrt(stats.chi2.ppf(huber_quantile, m) / m)
    gross = np.sqrt(gross_factor * stats.chi2.ppf(1 - outlier_alpha / len(meas), m) / m)
    iterations, fit, red = 0, None, None
    # While the weights and factors still move, each fit stops at 0.05 sigma; once they hold,
    # one more round converges to 1e-3 sigma.
    strict = not (robust or variance_components)
    for _round in range(20):
        used = factors                  # the factors this round's fit is made with
        scaled = meas.scaled(factors)
        fit = _solve(model, scaled, free, prior, max_iterations, omega,
                     fit["v_q"] if fit else None, fit["v_m"] if fit else None,
                     tolerance=1e-3 if strict else 5e-2, lam=fit["lam"] if fit else 1e-3)
        model, iterations = fit["model"], iterations + fit["iterations"]
        red = _redundancy(fit["lin"], scaled, fit["covariance"])
        changed = False
        if robust:
            s = _standardised(fit["statistic"], red["pose"], m)
            new_omega = np.where(s > gross, 0.0, np.minimum(1.0, huber / np.maximum(s, 1e-12)))
            # settled: no pose crossed the gross limit, and weights moved for under 1 % of poses
            changed = bool(np.any((new_omega == 0) != (omega == 0))
                           or np.mean(np.abs(new_omega - omega) > 0.05) > 0.01)
            omega = new_omega
        if variance_components:
            if _round < 3:              # decide what is separable once the weights settled
                kept = set()
            new = _variance_factors(fit, scaled, red, omega, factors, kept)
            # settled: every factor moves by less than 1 %, or a quarter of its own uncertainty
            sd = _variance_factor_sd(red, new, kept)
            changed = changed or any(
                abs(new[g] - factors[g]) > max(0.01 * factors[g], 0.25 * np.nan_to_num(sd[g]))
                for g in groups)
            factors = new
        if not changed:
            if strict:
                break
            strict = True
    if not strict:                      # the rounds ran out before settling: converge anyway
        used = factors
        scaled = meas.scaled(factors)
        fit = _solve(model, scaled, free, prior, max_iterations, omega, fit["v_q"], fit["v_m"],
                     lam=fit["lam"])
        model, iterations = fit["model"], iterations + fit["iterations"]
        red = _redundancy(fit["lin"], scaled, fit["covariance"])

    excluded = omega == 0
    s = _standardised(fit["statistic"], red["pose"], m)
    outlier_reasons = {int(i): (f"pose {i}: standardised residual {s[i]:.1f} (statistic "
                                f"{fit['statistic'][i]:.1f} over redundancy "
                                f"{red['pose'][i]:.2f}) > {gross:.1f}, the gross-outlier limit "
                                f"({gross_factor:g} x the chi2 quantile {1 - outlier_alpha:g} "
                                f"family-wise); excluded")
                       for i in np.nonzero(excluded)[0]}
    warnings = []
    if excluded.mean() > 0.03:
        warnings.append(f"{excluded.sum()} of {len(meas)} poses ({100 * excluded.mean():.0f} %) "
                        "are gross outliers: check the instrument, the robot model and the units "
                        "before trusting this fit")
    downweighted = int(np.sum((omega > 0) & (omega < 1)))
    if downweighted > 0.2 * len(meas):
        warnings.append(f"{downweighted} poses downweighted by the robust loss: the noise is not "
                        "Gaussian or the model misses an effect")

    covariance = np.zeros((n_params, n_params))
    covariance[np.ix_(free, free)] = fit["covariance"]
    variance = {}
    factor_sd = _variance_factor_sd(red, factors, kept if variance_components else set(factors))
    for g in groups:
        sd = factor_sd[g]
        variance[g] = {"factor": float(factors[g]),
                       "factor_sd": None if not np.isfinite(sd) else sd,
                       "redundancy": float(red[g]),
                       "estimated": bool(variance_components and g not in kept)}
    # chi2 against the given sigmas over the redundancy: the overall variance factor.
    given = sum(fit["numerator"][g] * used[g] ** 2 for g in groups)
    weak = {}
    if prior is not None:
        share = prior * np.diag(fit["covariance"])
        for k in np.nonzero(share > 0.5)[0]:
            weak[names[free[k]]] = (f"{names[free[k]]}: held by the prior (sigma "
                                    f"{1 / np.sqrt(prior[k]):g}); the data carry "
                                    f"{100 * (1 - share[k]):.0f} % of its information")
    observability = observability_indices(fit["whitened"])
    return EstimationResult(
        model=model, covariance=covariance, free=free, fixed_reasons=fixed_reasons,
        chi2=float(given), dof=int(round(red["total"])), joint_corrections=fit["v_q"],
        measurement_corrections=fit["v_m"], pose_statistic=fit["statistic"],
        outliers=excluded, outlier_reasons=outlier_reasons, iterations=iterations,
        status=fit["status"], message=fit["message"], observability=observability, start=start,
        correlated_pairs=_correlated_pairs(fit["covariance"], [names[i] for i in free]),
        variance_factors=variance, pose_weights=omega, weak=weak, warnings=warnings)


def _standardised(statistic: np.ndarray, redundancy: np.ndarray, m: int) -> np.ndarray:
    """Return each pose's residual over a robust scale: sqrt(w'Ww / r_i) / that of the median.

    The robust scale (the median pose's, against the median of chi2_m / m) makes the test
    independent of how right the given sigmas are: 3x too small sigmas do not turn the bulk
    into outliers, and a few gross poses do not hide behind an inflated variance factor.
    """
    ratio = statistic / np.maximum(redundancy, 1e-3)
    scale2 = max(np.median(ratio) / (stats.chi2.ppf(0.5, m) / m), 1e-300)
    return np.sqrt(ratio / scale2)


def _prior_diagonal(layout, free, prior_sigma):
    """Return the prior's information per free parameter (len(free),), or None without one."""
    if prior_sigma is None:
        return None
    sig = np.broadcast_to(np.asarray(prior_sigma, dtype=float), (layout.n_coefficients,))
    if np.any(sig <= 0) or not np.all(np.isfinite(sig)):
        raise ValueError(f"prior_sigma must be positive and finite, got {prior_sigma}")
    is_coeff = free < layout.n_coefficients
    diag = np.zeros(len(free))
    diag[is_coeff] = 1.0 / sig[free[is_coeff]] ** 2
    return diag


def _group_slices(m: int) -> dict[str, slice]:
    """Where each group's readings sit in a pose's readings (6 joints, then the measurement)."""
    out = {"joints": slice(0, 6), "positions": slice(6, 9)}
    if m == 6:
        out["rotations"] = slice(9, 12)
    return out


def _redundancy(lin: _Linearisation, meas: Measurements, covariance: np.ndarray) -> dict:
    """Return the redundancy of each pose and group, and T_gh = tr(R P_g R P_h) for the variance
    components.

    R is the redundancy matrix of all readings (v = -R e): R_ij = delta_ij G_i - U_i C V_j with
    G_i = S_i B_i' W_i B_i, U_i = S_i B_i' W_i A_i, V_j = omega_j A_j' W_j B_j and C the
    parameters' covariance. Its diagonal summed over the poses is the degrees of freedom of the
    fit (a parameter held only by the prior costs none); an excluded pose (omega 0) has
    redundancy m. T is exact without forming R (N x N blocks): the cross terms go through C.
    """
    n, m = lin.w.shape
    b = np.concatenate([lin.b_q, lin.b_m], axis=2)                  # (N, m, 6 + m)
    cov = np.zeros((n, 6 + m, 6 + m))
    cov[:, :6, :6] = meas.joint_covariance
    cov[:, 6:, 6:] = meas.measurement_covariance
    sbw = cov @ np.swapaxes(b, 1, 2) @ lin.weight                   # S B' W   (N, 6 + m, m)
    g_blocks = sbw @ b                                              # G_i
    u = sbw @ lin.a                                                 # U_i (N, 6 + m, P)
    v = lin.omega[:, None, None] * np.swapaxes(lin.a, 1, 2) @ lin.weight @ b   # V_i (N, P, 6+m)
    diag = g_blocks - (u @ covariance) @ v                          # R_ii
    kept = lin.omega > 0
    slices = _group_slices(m)
    out = {"pose": np.trace(diag, axis1=1, axis2=2)}
    for g, sl in slices.items():
        out[g] = float(np.trace(diag[kept][:, sl, sl], axis1=1, axis2=2).sum())
    out["total"] = sum(out[g] for g in slices)
    gk, uk, vk = g_blocks[kept], u[kept], v[kept]
    p = lin.a.shape[2]
    # Each group's rows of U and columns of V stacked over the poses: (N |g|, P) and (P, N |g|).
    u_rows = {g: np.ascontiguousarray(uk[:, sl, :]).reshape(-1, p) for g, sl in slices.items()}
    v_cols = {g: np.swapaxes(vk[:, :, sl], 0, 1).reshape(p, -1) for g, sl in slices.items()}
    f = {g: v_cols[g] @ u_rows[g] for g in slices}
    cf = {g: covariance @ f[g] for g in slices}
    # E_gh = sum_i V_i,g G_i,gh U_i,h, and its trace against C
    tr_ce = {}
    for g, sg in slices.items():
        for h, sh in slices.items():
            vg = np.swapaxes(vk[:, :, sg] @ gk[:, sg, sh], 0, 1).reshape(p, -1)
            tr_ce[(g, h)] = float(np.sum(covariance * (vg @ u_rows[h]).T))
    t = {}
    for g, sg in slices.items():
        for h, sh in slices.items():
            if (h, g) in t:
                t[(g, h)] = t[(h, g)]
                continue
            first = float(np.sum(gk[:, sg, sh] * np.swapaxes(gk[:, sh, sg], 1, 2)))
            t[(g, h)] = (first - tr_ce[(g, h)] - tr_ce[(h, g)]
                         + float(np.sum(cf[h] * cf[g].T)))
    out["T"] = t
    return out


def _variance_factors(fit: dict, meas: Measurements, red: dict, omega, factors,
                      kept: set[str]) -> dict:
    """One Helmert step for the groups' variance factors (sigma multipliers).

    With the covariances scaled by the current factors, the quadratic forms q_g = sum v_g' (P
    v)_g and T of `_redundancy` give the update theta = T^-1 q of each group's variance; for
    groups that do not share poses' residuals it is Forstner's q_g / r_g, and it stays right
    when they do (joint and camera noise both enter every pose's misclosure). When the groups
    cannot be told apart (too little redundancy, a variance that comes out negative, or one
    uncertain by more than 40 %), the doubtful group with the least redundancy (usually the
    joints, whose data sheet is the more trustworthy) goes back to its given sigma and into
    `kept`; the others are estimated without it.
    """
    out = dict(factors)
    while True:
        groups = [g for g in fit["numerator"] if g not in kept]
        for g in groups:
            if red[g] < 5:
                kept.add(g)
                out[g] = 1.0
        groups = [g for g in groups if g not in kept]
        if not groups:
            return out
        t = np.array([[red["T"][(g, h)] for h in groups] for g in groups])
        q = np.array([fit["numerator"][g] for g in groups])
        fixed = [g for g in fit["numerator"] if g in kept]
        # the kept groups' share of the quadratic forms, at their (fixed) variance
        q = q - np.array([sum(red["T"][(g, h)] for h in fixed) for g in groups])
        try:
            theta = np.linalg.solve(t, q)
            # relative: var(theta) = 2 theta^2 T^-1 at the scaled covariances
            relative_sd = np.sqrt(np.maximum(2 * np.diag(np.linalg.inv(t)), 0.0))
        except np.linalg.LinAlgError:
            relative_sd, theta = np.full(len(groups), np.inf), np.ones(len(groups))
        doubtful = [g for k, g in enumerate(groups) if theta[k] <= 0 or relative_sd[k] > 0.8]
        if doubtful:
            weakest = min(doubtful, key=lambda g: red[g])
            kept.add(weakest)
            out[weakest] = 1.0
            continue
        for g, th in zip(groups, theta):
            out[g] = float(np.clip(factors[g] * np.sqrt(th), 1e-3, 1e4))
        return out


def _variance_factor_sd(red: dict, factors: dict, kept: set[str]) -> dict:
    """Return the standard deviation of each estimated sigma factor: var(theta) = 2 T^-1."""
    groups = [g for g in factors if g not in kept]
    out = dict.fromkeys(factors, float("nan"))
    if groups:
        t = np.array([[red["T"][(g, h)] for h in groups] for g in groups])
        var = 2 * np.diag(np.linalg.pinv(t))
        for g, v in zip(groups, var):
            out[g] = float(factors[g] * 0.5 * np.sqrt(max(v, 0.0)))   # d f = f d theta / 2
    return out


def _group_numerators(meas: Measurements, v_q, v_m, omega) -> dict:
    """Return sum_i omega_i v_g' (S^-1 v)_g per group (at the covariances of meas)."""
    pq = np.einsum("nij,nj->ni", np.linalg.inv(meas.joint_covariance), v_q)
    pm = np.einsum("nij,nj->ni", np.linalg.inv(meas.measurement_covariance), v_m)
    kept = omega > 0
    out = {"joints": float(np.sum(omega[kept, None] * v_q[kept] * pq[kept])),
           "positions": float(np.sum(omega[kept, None] * v_m[kept, :3] * pm[kept, :3]))}
    if v_m.shape[1] == 6:
        out["rotations"] = float(np.sum(omega[kept, None] * v_m[kept, 3:] * pm[kept, 3:]))
    return out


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


def _solve(model, meas: Measurements, free, prior, max_iterations, omega, v_q=None, v_m=None,
           tolerance: float = 1e-3, lam: float = 1e-3):
    """Levenberg-Marquardt on the reduced cost at fixed covariances and pose weights.

    Converged when the Gauss-Newton step left is below `tolerance` in sigma units (its
    Mahalanobis length sqrt(g' N^-1 g) in the metric of the estimate), or when no step can
    lower the cost any more while that length is below 100 x tolerance.
    """
    layout = model.layout
    n, m = len(meas), meas.size
    prior_inv = None if prior is None else np.diag(prior)
    is_coeff = free < layout.n_coefficients

    def prior_offset(mod):
        """Return p - p0 over the free parameters (zero where there is no prior)."""
        if prior_inv is None:
            return None
        out = np.zeros(len(free))
        out[is_coeff] = mod.joint_error_coefficients.reshape(-1)[free[is_coeff]]
        return out

    v_q = np.zeros((n, 6)) if v_q is None else v_q
    v_m = np.zeros((n, m)) if v_m is None else v_m
    lin = _linearise(model, meas, v_q, v_m, free, prior_inv, prior_offset(model), omega)
    status, message, it = "max_iterations", "iteration limit reached", 0
    for it in range(1, max_iterations + 1):
        a_w, w_w = lin.whitened()
        normal, grad = a_w.T @ a_w, a_w.T @ w_w
        if prior_inv is not None:
            normal = normal + prior_inv
            grad = grad + prior_inv @ prior_offset(model)
        try:
            newton = linalg.solve(normal, grad, assume_a="pos")
        except (linalg.LinAlgError, ValueError):
            newton = np.linalg.lstsq(normal, grad, rcond=None)[0]
        decrement = float(np.sqrt(max(grad @ newton, 0.0)))
        if decrement < tolerance:
            status, message = "converged", (f"step left {decrement:.1e} sigma after "
                                            f"{it - 1} iterations")
            it -= 1
            break
        accepted = False
        while lam < 1e12:
            damped = normal + lam * np.diag(np.diag(normal))
            dp = -linalg.solve(damped, grad, assume_a="pos")
            delta = np.zeros(layout.n_parameters)
            delta[free] = dp
            cand = model.retract(delta)
            cand_vq, cand_vm = lin.corrections(meas, lin.w + lin.a @ dp)
            cand_lin = _linearise(cand, meas, cand_vq, cand_vm, free, prior_inv,
                                  prior_offset(cand), omega)
            if np.isfinite(cand_lin.cost) and cand_lin.cost <= lin.cost * (1 + 1e-12):
                accepted = True
                break
            lam *= 10
        if not accepted:
            if decrement < 100 * tolerance:
                status, message = "converged", (f"at the cost's floor, step left "
                                                f"{decrement:.1e} sigma")
            else:
                status, message = "stalled", (f"no step lowered the cost with {decrement:.2g} "
                                              "sigma left (lambda exhausted)")
            break
        model, v_q, v_m, lin = cand, cand_vq, cand_vm, cand_lin
        lam = max(lam / 10, 1e-9)
    whitened, _ = lin.whitened()
    normal = whitened.T @ whitened
    if prior_inv is not None:
        normal = normal + prior_inv
    statistic = np.einsum("ni,nij,nj->n", lin.w, lin.weight, lin.w)
    return {"model": model, "covariance": linalg.inv(normal), "iterations": it,
            "status": status, "message": message, "whitened": whitened, "v_q": v_q, "v_m": v_m,
            "statistic": statistic, "lin": lin, "lam": lam,
            "numerator": _group_numerators(meas, v_q, v_m, omega)}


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
