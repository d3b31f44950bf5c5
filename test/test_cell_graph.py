"""The robot side of the graph as separate processes: simulated bridge + loop executor."""

import json

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from robot_phm.io import topics
from robot_phm.io.config_file import config_path
from robot_phm.io.messages import stamp_to_seconds
from robot_phm.planning import load_loop, save_loop

from ros_helpers import NodeProcess


@pytest.fixture
def short_loop(tmp_path):
    loop = load_loop(config_path("ur3_loop.yaml"))
    loop.poses = loop.poses[:5]
    for pose in loop.poses:
        pose.dwell = 0.5
    loop.cell = str(loop.cell_path().resolve())
    return loop, save_loop(loop, tmp_path / "short_loop.yaml")


class GraphProbe:
    def __init__(self, ros):
        self.node = ros.node("graph_probe")
        self.joints, self.windows, self.events = [], [], []
        self.node.create_subscription(JointState, topics.JOINT_STATES, self._on_joints, 1000)
        self.node.create_subscription(String, topics.STATIC_WINDOW,
                                      lambda m: self.windows.append(json.loads(m.data)), 100)
        self.node.create_subscription(String, topics.LOOP_STATUS,
                                      lambda m: self.events.append(json.loads(m.data)), 100)

    def _on_joints(self, msg):
        self.joints.append((stamp_to_seconds(msg.header.stamp), np.array(msg.position)))

    def call(self, ros, service: str, timeout: float = 20.0):
        client = self.node.create_client(Trigger, service)
        assert ros.spin_until(client.service_is_ready, timeout), f"{service} not available"
        deadline_result = None
        for _ in range(int(timeout / 0.5)):
            future = client.call_async(Trigger.Request())
            assert ros.spin_until(future.done, 5.0)
            deadline_result = future.result()
            if deadline_result.success or "joint states" not in deadline_result.message:
                return deadline_result
            ros.spin_until(lambda: False, 0.5)
        return deadline_result

    def event(self, kind):
        return next((e for e in self.events if e["event"] == kind), None)


def _bridge(tmp_path, home, name="bridge", **extra):
    return NodeProcess("joint_state_bridge", {"backend": "pybullet", "time_scale": 2.0,
                                              "home": list(home), **extra}, tmp_path, name)


def _executor(tmp_path, loop_file, **extra):
    # No camera runs in these tests: windows close after their dwell.
    return NodeProcess("loop_executor", {"loop_file": str(loop_file), "use_sim_time": True,
                                         "min_frames": 0, **extra}, tmp_path, "executor")


def test_bridge_and_executor_run_a_short_loop(ros, tmp_path, short_loop):
    loop, loop_file = short_loop
    procs = [_bridge(tmp_path, loop.poses[0].joints), _executor(tmp_path, loop_file)]
    try:
        probe = GraphProbe(ros)
        # The first window can close within a second: hear the joint states before it starts.
        assert ros.spin_until(lambda: probe.joints, 30.0), procs[0].tail()
        result = probe.call(ros, "/loop_executor/run")
        assert result.success, result.message + procs[1].tail()
        assert ros.spin_until(lambda: probe.event("complete") or probe.event("aborted"), 60.0), \
            procs[1].tail()
        assert probe.event("complete"), probe.events
        assert [w["pose_index"] for w in probe.windows] == list(range(len(loop.poses)))
        # A busy test process lags behind 250 joint states a second: drain the backlog first.
        end = probe.windows[-1]["end"]
        assert ros.spin_until(lambda: probe.joints and probe.joints[-1][0] >= end, 60.0)
        stamps = np.array([s for s, _ in probe.joints])
        positions = np.array([q for _, q in probe.joints])
        assert np.all(np.diff(stamps) > 0), "joint state stamps must increase"
        # Sample spacing from the stamps (robust to a message lost by a busy test process).
        assert np.median(np.diff(stamps)) <= 0.01 + 1e-9, "joint states below 100 Hz"
        assert (len(stamps) - 1) / np.ptp(stamps) >= 90.0
        for window, pose in zip(probe.windows, loop.poses):
            inside = (stamps >= window["start"]) & (stamps <= window["end"])
            assert inside.sum() >= 10, (window, stamps[0], stamps[-1], len(probe.windows))
            assert np.max(np.abs(positions[inside] - pose.joints)) < 2e-3
            assert window["end"] - window["start"] >= pose.dwell - 1e-6
    finally:
        for proc in procs:
            proc.stop()


def test_executor_aborts_when_the_bridge_dies_and_resumes(ros, tmp_path, short_loop):
    loop, loop_file = short_loop
    bridge = _bridge(tmp_path, loop.poses[0].joints)
    executor = _executor(tmp_path, loop_file)
    second = None
    try:
        probe = GraphProbe(ros)
        assert probe.call(ros, "/loop_executor/run").success
        assert ros.spin_until(lambda: len(probe.windows) >= 2 and probe.joints, 60.0), (
            f"{len(probe.windows)} windows, {len(probe.joints)} joint states\n" + executor.tail()
            + bridge.tail())
        bridge.kill()
        assert ros.spin_until(lambda: probe.event("aborted"), 20.0), executor.tail()
        aborted = probe.event("aborted")
        assert "joint states stale" in aborted["reason"]
        resume_from = aborted["resume_from"]
        assert 2 <= resume_from < len(loop.poses)
        last_stamp, last_q = probe.joints[-1]
        second = _bridge(tmp_path, last_q, name="bridge2", start_time=last_stamp + 0.5)
        assert executor.alive(), executor.tail()
        result = probe.call(ros, "/loop_executor/resume")
        assert result.success, result.message
        assert ros.spin_until(lambda: probe.event("complete"), 60.0), executor.tail()
        indices = [w["pose_index"] for w in probe.windows]
        assert indices[-(len(loop.poses) - resume_from):] == list(range(resume_from,
                                                                         len(loop.poses)))
    finally:
        for proc in (bridge, executor, second):
            if proc is not None:
                proc.stop()


