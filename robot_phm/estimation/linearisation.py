"""The implicit loop linearised at the corrected readings (Pope's misclosure), METHOD.md section 3.

Per pose i the loop constraint f_i(x_i + v_i, p) = 0; linearised at x + v it gives A_i (the
parameters), B_i (the readings) and the misclosure w_i = f_i - B_i v_i, weighted by
W_i = (B_i S_x B_i')^-1. Work and memory are linear in the number of poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..kinematics.se3 import so3_exp
from ..model.error_model import loop_residual
from .measurements import Measurements


def apply_measurement_correction(measured: np.ndarray, v: np.ndarray) -> np.ndarray:
    if measured.ndim == 2:
        return measured + v
    out = measured.copy()
    out[:, :3, 3] += v[:, :3]
    out[:, :3, :3] = so3_exp(v[:, 3:]) @ measured[:, :3, :3]
    return out


@dataclass
class Linearisation:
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


def linearise(model, meas: Measurements, v_q, v_m, free, prior_inv, p_offset,
               omega=None) -> Linearisation:
    res = loop_residual(model, meas.joints + v_q,
                        apply_measurement_correction(meas.measured, v_m))
    b_q, b_m = res.d_joints, res.d_measurement
    w = res.f - np.einsum("nij,nj->ni", b_q, v_q) - np.einsum("nij,nj->ni", b_m, v_m)
    cov = (b_q @ meas.joint_covariance @ np.swapaxes(b_q, 1, 2)
           + b_m @ meas.measurement_covariance @ np.swapaxes(b_m, 1, 2))
    weight = np.linalg.inv(cov)
    omega = np.ones(len(meas)) if omega is None else omega
    cost = float(np.einsum("n,ni,nij,nj->", omega, w, weight, w))
    if prior_inv is not None:
        cost += float(p_offset @ prior_inv @ p_offset)
    return Linearisation(res.d_parameters[:, :, free], b_q, b_m, w, weight, cost, omega)
