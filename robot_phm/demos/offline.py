"""`robot-phm demo --offline`: the no-ROS demo of the error model (`make demo` runs the whole
graph instead: demos/cell.py): a known wear pattern on joint 2, the TCP deviation it causes over
the working volume, and its blind identification from a simulated loop.
"""

from __future__ import annotations

import time

import numpy as np
from rich.console import Console
from rich.table import Table

from ..assessment.accuracy import accuracy_text, covers
from ..assessment.health import accuracy_over_volume, root_cause, volume_figures
from ..assessment.volume import cartesian_grid, check_round_trip
from ..kinematics import load_robot
from ..model import ERROR_COMPONENTS, JointErrorModel, ParameterLayout


def worn_joint_model(robot, order: int = 2) -> JointErrorModel:
    """Return a UR3 model whose joint 2 (shoulder lift) shows wear: the demo's hidden truth.

    An angular error that grows with the angle (0.3 mrad linear, 0.15 mrad quadratic over +-pi),
    a 30 um radial run-out and a 50 urad tilt; small errors on two other joints. Constant dz and ez
    terms are left out on purpose: they are the gauge (a constant turn about the next axis is an
    offset of the next joint), so no loop measurement could attribute them to joint 2.
    """
    layout = ParameterLayout.from_range(order, -np.pi * np.ones(6), np.pi * np.ones(6))
    c = np.zeros(layout.coefficient_shape)
    ez, dx, ey, ex = (ERROR_COMPONENTS.index(n) for n in ("ez", "dx", "ey", "ex"))
    c[1, ez, 1:3] = [3e-4, 1.5e-4]
    c[1, dx, 1] = 3e-5
    c[1, ex, 0] = 5e-5
    c[2, ey, 1] = 5e-5
    c[4, ex, 0] = -5e-5
    return JointErrorModel(robot, layout, c)


def _mm(x: float) -> str:
    return f"{x * 1e3:.3f}"


def offline(console: Console | None = None) -> dict:
    """Run the offline demo (no ROS): the error model and a blind identification."""
    console = console or Console()
    started = time.perf_counter()
    robot = load_robot("ur3")
    console.rule("[bold]robot_phm demo: UR3 kinematics and the joint-error model")
    dh = Table(title="UR3 standard DH (m, rad)")
    for col in ("joint", "name", "d", "a", "alpha", "limits"):
        dh.add_column(col)
    for j in range(robot.n_joints):
        dh.add_row(str(j + 1), robot.joint_names[j], f"{robot.d[j]:.5f}", f"{robot.a[j]:.5f}",
                   f"{robot.alpha[j]:+.4f}", f"[{robot.lower[j]:+.2f}, {robot.upper[j]:+.2f}]")
    console.print(dh)

    poses, q = cartesian_grid(robot, spacing=0.04)
    console.print(f"Commanded grid: {len(poses)} TCP poses (tool down, 40 mm spacing) over the "
                  f"working volume; nominal IK round-trip gap "
                  f"{check_round_trip(robot, poses, q):.1e} m.")

    model = worn_joint_model(robot)
    stats, _ = volume_figures(model, q)
    table = Table(title="TCP deviation with the injected wear (attained - commanded, base and "
                  "tool aligned)")
    for col in ("figure", "mean", "std", "max"):
        table.add_column(col, justify="right")
    for key, label in (("x", "X (mm)"), ("y", "Y (mm)"), ("z", "Z (mm)"),
                       ("position_3d", "3-D (mm)")):
        s = stats[key]
        table.add_row(label, _mm(s["mean"]), _mm(s["std"]), _mm(s["max"]))
    s = stats["orientation"]
    table.add_row("orientation (arcsec)", *(f"{np.degrees(s[k]) * 3600:.1f}"
                                            for k in ("mean", "std", "max")))
    console.print(table)

    per_joint = Table(title="Which joint moves the TCP: each joint's error alone")
    per_joint.add_column("joint")
    per_joint.add_column("3-D mean (mm)", justify="right")
    per_joint.add_column("3-D max (mm)", justify="right")
    per_joint.add_column("orientation max (arcsec)", justify="right")
    ranking = root_cause(model, q)
    for row in sorted(ranking, key=lambda r: r["joint"]):
        per_joint.add_row(f"{row['joint']} {row['name']}", _mm(row["mean_m"]), _mm(row["max_m"]),
                          f"{np.degrees(row['orientation_max_rad']) * 3600:.1f}")
    console.print(per_joint)
    worst = ranking[0]["joint"] - 1
    console.print(f"Largest contribution: joint {worst + 1} ({robot.joint_names[worst]}), "
                  f"as injected.")
    identified = _identify(console, robot, model)
    console.print(f"Done in {time.perf_counter() - started:.2f} s.")
    return {"poses": len(poses), "statistics": stats, "worst_joint": worst + 1,
            "identified": identified}


def _identify(console: Console, robot, truth: JointErrorModel) -> dict:
    """Measure the worn arm with a simulated 6-D instrument and identify it blind."""
    from ..estimation import estimate
    from ..model import layout_from_data
    from ..sim.synthetic import (
        DEFAULT_CAMERA_FROM_BASE,
        DEFAULT_FLANGE_FROM_TARGET,
        make_measurements,
        spread_joints,
    )

    console.rule("[bold]Blind identification from a simulated 120-pose loop")
    truth = JointErrorModel(robot, truth.layout, truth.joint_error_coefficients,
                            DEFAULT_CAMERA_FROM_BASE, DEFAULT_FLANGE_FROM_TARGET)
    q = spread_joints(robot, 120, seed=1, half_range=0.95 * np.pi)
    data = make_measurements(truth, q, sigma_joint=2e-5, sigma_position=2e-5,
                             sigma_rotation=5e-5, n_outliers=2, seed=2)
    started = time.perf_counter()
    result = estimate(data.measurements, robot=robot, layout=layout_from_data(q, 2))
    fit_s = time.perf_counter() - started
    q_eval = spread_joints(robot, 1000, seed=3, half_range=0.9 * np.pi)
    est = accuracy_over_volume(result.model, result.covariance, q_eval)["position_3d"]
    true = volume_figures(truth, q_eval)[0]["position_3d"]
    top = root_cause(result.model, q_eval)[0]
    console.print(f"Camera 20 um / 50 urad, encoders 2e-5 rad, 2 gross outliers planted "
                  f"(found: poses {sorted(result.outlier_reasons)}, planted "
                  f"{data.outlier_indices.tolist()}).")
    console.print(f"Fit: {result.status} in {result.iterations} iterations, {fit_s:.2f} s; "
                  f"chi2/dof {result.chi2_per_dof:.3f}; condition {result.observability['condition']:.1f}.")
    console.print(f"TCP accuracy over the volume (base and tool aligned): identified "
                  f"{accuracy_text(est, digits=4)}; truth {true['mean'] * 1e3:.4f} mm mean "
                  f"({covers(est, true['mean'])}), {true['max'] * 1e3:.4f} mm max.")
    console.print(f"Root cause: joint {top['joint']} ({top['name']}), mostly "
                  f"{top['dominant_component']} ({top['share'] * 100:.0f} % of the deviation).")
    return {"root_cause_joint": top["joint"], "mean_m": est["mean"], "truth_mean_m": true["mean"],
            "outliers": sorted(result.outlier_reasons)}
