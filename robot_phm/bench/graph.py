"""`robot-phm bench graph` and `bench soak`: the simulated graph under load, figures printed.

graph: one loop per setting (joint rate x camera rate) with one core kept busy by another
process; per loop the camera frames published (an independent probe), journaled and used by
the estimator, camera-to-journal latency percentiles, each node's CPU share and memory.
soak: many consecutive loops in the executor's periodic mode: memory per loop, one history
row per loop, the journal kept within its retention.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from ..demos.cell import SimGraph, sim_specs
from ..io.config_file import config_path
from ..monitoring.journal import LoopJournal
from ..planning import load_loop, save_loop

_TICK = 100.0           # clock ticks per second of /proc/<pid>/stat (USER_HZ on Linux)


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _TICK          # utime + stime


def _memory_mb(pid: int) -> tuple[float, float]:
    """Return (resident, peak resident) MB of a process."""
    values = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text()
                  .splitlines() if ":" in line)
    return (int(values["VmRSS"].split()[0]) / 1024, int(values["VmHWM"].split()[0]) / 1024)


class _Busy:
    """Keep one core busy with another process for the duration of a `with` block."""

    def __enter__(self):
        self.proc = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        return self

    def __exit__(self, *exc):
        self.proc.kill()
        self.proc.wait(timeout=10)


def _journal_frames(data: Path, loop_id: str) -> list[dict]:
    return [r for r in LoopJournal(data / "journal").read(loop_id) if r.get("kind") == "frame"]


def _run_loops(console, *, rate: float, frame_rate: float, poses: int, time_scale: float,
               loops: int, out: Path, period: float = 0.0) -> dict:
    """Run `loops` loops of the short loop's first `poses` poses; return the figures."""
    loop = load_loop(config_path("ur3_loop_short.yaml"))
    loop.poses = loop.poses[:poses]
    loop.cell = str(loop.cell_path().resolve())
    data = out / "data"
    data.mkdir(parents=True, exist_ok=True)
    loop_file = save_loop(loop, out / "loop.yaml")
    # Wall-clock staleness bound: a busy machine can hold the simulator up past the default.
    executor = {"stale_after_s": 2.0}
    if period:
        executor.update(period_s=period, min_listeners=2)
    specs, env = sim_specs(data=data, loop_file=loop_file, time_scale=time_scale, start_time=0.0,
                           home=loop.poses[0].joints, min_poses=min(20, poses), overrides={
                               "joint_state_bridge": {"rate": rate,
                                                      "truth_rate": 2.0 * frame_rate},
                               "stereo_camera": {"frame_rate": frame_rate},
                               "health_estimator": {"journal_keep_loops": 5},
                               "loop_executor": executor})
    figures = {"loops": [], "memory": []}
    with open(out / "nodes.log", "w") as log, SimGraph(specs, env, log) as sim:
        sim.wait_ready(listeners=2)
        pids = {name: proc.pid for name, proc in sim.graph.procs.items()}
        cpu0, wall0 = {n: _cpu_seconds(p) for n, p in pids.items()}, time.monotonic()
        for k in range(loops):
            if not period:
                sim.start_loop()
            if not sim.spin_until(lambda: len(sim.ended()) > k, 1800):
                raise RuntimeError(f"loop {k + 1} did not end within 30 min")
            ended = sim.ended()[k]
            loop_id = ended["loop_id"]
            if ended["event"] == "aborted":
                if not period:
                    raise RuntimeError(f"loop {k + 1} was aborted: {ended['reason']}")
                figures["loops"].append({"loop_id": loop_id, "published": 0, "journaled": 0,
                                         "used": 0, "poses": 0, "latency_s": [],
                                         "error": f"aborted: {ended['reason']}"})
                figures["memory"].append({n: _memory_mb(p)[0] for n, p in pids.items()})
                continue
            if not sim.spin_until(lambda: any(r.get("loop_id") == loop_id for r in sim.records),
                                  300):
                raise RuntimeError(f"no assessment of {loop_id} within 300 s")
            record = next(r for r in sim.records if r.get("loop_id") == loop_id)
            heard = dict(sim.camera_in(loop_id))          # stamp -> arrival at the probe
            journaled = _journal_frames(data, loop_id)
            latency = [f["journaled"] - heard[f["stamp"]] for f in journaled
                       if "journaled" in f and f["stamp"] in heard]
            measurement = record.get("measurement", {})
            figures["loops"].append({
                "loop_id": loop_id, "published": len(heard),
                "journaled": measurement.get("frames_journaled"),
                "used": measurement.get("frames"), "poses": record.get("poses"),
                "error": record.get("error", ""), "latency_s": latency})
            figures["memory"].append({n: _memory_mb(p)[0] for n, p in pids.items()})
        wall = time.monotonic() - wall0
        figures["cpu_share"] = {n: (_cpu_seconds(p) - cpu0[n]) / wall for n, p in pids.items()}
        figures["peak_mb"] = {n: _memory_mb(p)[1] for n, p in pids.items()}
        figures["wall_s"] = wall
    from ..storage.history import History

    history = History(data / "history.sqlite", create=False, writable=False)
    figures["history_rows"] = len(history.rows())
    history.close()
    figures["journals"] = len(list((data / "journal").glob("*.jsonl")))
    return figures


