"""`make demo`: the simulated UR3 cell end to end, as separate processes (any arm with
`robot-phm demo --loop LOOP --sim-truth TRUTH`, e.g. the 7-joint kuka_iiwa14 loop).

PyBullet UR3 with a worn joint 2 (config/sim_truth.yaml), the simulated stereo camera, the
executor running the default loop and the health estimator; the run is recorded to an MCAP bag;
the summary compares the assessment with the simulation's truth; a report goes to out/report/.

Over 450 lines on purpose, for now: it is one story a newcomer reads top to bottom (the graph,
the loops, the baseline, Ctrl-C, the report against the truth), and the fleet demo and the
benches reuse its parts (SimGraph, sim_specs, truth_figures). The next capability that grows it
should move SimGraph and the truth figures into a module of their own.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from ..assessment.accuracy import align_deviation, covers
from ..assessment.health import root_cause, volume_figures
from ..assessment.thermal import temperatures_of
from ..io import topics
from ..io.config_file import config_path
from ..launch import Graph, NodeSpec, load_launch
from ..monitoring.assess import describe_change
from ..monitoring.replay import format_record
from ..monitoring.workflow import evaluation_joints
from ..nodes.probe import GraphProbe
from ..planning import load_cell, load_loop, save_loop
from ..sim.truth import load_sim_truth
from ..storage.history import History
from ..storage.model_file import model_from_dict
from .check import plan_demo_check, run_check_loop
from .report import write_report


def loop_middle(record: dict) -> float:
    """Return the simulated time (s) in the middle of an assessment's loop: what a static fit of
    a wearing arm estimates (to first order in the wear), so the time its truth is taken at."""
    return 0.5 * (record.get("first_stamp", record["stamp"]) + record["stamp"])


def truth_figures(stored, sim_time: float, truth_file=None, loops_ended: int = 0,
                  cell_file=None) -> dict:
    """Return the true TCP deviation over the assessment's evaluation joints and its worst joint
    at sim_time (loop_middle of the record) after loops_ended loops of the bridge's run, at the
    loop's joint temperatures
    (truth_file: the sim truth the bridge ran, default config/sim_truth.yaml; cell_file: its
    cell, default config/ur3_cell.yaml)."""
    cell = load_cell(cell_file or config_path("ur3_cell.yaml"))
    # the model holds at the loop's mean joint temperatures (its conditions), so the truth too
    truth = load_sim_truth(truth_file or config_path("sim_truth.yaml"), cell).model(
        cell.robot, sim_time, loops_ended, temperatures_of(stored.fit))
    q = evaluation_joints(stored.model)
    stats, _ = volume_figures(truth, q)          # the same figures as the assessment's
    return {"mean_m": stats["position_3d"]["mean"], "max_m": stats["position_3d"]["max"],
            "std_m": stats["position_3d"]["std"],
            "unaligned_mean_m": stats["aligned"]["unaligned_mean_3d_m"],
            "root_cause_joint": root_cause(truth, q)[0]["joint"], "sim_time_s": sim_time}


# Set by Ctrl-C (SIGINT) during a demo run. The KeyboardInterrupt the handler raises can be lost
# (raised inside a destructor, Python prints "Exception ignored" and goes on: seen when numpy
# closed a file); the graph's waits see this and stop.
STOP = threading.Event()
# Set while the graph runs: only then does Ctrl-C raise at once. Before (the set-up: planning
# the check loop, scipy's Cython code, which prints a KeyboardInterrupt raised inside it as
# "Exception ignored" with its traceback), it only sets STOP, and the run stops before the graph.
RAISE = threading.Event()


def _on_sigint(signum, frame):
    STOP.set()
    if RAISE.is_set():
        raise KeyboardInterrupt


class SimGraph(GraphProbe):
    """The simulated cells' graph as processes (the launcher's Graph) and a probe that listens to
    each cell: what the demos and `bench graph` run. A node of the graph that dies ends any wait
    with a RuntimeError that names it."""

    def __init__(self, specs, env: dict, log, cells=("",)):
        super().__init__(env, cells, check=self._check)
        self.specs, self.log_file = specs, log

    def _check(self) -> None:
        if STOP.is_set():        # Ctrl-C whose KeyboardInterrupt a destructor swallowed
            raise KeyboardInterrupt
        dead = self.graph.dead()
        if dead:
            raise RuntimeError(f"{dead.describe()}; see {self.log_file.name}")

    def __enter__(self):
        super().__enter__()
        self.graph = Graph(self.specs, self.env, out=self.log_file)
        try:
            self.graph.start()
        except BaseException:            # Ctrl-C while starting: no node left running
            self.graph.stop()
            super().__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc):
        self.graph.stop()
        super().__exit__(*exc)


def _one_loop(console, sim: SimGraph, loop, k: int, loops: int, started: float,
              timeout: float) -> None:
    """Start loop k (0-based) and wait for its assessment."""
    sim.start_loop()
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn(
            "{task.completed}/{task.total} poses"), TimeElapsedColumn(),
            console=console, transient=False) as progress:
        task = progress.add_task(f"running loop {k + 1} of {loops}", total=len(loop.poses))
        first = len(sim.windows)
        while len(sim.ended()) <= k:
            sim.spin_until(lambda: False, 0.5)
            progress.update(task, completed=len(sim.windows) - first)
            if time.monotonic() - started > timeout:
                raise RuntimeError("the loop did not finish in time")
        progress.update(task, completed=len(sim.windows) - first, description="assessing")
        aborted = next((e for e in sim.ended()[k:] if e["event"] == "aborted"), None)
        if aborted:
            raise RuntimeError(f"the loop was aborted: {aborted['reason']}")
        if not sim.spin_until(lambda: len(sim.records) > k, 300):
            raise RuntimeError("no assessment within 300 s; see the estimator's log")
        if "error" in sim.records[-1]:
            raise RuntimeError(sim.records[-1]["error"])


DASHBOARDS = ("opcua_server", "metrics_exporter", "foxglove_bridge")


def dashboard_overrides(folder: Path) -> dict:
    """Return the dashboards' parameters for a demo: free loopback ports, a demo user.

    The OPC UA user "demo" gets a random password, kept in folder/password (mode 0600) and
    never on a command line; certificate and key go to the same folder.
    """
    import secrets
    import socket

    from ..servers.opcua import add_user

    folder.mkdir(parents=True, exist_ok=True)
    password = secrets.token_urlsafe(12)
    fd = os.open(folder / "password", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as handle:
        handle.write(password + "\n")
    add_user(folder / "users.yaml", "demo", password)
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    return {"opcua_server": {"endpoint": f"opc.tcp://127.0.0.1:{port}/robot_phm/",
                             "users_file": str(folder / "users.yaml"),
                             "certificate": str(folder / "server_cert.der"),
                             "private_key": str(folder / "server_key.pem")},
            "metrics_exporter": {"port": 0}, "foxglove_bridge": {"port": 0}}


def sim_robot_id(robot) -> str:
    """Return the simulated arm's id in the history: `<robot name>-sim`."""
    return f"{robot.name}-sim"


