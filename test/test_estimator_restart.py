"""A health estimator killed mid-loop and started again loses none of the frames it had taken."""

import json
import signal

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from robot_phm.io import topics
from robot_phm.io.config_file import config_path
from robot_phm.io.messages import joint_state, pose_with_covariance
from robot_phm.kinematics import UR_JOINT_NAMES
from robot_phm.nodes.common import CAMERA_POSES, LATCHED
from robot_phm.planning import load_cell, load_loop
from robot_phm.sim.truth import load_sim_truth

from ros_helpers import NodeProcess

COV = np.diag([4e-10] * 3 + [2.5e-9] * 3)


def test_killed_estimator_restarts_from_its_journal(ros, tmp_path):
    cell = load_cell(config_path("ur3_cell.yaml"))
    truth = load_sim_truth(config_path("sim_truth.yaml"), cell).model(cell.robot, 0.0)
    loop = load_loop(config_path("ur3_loop_short.yaml"))
    params = {"data_dir": str(tmp_path), "min_poses": 20}
    probe = ros.node("restart_probe")
    pubs = {"joints": probe.create_publisher(JointState, topics.JOINT_STATES, 200),
            "camera": probe.create_publisher(PoseWithCovarianceStamped, topics.TARGET_POSE,
                                             CAMERA_POSES),
            "window": probe.create_publisher(String, topics.STATIC_WINDOW, 100),
            "loop": probe.create_publisher(String, topics.LOOP_STATUS, LATCHED)}
    records = []
    probe.create_subscription(String, topics.ASSESSMENT,
                              lambda m: records.append(json.loads(m.data)), 10)
    journal = tmp_path / "journal" / "R1.jsonl"

    def frames_on_disk():
        if not journal.exists():
            return 0
        return sum('"kind": "frame"' in line for line in journal.read_text().splitlines())

    def connected():
        return all(p.get_subscription_count() > 0 for p in pubs.values())

    def send_window(i, t):
        pose = loop.poses[i]
        start = t
        for k in range(20):                       # 0.4 s of joints at 50 Hz, 4 camera frames
            t += 0.02
            pubs["joints"].publish(joint_state(t, UR_JOINT_NAMES, pose.joints, np.zeros(6)))
            if k % 5 == 3:
                ros.spin_until(lambda: False, 0.05)   # let the joints arrive before the frame
                before = frames_on_disk()
                pubs["camera"].publish(pose_with_covariance(
                    truth.camera_from_target(pose.joints[None])[0], COV, t - 0.01, "left"))
                assert ros.spin_until(lambda: frames_on_disk() > before, 5.0), f"frame at {t}"
        pubs["window"].publish(String(data=json.dumps({
            "loop_id": "R1", "pose_index": i, "start": start, "end": t,
            "joints": pose.joints.tolist()})))
        ros.spin_until(lambda: False, 0.05)
        return t + 0.5

    first = NodeProcess("health_estimator", params, tmp_path, "estimator1")
    second = None
    try:
        assert ros.spin_until(connected, 30.0), first.tail()
        pubs["loop"].publish(String(data=json.dumps({"event": "started", "loop_id": "R1",
                                                     "stamp": 0.0})))
        assert ros.spin_until(journal.exists, 10.0), first.tail()    # the start is journaled
        t = 0.5
        for i in range(15):
            t = send_window(i, t)
        # Killed once the last window is on disk too: a message the node never got cannot be
        # kept (under load the kill 0.05 s after it came first, and its 4 frames went unused).
        assert ros.spin_until(lambda: journal.read_text().count('"kind": "window"') == 15,
                              10.0), first.tail()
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
        pubs["loop"].publish(String(data=json.dumps({"event": "complete", "loop_id": "R1",
                                                     "stamp": t})))
        assert ros.spin_until(lambda: records, 60.0), second.tail()
    finally:
        for proc in (first, second):
            if proc is not None:
                proc.stop()
    record = records[-1]
    assert "error" not in record, record
    assert taken == 60
    assert record["measurement"]["frames"] == 4 * len(loop.poses)   # nothing lost to the kill
    assert record["poses"] == len(loop.poses)
