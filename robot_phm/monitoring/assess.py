"""Assess a completed loop: estimate, evaluate over the volume, store in the history."""

from __future__ import annotations

import time
import uuid
from dataclasses import dataclass

import numpy as np

from ..assessment.change import DEFAULT_ALPHA, Fit, change_test, pooled, verdict
from ..assessment.drift import DEFAULT_DRIFT_ALPHA, DEFAULT_WINDOW, drift_test
from ..assessment.acceptance import model_checks
from ..assessment.check import check_test
from ..assessment.health import accuracy_over_volume, iso9283_pose
from ..assessment.thermal import (loop_conditions, one_temperature, referred,
                                  stored_fit_at, stored_sensitivity, temperatures_of,
                                  thermal_pooled, thermal_tcp_m)
from ..estimation.selection import Candidate
from ..model.thermal import REFERENCE_C
from ..storage.history import HistoryError, HistoryQueued
from ..storage.model_file import model_from_dict, model_to_dict
from .workflow import assess, calibrate, evaluation_joints
from .diagnostics import baseline_ids
from .monitor import HealthMonitor


def leading_coefficients(stored, joint: int, count: int = 3) -> list[dict]:
    """Return the joint's largest Chebyshev coefficients (name, value in m or rad)."""
    layout = stored.model.layout
    names = layout.names()
    c = stored.model.joint_error_coefficients[joint]
    order = np.argsort(-np.abs(c).reshape(-1))[:count]
    out = []
    for flat in order:
        comp, k = divmod(int(flat), layout.n_terms)
        index = layout.coefficient_index(joint, comp, k)
        out.append({"name": names[index], "value": float(c[comp, k])})
    return out


# A change test sees the noise of both fits; a baseline pooled from three loops has a third of
# one loop's, so the test sees 4/3 of one loop's noise instead of 2 (bench detection: 15 um of
# joint 2 ez T1 found in 91 % of the pairs against one loop, 98 % against three; 95 % at
# 17.7 um and 13.3 um).
DEFAULT_BASELINE_LOOPS = 3


@dataclass(frozen=True)
class ChangeSettings:
    """How the change and drift tests read (declared as the estimator node's parameters)."""

    alpha: float = DEFAULT_ALPHA             # false-alarm rate of one comparison
    practical_m: float = 10e-6               # an arm change below this RMS size is not reported
    rig_practical_m: float = 1e-4            # a camera / target move below these is not reported
    rig_practical_rad: float = 1e-4
    drift_alpha: float = DEFAULT_DRIFT_ALPHA   # false alarms per loop of the trend test
    drift_window: int = DEFAULT_WINDOW
    baseline_loops: int = DEFAULT_BASELINE_LOOPS   # the baseline and the loops after it pooled

    def __post_init__(self):
        if int(self.baseline_loops) != self.baseline_loops or self.baseline_loops < 1:
            raise ValueError(f"baseline_loops must be a whole number >= 1, got "
                             f"{self.baseline_loops!r}")


def _noise(meas, summary) -> tuple[float, float]:
    """Return the measurements' typical per-pose position (m) and rotation (rad) sigma, with the
    fit's variance factors: the weights of positions against rotations in the change test."""
    diag = np.diagonal(meas.measurement_covariance, axis1=1, axis2=2)
    factors = {k: v["factor"] for k, v in summary.get("variance_factors", {}).items()}
    pos = float(np.sqrt(np.mean(diag[:, :3]))) * factors.get("positions", 1.0)
    rot = (float(np.sqrt(np.mean(diag[:, 3:6]))) * factors.get("rotations", 1.0)
           if diag.shape[1] == 6 else 1.0)
    return pos, rot


def _short(test: dict, settings: ChangeSettings, against: dict) -> dict:
    """Return a change test as it is stored: the figures, the three best causes, the verdict."""
    out = {k: v for k, v in test.items() if k not in ("causes", "joints")}
    out["causes"] = test["causes"][:3]
    out["verdict"] = verdict(test, practical_m=settings.practical_m,
                             rig_practical_m=settings.rig_practical_m,
                             rig_practical_rad=settings.rig_practical_rad)
    return {**out, **against}