def arm_overrides(loop, robot, truth_file=None) -> dict:
    """Return the node parameters that make the simulated graph the loop's arm `robot` (loop.cell:
    an absolute path): the bridge simulates it in its cell (with truth_file's hidden errors,
    default the bridge's), the estimator and compensator model it, all under its id."""
    cell_file = str(loop.cell)
    robot_id = sim_robot_id(robot)
    overrides = {"joint_state_bridge": {"robot": loop.robot, "cell_file": cell_file},
                 "health_estimator": {"robot": loop.robot, "robot_id": robot_id},
                 "loop_executor": {"hardware_id": robot_id}, "compensator": {"robot": loop.robot}}
    if truth_file is not None:
        overrides["joint_state_bridge"]["truth_file"] = str(truth_file)
    return overrides


def sim_specs(*, data: Path, loop_file, time_scale: float, start_time: float, home,
              min_poses: int, overrides: dict | None = None):
    """Return the node specs and environment of config/sim_cell_graph.yaml for a run."""
    specs, env = load_launch(config_path("sim_cell_graph.yaml"))
    params = {"joint_state_bridge": {"time_scale": time_scale, "start_time": float(start_time),
                                     "home": [float(v) for v in home]},
              "loop_executor": {"loop_file": str(loop_file)},
              "health_estimator": {"data_dir": str(data), "min_poses": min_poses}}
    for name, values in (overrides or {}).items():
        params.setdefault(name, {}).update(values)
    for spec in specs:
        spec.parameters.update(params.get(spec.name, {}))
    return specs, env


