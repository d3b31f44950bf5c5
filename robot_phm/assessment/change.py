"""Has the arm changed since its baseline? A calibrated change test between two assessments.

The coefficients themselves depend on the gauge (METHOD.md, identifiability); what a model
predicts does not. So the test compares what two models predict the camera sees, camera_from_target
(6-D), at one set of joints q (the loop's commanded poses), with the covariance of both fits:

    f_i = log(T_b(q_i)^-1 T_a(q_i))  (N, 6),   Cov f = J_a C_a J_a' + J_b C_b J_b'

Degrees of freedom. Whitened by the measurement noise, each fit's prediction covariance at the
poses it was fitted on is a projection (eigenvalues 1 on the directions its data determine, 0
elsewhere), so the sum of two has a cluster near 2 and a null space; directions a weak prior
holds sit in between, and there the posterior covariance overstates the spread of the estimate.
Kept are the directions with at least half the cluster's median (each fit's data outweigh its
prior), which is a threshold tied to the noise, not to the largest eigenvalue.

The rig. A moved camera multiplies every prediction by a transform on the left, a moved target
mount by one on the right: 12 directions. They are fitted out first (Gauss-Newton on the two
twists, whitened), which splits the statistic into independent parts: the rig's (12 dof) and
the arm's (the rest). Joint 1's zero offset and the base height look exactly like a moved
camera, and the last joint's constants like a moved target mount: no loop can tell them apart,
so they are counted as the rig. When the arm changed, that split overstates the rig: an arm
change is not orthogonal to the rig's directions, and its part along them reads as a moved
camera (a 45 um change of joint 2 did so in 13 % of the bench's pairs). Then the rig is tested
on what no arm change explains: fitted with the arm's identifiable directions taken out of the
metric. That test has fewer dof (10 on the UR3 loop) and sees only the part of a move the arm
cannot mimic (about a sixth of a 1 mm / 1 mrad camera bump's statistic, still far beyond any
threshold), but it is calibrated whatever the arm did.

The cause. One coefficient per single cause of joint k: its angle-dependent terms (T1..TK of each
component), its link constants (T0 of dx, dy, ex, ey) and the constants of the previous link that
turn about or slide along its axis (E_{k-1}'s ez and dz T0: joint k's zero offset and axial
offset). The likelihood ratio of "only this changed" against "nothing changed" ranks them.

One module, over 450 lines on purpose: the test, its degrees of freedom, the rig fitted out, the
causes and the verdict are one calibrated statistic whose parts share the same whitened
prediction Jacobians; split, each part would re-derive them or pass them around.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from ..kinematics.se3 import invert, se3_log
from ..model import ERROR_COMPONENTS, JointErrorModel, loop_residual
from ..model.gauge import gauge_indices, gauge_null_directions

DEFAULT_ALPHA = 0.01
KEEP_FRACTION = 0.5          # of the median non-null eigenvalue of the whitened covariance


@dataclass(frozen=True)
class Fit:
    """What the change test needs of one assessment: the model and its covariance (P, P).

    noise_dof: the redundancy behind the noise levels the fit estimated from its own data
    (variance components; None when the sigmas were taken as given). An estimated scale makes
    the statistics F- rather than chi2-distributed; see noise_dof_of. factors: the variance
    factor per group of readings the fit estimated ({group: factor}, assessment.check scales a
    check loop's readings by them; empty: as stated).
    """

    model: JointErrorModel
    covariance: np.ndarray
    noise_dof: float | None = None
    factors: dict = field(default_factory=dict)

    @classmethod
    def of(cls, model: JointErrorModel, covariance: np.ndarray, summary: dict) -> "Fit":
        """Return the fit of a model and its covariance with its summary's noise figures."""
        return cls(model, covariance, noise_dof_of(summary),
                   {g: float(v["factor"]) for g, v in
                    (summary.get("variance_factors") or {}).items()})


def noise_dof_of(summary: dict) -> float | None:
    """Return the smallest redundancy among the groups whose variance factor a fit estimated
    (its summary's "variance_factors"), or None if it estimated none."""
    dofs = [v["redundancy"] for v in (summary.get("variance_factors") or {}).values()
            if v.get("estimated") and v.get("redundancy")]
    return float(min(dofs)) if dofs else None


def pooled(fits: list[Fit]) -> Fit:
    """Return one fit of several of an unchanged arm and rig (e.g. a baseline of a few loops):
    the information-weighted mean of their parameters, on the first one's layout and in its
    tangent space (coefficients add, camera and target compose on the right, as in retract).

    Its covariance is the inverse of the summed information over the parameters all of them
    estimated, so a change test against it sees the noise of the new loop and little more.
    Each fit's weak prior (estimation/solver.py) is counted once per fit, which holds
    only directions that no loop determines and that the change test leaves out anyway. The
    noise scale's dof is the sum of the fits' (None if any took its sigmas as given). Fits of
    one loop have layouts whose ranges differ by the encoder noise; their models are rewritten
    on the first's layout, their covariances are taken as they are.
    """
    if not fits:
        raise ValueError("pooled needs at least one fit")
    if len(fits) == 1:
        return fits[0]
    ref = fits[0].model
    layout = ref.layout
    # Each fit holds its gauge constants (the camera's along joint 1's axis at its own starting
    # value, the joints' at zero); slid along the null directions until those agree with the
    # first fit's, the fits share one gauge.
    gauge = gauge_indices(ref.robot, layout)
    nulls = gauge_null_directions(ref)
    free = np.all([np.diag(f.covariance) > 0 for f in fits], axis=0)
    information = np.zeros((free.sum(), free.sum()))
    weighted = np.zeros(free.sum())
    for fit in fits:
        if fit.model.layout.n_parameters != layout.n_parameters:
            raise ValueError("pooled needs fits of one layout (order, compliance)")
        delta = in_gauge(tangent(ref, fit.model), nulls, gauge)
        h = np.linalg.inv(fit.covariance[np.ix_(free, free)])
        information += h
        weighted += h @ delta[free]
    cov = np.linalg.inv(information)
    step = np.zeros(layout.n_parameters)
    step[free] = cov @ weighted
    covariance = np.zeros_like(fits[0].covariance)
    covariance[np.ix_(free, free)] = (cov + cov.T) / 2
    return Fit(ref.retract(step), covariance, *pool_noise(fits))


def pool_noise(fits: list[Fit]) -> tuple[float | None, dict]:
    """Return the noise scale of a pool of fits: its dof (the sum; None if any fit took its
    sigmas as given) and each group's variance factor averaged over the fits."""
    dofs = [f.noise_dof for f in fits]
    groups = set().union(*(f.factors for f in fits))
    factors = {g: float(np.sqrt(np.mean([f.factors.get(g, 1.0) ** 2 for f in fits])))
               for g in groups}
    return (None if any(d is None for d in dofs) else float(sum(dofs))), factors


def tangent(ref: JointErrorModel, model: JointErrorModel) -> np.ndarray:
    """Return model as a flat increment (P,) from ref, on ref's layout (retract's inverse)."""
    layout = ref.layout
    m = model.in_layout(layout)
    delta = layout.join(m.joint_error_coefficients - ref.joint_error_coefficients,
                        se3_log(invert(ref.camera_from_base) @ m.camera_from_base),
                        se3_log(invert(ref.flange_from_target) @ m.flange_from_target))
    if layout.n_compliances:
        delta[layout.compliance_slice] = m.joint_compliance - ref.joint_compliance
    return delta


def in_gauge(delta: np.ndarray, nulls: np.ndarray, gauge: np.ndarray) -> np.ndarray:
    """Return increments delta (P,) or (P, k) slid along the null directions nulls (z, P) until
    their gauge parameters are zero: what they predict is kept, their gauge is ref's."""
    return delta - nulls.T @ np.linalg.lstsq(nulls[:, gauge].T, delta[gauge], rcond=None)[0]


def _scale_dof(before: Fit, after: Fit) -> float | None:
    """Return the dof of the noise scale the sum of two fits' covariances carries (None: known
    exactly): twice the smaller redundancy when both estimated theirs (about right for fits of
    one loop), the one redundancy when only one did (at least that)."""
    finite = [f.noise_dof for f in (before, after) if f.noise_dof]
    if not finite:
        return None
    return 2.0 * min(finite) if len(finite) == 2 else finite[0]


def _sf(statistic: float, dof: int, scale_dof: float | None) -> float:
    """Return P(X >= statistic) for X chi2(dof), or dof x F(dof, scale_dof) with a scale
    estimated on scale_dof degrees of freedom."""
    if dof <= 0:
        return 1.0
    if scale_dof is None:
        return float(stats.chi2.sf(statistic, dof))
    return float(stats.f.sf(statistic / dof, dof, scale_dof))


@dataclass(frozen=True)
class Hypothesis:
    """A named set of parameter directions: a joint's block, or a part of it."""

    joint: int            # 1-based; 0 for the rig
    name: str
    indices: tuple[int, ...]


def component_hypotheses(layout, joint: int) -> list[Hypothesis]:
    """Return the single causes of one joint (1-based), one coefficient each, with readable
    names: each angle-dependent term, each link constant, and the zero and axial offsets (the
    previous link's ez and dz constants). One direction each: a test of one dof has the most
    power for the change wear usually is, one component of one joint."""
    k = joint - 1
    out = []
    for m, comp in enumerate(ERROR_COMPONENTS):
        for t in range(1, layout.n_terms):
            out.append(Hypothesis(joint, f"{comp} T{t} (varying with joint {joint}'s angle)",
                                  (layout.coefficient_index(k, m, t),)))
    if k < layout.n_joints - 1:
        for comp in ("dx", "dy", "ex", "ey"):
            out.append(Hypothesis(joint, f"constant {comp} of link {joint}",
                                  (layout.coefficient_index(k, comp, 0),)))
    if k > 0:
        out.append(Hypothesis(joint, f"zero offset (E{k} ez T0: a turn about joint {joint}'s axis)",
                              (layout.coefficient_index(k - 1, "ez", 0),)))
        out.append(Hypothesis(joint, f"axial offset (E{k} dz T0: a shift along joint {joint}'s "
                                     "axis)", (layout.coefficient_index(k - 1, "dz", 0),)))
    if layout.n_compliances:
        out.append(Hypothesis(joint, "compliance", (layout.compliance_slice.start + k,)))
    return out


def rig_indices(layout) -> np.ndarray:
    """Return the parameters of the rig: camera_from_base's and flange_from_target's twists."""
    return np.r_[np.arange(layout.camera_from_base_slice.start, layout.camera_from_base_slice.stop),
                 np.arange(layout.flange_from_target_slice.start,
                           layout.flange_from_target_slice.stop)]


def _projector_residual(g: np.ndarray, y: np.ndarray) -> tuple[float, int]:
    """Return (|y - P_g y|^2, rank g) for columns g (r, k)."""
    u = orthonormal(g)
    rest = y - u @ (u.T @ y)
    return float(rest @ rest), u.shape[1]


def _noise_scale(n: int, sigma_position: float, sigma_rotation: float) -> np.ndarray:
    return np.tile([1 / sigma_position] * 3 + [1 / sigma_rotation] * 3, n)


@dataclass(frozen=True)
class Whitening:
    """y = w f with w = Lambda^-1/2 U' S: y ~ N(0, I_r) for f ~ N(0, cov)."""

    w: np.ndarray          # (r, 6N)
    u: np.ndarray          # (6N, r) kept eigenvectors of S cov S
    lam: np.ndarray        # (r,)
    s: np.ndarray          # (6N,) noise scale

    @classmethod
    def of(cls, cov: np.ndarray, s: np.ndarray,
           keep_fraction: float = KEEP_FRACTION) -> "Whitening":
        """Whiten by cov (6N, 6N) scaled by s (6N,): the directions kept are those with at least
        keep_fraction of the median non-null eigenvalue (0: every non-null one)."""
        vals, vecs = np.linalg.eigh(s[:, None] * cov * s[None, :])
        nonnull = vals > vals.max() * 1e-6
        if not nonnull.any():
            raise ValueError("change test: the fits give no covariance (nothing identified)")
        keep = nonnull & (vals >= keep_fraction * np.median(vals[nonnull]))
        u, lam = vecs[:, keep], vals[keep]
        return cls((u / np.sqrt(lam)).T * s[None, :], u, lam, s)


def _check(before: Fit, after: Fit, q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != before.model.robot.n_joints or len(q) < 2:
        raise ValueError(f"change test needs joints (N >= 2, {before.model.robot.n_joints}), "
                         f"got {q.shape}")
    if after.model.layout.n_parameters != before.model.layout.n_parameters:
        raise ValueError("change test needs two models of the same layout (order, compliance)")
    return q


def _free_arm_indices(model: JointErrorModel) -> np.ndarray:
    """Return the arm's identifiable parameters: neither the rig's nor the gauge's."""
    layout = model.layout
    out = np.ones(layout.n_parameters, bool)
    out[rig_indices(layout)] = False
    out[gauge_indices(model.robot, layout)] = False
    return np.flatnonzero(out)


def _align_rig(model: JointErrorModel, q, poses: np.ndarray, w: np.ndarray,
               away: np.ndarray | None = None):
    """Move model's camera and target until its predictions at q come closest to `poses` in
    the whitened metric (Gauss-Newton), with the whitened directions `away` (orthonormal
    columns) taken out of the metric when given; return (aligned model, gap f (N, 6),
    Jacobian (6N, P))."""
    rig = rig_indices(model.layout)

    def white(x: np.ndarray) -> np.ndarray:
        x = w @ x
        return x if away is None else x - away @ (away.T @ x)

    res = loop_residual(model, q, poses)
    f, jac = res.f, res.d_parameters.reshape(res.f.size, -1)
    for _ in range(4):
        step = np.linalg.lstsq(white(jac[:, rig]), -white(f.reshape(-1)), rcond=None)[0]
        delta = np.zeros(model.layout.n_parameters)
        delta[rig] = step
        model = model.retract(delta)
        res = loop_residual(model, q, poses)
        f, jac = res.f, res.d_parameters.reshape(f.size, -1)
        if np.abs(step).max() < 1e-12:
            break
    return model, f, jac


def _arm_decision(layout, wj: np.ndarray, g_rig: np.ndarray, y: np.ndarray, alpha: float,
                  scale_dof: float | None = None) -> dict:
    """Return the arm's tests on a whitened gap y (rig fitted out): the omnibus chi2, the best
    single-cause test (see _focused), and one level-alpha decision from both, each at alpha / 2
    (the focused tests have few dof and so find a one-component change with more power)."""
    arm_stat, rig_rank = _projector_residual(g_rig, y)
    dof_arm = len(y) - rig_rank
    omnibus = _sf(arm_stat, dof_arm, scale_dof)
    focused = _focused(layout, wj, g_rig, y, arm_stat, dof_arm, scale_dof)
    p = min(1.0, 2 * min(omnibus, focused["p_value"]))
    return {"statistic": arm_stat, "dof": dof_arm, "p_value": p, "changed": bool(p < alpha),
            "omnibus_p_value": omnibus, "focused_p_value": focused["p_value"],
            "causes": focused["causes"], "rig_rank": rig_rank,
            "top_basis": focused.get("top_basis")}


def change_test(before: Fit, after: Fit, q, *, sigma_position: float = 2e-5,
                sigma_rotation: float = 2.5e-4, alpha: float = DEFAULT_ALPHA) -> dict:
    """Test whether `after` differs from `before` at joints q (N, 6); see the module docstring.

    sigma_position (m), sigma_rotation (rad): the per-pose noise of the measurements, used to
    weigh positions against rotations when finding the determined directions (the statistic
    itself uses the fits' covariances). Returns a JSON-able dict: for the arm (rig fitted out)
    and for the rig: statistic, dof, p_value, changed; the arm's change size (RMS target position
    change at q, corrected for the noise) with its 95 % interval; the rig's camera and target
    moves; and the single causes ranked (`causes`).
    """
    q = _check(before, after, q)
    t_after = after.model.camera_from_target(q)
    white, _, _ = _metric(before, after, q, t_after, sigma_position, sigma_rotation)
    return gap_test(before, q, t_after, white, scale_dof=_scale_dof(before, after), alpha=alpha)


def gap_test(before: Fit, q, observed: np.ndarray, white: Whitening, *,
             scale_dof: float | None, alpha: float = DEFAULT_ALPHA) -> dict:
    """Test `before`'s predictions at joints q (N, n) against `observed` camera_from_target
    poses (N, 4, 4), whitened by `white` (the gap's covariance): the rig fitted out, the arm's
    omnibus and single-cause tests, then the rig's; see change_test for what it returns. The
    change test observes another fit's predictions; a check loop (assessment.check) its own
    measurements."""
    layout = before.model.layout
    rig = rig_indices(layout)
    res_a = loop_residual(before.model, q, observed)
    ja = res_a.d_parameters.reshape(res_a.f.size, -1)
    w = white.w
    y0 = w @ res_a.f.reshape(-1)
    model, f, jac = _align_rig(before.model, q, observed, w)
    y = w @ f.reshape(-1)
    g_rig = w @ jac[:, rig]
    arm = _arm_decision(layout, w @ jac, g_rig, y, alpha, scale_dof)
    causes, rig_rank, top = arm.pop("causes"), arm.pop("rig_rank"), arm.pop("top_basis")
    if causes:
        causes[0] = {**causes[0], **_cause_size(top, y, white)}
    if arm["changed"]:
        # What the rig explains of a changed arm's gap is partly the arm's own change (the
        # directions are not orthogonal): test the rig on what no arm change explains.
        away = orthonormal(w @ ja[:, _free_arm_indices(before.model)])
        model, f_c, jac_c = _align_rig(before.model, q, observed, w, away)
        y0p = y0 - away @ (away.T @ y0)
        rest, rank = _projector_residual(np.c_[away, w @ jac_c[:, rig]], w @ f_c.reshape(-1))
        rig_stat, rig_rank = max(float(y0p @ y0p) - rest, 0.0), rank - away.shape[1]
    else:
        rig_stat = max(float(y0 @ y0) - arm["statistic"], 0.0)
    rig_p = _sf(rig_stat, rig_rank, scale_dof)
    return {
        "poses": len(q), "alpha": alpha, "dof_total": len(y), "noise_scale_dof": scale_dof,
        "arm": {**arm, **_size(f, g_rig, white)},
        "rig": {"statistic": rig_stat, "dof": rig_rank, "p_value": rig_p,
                "changed": bool(rig_p < alpha), "given_arm_change": arm["changed"],
                **_rig_move(before.model, model)},
        "causes": causes,
    }


def _metric(before: Fit, after: Fit, q, t_after, sigma_position: float, sigma_rotation: float):
    """Return the test's whitening of the gap between the two fits' predictions at q, the gap's
    residual (before's model against after's predictions t_after) and its Jacobian (6N, P)."""
    n = len(q)
    res_a = loop_residual(before.model, q, t_after)
    res_b = loop_residual(after.model, q, before.model.camera_from_target(q))
    ja = res_a.d_parameters.reshape(6 * n, -1)
    jb = res_b.d_parameters.reshape(6 * n, -1)
    white = Whitening.of(ja @ before.covariance @ ja.T + jb @ after.covariance @ jb.T,
                          _noise_scale(n, sigma_position, sigma_rotation))
    return white, res_a, ja


def true_change_size(true_before: JointErrorModel, true_after: JointErrorModel, before: Fit,
                     after: Fit, q, *, sigma_position: float = 2e-5,
                     sigma_rotation: float = 2.5e-4) -> float:
    """Return what change_test's size_rms_m estimates, for a known change: the RMS target
    position change at q between two true models with the rig fitted out in the metric the
    test of the fits `before` and `after` uses. For checking the size's interval (bench
    coverage)."""
    q = _check(before, after, q)
    white, _, _ = _metric(before, after, q, after.model.camera_from_target(q), sigma_position,
                          sigma_rotation)
    _, f, _ = _align_rig(true_before, q, true_after.camera_from_target(q), white.w)
    return float(np.sqrt(np.mean(np.sum(f[:, :3] ** 2, axis=1))))


def _rig_move(before: JointErrorModel, aligned: JointErrorModel) -> dict:
    """Return how far the fitted-out camera and target moved (m, rad)."""
    cam = se3_log(invert(before.camera_from_base) @ aligned.camera_from_base)
    tgt = se3_log(invert(before.flange_from_target) @ aligned.flange_from_target)
    # The fit moved `before` onto `after`: after's camera is before's times this twist.
    return {"camera_shift_m": float(np.linalg.norm(cam[:3])),
            "camera_turn_rad": float(np.linalg.norm(cam[3:])),
            "target_shift_m": float(np.linalg.norm(tgt[:3])),
            "target_turn_rad": float(np.linalg.norm(tgt[3:]))}


def _size(f: np.ndarray, g_rig: np.ndarray, white: Whitening) -> dict:
    """Return the RMS target position change (m) at the poses with the rig fitted out, corrected
    for the noise (an unbiased estimate of the mean square), and its 95 % interval.

    The noise of f after fitting out the rig is M z, z ~ N(0, I_r), M = S^-1 U Lambda^1/2 (I - P);
    E|f_p|^2 = |delta_p|^2 + tr(M_p M_p'), Var = 4 delta_p' M_p M_p' delta_p + 2 tr((M_p M_p')^2).
    """
    n = len(f)
    q_rig = orthonormal(g_rig)
    basis = (white.u * np.sqrt(white.lam)) / white.s[:, None]     # (6N, r): whitened -> physical
    m = basis - (basis @ q_rig) @ q_rig.T
    pos = np.zeros((n, 6), bool)
    pos[:, :3] = True
    pos = pos.reshape(-1)
    m_p = m[pos]
    fp = f[:, :3].reshape(-1)
    noise_cov = m_p @ m_p.T
    noise = float(np.trace(noise_cov))
    mean_square = (float(fp @ fp) - noise) / n
    var = (4 * float(fp @ noise_cov @ fp) + 2 * float(np.sum(noise_cov * noise_cov))) / n ** 2
    half = 1.96 * np.sqrt(max(var, 0.0))
    raw = float(np.sqrt(np.mean(np.sum(f[:, :3] ** 2, axis=1))))
    return {"size_rms_m": float(np.sqrt(max(mean_square, 0.0))),
            "size_rms_95_m": [float(np.sqrt(max(mean_square - half, 0.0))),
                              float(np.sqrt(max(mean_square + half, 0.0)))],
            "raw_rms_m": raw, "noise_rms_m": float(np.sqrt(noise / n))}


def _cause_size(basis: np.ndarray, y: np.ndarray, white: Whitening) -> dict:
    """Return the RMS target position change (m) at the poses that one cause explains (the gap
    y projected on its whitened basis (r, k), rig already fitted out), corrected for the noise
    along it. Beside the arm's whole size (_size): where much of the gap's covariance lies
    elsewhere (a thermal part's uncertainty), the whole size's noise correction swamps a change
    one cause explains well."""
    to_physical = (white.u * np.sqrt(white.lam)) / white.s[:, None]     # (6N, r)
    n = len(white.s) // 6
    pos = np.zeros((n, 6), bool)
    pos[:, :3] = True
    m = (to_physical @ basis)[pos.reshape(-1)]                           # (3N, k)
    explained = m @ (basis.T @ y)
    mean_square = (float(explained @ explained) - float(np.sum(m * m))) / n
    return {"size_rms_m": float(np.sqrt(max(mean_square, 0.0)))}


NULL_DRAWS = 4000          # draws of the null distribution of the best single-cause test


def null_draws(r: int, q_rig: np.ndarray, scale_dof: float | None) -> np.ndarray:
    """Return NULL_DRAWS whitened gaps without change (NULL_DRAWS, r): y ~ N(0, I) with the rig's
    directions q_rig fitted out, each divided by its own estimated noise scale when the scale
    has scale_dof degrees of freedom; a fixed seed, so every test draws the same."""
    rng = np.random.default_rng(0)
    z = rng.standard_normal((NULL_DRAWS, r))
    z -= (z @ q_rig) @ q_rig.T
    if scale_dof is not None:
        z /= np.sqrt(rng.chisquare(scale_dof, NULL_DRAWS) / scale_dof)[:, None]
    return z


def orthonormal(g: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Return an orthonormal basis (r, k) of the columns of g (r, m), rank by `tol`."""
    if g.shape[1] == 0:
        return g
    u, sv, _ = np.linalg.svd(g, full_matrices=False)
    return u[:, sv > sv.max() * tol]


def _focused(layout, wj: np.ndarray, g_rig: np.ndarray, y: np.ndarray, arm_stat: float,
             dof_arm: int, scale_dof: float | None = None) -> dict:
    """Return the single-cause tests: per component hypothesis (see component_hypotheses) the
    likelihood ratio against "nothing changed", rig fitted out, ranked; and the family-wise
    p-value of the best one, from its null distribution (y ~ N(0, I), NULL_DRAWS draws with a
    fixed seed): the hypotheses overlap, so this is sharper than a Bonferroni bound."""
    q_rig = orthonormal(g_rig)
    hyps, bases = [], []
    for joint in range(1, layout.n_joints + 1):
        for hyp in component_hypotheses(layout, joint):
            g = wj[:, list(hyp.indices)]
            g = g - q_rig @ (q_rig.T @ g)
            basis = orthonormal(g, 1e-6)
            # a direction the loop barely sees (its whitened norm tiny) is not a hypothesis
            if basis.shape[1] and np.linalg.norm(g) > 1e-6 * np.linalg.norm(wj):
                hyps.append(hyp)
                bases.append(basis)
    if not hyps or dof_arm <= 0:
        return {"p_value": 1.0, "causes": []}
    dof = np.array([b.shape[1] for b in bases])
    stat = np.array([float(np.sum((b.T @ y) ** 2)) for b in bases])
    p = np.array([_sf(t, k, scale_dof) for t, k in zip(stat, dof)])
    z = null_draws(len(y), q_rig, scale_dof)
    null = np.column_stack([np.sum((z @ b) ** 2, axis=1) for b in bases])    # (draws, H)
    if np.all(dof == dof[0]):       # the smallest p is the largest statistic
        exceed = np.sum(null.max(axis=1) >= stat.max())
    else:
        exceed = np.sum(stats.chi2.sf(null, dof).min(axis=1) <= stats.chi2.sf(stat, dof).min())
    family_p = float((1 + exceed) / (NULL_DRAWS + 1))
    order = np.lexsort((-stat, p))
    top_basis = bases[order[0]]
    causes = [{"joint": hyps[i].joint, "component": hyps[i].name, "statistic": float(stat[i]),
               "dof": int(dof[i]), "p_value": float(p[i]),
               # what is left of the arm's change once this cause is taken out
               "rest_p_value": _sf(max(arm_stat - stat[i], 0.0), dof_arm - dof[i], scale_dof)}
              for i in order[:10]]
    return {"p_value": family_p, "causes": causes, "top_basis": top_basis}


def verdict(test: dict, *, practical_m: float = 0.0, rig_practical_m: float = 1e-4,
            rig_practical_rad: float = 1e-4) -> dict:
    """Return the reading of a change test: level (OK/WARN), what changed, and why.

    The arm changed when its test is significant and the change is larger than practical_m (RMS
    target position, m); the rig moved when its test is significant and the camera or target
    moved by more than rig_practical_m or rig_practical_rad.
    """
    arm, rig = test["arm"], test["rig"]
    top = (test.get("causes") or [{}])[0]
    # the size: the whole change's, or what its first cause explains where that is larger
    size_m = max(arm["size_rms_m"], top.get("size_rms_m", 0.0))
    arm_changed = arm["changed"] and size_m > practical_m
    rig_moved = rig["changed"] and (
        max(rig["camera_shift_m"], rig["target_shift_m"]) > rig_practical_m
        or max(rig["camera_turn_rad"], rig["target_turn_rad"]) > rig_practical_rad)
    parts, cause = [], None
    if arm_changed:
        top = (test.get("causes") or [None])[0]
        size = (f"{arm['size_rms_m'] * 1e6:.1f} um RMS (95 % {arm['size_rms_95_m'][0] * 1e6:.1f}"
                f"-{arm['size_rms_95_m'][1] * 1e6:.1f}), p = {arm['p_value']:.2g}")
        if size_m > arm["size_rms_m"]:
            size = f"{size_m * 1e6:.1f} um RMS explained by its first cause (the whole: {size})"
        if top is None:
            parts.append(f"the arm changed: {size}")
        else:
            alone = top["rest_p_value"] >= test["alpha"]
            # causes of other joints that explain the change as well (within a likelihood
            # ratio of e^0.5, e.g. zero offsets of parallel axes) are named with it
            tied = sorted({c["joint"] for c in test["causes"][1:]
                           if c["joint"] != top["joint"] and c["dof"] == top["dof"]
                           and c["statistic"] >= top["statistic"] - 1.0})
            cause = {"joint": top["joint"], "component": top["component"], "alone": alone,
                     "or_joints": tied}
            who = " or ".join(f"joint {j}" for j in [top["joint"], *tied])
            parts.append(f"{who} changed ({top['component']}"
                         f"{'' if alone else '; more than this one cause'}): {size}")
    elif arm["changed"]:
        parts.append(f"a significant arm change below the practical threshold "
                     f"({size_m * 1e6:.1f} um RMS)")
    if rig_moved:
        parts.append(f"the camera or the target moved (camera {rig['camera_shift_m'] * 1e3:.2f}"
                     f" mm / {rig['camera_turn_rad'] * 1e3:.2f} mrad, target "
                     f"{rig['target_shift_m'] * 1e3:.2f} mm / {rig['target_turn_rad'] * 1e3:.2f}"
                     " mrad): not a joint; check the rig and set a new baseline")
    return {"level": "WARN" if arm_changed or rig_moved else "OK",
            "arm_changed": arm_changed, "rig_moved": rig_moved, "cause": cause,
            "message": "; ".join(parts) if parts else
            f"no change (arm p = {arm['p_value']:.2g}, rig p = {rig['p_value']:.2g})"}
