"""`robot-phm bench estimator`: this estimator against naive, constant-error and output-error
least squares and the Cramer-Rao bound; a position-only fit, a realistic UR5 case, joint
compliance, and the time to replay the sample bag."""

from __future__ import annotations

import time

import numpy as np
from rich.console import Console
from rich.table import Table

from .common import best_of


def _crb_prediction_rms(truth, meas, free, q_held) -> float:
    """Return the Cramer-Rao bound on the RMS of predicted target positions at q_held (m)."""
    from ..estimation import cramer_rao_covariance
    from ..model import loop_residual

    crb = cramer_rao_covariance(truth, meas, free)
    g = loop_residual(truth, q_held, truth.camera_from_target(q_held)[:, :3, 3]).d_parameters
    g = g[:, :, free]
    return float(np.sqrt(np.mean(np.einsum("nia,ab,nib->n", g, crb, g))))


def _output_error_fit(robot, layout, meas, free, x0, z0, numeric: bool):
    """Fit with joints taken as exact: scipy least_squares, as a user would write it."""
    from scipy.optimize import least_squares

    from ..model import JointErrorModel, loop_residual

    start = JointErrorModel.nominal(robot, layout, x0, z0)
    scale = np.sqrt(np.diagonal(meas.measurement_covariance, axis1=1, axis2=2))

    def model_at(p):
        delta = np.zeros(layout.n_parameters)
        delta[free] = p
        return start.retract(delta)

    def fun(p):
        return (loop_residual(model_at(p), meas.joints, meas.measured, jacobians=False).f
                / scale).reshape(-1)

    def jac(p):
        res = loop_residual(model_at(p), meas.joints, meas.measured)
        return (res.d_parameters[:, :, free] / scale[..., None]).reshape(-1, len(free))

    sol = least_squares(fun, np.zeros(len(free)), jac="2-point" if numeric else jac,
                        method="trf", x_scale="jac")
    return model_at(sol.x)


