"""`robot-phm bench coverage`: do the stated 95 % intervals contain the truth?

Synthetic path. The truth is the simulated cell's (config/sim_truth.yaml, at the sample run's
simulated time); the readings are made at the sample run's poses (bags/sample_run.mcap, the
30-pose loop) with the chain's noise: each pose's joint and camera covariance as the estimator
formed them from that run's windows. Two settings: the noise exactly as the windows state it,
and the noise times the variance factors the sample run's own fit estimated (what the chain
showed; the estimator is told the windows' covariances in both, as live). Each loop is fitted by
the project's estimator (workflow.calibrate) and assessed (accuracy_over_volume); the truth's
figures come from the same function (volume_figures) over the same evaluation joints. The
change size: pairs of loops, the second on the truth with joint 2's ez T1 changed (mean TCP
change 20 um), tested by change_test; its true size is true_change_size in the test's metric.

Chain path (--chain N): N loops of the short loop through the whole simulated graph (rendered
camera, windows, the estimator node), each assessment against the truth at its time.
"""

from __future__ import annotations

import time
from multiprocessing import Pool
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from ..assessment.change import Fit, change_test, true_change_size
from ..assessment.health import accuracy_over_volume, volume_figures
from ..io.config_file import config_path
from ..monitoring.workflow import calibrate, evaluation_joints
from .chain import chain_noise, draw
from .detection import CASES, Setup, _init_worker, sized

STATS = ("mean", "std", "max")
CHANGE_TCP_M = 20e-6


def _fit(args):
    chain, truth, factors, seed = args
    stored, _, summary = calibrate(truth.robot, draw(chain, truth, factors, seed), 2)
    return stored, summary


def _volume(args) -> dict:
    """One loop: the identified figures with their intervals and the truth's."""
    chain, factors, seed = args
    stored, summary = _fit((chain, chain.truth, factors, seed))
    q = evaluation_joints(stored.model)
    est = accuracy_over_volume(stored.model, stored.covariance, q)["position_3d"]
    true = volume_figures(chain.truth, q)[0]["position_3d"]
    return {"chi2_per_dof": summary["chi2_per_dof"],
            **{s: (est[s], *est[f"{s}_interval"], true[s]) for s in STATS}}


def _change(args) -> tuple[float, float, float, float]:
    """One pair: (estimated size, interval low, high, true size) of the change test."""
    chain, after_truth, factors, seed = args
    fits = []
    for truth, s in ((chain.truth, seed), (after_truth, seed + 1)):
        stored, summary = _fit((chain, truth, factors, s))
        fits.append(Fit.of(stored.model, stored.covariance, summary))
    sigma_p, sigma_r = chain.sigmas()
    test = change_test(fits[0], fits[1], chain.joints, sigma_position=sigma_p,
                       sigma_rotation=sigma_r)
    arm = test["arm"]
    true = true_change_size(chain.truth, after_truth, fits[0], fits[1], chain.joints,
                            sigma_position=sigma_p, sigma_rotation=sigma_r)
    return arm["size_rms_m"], *arm["size_rms_95_m"], true


def _covered(rows) -> float:
    return float(np.mean([lo <= true <= hi for _, lo, hi, true in rows]))


def _bias(rows) -> float:
    return float(np.mean([est - true for est, _, _, true in rows]))


