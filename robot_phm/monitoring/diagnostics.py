"""Health diagnostics from the latest assessment and trend: statuses as plain tuples
(name suffix, level, message, values) that the estimator node turns into DiagnosticStatus."""

from __future__ import annotations

import time

from dataclasses import dataclass

import numpy as np

from ..assessment.thermal import conditions_text


@dataclass(frozen=True)
class HealthThresholds:
    """Levels of the health statuses (declared as node parameters)."""

    warn_mean_error_m: float = 0.3e-3
    error_mean_error_m: float = 0.6e-3
    warn_joint_mean_m: float = 0.15e-3
    error_joint_mean_m: float = 0.3e-3
    warn_chi2_per_dof: float = 3.0
    warn_hours_to_threshold: float = 500.0  # remaining useful life below this: WARN
    input_timeout_s: float = 5.0


def _level(value: float, warn: float, error: float | None = None) -> str:
    if error is not None and value >= error:
        return "ERROR"
    return "WARN" if value >= warn else "OK"


def health_statuses(record: dict | None, trend: dict | None, counts: dict, inputs: dict,
                    limits: HealthThresholds,
                    notes: dict | None = None) -> list[tuple[str, str, str, dict]]:
    """Return the statuses: accuracy, one per joint, measurement, trend.

    counts: bad inputs by reason (they make the measurement WARN); notes: normal events by
    kind (shown, never a warning). inputs: {"joint_age_s", "camera_age_s", "active_loop",
    "frames", "windows", "camera_warning"} for the measurement status; camera_warning is the
    camera's rig self-check when it failed (relayed: the poses are then biased). Without an
    assessment every health status is STALE.
    """
    out = []
    stale_inputs = [name for name, age in (("joint states", inputs.get("joint_age_s")),
                                           ("camera", inputs.get("camera_age_s")))
                    if age is None or age > limits.input_timeout_s]
    meas_values = {"active_loop": inputs.get("active_loop") or "", "frames": inputs.get("frames", 0),
                   "windows": inputs.get("windows", 0),
                   "frames_waiting_for_joints": inputs.get("waiting", 0),
                   "joint_age_s": _nan(inputs.get("joint_age_s")),
                   "camera_age_s": _nan(inputs.get("camera_age_s")),
                   **{f"bad input {k}": v for k, v in sorted(counts.items())},
                   **{f"note {k}": v for k, v in sorted((notes or {}).items())}}
    if record is None:
        for name in ("positional accuracy", "trend"):
            out.append((name, "STALE", "no assessment yet", {}))
        for j in range(1, 7):
            out.append((f"joint {j}", "STALE", "no assessment yet", {}))
    else:
        acc = record["accuracy"]
        p, o = acc["position_3d"], acc["orientation"]
        chi2 = record["fit"]["chi2_per_dof"]
        factors = record["fit"].get("variance_factors", {})
        # With the noise levels estimated from the data the covariance is honest whatever the
        # given sigmas were: a large chi2 then says "your sigmas are optimistic", not "distrust
        # this accuracy".
        corrected = any(v.get("estimated") for v in factors.values())
        level = _level(p["mean"], limits.warn_mean_error_m, limits.error_mean_error_m)
        if level == "OK" and chi2 > limits.warn_chi2_per_dof and not corrected:
            level = "WARN"
        note = (f"; given sigmas {np.sqrt(chi2):.1f}x optimistic, corrected from the data"
                if corrected and chi2 > limits.warn_chi2_per_dof else "")
        out.append(("positional accuracy", level,
                    f"mean {p['mean'] * 1e3:.3f} mm, max {p['max'] * 1e3:.3f} mm; "
                    f"{record['verdict']}{note}",
                    {**{f"sigma_factor_{g}": v["factor"] for g, v in factors.items()},
                     "mean_error_m": p["mean"], "std_error_m": p["std"], "max_error_m": p["max"],
                     "mean_error_sigma_m": p.get("mean_sigma", float("nan")),
                     "mean_error_low_m": (p.get("mean_interval") or [float("nan")] * 2)[0],
                     "mean_error_high_m": (p.get("mean_interval") or [float("nan")] * 2)[1],
                     "aligned_away": acc.get("aligned", {}).get("excluded", ""),
                     "mean_orientation_error_rad": o["mean"],
                     "std_orientation_error_rad": o["std"],
                     "max_orientation_error_rad": o["max"], "chi2_per_dof": chi2,
                     "assessment_time": int(record["time"]),     # epoch s, not 1.7e+09
                     "poses": record["poses"], "loop_id": record["loop_id"],
                     "root_cause_joint": record["root_cause"][0]["joint"]}))
        for row in record["joints"]:
            values = {"mean_tcp_error_m": row["mean_m"], "max_tcp_error_m": row["max_m"],
                      "max_orientation_error_rad": row["orientation_max_rad"],
                      "share": row["share"], "dominant_component": row["dominant_component"]}
            for c in row["leading_coefficients"]:
                values[c["name"]] = c["value"]
            out.append((f"joint {row['joint']}", _level(row["mean_m"], limits.warn_joint_mean_m,
                                                         limits.error_joint_mean_m),
                        f"{row['mean_m'] * 1e3:.3f} mm mean TCP error, mostly "
                        f"{row['dominant_component']}", values))
        if trend and trend.get("assessments", 0) > 0:
            out.append(("trend", *_trend_status(trend, limits)))
        else:
            out.append(("trend", "STALE", "no history", {}))

    out.append(("conditions", *conditions_status(record, inputs.get("warm_up"))))
    if stale_inputs:
        out.append(("measurement", "STALE", f"no {' and no '.join(stale_inputs)} within "
                    f"{limits.input_timeout_s:g} s", meas_values))
    else:
        problems = [f"{sum(counts.values())} bad inputs ignored"] if counts else []
        if inputs.get("camera_warning"):
            problems.append(f"camera: {inputs['camera_warning']}")
        out.append(("measurement", "WARN" if problems else "OK",
                    "; ".join(problems) or "receiving", meas_values))
    return out


