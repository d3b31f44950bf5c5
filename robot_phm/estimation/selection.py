"""Which model the data support: the Chebyshev order and the prior's strength on the
angle-dependent terms, chosen by prediction on poses left out (k-fold over poses).

Six components x (K + 1) terms x n joints quickly exceed what 30-60 poses carry: an order-2
model of a 6-joint arm has 102 free parameters, fits its own poses well and predicts others
worse than the nominal arm (METHOD.md, "Beyond the data"). Each candidate is fitted on k - 1
folds, with the camera and target transforms fitted again from those poses alone, and scored by
the position RMS at the fold it never saw; the simplest candidate within one standard error of
the lowest RMS wins (`one_standard_error`). The prior's strength is the shrinkage a ridge fit
would have: a tight prior on the angle-dependent terms (T_k, k >= 1) keeps only what the data
insist on, so which joints and components carry angle dependence follows from the data softly,
term by term.

The candidates and their scores travel with the result (scikit-learn's cv_results_), so a user
sees why; model.json keeps them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.layout import layout_from_data
from .gauss_helmert import estimate
from .measurements import Measurements
from .solver import PRIOR_SIGMA

ORDERS = (0, 1, 2, 3)
# Prior sigma (m or rad per unit Chebyshev term) of the angle-dependent terms: from none (the
# constant terms' physically generous 10 mm / 10 mrad) down to a few um over the range.
ANGLE_PRIOR_SIGMAS = (PRIOR_SIGMA, 1e-4, 3e-5, 1e-5, 3e-6)
FOLDS = 5


@dataclass(frozen=True)
class Candidate:
    """One model to try: Chebyshev order K and the prior sigma of its T_k, k >= 1 terms."""

    order: int
    angle_prior_sigma: float = PRIOR_SIGMA

    @property
    def label(self) -> str:
        if self.order == 0:
            return "K=0"
        return f"K={self.order}, prior {self.angle_prior_sigma:g}"

    def prior_sigma(self, layout) -> np.ndarray:
        """Return the prior sigma of every coefficient (n_coefficients,) on `layout`."""
        sigma = np.full(layout.coefficient_shape, PRIOR_SIGMA)
        sigma[..., 1:] = self.angle_prior_sigma
        return sigma.reshape(-1)

    def to_dict(self) -> dict:
        return {"order": self.order, "angle_prior_sigma": self.angle_prior_sigma}

    @classmethod
    def from_dict(cls, data: dict) -> "Candidate":
        sigma = data.get("angle_prior_sigma")
        return cls(int(data["order"]), PRIOR_SIGMA if sigma is None else float(sigma))


def candidates(orders=ORDERS, sigmas=ANGLE_PRIOR_SIGMAS) -> list[Candidate]:
    """Return the candidates, simplest first: K = 0, then each order with each prior."""
    return [Candidate(k, s) for k in orders for s in (sigmas if k else (PRIOR_SIGMA,))]


def kfold(n: int, folds: int = FOLDS, seed: int = 0) -> list[np.ndarray]:
    """Return `folds` disjoint index sets (the held-out poses) covering range(n), shuffled."""
    if n < 2 * folds:
        raise ValueError(f"{n} poses are fewer than the {2 * folds} that choosing the model "
                         f"by {folds}-fold cross-validation needs; measure more poses or give "
                         "the order (--order K)")
    perm = np.random.default_rng(seed).permutation(n)
    return [np.sort(perm[i::folds]) for i in range(folds)]


def _points(measured) -> np.ndarray:
    return measured[:, :3, 3] if np.ndim(measured) == 3 else measured


def fit_candidate(meas: Measurements, robot, candidate: Candidate, *, compliance: bool = False,
                  **kwargs):
    """Return the EstimationResult of one candidate on `meas` (its layout from these data)."""
    layout = layout_from_data(meas.joints, candidate.order, compliance=compliance)
    return estimate(meas, robot=robot, layout=layout, prior_sigma=candidate.prior_sigma(layout),
                    **kwargs)


@dataclass
class Selection:
    """The chosen candidate and the table it was chosen from (one row per candidate)."""

    chosen: Candidate
    table: list[dict]
    folds: int

    def to_dict(self) -> dict:
        return {"rule": f"the simplest model within one standard error of the lowest position "
                        f"RMS on poses left out ({self.folds}-fold over poses, camera and "
                        "target transforms fitted again in each fold)",
                "chosen": self.chosen.to_dict(), "label": self.chosen.label,
                "folds": self.folds, "candidates": self.table}


def select_model(meas: Measurements, robot, *, compliance: bool = False,
                 options: list[Candidate] | None = None, folds: int = FOLDS, seed: int = 0,
                 **kwargs) -> Selection:
    """Return the candidate with the lowest cross-validated position RMS (m) on `meas`.

    A candidate that cannot be fitted on a fold (too few equations for its parameters, a joint
    that does not move) is listed with the reason and not chosen; K = 0 always can be.
    """
    options = candidates() if options is None else options
    held_out = kfold(len(meas), folds, seed)
    points = _points(meas.measured)
    # The folds' fits weigh the groups as one full fit estimated them (their variance
    # components are not estimated again on each fold: 3-5x fewer solves, the same choice).
    reference = fit_candidate(meas, robot, Candidate(0), compliance=compliance, **kwargs)
    scaled = meas.scaled({g: v["factor"] for g, v in reference.variance_factors.items()})
    kwargs = {**kwargs, "variance_components": False}
    table, squared = [], {}
    for cand in options:
        row = {**cand.to_dict(), "label": cand.label}
        parts = []
        try:
            for test in held_out:
                train = np.setdiff1d(np.arange(len(meas)), test)
                fit = fit_candidate(scaled.subset(train), robot, cand, compliance=compliance,
                                    **kwargs)
                predicted = fit.model.camera_from_target(meas.joints[test])[:, :3, 3]
                parts.append(np.sum((predicted - points[test]) ** 2, axis=1))
        except ValueError as exc:
            row.update(cv_rms_m=None, reason=str(exc))
            table.append(row)
            continue
        order = np.argsort(np.concatenate(held_out))
        squared[cand] = np.concatenate(parts)[order]          # per pose, in pose order
        row.update(cv_rms_m=float(np.sqrt(squared[cand].mean())),
                   parameters=int(len(fit.free)))
        table.append(row)
    if not squared:
        raise ValueError("no candidate model could be fitted on the folds: "
                         + "; ".join(f"{r['label']}: {r['reason']}" for r in table))
    chosen = one_standard_error(squared)
    for row in table:
        row["chosen"] = row["label"] == chosen.label
    return Selection(chosen, table, folds)


def one_standard_error(squared: dict) -> Candidate:
    """Return the simplest candidate whose cross-validated squared error is within one
    standard error of the best's (the differences paired by pose).

    Simpler: a lower order, then a tighter prior. The best's lead over a simpler candidate is
    often noise of the folds; inside the data the two predict alike, but beyond it the
    simpler one extrapolates less (the bench: `robot-phm bench generalization`)."""
    best = min(squared, key=lambda c: squared[c].mean())
    for cand in sorted(squared, key=lambda c: (c.order, c.angle_prior_sigma)):
        lead = squared[cand] - squared[best]
        if lead.mean() <= lead.std(ddof=1) / np.sqrt(len(lead)):
            return cand
    return best