def change_figures(history, robot_id: str, stored, q, noise, settings: ChangeSettings,
                   now: float) -> dict:
    """Return the change tests of a new assessment against its robot's baseline and its
    previous assessment, and the drift test since the baseline (each None without history).
    A stored model of another layout (order, compliance) is skipped with the reason."""
    out: dict = {"vs_baseline": None, "vs_previous": None, "drift": None, "notes": []}
    rows = history.rows(robot_id)
    if not rows:
        return out
    new_temps = temperatures_of(stored.fit)
    fit = Fit.of(stored.model, stored.covariance, stored.fit)
    cache: dict[int, tuple[Fit, np.ndarray | None]] = {}

    def loaded(row) -> tuple[Fit, np.ndarray | None]:
        """Return a stored assessment's fit and its joints' mean temperatures (or None)."""
        if row["id"] not in cache:
            _, model = history.record(row["id"])
            stored_row = model_from_dict(model, f"{history.path}: assessment {row['id']}")
            cache[row["id"]] = (Fit.of(stored_row.model, stored_row.covariance, stored_row.fit),
                                temperatures_of(stored_row.fit))
        return cache[row["id"]]

    def fit_of(row) -> Fit:
        return loaded(row)[0]

    checked: dict[int, bool] = {}

    def usable(row) -> bool:
        if row["id"] in checked:
            return checked[row["id"]]
        other = fit_of(row).model.layout
        why = ""
        if other.n_parameters != stored.model.layout.n_parameters:
            why = (f"its model has {other.n_parameters} parameters, this one "
                   f"{stored.model.layout.n_parameters} (another order or compliance)")
        else:
            below = other.joint_lower - 1e-9 - q.min(axis=0)
            above = q.max(axis=0) - other.joint_upper - 1e-9
            outside = [j for j in range(q.shape[1]) if below[j] > 0 or above[j] > 0]
            if outside:
                j = outside[0]
                why = (f"this loop reaches joint {j + 1} {max(below[j], above[j]):.3f} rad "
                       f"beyond the joint range it was assessed on "
                       f"({other.joint_lower[j]:.3f}..{other.joint_upper[j]:.3f} rad)"
                       + (f", and {len(outside) - 1} more joint(s)" if len(outside) > 1 else ""))
        if why:
            out["notes"].append(
                f"assessment {row['id']} not compared: {why}; its model says nothing there. "
                f"Assess with that assessment's loop, or make a whole loop of this one the "
                f"baseline (robot-phm baseline set ID --db HISTORY)")
        checked[row["id"]] = not why
        return not why

    sigma = {"sigma_position": noise[0], "sigma_rotation": noise[1]}
    warm = None                      # the baseline with its thermal sensitivity, when known
    base = next((r for r in rows if r["baseline"]), rows[0])
    if usable(base):
        later = [r for r in rows if (r["time"], r["id"]) > (base["time"], base["id"])]
        # The loops right after the baseline join it if their own test against what came
        # before them said OK (not if it warned, or none ran: stored from the outbox, another
        # layout, a failed test).
        pool = [base] + [r for r in later[:settings.baseline_loops - 1]
                         if r["change_level"] == "OK" and usable(r)]
        temps = [loaded(r)[1] for r in pool]
        if new_temps is not None and all(t is not None for t in temps):
            # like with like: the baseline at this loop's temperatures (assessment.thermal)
            warm = thermal_pooled([fit_of(r) for r in pool], temps)
            reference = warm.at(new_temps)
            out["thermal"] = {
                "baseline_temperature_c": warm.temperatures.round(3).tolist(),
                "temperature_c": new_temps.round(3).tolist(), "baseline_loops": len(pool),
                "tcp_m": thermal_tcp_m(warm.fit.model, warm.temperatures, new_temps,
                                       warm.sensitivity, evaluation_joints(warm.fit.model)),
                "sensitivity": warm.sensitivity.to_dict()}
        else:
            reference = pooled([fit_of(r) for r in pool])
            if new_temps is not None or any(t is not None for t in temps):
                out["notes"].append(
                    "compared as measured: " + ("this loop recorded no joint temperatures"
                                                if new_temps is None else
                                                "the baseline recorded no joint temperatures")
                    + "; a loop at another temperature than its baseline may read as a change")
        out["vs_baseline"] = _short(change_test(reference, fit, q, alpha=settings.alpha,
                                                **sigma), settings,
                                    {"assessment_id": base["id"], "loop_id": base["loop_id"],
                                     "baseline_assessments": [r["id"] for r in pool]})

        def at_baseline(row_fit: Fit, row_temps) -> Fit:
            """A fit moved to the baseline's temperatures (the drift compares like with like)."""
            if warm is None or row_temps is None:
                return row_fit
            return referred(row_fit, row_temps, warm.temperatures, warm.sensitivity)

        series = [(r["time"] / 3600.0, at_baseline(*loaded(r)))
                  for r in later[-settings.drift_window:] if usable(r)]
        series.append((now / 3600.0, at_baseline(fit, new_temps)))
        drift = drift_test(at_baseline(*loaded(base)), series, q,
                           baseline_hours=base["time"] / 3600.0, alpha=settings.drift_alpha,
                           window=settings.drift_window, **sigma)
        drift["causes"] = drift.get("causes", [])[:3]
        out["drift"] = drift
    previous = rows[-1]
    if previous["id"] != base["id"] and usable(previous):
        before, before_temps = loaded(previous)
        if warm is not None and before_temps is not None:
            before = referred(before, before_temps, new_temps, warm.sensitivity)
        out["vs_previous"] = _short(change_test(before, fit, q, alpha=settings.alpha,
                                                **sigma), settings,
                                    {"assessment_id": previous["id"],
                                     "loop_id": previous["loop_id"]})
    return out


