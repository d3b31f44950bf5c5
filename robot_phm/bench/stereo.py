"""`robot-phm bench stereo`: corner bias, pose accuracy and the rig self-check, sharp and soft.

Images come from the project's renderer with faithful optics (RenderSettings.optics: 8 x 8
sub-pixels, a texture ramp of 0.15 px, the lens blur applied before the pixel average), at the
default rig and target, the board about 1 m out. Throughput is the pipeline's alone (detection,
refinement, triangulation, 2-view fit), one core, rendering excluded.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from rich.console import Console
from rich.table import Table

OPTICS = [("sharp (blur 0)", 0.0, 0.0), ("blur 0.25 px", 0.25, 0.0), ("blur 0.5 px", 0.5, 0.0),
          ("blur 1 px", 1.0, 0.0), ("defocus disc r 1 px", 0.0, 1.0)]
POSE_OPTICS = [("sharp (blur 0)", 0.0), ("soft (blur 1 px)", 1.0)]
FRAMES_PER_WINDOW = 6        # frames at one pose: a static window of the loop has at least 6
RIG_WINDOWS = 64             # one loop of poses


def _wrong_rigs(rig) -> dict:
    """Return the rig files the self-check must catch: k1 off by 0.02, baseline off by 0.5 mm."""
    k1 = np.array([0.02, 0, 0, 0, 0])
    wrong_k1 = replace(rig, left=replace(rig.left, dist_coeffs=rig.left.dist_coeffs + k1),
                       right=replace(rig.right, dist_coeffs=rig.right.dist_coeffs + k1))
    moved = rig.right_from_left.copy()
    moved[:3, 3] *= 1 + 0.5e-3 / np.linalg.norm(moved[:3, 3])
    return {"right rig file": rig, "k1 off by 0.02": wrong_k1,
            "baseline off by 0.5 mm": replace(rig, right_from_left=moved)}


def _pose_error(estimated: np.ndarray, truth: np.ndarray) -> np.ndarray:
    from ..kinematics.se3 import so3_log

    return np.r_[estimated[:3, 3] - truth[:3, 3], so3_log(estimated[:3, :3] @ truth[:3, :3].T)]


def corner_bias(rig, target, n_poses: int) -> list[dict]:
    """Return per optics the mean and max corner error (px) on noise-free images, both methods."""
    from ..sensing.charuco import CornerDetector
    from ..sensing.render import RenderSettings, StereoRenderer, random_target_poses

    poses = random_target_poses(rig, target, n_poses, seed=31)
    layout = target.chessboard_corners()
    detectors = {"model": CornerDetector(target), "subpix": CornerDetector(target, "subpix")}
    rows = []
    for name, blur, defocus in OPTICS:
        renderer = StereoRenderer(rig, target, RenderSettings.optics(
            blur, defocus, read_noise=0.0, shot_noise=0.0, gain_range=(1.0, 1.0)))
        errors = {k: [] for k in detectors}
        sigma = []
        for pose in poses:
            image = renderer.render_view(0, pose, np.random.default_rng(0))
            truth_all = rig.left.project(layout @ pose[:3, :3].T + pose[:3, 3])
            for key, detector in detectors.items():
                corners = detector.detect(image)
                errors[key].append(np.linalg.norm(corners.pixels - truth_all[corners.ids], axis=1))
                if key == "model":
                    sigma.append(corners.sigma_px)
        row = {"optics": name, "corners": len(np.concatenate(errors["model"])),
               "sigma_px": float(np.nanmedian(np.concatenate(sigma)))}
        for key, e in errors.items():
            e = np.concatenate(e)
            row[f"{key}_mean"], row[f"{key}_max"] = float(e.mean()), float(e.max())
        rows.append(row)
    return rows


def pose_accuracy(rig, target, n_poses: int, blur: float, rig_windows: int) -> dict:
    """Measure n_poses noisy pairs with both refinements; also the rig check's windows.

    The first rig_windows poses get FRAMES_PER_WINDOW frames each, measured with the right rig
    and the wrong ones; a window is flagged when the camera's monitor says "inconsistent" after
    its frames (the monitor combines the latest frames, as the node does).
    """
    from ..sensing.monitor import MeasurementMonitor, MonitorThresholds
    from ..sensing.render import RenderSettings, StereoRenderer, random_target_poses
    from ..sensing.stereo import StereoPoseEstimator

    renderer = StereoRenderer(rig, target, RenderSettings.optics(blur))
    estimators = {k: StereoPoseEstimator(rig, target, refinement=k) for k in ("model", "subpix")}
    checks = {name: StereoPoseEstimator(r, target) for name, r in _wrong_rigs(rig).items()}
    limits = MonitorThresholds(rig_check_frames=FRAMES_PER_WINDOW)
    flagged = {name: 0 for name in checks}
    z_values = {name: [] for name in checks}
    results = {k: {"errors": [], "nees": [], "seconds": 0.0, "rejected": 0} for k in estimators}
    for i, pose in enumerate(random_target_poses(rig, target, n_poses, seed=7)):
        frames = FRAMES_PER_WINDOW if i < rig_windows else 1
        pairs = [renderer.render(pose, seed=1000 * i + k) for k in range(frames)]
        for key, estimator in estimators.items():
            started = time.perf_counter()
            m = estimator.measure(*pairs[0])
            results[key]["seconds"] += time.perf_counter() - started
            if not m.accepted:
                results[key]["rejected"] += 1
                continue
            e = _pose_error(m.camera_from_target, pose)
            results[key]["errors"].append(e)
            results[key]["nees"].append(e @ np.linalg.solve(m.covariance, e))
        if i >= rig_windows:
            continue
        for name, estimator in checks.items():
            monitor = MeasurementMonitor()           # one window: its frames alone
            for k, pair in enumerate(pairs):
                m = estimator.measure(*pair)
                monitor.record(m, float(k))
                if m.accepted:
                    z_values[name].append(m.self_check["scale_z"])
            _, _, values = monitor.status(float(frames), limits)
            flagged[name] += values.get("rig_check") == "inconsistent"
    windows = min(rig_windows, n_poses)
    return {"results": results, "flagged": {k: v / windows for k, v in flagged.items()},
            "z": {k: np.array(v) for k, v in z_values.items()}, "windows": windows}


def _render_rate(rig, target, n_poses: int = 20) -> float:
    from ..sensing.render import StereoRenderer, random_target_poses

    renderer = StereoRenderer(rig, target)
    poses = random_target_poses(rig, target, n_poses, seed=5)
    started = time.perf_counter()
    for i, pose in enumerate(poses):
        renderer.render(pose, seed=i)
    return n_poses / (time.perf_counter() - started)


def stereo(console: Console | None = None, robot_name: str = "ur3", n_poses: int = 200,
           bias_poses: int = 10) -> dict:
    """Print the corner bias, pose accuracy and rig self-check tables (issue targets below)."""
    import cv2

    from ..io.config_file import config_path
    from ..sensing.rig import load_rig
    from ..sensing.target import load_target

    console = console or Console(width=max(Console().width, 120))
    cv2.setNumThreads(1)            # figures are per core, like the BLAS limit of the CLI
    rig, target = load_rig(config_path("stereo_rig.yaml")), load_target(config_path(
        "charuco_target.yaml"))
    started = time.perf_counter()
    bias = corner_bias(rig, target, bias_poses)
    table = Table(title=f"Corner error on noise-free renders, {bias_poses} poses around 1 m "
                        f"(px; the method's bias)")
    for col in ("optics", "corners", "fitted blur px", "cornerSubPix mean", "max",
                "model fit mean", "max"):
        table.add_column(col)
    for r in bias:
        table.add_row(r["optics"], str(r["corners"]), f"{r['sigma_px']:.2f}",
                      f"{r['subpix_mean']:.4f}", f"{r['subpix_max']:.3f}",
                      f"{r['model_mean']:.4f}", f"{r['model_max']:.3f}")
    console.print(table)

    table = Table(title=f"Target pose, {n_poses} rendered noisy pairs around 1 m (rig f = "
                        f"{rig.left.focal_length:.0f} px, baseline {rig.baseline * 1e3:.0f} mm)")
    for col in ("optics", "corners", "accepted", "position RMS um", 'rotation RMS "', "NEES/6",
                "pairs/s"):
        table.add_column(col)
    checks = {}
    out = {"bias": bias, "pose": {}}
    for name, blur in POSE_OPTICS:
        run = pose_accuracy(rig, target, n_poses, blur, RIG_WINDOWS)
        checks[name] = run
        for key, label in (("model", "model fit"), ("subpix", "cornerSubPix")):
            r = run["results"][key]
            e = np.array(r["errors"])
            pos = 1e6 * np.sqrt((e[:, :3] ** 2).sum(axis=1).mean())
            rot = np.degrees(np.sqrt((e[:, 3:] ** 2).sum(axis=1).mean())) * 3600
            rate = n_poses / r["seconds"]
            table.add_row(name, label, f"{len(e)}/{n_poses}", f"{pos:.1f}", f"{rot:.0f}",
                          f"{np.mean(r['nees']) / 6:.2f}", f"{rate:.1f}")
            out["pose"][(name, key)] = {"position_um": pos, "rotation_arcsec": rot,
                                        "nees": np.mean(r["nees"]) / 6, "pairs_per_s": rate}
    console.print(table)

    from ..sensing.monitor import MonitorThresholds

    table = Table(title=f"Rig self-check: windows of {FRAMES_PER_WINDOW} frames at one pose, "
                        f"{RIG_WINDOWS} poses (one loop), flagged when the board scale the views "
                        f"agree on is > {MonitorThresholds().rig_check_z:g} sd off")
    for col in ("optics", "rig file", "windows flagged", "frame |z| median", "frame |z| min"):
        table.add_column(col)
    for name, run in checks.items():
        for rig_name, share in run["flagged"].items():
            z = np.abs(run["z"][rig_name])
            table.add_row(name, rig_name, f"{100 * share:.1f} %", f"{np.median(z):.1f}",
                          f"{z.min():.1f}")
    console.print(table)
    out["rig_check"] = {name: run["flagged"] for name, run in checks.items()}
    out["render_rate"] = _render_rate(rig, target)
    console.print(f"default renderer (the live simulation's): {out['render_rate']:.1f} stereo "
                  f"pairs/s at 1280x1024, one core")
    console.print("targets: corner bias <= 0.02 px at every blur; pose <= 20 um and <= 60\" RMS, "
                  "NEES/6 in 0.8-1.2, sharp and soft; >= 30 pairs/s on one core; a wrong rig "
                  "file flagged in >= 95 % of windows (and the right one in few)")
    console.print(f"bench took {time.perf_counter() - started:.0f} s")
    return out
