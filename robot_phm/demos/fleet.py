"""`robot-phm demo --fleet`: two simulated cells in one graph, one PostgreSQL history.

config/fleet_sim_graph.yaml: each cell (bridge, camera, executor, estimator) in its namespace
(/cell_a: a UR3 on config/ur3_loop_short.yaml; /cell_b: the 7-joint KUKA iiwa 14 from its URDF on
config/kuka_iiwa14_loop.yaml) with its own robot id and its own database role; one OPC UA server and one
Prometheus exporter serve both robots. The database is a throw-away local PostgreSQL server
(storage/local_postgres.py) with a writer role per cell and a read-only dashboard role; the
passwords are in a password file (PGPASSFILE), never on a command line.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from rich.console import Console

from ..io.config_file import config_path
from ..launch import load_launch
from ..monitoring.history_view import print_fleet
from ..planning import load_loop, save_loop
from ..storage.history import History
from ..storage.local_postgres import LocalPostgres
from .cell import SimGraph, dashboard_overrides, served_means

CELLS = {"/cell_a": "ur3-cell-a", "/cell_b": "kuka_iiwa14-cell-b"}
LOOPS = {"/cell_a": "ur3_loop_short.yaml", "/cell_b": "kuka_iiwa14_loop.yaml"}
DATABASE = "robot_phm"


def fleet_specs(*, out: Path, loops: dict, time_scale: float, histories: dict,
                dashboards: dict):
    """Return config/fleet_sim_graph.yaml's node specs and environment for a run: data folders
    under out, each cell's loop (namespace -> (Loop, its file)), arm and cell, the database URL
    of each cell's estimator (histories: namespace -> URL), the dashboards' ports."""
    specs, env = load_launch(config_path("fleet_sim_graph.yaml"))
    for spec in specs:
        cell = spec.namespace
        if cell in loops:
            loop, loop_file = loops[cell]
        if spec.executable == "joint_state_bridge":
            spec.parameters.update(time_scale=time_scale, start_time=0.0,
                                   home=[float(v) for v in loop.poses[0].joints],
                                   robot=loop.robot, cell_file=str(loop.cell))
            truth = Path(spec.parameters.get("truth_file", "sim_truth.yaml")).name
            spec.parameters["truth_file"] = str(config_path(truth))
        elif spec.executable == "loop_executor":
            spec.parameters["loop_file"] = str(loop_file)
        elif spec.executable == "health_estimator":
            spec.parameters.update(data_dir=str(out / cell.strip("/")), robot=loop.robot,
                                   min_poses=min(20, len(loop.poses)), history=histories[cell])
        spec.parameters.update(dashboards.get(spec.name, {}) if not cell else {})
    return specs, env


def run(console: Console | None = None, *, out_dir="out", n_poses: int | None = None,
        time_scale: float = 2.0, loop_file=None, timeout: float = 900.0,
        threshold: float = 0.5e-3) -> dict:
    """Run one loop on each of the two cells at once; print the fleet's history; return it.
    loop_file and n_poses: cell_a's loop (default config/ur3_loop_short.yaml) and the first N
    poses of both cells' loops."""
    # Wide enough for the fleet table when printed to a file or pipe (no terminal width).
    console = console or Console(width=max(Console().width, 150))
    started = time.monotonic()
    out = Path(out_dir) / "fleet"
    out.mkdir(parents=True, exist_ok=True)
    loops = {}
    for namespace, default in LOOPS.items():
        chosen = loop_file if (loop_file and namespace == "/cell_a") else config_path(default)
        loop = load_loop(chosen)
        if n_poses:
            loop.poses = loop.poses[:n_poses]
        loop.cell = str(loop.cell_path().resolve())
        loops[namespace] = (loop, save_loop(loop, out / f"loop_{namespace.strip('/')}.yaml"))
    console.rule("[bold]robot_phm fleet demo: a UR3 cell and a 7-joint cell, one PostgreSQL "
                 "history")
    with LocalPostgres() as pg:
        previous = os.environ.get("PGPASSFILE")
        os.environ["PGPASSFILE"] = str(pg.passfile)        # the nodes inherit it
        try:
            owner = History(pg.database(DATABASE))
            writers = {}                                   # namespace -> its login role
            for namespace, robot_id in CELLS.items():
                writers[namespace] = pg.role(f"robot_phm_{namespace.strip('/')}")
                owner.grant(writers[namespace], robot_ids=[robot_id])
            histories = {ns: pg.url(DATABASE, role) for ns, role in writers.items()}
            reader = pg.role("robot_phm_dashboard")
            owner.grant(reader, reader=True)
            owner.close()
            console.print(f"PostgreSQL {pg.url(DATABASE, '<role>')}: writers "
                          f"{', '.join(writers.values())}, reader {reader}; passwords in "
                          f"{pg.passfile}")
            dashboards = dashboard_overrides(out / "opcua")
            dashboards.pop("foxglove_bridge", None)
            specs, env = fleet_specs(out=out, loops=loops, time_scale=time_scale,
                                     histories=histories, dashboards=dashboards)
            records = _run_cells(console, specs, env, out, loops, timeout, started)
            fleet = History(pg.url(DATABASE, reader), writable=False)
            truths = _against_truth(console, fleet, records["records"], specs, loops)
            lines = print_fleet(console, fleet, threshold)
            fleet.close()
        finally:
            if previous is None:
                os.environ.pop("PGPASSFILE", None)
            else:
                os.environ["PGPASSFILE"] = previous
    console.print(f"took {time.monotonic() - started:.0f} s; the database was a throw-away "
                  "server, stopped now")
    return {**records, "fleet": lines, "truth": truths, "seconds": time.monotonic() - started}


