"""`robot-phm bench thermal`: plant days of a warming arm; the change test as it was (one
temperature) and like with like (the baseline at each loop's temperatures), false alarms and a
worn joint found; the figures at 20 degC against the truth.

The arm: the simulated cell's hidden truth (config/sim_truth.yaml) on the 64-pose loop's range,
warming as its `thermal:` section says (sim/thermal.py). A plant day: the arm stood unpowered
overnight (cold at the room's temperature), works from 06:00 to 22:00 at a duty drawn per day
(0.6-1.0 per joint: the day's jobs), breaks at 09:00 (15 min), 12:00 (45 min), 15:00 (15 min)
and 18:00 (30 min) standing powered; the room 20 degC +- 3 K over the day (warmest at 15:00) and
+-1 K from day to day. A loop every 30 min from 06:00: 64 poses over its 291 s of robot time,
each pose measured at its own moment's temperatures (the truth changes under the loop), at the
chain's noise (detection.chain_sigmas); the controller's joint temperatures read with 0.05 K
noise. Each loop is fitted by the project's estimator after one_temperature (each pose moved to
the loop's mean temperature with the material's prior sensitivity).

The baseline: day 0's first three loops (06:00-07:00, the arm warming from cold), pooled as the
estimator pools them, and with thermal_pooled (the sensitivity identified from those loops and
the prior). Every later loop of every day is tested against it both ways. Wear days: a 10 um
mean TCP change of one single cause (every cause that moves the TCP in turn, drawn in a fixed
order) set in at 12:50; found: the 13:00 loop's arm test flags it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from multiprocessing import Pool

import numpy as np
from rich.console import Console
from rich.table import Table

from ..assessment.change import (DEFAULT_ALPHA, Fit, change_test, component_hypotheses, pooled,
                                 verdict)
from ..assessment.check import positional, tcp_per_unit
from ..assessment.health import accuracy_over_volume, volume_figures
from ..assessment.thermal import RATE_LIMIT_K_PER_H, referred, thermal_pooled
from ..io.config_file import config_path
from ..model import JointErrorModel
from ..model.thermal import REFERENCE_C, ThermalSensitivity
from ..monitoring.assess import DEFAULT_BASELINE_LOOPS
from ..monitoring.workflow import calibrate
from ..planning.cell import default_cell_path, load_cell
from ..sim.synthetic import make_measurements
from ..sim.thermal import ThermalTruth
from ..sim.truth import load_sim_truth
from .detection import Setup, _init_worker, chain_sigmas, make_setup

DAY_START_H, DAY_END_H = 6.0, 22.0
BREAKS_H = ((9.0, 9.25), (12.0, 12.75), (15.0, 15.25), (18.0, 18.5))
LOOP_EVERY_H = 0.5
LOOP_S = 290.9                 # the 64-pose loop's robot time (bench check)
WEAR_AT_H = 12.0 + 50 / 60     # set in during the lunch break
WEAR_M = 10e-6


@dataclass(frozen=True)
class Day:
    """One plant day's joint temperatures on a one-minute grid from DAY_START_H."""

    hours: np.ndarray          # (M,)
    temperatures: np.ndarray   # (M, n) degC

    def at(self, hours) -> np.ndarray:
        """Return the joints' temperatures (len(hours), n) at hours of the day."""
        hours = np.atleast_1d(np.asarray(hours, float))
        return np.column_stack([np.interp(hours, self.hours, t) for t in self.temperatures.T])


def plant_day(thermal: ThermalTruth, seed: int) -> Day:
    """Return one plant day of the arm (see module): cold start, work, breaks, the room."""
    rng = np.random.default_rng(seed)
    thermal = replace(thermal, ambient_c=thermal.ambient_c + rng.normal(0.0, 1.0))
    duty = rng.uniform(0.6, 1.0, thermal.n_joints)
    hours = np.arange(DAY_START_H, DAY_END_H + 1e-9, 1 / 60)
    temps = np.empty((len(hours), thermal.n_joints))
    temps[0] = thermal.cold(DAY_START_H)
    for i in range(1, len(hours)):
        h = hours[i - 1]
        resting = any(a <= h < b for a, b in BREAKS_H)
        temps[i] = thermal.step(temps[i - 1], 60.0, h, 0.0 if resting else duty)
    return Day(hours, temps)


