"""`robot-phm bench check`: the check loop's false alarms, power and naming, and its robot time.

Truth as bench/detection.py's (the simulated cell's hidden truth on the full loop's range), at the
chain's noise per pose (detection.chain_sigmas: the sample run's windows times its fit's
factors, the noise the check loop is planned for). The accepted models are baselines as
the estimator keeps them: three full 64-pose loops, each fitted by the project's estimator,
pooled. A check loop is planned for the budget (planning/check_loop.py) from the full loop's
poses; its readings come from the truth, unchanged (false alarms, and the p-values' uniformity)
or with one single cause changed by a mean TCP change over the volume (the size argument), for
every single cause the change test names (change.component_hypotheses). Found: the arm flagged;
named: the verdict's cause is the changed one (or tied with it). Beside each cause's measured
power, the power assessment.check predicts for it (a lower bound: one test of the family).
"""

from __future__ import annotations

import time
from multiprocessing import Pool

import numpy as np
from rich.console import Console
from rich.table import Table
from scipy import stats

from ..assessment.change import DEFAULT_ALPHA, component_hypotheses, verdict
from ..assessment.check import (check_test, detectable_changes, positional, reading_covariance,
                                tcp_per_unit)
from ..estimation.measurements import Measurements
from ..io.config_file import config_path
from ..monitoring.assess import DEFAULT_BASELINE_LOOPS
from ..planning import load_cell, load_loop
from ..planning.check_loop import loop_motion, plan_check, tour
from ..planning.executor import ExecutionLimits
from ..sim.synthetic import make_measurements
from .detection import Runner, _init_worker, chain_sigmas, make_setup

CURVE_SIZES_M = (2e-6, 3.5e-6, 5e-6)     # the power curve's sizes, beside size_m

def _check_one(args) -> tuple[float, bool, tuple]:
    """Return (p-value, arm flagged, the verdict's cause: (joint, component, tied joints) or
    ()) of one check."""
    base, truth, q, sigmas, seed, alpha = args
    data = make_measurements(truth, q, sigma_joint=sigmas[0], sigma_position=sigmas[1],
                             sigma_rotation=sigmas[2], seed=seed)
    test = check_test(base, data.measurements, alpha=alpha)
    cause = verdict(test)["cause"]
    named = (cause["joint"], cause["component"], tuple(cause["or_joints"])) if cause else ()
    return test["arm"]["p_value"], test["arm"]["changed"], named