def estimator(console: Console | None = None, robot_name: str = "ur3") -> dict:
    """Compare naive, constant-error LS, output-error LS and the implicit-loop estimator.

    Fit times of this estimator are the best of 3 runs (the first pays one-off imports); the
    scipy baselines run once.
    """
    from ..estimation import estimate, initial_transforms
    from ..kinematics import load_robot
    from ..model import JointErrorModel, ParameterLayout, layout_from_data
    from ..model.gauge import gauge_indices, structural_gauge
    from ..monitoring.workflow import prediction_rms
    from ..sim.synthetic import make_measurements, realistic_truth, spread_joints

    console = console or Console()
    robot = load_robot(robot_name)
    # Joints spread over +-pi, or the arm's limits where they are narrower.
    centre = np.clip(0.0, robot.lower, robot.upper)
    half = np.minimum(np.pi, np.minimum(robot.upper - centre, centre - robot.lower))
    q_fit = centre + spread_joints(robot, 120, seed=1, half_range=half)
    layout = layout_from_data(q_fit, 2)
    truth = realistic_truth(robot, layout, seed=3)
    q_held = layout.joint_lower + np.random.default_rng(7).uniform(
        size=(1000, robot.n_joints)) * (layout.joint_upper - layout.joint_lower)
    gauges = {kind: structural_gauge(robot, layout, kind) for kind in ("pose", "point")}
    for kind, gauge in gauges.items():
        console.print(f"{robot.name} ({robot.n_joints} joints), {kind} loops: "
                      f"{len(gauge.indices)} parameters no loop can see, found from the "
                      f"Jacobian (its null space: {gauge.null_dimension} dimensions)")
    true_points = truth.camera_from_target(q_held)[:, :3, 3]
    results = {}
    for sigma_joint in (2e-5, 2e-4):
        data = make_measurements(truth, q_fit, sigma_joint=sigma_joint, sigma_position=2e-5,
                                 sigma_rotation=5e-5, seed=11)
        meas = data.measurements
        table = Table(title=f"Estimator benchmark: {robot.name}, K=2, 120 6-D poses, S_theta = "
                            f"{sigma_joint:g} rad, camera 20 um / 50 urad; 1,000 held-out poses")
        for col in ("method", "RMS (um)", "/ CRB", "fit time (s)"):
            table.add_column(col, justify="right")
        ours = estimate(meas, robot=robot, layout=layout)
        t_ours = best_of(lambda: estimate(meas, robot=robot, layout=layout))
        free = ours.free
        crb = _crb_prediction_rms(truth, meas, free, q_held)
        x0, z0 = initial_transforms(robot, meas.joints, meas.measured)

        rows = [("(a) naive: nominal kinematics", JointErrorModel.nominal(robot, layout, x0, z0),
                 0.0)]
        layout0 = ParameterLayout(0, layout.joint_mid, layout.joint_half)
        started = time.perf_counter()
        free0 = np.setdiff1d(np.arange(layout0.n_parameters), gauge_indices(robot, layout0))
        const = _output_error_fit(robot, layout0, meas, free0, x0, z0, numeric=False)
        rows.append(("(b) constant errors, LS", const, time.perf_counter() - started))
        started = time.perf_counter()
        oe = _output_error_fit(robot, layout, meas, free, x0, z0, numeric=True)
        t_oe = time.perf_counter() - started
        rows.append(("(c) output-error LS, scipy numeric", oe, t_oe))
        rows.append(("(d) implicit loop (this)", ours.model, t_ours))
        figures = {}
        for label, model, t in rows:
            value = prediction_rms(model, q_held, true_points)
            figures[label] = {"rms_m": value, "ratio_crb": value / crb, "time_s": t}
            table.add_row(label, f"{value * 1e6:.1f}", f"{value / crb:.2f}", f"{t:.3f}")
        console.print(table)
        gain = figures[rows[0][0]]["rms_m"] / figures[rows[3][0]]["rms_m"]
        console.print(f"CRB of the prediction RMS {crb * 1e6:.1f} um; chi2/dof of (d) "
                      f"{ours.chi2_per_dof:.3f}; (d) is {gain:.1f}x better than (a) (target 10x) "
                      f"and {t_oe / t_ours:.0f}x faster than (c) (target 20x); (d) within "
                      f"{figures[rows[3][0]]['ratio_crb']:.2f}x the CRB (target 1.1x), fit "
                      f"{t_ours:.3f} s (target 0.5 s).")
        results[sigma_joint] = figures

    q_pts = centre + spread_joints(robot, 1000, seed=2, half_range=half)
    layout_p = layout_from_data(q_pts, 2)
    truth_p = realistic_truth(robot, layout_p, seed=3)
    pts = make_measurements(truth_p, q_pts, sigma_joint=2e-5, sigma_position=2e-5,
                            sigma_rotation=None, kind="point", seed=5)
    fit = estimate(pts.measurements, robot=robot, layout=layout_p)
    t_pts = best_of(lambda: estimate(pts.measurements, robot=robot, layout=layout_p))
    q_held_p = layout_p.joint_lower + np.random.default_rng(8).uniform(
        size=(1000, robot.n_joints)) * (layout_p.joint_upper - layout_p.joint_lower)
    true_p = truth_p.camera_from_target(q_held_p)[:, :3, 3]
    crb_p = _crb_prediction_rms(truth_p, pts.measurements, fit.free, q_held_p)
    # One noise draw's RMS scatters about the bound by ~10 %: the ratio over 5 draws.
    squares = [prediction_rms(fit.model, q_held_p, true_p) ** 2]
    for seed in range(6, 10):
        again = make_measurements(truth_p, q_pts, sigma_joint=2e-5, sigma_position=2e-5,
                                  sigma_rotation=None, kind="point", seed=seed)
        squares.append(prediction_rms(estimate(again.measurements, robot=robot,
                                               layout=layout_p).model, q_held_p, true_p) ** 2)
    rms_p = float(np.sqrt(np.mean(squares)))
    draws = ", ".join(f"{np.sqrt(s) / crb_p:.2f}" for s in squares)
    console.print(f"Position-only (laser-tracker-like), 1,000 3-D poses: held-out RMS "
                  f"{rms_p * 1e6:.1f} um over 5 noise draws, {rms_p / crb_p:.2f}x the CRB "
                  f"(target 1.1x; per draw {draws}), fit {t_pts:.3f} s (target <= 1 s), "
                  f"{fit.status} in {fit.iterations} iterations, chi2/dof "
                  f"{fit.chi2_per_dof:.3f}, {len(fit.free)} identifiable parameters.")
    results["points_fit_s"] = t_pts
    results["points"] = {"rms_m": rms_p, "ratio_crb": rms_p / crb_p, "status": fit.status,
                         "free": len(fit.free)}
    results["gauge"] = {kind: len(gauge.indices) for kind, gauge in gauges.items()}
    if not robot.is_ur:
        console.print("The UR5 laser-tracker case, joint compliance and the sample bag's replay "
                      "are UR3/UR5 cases: left out for this arm.")
        return results
    results["realistic"] = realistic_case(console)
    results["compliance"] = compliance_case(console, robot, q_fit, layout, truth, q_held)
    results["replay"] = replay_case(console)
    return results


