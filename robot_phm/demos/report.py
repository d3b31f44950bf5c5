"""The demo's report: JSON, plots and an HTML page that shows them with the ISO 9283 table and
the trend of the robot's history."""

from __future__ import annotations

import html
from pathlib import Path

from ..assessment.accuracy import ACCURACY_MEANING, accuracy_text, covers
from ..assessment.health import joint_error_functions
from ..assessment.compensation import compensation_errors
from ..assessment.thermal import conditions_text
from ..assessment.plots import (plot_compensation, plot_error_distribution, plot_joint_errors,
                                plot_trend)
from ..monitoring.assess import describe_change
from ..monitoring.workflow import evaluation_joints
from ..storage.files import write_json_atomic, write_text_atomic


def write_report(out_dir, record: dict, stored, history_rows: list[dict], trend: dict,
                 truth: dict | None = None, intervals: list | None = None) -> Path:
    """Write assessment.json, the three plots and index.html under out_dir; return the page.

    intervals: per history row, the 95 % interval of its mean error (None where unknown)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "assessment.json", {**record, "truth": truth, "trend": trend})
    q = evaluation_joints(stored.model)
    plot_error_distribution(stored.model, q, out / "error_distribution.png")
    plot_joint_errors(joint_error_functions(stored.model, stored.total_covariance),
                      out / "joint_errors.png")
    plot_compensation(compensation_errors(stored, q), out / "compensation.png")
    rows_with = [r for r in history_rows if r["mean_error_m"] is not None]
    if rows_with:
        base = next((i for i, r in enumerate(rows_with) if r["baseline"]), 0)
        plot_trend([r["time"] / 3600.0 for r in rows_with], [r["mean_error_m"] for r in rows_with],
                   intervals or [None] * len(rows_with), out / "trend.png",
                   threshold=trend.get("threshold"), life=trend.get("remaining_life"),
                   baseline_index=base)
    acc = record["accuracy"]
    iso = record.get("iso9283", {})

    def mm(v):
        return "-" if v is None else f"{v * 1e3:.3f}"

    rows = "".join(
        f"<tr><td>{r['joint']}</td><td>{mm(r['mean_m'])}</td><td>{mm(r['max_m'])}</td>"
        f"<td>{r['orientation_max_rad'] * 1e3:.3f}</td><td>{100 * r['share']:.0f}%</td>"
        f"<td>{html.escape(r['dominant_component'])}</td></tr>"
        for r in sorted(record["joints"], key=lambda r: r["joint"]))
    hist = "".join(
        f"<tr><td>{h['id']}</td><td>{html.escape(h['loop_id'])}</td><td>{h['poses']}</td>"
        f"<td>{mm(h['mean_error_m'])}</td><td>{mm(h['max_error_m'])}</td>"
        f"<td>{h['chi2_per_dof']:.2f}</td><td>{h['root_cause_joint']}</td>"
        f"<td>{'baseline' if h['baseline'] else ''}</td></tr>" for h in history_rows)
    truth_line = ""
    if truth:
        truth_line = (f"<p>Simulation truth over the same volume, aligned the same way: mean "
                      f"{mm(truth['mean_m'])} mm ({covers(acc['position_3d'], truth['mean_m'])}), "
                      f"max {mm(truth['max_m'])} mm; worst joint {truth['root_cause_joint']}.</p>")
    conditions = f"<p>Conditions: {html.escape(conditions_text(record.get('conditions')))}."
    ref = record.get("at_reference")
    if ref:
        conditions += (f" With every joint at {ref['reference_c']:g} degC (the thermal "
                       f"sensitivity from {html.escape(ref['sensitivity'])}): "
                       f"{html.escape(accuracy_text(ref['position_3d']))}.")
    conditions += "</p>"
    comp = record.get("compensation")
    compensation = "" if not comp else (
        f"<p>Expected flange error (under the model's posterior, base and tool aligned) "
        f"{mm(comp['before_m'])} mm mean not compensated; compensating the constant part alone "
        f"(<code>robot-phm export-kinematics</code>: ur_description's calibration file) leaves "
        f"{mm(comp['constant_m'])} mm ({100 * comp['constant_removes']:.0f} % removed); the "
        f"full compensation (<code>robot-phm compensate</code>, the compensator node) leaves "
        f"{mm(comp['full_m'])} mm.</p>")
    rate = trend.get("rate_per_hour")
    life = trend.get("remaining_life") or {}
    change = "".join(f"<li>{html.escape(line)}</li>" for line in describe_change(
        record.get("change")))
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>robot_phm report</title>
<style>body{{font-family:sans-serif;max-width:960px;margin:2em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:3px 8px;text-align:right}}img{{max-width:100%}}</style></head><body>
<h1>Positional health of {html.escape(record['robot_id'])}</h1>
<p>Loop {html.escape(record['loop_id'])}: {record['poses']} poses. {html.escape(record['verdict'])}.</p>
<h2>Accuracy over the working volume</h2>
<p>TCP position error: {html.escape(accuracy_text(acc['position_3d']))};
orientation mean {acc['orientation']['mean'] * 1e3:.3f} mrad.
Fit chi2/dof {record['fit']['chi2_per_dof']:.2f}.</p>{conditions}
<p>{html.escape(ACCURACY_MEANING)}</p>{truth_line}
<img src="error_distribution.png" alt="error distribution">
<h2>Joints</h2><table><tr><th>joint</th><th>mean (mm)</th><th>max (mm)</th>
<th>orientation max (mrad)</th><th>share</th><th>mostly</th></tr>{rows}</table>
<img src="joint_errors.png" alt="joint error functions with 95% bands">
<h2>What compensation would leave</h2>{compensation}
<img src="compensation.png" alt="identified error, with the constant part and fully compensated">
<h2>ISO 9283 pose accuracy (measured poses of the loop)</h2>
<table><tr><th>poses</th><th>AP<sub>P</sub> mean (mm)</th><th>AP<sub>P</sub> max (mm)</th>
<th>RP<sub>l</sub> max (mm)</th></tr><tr><td>{iso.get('poses', '-')}</td><td>{mm(iso.get('AP_P_mean_m'))}</td>
<td>{mm(iso.get('AP_P_max_m'))}</td><td>{mm(iso.get('RP_l_max_m'))}</td></tr></table>
<p>RP needs repeated visits of a pose; a loop visits each pose once.</p>
<h2>Change and trend</h2><ul>{change}</ul>
<p>Mean error against the baseline: {mm(trend.get('change_vs_baseline'))} mm;
rate {'-' if rate is None else f'{rate * 1e6:.3f} um/h'}; remaining life to
{mm(trend.get('threshold'))} mm: {html.escape(life.get('message', '-'))}.</p>
<img src="trend.png" alt="mean TCP error per assessment with its interval, threshold and extrapolation">
<table><tr><th>id</th><th>loop</th><th>poses</th><th>mean (mm)</th><th>max (mm)</th>
<th>chi2/dof</th><th>root cause</th><th></th></tr>{hist}</table>
</body></html>
"""
    return write_text_atomic(out / "index.html", page)
