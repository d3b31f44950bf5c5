"""Observability indices of a whitened, reduced identification Jacobian (METHOD.md section 3)."""

from __future__ import annotations

import numpy as np


def observability_indices(whitened_jacobian: np.ndarray) -> dict[str, float]:
    """Return O1..O5 and the condition number of a whitened (m, L) Jacobian, columns scaled.

    O1 = (prod s)^(1/L) / sqrt(m), O2 = s_L / s_1, O3 = s_L, O4 = s_L^2 / s_1 (noise
    amplification), O5 = 1 / sum(1 / s); condition = s_1 / s_L. Columns are scaled to unit norm
    first so that metres and radians do not mix.
    """
    jac = np.asarray(whitened_jacobian, dtype=float)
    m, n_cols = jac.shape
    if n_cols == 0:
        return {k: float("nan") for k in ("O1", "O2", "O3", "O4", "O5", "condition")}
    norms = np.linalg.norm(jac, axis=0)
    s = np.linalg.svd(jac / np.where(norms > 0, norms, 1.0), compute_uv=False)
    s_min = max(s[-1], 1e-300)
    return {
        "O1": float(np.exp(np.mean(np.log(np.maximum(s, 1e-300)))) / np.sqrt(m)),
        "O2": float(s_min / s[0]),
        "O3": float(s_min),
        "O4": float(s_min ** 2 / s[0]),
        "O5": float(1.0 / np.sum(1.0 / np.maximum(s, 1e-300))),
        "condition": float(s[0] / s_min),
    }
