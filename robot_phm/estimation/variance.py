"""Variance components: each group's a-posteriori variance factor (joints, measured positions,
measured rotations) from the residuals and their redundancy (Helmert / Forstner); the given
sigmas are only the start.
"""

from __future__ import annotations

import numpy as np

from .linearisation import Linearisation
from .measurements import Measurements, group_slices


def redundancy(lin: Linearisation, meas: Measurements, covariance: np.ndarray) -> dict:
    """Return the redundancy of each pose and group, and T_gh = tr(R P_g R P_h) for the variance
    components.

    R is the redundancy matrix of all readings (v = -R e): R_ij = delta_ij G_i - U_i C V_j with
    G_i = S_i B_i' W_i B_i, U_i = S_i B_i' W_i A_i, V_j = omega_j A_j' W_j B_j and C the
    parameters' covariance. Its diagonal summed over the poses is the degrees of freedom of the
    fit (a parameter held only by the prior costs none); an excluded pose (omega 0) has
    redundancy m. T is exact without forming R (N x N blocks): the cross terms go through C.
    """
    n, m = lin.w.shape
    nj = lin.b_q.shape[2]
    b = np.concatenate([lin.b_q, lin.b_m], axis=2)                  # (N, m, n_j + m)
    cov = np.zeros((n, nj + m, nj + m))
    cov[:, :nj, :nj] = meas.joint_covariance
    cov[:, nj:, nj:] = meas.measurement_covariance
    sbw = cov @ np.swapaxes(b, 1, 2) @ lin.weight                   # S B' W   (N, n_j + m, m)
    g_blocks = sbw @ b                                              # G_i
    u = sbw @ lin.a                                                 # U_i (N, 6 + m, P)
    v = lin.omega[:, None, None] * np.swapaxes(lin.a, 1, 2) @ lin.weight @ b   # V_i (N, P, 6+m)
    diag = g_blocks - (u @ covariance) @ v                          # R_ii
    kept = lin.omega > 0
    slices = group_slices(m, nj)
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


def variance_factors(fit: dict, meas: Measurements, red: dict, omega, factors,
                      kept: set[str], reasons: dict[str, str] | None = None) -> dict:
    """One Helmert step for the groups' variance factors (sigma multipliers).

    With the covariances scaled by the current factors, the quadratic forms q_g = sum v_g' (P
    v)_g and T of `redundancy` give the update theta = T^-1 q of each group's variance; for
    groups that do not share poses' residuals it is Forstner's q_g / r_g, and it stays right
    when they do (joint and camera noise both enter every pose's misclosure). When the groups
    cannot be told apart (too little redundancy, a variance that comes out negative, or one
    uncertain by more than 40 %), the doubtful group with the least redundancy (usually the
    joints, whose data sheet is the more trustworthy) goes back to its given sigma and into
    `kept`; the others are estimated without it. `reasons` gets why each kept group is kept.
    """
    out = dict(factors)
    reasons = {} if reasons is None else reasons
    while True:
        groups = [g for g in fit["numerator"] if g not in kept]
        for g in groups:
            if red[g] < 5:
                kept.add(g)
                out[g] = 1.0
                reasons[g] = f"its redundancy {red[g]:.1f} is below 5"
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
            k = groups.index(weakest)
            kept.add(weakest)
            out[weakest] = 1.0
            reasons[weakest] = (
                f"its variance came out negative ({theta[k]:.2g} x given) beside the others'"
                if theta[k] <= 0 else
                f"its estimate would be uncertain by {100 * relative_sd[k]:.0f} % (limit 80 %): "
                "these data cannot tell it from the other groups")
            continue
        for g, th in zip(groups, theta):
            out[g] = float(np.clip(factors[g] * np.sqrt(th), 1e-3, 1e4))
        return out


def variance_factor_sd(red: dict, factors: dict, kept: set[str]) -> dict:
    """Return the standard deviation of each estimated sigma factor: var(theta) = 2 T^-1."""
    groups = [g for g in factors if g not in kept]
    out = dict.fromkeys(factors, float("nan"))
    if groups:
        t = np.array([[red["T"][(g, h)] for h in groups] for g in groups])
        var = 2 * np.diag(np.linalg.pinv(t))
        for g, v in zip(groups, var):
            out[g] = float(factors[g] * 0.5 * np.sqrt(max(v, 0.0)))   # d f = f d theta / 2
    return out


def group_numerators(meas: Measurements, v_q, v_m, omega) -> dict:
    """Return sum_i omega_i v_g' (S^-1 v)_g per group (at the covariances of meas)."""
    pq = np.einsum("nij,nj->ni", np.linalg.inv(meas.joint_covariance), v_q)
    pm = np.einsum("nij,nj->ni", np.linalg.inv(meas.measurement_covariance), v_m)
    kept = omega > 0
    out = {"joints": float(np.sum(omega[kept, None] * v_q[kept] * pq[kept])),
           "positions": float(np.sum(omega[kept, None] * v_m[kept, :3] * pm[kept, :3]))}
    if v_m.shape[1] == 6:
        out["rotations"] = float(np.sum(omega[kept, None] * v_m[kept, 3:] * pm[kept, 3:]))
    return out