@dataclass(frozen=True)
class Bench:
    """What every loop of the bench shares."""

    setup: Setup
    thermal: ThermalTruth
    prior: ThermalSensitivity


def _truth_at(bench: Bench, base: JointErrorModel, temperatures) -> JointErrorModel:
    """Return the truth `base` (at the thermal reference) with its joints at `temperatures`."""
    return base.with_coefficients(base.joint_error_coefficients + bench.thermal.increment(
        base.robot, base.layout, temperatures))


def _loop(args) -> tuple[Fit, np.ndarray, dict]:
    """Return (fit, mean joint temperatures, conditions) of one loop starting at `start`
    hours on `day`, of the truth `base` (at the reference temperature) warming as the day."""
    bench, base, day, start, seed = args
    setup = bench.setup
    n_poses = len(setup.q)
    hours = start + np.arange(n_poses) * LOOP_S / n_poses / 3600.0
    true_temps = day.at(hours)
    poses = np.array([_truth_at(bench, base, t).camera_from_target(q[None])[0]
                      for q, t in zip(setup.q, true_temps)])
    rng = np.random.default_rng(seed + 7)
    read = true_temps + rng.normal(0.0, bench.thermal.sensor_noise_k, true_temps.shape)
    data = make_measurements(base, setup.q, sigma_joint=setup.sigma_joint,
                             sigma_position=setup.sigma_position,
                             sigma_rotation=setup.sigma_rotation, seed=seed, true_poses=poses,
                             period=LOOP_S / n_poses)
    meas = replace(data.measurements, temperatures=read)
    stored, _, summary = calibrate(base.robot, meas, base.layout.order, thermal=bench.prior)
    conditions = summary["conditions"]
    return (Fit.of(stored.model, stored.covariance, summary),
            np.array(conditions["joint_temperature_c"]), conditions)


def _tests(args) -> tuple[dict, dict]:
    """Return (today's change test, like with like) of one loop against the baselines."""
    setup, plain, warm, fit, temps, alpha = args
    sigma = {"sigma_position": setup.sigma_position, "sigma_rotation": setup.sigma_rotation,
             "alpha": alpha}
    return (change_test(plain, fit, setup.q, **sigma),
            change_test(warm.at(temps), fit, setup.q, **sigma))


def _figures(args) -> dict:
    """Return the fit's mean TCP error over the volume at 20 degC and at the loop's own
    temperatures, each with its 95 % interval and the truth's."""
    bench, base, warm, fit, temps = args
    q_eval = bench.setup.q_eval
    out = {}
    for name, at, truth in (
            ("reference", referred(fit, temps, np.full(len(temps), REFERENCE_C),
                                   warm.sensitivity), base),
            ("own", fit, _truth_at(bench, base, temps))):
        figure = accuracy_over_volume(at.model, at.covariance, q_eval)["position_3d"]
        true = volume_figures(truth, q_eval)[0]["position_3d"]["mean"]
        lo, hi = figure["mean_interval"]
        out[name] = {"mean_m": figure["mean"], "interval_m": [lo, hi], "true_m": true,
                     "inside": bool(lo <= true <= hi)}
    return out


