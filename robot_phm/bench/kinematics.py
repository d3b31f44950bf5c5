"""`robot-phm bench kinematics`: batch FK, all IK branches, and pinocchio's FK for comparison."""

from __future__ import annotations

import numpy as np
from rich.console import Console
from rich.table import Table

from .common import best_of


def kinematics(console: Console | None = None, robot_name: str = "ur3") -> dict:
    """Time batch FK (100,000 configurations), all IK branches (10,000 poses), and pinocchio FK."""
    import pinocchio as pin

    from ..kinematics import forward, inverse, inverse_many, load_robot
    from ..kinematics.urdf import robot_to_urdf

    console = console or Console()
    robot = load_robot(robot_name)
    rng = np.random.default_rng(0)
    q_fk = rng.uniform(-np.pi, np.pi, (100_000, 6))
    t_fk = best_of(lambda: forward(robot, q_fk))

    poses = forward(robot, rng.uniform(-np.pi, np.pi, (10_000, 6)))
    t_ik = best_of(lambda: inverse_many(robot, poses))
    joints, valid = inverse_many(robot, poses)
    reached = forward(robot, np.where(valid[..., None], joints, 0.0))
    ik_gap = float(np.abs(reached - poses[:, None])[valid].max())
    few = poses[:200]
    t_full = best_of(lambda: [inverse(robot, p) for p in few], repeats=1)
    n_full = int(np.mean([len(inverse(robot, p)) for p in few[:50]]))

    model = pin.buildModelFromXML(robot_to_urdf(robot))
    data = model.createData()
    frame = model.getFrameId("tool0")
    n_pin = 20_000

    def pin_fk():
        for qi in q_fk[:n_pin]:
            pin.framesForwardKinematics(model, data, qi)
            data.oMf[frame]

    t_pin = best_of(pin_fk, repeats=1)
    pin.framesForwardKinematics(model, data, q_fk[0])
    pin_gap = float(np.abs(data.oMf[frame].homogeneous - forward(robot, q_fk[0])).max())

    table = Table(title=f"Kinematics benchmark ({robot.name}, best of 3, one process)")
    for col in ("task", "size", "time (s)", "rate (/s)", "target"):
        table.add_column(col, justify="right")
    table.add_row("FK, numpy batch", "100,000 configs", f"{t_fk:.3f}", f"{1e5 / t_fk:,.0f}",
                  "<= 0.2 s")
    table.add_row("IK, all 8 branches", "10,000 poses", f"{t_ik:.3f}", f"{1e4 / t_ik:,.0f}",
                  "<= 0.5 s")
    table.add_row(f"IK with +-2pi reps (~{n_full}/pose)", "200 poses", f"{t_full:.3f}",
                  f"{200 / t_full:,.0f}", "")
    table.add_row("FK, pinocchio (python loop)", f"{n_pin:,} configs", f"{t_pin:.3f}",
                  f"{n_pin / t_pin:,.0f}", "")
    console.print(table)
    console.print(f"IK round trip max gap {ik_gap:.1e} (pose entries); pinocchio vs numpy FK "
                  f"{pin_gap:.1e} m; valid branches {valid.mean() * 8:.2f} per pose.")
    return {"fk_s": t_fk, "ik_s": t_ik, "pinocchio_rate": n_pin / t_pin, "ik_gap": ik_gap}
