"""`robot-phm demo`: what the project does today, on built-in defaults.

Builds the default UR3, injects a known wear pattern on joint 2, and shows how far the TCP moves
from where the controller thinks it is, over a grid that fills the working volume.
"""

from __future__ import annotations

import time

import numpy as np
from rich.console import Console
from rich.table import Table

from .assessment.accuracy import deviation_statistics, pose_deviation
from .assessment.volume import cartesian_grid, check_round_trip
from .kinematics import forward, load_robot
from .model import ERROR_COMPONENTS, JointErrorModel, ParameterLayout


def worn_joint_model(robot, order: int = 2) -> JointErrorModel:
    """Return a UR3 model whose joint 2 (shoulder lift) shows wear: the demo's hidden truth.

    Angular positioning error growing with the angle (0.2 mrad offset, 0.3 mrad linear,
    0.15 mrad quadratic over +-pi) and a 30 um radial run-out; small errors on the other joints.
    """
    layout = ParameterLayout.from_range(order, -np.pi * np.ones(6), np.pi * np.ones(6))
    c = np.zeros(layout.coefficient_shape)
    ez, dx, ey = (ERROR_COMPONENTS.index(n) for n in ("ez", "dx", "ey"))
    c[1, ez, :3] = [2e-4, 3e-4, 1.5e-4]
    c[1, dx, 1] = 3e-5
    c[2, ey, 1] = 5e-5
    c[4, ez, 0] = -1e-4
    return JointErrorModel(robot, layout, c)


def _mm(x: float) -> str:
    return f"{x * 1e3:.3f}"


def run(console: Console | None = None) -> dict:
    """Run the demo and print its tables; return the figures it printed."""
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
    position, orientation = pose_deviation(forward(robot, q), model.base_from_flange(q))
    stats = deviation_statistics(position, orientation)
    table = Table(title="TCP deviation with the injected wear (attained - commanded)")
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
    contributions = []
    for j in range(robot.n_joints):
        only = np.zeros_like(model.joint_error_coefficients)
        only[j] = model.joint_error_coefficients[j]
        p, o = pose_deviation(forward(robot, q), model.with_coefficients(only).base_from_flange(q))
        norm = np.linalg.norm(p, axis=1)
        contributions.append(float(norm.mean()))
        per_joint.add_row(f"{j + 1} {robot.joint_names[j]}", _mm(norm.mean()), _mm(norm.max()),
                          f"{np.degrees(o.max()) * 3600:.1f}")
    console.print(per_joint)
    worst = int(np.argmax(contributions))
    console.print(f"Largest contribution: joint {worst + 1} ({robot.joint_names[worst]}), "
                  f"as injected. Done in {time.perf_counter() - started:.2f} s.")
    return {"poses": len(poses), "statistics": stats, "worst_joint": worst + 1}
