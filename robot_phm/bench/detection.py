"""`robot-phm bench detection`: Monte Carlo of the change test, its cause and the drift test.

Truth: the simulated cell's hidden truth (config/sim_truth.yaml: random errors on every joint, a
worn joint 2, the true camera and target) written on the loop's joint range. Each loop's readings
come from that truth with camera noise 20 um / 50" per pose and 2e-5 rad encoder noise
(sim/synthetic.py), and each is fitted by the project's own estimator (workflow.calibrate). A
change is injected into the truth and sized by the mean TCP (flange) position change it causes
over the assessment's evaluation volume. Each baseline pools three loops, as the estimator's
(baseline_loops), and the same changed loops are also tested against one loop and against the
truth itself (a baseline known exactly). Fits run on both cores; figures print as tables.

Kept in one module (near 500 lines) as each bench is one module (ARCHITECTURE.md): its setups,
the worker pool and the tables serve only this bench; bench/chain.py holds what others share.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from multiprocessing import Pool

import numpy as np
from rich.console import Console
from rich.table import Table
from scipy import stats

from ..assessment.accuracy import mean_tcp_change as accuracy_mean_tcp_change
from ..assessment.change import DEFAULT_ALPHA, Fit, change_test, pooled, verdict
from ..assessment.drift import DEFAULT_DRIFT_ALPHA, drift_test
from ..io.config_file import config_path
from ..kinematics import load_robot
from ..kinematics.se3 import make_transform, so3_exp
from ..model import ERROR_COMPONENTS, JointErrorModel, layout_from_data
from ..monitoring.assess import DEFAULT_BASELINE_LOOPS
from ..monitoring.workflow import calibrate, evaluation_joints
from ..planning.cell import default_cell_path, load_cell
from ..planning.loop_file import load_loop
from ..sim.synthetic import make_measurements
from ..sim.truth import load_sim_truth

CAMERA_SIGMA_POSITION = 2e-5            # m per pose
CAMERA_SIGMA_ROTATION = np.radians(50 / 3600)
ENCODER_SIGMA = 2e-5                    # rad


@dataclass(frozen=True)
class Case:
    """An injected change: a coefficient of a joint (0-based), or a camera bump; and what the
    cause should be named (joint 1-based, 0: the rig)."""

    name: str
    joint: int = -1
    component: str = ""
    term: int = 0
    expected_joint: int = 0
    expected_component: str = ""
    tcp_m: float = 15e-6         # size: mean TCP (flange) position change


CASES = (Case("joint 2 ez T1", 1, "ez", 1, 2, "ez T1"),
         Case("joint 2 dx T1", 1, "dx", 1, 2, "dx T1"),
         Case("joint 2 ez T0 (joint 3 zero offset)", 1, "ez", 0, 3, "zero offset"),
         Case("camera bump 1 mm / 1 mrad"),
         # a large arm change must not read as a rig move (last: the cases above keep their draws)
         Case("joint 2 ez T1, large", 1, "ez", 1, 2, "ez T1", tcp_m=45e-6))


@dataclass(frozen=True)
class Setup:
    q: np.ndarray                # the loop's commanded joints (N, 6)
    truth: JointErrorModel       # on the loop's range
    q_eval: np.ndarray           # evaluation volume (as the assessment's)
    sigma_joint: float = ENCODER_SIGMA                # rad per pose
    sigma_position: float = CAMERA_SIGMA_POSITION     # m per pose and axis
    sigma_rotation: float = CAMERA_SIGMA_ROTATION     # rad per pose and axis

    @property
    def sigmas(self) -> tuple[float, float, float]:
        """(joint, position, rotation) sigmas per pose, as _fit takes them."""
        return self.sigma_joint, self.sigma_position, self.sigma_rotation


def make_setup(loop: str = "ur3_loop.yaml", noise: float = 1.0,
               sigmas: tuple[float, float, float] | None = None) -> Setup:
    """Return the loop's setup with the stand-in noise times `noise`, or with sigmas (joint
    rad, position m, rotation rad per pose) when given."""
    robot = load_robot("ur3")
    q = load_loop(config_path(loop)).joints
    sim = load_sim_truth(config_path("sim_truth.yaml"), load_cell(default_cell_path()))
    truth = sim.model(robot).in_layout(layout_from_data(q, sim.layout.order))
    sigmas = sigmas or (ENCODER_SIGMA * noise, CAMERA_SIGMA_POSITION * noise,
                        CAMERA_SIGMA_ROTATION * noise)
    return Setup(q, truth, evaluation_joints(truth), *sigmas)


def changed(setup: Setup, case: Case, amount: float) -> JointErrorModel:
    """Return the truth with `amount` (m or rad; camera: m and rad) added as the case says."""
    if case.joint < 0:
        bump = make_transform(so3_exp(np.array([amount, 0.0, 0.0])), np.array([0.0, amount, 0.0]))
        return replace(setup.truth, camera_from_base=bump @ setup.truth.camera_from_base)
    c = setup.truth.joint_error_coefficients.copy()
    c[case.joint, ERROR_COMPONENTS.index(case.component), case.term] += amount
    return setup.truth.with_coefficients(c)


def mean_tcp_change(setup: Setup, model: JointErrorModel) -> float:
    """Return the mean flange position change (m) over the evaluation volume against the truth,
    base and tool aligned (assessment.accuracy: what no loop sees is no change)."""
    return accuracy_mean_tcp_change(setup.truth, model, setup.q_eval)


def sized(setup: Setup, case: Case, tcp_m: float) -> JointErrorModel:
    """Return the truth with the case's change scaled to a mean TCP change of tcp_m (m)."""
    unit = 1e-4
    return changed(setup, case, unit * tcp_m / mean_tcp_change(setup, changed(setup, case, unit)))


