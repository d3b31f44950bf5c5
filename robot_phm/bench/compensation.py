"""`robot-phm bench compensation`: what compensation gives on the simulated UR3's hidden truth.

Synthetic path: the sim truth at the sample run's time (config/sim_truth.yaml) measured at the
sample run's 30 poses with the chain's noise (as `bench coverage` draws it), fitted; then 1,000
unseen targets: joints drawn inside the fitted ranges (Latin hypercube) where the nominal
Jacobian's condition is below 300 (a program keeps away from singularities; the share left out
is printed), the nominal arm's flange there the target. The true arm's flange position error
(after the accuracy figures' alignment of what no loop sees: a base turn and lift, a constant
flange transform) before compensation, with the exported constant part, and with the full
compensation, against the model's stated 1-sd uncertainty at the commands. Throughput: 10,000
joint targets compensated on one core, with the uncertainty per row.

Cell path (--chain 1): the simulated graph runs the 30-pose loop twice, the executor in its
compensated mode (cell_path).
"""

from __future__ import annotations

import time

import numpy as np
from rich.console import Console
from rich.table import Table

SINGULAR_CONDITION = 300.0


def _targets(model, n: int, seed: int) -> tuple[np.ndarray, float]:
    from scipy.stats import qmc

    from ..kinematics.forward import jacobian

    layout = model.layout
    unit = qmc.LatinHypercube(d=6, seed=seed).random(3 * n)
    q = layout.joint_lower + unit * (layout.joint_upper - layout.joint_lower)
    fine = np.linalg.cond(jacobian(model.robot, q)) < SINGULAR_CONDITION
    return q[fine][:n], float(1 - fine.mean())


def _errors(truth, targets, joints) -> np.ndarray:
    from ..assessment.accuracy import align_deviation
    from ..assessment.compensation import arm_model

    aligned = align_deviation(targets, arm_model(truth).base_from_flange(joints),
                              axis_frame=truth.robot.origins[0])
    return np.linalg.norm(aligned.position, axis=1)


def synthetic(console: Console, fits: int, n_targets: int = 1000) -> dict:
    from ..assessment.compensation import compensate, compensation_figures, constant_part
    from ..kinematics import forward
    from ..monitoring.workflow import calibrate
    from .chain import chain_noise, draw

    chain = chain_noise()
    rows = []
    for seed in range(fits):
        stored, _, summary = calibrate(chain.truth.robot, draw(chain, chain.truth, {}, 900 + seed),
                                       2)
        model = stored.model
        q, singular = _targets(model, n_targets, seed)
        targets = forward(model.robot, q)
        full = compensate(model, targets, nominal=q, covariance=stored.total_covariance)
        const = compensate(constant_part(model), targets, nominal=q)
        ok = full.ok & const.ok
        said = compensation_figures(stored, q[ok])          # what the model expects
        row = {"chi2": summary["chi2_per_dof"], "singular": singular, "ok": float(ok.mean()),
               "said": {k: said[f"{k}_m"] for k in ("before", "constant", "full")},
               "before": _errors(chain.truth, targets[ok], q[ok]),
               "constant": _errors(chain.truth, targets[ok], const.joints[ok]),
               "full": _errors(chain.truth, targets[ok], full.joints[ok]),
               "stated": full.uncertainty_m[ok]}
        rows.append(row)
    table = Table(title=f"Flange position error of the true arm at {n_targets} unseen targets "
                        f"inside the fitted ranges ({fits} fits of the 30-pose loop; um, base and "
                        "tool aligned)")
    for col in ("fit", "chi2/dof", "before: mean", "max", "constant part: mean", "max",
                "full: mean", "max", "stated 1 sd: mean", "full / stated (RMS)", "reached"):
        table.add_column(col, justify="right")
    for i, r in enumerate(rows):
        ratio = np.sqrt(np.mean(r["full"] ** 2) / np.mean(r["stated"] ** 2))
        r["ratio"] = float(ratio)
        table.add_row(str(i + 1), f"{r['chi2']:.2f}",
                      *(f"{f(r[k]) * 1e6:.1f}" for k in ("before", "constant", "full")
                        for f in (np.mean, np.max)),
                      f"{np.mean(r['stated']) * 1e6:.1f}", f"{ratio:.2f}",
                      f"{100 * r['ok']:.1f} %")
    console.print(table)
    said = Table(title="The same, as the model expects it (assess, the report, export-kinematics:"
                       " the expected error left under its posterior; um) against the truth")
    for col in ("fit", "before: said", "true", "constant: said", "true", "full: said", "true"):
        said.add_column(col, justify="right")
    for i, r in enumerate(rows):
        said.add_row(str(i + 1), *(f"{v * 1e6:.1f}" for k in ("before", "constant", "full")
                                   for v in (r["said"][k], float(np.mean(r[k])))))
    console.print(said)
    console.print(f"targets left out near singularities (condition >= {SINGULAR_CONDITION:g}): "
                  f"{100 * np.mean([r['singular'] for r in rows]):.1f} % of the drawn joints")
    return {"fits": [{k: (float(np.mean(v)) if isinstance(v, np.ndarray) else v)
                      for k, v in r.items()} for r in rows]}