def thermal_bench(console: Console | None = None, *, days: int = 8, wear_days: int = 20,
                  alpha: float = DEFAULT_ALPHA) -> dict:
    """Run the bench and print its tables; return the figures."""
    console = console or Console(width=max(Console().width, 110))
    started = time.perf_counter()
    sigmas, noise_line = chain_sigmas()
    setup = make_setup(sigmas=sigmas)
    sim = load_sim_truth(config_path("sim_truth.yaml"), load_cell(default_cell_path()))
    thermal = sim.thermal or ThermalTruth(setup.truth.robot.n_joints)
    bench = Bench(setup, thermal, ThermalSensitivity.prior(thermal.n_joints))
    console.print(noise_line)
    starts = np.arange(DAY_START_H, DAY_END_H - 1e-9, LOOP_EVERY_H)
    layout = setup.truth.layout
    hyps = [h for j in range(1, layout.n_joints + 1) for h in component_hypotheses(layout, j)]
    t_unit = tcp_per_unit(setup.truth, hyps, setup.q_eval)
    moving = np.flatnonzero(positional(t_unit))
    order = np.random.default_rng(1).permutation(moving)
    jobs, owners = [], []       # owners: (day, start hour, worn cause or -1)
    for d in range(days + wear_days):
        day = plant_day(thermal, 100 + d)
        cause = int(order[(d - days) % len(order)]) if d >= days else -1
        for s in starts:
            truth = setup.truth
            if cause >= 0 and s >= WEAR_AT_H:
                c = truth.joint_error_coefficients.copy().reshape(-1)
                c[hyps[cause].indices[0]] += WEAR_M / t_unit[cause]
                truth = truth.with_coefficients(c.reshape(layout.coefficient_shape))
            jobs.append((bench, truth, day, float(s), 1000 * d + int(round(s * 2))))
            owners.append((d, float(s), cause))
    with Pool(2, initializer=_init_worker) as pool:
        loops = pool.map(_loop, jobs, chunksize=4)
        base_loops = loops[:DEFAULT_BASELINE_LOOPS]
        plain = pooled([f for f, _, _ in base_loops])
        warm = thermal_pooled([f for f, _, _ in base_loops], [t for _, t, _ in base_loops],
                              bench.prior)
        rest = range(DEFAULT_BASELINE_LOOPS, len(loops))
        tests = pool.map(_tests, [(setup, plain, warm, loops[i][0], loops[i][1], alpha)
                                  for i in rest], chunksize=4)
        sample = [i for i in rest if i % 5 == 0]
        figures = pool.map(_figures, [(bench, jobs[i][1], warm, loops[i][0], loops[i][1])
                                      for i in sample], chunksize=2)
    out = _summarise(owners, loops, list(rest), tests, figures, warm, thermal, days, hyps)
    out["seconds"] = time.perf_counter() - started
    _print(console, out)
    return out


def _summarise(owners, loops, rest, tests, figures, warm, thermal, days, hyps) -> dict:
    plain_arm = np.array([a["arm"]["changed"] for a, _ in tests])
    warm_arm = np.array([b["arm"]["changed"] for _, b in tests])
    warm_rig = np.array([b["rig"]["changed"] for _, b in tests])
    plain_rig = np.array([a["rig"]["changed"] for a, _ in tests])
    who = [owners[i] for i in rest]
    clean = np.array([o[2] < 0 or o[1] < WEAR_AT_H for o in who])
    first = np.array([o[2] >= 0 and abs(o[1] - 13.0) < 1e-9 for o in who])
    after = np.array([o[2] >= 0 and o[1] >= WEAR_AT_H for o in who])
    temps = np.array([loops[i][1] for i in rest])
    rates = np.array([abs(loops[i][2]["fastest_rate_k_per_h"]) for i in rest])
    warming = np.array([loops[i][2]["warming"] for i in rest])
    est = warm.sensitivity
    sd = np.sqrt(np.diag(est.covariance))
    ref = [f["reference"]["inside"] for f in figures]
    own = [f["own"]["inside"] for f in figures]
    named = []                 # the first loop's verdict names the worn cause (or ties it)
    for (_, b), o in zip(tests, who):
        if o[2] >= 0 and abs(o[1] - 13.0) < 1e-9:
            cause = verdict(b)["cause"]
            hyp = hyps[o[2]]
            named.append(bool(cause and b["arm"]["changed"] and (
                (cause["joint"], cause["component"]) == (hyp.joint, hyp.name)
                or hyp.joint in cause["or_joints"])))
    return {
        "loops": len(rest), "clean_loops": int(clean.sum()), "days": days,
        "temperature_range_c": [float(temps.min()), float(temps.max())],
        "fastest_rate_k_per_h": float(rates.max()),
        "plain_false_alarms": float(plain_arm[clean].mean()),
        "plain_rig_alarms": float(plain_rig[clean].mean()),
        "false_alarms": float(warm_arm[clean].mean()),
        # calibration: an exact chi2's statistic per dof has a median near 1 - 2 / (9 dof)
        "statistic_per_dof_median": float(np.median(
            [b["arm"]["statistic"] / b["arm"]["dof"] for (_, b), c in zip(tests, clean) if c])),
        "rig_alarms": float(warm_rig[clean].mean()),
        "warming_loops": int(warming.sum()),
        "false_alarms_warming": float(warm_arm[clean & warming].mean())
        if np.any(clean & warming) else None,
        "wear_days": int(first.sum()),
        "wear_found_first_loop": float(warm_arm[first].mean()) if first.any() else None,
        "wear_found_per_loop": float(warm_arm[after].mean()) if after.any() else None,
        "plain_wear_found_first_loop": float(plain_arm[first].mean()) if first.any() else None,
        "wear_named": float(np.mean(named)) if named else None,
        "reference_inside": float(np.mean(ref)), "own_inside": float(np.mean(own)),
        "figures_sampled": len(figures),
        "sensitivity": {"expansion_per_k": est.expansion.tolist(),
                        "expansion_sigma": sd[:est.n_joints].tolist(),
                        "zero_offset_rad_per_k": est.zero_offset.tolist(),
                        "zero_offset_sigma": sd[est.n_joints:].tolist(),
                        "true_expansion_per_k": thermal.expansion_per_k.tolist(),
                        "true_zero_offset_rad_per_k": thermal.zero_offset_rad_per_k.tolist()},
    }


