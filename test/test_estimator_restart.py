"""A health estimator killed mid-loop and started again loses none of the frames it had taken;
one stopped with Ctrl-C mid-loop, then started for a new run whose clock begins at 0 again,
assesses that run's loop whole and compares it with the baseline (issue 40)."""

import json
import signal

from std_msgs.msg import String

from robot_phm.io import topics
from robot_phm.io.config_file import config_path
from robot_phm.kinematics import UR_JOINT_NAMES
from robot_phm.planning import load_cell, load_loop
from robot_phm.sim.truth import load_sim_truth

from ros_helpers import LoopFeed, NodeProcess


def test_killed_estimator_restarts_from_its_journal(ros, tmp_path):
    cell = load_cell(config_path("ur3_cell.yaml"))
    truth = load_sim_truth(config_path("sim_truth.yaml"), cell).model(cell.robot, 0.0)
    loop = load_loop(config_path("ur3_loop_short.yaml"))
    params = {"data_dir": str(tmp_path), "min_poses": 20}
    probe = ros.node("restart_probe")
    feed = LoopFeed(ros, probe, UR_JOINT_NAMES)
    records = []
    probe.create_subscription(String, topics.ASSESSMENT,
                              lambda m: records.append(json.loads(m.data)), 10)
    journal = tmp_path / "journal" / "R1.jsonl"

    def frames_on_disk():
        if not journal.exists():
            return 0
        return sum('"kind": "frame"' in line for line in journal.read_text().splitlines())

    def send_window(i, t):
        pose = loop.poses[i]
        return feed.window("R1", i, pose.joints, truth.camera_from_target(pose.joints[None])[0],
                           t)

    first = NodeProcess("health_estimator", params, tmp_path, "estimator1")
    second = third = None
    try:
        assert ros.spin_until(feed.connected, 30.0), first.tail()
        feed.event("started", "R1", 0.0)
        assert ros.spin_until(journal.exists, 10.0), first.tail()    # the start is journaled
        t = 0.5
        for i in range(15):
            t = send_window(i, t)
        # Killed once the last window is on disk too: a message the node never got cannot be
        # kept (under load the kill 0.05 s after it came first, and its 4 frames went unused).
        assert ros.spin_until(lambda: journal.read_text().count('"kind": "window"') == 15
                              and frames_on_disk() == 60, 20.0), first.tail()
        taken = frames_on_disk()
        first.process.send_signal(signal.SIGKILL)
        first.process.wait(timeout=10)
        second = NodeProcess("health_estimator", params, tmp_path, "estimator2")
        # The dead node's subscriptions may still be counted: wait for the new one to be up.
        assert ros.spin_until(lambda: "ready:" in second.tail(), 30.0), second.tail()
        assert "1 loops in the journal" in second.tail()
        ros.spin_until(lambda: False, 3.0)
        for i in range(15, len(loop.poses)):
            t = send_window(i, t)
        feed.event("complete", "R1", t)
        assert ros.spin_until(lambda: records, 60.0), second.tail()
        record = records[-1]
        # Ctrl-C mid-loop (the run's clock at 1000 s), then a new run: its clock starts at 0.
        feed.event("started", "R2", 1000.0)
        t2 = 1000.5
        for i in range(10):
            pose = loop.poses[i]
            t2 = feed.window("R2", i, pose.joints,
                             truth.camera_from_target(pose.joints[None])[0], t2)
        assert ros.spin_until(lambda: (tmp_path / "journal" / "R2.jsonl").exists()
                              and (tmp_path / "journal" / "R2.jsonl").read_text().count(
                                  '"kind": "window"') == 10, 10.0), second.tail()
        second.stop()                                     # SIGINT, as Ctrl-C
        third = NodeProcess("health_estimator", params, tmp_path, "estimator3")
        assert ros.spin_until(lambda: "ready:" in third.tail(), 30.0), third.tail()
        ros.spin_until(lambda: False, 3.0)
        feed.event("started", "R3", 0.0)
        t3 = 0.5
        for i, pose in enumerate(loop.poses):
            t3 = feed.window("R3", i, pose.joints,
                             truth.camera_from_target(pose.joints[None])[0], t3)
        feed.event("complete", "R3", t3)
        assert ros.spin_until(lambda: any(r.get("loop_id") == "R3" for r in records), 60.0), \
            third.tail()
    finally:
        for proc in (first, second, third):
            if proc is not None:
                proc.stop()
    assert "error" not in record, record
    assert taken == 60
    assert record["measurement"]["frames"] == 4 * len(loop.poses)   # nothing lost to the kill
    assert record["poses"] == len(loop.poses)
    rerun = next(r for r in records if r.get("loop_id") == "R3")
    assert "error" not in rerun, rerun
    assert rerun["poses"] == len(loop.poses) and not rerun["measurement"]["skipped"]
    assert rerun["measurement"]["frames"] == 4 * len(loop.poses)
    assert rerun["change"]["vs_baseline"]["assessment_id"] == record["assessment_id"]
    assert rerun["change"]["notes"] == []