def check_bench(console: Console | None = None, *, budget_s: float = 60.0,
                size_m: float = 10e-6, repeats: float = 1.0,
                alpha: float = DEFAULT_ALPHA) -> dict:
    """Run the bench and print its tables; return the figures."""
    console = console or Console(width=max(Console().width, 110))
    started = time.perf_counter()
    sigmas, noise_line = chain_sigmas()
    setup = make_setup(sigmas=sigmas)
    full = load_loop(config_path("ur3_loop.yaml"))
    cell = load_cell(full.cell_path())
    motion = loop_motion(full, cell)
    plan = plan_check(cell, full, budget_s, motion, setup.q_eval, sigmas=setup.sigmas)
    q = plan.loop.joints
    limits = ExecutionLimits()
    full_time = float(sum(p.move_time + p.dwell + limits.settle_time for p in full.poses))
    # What ordering alone could give the full loop: its poses' joint moves in the file's order
    # and in the best tour found (both closed; collisions not checked, so a bound).
    qf = full.joints
    moves = np.array([[motion.joint_move_time(a, b) for b in qf] for a in qf])
    file_moves = float(sum(moves[k - 1, k] for k in range(len(qf))))
    _, toured = tour(moves)
    console.print(noise_line)
    out: dict = {"check_poses": len(q), "check_robot_time_s": plan.robot_time_s,
                 "full_robot_time_s": full_time, "budget_s": budget_s, "size_m": size_m,
                 "full_joint_moves_file_order_s": file_moves,
                 "full_joint_moves_best_tour_s": toured}
    n_base = max(int(4 * repeats), 2)
    n_null = max(int(250 * repeats), 20)
    n_cause = max(int(5 * repeats), 2)
    layout = setup.truth.layout
    hyps = [h for j in range(1, layout.n_joints + 1) for h in component_hypotheses(layout, j)]
    t_unit = tcp_per_unit(setup.truth, hyps, setup.q_eval)
    moving = positional(t_unit)
    with Pool(2, initializer=_init_worker) as pool:
        run = Runner(pool)
        bases, _ = run.baselines(setup, n_base, DEFAULT_BASELINE_LOOPS)
        seed = 50_000
        jobs = []
        for b in bases:
            for _ in range(n_null):
                jobs.append((b, setup.truth, q, setup.sigmas, seed, alpha))
                seed += 1
        null = pool.map(_check_one, jobs, chunksize=16)
        p = np.array([r[0] for r in null])
        out["false_alarms"] = float(np.mean([r[1] for r in null]))
        out["null_checks"] = len(null)
        out["null_uniform_ks_p"] = float(stats.kstest(p[p < 1.0], "uniform").pvalue)
        jobs, owners = [], []            # owners: (cause, size) of each job
        for size, per_base in ((size_m, n_cause), *((c, max(n_cause // 2, 1))
                                                    for c in CURVE_SIZES_M)):
            for h, hyp in enumerate(hyps):
                if not moving[h]:
                    continue                 # moves no TCP position: has no size to inject
                c = setup.truth.joint_error_coefficients.copy().reshape(-1)
                c[hyp.indices[0]] += size / t_unit[h]
                changed = setup.truth.with_coefficients(c.reshape(
                    setup.truth.joint_error_coefficients.shape))
                for b in bases:
                    for _ in range(per_base):
                        jobs.append((b, changed, q, setup.sigmas, seed, alpha))
                        owners.append((h, size))
                        seed += 1
        results = pool.map(_check_one, jobs, chunksize=16)
    curve = {}
    for size in CURVE_SIZES_M:
        rates = [np.mean([results[i][1] for i, o in enumerate(owners) if o == (h, size)])
                 for h in sorted({h for h, z in owners if z == size})]
        curve[f"{size * 1e6:g} um"] = {"mean_found": float(np.mean(rates)),
                                       "worst_found": float(np.min(rates)),
                                       "causes_at_95": float(np.mean(np.array(rates) >= 0.95))}
    keep = [i for i, o in enumerate(owners) if o[1] == size_m]
    results = [results[i] for i in keep]
    owners = np.array([owners[i][0] for i in keep])
    sigma_meas = Measurements.isotropic(q, setup.truth.camera_from_target(q),
                                        sigma_joint=setup.sigmas[0],
                                        sigma_position=setup.sigmas[1],
                                        sigma_rotation=setup.sigmas[2])
    predicted = detectable_changes(bases[0], q, reading_covariance(bases[0].model, sigma_meas),
                                   setup.q_eval, alpha=alpha)
    predicted_by_name = {(c["joint"], c["component"]): c["tcp_m"] for c in predicted["causes"]}
    rows = []
    for h in sorted(set(owners.tolist())):
        mine = [results[i] for i in np.flatnonzero(owners == h)]
        found = float(np.mean([r[1] for r in mine]))
        exact = [bool(r[1] and r[2] and r[2][:2] == (hyps[h].joint, hyps[h].name))
                 for r in mine]
        # or among the joints whose causes explain it as well (parallel axes' zero offsets)
        tied = [e or bool(r[1] and r[2] and hyps[h].joint in r[2][2])
                for e, r in zip(exact, mine)]
        rows.append({"joint": hyps[h].joint, "component": hyps[h].name, "found": found,
                     "named": float(np.mean(exact)), "named_among_tied": float(np.mean(tied)),
                     "predicted_95_tcp_m": predicted_by_name.get(
                         (hyps[h].joint, hyps[h].name), float("inf"))})
    out["causes"] = rows
    out["power_curve"] = curve
    found = np.array([r["found"] for r in rows])
    out["causes_found_95"] = float(np.mean(found >= 0.95))
    out["mean_found"] = float(found.mean())
    out["min_found"] = float(found.min())
    out["mean_named"] = float(np.mean([r["named"] for r in rows]))
    out["mean_named_among_tied"] = float(np.mean([r["named_among_tied"] for r in rows]))
    out["predicted_worst_95_tcp_m"] = predicted["worst_tcp_m"]
    out["seconds"] = time.perf_counter() - started
    _print(console, out, plan, alpha)
    return out


def _print(console: Console, out: dict, plan, alpha: float) -> None:
    table = Table(title=f"Check loop: {out['check_poses']} poses, {out['check_robot_time_s']:.1f}"
                        f" s robot time (budget {out['budget_s']:g} s); the full loop "
                        f"{out['full_robot_time_s']:.1f} s")
    for col in ("joint", "found: worst / mean", "named: worst / mean", "named least",
                "predicted 95 % at (worst)"):
        table.add_column(col, justify="right")
    for joint in sorted({r["joint"] for r in out["causes"]}):
        mine = [r for r in out["causes"] if r["joint"] == joint]
        worst = min(mine, key=lambda r: (r["named"], r["found"]))
        table.add_row(str(joint), f"{min(r['found'] for r in mine):.0%} / "
                                  f"{np.mean([r['found'] for r in mine]):.0%}",
                      f"{min(r['named'] for r in mine):.0%} / "
                      f"{np.mean([r['named'] for r in mine]):.0%}", worst["component"],
                      f"{max(r['predicted_95_tcp_m'] for r in mine) * 1e6:.1f} um")
    console.print(table)
    console.print(
        f"no change: {out['null_checks']} checks, false alarms {out['false_alarms']:.2%} "
        f"(alpha {alpha:g}), p-values uniform: KS p = {out['null_uniform_ks_p']:.2f}\n"
        f"a {out['size_m'] * 1e6:g} um change of each of {len(out['causes'])} single causes: "
        f"found in {out['mean_found']:.1%} of checks (worst cause {out['min_found']:.0%}; "
        f"{out['causes_found_95']:.0%} of the causes at >= 95 %), named in "
        f"{out['mean_named']:.1%} (among tied causes of other joints {out['mean_named_among_tied']:.1%}); predicted: every cause found at 95 % from "
        f"{out['predicted_worst_95_tcp_m'] * 1e6:.1f} um\n"
        "power against size (found, mean over causes / worst cause / causes at >= 95 %): "
        + "; ".join(f"{k} {v['mean_found']:.0%} / {v['worst_found']:.0%} / "
                    f"{v['causes_at_95']:.0%}" for k, v in out["power_curve"].items()) + "\n"
        f"robot time: check {out['check_robot_time_s']:.1f} s against the full loop's "
        f"{out['full_robot_time_s']:.1f} s ({out['check_robot_time_s'] / out['full_robot_time_s']:.0%})"
        f"\nordering alone, the full loop's joint moves (closed, collisions not checked): "
        f"{out['full_joint_moves_file_order_s']:.1f} s in the file's order, "
        f"{out['full_joint_moves_best_tour_s']:.1f} s in the best tour found "
        f"({1 - out['full_joint_moves_best_tour_s'] / out['full_joint_moves_file_order_s']:.0%}"
        f" of the moves, {(out['full_joint_moves_file_order_s'] - out['full_joint_moves_best_tour_s']) / out['full_robot_time_s']:.0%}"
        f" of the loop); bench {out['seconds']:.0f} s")
