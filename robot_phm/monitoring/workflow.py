"""The offline jobs behind the CLI and each loop's assessment: calibrate from readings, assess a
stored model, write the assessment. Pure, no ROS."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..assessment.compensation import compensation_errors, compensation_figures
from ..assessment.health import (accuracy_over_volume, extrapolation_figures,
                                 joint_error_functions, root_cause)
from ..assessment.thermal import loop_conditions, one_temperature
from ..assessment.volume import cartesian_grid
from ..estimation import PRIOR_SIGMA, Measurements, estimate, fit_transforms
from ..estimation.selection import Candidate, fit_candidate, select_model
from ..kinematics import RobotModel
from ..model import JointErrorModel, layout_from_data
from ..model.thermal import ThermalSensitivity
from ..storage.files import write_json_atomic
from ..storage.model_file import StoredModel


def prediction_rms(model: JointErrorModel, joints, measured) -> float:
    """Return the RMS position gap (m) between predicted and measured target positions."""
    predicted = model.camera_from_target(joints)[:, :3, 3]
    points = measured[:, :3, 3] if np.ndim(measured) == 3 else measured
    return float(np.sqrt(np.mean(np.sum((predicted - points) ** 2, axis=1))))


def _scalar(value):
    """Return a scalar prior sigma as a float, None for none or one per coefficient."""
    return float(value) if value is not None and np.ndim(value) == 0 else None


def calibrate(robot: RobotModel, measurements: Measurements, order="auto", *,
              compliance: bool = False, candidate: Candidate | None = None,
              thermal: ThermalSensitivity | None = None, **kwargs):
    """Return (StoredModel, EstimationResult, summary dict) for one measurement set.

    order: the Chebyshev order K, or 'auto': the order and the prior's strength on the
    angle-dependent terms chosen by prediction on poses left out (estimation.selection), unless
    `candidate` names the choice already made (a history keeps one). kwargs go to `estimate`.
    With the joints' temperatures in the measurements, each pose is first moved to the loop's
    mean temperature (assessment.thermal.one_temperature, with `thermal`, default the
    material's prior): the model holds at the loop's conditions, summary["conditions"].
    """
    conditions = loop_conditions(measurements)
    if measurements.temperatures is not None:
        sensitivity = thermal or ThermalSensitivity.prior(robot.n_joints)
        measurements = one_temperature(measurements, robot, measurements.temperatures,
                                       sensitivity)
        conditions["sensitivity"] = "given" if thermal is not None else "prior"
    selection = None
    if candidate is not None or order == "auto":
        kwargs.pop("prior_sigma", None)            # the candidate states its prior
    if candidate is None and order == "auto":
        selection = select_model(measurements, robot, compliance=compliance, **kwargs)
        candidate = selection.chosen
    if candidate is not None:
        result = fit_candidate(measurements, robot, candidate, compliance=compliance, **kwargs)
        layout, order = result.model.layout, candidate.order
    else:
        layout = layout_from_data(measurements.joints, int(order), compliance=compliance)
        result = estimate(measurements, robot=robot, layout=layout, **kwargs)
    used = ~result.outliers
    joints, measured = measurements.joints[used], measurements.measured[used]
    # "Before" is the nominal arm with the camera and target transforms fitted on the same
    # poses: what calibrating the rig alone gives, the fair comparison for the model.
    nominal = fit_transforms(measurements.subset(used), robot)
    before = prediction_rms(nominal, joints, measured)
    after = prediction_rms(result.model, joints, measured)
    summary = {
        "poses": len(measurements), "kind": measurements.kind, "order": order,
        "status": result.status, "message": result.message, "iterations": result.iterations,
        "chi2": result.chi2, "dof": result.dof, "chi2_per_dof": result.chi2_per_dof,
        "condition": result.observability["condition"], "observability": result.observability,
        "free_parameters": int(len(result.free)), "fixed": result.fixed_reasons,
        "outliers": {str(k): v for k, v in result.outlier_reasons.items()},
        "prediction_rms_before_m": before, "prediction_rms_after_m": after,
        "rounds": result.rounds,
        "candidate": candidate.to_dict() if candidate is not None else {
            "order": int(order), "angle_prior_sigma": _scalar(kwargs.get("prior_sigma",
                                                                         PRIOR_SIGMA))},
        "order_selection": None if selection is None else selection.to_dict(),
        "validity_range_rad": np.stack([layout.joint_lower, layout.joint_upper], 1).tolist(),
        "nominal": {"camera_from_base": nominal.camera_from_base.tolist(),
                    "flange_from_target": nominal.flange_from_target.tolist(),
                    "prediction_rms_m": before},
        "correlated_pairs": [list(p) for p in result.correlated_pairs[:20]],
        "variance_factors": result.variance_factors,
        "downweighted_poses": int(np.sum((result.pose_weights > 0) & (result.pose_weights < 1))),
        "weakly_constrained": result.weak, "warnings": result.warnings,
        "conditions": conditions,
    }
    if compliance:
        sd = result.parameter_sigma()[layout.compliance_slice]
        summary["joint_compliance_rad_per_Nm"] = [
            {"value": float(v), "sigma": float(e)} for v, e in zip(result.model.joint_compliance,
                                                                    sd)]
    if result.systematic_covariance is not None:
        visible, total = result.systematic_visibility
        summary["systematic_modes"] = int(len(measurements.systematic))
        # How much of the shared error the loop sees in its residuals (could estimate), in
        # chi2 at 1 sd, against all of it; the rest the parameters take (the figures' share).
        summary["systematic_chi2_visible"] = visible
        summary["systematic_chi2_total"] = total
    stored = StoredModel(result.model, measurements.kind, result.covariance, summary,
                         result.systematic_covariance)
    return stored, result, summary


def evaluation_joints(model: JointErrorModel, n_joint_space: int = 1000, seed: int = 0):
    """Return evaluation joints (N, n) inside the model's range: a joint-space Latin hypercube
    plus the reachable tool-down Cartesian grid (5 cm; 10 cm for an arm without the analytic
    inverse, whose numerical one costs ~100x more a pose)."""
    from scipy.stats import qmc

    layout = model.layout
    unit = qmc.LatinHypercube(d=layout.n_joints, seed=seed).random(n_joint_space)
    q_joint = layout.joint_lower + unit * (layout.joint_upper - layout.joint_lower)
    _, q_grid = cartesian_grid(model.robot, spacing=0.05 if model.robot.is_ur else 0.1)
    inside = np.all((q_grid >= layout.joint_lower) & (q_grid <= layout.joint_upper), axis=1)
    return np.concatenate([q_joint, q_grid[inside]])


def working_volume_joints(robot: RobotModel, n: int = 1000, seed: int = 1) -> np.ndarray:
    """Return joints (n, joints) spread over the arm's whole joint space (a Latin hypercube
    over its limits, +-pi at most: beyond that a turn repeats a configuration)."""
    from scipy.stats import qmc

    lower, upper = np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi)
    return lower + qmc.LatinHypercube(d=robot.n_joints, seed=seed).random(n) * (upper - lower)


def assess(stored: StoredModel, *, q=None, functions=None,
           sigma_position: float | None = None) -> dict:
    """Return the assessment of a stored model: accuracy, joint errors, root cause.

    q: evaluation joints (default `evaluation_joints`); functions: the model's
    `joint_error_functions` when the caller already has them.
    """
    model = stored.model
    q = evaluation_joints(model) if q is None else q
    # The figures' intervals hold the rig calibration's share when the readings stated it.
    accuracy = accuracy_over_volume(model, stored.total_covariance, q)
    if stored.systematic_covariance is not None:
        accuracy["systematic_included"] = True
        accuracy["random_only"] = accuracy_over_volume(model, stored.covariance, q)[
            "position_3d"]
    if functions is None:
        functions = joint_error_functions(model, stored.total_covariance)
    ranking = root_cause(model, q)
    worst = ranking[0]
    compensation = compensation_figures(stored, q)
    out = {
        "robot": model.robot.name, "evaluation_poses": int(len(q)),
        "accuracy": accuracy,
        "joint_errors": [{"joint": f.joint, "component": f.component,
                          "magnitude": f.magnitude,
                          "significance": None if not np.isfinite(f.significance)
                          else f.significance} for f in functions],
        "root_cause": ranking,
        "compensation": compensation,
        # What full compensation leaves, as the other figures: the expected error, not 1 sd.
        "after_compensation_3d_m": {"mean": compensation["full_m"],
                                    "max": compensation["full_max_m"]},
        "verdict": (f"joint {worst['joint']} ({worst['name']}) dominates: "
                    f"{worst['mean_m'] * 1e3:.3f} mm mean TCP deviation, mostly "
                    f"{worst['dominant_component']}"),
        "frames": "attained - commanded flange position in the base frame fixed by the gauge",
        # The figures above are over the model's range; how much of the arm lies beyond it.
        "extrapolation": {"evaluated": extrapolation_figures(model, q),
                          "working_volume": extrapolation_figures(
                              model, working_volume_joints(model.robot))},
    }
    if sigma_position is not None:
        out["certifiable_above_m"] = 4 * sigma_position
        out["accuracy"]["position_3d"]["certifiable"] = bool(
            accuracy["position_3d"]["mean"] >= 4 * sigma_position)
    return out


def write_assessment(stored: StoredModel, out_dir) -> dict:
    """Write assessment.json, error_distribution.png and joint_errors.png; return the report."""
    from ..assessment.plots import plot_compensation, plot_error_distribution, plot_joint_errors

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    q = evaluation_joints(stored.model)
    functions = joint_error_functions(stored.model, stored.total_covariance)
    report = assess(stored, q=q, functions=functions)
    write_json_atomic(out / "assessment.json", report)
    plot_error_distribution(stored.model, q, out / "error_distribution.png")
    plot_joint_errors(functions, out / "joint_errors.png")
    plot_compensation(compensation_errors(stored, q), out / "compensation.png")
    return report
