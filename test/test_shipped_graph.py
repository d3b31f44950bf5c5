"""The shipped launch file of the simulated cell, launched as is from a fresh checkout and
recorded, end to end: what `make demo` runs (the demo adds its own overrides to this file), to
its assessment, the report against the simulation's truth, and the replay of the recording."""

import json
import os
import signal
import subprocess
import sys
import urllib.request
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from mcap.reader import make_reader
from geometry_msgs.msg import PoseWithCovarianceStamped
from std_msgs.msg import String
from std_srvs.srv import Trigger

from robot_phm.demos.cell import report_run
from robot_phm.io import topics
from robot_phm.io.config_file import config_path
from robot_phm.io.messages import level_of, stamp_to_seconds
from robot_phm.kinematics import load_robot
from robot_phm.monitoring.replay import replay_bag
from robot_phm.nodes.common import CAMERA_POSES, LATCHED_LISTENER

ROBOT_PHM = str(Path(sys.executable).parent / "robot-phm")


def _stop(proc) -> str:
    """Stop the launcher as Ctrl-C does; return what it printed."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    return proc.stdout.read()


def test_the_shipped_sim_graph_runs_a_loop_to_its_assessment_from_a_fresh_checkout(ros, tmp_path):
    # The working folder has no out/ yet (no OPC UA users, certificates, history), as on a fresh
    # clone; the launch file is the shipped one, unchanged.
    proc = subprocess.Popen([ROBOT_PHM, "launch", str(config_path("sim_cell_graph.yaml")),
                             "--record", "bags"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    printed = ""
    try:
        probe = ros.node("shipped_graph_probe")
        records, statuses, events, camera = [], {}, [], set()
        probe.create_subscription(String, topics.ASSESSMENT,
                                  lambda m: records.append(json.loads(m.data)), 10)
        probe.create_subscription(String, topics.LOOP_STATUS,
                                  lambda m: events.append(json.loads(m.data)), LATCHED_LISTENER)
        # An independent count of what the camera published, to check that the estimator kept all.
        probe.create_subscription(PoseWithCovarianceStamped, topics.TARGET_POSE,
                                  lambda m: camera.add(stamp_to_seconds(m.header.stamp)),
                                  CAMERA_POSES)
        probe.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, lambda m: statuses.update(
            {s.name: s for s in m.status}), 50)

        def value(status, key):
            found = statuses.get(status)
            return next((kv.value for kv in found.values if kv.key == key), "") if found else ""

        # The loop's first events must reach the estimator and this probe, and the estimator
        # must hear the joints, before the loop starts (the camera sees the target only once
        # the arm has moved to the loop's first pose).
        def ready():
            joint_age = value("health_estimator: measurement", "joint_age_s")
            return (int(value("loop_executor: loop", "status listeners") or 0) >= 2
                    and int(value("loop_executor: loop", "window listeners") or 0) >= 1
                    and joint_age not in ("", "nan"))
        assert ros.spin_until(lambda: ready() or proc.poll() is not None, 120), statuses.keys()
        assert proc.poll() is None, _stop(proc)
        # The dashboard without users runs, refuses logins and says how to add one.
        assert ros.spin_until(lambda: "opcua_server: server" in statuses, 60), statuses.keys()
        server = statuses["opcua_server: server"]
        assert level_of(server) == 1, server.message
        assert "robot-phm opcua-user out/opcua/users.yaml NAME" in server.message
        client = probe.create_client(Trigger, "/loop_executor/run")
        assert ros.spin_until(client.service_is_ready, 30)
        # The executor hears the joint states on its own subscription, maybe later than the
        # estimator on a busy machine: ask again while it says it has none yet (bounded).
        for _ in range(60):
            future = client.call_async(Trigger.Request())
            assert ros.spin_until(future.done, 30), "no answer from /loop_executor/run"
            if future.result().success or "joint states" not in future.result().message:
                break
            ros.spin_until(lambda: False, 1.0)
        assert future.result().success, future.result()
        assert ros.spin_until(lambda: records or proc.poll() is not None, 900)
        assert proc.poll() is None and records, _stop(proc)
        record = records[0]
        assert "error" not in record, record
        assert record["poses"] == 64 and record["fit"]["status"] == "converged"
        assert record["root_cause"][0]["joint"] == 2                 # the sim truth's worn joint
        assert "assessment_id" in record                              # stored in out/history
        # Grafana's source serves it.
        text = urllib.request.urlopen("http://127.0.0.1:9464/metrics", timeout=10).read().decode()
        assert 'robot_phm_position_error_meters{robot_id="ur3-sim",stat="mean"}' in text
        # Windows wait for the camera (min_frames 6), so a busy machine loses no pose. Per
        # static window the estimator holds the frames the executor counted in it. Under load
        # DDS delivers the joint stream with gaps (up to 0.66 s; cause not found): a frame in a
        # gap while the arm still crept (> 1e-4 rad, e.g. settling at a window's start) cannot
        # be paired and is dropped with that reason. Every frame a window lacks must be such a
        # counted drop, and they stay rare; none goes missing silently.
        span = [e["stamp"] for e in events if e["loop_id"] == record["loop_id"]]
        published = sum(min(span) <= t <= max(span) for t in camera)
        measurement = record["measurement"]
        assert 0.9 * published <= measurement["frames_journaled"] <= published, (
            published, measurement["frames_journaled"])
        assert len(measurement["window_frames"]) == 64
        missing = 0
        for index, counted, journaled in measurement["window_frames"]:
            assert counted - 1 <= journaled <= counted, (index, counted, journaled)
            missing += counted - journaled
        moved = sum(int(v) for k, v in (
            (kv.key, kv.value) for kv in statuses["health_estimator: measurement"].values)
            if k.startswith("bad input") and "while the arm moved" in k)
        assert missing <= min(moved, 2), (missing, moved)
    finally:
        printed += _stop(proc)
    assert proc.returncode == 0, printed
    assert "exited" not in printed, printed                       # every node ran to the end
    # The report, against the simulation's truth over the same volume (the shipped truth file).
    truth, trend, page = report_run(record, tmp_path / "out" / "history.sqlite",
                                    tmp_path / "report")
    assert truth["root_cause_joint"] == 2 and trend["assessments"] == 1
    mean = record["accuracy"]["position_3d"]["mean"]
    assert 0.5 * truth["mean_m"] < mean < 2.0 * truth["mean_m"], (mean, truth)
    for name in ("assessment.json", "error_distribution.png", "joint_errors.png", "trend.png",
                 "index.html"):
        assert (page.parent / name).stat().st_size > 500, name
    assert "ISO 9283" in page.read_text()
    assert json.loads((page.parent / "assessment.json").read_text())["truth"][
        "root_cause_joint"] == 2
    # The recording holds the estimator's inputs and replays to the same assessment.
    (bag,) = (tmp_path / "bags").glob("*.mcap")
    with open(bag, "rb") as handle:
        recorded = {c.topic for c in make_reader(handle).get_summary().channels.values()}
    assert {topics.JOINT_STATES, topics.TARGET_POSE, topics.STATIC_WINDOW} <= recorded
    replayed, _ = replay_bag(bag, load_robot("ur3"), robot_id="ur3-sim")
    assert [r["loop_id"] for r in replayed] == [record["loop_id"]]
    assert replayed[0]["root_cause"][0]["joint"] == 2
    assert abs(replayed[0]["accuracy"]["position_3d"]["mean"] - mean) < 0.15 * mean