def _percentiles(values) -> str:
    if not values:
        return "-"
    values = np.maximum(values, 0.0)        # a probe that hears it a hair later: 0
    p50, p95, p99 = np.percentile(values * 1e3, [50, 95, 99])
    return f"{p50:.0f} / {p95:.0f} / {p99:.0f} / {max(values) * 1e3:.0f}"


def graph(console: Console | None = None, robot_name: str = "ur3", *, poses: int = 30,
          time_scale: float = 1.0, rates=(125.0, 500.0), frame_rates=(10.0, 30.0)) -> list:
    """One loop per (joint rate, camera rate) with one core kept busy; print the figures."""
    console = console or Console()
    if robot_name != "ur3":
        raise ValueError("bench graph runs the simulated UR3 cell only")
    results = []
    with tempfile.TemporaryDirectory(prefix="robot_phm_bench_graph_") as tmp, _Busy():
        for rate in rates:
            for frame_rate in frame_rates:
                out = Path(tmp) / f"{rate:g}_{frame_rate:g}"
                console.print(f"joints {rate:g} Hz, camera {frame_rate:g} Hz: {poses} poses at "
                              f"{time_scale:g}x, one core busy ...")
                results.append(((rate, frame_rate), _run_loops(
                    console, rate=rate, frame_rate=frame_rate, poses=poses,
                    time_scale=time_scale, loops=1, out=out)))
    table = Table(title=f"the simulated graph under load ({poses}-pose loop, {time_scale:g}x, one "
                        "core kept busy by another process)")
    for col in ("joints Hz", "camera Hz", "published", "journaled", "used", "poses",
                "latency ms p50/p95/p99/max"):
        table.add_column(col, justify="right")
    for (rate, frame_rate), fig in results:
        row = fig["loops"][0]
        table.add_row(f"{rate:g}", f"{frame_rate:g}", str(row["published"]), str(row["journaled"]),
                      str(row["used"]), str(row["poses"]), _percentiles(row["latency_s"]))
    console.print(table)
    nodes = Table(title="CPU share of one core / peak resident memory (MB), per node")
    nodes.add_column("joints Hz / camera Hz")
    names = list(results[0][1]["cpu_share"])
    for name in names:
        nodes.add_column(name, justify="right")
    for (rate, frame_rate), fig in results:
        nodes.add_row(f"{rate:g} / {frame_rate:g}", *(
            f"{fig['cpu_share'][n]:.0%} / {fig['peak_mb'][n]:.0f}" for n in names))
    console.print(nodes)
    console.print("published: camera poses the probe heard inside the loop; journaled: those the "
                  "estimator kept; used: inside the static windows. Latency: from the probe's "
                  "arrival to the estimator's journal (time.monotonic, both processes).")
    return results


def soak(console: Console | None = None, robot_name: str = "ur3", *, loops: int = 20,
         poses: int = 30, time_scale: float = 4.0) -> dict:
    """Consecutive loops in the executor's periodic mode; print memory per loop and totals."""
    console = console or Console()
    if robot_name != "ur3":
        raise ValueError("bench soak runs the simulated UR3 cell only")
    with tempfile.TemporaryDirectory(prefix="robot_phm_bench_soak_") as tmp:
        console.print(f"soak: {loops} loops of {poses} poses at {time_scale:g}x, periodic mode ...")
        fig = _run_loops(console, rate=125.0, frame_rate=10.0, poses=poses,
                         time_scale=time_scale, loops=loops, out=Path(tmp), period=1.0)
    table = Table(title=f"soak: resident memory (MB) after each of {loops} loops")
    names = list(fig["memory"][0])
    table.add_column("loop", justify="right")
    for col in ("published", "journaled", "poses", *names):
        table.add_column(col, justify="right")
    for k, (row, mem) in enumerate(zip(fig["loops"], fig["memory"])):
        table.add_row(str(k + 1), str(row["published"]), str(row["journaled"]), str(row["poses"]),
                      *(f"{mem[n]:.0f}" for n in names))
    console.print(table)
    first, last = fig["memory"][min(1, loops - 1)], fig["memory"][-1]
    growth = {n: last[n] - first[n] for n in names}
    console.print(f"growth from loop 2 to loop {loops} (MB): "
                  + ", ".join(f"{n} {g:+.0f}" for n, g in growth.items()))
    aborted = [r["error"] for r in fig["loops"] if r["error"].startswith("aborted")]
    if aborted:
        console.print(f"aborted loops (no assessment expected): {len(aborted)}: {aborted[0]}")
    console.print(f"history rows: {fig['history_rows']} for {loops - len(aborted)} completed "
                  f"loops; journals kept: "
                  f"{fig['journals']} (retention 5 assessed loops); {fig['wall_s']:.0f} s")
    lost = sum(r["published"] - (r["journaled"] or 0) for r in fig["loops"])
    console.print(f"camera poses published but not journaled over the soak: {lost}")
    fig["growth_mb"] = growth
    return fig
