"""The history as people read it: the fleet (one line per robot) and one arm's assessments."""

from __future__ import annotations

from rich.table import Table

from .assess import describe_change


def number(value, scale=1.0, digits=3):
    return "-" if value is None else f"{value * scale:.{digits}f}"   # NULL: not recorded


def print_fleet(console, history, threshold: float) -> list[dict]:
    """Print one line per robot: latest accuracy, change against its baseline, remaining life
    to a mean error of `threshold` (m); return the lines (History.fleet)."""
    table = Table(title=f"fleet in {history.path}")
    for col in ("robot", "assessments", "latest", "mean mm", "max mm", "chi2/dof",
                "vs baseline mm", "change vs baseline", "drift p", "remaining life"):
        table.add_column(col)
    lines = history.fleet(threshold=threshold)
    for line in lines:
        r, t = line["latest"], line["trend"]
        life = t.get("remaining_life", {}).get("message", "-") if t["assessments"] else "-"
        table.add_row(line["robot_id"], str(t["assessments"]), r["loop_id"],
                      number(r["mean_error_m"], 1e3), number(r["max_error_m"], 1e3),
                      number(r["chi2_per_dof"], digits=2),
                      f"{t['change_vs_baseline'] * 1e3:+.3f}" if t["assessments"] else "-",
                      change_cell(r), number(r["drift_p_value"], digits=3), life)
    console.print(table)
    console.print(f"remaining life to a mean error of {threshold * 1e3:.2f} mm; "
                  "`--robot-id ID` lists one arm's assessments")
    return lines


def print_arm(console, history, robot_id: str | None, threshold: float) -> None:
    """Print the assessments of one robot (or all, robot_id None) and each robot's trend."""
    rows = history.rows(robot_id)
    table = Table(title=f"assessments in {history.path}")
    for col in ("id", "robot", "loop", "poses", "mean mm", "max mm", "chi2/dof", "root cause",
                "change vs baseline", "drift p", ""):
        table.add_column(col)
    for r in rows:
        table.add_row(str(r["id"]), r["robot_id"], r["loop_id"], str(r["poses"]),
                      number(r["mean_error_m"], 1e3), number(r["max_error_m"], 1e3),
                      number(r["chi2_per_dof"], digits=2),
                      "-" if r["root_cause_joint"] is None else f"joint {r['root_cause_joint']}",
                      change_cell(r), number(r["drift_p_value"], digits=3),
                      "baseline" if r["baseline"] else "")
    console.print(table)
    for robot_id in sorted({r["robot_id"] for r in rows}):
        t = history.trend(robot_id, threshold=threshold)
        if not t["assessments"]:
            console.print(f"{robot_id}: no assessment with figures")
            continue
        rate = t.get("rate_per_hour")
        console.print(f"{robot_id}: mean error {t['change_vs_baseline'] * 1e3:+.3f} mm vs "
                      f"baseline, {t['change_vs_previous'] * 1e3:+.3f} mm vs previous; rate "
                      f"{'-' if rate is None else f'{rate * 1e6:+.3f} um/h'}; remaining life "
                      f"to {threshold * 1e3:.2f} mm: {t['remaining_life']['message']}")
        for line in describe_change(t.get("change")):
            console.print(f"  {line}", markup=False)


def change_cell(row: dict) -> str:
    """Return the history table's change column: level, size and p-value, or '-'."""
    if row["change_p_value"] is None:
        return "-"
    size = "-" if row["change_size_m"] is None else f"{row['change_size_m'] * 1e6:.1f} um"
    return f"{row['change_level']} {size} p={row['change_p_value']:.2g}"
