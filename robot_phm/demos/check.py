"""The demo's check loop: planned from its loop's poses, run once after its full loops against
the model the demo accepts, its verdict and robot time printed."""

from __future__ import annotations

import time
from pathlib import Path

from ..model import layout_from_data
from ..monitoring.diagnostics import describe_check
from ..monitoring.workflow import evaluation_joints
from ..planning import load_cell, save_loop
from ..planning.check_loop import loop_motion, plan_check
from ..planning.scoring import nominal_model
from ..storage.history import History

CHECK_BUDGET_S = 60.0


def plan_check_of(cell, loop, budget_s: float, *, speed_fraction: float | None = None,
                  **options):
    """Return the check loop (planning.check_loop.plan_check) of a full loop in its cell, at
    the loop's own motion limits, its causes sized over the volume an assessment of that loop
    evaluates: what `robot-phm plan --check` and the demo plan."""
    q_eval = evaluation_joints(nominal_model(cell, layout_from_data(
        loop.joints, int(loop.settings.get("order", 2)))))
    return plan_check(cell, loop, budget_s, loop_motion(loop, cell, speed_fraction), q_eval,
                      **options)


def plan_demo_check(loop, cell_file, path: Path) -> Path:
    """Plan the demo's check loop from its loop's poses (plan --check, 60 s); return its file."""
    return save_loop(plan_check_of(load_cell(cell_file), loop, CHECK_BUDGET_S).loop, path)


def run_check_loop(console, sim, data: Path, timeout: float) -> dict | None:
    """Accept the latest model whose checks passed (as an operator would: one that warned of a
    change is not accepted), run one check loop against it and print its verdict and robot
    time; return its record."""
    record = next((r for r in reversed(sim.records) if r.get("kind") != "check"
                   and "assessment_id" in r and r.get("checks", {}).get("passed")), None)
    if record is None:
        console.print("check loop: not run (no loop's model passed its checks, so none is "
                      "accepted to check against)")
        return None
    if record is not sim.records[-1]:
        console.print(f"check loop: against the model of {record['loop_id']}, the latest whose "
                      "checks passed (the later ones warned of a change)")
    history = History(data / "history.sqlite", create=False)
    history.decide(record["assessment_id"], "accept", by="robot-phm demo",
                   reason="the demo accepts its last model to check against")
    history.close()
    heard = len(sim.events)
    sim.start_loop(check=True)
    started = time.monotonic()

    def aborted():
        return next((e for e in sim.events[heard:] if e["event"] == "aborted"), None)
    if not sim.spin_until(lambda: aborted() or any(r.get("kind") == "check" or "error" in r
                                                   for r in sim.records[-1:]), timeout):
        raise RuntimeError("the check loop gave no verdict in time; see the estimator's log")
    if aborted():
        raise RuntimeError(f"the check loop was aborted: {aborted()['reason']}")
    check = sim.records[-1]
    if "error" in check:
        raise RuntimeError(check["error"])
    events = [e for e in sim.events if e["loop_id"] == check["loop_id"]]
    robot_time = max(e["stamp"] for e in events) - min(e["stamp"] for e in events)
    console.print(f"[bold]check loop[/bold] ({check['poses']} poses, {robot_time:.1f} s of "
                  f"robot time from its start to its last frame, {time.monotonic() - started:.0f}"
                  " s here):")
    console.print(f"  {describe_check(check)}", markup=False)
    check["robot_time_s"] = robot_time
    return check