def _against_truth(console, history: History, records: dict, specs, loops: dict) -> dict:
    """Print and return each cell's identified accuracy and root cause beside its simulation's
    truth (the model as stored in the fleet's history)."""
    from ..storage.model_file import model_from_dict
    from .cell import loop_middle, truth_figures

    truth_files = {s.namespace: s.parameters["truth_file"] for s in specs
                   if s.executable == "joint_state_bridge"}
    out_truth = {}
    for namespace, record in records.items():
        _, model = history.record(record["assessment_id"])
        stored = model_from_dict(model, f"{history.path}: assessment {record['assessment_id']}")
        truth = truth_figures(stored, loop_middle(record), truth_files["/" + namespace], 0,
                              loops["/" + namespace][0].cell)
        out_truth[namespace] = truth
        mean = record["accuracy"]["position_3d"]["mean"]
        console.print(f"{namespace}: mean {mean * 1e3:.3f} mm identified vs "
                      f"{truth['mean_m'] * 1e3:.3f} mm true; root cause joint "
                      f"{record['root_cause'][0]['joint']} (truth: joint "
                      f"{truth['root_cause_joint']})")
    return out_truth


def _run_cells(console, specs, env, out: Path, loops: dict, timeout: float,
               started: float) -> dict:
    """Start both cells' loops at once and wait for both assessments."""
    with open(out / "fleet_nodes.log", "w") as log, SimGraph(specs, env, log,
                                                             cells=tuple(CELLS)) as sim:
        for cell in sim.cells:
            cell.wait_ready(listeners=2)            # the estimator and this probe
        sim.spin_until(lambda: len(sim.endpoints) >= 2, 30)
        for name, endpoint in sorted(sim.endpoints.items()):
            console.print(f"{name}: {endpoint}")
        for cell in sim.cells:
            cell.start_loop()
        console.print(", ".join(f"{ns} runs {len(loop.poses)} poses of {loop.robot}"
                                for ns, (loop, _) in loops.items())
                      + f"; node logs in {out / 'fleet_nodes.log'}")
        if not sim.spin_until(lambda: all(c.records for c in sim.cells),
                              timeout - (time.monotonic() - started)):
            raise RuntimeError("the two assessments did not come within the time; see the log")
        records = {c.namespace: c.records[-1] for c in sim.cells}
        for namespace, record in records.items():
            if "error" in record:
                raise RuntimeError(f"{namespace}: {record['error']}")
            console.print(f"{namespace}: {record['robot_id']} assessed, mean TCP error "
                          f"{record['accuracy']['position_3d']['mean'] * 1e3:.3f} mm, root cause "
                          f"joint {record['root_cause'][0]['joint']}")
        served = served_means(sim, list(records.values()))
        for robot_id, value in served.items():
            console.print(f"Prometheus serves {robot_id}: mean "
                          + ("-" if value is None else f"{value * 1e3:.3f} mm"))
        statuses = sorted({name for name in sim.status_names if "health_estimator" in name})
    return {"records": records, "served_mean_m": served, "endpoints": dict(sim.endpoints),
            "estimator_statuses": statuses}