def _nan(value) -> float:
    return float("nan") if value is None else float(value)


def baseline_ids(test: dict | None) -> list[int]:
    """Return the assessments a change test compared with: those pooled into a baseline, else
    its one reference (the previous assessment, or a baseline stored before pooling); no
    test: none."""
    if not test:
        return []
    return test.get("baseline_assessments") or [test["assessment_id"]]


def _trend_status(trend: dict, limits: HealthThresholds) -> tuple[str, str, dict]:
    """Return (level, message, values) of the trend: the change test against the baseline (WARN
    when significant and above the practical size, or the rig moved), the drift test since the
    baseline (WARN when drifting) and the remaining useful life (WARN below the limit)."""
    change = trend.get("change") or {}
    base, previous, drift = (change.get("vs_baseline") or {}, change.get("vs_previous") or {},
                             change.get("drift") or {})
    life = trend.get("remaining_life") or {}
    rul = trend.get("hours_to_threshold")
    band = trend.get("hours_to_threshold_95") or [None, None]
    parts, warn = [], False
    if base:
        parts.append(f"vs baseline: {base['verdict']['message']}")
        warn |= base["verdict"]["level"] == "WARN"
    elif trend["assessments"] == 1:
        parts.append("this is the baseline")
    else:
        parts.append("no change test against the baseline")
    if previous and previous["verdict"]["level"] == "WARN":
        parts.append(f"vs previous: {previous['verdict']['message']}")
    if drift.get("status") == "tested":
        if drift["drifting"]:
            top = (drift.get("causes") or [{}])[0]
            parts.append(f"drifting since the baseline (p = {drift['p_value']:.2g}, "
                         f"{drift['rate_rms_m_per_hour'] * 1e6:.2f} um/h"
                         + (f", joint {top['joint']} {top['component']}" if top else "") + ")")
            warn = True
    elif drift:
        parts.append(f"drift: {drift['message']}")
    if life:
        parts.append(f"remaining life to {life['threshold'] * 1e3:.2f} mm: {life['message']}")
        warn |= rul is not None and rul < limits.warn_hours_to_threshold
    arm, rig = base.get("arm", {}), base.get("rig", {})
    cause = (base.get("verdict") or {}).get("cause") or {}
    values = {
        "change_p_value": _nan(arm.get("p_value")), "change_size_rms_m": _nan(arm.get("size_rms_m")),
        "change_size_rms_low_m": _nan((arm.get("size_rms_95_m") or [None])[0]),
        "change_size_rms_high_m": _nan((arm.get("size_rms_95_m") or [None, None])[1]),
        "change_statistic": _nan(arm.get("statistic")), "change_dof": _nan(arm.get("dof")),
        "change_baseline_loops": len(baseline_ids(base)),
        "change_cause_joint": _nan(cause.get("joint")),
        "change_cause_component": cause.get("component", ""),
        "rig_p_value": _nan(rig.get("p_value")),
        "rig_moved": bool((base.get("verdict") or {}).get("rig_moved", False)),
        "change_vs_previous_p_value": _nan((previous.get("arm") or {}).get("p_value")),
        "drift_p_value": _nan(drift.get("p_value")),
        "drift_rate_rms_m_per_hour": _nan(drift.get("rate_rms_m_per_hour")),
        "mean_error_change_vs_baseline_m": trend["change_vs_baseline"],
        "mean_error_change_vs_previous_m": trend["change_vs_previous"],
        "rate_m_per_hour": _nan(trend.get("rate_per_hour")),
        "hours_to_threshold": _nan(rul), "hours_to_threshold_low": _nan(band[0]),
        "hours_to_threshold_high": _nan(band[1]), "assessments": trend["assessments"]}
    return "WARN" if warn else "OK", "; ".join(parts), values


def joint_figures(record: dict | None) -> tuple[list[str], list[float]]:
    """Return labels and values of the per-joint numbers dashboards plot."""
    labels, values = [], []
    if record is None:
        return labels, values
    for row in record["joints"]:
        for key, unit in (("mean_m", "m"), ("max_m", "m"), ("orientation_max_rad", "rad")):
            labels.append(f"joint{row['joint']}.{key.rsplit('_', 1)[0]}_{unit}")
            values.append(float(row[key]))
    labels.append("tcp.mean_error_m")
    values.append(float(record["accuracy"]["position_3d"]["mean"]))
    return labels, [float(v) if np.isfinite(v) else float("nan") for v in values]


