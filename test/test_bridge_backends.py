"""Joint-state bridge backends: the real ur_rtde client against the controller emulator, the
relay beside the official UR driver, and refusals."""

import json
import subprocess
import sys

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from robot_phm.io import topics
from robot_phm.io.messages import joint_state, joint_trajectory, stamp_to_seconds
from robot_phm.kinematics import UR_JOINT_NAMES
from robot_phm.nodes.joint_state_bridge import JointStateBridge

HOME = np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])


class BridgeProbe:
    def __init__(self, ros):
        self.node = ros.node("bridge_probe")
        self.joints, self.states, self.conditions = [], [], []
        self.node.create_subscription(JointState, topics.JOINT_STATES, self.joints.append, 200)
        self.node.create_subscription(String, topics.ROBOT_STATE,
                                      lambda m: self.states.append(json.loads(m.data)), 10)
        self.node.create_subscription(String, topics.JOINT_CONDITIONS,
                                      lambda m: self.conditions.append(json.loads(m.data)), 10)
        self.command = self.node.create_publisher(JointTrajectory, topics.JOINT_COMMAND, 10)

    def q(self):
        return np.array(self.joints[-1].position)

    def send(self, ros, points, times):
        assert ros.spin_until(lambda: self.command.get_subscription_count() > 0)
        self.command.publish(joint_trajectory(UR_JOINT_NAMES, np.atleast_2d(points), times))


