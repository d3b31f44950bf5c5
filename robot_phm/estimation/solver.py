"""Levenberg-Marquardt on the reduced cost at fixed covariances and pose weights, with the weak
Gaussian prior on the joint-error coefficients; the Cramer-Rao bound and the whitened Jacobian.

The reduced cost is sum_i omega_i w_i' W_i w_i (+ the prior's p' S_p^-1 p); each step
linearises again at the corrected readings (linearisation.py).
"""

from __future__ import annotations

import numpy as np
from scipy import linalg

from ..model.error_model import JointErrorModel
from .linearisation import linearise
from .measurements import Measurements
from .variance import group_numerators

# Prior standard deviation of every joint-error coefficient (m or rad): physically generous.
PRIOR_SIGMA = 1e-2


def prior_diagonal(layout, free, prior_sigma):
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


def solve(model, meas: Measurements, free, prior, max_iterations, omega, v_q=None, v_m=None,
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

    v_q = np.zeros(meas.joints.shape) if v_q is None else v_q
    v_m = np.zeros((n, m)) if v_m is None else v_m
    lin = linearise(model, meas, v_q, v_m, free, prior_inv, prior_offset(model), omega)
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
            status, message = "converged", (f"the Gauss-Newton step left moves the parameters "
                                            f"by {decrement:.1e} sigma, below {tolerance:g}")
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
            cand_lin = linearise(cand, meas, cand_vq, cand_vm, free, prior_inv,
                                  prior_offset(cand), omega)
            if np.isfinite(cand_lin.cost) and cand_lin.cost <= lin.cost * (1 + 1e-12):
                accepted = True
                break
            lam *= 10
        if not accepted:
            if decrement < 100 * tolerance:
                status, message = "converged", (f"at the cost's floor: no step lowers it, and "
                                                f"the one left is {decrement:.1e} sigma")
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
            "numerator": group_numerators(meas, v_q, v_m, omega)}


def systematic_covariance(lin, covariance: np.ndarray, modes: np.ndarray) -> np.ndarray:
    """Return the free parameters' covariance (P_free, P_free) from errors all readings share.

    Schmidt's consider covariance: a mode's shift dy of the readings moves the misclosure by
    B_m dy and the converged estimate by -N^-1 A' omega W B_m dy (N^-1 = `covariance`, the
    fit's); the modes are independent at 1 sd, so their shares add.
    """
    gradient, _ = _mode_gradients(lin, modes)
    moved = gradient @ covariance
    return moved.T @ moved


def _mode_gradients(lin, modes: np.ndarray):
    """Return each mode's A' omega W dw (k, P_free) and its misclosure change dw (k, N, m)."""
    dw = np.einsum("nij,knj->kni", lin.b_m, modes)
    return np.einsum("nip,nij,knj->kp", lin.a, lin.weighted, dw), dw


def systematic_visibility(lin, covariance: np.ndarray, modes: np.ndarray) -> tuple[float, float]:
    """Return (what the modes add to chi2 that the parameters cannot absorb, their whole chi2),
    summed over the modes at 1 sd: how much of a shared error this loop sees in its residuals
    (so could estimate) rather than takes into the parameters."""
    gradient, dw = _mode_gradients(lin, modes)
    total = float(np.einsum("kni,nij,knj->", dw, lin.weighted, dw))
    absorbed = float(np.einsum("kp,pq,kq->", gradient, covariance, gradient))
    return total - absorbed, total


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
    lin = linearise(model, meas, np.zeros_like(meas.joints), np.zeros((len(meas), meas.size)),
                     np.asarray(free), None, None)
    return lin.whitened_blocks()