def _print(console: Console, out: dict) -> None:
    lo, hi = out["temperature_range_c"]
    table = Table(title=f"Plant days: {out['loops']} loops tested ({out['clean_loops']} without"
                        f" wear), joints {lo:.1f}-{hi:.1f} degC, fastest "
                        f"{out['fastest_rate_k_per_h']:.1f} K/h")
    table.add_column("figure")
    table.add_column("one temperature (before)", justify="right")
    table.add_column("like with like", justify="right")

    def pct(v):
        return "-" if v is None else f"{100 * v:.1f} %"

    table.add_row("arm alarms, no wear", pct(out["plain_false_alarms"]), pct(out["false_alarms"]))
    table.add_row("rig alarms, no wear", pct(out["plain_rig_alarms"]), pct(out["rig_alarms"]))
    table.add_row("arm statistic / dof, no wear: median", "",
                  f"{out['statistic_per_dof_median']:.2f}")
    table.add_row(f"arm alarms, no wear, still warming ({out['warming_loops']} loops > "
                  f"{RATE_LIMIT_K_PER_H:g} K/h)", "", pct(out["false_alarms_warming"]))
    table.add_row(f"10 um wear found by the first loop ({out['wear_days']} days)",
                  pct(out["plain_wear_found_first_loop"]), pct(out["wear_found_first_loop"]))
    table.add_row("10 um wear named by the first loop (or tied with it)", "",
                  pct(out["wear_named"]))
    table.add_row("10 um wear found per loop after it", "", pct(out["wear_found_per_loop"]))
    table.add_row(f"mean TCP error at 20 degC: truth inside the 95 % interval "
                  f"({out['figures_sampled']} loops)", "", pct(out["reference_inside"]))
    table.add_row("mean TCP error at the loop's temperature: truth inside", "",
                  pct(out["own_inside"]))
    console.print(table)
    s = out["sensitivity"]
    sens = Table(title="Thermal sensitivity from the baseline's three loops (and the prior)")
    for col in ("joint", "expansion 1e-6/K", "true", "zero turn urad/K", "true"):
        sens.add_column(col, justify="right")
    for j in range(len(s["expansion_per_k"])):
        sens.add_row(str(j + 1),
                     f"{s['expansion_per_k'][j] * 1e6:.2f} +- {s['expansion_sigma'][j] * 1e6:.2f}",
                     f"{s['true_expansion_per_k'][j] * 1e6:.2f}",
                     f"{s['zero_offset_rad_per_k'][j] * 1e6:.2f} +- "
                     f"{s['zero_offset_sigma'][j] * 1e6:.2f}",
                     f"{s['true_zero_offset_rad_per_k'][j] * 1e6:.2f}")
    console.print(sens)
    console.print(f"took {out['seconds']:.0f} s")
