"""Slow wear over many assessments: a trend test on the predictions since the baseline.

A single comparison against the baseline sees the wear of one loop against the noise of two fits.
The wear of many loops lines up: the predictions move along one direction at a steady rate.
With each assessment's predictions at the loop's poses brought to the baseline's (rig fitted out,
see change.py) and whitened by one fit's covariance, x_t = a + b t + e_t with e_t ~ N(0, I)
for the baseline (x = 0) and the later ones alike; the least-squares slope b has covariance
I / S_tt (S_tt = sum (t - mean t)^2), so y = sqrt(S_tt) b is N(0, I) when nothing drifts, and
the arm's omnibus and single-cause tests of change.py apply to it unchanged. S_tt grows with the
cube of the span, so a steady wear stands out of the noise sooner than in any one comparison.
"""

from __future__ import annotations

import numpy as np

from ..model import loop_residual
from .change import (Fit, _align_rig, _arm_decision, _noise_scale, orthonormal,
                     rig_indices, _size, Whitening)

DEFAULT_WINDOW = 20         # assessments after the baseline the trend looks at
# The trend test runs after every loop, so its alpha is its false alarms per loop: 0.01 would sit
# on a budget of one per 100 loops; half of it costs a steady wear about half a loop of delay
# (2 um of mean TCP error per loop, one set of 30 of the bench's drift runs: found in a median
# of 6 loops at 0.005 and 5.5 at 0.01, 90 % within 7 at both).
DEFAULT_DRIFT_ALPHA = 0.005


def drift_test(baseline: Fit, series: list[tuple[float, Fit]], q, *, baseline_hours: float,
               sigma_position: float = 2e-5, sigma_rotation: float = 2.5e-4,
               alpha: float = DEFAULT_DRIFT_ALPHA, window: int = DEFAULT_WINDOW) -> dict:
    """Test for a steady change since the baseline; series: (hours, fit) after it, oldest first.

    Uses the baseline and the last `window` of the series. Returns a JSON-able dict: the number
    of assessments used, and with at least two after the baseline the statistic, dof, p_value,
    drifting (p < alpha), the rate as RMS target position change per hour with its 95 % interval,
    and the single causes ranked; else status "not enough data".
    """
    q = np.asarray(q, dtype=float)
    used = series[-window:] if window > 0 else list(series)
    out: dict = {"assessments": len(used) + 1, "window": window, "alpha": alpha}
    if len(used) < 2:
        return {**out, "status": "not enough data", "drifting": False,
                "message": f"{len(used) + 1} assessment(s) since the baseline; a trend needs 3"}
    hours = np.array([baseline_hours] + [h for h, _ in used], dtype=float)
    if np.ptp(hours) <= 0:
        return {**out, "status": "not enough data", "drifting": False,
                "message": "the assessments carry no spread in time"}
    layout = baseline.model.layout
    n = len(q)
    res0 = loop_residual(baseline.model, q, baseline.model.camera_from_target(q))
    j0 = res0.d_parameters.reshape(6 * n, -1)
    white = Whitening.of(j0 @ baseline.covariance @ j0.T,
                          _noise_scale(n, sigma_position, sigma_rotation))
    gaps = [np.zeros((n, 6))]
    for _, fit in used:
        _, f, _ = _align_rig(baseline.model, q, fit.model.camera_from_target(q), white.w)
        gaps.append(f)
    gaps = np.array(gaps)                                   # (T, N, 6)
    wj = white.w @ j0
    g_rig = white.w @ j0[:, rig_indices(layout)]
    q_rig = orthonormal(g_rig)
    tt = hours - hours.mean()
    s_tt = float(tt @ tt)
    slope_f = np.einsum("t,tnm->nm", tt, gaps) / s_tt      # (N, 6) per hour
    y = white.w @ (slope_f.reshape(-1) * np.sqrt(s_tt))
    y -= q_rig @ (q_rig.T @ y)
    # Whitened by the baseline's covariance alone: the noise scale is the baseline's estimate,
    # on its redundancy (not twice it, as for the sum of two fits' covariances in change.py).
    arm = _arm_decision(layout, wj, g_rig, y, alpha, baseline.noise_dof or None)
    arm.pop("rig_rank"), arm.pop("top_basis")
    size = _size(slope_f * np.sqrt(s_tt), g_rig, white)
    scale = 1.0 / np.sqrt(s_tt)
    return {**out, "status": "tested", **arm, "drifting": arm["changed"],
            "span_hours": float(np.ptp(hours)),
            "rate_rms_m_per_hour": size["size_rms_m"] * scale,
            "rate_rms_95_m_per_hour": [v * scale for v in size["size_rms_95_m"]]}


def remaining_life(hours, values, threshold: float) -> dict:
    """Return the hours until `values` (e.g. mean error, m) reach `threshold`, with a band.

    Theil-Sen slope over (hours, values) and its 95 % interval; the band is the time at the
    interval's ends from the latest value. "not enough data" below 3 points or without spread in
    time; "no significant wear" when the interval includes zero or a negative rate.
    """
    from scipy.stats import theilslopes

    hours, values = np.asarray(hours, dtype=float), np.asarray(values, dtype=float)
    out = {"threshold": threshold, "hours": None, "hours_95": None}
    if len(values) < 3 or np.ptp(hours) <= 0:
        return {**out, "status": "not enough data",
                "message": f"{len(values)} assessment(s); remaining life needs 3 over time"}
    slope, _, low, high = theilslopes(values, hours)
    out.update({"rate_per_hour": float(slope), "rate_per_hour_95": [float(low), float(high)]})
    gap = threshold - values[-1]
    if gap <= 0:
        return {**out, "status": "reached", "hours": 0.0, "hours_95": [0.0, 0.0],
                "message": "the threshold is reached"}
    if low <= 0:
        return {**out, "status": "no significant wear",
                "message": "no significant wear (the rate's 95 % interval includes zero)"}
    return {**out, "status": "estimated", "hours": float(gap / slope) if slope > 0 else None,
            "hours_95": [float(gap / high), float(gap / low)],
            "message": duration_text(gap / slope, (gap / high, gap / low))}


def duration_text(hours: float, band: tuple[float, float]) -> str:
    """Return "1.2 h (95 % 0.8-1.9 h)": two significant digits in the unit of the value
    (min below 1 h, h below 3 days, else days), never more precision than that."""
    unit, per = ("min", 1 / 60) if hours < 1 else ("h", 1.0) if hours < 72 else ("days", 24.0)

    def two(v: float) -> str:
        v = float(f"{v / per:.2g}")
        return f"{v:.0f}" if v >= 10 else f"{v:g}"
    return f"{two(hours)} {unit} (95 % {two(band[0])}-{two(band[1])} {unit})"