def replay_case(console: Console) -> dict:
    """Time `robot-phm replay` of the sample bag: reading, pairing and the assessment."""
    from ..io.config_file import sample_bag
    from ..kinematics import load_robot
    from ..monitoring.replay import replay_bag

    bag = sample_bag()
    counts = {}

    def once():
        counts.update(replay_bag(bag, load_robot("ur3"), robot_id="ur3-sim")[1])
    seconds = best_of(once)
    messages = sum(counts["messages"].values())
    console.print(f"Replay of {bag.name} ({messages} messages, one 30-pose loop assessed): "
                  f"{seconds:.2f} s, best of 3")
    return {"replay_s": seconds, "messages": messages}


def compliance_case(console, robot, q_fit, layout, truth, q_held) -> dict:
    """Injected joint compliance recovered; the term on data without compliance costs nothing."""
    from ..estimation import estimate
    from ..model import JointErrorModel, layout_from_data
    from ..monitoring.workflow import prediction_rms
    from ..sim.synthetic import make_measurements

    layout_c = layout_from_data(q_fit, 2, compliance=True)
    kappa = np.array([0.0, 1.0e-4, 1.5e-4, 2.0e-4, 2.0e-4, 0.0])      # rad/Nm
    soft = JointErrorModel(robot, layout_c, truth.joint_error_coefficients,
                           truth.camera_from_base, truth.flange_from_target, kappa)
    args = dict(sigma_joint=2e-5, sigma_position=2e-5, sigma_rotation=5e-5, seed=11)
    fit = estimate(make_measurements(soft, q_fit, **args).measurements, robot=robot,
                   layout=layout_c)
    sd = fit.parameter_sigma()[layout_c.compliance_slice]
    stiff = make_measurements(truth, q_fit, **args).measurements
    true_points = truth.camera_from_target(q_held)[:, :3, 3]
    without = prediction_rms(estimate(stiff, robot=robot, layout=layout).model, q_held,
                             true_points)
    with_term = prediction_rms(estimate(stiff, robot=robot, layout=layout_c).model, q_held,
                               true_points)
    cells = ", ".join(f"joint {j + 1} {fit.model.joint_compliance[j] * 1e6:.0f} +- "
                      f"{sd[j] * 1e6:.0f} (true {kappa[j] * 1e6:.0f})" for j in range(1, 5))
    console.print(f"Joint compliance (UR3, 120 6-D poses, urad/Nm): {cells}; joints 1 and 6 "
                  f"carry no gravity torque (not identifiable). On data without compliance the "
                  f"term moves the held-out RMS from {without * 1e6:.1f} to "
                  f"{with_term * 1e6:.1f} um.")
    return {"kappa": fit.model.joint_compliance.tolist(), "sigma": sd.tolist(),
            "rms_without_term_m": without, "rms_with_term_m": with_term}