@pytest.fixture
def emulator():
    """The UR controller emulator (RTDE 30004, dashboard 29999, script 30003) in its own
    process: ur_rtde holds the GIL while it waits on the sockets."""
    proc = subprocess.Popen([sys.executable, "-m", "robot_phm.sim.rtde_server", "--seconds", "120",
                             "--protective-stop-after", "30"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    line = proc.stdout.readline()
    if "emulator on" not in line:
        proc.kill()
        pytest.fail(f"controller emulator did not start (ports 29999/30003/30004 in use?): {line}"
                    + proc.stdout.read())
    yield proc
    proc.terminate()
    try:
        out, _ = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    print(out)


def test_rtde_backend_streams_joints_and_moves_through_ur_rtde(ros, emulator):
    bridge = ros.add(JointStateBridge(context=ros.context, parameter_overrides=[
        Parameter("backend", value="rtde"), Parameter("robot_ip", value="127.0.0.1"),
        Parameter("rtde_frequency", value=125.0), Parameter("control", value=True),
        Parameter("joint_speed", value=1.5)]))
    probe = BridgeProbe(ros)
    assert ros.spin_until(lambda: len(probe.joints) > 150, 10.0)
    stamps = np.array([stamp_to_seconds(m.header.stamp) for m in probe.joints])
    assert np.all(np.diff(stamps) > 0)
    assert (len(stamps) - 1) / np.ptp(stamps) >= 100.0
    assert list(probe.joints[-1].name) == list(UR_JOINT_NAMES)
    assert np.allclose(probe.q(), HOME, atol=1e-3)
    target = HOME + np.array([0.3, 0.1, -0.1, 0.0, 0.2, -0.4])
    probe.send(ros, target, [0.0])                      # moveJ through RTDEControlInterface
    assert ros.spin_until(lambda: np.max(np.abs(probe.q() - target)) < 1e-3, 15.0), probe.q()
    probe.send(ros, HOME, [0.0])
    ros.spin_until(lambda: np.max(np.abs(probe.q() - target)) > 0.05, 5.0)
    probe.command.publish(joint_trajectory(UR_JOINT_NAMES, np.zeros((0, 6)), []))   # stopJ
    ros.spin_until(lambda: False, 1.0)
    stopped = probe.q()
    assert np.max(np.abs(stopped - HOME)) > 0.05 and np.max(np.abs(stopped - target)) > 0.05
    ros.spin_until(lambda: False, 0.5)
    assert np.allclose(probe.q(), stopped, atol=1e-3)    # it stays where it stopped
    assert bridge.counts["commands"] == 2 and bridge.counts["stops"] == 1
    state = probe.states[-1]
    assert state["connected"] and state["mode"] == "RUNNING" and not state["protective_stop"]
    # the controller's conditions through ur_rtde (getJointTemperatures, speed scaling,
    # payload), once a second of its clock
    assert ros.spin_until(lambda: len(probe.conditions) >= 2, 5.0)
    first, last = probe.conditions[0], probe.conditions[-1]
    assert len(last["joint_temperatures_c"]) == 6
    assert all(10.0 < t < 60.0 for t in last["joint_temperatures_c"])
    assert last["speed_scaling"] == 1.0 and last["payload_kg"] == 0.0
    assert last["stamp"] - first["stamp"] >= 0.99 * (len(probe.conditions) - 1)


def test_bridge_refuses_commands_outside_the_limits(ros):
    bridge = ros.add(JointStateBridge(context=ros.context, parameter_overrides=[
        Parameter("time_scale", value=2.0)]))
    probe = BridgeProbe(ros)
    assert ros.spin_until(lambda: len(probe.joints) > 10)
    probe.send(ros, HOME + [7.0, 0, 0, 0, 0, 0], [0.0])
    assert ros.spin_until(lambda: probe.states and probe.states[-1]["commands_refused"] == 1)
    assert "outside the ur3's joint limits" in probe.states[-1]["last_refusal"]
    assert not bridge.backend.sim.moving
    bad = joint_trajectory(["a", "b"], np.zeros((1, 2)), [0.0])
    probe.command.publish(bad)
    assert ros.spin_until(lambda: probe.states[-1]["commands_refused"] == 2)
    assert "joints missing: shoulder_pan_joint" in probe.states[-1]["last_refusal"]
    # the simulated arm reports its joints' temperatures, as a UR controller does
    assert ros.spin_until(lambda: probe.conditions, 5.0)
    assert np.allclose(probe.conditions[-1]["joint_temperatures_c"],
                       bridge.backend.sim.temperatures, atol=0.5)


def test_ros_backend_relays_the_ur_driver(ros):
    bridge = ros.add(JointStateBridge(context=ros.context, parameter_overrides=[
        Parameter("backend", value="ros"), Parameter("driver_prefix", value="ur_")]))
    driver = ros.node("fake_ur_driver")
    driver_pub = driver.create_publisher(JointState, "/ur/joint_states", qos_profile_sensor_data)
    forwarded = []
    driver.create_subscription(JointTrajectory, topics.UR_DRIVER_COMMAND, forwarded.append, 10)
    probe = BridgeProbe(ros)
    # The UR driver publishes in its own order (not kinematic) with its tf prefix.
    order = [2, 0, 1, 5, 3, 4]
    names = ["ur_" + UR_JOINT_NAMES[i] for i in order]
    q = np.array([0.1, -1.2, 1.3, -1.4, -1.5, 0.6])
    assert ros.spin_until(lambda: driver_pub.get_subscription_count() > 0)
    for k in range(5):
        driver_pub.publish(joint_state(10.0 + 0.008 * k, names, q[order], np.zeros(6)))
        ros.spin_until(lambda: len(probe.joints) > k, 2.0)
    assert ros.spin_until(lambda: len(probe.joints) == 5)
    assert np.allclose(probe.q(), q) and list(probe.joints[-1].name) == list(UR_JOINT_NAMES)
    probe.send(ros, q + 0.1, [2.0])
    assert ros.spin_until(lambda: forwarded, 5.0)
    assert forwarded[0].joint_names == ["ur_" + n for n in UR_JOINT_NAMES]
    assert np.allclose(forwarded[0].points[0].positions, q + 0.1)
    # the official driver publishes no joint temperatures: none relayed, and said so
    assert not probe.conditions
    values = {kv.key: kv.value for kv in next(iter(bridge._statuses())).values}
    assert values["joint_temperatures_c"].startswith("none: the UR driver publishes no joint")


def test_a_demo_truth_ages_the_simulated_arm_once_per_loop_end(ros, tmp_path):
    from robot_phm.demos.cell import demo_truth
    from robot_phm.io.config_file import config_path
    from robot_phm.nodes.common import LATCHED
    from robot_phm.planning import load_loop

    truth_file = demo_truth(load_loop(config_path("ur3_loop_short.yaml")),
                            tmp_path / "sim_truth.yaml", 20e-6)
    bridge = ros.add(JointStateBridge(context=ros.context, parameter_overrides=[
        Parameter("truth_file", value=str(truth_file))]))
    status = ros.node("executor_stand_in").create_publisher(String, topics.LOOP_STATUS, LATCHED)
    assert ros.spin_until(lambda: status.get_subscription_count() > 0)
    for data in ("not json", json.dumps({"event": "started", "loop_id": "loop-1"}),
                 json.dumps({"event": "complete", "loop_id": "loop-1"}),
                 json.dumps({"event": "complete", "loop_id": "loop-1"}),     # heard again
                 json.dumps(["complete"])):
        status.publish(String(data=data))
        ros.spin_until(lambda: False, 0.3)
    assert ros.spin_until(lambda: bridge.backend.sim.loops_ended == 1)
    assert ros.spin_until(lambda: bridge.counts.get("bad input loop status is not a JSON "
                                                    "object") == 1)
    assert bridge.counts["bad input loop status is not JSON"] == 1
    assert bridge.backend.sim.loops_ended == 1


def test_ros_backend_relays_joint_temperatures_a_driver_publishes(ros):
    """ur_modern_driver's way: one sensor_msgs/Temperature per joint, frame_id its link."""
    from sensor_msgs.msg import Temperature

    from robot_phm.io.messages import seconds_to_stamp
    from robot_phm.nodes.joint_state_bridge import UR_LINKS

    bridge = ros.add(JointStateBridge(context=ros.context, parameter_overrides=[
        Parameter("backend", value="ros"), Parameter("driver_temperature_topic",
                                                     value="/ur/joint_temperatures")]))
    driver = ros.node("fake_temperature_driver")
    pub = driver.create_publisher(Temperature, "/ur/joint_temperatures", qos_profile_sensor_data)
    probe = BridgeProbe(ros)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    temps = [25.0, 31.0, 29.5, 27.0, 26.0, 25.5]
    for k in range(50):                 # a driver publishes them all the time (best effort)
        for j, (link, t) in enumerate(zip(UR_LINKS, temps)):
            msg = Temperature(temperature=t)
            msg.header.frame_id = link
            msg.header.stamp = seconds_to_stamp(5.0 + 0.1 * k + 0.01 * j)
            pub.publish(msg)
        if ros.spin_until(lambda: probe.conditions, 0.1):
            break
    assert probe.conditions, (bridge.counts, bridge.driver_temperatures)
    assert probe.conditions[-1]["joint_temperatures_c"] == temps