def _init_worker() -> None:
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)


def _fit(args) -> Fit:
    truth, q, (sigma_joint, sigma_position, sigma_rotation), seed = args
    data = make_measurements(truth, q, sigma_joint=sigma_joint, sigma_position=sigma_position,
                             sigma_rotation=sigma_rotation, seed=seed)
    stored, _, summary = calibrate(truth.robot, data.measurements, truth.layout.order)
    return Fit.of(stored.model, stored.covariance, summary)


class Runner:
    """Fits measurement sets on a process pool; seeds never repeat within one run."""

    def __init__(self, pool):
        self.pool, self.seed, self.fits = pool, 10_000, 0

    def fits_of(self, setup: Setup, truths: list[JointErrorModel]) -> list[Fit]:
        args = [(t, setup.q, setup.sigmas, self.seed + i) for i, t in enumerate(truths)]
        self.seed += len(truths)
        self.fits += len(truths)
        return self.pool.map(_fit, args, chunksize=4)

    def baselines(self, setup: Setup, count: int, loops: int) -> tuple[list[Fit], list[Fit]]:
        """Return `count` baselines pooled from `loops` loops each (as the estimator pools its
        first loops) and each pool's first loop alone (the one-loop baseline it replaces)."""
        singles = self.fits_of(setup, [setup.truth] * (count * loops))
        groups = [singles[i * loops:(i + 1) * loops] for i in range(count)]
        return [pooled(g) for g in groups], [g[0] for g in groups]


def _test(setup: Setup, a: Fit, b: Fit) -> dict:
    return change_test(a, b, setup.q, sigma_position=setup.sigma_position,
                       sigma_rotation=setup.sigma_rotation)


def _named(test: dict, case: Case) -> tuple[bool, bool]:
    """Return (named exactly, named among tied) for a detected change."""
    v = verdict(test)
    if case.joint < 0:
        return v["rig_moved"] and not v["arm_changed"], v["rig_moved"]
    cause = v["cause"]
    if not cause:
        return False, False
    exact = cause["joint"] == case.expected_joint and cause["component"].startswith(
        case.expected_component)
    return exact, exact or case.expected_joint in cause["or_joints"]


