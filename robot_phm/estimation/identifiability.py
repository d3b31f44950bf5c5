"""Which parameters these data can identify: judged on the whitened Jacobian in physical units
(every parameter at 1 mm or 1 mrad), so a column whose whole effect is below the noise is not
kept just because it is independent of the others; joints spread enough for their terms; pairs
that the fit cannot tell apart.
"""

from __future__ import annotations

import numpy as np
from scipy import linalg

from .linearisation import linearise
from .measurements import Measurements


def identifiable(model, meas: Measurements, candidates: np.ndarray, tolerance: float):
    """Return (kept, dropped) among candidate columns by pivoted QR on the whitened Jacobian.

    Columns are in physical units (every parameter, m or rad, at the same 1e-3: what a 1 mm or
    1 mrad error does to the whitened residuals), not normalised: a parameter whose whole effect
    is a thousandth of the strongest one's is not identifiable from these data, however
    independent of the others its direction is.
    """
    lin = linearise(model, meas, np.zeros_like(meas.joints),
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


def check_spread(meas: Measurements, layout) -> None:
    """Raise if a joint is exercised at too few distinct angles to carry its Chebyshev terms."""
    need = 2 * layout.order + 2
    if layout.order == 0:
        return
    for j in range(meas.joints.shape[1]):
        distinct = len(np.unique(np.round(meas.joints[:, j], 3)))
        if distinct < need:
            raise ValueError(f"joint {j + 1} is measured at {distinct} distinct angles; order "
                             f"{layout.order} needs at least {need} well spread angles")


def correlated_pairs(cov: np.ndarray, names: list[str], threshold: float = 0.95):
    sd = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
    corr = cov / np.outer(sd, sd)
    i, j = np.nonzero(np.triu(np.abs(corr) > threshold, k=1))
    pairs = [(names[a], names[b], float(corr[a, b])) for a, b in zip(i, j)]
    return sorted(pairs, key=lambda p: -abs(p[2]))


def weak_parameters(prior, covariance: np.ndarray, names: list[str], free) -> dict[str, str]:
    """Return {name: why} of the free parameters held mostly by the prior (it carries over half
    of their information)."""
    weak = {}
    if prior is not None:
        share = prior * np.diag(covariance)
        for k in np.nonzero(share > 0.5)[0]:
            weak[names[free[k]]] = (f"{names[free[k]]}: held by the prior (sigma "
                                    f"{1 / np.sqrt(prior[k]):g}); the data carry "
                                    f"{100 * (1 - share[k]):.0f} % of its information")
    return weak