def active_model_status(active: dict | None, auto_accept: str) -> tuple[str, str, dict]:
    """Return (level, message, values) of the estimator's `active model` status: which
    assessment's model compensates, how old, who decided, its checks. OK, not WARN, while none
    is accepted: a cell that does not compensate needs none."""
    if active is None:
        return ("OK", f"no accepted model: nothing is compensated (auto_accept {auto_accept}; "
                      "robot-phm model accept ID, or the ~/accept_latest service)",
                {"auto_accept": auto_accept})
    checks = active.get("checks") or {}
    failed = [c["name"] for c in checks.get("checks", []) if not c["ok"]]
    return ("OK", f"assessment {active['assessment_id']}: {active['action']} by "
                  f"{active['decided_by']}" + (f"; checks failed: {', '.join(failed)}" if failed
                                               else "; checks passed"),
            {"assessment_id": active["assessment_id"],
             "age_s": round(time.time() - active["time"], 1), "decided_by": active["decided_by"],
             "checks_passed": checks.get("passed"), "auto_accept": auto_accept})


def conditions_status(record: dict | None, warm_up: dict | None = None
                      ) -> tuple[str, str, dict]:
    """Return (level, message, values) of the arm's conditions: the latest loop's joint
    temperatures, how fast they changed, the thermal part of its change test, its figure at 20
    degC; and now, the warm-up advice (assessment.thermal.TemperatureTrack). OK whatever they
    are (a cold morning is no fault); the message says when the arm was, or is, still warming."""
    now: dict = {}
    if warm_up:
        now = {"warm_up_comparable": "unknown" if warm_up["comparable"] is None
               else bool(warm_up["comparable"]),
               "warm_up_rate_k_per_h": _nan(warm_up["rate_k_per_h"]),
               "warm_up_remaining_s": _nan(warm_up["remaining_s"]),
               "warm_up_s": _nan(warm_up["warm_up_s"])}
    cond = (record or {}).get("conditions")
    if not cond:
        text = ("no loop yet" if record is None else
                "the latest loop recorded no joint temperatures (compared as measured)")
        return "OK", text + (f"; now {warm_up['message']}" if warm_up else ""), now
    values = {f"temp_j{j + 1}_c": t for j, t in enumerate(cond["joint_temperature_c"])}
    values.update({"temp_rate_max_k_per_h": _nan(cond.get("fastest_rate_k_per_h")),
                   "warming": bool(cond.get("warming")), "ambient_c": _nan(cond.get("ambient_c"))})
    for key, value in (cond.get("controller") or {}).items():
        values[key] = value
    message = conditions_text(cond)
    thermal = (record.get("change") or {}).get("thermal") or record.get("thermal")
    if thermal:
        values["thermal_part_m"] = thermal["tcp_m"]
        message += f"; thermal part {thermal['tcp_m'] * 1e6:.1f} um, left out of the verdict"
    ref = record.get("at_reference")
    if ref:
        values["mean_error_at_20c_m"] = ref["position_3d"]["mean"]
        message += (f"; mean error at {ref['reference_c']:g} degC "
                    f"{ref['position_3d']['mean'] * 1e3:.3f} mm")
    if warm_up:
        message += f"; now {warm_up['message']}"
    return "OK", message, {**values, **now}


def describe_check(record: dict) -> str:
    """Return a check loop's record as a line for people."""
    check = record["check"]
    thermal = record.get("thermal")
    like = (f"; like with like (the model moved {thermal['tcp_m'] * 1e6:.1f} um to its "
            "temperatures)" if thermal else "")
    return (f"check {record['loop_id']} ({record['poses']} poses) against the model of "
            f"assessment {check['assessment_id']}: {check['verdict']['level']}: "
            f"{check['verdict']['message']}; it finds any single cause from "
            f"{record['detectable_95_tcp_m'] * 1e6:.1f} um at 95 % "
            f"(the hardest: {record['detectable_95_worst_cause']}){like}")


def check_status(record: dict | None) -> tuple[str, str, dict]:
    """Return (level, message, values) of the estimator's `check` status: the latest check
    loop's verdict against the accepted model (WARN when it found a change or a moved rig, or
    could not be tested)."""
    if record is None:
        return "OK", "no check loop yet", {}
    if "error" in record:
        return "WARN", record["error"], {"check_loop_id": record["loop_id"]}
    check = record["check"]
    values = {"check_loop_id": record["loop_id"], "check_poses": record["poses"],
              "check_p_value": check["arm"]["p_value"],
              "check_rig_p_value": check["rig"]["p_value"],
              "check_against_assessment": check["assessment_id"],
              "check_detectable_95_m": record["detectable_95_tcp_m"],
              "check_cause_joint": (check["verdict"]["cause"] or {}).get("joint", 0)}
    return check["verdict"]["level"], describe_check(record), values