def served_means(sim, records: list[dict], wait: float = 15.0) -> dict:
    """Return, per record's robot id, the mean error the Prometheus exporter serves once it
    shows that record's (None: not served, or no exporter)."""
    import urllib.request

    from prometheus_client.parser import text_string_to_metric_families

    url = sim.endpoints.get("metrics_exporter")
    want = {r["robot_id"]: r["accuracy"]["position_3d"]["mean"] for r in records}
    found = dict.fromkeys(want)
    if not url:
        return found

    def scrape() -> bool:
        try:
            text = urllib.request.urlopen(url, timeout=2).read().decode()
        except OSError:
            return False
        for family in text_string_to_metric_families(text):
            for sample in family.samples:
                robot_id = sample.labels.get("robot_id")
                if (sample.name == "robot_phm_position_error_meters" and robot_id in want
                        and sample.labels.get("stat") == "mean"):
                    found[robot_id] = sample.value
        return all(v is not None and abs(v - want[k]) <= 1e-5 * abs(want[k])
                   for k, v in found.items())

    deadline = time.monotonic() + wait
    while time.monotonic() < deadline and not scrape():
        sim.spin_until(lambda: False, 0.5)
    return found


def keep_aside(path: Path) -> Path:
    """Rename a SQLite file (and its -wal, -shm if any) to NAME.N.SUFFIX, the first N free;
    return the new path."""
    n = 1
    while (aside := path.with_name(f"{path.stem}.{n}{path.suffix}")).exists():
        n += 1
    for extra in ("-wal", "-shm", ""):          # the main file last: never one without the rest
        part = path.with_name(path.name + extra)
        if part.exists():
            part.rename(aside.with_name(aside.name + extra))
    return aside