def test_periodic_runs_and_resume_from_a_chosen_pose(ros, short_loop):
    from rclpy.parameter import Parameter

    from robot_phm.nodes.joint_state_bridge import JointStateBridge
    from robot_phm.nodes.loop_executor import LoopExecutorNode

    loop, loop_file = short_loop
    ros.add(JointStateBridge(context=ros.context, parameter_overrides=[
        Parameter("time_scale", value=8.0), Parameter("home", value=list(loop.poses[0].joints))]))
    executor = ros.add(LoopExecutorNode(context=ros.context, parameter_overrides=[
        Parameter("loop_file", value=str(loop_file)), Parameter("use_sim_time", value=True),
        Parameter("period_s", value=1.0), Parameter("min_frames", value=0)]))
    probe = GraphProbe(ros)
    done = lambda n: sum(e["event"] == "complete" for e in probe.events) >= n  # noqa: E731
    assert ros.spin_until(lambda: done(2), 60.0), probe.events
    assert executor.runs >= 2
    executor.period = 0.0
    executor.set_parameters([Parameter("resume_from", value=3)])
    # A periodic run may still be going; on a busy machine it may also end aborted (joint states
    # stale for half a second in this one process): either way it ends, and then the resume.
    assert ros.spin_until(lambda: executor.runner.state in ("done", "aborted"), 20.0)
    result = probe.call(ros, "/loop_executor/resume")
    assert result.success, result.message
    loop_id = result.message.split(":")[0]
    # The probe hears windows and events on two topics, in no fixed order: go by loop id.
    assert ros.spin_until(lambda: any(e["event"] == "complete" and e["loop_id"] == loop_id
                                      for e in probe.events)
                          and sum(w["loop_id"] == loop_id for w in probe.windows) >= 2, 30.0), (
        loop_id, probe.events)
    assert [w["pose_index"] for w in probe.windows if w["loop_id"] == loop_id] == [3, 4]


def test_a_periodic_loop_waits_for_the_warm_up(ros, short_loop, tmp_path):
    """wait_for_warm_up: while the controller's joint temperatures rise faster than the limit
    the periodic loop waits, and says so; once they settle it runs."""
    import yaml
    from rclpy.parameter import Parameter

    from robot_phm.nodes.joint_state_bridge import JointStateBridge
    from robot_phm.nodes.loop_executor import LoopExecutorNode

    loop, loop_file = short_loop
    truth = yaml.safe_load(config_path("sim_truth.yaml").read_text())
    truth.pop("thermal")                     # the temperatures here are the probe's
    (tmp_path / "truth.yaml").write_text(yaml.safe_dump(truth))
    executor = ros.add(LoopExecutorNode(context=ros.context, parameter_overrides=[
        Parameter("loop_file", value=str(loop_file)), Parameter("use_sim_time", value=True),
        Parameter("period_s", value=1.0), Parameter("min_frames", value=0),
        Parameter("wait_for_warm_up", value=True)]))
    probe = GraphProbe(ros)
    conditions = probe.node.create_publisher(String, topics.JOINT_CONDITIONS, 100)
    assert ros.spin_until(lambda: conditions.get_subscription_count() > 0, 10.0)
    share = np.array([0.5, 1.0, 0.8, 0.6, 0.4, 0.4])      # joint 2 warms fastest

    def feed(start, seconds, step=10):
        """Joint temperatures rising at 12 K/h (joint 2) for 15 min, then steady."""
        for t in range(start, start + seconds, step):
            temps = 25.0 + share * 12.0 * min(t, 900) / 3600.0
            conditions.publish(String(data=json.dumps({"stamp": float(t),
                                                       "joint_temperatures_c": temps.tolist()})))
            ros.spin_until(lambda: False, 0.005)

    feed(0, 900)                             # warming at 12 K/h: not comparable
    assert ros.spin_until(lambda: executor.warm_up.advice()["comparable"] is False, 10.0)
    ros.add(JointStateBridge(context=ros.context, parameter_overrides=[   # the arm is there
        Parameter("time_scale", value=8.0), Parameter("home", value=list(loop.poses[0].joints)),
        Parameter("truth_file", value=str(tmp_path / "truth.yaml"))]))
    assert ros.spin_until(lambda: "waiting for the warm-up" in executor.hold, 20.0), (
        executor.hold, executor.warm_up.advice())
    assert "still warming: joint 2 at +12.0 K/h" in executor.hold
    ros.spin_until(lambda: False, 2.0)
    assert not probe.event("started") and executor.runs == 0
    values = {kv.key: kv.value for kv in next(iter(executor._statuses())).values}
    assert values["waiting"].startswith("waiting for the warm-up")
    feed(900, 1200)                          # settled: the loop runs
    assert ros.spin_until(lambda: probe.event("started") is not None, 30.0), executor.hold
    assert executor.hold == ""