def at_reference(stored, summary: dict, reference_c: float = REFERENCE_C) -> dict:
    """Return the TCP position figures over the volume of a loop's model moved from the loop's
    temperatures to every joint at reference_c (ISO 1: 20 degC), with the thermal
    sensitivity its baseline's loops gave (else the material's prior) and its uncertainty."""
    sens, source = stored_sensitivity(summary, stored.model.robot.n_joints)
    temps = temperatures_of(summary)
    moved = referred(Fit(stored.model, stored.covariance), temps,
                     np.full(len(temps), reference_c), sens)
    figures = accuracy_over_volume(moved.model, moved.covariance,
                                   evaluation_joints(stored.model))
    return {"reference_c": reference_c, "sensitivity": source,
            "position_3d": figures["position_3d"]}


def history_candidate(history, robot_id: str, order, kind: str):
    """Return (the candidate model to fit, where it came from) for `order`: None for a fixed
    order; with 'auto', the one the robot's baseline was chosen as (its record's fit), so that
    every later assessment has the baseline's layout and the change test compares like with
    like; None (choose now, by cross-validation) when there is no such baseline."""
    if order != "auto" or history is None:
        return None, None
    try:
        base = history.baseline(robot_id) or next(iter(history.rows(robot_id)), None)
        if base is None:
            return None, None
        summary, _ = history.record(base["id"])
    except HistoryError:
        return None, None
    fit = summary.get("fit") or {}
    if fit.get("kind") != kind or not fit.get("candidate"):
        return None, None
    return Candidate.from_dict(fit["candidate"]), f"the baseline, assessment {base['id']}"