def throughput(console: Console, n: int = 10_000) -> float:
    from ..assessment.compensation import compensate
    from ..kinematics import forward
    from ..monitoring.workflow import calibrate
    from .chain import chain_noise, draw

    chain = chain_noise()
    stored, _, _ = calibrate(chain.truth.robot, draw(chain, chain.truth, {}, 5), 2)
    layout = stored.model.layout
    q = layout.joint_lower + np.random.default_rng(1).uniform(size=(n, 6)) * (
        layout.joint_upper - layout.joint_lower)
    best = np.inf
    for _ in range(3):
        started = time.perf_counter()
        result = compensate(stored.model, forward(stored.model.robot, q), nominal=q,
                            covariance=stored.total_covariance)
        best = min(best, time.perf_counter() - started)
    console.print(f"{n:,} joint targets compensated in {best:.2f} s on one core (best of 3; "
                  f"with the uncertainty per row); {100 * result.ok.mean():.1f} % reached (the "
                  "rest at or beyond the identified arm's reach near a singularity)")
    return best


def _loop_error(truth, windows) -> np.ndarray:
    """Return the true arm's flange position error (N,) at a loop's windows: where it went at
    the commanded joints against where the nominal arm is at the loop's joints, aligned."""
    from ..kinematics import forward

    commanded = np.array([w["joints"] for w in windows])
    nominal = np.array([w.get("nominal_joints", w["joints"]) for w in windows])
    return _errors(truth, forward(truth.robot, nominal), commanded)


def cell_path(console: Console, out_dir, time_scale: float = 4.0) -> dict:
    """Two loops of the 30-pose loop through the simulated graph, the executor in its
    compensated mode: the first runs nominal (no model yet) and is assessed; the second is
    commanded compensated by the model the estimator published (accepted by its auto_accept:
    checks-pass). Each against the sim truth."""
    from pathlib import Path

    from ..demos.cell import SimGraph, _one_loop, sim_specs
    from ..io.config_file import config_path
    from ..planning import load_cell, load_loop, save_loop
    from ..sim.truth import load_sim_truth

    data = Path(out_dir) / "compensated"
    data.mkdir(parents=True, exist_ok=True)
    loop = load_loop(config_path("ur3_loop_short.yaml"))
    loop.cell = str(loop.cell_path().resolve())
    loop_file = save_loop(loop, data / "loop.yaml")
    specs, env = sim_specs(data=data, loop_file=loop_file, time_scale=time_scale,
                           start_time=0.0, home=loop.poses[0].joints,
                           min_poses=min(20, len(loop.poses)),
                           overrides={"loop_executor": {"compensated": True},
                                      # the first loop's model acts only once accepted
                                      "health_estimator": {"auto_accept": "checks-pass"}})
    specs = [s for s in specs if s.executable not in ("opcua_server", "metrics_exporter",
                                                     "foxglove_bridge")]
    cell = load_cell(config_path("ur3_cell.yaml"))
    sim_truth = load_sim_truth(config_path("sim_truth.yaml"), cell)
    rows = []
    with open(data / "nodes.log", "w") as log, SimGraph(specs, env, log) as sim:
        sim.wait_ready(listeners=2)
        for k in range(2):
            if k == 1 and not sim.spin_until(
                    lambda: str(sim.executor_values.get("compensated", "")).startswith(
                        "model "), 60):
                raise RuntimeError("the executor did not hear the estimator's model")
            _one_loop(console, sim, loop, k, 2, time.monotonic(), 900.0)
            started = [e for e in sim.events if e["event"] == "started"][k]
            windows = [w for w in sim.windows if w["loop_id"] == started["loop_id"]]
            middle = 0.5 * (windows[0]["start"] + windows[-1]["end"])
            error = _loop_error(sim_truth.model(cell.robot, middle, k), windows)
            rows.append({"loop": started["loop_id"], "compensation": started.get("compensation"),
                         "mean_m": float(error.mean()), "max_m": float(error.max()),
                         "assessed_mean_m": sim.records[k]["accuracy"]["position_3d"]["mean"]})
    table = Table(title="Through the simulated cell: the 30-pose loop run nominal, then "
                        "compensated by the first loop's model (the true arm's flange error at "
                        "the loop's poses, base and tool aligned)")
    for col in ("loop", "commanded", "true error mean um", "max um", "largest correction"):
        table.add_column(col, justify="right")
    for r in rows:
        c = r["compensation"] or {}
        table.add_row(r["loop"], f"compensated ({c.get('compensated')} poses, model "
                                 f"{c.get('model')})" if c.get("applied") else
                      f"nominal ({c.get('reason', 'not asked')})",
                      f"{r['mean_m'] * 1e6:.1f}", f"{r['max_m'] * 1e6:.1f}",
                      f"{np.degrees(c.get('largest_correction_rad', 0.0)) * 3600:.0f}\""
                      if c.get("applied") else "-")
    console.print(table)
    return {"loops": rows}


def compensation(console: Console | None = None, fits: int = 5, cell: bool = False,
                 out_dir=None) -> dict:
    import tempfile

    console = console or Console(width=max(Console().width, 120))
    started = time.perf_counter()
    out = {"synthetic": synthetic(console, fits), "seconds_10k": throughput(console)}
    if cell:
        with tempfile.TemporaryDirectory() as tmp:
            out["cell"] = cell_path(console, out_dir or tmp)
    console.print("targets: after full compensation <= 2x the model's stated uncertainty; "
                  "10,000 targets in <= 2 s on one core")
    console.print(f"bench took {time.perf_counter() - started:.0f} s")
    return out
