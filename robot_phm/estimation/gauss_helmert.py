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

The parts live beside this module: measurements.py (the readings), linearisation.py (Pope's
misclosure), solver.py (the LM step and the prior), variance.py (the variance components),
robust.py (the Huber weights and gross outliers), identifiability.py (which parameters the data
identify); `estimate` runs them in order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model.error_model import JointErrorModel
from ..model.gauge import structural_gauge
from ..model.layout import ParameterLayout
from .identifiability import check_spread, correlated_pairs, identifiable, weak_parameters
from .initial import initial_transforms
from .measurements import (DEFAULT_SIGMA_JOINT, DEFAULT_SIGMA_POSITION, DEFAULT_SIGMA_ROTATION,
                           GROUPS, Measurements)
from .observability import observability_indices
from .robust import (outlier_reasons, robust_limits, robust_warnings, robust_weights,
                     standardised, weights_settled)
from .solver import (PRIOR_SIGMA, cramer_rao_covariance, prior_diagonal, solve,
                     systematic_covariance, systematic_visibility, whitened_jacobian_blocks)
from .variance import redundancy, variance_factor_sd, variance_factors

__all__ = ["DEFAULT_SIGMA_JOINT", "DEFAULT_SIGMA_POSITION", "DEFAULT_SIGMA_ROTATION", "GROUPS",
           "PRIOR_SIGMA", "EstimationResult", "Measurements", "cramer_rao_covariance", "estimate",
           "fit_transforms", "whitened_jacobian_blocks"]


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
    rounds: int = 1                                 # fits of the reweighting (robust, variance)
    # (P, P) the parameters' share of the readings' systematic modes (None without them); the
    # covariance above is the random part alone
    systematic_covariance: np.ndarray | None = None
    # (chi2 the modes add that the parameters cannot absorb, their whole chi2), at 1 sd each
    systematic_visibility: tuple[float, float] | None = None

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
    model = start = _start_model(meas, model, robot, layout, initialise)
    free, fixed_reasons = _free_parameters(model, meas, rank_tolerance)
    prior = prior_diagonal(model.layout, free, prior_sigma)
    limits = robust_limits(meas.size, len(meas), huber_quantile=huber_quantile,
                           outlier_alpha=outlier_alpha, gross_factor=gross_factor)
    rounds = _reweighted_fit(model, meas, free, prior, max_iterations, limits,
                             variance_components=variance_components, robust=robust)
    return _result(rounds, meas, start, free, fixed_reasons, prior, limits[1],
                   variance_components=variance_components, gross_factor=gross_factor,
                   outlier_alpha=outlier_alpha)


def fit_transforms(measurements: Measurements, robot) -> JointErrorModel:
    """Return the nominal arm (no joint errors) with camera_from_base and flange_from_target
    fitted to these readings by the same implicit-loop cost: what the arm predicts before any
    calibration, with the rig registered as well as these data allow (a point target's
    orientation is not seen and stays at the closed-form start)."""
    layout = ParameterLayout(0, np.zeros(robot.n_joints), np.ones(robot.n_joints))
    start = _start_model(measurements, None, robot, layout, True)
    n_c = layout.n_coefficients
    free = np.arange(n_c, n_c + (12 if measurements.kind == "pose" else 9))
    fit = solve(start, measurements, free, None, 100, np.ones(len(measurements)))
    return fit["model"]


def _start_model(meas: Measurements, model, robot, layout, initialise: bool) -> JointErrorModel:
    """Return the model to start from (and to report as the start): the given model, or the nominal
    one of robot and layout; with `initialise`, camera_from_base and flange_from_target from the
    closed-form fit on nominal kinematics and the coefficients from zero."""
    if model is None:
        if robot is None or layout is None:
            raise ValueError("estimate needs a start model, or robot and layout")
        model = JointErrorModel.nominal(robot, layout)
    if initialise:
        x0, z0 = initial_transforms(model.robot, meas.joints, meas.measured)
        model = JointErrorModel.nominal(model.robot, model.layout, x0, z0)
    return model


def _free_parameters(model, meas: Measurements, rank_tolerance: float):
    """Return (the free parameters' indices, {name: why} of the fixed ones): the gauge of a 6-D
    loop is fixed, and so is what these data cannot identify."""
    layout = model.layout
    names = layout.names()
    fixed_reasons: dict[str, str] = {}
    candidates = np.arange(layout.n_parameters)
    gauge = structural_gauge(model.robot, layout, meas.kind)
    fixed_reasons.update({names[i]: why for i, why in gauge.reasons.items()})
    candidates = np.setdiff1d(candidates, gauge.indices)
    check_spread(meas, layout)
    if len(meas) * meas.size < len(candidates):
        raise ValueError(f"{len(meas)} poses give {len(meas) * meas.size} equations, fewer than "
                         f"the {len(candidates)} parameters of order {layout.order}; "
                         f"measure more poses or lower the order")
    free, dropped = identifiable(model, meas, candidates, rank_tolerance)
    for i in dropped:
        fixed_reasons[names[i]] = (f"{names[i]}: not identifiable from these data (its effect "
                                   f"is below {rank_tolerance:g} of the strongest parameter's, "
                                   "or a combination of others; pivoted QR in physical units)")
    return free, fixed_reasons


