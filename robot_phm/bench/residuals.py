"""`robot-phm bench residuals BAG`: the chain's loop residual split by its source.

A recording of the simulated cell with every topic (`robot-phm demo`, not --record-inputs-only)
holds what the estimator saw (the windows of /joint_states and /stereo/target_pose) and what was
true (/sim/truth/camera_from_target, the target's true pose). At each static window:

    camera:  the window's mean measured pose against the true pose in the window (camera
             frame), normalised by the window's stated covariance (what the camera contributes);
    joints:  the true model at the window's mean joint readings against the true pose,
             normalised by the readings' stated covariance through the loop's Jacobian;
    wear:    the true model at the window's time against the true model at the loop's middle
             (what a static fit of a wearing arm cannot follow; no covariance states it);

and the whole: the true model at the readings against the measured pose, normalised by both,
which is what the estimator's chi2 would read at the truth. Each is printed as the RMS of the
normalised residual per component (1 where the stated noise is right).
"""

from __future__ import annotations

import numpy as np
from rich.console import Console
from rich.table import Table

from ..io import topics
from ..io.bag import read_messages
from ..io.config_file import config_path
from ..io.messages import pose_to_matrix, stamp_to_seconds
from ..kinematics import load_robot
from ..kinematics.se3 import invert, se3_log, so3_log
from ..model import loop_residual
from ..monitoring.replay import replay_bag
from ..planning.cell import default_cell_path, load_cell
from ..sim.truth import load_sim_truth

COMPONENTS = ("x", "y", "z", "rx", "ry", "rz")


def _true_poses(bag) -> tuple[np.ndarray, np.ndarray]:
    stamps, poses = [], []
    for _, _, _, msg in read_messages(bag, {topics.SIM_TRUE_TARGET_POSE}):
        stamps.append(stamp_to_seconds(msg.header.stamp))
        poses.append(pose_to_matrix(msg.pose))
    if not stamps:
        raise ValueError(f"{bag}: no {topics.SIM_TRUE_TARGET_POSE}; record a simulated run with "
                         "every topic (robot-phm demo, without --record-inputs-only)")
    order = np.argsort(stamps)
    return np.array(stamps)[order], np.array(poses)[order]


def split(bag, truth_file=None) -> dict:
    """Return the normalised residuals (N, 6) per source at each window of the bag's first loop,
    with the stated and the true poses (see the module docstring)."""
    robot = load_robot("ur3")
    found: dict = {}
    records, _ = replay_bag(bag, robot, robot_id="ur3-sim", measurements=found)
    record = records[0]
    meas = found[record["loop_id"]]
    sim = load_sim_truth(truth_file or config_path("sim_truth.yaml"),
                         load_cell(default_cell_path()))
    t_true, p_true = _true_poses(bag)
    stamps = meas.stamps
    # The true pose of a window: the truth's samples within 0.5 s of its mean frame stamp (the
    # arm is at rest there; their spread is printed).
    true, spread = [], []
    for t in stamps:
        near = np.abs(t_true - t) <= 0.5
        ref = p_true[np.argmin(np.abs(t_true - t))]
        dev = np.array([se3_log(invert(ref) @ p) for p in p_true[near]])
        true.append(ref)
        spread.append(np.abs(dev).max(axis=0) if len(dev) else np.zeros(6))
    true = np.array(true)
    middle = 0.5 * (stamps.min() + stamps.max())
    out = {"camera": [], "joints": [], "wear": [], "total": [], "loop_id": record["loop_id"],
           "chi2_per_dof": record["fit"]["chi2_per_dof"],
           "truth_spread": np.array(spread), "wear_um": []}
    for i, t in enumerate(stamps):
        model = sim.model(robot, float(t))
        q = meas.joints[i:i + 1]
        cov_m = meas.measurement_covariance[i]
        # The correction (dt, dphi) that moves the measured pose onto the true one, in the
        # camera frame: the frame and order of the window's covariance.
        cam = np.r_[true[i][:3, 3] - meas.measured[i][:3, 3],
                    so3_log(true[i][:3, :3] @ meas.measured[i][:3, :3].T)]
        out["camera"].append(cam / np.sqrt(np.diag(cov_m)))
        res = loop_residual(model, q, true[i:i + 1])                 # model(q_read) vs true
        jq = res.d_joints[0]
        cov_q = jq @ meas.joint_covariance[i] @ jq.T
        out["joints"].append(res.f[0] / np.sqrt(np.diag(cov_q)))
        total = loop_residual(model, q, meas.measured[i:i + 1])
        cov_t = jq @ meas.joint_covariance[i] @ jq.T + total.d_measurement[0] @ cov_m @ \
            total.d_measurement[0].T
        out["total"].append(total.f[0] / np.sqrt(np.diag(cov_t)))
        worn = loop_residual(sim.model(robot, float(middle)), q, model.camera_from_target(q))
        out["wear"].append(worn.f[0] / np.sqrt(np.diag(cov_t)))
        out["wear_um"].append(np.linalg.norm(worn.f[0][:3]) * 1e6)
    for key in ("camera", "joints", "wear", "total"):
        out[key] = np.array(out[key])
    return out


def residuals(bag, console: Console | None = None, truth_file=None) -> dict:
    """Print the split of the bag's first loop; return it."""
    console = console or Console(width=max(Console().width, 110))
    out = split(bag, truth_file)
    table = Table(title=f"Loop {out['loop_id']}: RMS of the normalised residual per source; camera "
                        f"in the camera frame, the others in the target frame "
                        f"({len(out['total'])} windows; 1 = as stated; the fit read chi2/dof "
                        f"{out['chi2_per_dof']:.2f})")
    table.add_column("source")
    for c in COMPONENTS:
        table.add_column(c, justify="right")
    for key, label in (("camera", "camera: measured vs true pose"),
                       ("joints", "joints: true model at the readings vs true pose"),
                       ("wear", "wear within the loop (not stated anywhere)"),
                       ("total", "total at the truth (what chi2 reads)")):
        rms = np.sqrt(np.mean(out[key] ** 2, axis=0))
        table.add_row(label, *(f"{v:.2f}" for v in rms))
    console.print(table)
    spread = out["truth_spread"].max(axis=0)
    console.print(f"true pose within each window: largest spread {spread[:3].max() * 1e6:.2f} um, "
                  f"{np.degrees(spread[3:].max()) * 3600:.2f}\"; wear within the loop: up to "
                  f"{max(out['wear_um']):.2f} um of target position against the loop's middle")
    return out
