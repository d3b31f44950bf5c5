"""Printed scores of a loop against the test method's targets, and the loop's 3-D plot."""

from __future__ import annotations

import numpy as np

from ..kinematics import forward
from .cell import Cell
from .loop_file import Loop
from .segments import joint_path, linear_path

# Targets of the default UR3 loop (issue 4 of the project): what `plan` checks and prints.
TARGETS = {"poses": 60, "span_deg": 180.0, "bins": 8, "condition": 100.0, "run_time_s": 600.0,
           "planning_s": 60.0}


def _mark(ok: bool) -> str:
    return "ok " if ok else "LOW"


def score_lines(scores: dict, *, planning_s: float | None = None) -> list[str]:
    """Return human-readable lines of a loop's scores, each target marked ok or LOW."""
    t = TARGETS
    obs = scores["observability"]
    lines = [f"poses: {scores['poses']} ({scores['linear_segments']} straight segments, "
             f"{scores['joint_segments']} joint moves)  [{_mark(scores['poses'] >= t['poses'])}"
             f" >= {t['poses']}]",
             "joint   range exercised (deg)    span   10-deg bins  evenness   cell limits (deg)"]
    for j in scores["joints"]:
        ok = j["span_deg"] >= t["span_deg"] and j["bins"] >= t["bins"]
        lines.append(f"  {j['joint']}    {j['min_deg']:8.1f} .. {j['max_deg']:7.1f}   "
                     f"{j['span_deg']:6.1f}   {j['bins']:4d}        {j['evenness']:.2f}     "
                     f"{j['limits_deg'][0]:.0f} .. {j['limits_deg'][1]:.0f}   [{_mark(ok)}]")
    cart = scores["cartesian"]
    lines.append("target positions: span x {:.2f} y {:.2f} z {:.2f} m, hull {:.4f} m^3, mean "
                 "neighbour distance {:.3f} m".format(*cart["span_m"], cart["hull_volume_m3"],
                                                      cart["mean_neighbour_distance_m"]))
    lines.append(f"observability (K = {obs['order']}, {obs['parameters']} identifiable "
                 f"parameters, whitened and column-scaled): condition {obs['condition']:.1f} "
                 f"[{_mark(obs['condition'] <= t['condition'])} <= {t['condition']:.0f}], "
                 f"O1 {obs['O1']:.3g}, O4 {obs['O4']:.3g}")
    minutes = scores["run_time_s"] / 60
    lines.append(f"predicted run time: {minutes:.1f} min "
                 f"[{_mark(scores['run_time_s'] <= t['run_time_s'])} <= "
                 f"{t['run_time_s'] / 60:.0f} min]")
    if planning_s is not None:
        lines.append(f"planning time: {planning_s:.1f} s [{_mark(planning_s <= t['planning_s'])} "
                     f"<= {t['planning_s']:.0f} s]")
    return lines


def plot_loop(cell: Cell, loop: Loop, path) -> None:
    """Draw the target positions and the paths between them in 3-D (base frame) to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    offset = np.r_[cell.target.centre_in_flange, 1.0]

    def centres(q):
        return (forward(cell.robot, q) @ offset)[..., :3]

    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    for prev, pose in zip(loop.poses, loop.poses[1:]):
        if pose.motion == "linear":
            q, _ = linear_path(cell.robot, prev.joints, pose.base_from_flange)
            q = np.array([prev.joints, pose.joints]) if q is None else q
            style = {"color": "tab:blue", "lw": 1.2}
        else:
            q = joint_path(prev.joints, pose.joints)
            style = {"color": "tab:gray", "lw": 0.6, "alpha": 0.7}
        c = centres(q)
        ax.plot(c[:, 0], c[:, 1], c[:, 2], **style)
    stops = centres(loop.joints)
    points = ax.scatter(stops[:, 0], stops[:, 1], stops[:, 2], c=np.arange(len(stops)),
                        cmap="viridis", s=18, depthshade=False)
    eyes = cell.camera_centres()
    ax.scatter(eyes[:, 0], eyes[:, 1], eyes[:, 2], marker="^", color="tab:red", s=40,
               label="cameras")
    ax.scatter([0], [0], [0], marker="s", color="k", s=40, label="robot base")
    ax.plot([], [], color="tab:blue", label="straight segment")
    ax.plot([], [], color="tab:gray", label="joint move")
    fig.colorbar(points, ax=ax, shrink=0.6, pad=0.12, label="pose order")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{loop.robot} fixed loop: {len(loop.poses)} poses (target centre, base frame)")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_box_aspect(np.ptp(np.vstack([stops, eyes, np.zeros((1, 3))]), axis=0))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