def demo_truth(loop, path: Path, change_per_loop_m: float, source=None) -> Path:
    """Write the sim truth with extra ageing between loops, so that from one loop of `loop` to the
    next joint 2 wears by change_per_loop_m of mean TCP error (over the loop's evaluation
    volume); return the file.

    The cell's wear (config/sim_truth.yaml, wear_per_1000h) is slow on purpose; a demo of a few
    loops shows the change and drift tests reacting only if the arm ages faster. It ages at the
    end of each loop (operating_hours.per_loop, applied by the bridge when it hears the loop's
    end), as a plant's arm does between assessments hours apart: wearing that much during a
    loop would be a change no static fit can follow (measured: chi2/dof 3.2-3.8 on the 64-pose
    loops when the wear ran during them, 1 at the truth otherwise).
    """
    from dataclasses import replace

    import yaml

    from ..model import layout_from_data

    source = Path(source or config_path("sim_truth.yaml"))
    cell = load_cell(loop.cell_path())
    sim = load_sim_truth(source, cell)
    q = evaluation_joints(sim.model(cell.robot).in_layout(layout_from_data(loop.joints, 2)))
    aged = replace(sim, start_hours=sim.start_hours + 1000.0).model(cell.robot)   # 1000 h later
    worn = align_deviation(sim.model(cell.robot).base_from_flange(q), aged.base_from_flange(q),
                           axis_frame=cell.robot.origins[0])
    per_1000h = float(np.linalg.norm(worn.position, axis=1).mean())
    if per_1000h <= 0:
        raise ValueError(f"{source}: no wear_per_1000h, so the arm cannot age between loops")
    doc = yaml.safe_load(source.read_text(encoding="utf-8"))
    doc["operating_hours"]["per_loop"] = float(1000.0 * change_per_loop_m / per_1000h)
    path.write_text(f"# written by robot-phm demo --loops: {source.name}, ageing between "
                    "loops\n"
                    + yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return path


def report_run(record: dict, history_file, report_dir, truth_file=None, loops_ended: int = 0,
               cell_file=None):
    """Write the report of a simulated cell's assessment `record`, stored in history_file: its
    model beside the history, the sim truth's figures over the same volume (after loops_ended
    loops of the bridge's run), the trend; return (truth, trend, report page)."""
    history = History(history_file, create=False)
    try:
        _, model_doc = history.record(record["assessment_id"])
        model_path = Path(history_file).parent / "model.json"
        model_path.write_text(json.dumps(model_doc))
        stored = model_from_dict(model_doc, str(model_path))
        truth = truth_figures(stored, loop_middle(record), truth_file, loops_ended, cell_file)
        trend = history.trend(record["robot_id"], threshold=0.5e-3)
        rows = history.rows(record["robot_id"])
        intervals = [history.record(r["id"])[0].get("accuracy", {}).get("position_3d", {}).get(
            "mean_interval") for r in rows if r["mean_error_m"] is not None]
        page = write_report(report_dir, record, stored, rows, trend, truth, intervals)
    finally:
        history.close()
    return truth, trend, page


def fewer_poses(record: dict) -> list[str]:
    """Say so when an assessment used fewer poses than its loop had windows, and why."""
    measurement = record.get("measurement") or {}
    windows, poses = measurement.get("windows"), record.get("poses")
    if windows is None or poses is None or poses >= windows:
        return []
    skipped = measurement.get("skipped") or []
    return [f"{record.get('loop_id')}: assessed on {poses} of {windows} poses; "
            f"{len(skipped)} windows unused: " + ("; ".join(skipped[:3]) or "see the log")
            + (" ..." if len(skipped) > 3 else "")]


def _interrupted(console, state: dict, loop, data: Path) -> dict:
    """Say what an interrupted run kept; return the run's summary (interrupted: True)."""
    records = [r for r in state["records"] if "assessment_id" in r]
    done = len(records) * len(loop.poses)
    console.print(f"stopped: {len(records)} loop(s) assessed and stored in "
                  f"{data / 'history.sqlite'}; the loop in progress had "
                  f"{max(0, state['windows'] - done)} of {len(loop.poses)} poses, kept in the "
                  f"estimator's journal ({data / 'journal'}); the next `robot-phm demo --loops "
                  "N` sets it aside and starts anew, a single-loop run continues the cell's life")
    return {"interrupted": True, "records": state["records"]}


def run(console: Console | None = None, *, out_dir="out", n_poses: int | None = None,
        time_scale: float = 2.0, timeout: float = 900.0,
        record_topics: list[str] | None = None, loop_file=None, loops: int = 1,
        wear_per_loop_m: float = 20e-6, sim_truth=None) -> dict:
    """Run the graph on the simulated cell for `loops` loops back to back; print and return the
    summary. With more than one loop the arm ages by wear_per_loop_m of mean TCP error after each
    loop (demo_truth; 0: at the cell's own slow wear), and each loop's change and drift tests are
    printed as they come.

    The arm and its cell are the loop's (default config/ur3_loop.yaml: the UR3 cell); sim_truth:
    the hidden truth the simulated arm runs with (default config/sim_truth.yaml).
    record_topics: record only these topics (default: every topic of the graph).
    """
    console = console or Console()
    started = time.monotonic()
    STOP.clear()
    RAISE.clear()
    signal.signal(signal.SIGINT, _on_sigint)
    out = Path(out_dir)
    data = out / "demo"
    data.mkdir(parents=True, exist_ok=True)
    loop = load_loop(loop_file or config_path("ur3_loop.yaml"))
    if n_poses:
        loop.poses = loop.poses[:n_poses]
    loop.cell = str(loop.cell_path().resolve())
    cell_file = loop.cell
    robot = load_cell(cell_file).robot
    robot_id = sim_robot_id(robot)
    loop_file = save_loop(loop, data / "loop.yaml")
    history = History(data / "history.sqlite")
    previous = history.rows(robot_id)
    history.close()
    # Each demo run continues the cell's simulated life, so repeated runs show wear; a run of
    # several loops starts the arm at its initial age and takes its first loop as the baseline,
    # so it begins a history of its own: an earlier one is kept beside it, never overwritten.
    start_time = (previous[-1]["stamp"] + 2.0e5) if previous and loops == 1 else 0.0
    if previous and loops > 1:
        kept = keep_aside(data / "history.sqlite")
        console.print(f"this run starts the arm anew: the earlier history is kept as {kept}")
    if loops > 1 and (data / "journal").is_dir() and any((data / "journal").iterdir()):
        # The estimator's journal belongs to the earlier simulated life (an interrupted run's
        # loop in progress, stamped on that run's clock): set aside, never mixed with this one.
        kept = keep_aside(data / "journal")
        console.print(f"the estimator's journal of the earlier run is kept as {kept}")
    truth_file = Path(sim_truth) if sim_truth else None
    if loops > 1 and wear_per_loop_m > 0:
        truth_file = demo_truth(loop, data / "sim_truth.yaml", wear_per_loop_m, truth_file)
    overrides = arm_overrides(loop, robot, truth_file)
    check_file = plan_demo_check(loop, cell_file, data / "check_loop.yaml")
    overrides.setdefault("loop_executor", {})["check_loop_file"] = str(check_file)
    overrides.update(dashboard_overrides(data / "opcua"))
    specs, env = sim_specs(data=data, loop_file=loop_file, time_scale=time_scale,
                           start_time=start_time, home=loop.poses[0].joints,
                           min_poses=min(20, len(loop.poses)), overrides=overrides)
    bag = out / "demo_run.mcap"
    if bag.exists():
        bag.unlink()
    specs.append(NodeSpec("bag_recorder", "bag_recorder", {
        "path": str(bag), "use_sim_time": True, "topics": record_topics or [""],
        "exclude": [topics.CLOCK]}))
    console.rule(f"[bold]robot_phm demo: the simulated {robot.name} cell, end to end")
    console.print(f"{len(loop.poses)} poses, simulation at {time_scale:g}x real time; node logs in "
                  f"{out / 'demo_nodes.log'}; recording {bag}")
    dashboards = [s.name for s in specs if s.executable in DASHBOARDS]
    if STOP.is_set():
        raise KeyboardInterrupt
    RAISE.set()
    with open(out / "demo_nodes.log", "w") as log, SimGraph(specs, env, log) as sim:
        sim.wait_ready(listeners=3)
        sim.spin_until(lambda: len(sim.endpoints) >= len(dashboards), 30)
        for name in dashboards:
            console.print(f"{name}: {sim.endpoints.get(name, 'not up yet (see the log)')}")
        if "opcua_server" in dashboards:
            console.print(f"  OPC UA login: user demo, password in {data / 'opcua' / 'password'}"
                          " (Basic256Sha256 Sign & Encrypt)")
            console.print(f"  a client application must be trusted first: robot-phm "
                          f"opcua-trust {data / 'opcua' / 'pki'} CERT (a refused client's "
                          f"certificate waits in {data / 'opcua' / 'pki' / 'rejected' / 'certs'})")
        try:
            baseline_set = False
            for k in range(loops):
                _one_loop(console, sim, loop, k, loops, time.monotonic(), timeout)
                record = sim.records[-1]
                for line in fewer_poses(record):
                    console.print(line, markup=False)
                if loops > 1:
                    if not baseline_set and "assessment_id" in record and not fewer_poses(record):
                        # The baseline is a whole loop: one on fewer poses has a narrower joint
                        # range, and no later loop could be compared with it.
                        baseline = History(data / "history.sqlite", create=False)
                        baseline.set_baseline(record["assessment_id"])
                        baseline.close()
                        baseline_set = True
                        wear = (f"ages by {wear_per_loop_m * 1e6:.0f} um of mean TCP error after "
                                "each loop" if truth_file else "wears at the cell's own rate")
                        console.print(f"baseline: assessment {record['assessment_id']} (loop "
                                      f"{k + 1} of this run); the arm now {wear}")
                    console.print(f"[bold]loop {k + 1} of {loops}[/bold] ({record['loop_id']}): "
                                  f"mean TCP error "
                                  f"{record['accuracy']['position_3d']['mean'] * 1e3:.3f} mm")
                    for line in describe_change(record.get("change")):
                        console.print(f"  {line}", markup=False)
            served = served_means(sim, sim.records[-1:])[sim.records[-1]["robot_id"]]
            if served is not None:
                console.print(f"Prometheus serves the assessment: robot_phm_position_error_"
                              f"meters{{stat=\"mean\"}} = {served * 1e3:.3f} mm")
            check = run_check_loop(console, sim, data, timeout)
        except KeyboardInterrupt:
            signal.signal(signal.SIGINT, signal.SIG_IGN)   # a second Ctrl-C orphans no node
            console.print("Ctrl-C: stopping the graph ...")
            interrupted = {"records": list(sim.records), "windows": len(sim.windows)}
        else:
            interrupted = None
    if interrupted is not None:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        return _interrupted(console, interrupted, loop, data)
    record = next(r for r in reversed(sim.records) if r.get("kind") != "check")
    truth, trend, page = report_run(record, data / "history.sqlite", out / "report", truth_file,
                                    loops_ended=loops - 1, cell_file=cell_file)
    for line in format_record(record):
        console.print(line)
    p = record["accuracy"]["position_3d"]
    console.print(f"[bold]against the simulation's truth[/bold] (both aligned the same way): "
                  f"mean {p['mean'] * 1e3:.3f} mm identified vs {truth['mean_m'] * 1e3:.3f} mm "
                  f"true, {covers(p, truth['mean_m'])}; std {p['std'] * 1e3:.3f} vs "
                  f"{truth['std_m'] * 1e3:.3f} mm, {covers(p, truth['std_m'], 'std')}; max "
                  f"{p['max'] * 1e3:.3f} vs {truth['max_m'] * 1e3:.3f} mm; root cause joint "
                  f"{record['root_cause'][0]['joint']} (truth: joint {truth['root_cause_joint']})")
    console.print(f"trend over {trend['assessments']} assessment(s) in {data / 'history.sqlite'}: "
                  f"mean error {trend['change_vs_baseline'] * 1e3:+.3f} mm vs baseline; remaining "
                  f"life to 0.5 mm: {trend['remaining_life']['message']}")
    published = len(sim.camera_in(record["loop_id"]))
    heard = [c[0] for c in sim.camera]
    if len(set(heard)) != len(heard):
        console.print(f"note: the probe heard {len(heard) - len(set(heard))} camera poses twice")
    console.print(f"camera frames in the loop: {published} published, "
                  f"{record['measurement']['frames_journaled']} kept by the estimator")
    console.print(f"report: {page}; bag: {bag}; took {time.monotonic() - started:.0f} s")
    return {"record": record, "records": list(sim.records), "truth": truth, "trend": trend,
            "bag": str(bag),
            "report": str(page), "seconds": time.monotonic() - started,
            "camera_frames_published": published, "events": sim.events,
            "endpoints": dict(sim.endpoints), "served_mean_m": served, "check": check}