def realistic_case(console: Console | None = None, n: int = 1000, seed: int = 21) -> dict:
    """The estimator on data that break the simulator's promises (a laser tracker on a UR5).

    1,000 3-D points clustered in part of the workspace; true noise 3x the sigmas the fit is
    told (6e-5 m and 6e-5 rad against 2e-5 and 2e-5); an unmodelled gravity sag of joints 2 and
    3 (1e-5 rad x cos of the link angles); 5 % gross outliers of 1-3 mm. Against the truth on
    1,000 held-out poses of the same region, and against the CRB at the true noise.
    """
    from ..estimation import cramer_rao_covariance, estimate
    from ..kinematics import load_robot
    from ..model import layout_from_data, loop_residual
    from ..sim.synthetic import make_measurements, realistic_truth, spread_joints

    console = console or Console()
    robot = load_robot("ur5")
    half = np.array([1.2, 1.0, 1.2, np.pi, np.pi, np.pi])
    centre = np.array([0.0, -1.6, 1.0, -1.2, 0.0, 0.0])
    q = centre + spread_joints(robot, n, seed=seed, half_range=half)
    layout = layout_from_data(q, 2)
    truth = realistic_truth(robot, layout, seed=3)
    true_sigma, told = (6e-5, 6e-5), (2e-5, 2e-5)          # (joint rad, position m)

    def sag(joints):
        out = np.zeros_like(joints)
        out[:, 1] = 1e-5 * np.cos(joints[:, 1])
        out[:, 2] = 1e-5 * np.cos(joints[:, 1] + joints[:, 2])
        return out

    rng = np.random.default_rng(seed)
    data = make_measurements(truth, q + sag(q), sigma_joint=true_sigma[0],
                             sigma_position=true_sigma[1], sigma_rotation=None, kind="point",
                             seed=seed, n_outliers=n // 20, outlier_size=1e-3)
    meas = data.measurements
    extra = rng.uniform(0, 2e-3, size=(len(data.outlier_indices), 3))
    measured = meas.measured.copy()
    measured[data.outlier_indices] += extra                 # outliers of 1 to ~3 mm
    commanded = q + (meas.joints - (q + sag(q)))            # the encoders read q + noise
    from ..estimation import Measurements

    claimed = Measurements.isotropic(commanded, measured, sigma_joint=told[0],
                                     sigma_position=told[1])
    started = time.perf_counter()
    fit = estimate(claimed, robot=robot, layout=layout)
    seconds = time.perf_counter() - started
    q_held = centre + spread_joints(robot, 1000, seed=seed + 1, half_range=half)
    true_points = truth.camera_from_target(q_held + sag(q_held))[:, :3, 3]
    rms = float(np.sqrt(np.mean(np.sum((fit.model.camera_from_target(q_held)[:, :3, 3]
                                        - true_points) ** 2, axis=1))))
    honest = Measurements.isotropic(commanded, measured, sigma_joint=true_sigma[0],
                                    sigma_position=true_sigma[1])
    good = np.setdiff1d(np.arange(n), data.outlier_indices)
    crb = cramer_rao_covariance(truth, honest.subset(good), fit.free)
    g = loop_residual(truth, q_held, truth.camera_from_target(q_held)[:, :3, 3]).d_parameters
    g = g[:, :, fit.free]
    crb_rms = float(np.sqrt(np.mean(np.einsum("nia,ab,nib->n", g, crb, g))))
    flagged = set(np.nonzero(fit.outliers)[0].tolist())
    injected = set(data.outlier_indices.tolist())
    factors = {k: v["factor"] for k, v in fit.variance_factors.items()}
    truth_factors = {"joints": true_sigma[0] / told[0], "positions": true_sigma[1] / told[1]}
    table = Table(title=f"realistic case: UR5, {n} 3-D points clustered, noise 3x the given "
                        "sigmas, unmodelled gravity sag, 5 % gross outliers")
    for col in ("figure", "value", "target"):
        table.add_column(col)
    table.add_row("RMS vs truth, held-out (um)", f"{rms * 1e6:.1f}", "")
    table.add_row("CRB at the true noise (um)", f"{crb_rms * 1e6:.1f}", "")
    table.add_row("RMS / CRB", f"{rms / crb_rms:.2f}", "<= 1.2")
    for k in factors:
        table.add_row(f"sigma factor {k}: estimated / true",
                      f"{factors[k]:.2f} +- {fit.variance_factors[k]['factor_sd']:.2f} / "
                      f"{truth_factors[k]:.2f}", "within 10 %")
    table.add_row("gross outliers flagged / injected", f"{len(flagged & injected)} / "
                  f"{len(injected)}", ">= 95 %")
    table.add_row("good poses flagged", f"{len(flagged - injected)} of {n - len(injected)}",
                  "<= 1 %")
    table.add_row("status, iterations", f"{fit.status}, {fit.iterations}", "converged")
    table.add_row("fit time (s, one BLAS thread)", f"{seconds:.2f}", "<= 1")
    console.print(table)
    return {"rms_m": rms, "crb_rms_m": crb_rms, "factors": factors,
            "flagged_true": len(flagged & injected), "injected": len(injected),
            "flagged_false": len(flagged - injected), "status": fit.status,
            "iterations": fit.iterations, "seconds": seconds}
