"""`robot-phm bench stereo --user-rig`: the instrument as a user has it, calibrated by
calibrate-rig from rendered board views, against the rig the images were made with.

Each calibration: 20 views of a board rendered through the shipped rig (the default renderer:
blur 0.6 px, sensor noise), the board's centre in a 0.3 m cube about 1 m out (0.85-1.15 m),
tilted up to 30 deg; three ways: the shipped 140 mm target calibrated as calibrate-rig did
before (OpenCV per camera, then the extrinsics with the intrinsics fixed), the same views
through the joint bundle (calibrate-rig now), and the 350 x 280 mm calibration board
(config/calibration_board.yaml) through the joint bundle.

(a) The rig's error where the loop measures: the sample run's 30 poses (bags/sample_run.mcap;
0.69-1.50 m, 0.5 m across), measured from noise-free corners with the user's rig; RMS of the
board centre's error before and after the best rigid alignment (the part camera_from_base
cannot absorb), against what the calibration's covariance predicts (rig_error).
(b) Through the estimator on that loop: the readings with the user's rig error plus the
chain's noise (as `bench coverage` draws it), fitted; the volume mean against the perfect
rig's from the same noise, with and without the rig's share carried (Measurements.systematic).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from multiprocessing import Pool

import numpy as np
from rich.console import Console
from rich.table import Table

VIEWS = 20
SETUPS = {"shipped target, OpenCV per camera (before)": ("charuco_target.yaml", False),
          "shipped target, joint bundle": ("charuco_target.yaml", True),
          "calibration board, joint bundle": ("calibration_board.yaml", True)}


@dataclass(frozen=True)
class _Case:
    setup: str
    seed: int


def _init():
    import cv2

    from .detection import _init_worker

    _init_worker()
    cv2.setNumThreads(1)


def _context():
    from ..io.config_file import config_path
    from ..sensing.rig import load_rig
    from ..sensing.target import load_target
    from .chain import chain_noise

    chain = chain_noise()
    return (load_rig(config_path("stereo_rig.yaml")),
            load_target(config_path("charuco_target.yaml")), chain,
            chain.truth.camera_from_target(chain.joints))


def _fit(chain, rig, true_rig, target, poses, seed, modes=None, **options):
    """Return the volume position figures of a fit to readings measured with `rig`."""
    from ..assessment.health import accuracy_over_volume
    from ..estimation import Measurements
    from ..monitoring.workflow import calibrate, evaluation_joints
    from ..sensing.rig_error import measured_poses
    from .chain import draw

    drawn = draw(chain, chain.truth, {}, seed)
    _, _, found = measured_poses(rig, true_rig, target, poses)
    # The rig's error (measured with `rig` against the truth) on the left of the chain's noise.
    moved = np.array([m.camera_from_target @ np.linalg.inv(p) for m, p in zip(found, poses)])
    meas = Measurements(drawn.joints, moved @ drawn.measured, drawn.joint_covariance,
                        drawn.measurement_covariance, systematic=modes)
    stored, _, summary = calibrate(chain.truth.robot, meas, 2, **options)
    q = evaluation_joints(chain.truth)
    figures = accuracy_over_volume(stored.model, stored.total_covariance, q)["position_3d"]
    # What the rig's 1-sd error adds to chi2/dof that no parameter absorbs: the loop sees it.
    seen = summary["systematic_chi2_visible"] / summary["dof"] if modes is not None else None
    return figures["mean"], figures["mean_interval"], summary["chi2_per_dof"], seen


def _case(case: _Case) -> dict:
    from ..io.config_file import config_path
    from ..sensing.calibration import calibrate_rig
    from ..sensing.render import StereoRenderer, random_target_poses
    from ..sensing.rig_error import (loop_poses, measured_poses, rigid_residual,
                                     systematic_error, systematic_modes)
    from ..sensing.target import load_target

    rig, target, chain, poses = _context()
    board_file, joint = SETUPS[case.setup]
    board = load_target(config_path(board_file))
    renderer = StereoRenderer(rig, board)
    views = random_target_poses(rig, board, VIEWS, seed=case.seed, spread=0.15,
                                max_tilt=np.radians(30.0))
    started = time.perf_counter()
    cal = calibrate_rig([renderer.render(p, seed=1000 * case.seed + i)
                         for i, p in enumerate(views)], board, joint=joint)
    seconds = time.perf_counter() - started
    truth = poses[:, :3, :3] @ target.centre + poses[:, :3, 3]
    centres, _, _ = measured_poses(cal.rig, rig, target, poses)
    near = loop_poses(rig, target, 1.0, 0.2)
    near_truth = near[:, :3, :3] @ target.centre + near[:, :3, 3]
    near_centres, _, _ = measured_poses(cal.rig, rig, target, near)
    out = {"setup": case.setup, "seconds": seconds,
           "working_m": float(np.sqrt((rigid_residual(near_centres - near_truth, near_truth)
                                       ** 2).sum(axis=1).mean())),
           "absolute_m": float(np.sqrt(((centres - truth) ** 2).sum(axis=1).mean())),
           "aligned_m": float(np.sqrt((rigid_residual(centres - truth, truth) ** 2).sum(
               axis=1).mean())),
           "perfect": _fit(chain, rig, rig, target, poses, case.seed),
           "user": _fit(chain, cal.rig, rig, target, poses, case.seed)}
    if cal.bundle is not None:
        worth = systematic_error(cal.rig, cal.uncertainty, target, poses=poses)
        out["predicted_m"] = worth.after_alignment_rms_m
        out["depth_scale_sd"] = worth.depth_scale_sd
        modes = systematic_modes(cal.uncertainty, cal.rig, target, poses)
        out["carried"] = _fit(chain, cal.rig, rig, target, poses, case.seed, modes)
        # How plainly this loop sees the rig's 1-sd error at the chain's stated noise (no
        # variance factors): the chi2/dof it adds that no parameter absorbs.
        out["seen"] = _fit(chain, rig, rig, target, poses, case.seed, modes, robust=False,
                           variance_components=False)[3]
    return out


def user_rig(console: Console | None = None, calibrations: int = 6) -> dict:
    """Print and return the user-rig figures over `calibrations` calibrations per setup."""
    console = console or Console(width=max(Console().width, 120))
    started = time.perf_counter()
    cases = [_Case(s, seed) for s in SETUPS for seed in range(calibrations)]
    with Pool(2, initializer=_init) as pool:
        rows = pool.map(_case, cases, chunksize=1)
    table = Table(title=f"(a) The user's rig where the loop measures ({VIEWS} views per "
                        f"calibration, {calibrations} calibrations; board centre at the sample "
                        "run's 30 poses, noise-free corners; um RMS over the poses)")
    for col in ("calibration", "absolute (median)", "after rigid alignment: median",
                "RMS", "predicted RMS", "depth scale sd (ppm)",
                "at 1 m, 0.2 m cube: aligned RMS", "s per calibration"):
        table.add_column(col, justify="right")
    out = {}
    for setup in SETUPS:
        mine = [r for r in rows if r["setup"] == setup]
        aligned = np.array([r["aligned_m"] for r in mine])
        predicted = np.array([r.get("predicted_m", np.nan) for r in mine])
        out[setup] = {"aligned_median_m": float(np.median(aligned)),
                      "aligned_rms_m": float(np.sqrt(np.mean(aligned ** 2))),
                      "predicted_rms_m": float(np.sqrt(np.mean(predicted ** 2))),
                      "absolute_median_m": float(np.median([r["absolute_m"] for r in mine])),
                      "working_rms_m": float(np.sqrt(np.mean([r["working_m"] ** 2
                                                              for r in mine])))}
        table.add_row(setup, f"{out[setup]['absolute_median_m'] * 1e6:.0f}",
                      f"{out[setup]['aligned_median_m'] * 1e6:.1f}",
                      f"{out[setup]['aligned_rms_m'] * 1e6:.1f}",
                      "-" if np.isnan(predicted).all() else
                      f"{out[setup]['predicted_rms_m'] * 1e6:.1f}",
                      "-" if "depth_scale_sd" not in mine[0] else
                      f"{np.median([r['depth_scale_sd'] for r in mine]) * 1e6:.0f}",
                      f"{out[setup]['working_rms_m'] * 1e6:.1f}",
                      f"{np.median([r['seconds'] for r in mine]):.1f}")
    console.print(table)
    table = Table(title="(b) Through the estimator (the 30-pose loop, the chain's noise): the "
                        "volume mean with the user's rig against the perfect rig's from the "
                        "same noise")
    for col in ("calibration", "chi2/dof (median)", "|mean - perfect| median um",
                "inside the perfect rig's 95 %", "perfect inside the user's 95 %",
                "... with the rig's share carried", "half-width um: user, carried",
                "chi2/dof the rig's 1-sd error adds (at the stated noise)"):
        table.add_column(col, justify="right")
    for setup in SETUPS:
        mine = [r for r in rows if r["setup"] == setup]

        def inside(key):
            return float(np.mean([r[key][1][0] <= r["perfect"][0] <= r[key][1][1]
                                  for r in mine]))
        def half(key):
            return float(np.median([0.5 * (r[key][1][1] - r[key][1][0]) for r in mine]))
        carried = "carried" in mine[0]
        out[setup].update({
            "chi2_per_dof": float(np.median([r["user"][2] for r in mine])),
            "mean_gap_m": float(np.median([abs(r["user"][0] - r["perfect"][0]) for r in mine])),
            "in_perfect_interval": float(np.mean([
                r["perfect"][1][0] <= r["user"][0] <= r["perfect"][1][1] for r in mine])),
            "inside": inside("user"), "inside_carried": inside("carried") if carried else None,
            "half_width_m": half("user"), "half_width_carried_m": half("carried")
            if carried else None,
            "seen": float(np.median([r["seen"] for r in mine])) if carried else None})
        table.add_row(setup, f"{out[setup]['chi2_per_dof']:.2f}",
                      f"{out[setup]['mean_gap_m'] * 1e6:.1f}",
                      f"{100 * out[setup]['in_perfect_interval']:.0f} %",
                      f"{100 * out[setup]['inside']:.0f} %",
                      f"{100 * out[setup]['inside_carried']:.0f} %" if carried else "-",
                      f"{half('user') * 1e6:.1f}, "
                      + (f"{half('carried') * 1e6:.1f}" if carried else "-"),
                      f"{np.median([r['seen'] for r in mine]):.1f}" if carried else "-")
    console.print(table)
    perfect = rows[0]["perfect"]
    console.print(f"perfect rig: mean {perfect[0] * 1e3:.4f} mm (95 % {perfect[1][0] * 1e3:.4f}-"
                  f"{perfect[1][1] * 1e3:.4f}), chi2/dof {perfect[2]:.2f} (first draw)")
    console.print("targets: after rigid alignment <= 20 um with 20 views (issue 29); the perfect "
                  "rig's mean inside the user rig's stated interval")
    console.print(f"bench took {time.perf_counter() - started:.0f} s on 2 processes")
    return out
