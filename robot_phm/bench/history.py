"""`robot-phm bench history`: the history's figures on SQLite and PostgreSQL.

- Sustained writes: 8 writer processes, each adding assessments to one history as fast as it
  can (one transaction each), started together; assessments per second over the whole run.
- Queries over a full history (10,000 assessments of 20 robots by default): the fleet query
  (one line per robot, as `robot-phm history` shows it) and one robot's trend.

Every row is a real assessment: the record and model of bags/sample_run.mcap replayed through
the estimator (about 15 kB of record and 280 kB of model JSON, mostly the covariance), with its
robot, loop, time and figures changed. PostgreSQL runs on a throw-away local server
(storage/local_postgres.py), on the same disk as the SQLite file.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from ..storage.history import History

WRITERS = 8


def sample_assessment() -> tuple[dict, dict]:
    """Return (record, model) of the sample bag's assessment, as the estimator stores it."""
    from ..io.config_file import sample_bag
    from ..kinematics import load_robot
    from ..monitoring.replay import replay_bag

    with tempfile.TemporaryDirectory() as folder:
        history = History(Path(folder) / "h.sqlite")
        bag = sample_bag()
        records, _ = replay_bag(bag, load_robot("ur3"), history=history)
        record, model = history.record(records[0]["assessment_id"])
        history.close()
    record.pop("uid", None)
    return record, model


def _variant(record: dict, robot_id: str, i: int, rng) -> dict:
    """Return the record as robot_id's i-th assessment (an hour apart, a slowly growing error)."""
    out = json.loads(json.dumps(record))
    out.update(robot_id=robot_id, loop_id=f"{robot_id}-{i:05d}", time=1.7e9 + 3600.0 * i)
    out.pop("uid", None)
    out["accuracy"]["position_3d"]["mean"] = 1.0e-4 + 2e-8 * i + float(rng.normal(0, 2e-6))
    return out


def _writer(location: str, k: int, count: int, record: dict, model: dict, start: float,
            passfile: str | None, queue) -> None:
    if passfile:
        os.environ["PGPASSFILE"] = passfile
    history = History(location)
    rng = np.random.default_rng(k)
    items = [_variant(record, f"writer{k}", i, rng) for i in range(count)]
    while time.time() < start:
        time.sleep(0.001)
    t0 = time.time()
    for item in items:
        history.add(item, model)
    queue.put((k, t0, time.time()))
    history.close()


def sustained_writes(location: str, record: dict, model: dict, count: int,
                     passfile: str | None = None) -> dict:
    """Return the figures of WRITERS processes adding `count` assessments each at once."""
    History(location).close()                     # the schema exists before the race
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    start = time.time() + 3.0
    procs = [ctx.Process(target=_writer, args=(location, k, count, record, model, start,
                                               passfile, queue)) for k in range(WRITERS)]
    for proc in procs:
        proc.start()
    try:
        spans = [queue.get(timeout=1800) for _ in procs]
    finally:
        for proc in procs:
            proc.join(timeout=60)
            if proc.is_alive():
                proc.kill()
    first, last = min(s[1] for s in spans), max(s[2] for s in spans)
    stored = len(History(location, writable=False).rows())
    return {"assessments": WRITERS * count, "stored": stored, "seconds": last - first,
            "per_second": WRITERS * count / (last - first)}


def fill(history: History, record: dict, model: dict, robots: int, total: int) -> None:
    """Add `total` assessments of `robots` robots, round robin, one transaction each."""
    rng = np.random.default_rng(0)
    for i in range(total):
        robot = i % robots
        history.add(_variant(record, f"arm{robot:02d}", i // robots, rng), model)


def query_times(history: History, repeats: int = 5) -> dict:
    """Return the best of `repeats` times (s) of the fleet query and of one robot's trend."""
    out = {}
    for name, call in (("fleet", lambda: history.fleet(threshold=0.5e-3)),
                       ("trend", lambda: history.trend("arm07", threshold=0.5e-3))):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            call()
            times.append(time.perf_counter() - t0)
        out[name] = min(times)
    return out


def history(*, count: int = 50, total: int = 10_000, robots: int = 20,
            console: Console | None = None) -> dict:
    """Print and return the write rate (WRITERS writers x count) and the query times over
    `total` stored assessments of `robots` robots, on SQLite and on PostgreSQL."""
    from ..storage.local_postgres import LocalPostgres

    console = console or Console(width=max(Console().width, 120))
    record, model = sample_assessment()
    size = len(json.dumps(record)) + len(json.dumps(model))
    console.print(f"one assessment: {len(json.dumps(record)) / 1e3:.0f} kB record + "
                  f"{len(json.dumps(model)) / 1e3:.0f} kB model JSON")
    results = {}
    with tempfile.TemporaryDirectory(prefix="robot_phm_bench_") as folder, \
            LocalPostgres() as pg:
        os.environ["PGPASSFILE"] = str(pg.passfile)
        backends = {"SQLite": (str(Path(folder) / "writes.sqlite"),
                               str(Path(folder) / "full.sqlite")),
                    "PostgreSQL": (pg.database("writes"), pg.database("full"))}
        for name, (writes, full) in backends.items():
            console.print(f"{name}: {WRITERS} writers x {count} assessments ...")
            w = sustained_writes(writes, record, model, count, str(pg.passfile))
            console.print(f"{name}: filling {total} assessments of {robots} robots ...")
            h = History(full)
            t0 = time.perf_counter()
            fill(h, record, model, robots, total)
            fill_s = time.perf_counter() - t0
            q = query_times(h)
            h.close()
            results[name] = {**w, "fill_per_second": total / fill_s, **{f"{k}_s": v
                                                                         for k, v in q.items()}}
    table = Table(title=f"history: {WRITERS} writers x {count}; queries over {total} "
                        f"assessments of {robots} robots ({size / 1e3:.0f} kB each)")
    for col in ("backend", "writes/s (8 writers)", "stored", "fill writes/s (1 writer)",
                "fleet query", "one robot's trend"):
        table.add_column(col)
    for name, r in results.items():
        table.add_row(name, f"{r['per_second']:.1f}", f"{r['stored']} of {r['assessments']}",
                      f"{r['fill_per_second']:.1f}", f"{r['fleet_s'] * 1e3:.0f} ms",
                      f"{r['trend_s'] * 1e3:.0f} ms")
    console.print(table)
    console.print("fleet query: every robot's latest row, baseline and trend (remaining life "
                  f"over up to 200 assessments since its baseline); trend: one robot of {robots}")
    return results