def assess_loop(monitor: HealthMonitor, loop_id: str, *, robot_id: str, history=None,
                now: float | None = None, change: ChangeSettings | None = None,
                accept_policy: str = "off") -> tuple[dict, object]:
    """Return (record, stored model) of a loop's assessment; store it in `history` if given,
    with its change tests against the history (record["change"], see change_figures) and its
    model's checks (record["checks"]); with accept_policy 'checks-pass' a model whose checks
    all passed is accepted (the robot's active model) in the history at once."""
    meas, info = monitor.measurements(loop_id)
    candidate, chosen_from = history_candidate(history, robot_id, monitor.order, meas.kind)
    stored, result, summary = calibrate(monitor.robot, meas, monitor.order, candidate=candidate)
    if chosen_from is not None:
        summary["candidate_from"] = chosen_from
    report = assess(stored)
    joints = []
    for row in sorted(report["root_cause"], key=lambda r: r["joint"]):
        joints.append({**row, "leading_coefficients": leading_coefficients(stored, row["joint"] - 1)})
    now = time.time() if now is None else now
    record = {
        "time": now, "stamp": float(meas.stamps[-1]), "first_stamp": float(meas.stamps[0]),
        "uid": uuid.uuid4().hex,        # the assessment's own id: stored once, however often sent
        "robot_id": robot_id, "loop_id": loop_id, "robot": monitor.robot.name,
        "robot_chain": monitor.robot.chain_digest,
        "poses": len(meas), "measurement": info, "fit": summary,
        "accuracy": report["accuracy"], "root_cause": report["root_cause"],
        "joints": joints, "joint_errors": report["joint_errors"], "verdict": report["verdict"],
        "after_compensation_3d_m": report["after_compensation_3d_m"],
        "compensation": report["compensation"],
    }
    if summary.get("conditions"):
        record["conditions"] = {**summary["conditions"], "controller": info.get("controller")}
    record["iso9283"] = iso9283_pose(stored.model, meas.joints, meas.measured)["summary"]
    # Gauge-invariant: what the camera would see at the loop's commanded poses. Raw coefficients
    # depend on the gauge; these predictions do not, so they are what the trend compares.
    commanded = info.pop("commanded_joints")
    q = meas.joints
    if commanded:
        keys = sorted(commanded, key=int)
        q = np.array([commanded[k] for k in keys], dtype=float)
        record["predictions_m"] = dict(zip(keys, stored.model.camera_from_target(q)[:, :3, 3]
                                           .round(9).tolist()))
    if history is not None and meas.kind == "pose":
        try:
            record["change"] = change_figures(history, robot_id, stored, q,
                                              _noise(meas, summary), change or ChangeSettings(),
                                              now)
        except (HistoryError, ValueError) as exc:    # the assessment itself still goes out
            record["change"] = {"vs_baseline": None, "vs_previous": None, "drift": None,
                                "notes": [f"change tests failed: {exc}"]}
        thermal = record["change"].get("thermal")
        if thermal:          # model.json carries what its baseline's loops said (compare)
            summary["thermal"] = thermal["sensitivity"]
    if record.get("conditions"):
        record["at_reference"] = at_reference(stored, summary)

    if not summary["status"].startswith("converged"):
        record["warning"] = f"the fit did not converge: {summary['message']}"
    # A candidate: it moves nothing until accepted (assessment.acceptance).
    record["checks"] = model_checks(record)
    model = model_to_dict(stored)
    if history is not None:
        try:
            record["assessment_id"] = history.add(record, model)
        except HistoryQueued as exc:          # stored later, from the outbox
            record["history_queued"] = str(exc)
        except HistoryError as exc:           # the assessment itself still goes out
            record["history_error"] = str(exc)
        if accept_policy == "checks-pass" and record["checks"]["passed"] \
                and "assessment_id" in record:
            try:
                record["acceptance"] = history.decide(
                    record["assessment_id"], "accept", by=f"auto_accept: {accept_policy}",
                    reason="every check passed", now=now)
            except HistoryError as exc:
                record["acceptance_error"] = str(exc)
    monitor.mark_assessed(loop_id)
    return record, stored