def synthetic(console: Console, fits: int = 200, pairs: int = 100) -> dict:
    """Run the synthetic path; print and return the coverage per setting and statistic."""
    chain = chain_noise()
    sigma_p, sigma_r = chain.sigmas()
    console.print(f"Chain noise (sample run, {len(chain.joints)} windows): median camera sigma "
                  f"{sigma_p * 1e6:.1f} um / {np.degrees(sigma_r) * 3600:.1f}\" per axis, joints "
                  f"{np.sqrt(np.median(np.diagonal(chain.joint_covariance, axis1=1, axis2=2))):.1e}"
                  f" rad; its fit's factors: " + ", ".join(
                      f"{g} {f:.2f}" for g, f in chain.factors.items()))
    settings = {"as the windows state it": {}, "times the fit's factors": chain.factors}
    out: dict = {"fits": 0}
    table = Table(title=f"95 % intervals that contain the truth ({fits} loops per setting)")
    for col in ("noise", "chi2/dof", *(f"{s} covered" for s in STATS), "mean bias (um)"):
        table.add_column(col, justify="right")
    with Pool(2, initializer=_init_worker) as pool:
        for name, factors in settings.items():
            rows = pool.map(_volume, [(chain, factors, 1000 + i) for i in range(fits)],
                            chunksize=4)
            out["fits"] += len(rows)
            figures = {s: _covered([r[s] for r in rows]) for s in STATS}
            out[name] = {**figures, "chi2_per_dof": float(np.median([r["chi2_per_dof"]
                                                                      for r in rows])),
                         "mean_bias_m": _bias([r["mean"] for r in rows])}
            table.add_row(name, f"{out[name]['chi2_per_dof']:.2f}",
                          *(f"{100 * figures[s]:.1f} %" for s in STATS),
                          f"{out[name]['mean_bias_m'] * 1e6:+.2f}")
        console.print(table)
        # joint 2's ez T1 sized to the mean TCP change, as bench detection sizes its cases
        after = sized(Setup(chain.joints, chain.truth, evaluation_joints(chain.truth)), CASES[0],
                      CHANGE_TCP_M)
        change = Table(title=f"Change size (joint 2 ez T1, {CHANGE_TCP_M * 1e6:.0f} um mean TCP "
                             f"change; {pairs} pairs per setting)")
        for col in ("noise", "size covered", "true size (um)", "estimated (um, median)"):
            change.add_column(col, justify="right")
        for name, factors in settings.items():
            rows = pool.map(_change, [(chain, after, factors, 5000 + 2 * i)
                                      for i in range(pairs)], chunksize=2)
            out["fits"] += 2 * len(rows)
            out[name]["change_size"] = _covered(rows)
            change.add_row(name, f"{100 * _covered(rows):.1f} %",
                           f"{np.median([r[3] for r in rows]) * 1e6:.2f}",
                           f"{np.median([r[0] for r in rows]) * 1e6:.2f}")
        console.print(change)
    return out


def chain_path(console: Console, loops: int, out_dir: Path) -> dict:
    """Run `loops` loops of the short loop through the simulated graph; print the coverage."""
    from ..demos import cell as demo
    from ..demos.cell import loop_middle, truth_figures
    from ..storage.history import History
    from ..storage.model_file import model_from_dict

    out_dir = Path(out_dir)
    result = demo.run(console, out_dir=out_dir, loop_file=config_path("ur3_loop_short.yaml"),
                      loops=loops, wear_per_loop_m=0.0)
    history = History(out_dir / "demo" / "history.sqlite", create=False)
    rows = {s: [] for s in STATS}
    chi2 = []
    for record in result["records"]:
        _, doc = history.record(record["assessment_id"])
        stored = model_from_dict(doc)
        truth = truth_figures(stored, loop_middle(record))
        p = record["accuracy"]["position_3d"]
        for s in STATS:
            rows[s].append((p[s], *p[f"{s}_interval"], truth[f"{s}_m"]))
        chi2.append(record["fit"]["chi2_per_dof"])
    history.close()
    table = Table(title=f"Full simulated chain: {len(chi2)} loops of the 30-pose loop")
    for col in ("loop", "chi2/dof", *(f"{s} (mm, 95 %) vs truth" for s in STATS)):
        table.add_column(col, justify="right")
    for i, record in enumerate(result["records"]):
        table.add_row(record["loop_id"], f"{chi2[i]:.2f}", *(
            f"{rows[s][i][0] * 1e3:.4f} ({rows[s][i][1] * 1e3:.4f}-{rows[s][i][2] * 1e3:.4f}) "
            f"vs {rows[s][i][3] * 1e3:.4f}" for s in STATS))
    console.print(table)
    out = {s: _covered(rows[s]) for s in STATS}
    out["chi2_per_dof"] = float(np.median(chi2))
    console.print("covered: " + ", ".join(f"{s} {100 * out[s]:.0f} %" for s in STATS)
                  + f"; median chi2/dof {out['chi2_per_dof']:.2f}")
    return out


def coverage(console: Console | None = None, *, fits: int = 200, pairs: int = 100,
             chain_loops: int = 0, out_dir=None) -> dict:
    """Run the synthetic path (and with chain_loops > 0 the full chain); return the figures."""
    import tempfile

    console = console or Console(width=max(Console().width, 110))
    started = time.perf_counter()
    out = {"synthetic": synthetic(console, fits, pairs)}
    console.print(f"synthetic path: {out['synthetic']['fits']} fits in "
                  f"{time.perf_counter() - started:.0f} s on 2 cores")
    if chain_loops:
        began = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            out["chain"] = chain_path(console, chain_loops, Path(out_dir or tmp))
        console.print(f"chain path: {chain_loops} loops in {time.perf_counter() - began:.0f} s")
    return out