def _found(tests: list[dict], case: Case) -> np.ndarray:
    """Return per test whether the change was found: the arm flagged, or for a camera bump the
    rig reported moved."""
    return np.array([t["arm"]["changed"] or case.joint < 0 and verdict(t)["rig_moved"]
                     for t in tests])


def _crossing(sizes, powers, level: float = 0.95) -> float | None:
    """Return the size where the power curve first reaches `level` (linear interpolation)."""
    for k in range(len(sizes)):
        if powers[k] >= level:
            if k == 0:
                return sizes[0] if powers[0] >= level else None
            s0, s1, p0, p1 = sizes[k - 1], sizes[k], powers[k - 1], powers[k]
            return s0 + (level - p0) * (s1 - s0) / (p1 - p0)
    return None


def detection(console: Console | None = None, robot_name: str = "ur3", repeats: float = 1.0,
              alpha: float = DEFAULT_ALPHA, baseline_loops: int = DEFAULT_BASELINE_LOOPS) -> dict:
    """Run the Monte Carlo and print its tables; return the figures. Each baseline is pooled
    from `baseline_loops` loops, as the estimator's; the power is also shown against each
    pool's first loop alone."""
    console = console or Console(width=max(Console().width, 110))
    if robot_name != "ur3":
        raise ValueError("bench detection runs on the UR3 cell of config/")
    started = time.perf_counter()
    out: dict = {}
    n_null, n_case = max(int(200 * repeats), 10), max(int(100 * repeats), 10)
    with Pool(2, initializer=_init_worker) as pool:
        run = Runner(pool)
        setup = make_setup()
        k = baseline_loops
        base, single = run.baselines(setup, n_null, k)
        again = run.fits_of(setup, [setup.truth] * n_null)
        null = [_test(setup, a, b) for a, b in zip(base, again)]
        out["baseline_loops"] = k
        out["null"] = _null_table(console, null, alpha, f"64-pose loop, 1x noise, baseline of "
                                                        f"{k} loop(s)")
        if k > 1:
            out["null one-loop baseline"] = _null_table(
                console, [_test(setup, a, b) for a, b in zip(single, again)], alpha,
                "64-pose loop, 1x noise, baseline of its first loop alone")
        out["cases"] = _case_table(console, setup, run, base[:n_case], single[:n_case], alpha)
        curves = Table(title=f"Power against change size (joint 2 ez T1), single comparison "
                             f"against a baseline of {k} loop(s)")
        sizes = [5, 10, 12, 15, 20, 25, 30]
        for col in ("loop, noise", *(f"{s} um" for s in sizes), "95 % at",
                    "limit: 95 % at"):
            curves.add_column(col, justify="right")
        out["curves"] = {}
        rows = [("ur3_loop.yaml", 1.0, "64 poses, 1x")]
        if k > 1:
            rows.append(("ur3_loop.yaml", 1.0, "64 poses, 1x, one-loop baseline"))
        # the ceiling of any number of baseline loops: the truth, its covariance negligible
        rows.append(("ur3_loop.yaml", 1.0, "64 poses, 1x, baseline known exactly"))
        rows += [("ur3_loop.yaml", 2.0, "64 poses, 2x"), ("ur3_loop_short.yaml", 1.0,
                                                          "30 poses, 1x")]
        size_fits: dict[int, list[Fit]] = {}
        for loop, noise, label in rows:
            first = label.startswith("64 poses, 1x")
            s = setup if first else make_setup(loop, noise)
            n = n_case if first else max(n_case // 2, 10)
            if first:      # the same changed loops against each baseline: paired comparisons
                one = single[:n]
                b = (single[:n] if "one-loop" in label else
                     [Fit(setup.truth, f.covariance * 1e-4) for f in one] if "exactly" in label
                     else base[:n])
            else:
                b, one = run.baselines(s, n, k)
                more = run.fits_of(s, [s.truth] * n)
                out["null " + label] = _null_table(console, [_test(s, x, y) for x, y in
                                                             zip(b, more)], alpha,
                                                   f"{label}, baseline of {k} loop(s)")
            powers = []
            for size in sizes:
                if first and size in size_fits:
                    fits = size_fits[size]
                else:
                    fits = run.fits_of(s, [sized(s, CASES[0], size * 1e-6)] * n)
                    if first:
                        size_fits[size] = fits
                powers.append(float(np.mean([_test(s, x, y)["arm"]["changed"]
                                             for x, y in zip(b, fits)])))
            at = _crossing(sizes, powers)
            # the information limit: a test told the change's direction (no test does better)
            fine = np.arange(2.0, 40.5, 1.0)
            limit = _crossing(list(fine), [_oracle_power(s, b[0], one[0],
                                                         sized(s, CASES[0], u * 1e-6), alpha)
                                           for u in fine])
            out["curves"][label] = {"sizes_um": sizes, "power": powers, "95_at_um": at,
                                    "limit_95_at_um": limit}
            curves.add_row(label, *(f"{p:.0%}" for p in powers),
                           "-" if at is None else f"{at:.1f} um",
                           "-" if limit is None else f"{limit:.1f} um")
        console.print(curves)
        out["drift"] = _drift_table(console, setup, run, repeats, alpha)
    out["fits"] = run.fits
    out["seconds"] = time.perf_counter() - started
    console.print(f"{run.fits} fits and their tests in {out['seconds']:.0f} s on 2 processes. "
                  f"alpha {alpha}; sizes are mean TCP (flange) position changes over the "
                  "evaluation volume.")
    return out


def _null_table(console, tests: list[dict], alpha: float, label: str) -> dict:
    arm = np.array([t["arm"]["p_value"] for t in tests])
    omni = np.array([t["arm"]["omnibus_p_value"] for t in tests])
    rig = np.array([t["rig"]["p_value"] for t in tests])
    stat = np.array([t["arm"]["statistic"] for t in tests])
    dof = tests[0]["arm"]["dof"]
    focused = np.array([t["arm"]["focused_p_value"] for t in tests])
    fig = {"pairs": len(tests), "arm_false_alarms": float(np.mean(arm < alpha)),
           "omnibus_false_alarms": float(np.mean(omni < alpha / 2)),
           "focused_false_alarms": float(np.mean(focused < alpha / 2)),
           "rig_false_alarms": float(np.mean(rig < alpha)),
           "omnibus_uniform_ks_p": float(stats.kstest(omni, "uniform").pvalue),
           "rig_uniform_ks_p": float(stats.kstest(rig, "uniform").pvalue),
           "statistic_mean": float(stat.mean()), "dof": int(dof)}
    table = Table(title=f"No change ({label}): {len(tests)} pairs of independent loops")
    for col in ("test", "false alarms", "p-values uniform (KS p)", "statistic mean / dof"):
        table.add_column(col, justify="right")
    table.add_row("arm: omnibus at alpha/2", f"{fig['omnibus_false_alarms']:.1%}", "", "")
    table.add_row("arm: best single cause at alpha/2", f"{fig['focused_false_alarms']:.1%}",
                  f"{stats.kstest(focused, 'uniform').pvalue:.2f}", "")
    table.add_row("arm (either: the decision)", f"{fig['arm_false_alarms']:.1%}",
                  f"omnibus {fig['omnibus_uniform_ks_p']:.2f}", f"{stat.mean():.1f} / {dof}")
    table.add_row("rig (camera, target)", f"{fig['rig_false_alarms']:.1%}",
                  f"{fig['rig_uniform_ks_p']:.2f}",
                  f"{np.mean([t['rig']['statistic'] for t in tests]):.1f} / "
                  f"{tests[0]['rig']['dof']}")
    console.print(table)
    return fig


def _oracle_power(setup: Setup, base: Fit, one: Fit, model: JointErrorModel,
                  alpha: float) -> float:
    """Return the power a test told the change's direction would have (1 dof): the limit the
    data set; the noncentrality is the change's whitened size against the noise of the
    baseline (base) and of one loop's fit (one)."""
    layout = base.model.layout
    delta = model.in_layout(layout)
    ref = setup.truth.in_layout(layout)
    moved = base.model.with_coefficients(base.model.joint_error_coefficients
                                         + delta.joint_error_coefficients
                                         - ref.joint_error_coefficients)
    moved = replace(moved, camera_from_base=delta.camera_from_base
                    @ np.linalg.inv(ref.camera_from_base) @ base.model.camera_from_base)
    t = _test(setup, base, Fit(moved, one.covariance))
    lam = t["arm"]["statistic"]
    crit = stats.chi2.ppf(1 - alpha, 1)
    return float(stats.ncx2.sf(crit, 1, lam)) if lam > 0 else alpha


def _case_table(console, setup: Setup, run: Runner, base: list[Fit], single: list[Fit],
                alpha: float) -> dict:
    table = Table(title=f"Injected changes, 64-pose loop, 1x noise, {len(base)} pairs each")
    for col in ("change", "mean TCP", "arm flagged", "limit (oracle)", "rig flagged",
                "named (exact / among tied)", "named, of found", "size RMS est. / true",
                "one-loop baseline: found / named"):
        table.add_column(col, justify="right")
    out = {}
    for case in CASES:
        if case.joint < 0:
            truth, tcp = changed(setup, case, 1e-3), 0.0
        else:
            truth, tcp = sized(setup, case, case.tcp_m), case.tcp_m
        fits = run.fits_of(setup, [truth] * len(base))
        tests = [_test(setup, a, b) for a, b in zip(base, fits)]
        named = np.array([_named(t, case) for t in tests])
        tests_one = [_test(setup, a, b) for a, b in zip(single, fits)]
        found_one = float(_found(tests_one, case).mean())
        named_one = float(np.mean([_named(t, case)[0] for t in tests_one]))
        rig_moved = np.array([verdict(t)["rig_moved"] for t in tests])
        found = _found(tests, case)
        true_size = _test(setup, Fit(setup.truth, base[0].covariance),
                          Fit(truth, base[0].covariance))["arm"]["raw_rms_m"]
        fig = {"mean_tcp_m": tcp, "arm_flagged": float(np.mean([t["arm"]["changed"] for t in tests])),
               "rig_flagged": float(rig_moved.mean()),
               "named": float(named[:, 0].mean()), "named_among_tied": float(named[:, 1].mean()),
               "named_of_found": float(named[found, 0].mean()) if found.any() else None,
               "oracle_power": _oracle_power(setup, base[0], single[0], truth, alpha),
               "one_loop_baseline": {"found": found_one, "named": named_one},
               "size_rms_estimated_m": float(np.mean([t["arm"]["size_rms_m"] for t in tests])),
               "size_rms_true_m": float(true_size)}
        out[case.name] = fig
        table.add_row(case.name, f"{tcp * 1e6:.0f} um" if tcp else "-",
                      f"{fig['arm_flagged']:.0%}", f"{fig['oracle_power']:.0%}",
                      f"{fig['rig_flagged']:.0%}",
                      f"{fig['named']:.0%} / {fig['named_among_tied']:.0%}",
                      "-" if fig["named_of_found"] is None else f"{fig['named_of_found']:.0%}",
                      f"{fig['size_rms_estimated_m'] * 1e6:.1f} / {true_size * 1e6:.1f} um",
                      f"{found_one:.0%} / {named_one:.0%}")
    console.print(table)
    console.print("named: the verdict's joint and component (the rig for the camera bump, and "
                  "then no joint), of all pairs and of the pairs whose change was found; the "
                  "limit is the power of a test told the direction.")
    return out


def _drift_table(console, setup: Setup, run: Runner, repeats: float, alpha: float,
                 drift_alpha: float = DEFAULT_DRIFT_ALPHA) -> dict:
    """Linear wear of 2 um mean TCP per loop (the sim's joint 2 wear pattern), one loop an
    hour: loops until the drift test (at drift_alpha) and the single comparison (at alpha,
    against the run's first loop alone: the wear starts at once, so there is no quiet loop to
    pool) flag it; and false alarms of both over loops without change (30 x repeats runs of 26
    loops, each from its own baseline: alarms within a run share that baseline, so a few runs
    say little)."""
    n_seq, n_loops = max(int(30 * repeats), 4), 12
    n_quiet, quiet_loops = max(int(30 * repeats), 2), 26
    sim = load_sim_truth(config_path("sim_truth.yaml"), load_cell(default_cell_path()))
    wear = replace(setup.truth, joint_error_coefficients=sim.wear_per_1000h).in_layout(
        setup.truth.layout).joint_error_coefficients
    per_unit = mean_tcp_change(setup, setup.truth.with_coefficients(
        setup.truth.joint_error_coefficients + wear))
    step = wear * (2e-6 / per_unit)

    def series(truths):
        fits = run.fits_of(setup, truths)
        return fits[0], fits[1:]

    def first_alarms(base, later):
        drift_at = single_at = None
        alarms_drift = alarms_single = 0
        for t in range(1, len(later) + 1):
            d = drift_test(base, [(float(h), f) for h, f in enumerate(later[:t], 1)], setup.q,
                           baseline_hours=0.0, sigma_position=setup.sigma_position,
                           sigma_rotation=setup.sigma_rotation, alpha=drift_alpha)
            s = _test(setup, base, later[t - 1])["arm"]["changed"]
            alarms_drift += bool(d["drifting"])
            alarms_single += bool(s)
            if d["drifting"] and drift_at is None:
                drift_at = t
            if s and single_at is None:
                single_at = t
        return drift_at, single_at, alarms_drift, alarms_single

    delays = []
    for _ in range(n_seq):
        truths = [setup.truth.with_coefficients(setup.truth.joint_error_coefficients + k * step)
                  for k in range(n_loops + 1)]
        delays.append(first_alarms(*series(truths))[:2])
    quiet = [first_alarms(*series([setup.truth] * (quiet_loops + 1)))[2:]
             for _ in range(n_quiet)]
    loops = n_quiet * quiet_loops

    def summary(values):
        found = [v for v in values if v is not None]
        return {"found": len(found) / len(values),
                "median_loops": float(np.median(found)) if found else None,
                "p90_loops": float(np.percentile(found, 90)) if found else None}

    fig = {"drift": summary([d[0] for d in delays]), "single": summary([d[1] for d in delays]),
           "false_alarms_per_100_loops": {"drift": 100 * sum(q[0] for q in quiet) / loops,
                                           "single": 100 * sum(q[1] for q in quiet) / loops},
           "sequences": n_seq, "quiet_loops": loops, "drift_alpha": drift_alpha}
    table = Table(title=f"Wear of 2 um mean TCP per loop: {n_seq} runs of {n_loops} loops; "
                        f"{loops} loops without change ({n_quiet} runs); drift test at alpha "
                        f"{drift_alpha:g}, single comparison at {alpha:g}")
    for col in ("detector", f"found within {n_loops}", "median loops", "90 % within",
                "false alarms / 100 loops"):
        table.add_column(col, justify="right")
    for key, label in (("drift", "trend test (drift)"), ("single", "single comparison")):
        s = fig[key]
        table.add_row(label, f"{s['found']:.0%}", "-" if s["median_loops"] is None else
                      f"{s['median_loops']:.0f}", "-" if s["p90_loops"] is None else
                      f"{s['p90_loops']:.0f}", f"{fig['false_alarms_per_100_loops'][key]:.1f}")
    console.print(table)
    return fig


CHAIN_SIZES_UM = (2, 4, 6, 8, 10, 15)


def chain_sigmas() -> tuple[tuple[float, float, float], str]:
    """Return the chain's per-pose noise (joint rad, position m, rotation rad per axis): the
    median of the windows' stated sigmas of the sample run (bags/sample_run.mcap) times the
    variance factors its fit estimated; and a line that says so."""
    from .chain import chain_noise

    chain = chain_noise()
    position, rotation = chain.sigmas()
    joint = float(np.sqrt(np.median(np.diagonal(chain.joint_covariance, axis1=1, axis2=2))))
    f = chain.factors
    sigmas = (joint * f.get("joints", 1.0), position * f.get("positions", 1.0),
              rotation * f.get("rotations", 1.0))
    return sigmas, (f"chain noise per pose: windows' median sigmas {position * 1e6:.2f} um / "
                    f"{np.degrees(rotation) * 3600:.2f}\" / {joint:.1e} rad times the sample "
                    "fit's factors " + ", ".join(f"{g} {v:.2f}" for g, v in f.items())
                    + f" -> {sigmas[1] * 1e6:.2f} um / {np.degrees(sigmas[2]) * 3600:.2f}\" / "
                      f"{sigmas[0]:.1e} rad")


def chain_detection(console: Console | None = None, repeats: float = 1.0,
                    alpha: float = DEFAULT_ALPHA,
                    baseline_loops: int = DEFAULT_BASELINE_LOOPS) -> dict:
    """The change test at the chain's noise (chain_sigmas) on the 64-pose loop: false alarms
    over no-change pairs and the power against the size of joint 2's ez T1 change."""
    console = console or Console(width=max(Console().width, 110))
    started = time.perf_counter()
    sigmas, line = chain_sigmas()
    console.print(line)
    n_null, n_case = max(int(200 * repeats), 10), max(int(100 * repeats), 10)
    out: dict = {"sigmas": sigmas}
    with Pool(2, initializer=_init_worker) as pool:
        run = Runner(pool)
        setup = make_setup(sigmas=sigmas)
        base, _ = run.baselines(setup, n_null, baseline_loops)
        again = run.fits_of(setup, [setup.truth] * n_null)
        out["null"] = _null_table(console, [_test(setup, a, b) for a, b in zip(base, again)],
                                  alpha, f"64-pose loop, chain noise, baseline of "
                                         f"{baseline_loops} loop(s)")
        powers = []
        for size in CHAIN_SIZES_UM:
            fits = run.fits_of(setup, [sized(setup, CASES[0], size * 1e-6)] * n_case)
            powers.append(float(np.mean([_test(setup, a, b)["arm"]["changed"]
                                         for a, b in zip(base[:n_case], fits)])))
        table = Table(title=f"Power at the chain's noise (joint 2 ez T1, {n_case} pairs per size, "
                            f"baseline of {baseline_loops} loop(s))")
        for col in (*(f"{s} um" for s in CHAIN_SIZES_UM), "95 % at"):
            table.add_column(col, justify="right")
        at = _crossing(list(CHAIN_SIZES_UM), powers)
        table.add_row(*(f"{p:.0%}" for p in powers), "-" if at is None else f"{at:.1f} um")
        console.print(table)
        out.update(sizes_um=list(CHAIN_SIZES_UM), power=powers, at_95_um=at, fits=run.fits)
    out["seconds"] = time.perf_counter() - started
    console.print(f"{out['fits']} fits and their tests in {out['seconds']:.0f} s on 2 processes; "
                  f"alpha {alpha}; sizes are mean TCP (flange) position changes over the volume, "
                  "base and tool aligned.")
    return out