def check_loop(monitor: HealthMonitor, loop_id: str, *, robot_id: str, history,
               now: float | None = None, change: ChangeSettings | None = None) -> dict:
    """Return the record of a check loop: its measurements tested against the robot's accepted
    model (assessment.check), with what it could have missed; stored in the history's checks.
    Raises ValueError when no model is accepted yet (a check has nothing to test against)."""
    settings = change or ChangeSettings()
    meas, info = monitor.measurements(loop_id)
    info.pop("commanded_joints", None)
    if history is None:
        raise ValueError(f"check loop {loop_id}: no history to find the accepted model in (it "
                         "cannot be opened now); a check is tested against that model")
    active = history.active(robot_id)
    if active is None:
        raise ValueError(f"check loop {loop_id}: no accepted model for {robot_id} to test it "
                         "against (accept one: robot-phm model accept, or the estimator's "
                         "auto_accept)")
    _, model = history.record(active["assessment_id"])
    loaded = model_from_dict(model, f"{history.path}: assessment {active['assessment_id']}")
    fit = Fit.of(loaded.model, loaded.covariance, loaded.fit)
    conditions, thermal = loop_conditions(meas), None
    accepted_temps = temperatures_of(loaded.fit)
    q_eval = evaluation_joints(fit.model)
    if conditions is not None and accepted_temps is not None:
        # like with like: the check's poses at their mean temperature, the accepted model
        # moved there with its sensitivity's uncertainty (assessment.thermal)
        meas = one_temperature(meas, monitor.robot, meas.temperatures,
                               stored_sensitivity(loaded.fit, monitor.robot.n_joints)[0])
        fit, thermal = stored_fit_at(fit, loaded.fit, conditions["joint_temperature_c"], q_eval)
        thermal["accepted_temperature_c"] = thermal.pop("from_temperature_c")
    test = check_test(fit, meas, alpha=settings.alpha, q_eval=q_eval)
    missed = test.pop("detectable")
    now = time.time() if now is None else now
    record = {
        "kind": "check", "time": now, "stamp": float(meas.stamps[-1]),
        "first_stamp": float(meas.stamps[0]), "uid": uuid.uuid4().hex, "robot_id": robot_id,
        "loop_id": loop_id, "robot": monitor.robot.name, "poses": len(meas), "measurement": info,
        "check": _short(test, settings, {"assessment_id": active["assessment_id"]}),
        # the size it could have missed: the smallest change of its worst cause found at 95 %
        "detectable_95_tcp_m": missed["worst_tcp_m"],
        "detectable_95_worst_cause": f"joint {missed['causes'][0]['joint']} "
                                     f"{missed['causes'][0]['component']}",
    }
    if conditions is not None:
        record["conditions"] = {**conditions, "controller": info.get("controller")}
    if thermal is not None:
        record["thermal"] = thermal
    try:
        record["check_id"] = history.add_check(record)
    except HistoryError as exc:                     # the verdict itself still goes out
        record["history_error"] = str(exc)
    monitor.mark_assessed(loop_id)
    return record


def describe_change(change: dict | None) -> list[str]:
    """Return the change tests of a record (record["change"]) as lines for people."""
    if not change:
        return ["change: not tested (no history)"]
    lines = []
    for key, label in (("vs_baseline", "against the baseline"),
                       ("vs_previous", "against the previous assessment")):
        test = change.get(key)
        if test:
            arm = test["arm"]
            pool = baseline_ids(test)
            which = (f"assessment {pool[0]}" if len(pool) == 1 else
                     f"assessments {', '.join(map(str, pool))} pooled")
            lines.append(f"change {label} ({which}): "
                         f"{test['verdict']['level']}: {test['verdict']['message']} "
                         f"[arm chi2 {arm['statistic']:.1f} / {arm['dof']} dof]")
    drift = change.get("drift")
    if drift:
        if drift.get("status") == "tested":
            lines.append(f"drift since the baseline ({drift['assessments']} assessments): "
                         f"{'DRIFTING' if drift['drifting'] else 'none found'}, p = "
                         f"{drift['p_value']:.2g}, rate {drift['rate_rms_m_per_hour'] * 1e6:.3f}"
                         " um/h RMS")
        else:
            lines.append(f"drift: {drift['message']}")
    thermal = change.get("thermal")
    if thermal:
        lines.append(f"like with like: the baseline ({thermal['baseline_loops']} loop(s) at "
                     + "/".join(f"{t:.1f}" for t in thermal["baseline_temperature_c"])
                     + " degC) moved to this loop's temperatures by the thermal model: "
                     f"{thermal['tcp_m'] * 1e6:.1f} um mean TCP change, left out of the verdict")
    lines += [f"note: {n}" for n in change.get("notes", [])]
    return lines or ["change: this is the baseline"]