@dataclass
class _Rounds:
    """Where the rounds of reweighting ended: the last fit and its redundancy, the variance
    factors it was made with (used) and the next ones, the groups kept at their given sigma,
    the pose weights and the iterations of all fits."""

    fit: dict
    red: dict
    used: dict
    factors: dict
    kept: set
    omega: np.ndarray
    iterations: int
    rounds: int = 1
    kept_reasons: dict = field(default_factory=dict)


def _reweighted_fit(model, meas: Measurements, free, prior, max_iterations: int, limits, *,
                    variance_components: bool, robust: bool) -> _Rounds:
    """Fit, then re-estimate the pose weights and the variance factors, until both hold.

    While the weights and factors still move, each fit stops at 0.05 sigma; once they hold,
    one more round converges to 1e-3 sigma.
    """
    huber, gross = limits
    groups = [g for g in GROUPS if g != "rotations" or meas.size == 6]
    factors = dict.fromkeys(groups, 1.0)
    kept: set[str] = set()              # groups whose factor these data cannot estimate
    reasons: dict[str, str] = {}
    omega = np.ones(len(meas))
    iterations, fit, red, rounds = 0, None, None, 0
    strict = not (robust or variance_components)
    for _round in range(20):
        rounds += 1
        used = factors                  # the factors this round's fit is made with
        scaled = meas.scaled(factors)
        fit = solve(model, scaled, free, prior, max_iterations, omega,
                    fit["v_q"] if fit else None, fit["v_m"] if fit else None,
                    tolerance=1e-3 if strict else 5e-2, lam=fit["lam"] if fit else 1e-3)
        model, iterations = fit["model"], iterations + fit["iterations"]
        red = redundancy(fit["lin"], scaled, fit["covariance"])
        changed = False
        if robust:
            new_omega = robust_weights(standardised(fit["statistic"], red["pose"], meas.size),
                                       huber, gross)
            changed = not weights_settled(new_omega, omega)
            omega = new_omega
        if variance_components:
            if _round < 3:              # decide what is separable once the weights settled
                kept, reasons = set(), {}
            new = variance_factors(fit, scaled, red, omega, factors, kept, reasons)
            # settled: every factor moves by less than 1 %, or a quarter of its own uncertainty
            sd = variance_factor_sd(red, new, kept)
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
        fit = solve(model, scaled, free, prior, max_iterations, omega, fit["v_q"], fit["v_m"],
                    lam=fit["lam"])
        iterations, rounds = iterations + fit["iterations"], rounds + 1
        red = redundancy(fit["lin"], scaled, fit["covariance"])
    return _Rounds(fit, red, used, factors, kept, omega, iterations, rounds, reasons)


def _result(rounds: _Rounds, meas: Measurements, start, free, fixed_reasons, prior,
            gross: float, *, variance_components: bool, gross_factor: float,
            outlier_alpha: float) -> EstimationResult:
    """Gather the last fit, its outliers, variance factors and weak parameters."""
    fit, red, omega = rounds.fit, rounds.red, rounds.omega
    layout = fit["model"].layout
    names = layout.names()
    excluded = omega == 0
    s = standardised(fit["statistic"], red["pose"], meas.size)
    covariance = np.zeros((layout.n_parameters, layout.n_parameters))
    covariance[np.ix_(free, free)] = fit["covariance"]
    systematic, visibility = None, None
    if meas.systematic is not None:
        systematic = np.zeros_like(covariance)
        systematic[np.ix_(free, free)] = systematic_covariance(fit["lin"], fit["covariance"],
                                                               meas.systematic)
        visibility = systematic_visibility(fit["lin"], fit["covariance"], meas.systematic)
    groups = list(rounds.factors)
    kept = rounds.kept if variance_components else set(rounds.factors)
    factor_sd = variance_factor_sd(red, rounds.factors, kept)
    variance = {}
    for g in groups:
        sd = factor_sd[g]
        variance[g] = {"factor": float(rounds.factors[g]),
                       "factor_sd": None if not np.isfinite(sd) else sd,
                       "redundancy": float(red[g]),
                       "estimated": bool(variance_components and g not in rounds.kept)}
        if not variance_components:
            variance[g]["kept_because"] = "variance components were not estimated"
        elif g in rounds.kept:
            variance[g]["kept_because"] = rounds.kept_reasons.get(g, "")
    # chi2 against the given sigmas over the redundancy: the overall variance factor.
    given = sum(fit["numerator"][g] * rounds.used[g] ** 2 for g in groups)
    return EstimationResult(
        model=fit["model"], covariance=covariance, free=free, fixed_reasons=fixed_reasons,
        chi2=float(given), dof=int(round(red["total"])), joint_corrections=fit["v_q"],
        measurement_corrections=fit["v_m"], pose_statistic=fit["statistic"],
        outliers=excluded,
        outlier_reasons=outlier_reasons(s, fit["statistic"], red["pose"], excluded, gross,
                                        gross_factor=gross_factor,
                                        outlier_alpha=outlier_alpha),
        iterations=rounds.iterations, rounds=rounds.rounds, status=fit["status"],
        message=fit["message"],
        observability=observability_indices(fit["whitened"]), start=start,
        correlated_pairs=correlated_pairs(fit["covariance"], [names[i] for i in free]),
        variance_factors=variance, pose_weights=omega,
        weak=weak_parameters(prior, fit["covariance"], names, free),
        warnings=robust_warnings(omega), systematic_covariance=systematic,
        systematic_visibility=visibility)
