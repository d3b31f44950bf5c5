"""A fleet on PostgreSQL, live: an estimator that keeps its assessment while the database is away,
and two simulated cells in one graph (namespaces) writing one history."""

import json

from diagnostic_msgs.msg import DiagnosticArray

from robot_phm.io import topics
from robot_phm.io.config_file import config_path
from robot_phm.io.messages import level_of
from robot_phm.monitoring.journal import LoopJournal
from robot_phm.monitoring.monitor import HealthMonitor
from robot_phm.planning import load_cell, load_loop
from robot_phm.sim.truth import load_sim_truth
from robot_phm.storage.history import History

from ros_helpers import NodeProcess
from test_monitoring import feed_loop


def test_an_estimator_keeps_its_assessment_while_the_database_is_away(ros, postgres, tmp_path):
    url = postgres.database("away")
    History(url).close()
    cell = load_cell(config_path("ur3_cell.yaml"))
    truth = load_sim_truth(config_path("sim_truth.yaml"), cell).model(cell.robot, 0.0)
    # A loop completed before a restart, in the journal: the node assesses it when it starts.
    monitor = HealthMonitor(cell.robot, journal=LoopJournal(tmp_path / "journal"))
    feed_loop(monitor, truth, load_loop(config_path("ur3_loop_short.yaml")), "R1")
    monitor.journal.close()
    probe = ros.node("fleet_probe")
    trend = {}

    def on_diagnostics(msg):
        for status in msg.status:
            if status.name == "health_estimator: trend":
                trend.update({kv.key: kv.value for kv in status.values})
                trend.update(message=status.message, level=level_of(status))
    probe.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diagnostics, 10)
    postgres.stop()
    node = None
    try:
        node = NodeProcess("health_estimator", {"data_dir": str(tmp_path), "history": url,
                                                "history_retry_s": 1.0, "min_poses": 20},
                           tmp_path)
        # (The node assesses the journal's loop as it starts, maybe before the probe hears it:
        # what it kept is read from its outbox.)
        outbox = tmp_path / "outbox"
        assert ros.spin_until(lambda: list(outbox.glob("*.json")), 120.0), node.tail()
        waiting = list(outbox.glob("*.json"))
        record = json.loads(waiting[0].read_text())["record"]
        assert len(waiting) == 1 and record["uid"] in waiting[0].name
        assert record["loop_id"] == "R1" and record["poses"] == 30
        assert ros.spin_until(lambda: trend.get("history_waiting") == "1", 15.0), trend
        assert "history: 1 assessment(s) waiting" in trend["message"] and trend["level"] >= 1
        postgres.start()
        assert ros.spin_until(lambda: trend.get("history_waiting") == "0", 30.0), node.tail()
        assert node.alive()
    finally:
        if node is not None:
            node.stop()
        if not postgres.running:
            postgres.start()
    rows = History(url, writable=False).rows()
    assert [r["loop_id"] for r in rows] == ["R1"] and rows[0]["baseline"]
    summary, _ = History(url, writable=False).record(rows[0]["id"])
    assert summary["uid"] == record["uid"]            # the same assessment, stored once
    assert not list((tmp_path / "outbox").glob("*.json"))


def test_two_cells_in_one_graph_write_one_history(postgres, tmp_path):
    """A UR3 cell and a 7-joint cell (the iiwa read from its URDF, simulated in PyBullet with
    its hidden errors) in one graph, each assessed live and stored in one history; each names
    the joint its truth wore. The fleet's live run is also the 7-joint arm's end to end."""
    from robot_phm.demos import fleet as fleet_demo

    result = fleet_demo.run(out_dir=tmp_path, timeout=600)
    records = result["records"]
    assert set(records) == {"cell_a", "cell_b"}
    assert {r["robot_id"] for r in records.values()} == {"ur3-cell-a", "kuka_iiwa14-cell-b"}
    for namespace, record in records.items():
        truth = result["truth"][namespace]
        assert record["poses"] == 30 and record["fit"]["status"] == "converged"
        mean = record["accuracy"]["position_3d"]["mean"]
        assert 0.5 * truth["mean_m"] < mean < 2.0 * truth["mean_m"], namespace
        assert "assessment_id" in record                       # stored, not queued
        # cell_a's truth wears joint 2, cell_b's (on top of small errors everywhere) joint 4.
        assert record["root_cause"][0]["joint"] == truth["root_cause_joint"], (
            namespace, record["root_cause"][:2])
    assert [result["truth"][ns]["root_cause_joint"] for ns in ("cell_a", "cell_b")] == [2, 4]
    assert len(records["cell_b"]["root_cause"]) == 7                    # all seven joints
    # One history, one line per robot, each robot's own assessment.
    fleet = {line["robot_id"]: line for line in result["fleet"]}
    assert set(fleet) == {"ur3-cell-a", "kuka_iiwa14-cell-b"}
    for namespace, record in records.items():
        line = fleet[record["robot_id"]]
        assert line["trend"]["assessments"] == 1 and line["latest"]["loop_id"] == record["loop_id"]
    # Diagnostics keep the cells apart by name; Prometheus by robot id.
    statuses = result["estimator_statuses"]
    assert "cell_a/health_estimator: trend" in statuses
    assert "cell_b/health_estimator: trend" in statuses
    assert not any(name.startswith("health_estimator") for name in statuses)
    for record in records.values():
        served = result["served_mean_m"][record["robot_id"]]
        assert abs(served - record["accuracy"]["position_3d"]["mean"]) < 1e-9
    assert set(result["endpoints"]) == {"opcua_server", "metrics_exporter"}


def test_an_estimator_refuses_a_password_in_its_history_url(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    script = str(Path(sys.executable).parent / "health_estimator")
    result = subprocess.run([script, "--ros-args", "-p", f"data_dir:={tmp_path}", "-p",
                             "history:=postgresql://cell_a:hunter2@127.0.0.1:5/phm"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert "cell_a:***@127.0.0.1:5/phm: a password in the URL" in result.stderr
    assert "hunter2" not in result.stderr + result.stdout and "Traceback" not in result.stderr
