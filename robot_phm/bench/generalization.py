"""`robot-phm bench generalization`: how well a calibration from a user's few poses predicts
poses it never saw, inside its joint ranges and over the arm's whole joint space.

A simulated truth with angle-dependent errors over the whole joint space (realistic_truth at
order 3 over the arm's limits, +-pi at most); user sets of 30, 40 and 60 poses confined to
`share` of each joint's range around a random centre, 6-D and 3-D; each calibrated at every
fixed order (the default prior) and with --order auto, then validated as `robot-phm validate`
does on another session (its instrument elsewhere: the base registered again) of 400 poses
inside the calibration set's joint box and 800 over the whole joint space. The nominal arm
(its transforms fitted on the same poses) and the truth itself (the noise floor) beside them.
Figures are printed, never asserted.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from rich.console import Console
from rich.table import Table

from ..assessment.validation import validate
from ..kinematics import load_robot
from ..kinematics.se3 import make_transform, so3_exp
from ..model import ParameterLayout
from ..monitoring.workflow import calibrate
from ..sim.synthetic import make_measurements, realistic_truth
from ..storage.model_file import StoredModel

NOISE = {"sigma_joint": 2e-5, "sigma_position": 1.5e-5, "sigma_rotation": 5e-5}
ORDERS = (0, 1, 2, 3)


def _sets(robot, truth, n_poses: int, kind: str, share: float, seed: int):
    """Return (the calibration Measurements, {'inside' | 'whole': (joints, measured)})."""
    rng = np.random.default_rng(seed)
    lower, upper = np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi)
    centre = lower + (upper - lower) * rng.uniform(0.5 * share, 1 - 0.5 * share,
                                                   size=robot.n_joints)
    half = 0.5 * share * (upper - lower)
    q_cal = centre + half * (2 * rng.random((n_poses, robot.n_joints)) - 1)
    cal = make_measurements(truth, q_cal, kind=kind, seed=seed + 1, **NOISE).measurements
    # Another session: the instrument stands elsewhere (its base is registered again).
    moved = replace(truth, camera_from_base=truth.camera_from_base @ make_transform(
        so3_exp(np.array([0.02, -0.03, 0.4])), np.array([0.2, -0.1, 0.05])))
    box_lo, box_hi = q_cal.min(axis=0), q_cal.max(axis=0)
    tests = {"inside": box_lo + (box_hi - box_lo) * rng.random((400, robot.n_joints)),
             "whole": lower + (upper - lower) * rng.random((800, robot.n_joints))}
    out = {}
    for i, (name, q) in enumerate(tests.items()):
        data = make_measurements(moved, q, kind=kind, seed=seed + 2 + i, **NOISE).measurements
        out[name] = (data.joints, data.measured)
    return cal, out


def generalization(robot_names=("kuka_kr6_r900.urdf", "ur3"), sizes=(30, 40, 60),
                   kinds=("pose", "point"), share: float = 0.4, seed: int = 0,
                   console: Console | None = None) -> list[dict]:
    """Print and return the validation RMS (m) of every model on every set."""
    console = console or Console(width=150)
    rows = []
    for robot_name in robot_names:
        robot = load_robot(robot_name)
        lower, upper = np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi)
        truth = realistic_truth(robot, ParameterLayout.from_range(3, lower, upper), seed=seed)
        table = Table(title=f"{robot.name}: position RMS on another session's poses (mm, base "
                            f"registered), calibration poses in {share * 100:.0f} % of each "
                            "joint's range")
        for col in ("set", "test", "truth", "nominal", *(f"K={k}" for k in ORDERS), "auto",
                    "auto chose"):
            table.add_column(col, justify="right")
        for kind in kinds:
            for n in sizes:
                cal, tests = _sets(robot, truth, n, kind, share, seed + n)
                fits, chose, seconds = {}, "", 0.0
                for order in (*ORDERS, "auto"):
                    started = time.perf_counter()
                    try:
                        fits[order] = calibrate(robot, cal, order)[0]
                    except ValueError:
                        fits[order] = None
                    if order == "auto":
                        seconds = time.perf_counter() - started
                        chose = fits[order].fit["order_selection"]["label"]
                floor = StoredModel(truth, kind, np.zeros((1, 1)))
                for test, (q, measured) in tests.items():
                    figures = {k: None if s is None else
                               validate(s, q, measured)["model"]["all"]["rms_m"]
                               for k, s in fits.items()}
                    nominal = validate(fits[0], q, measured)["nominal"]["all"]["rms_m"]
                    true = validate(floor, q, measured)["model"]["all"]["rms_m"]
                    row = {"robot": robot.name, "kind": kind, "poses": n, "test": test,
                           "truth_m": true, "nominal_m": nominal, "auto_chose": chose,
                           "auto_seconds": seconds, **{f"K{k}_m": v for k, v in figures.items()}}
                    rows.append(row)
                    table.add_row(f"{n} {'6-D' if kind == 'pose' else '3-D'}", test,
                                  *(_mm(v) for v in (true, nominal,
                                                     *(figures[k] for k in ORDERS),
                                                     figures["auto"])), chose)
        console.print(table)
    _verdict(console, rows)
    return rows


def _mm(value) -> str:
    return "-" if value is None else f"{value * 1e3:.4f}"


def _verdict(console: Console, rows: list[dict]) -> None:
    """Print the issue's three checks over all rows."""
    worse_nominal = [r for r in rows if r["Kauto_m"] > r["nominal_m"]]
    inside = [r for r in rows if r["test"] == "inside"]
    best = [min(v for k, v in r.items() if k.startswith("K") and k != "Kauto_m"
                and v is not None) for r in inside]
    ratio = [r["Kauto_m"] / b for r, b in zip(inside, best)]
    whole = [r for r in rows if r["test"] == "whole"]
    worse_k0 = [r for r in whole if r["Kauto_m"] > r["K0_m"]]
    console.print(f"auto worse than nominal: {len(worse_nominal)} of {len(rows)} sets")
    console.print(f"auto against the best fixed order inside the range: ratio median "
                  f"{np.median(ratio):.3f}, max {np.max(ratio):.3f} (within 10 %: "
                  f"{sum(x <= 1.1 for x in ratio)} of {len(ratio)})")
    console.print(f"auto worse than K=0 over the whole joint space: {len(worse_k0)} of "
                  f"{len(whole)} sets"
                  + "".join(f"\n  {r['robot']} {r['poses']} {r['kind']}: auto "
                            f"{r['Kauto_m'] * 1e3:.4f} against K=0 {r['K0_m'] * 1e3:.4f} mm"
                            for r in worse_k0))
    console.print(f"auto's selection took {np.median([r['auto_seconds'] for r in rows]):.1f} s "
                  "median a set (one BLAS thread)")

