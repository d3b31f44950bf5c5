"""The robust loss: Huber weights on each pose's standardised residual (IRLS), so that a handful
of bad poses lose their pull without rounds of exclusion; gross outliers (far beyond the robust
scale) are excluded, each with its reason.
"""

from __future__ import annotations

import numpy as np
from scipy import stats


def standardised(statistic: np.ndarray, redundancy: np.ndarray, m: int) -> np.ndarray:
    """Return each pose's residual over a robust scale: sqrt(w'Ww / r_i) / that of the median.

    The robust scale (the median pose's, against the median of chi2_m / m) makes the test
    independent of how right the given sigmas are: 3x too small sigmas do not turn the bulk
    into outliers, and a few gross poses do not hide behind an inflated variance factor.
    """
    ratio = statistic / np.maximum(redundancy, 1e-3)
    scale2 = max(np.median(ratio) / (stats.chi2.ppf(0.5, m) / m), 1e-300)
    return np.sqrt(ratio / scale2)


def robust_limits(m: int, n: int, *, huber_quantile: float, outlier_alpha: float,
                  gross_factor: float) -> tuple[float, float]:
    """Return (the Huber kink, the gross-outlier limit) on the standardised residual of a pose
    with m residual rows among n poses."""
    huber = np.sqrt(stats.chi2.ppf(huber_quantile, m) / m)
    gross = np.sqrt(gross_factor * stats.chi2.ppf(1 - outlier_alpha / n, m) / m)
    return huber, gross


def robust_weights(s: np.ndarray, huber: float, gross: float) -> np.ndarray:
    """Return each pose's weight (N,): 1 inside the kink, huber / s beyond it, 0 past gross."""
    return np.where(s > gross, 0.0, np.minimum(1.0, huber / np.maximum(s, 1e-12)))


def weights_settled(new: np.ndarray, old: np.ndarray) -> bool:
    """Return whether no pose crossed the gross limit and weights moved for under 1 % of poses."""
    return not (bool(np.any((new == 0) != (old == 0)))
                or np.mean(np.abs(new - old) > 0.05) > 0.01)


def outlier_reasons(s: np.ndarray, statistic: np.ndarray, pose_redundancy: np.ndarray,
                    excluded: np.ndarray, gross: float, *, gross_factor: float,
                    outlier_alpha: float) -> dict[int, str]:
    """Return {pose: why it was excluded} for the excluded poses."""
    return {int(i): (f"pose {i}: standardised residual {s[i]:.1f} (statistic "
                     f"{statistic[i]:.1f} over redundancy {pose_redundancy[i]:.2f}) > "
                     f"{gross:.1f}, the gross-outlier limit ({gross_factor:g} x the chi2 "
                     f"quantile {1 - outlier_alpha:g} family-wise); excluded")
            for i in np.nonzero(excluded)[0]}


def robust_warnings(omega: np.ndarray) -> list[str]:
    """Return warnings when many poses were excluded or downweighted."""
    excluded, n = omega == 0, len(omega)
    warnings = []
    if excluded.mean() > 0.03:
        warnings.append(f"{excluded.sum()} of {n} poses ({100 * excluded.mean():.0f} %) "
                        "are gross outliers: check the instrument, the robot model and the units "
                        "before trusting this fit")
    downweighted = int(np.sum((omega > 0) & (omega < 1)))
    if downweighted > 0.2 * n:
        warnings.append(f"{downweighted} poses downweighted by the robust loss: the noise is not "
                        "Gaussian or the model misses an effect")
    return warnings
