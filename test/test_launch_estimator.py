"""The launcher (processes, prefixed logs, clean stops) and the estimator node's bad inputs."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from robot_phm.io import topics
from robot_phm.io.messages import joint_state, pose_with_covariance
from robot_phm.kinematics import UR_JOINT_NAMES
from robot_phm.nodes.common import CAMERA_POSES
from robot_phm.nodes.health_estimator import HealthEstimatorNode

ROBOT_PHM = str(Path(sys.executable).parent / "robot-phm")


def _launch_file(tmp_path, nodes: str) -> Path:
    path = tmp_path / "graph.yaml"
    path.write_text("format: robot_phm.launch\nversion: 1\nnodes:\n" + nodes)
    return path


def _lines_until(proc, needle: str, timeout: float) -> list[str]:
    lines, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if needle in line:
            return lines
    raise AssertionError(f"{needle!r} not seen in:\n{''.join(lines)}")


def _ignore_sigint():
    signal.signal(signal.SIGINT, signal.SIG_IGN)


# SIGINT as Ctrl-C in a terminal, but with SIGINT ignored as a background job inherits it;
# SIGTERM as a service manager stops it.
@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM])
def test_launch_prefixes_logs_and_stops_on_ctrl_c(ros, tmp_path, stop):
    config = _launch_file(tmp_path, "  - {name: joint_state_bridge, executable: joint_state_bridge,"
                                    " parameters: {time_scale: 1.0}}\n")
    # The parameter files go under tmp_path: every node's command line names it.
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    proc = subprocess.Popen([ROBOT_PHM, "launch", str(config), "--record",
                             str(tmp_path / "bags")], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True,
                            preexec_fn=_ignore_sigint, env=env)
    try:
        lines = _lines_until(proc, "ready: pybullet backend", 30.0)
        assert lines[-1].startswith("[joint_state_bridge] ")
        # The recorder has found the joint states, and records a second of them.
        probe = ros.node("recorder_probe")
        assert ros.spin_until(lambda: probe.count_subscribers(topics.JOINT_STATES) > 0, 30.0)
        ros.spin_until(lambda: False, 1.0)
        proc.send_signal(stop)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.terminate()                  # lets the launcher stop its nodes
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
    assert "stopping" in proc.stdout.read()
    assert not _processes_mentioning(str(tmp_path))          # its nodes are gone too
    # --record: the recorder stopped last, with a closed bag of the joint states.
    from robot_phm.io.bag import BagReport, read_messages

    report = BagReport()
    bag = next((tmp_path / "bags").glob("run_*.mcap"))
    assert sum(1 for _ in read_messages(bag, {topics.JOINT_STATES}, report)) > 0
    assert not report.salvaged


def test_launch_stops_everything_when_a_node_dies(tmp_path):
    config = _launch_file(tmp_path, (
        "  - {name: joint_state_bridge, executable: joint_state_bridge}\n"
        "  - {name: stereo_camera, executable: stereo_camera, parameters: {backend: usb}}\n"))
    result = subprocess.run([ROBOT_PHM, "launch", str(config)], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 1
    assert "node stereo_camera exited with status" in result.stderr
    assert "[stereo_camera]" in result.stdout and "'usb' is not one of" in result.stdout


def test_launch_file_errors_are_named(tmp_path):
    config = _launch_file(tmp_path, "  - {name: x, executable: rm}\n")
    result = subprocess.run([ROBOT_PHM, "launch", str(config)], capture_output=True, text=True)
    assert result.returncode == 2 and "executable: 'rm' is not one of" in result.stderr


def test_launch_file_namespaces_and_passwords_are_checked(tmp_path):
    from robot_phm.io.config_file import ConfigError
    from robot_phm.launch import load_launch

    two = _launch_file(tmp_path, "".join(
        f"  - {{name: health_estimator, executable: health_estimator, namespace: {ns}}}\n"
        for ns in ("/cell_a", "cell_b")))
    assert [s.label for s in load_launch(two)[0]] == ["cell_a/health_estimator",
                                                     "cell_b/health_estimator"]
    for nodes, error in (
            ("  - {name: a, executable: health_estimator, namespace: /cell-a}\n",
             "'/cell-a' is not a ROS namespace"),
            ("  - {name: a, executable: health_estimator, namespace: /c}\n" * 2,
             "node names must be unique within a namespace"),
            ("  - {name: a, executable: health_estimator, parameters: {history: "
             "'postgresql://cell:hunter2@db/phm'}}\n",
             "a.history: postgresql://cell:***@db/phm: a password in a URL")):
        with pytest.raises(ConfigError) as caught:
            load_launch(_launch_file(tmp_path, nodes))
        assert error in str(caught.value)
    result = subprocess.run([ROBOT_PHM, "launch", str(tmp_path / "graph.yaml")],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "hunter2" not in result.stderr + result.stdout


def test_estimator_node_survives_bad_input_and_says_so(ros, tmp_path):
    node = ros.add(HealthEstimatorNode(context=ros.context, parameter_overrides=[
        Parameter("data_dir", value=str(tmp_path)), Parameter("input_timeout_s", value=1.0)]))
    probe = ros.node("estimator_probe")
    statuses = {}

    def on_diag(msg):
        for s in msg.status:
            statuses[s.name] = (s.level, s.message, {kv.key: kv.value for kv in s.values})

    probe.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, 10)
    joints = probe.create_publisher(JointState, topics.JOINT_STATES, 10)
    camera = probe.create_publisher(PoseWithCovarianceStamped, topics.TARGET_POSE,
                                    CAMERA_POSES)
    windows = probe.create_publisher(String, topics.STATIC_WINDOW, 10)
    assert ros.spin_until(lambda: joints.get_subscription_count() > 0
                          and camera.get_subscription_count() > 0
                          and windows.get_subscription_count() > 0)
    q = np.array([0.1, -1.2, 1.3, -1.4, -1.5, 0.6])
    joints.publish(joint_state(1.0, ["elbow_joint", "mystery_joint"], q[:2], np.zeros(2)))
    joints.publish(joint_state(1.1, UR_JOINT_NAMES, q, np.zeros(6)))
    pose = np.eye(4)
    pose[:3, 3] = [0.1, 0.0, 1.0]
    bad = pose_with_covariance(pose, np.eye(6) * 1e-9, 1.05, "left")
    bad.pose.pose.orientation.w = float("nan")
    camera.publish(bad)
    windows.publish(String(data="not json"))
    key = "bad input joint states: joints missing: shoulder_pan_joint, shoulder_lift_joint, "\
          "wrist_1_joint, wrist_2_joint, wrist_3_joint; unknown: mystery_joint"

    def counted():
        values = statuses.get("health_estimator: measurement", (None, None, {}))[2]
        return (values.get(key) == "1" and values.get("bad input static window: not a JSON object")
                == "1" and values.get("bad input camera pose: pose has non-finite values") == "1")

    assert ros.spin_until(counted, 10.0), statuses.get("health_estimator: measurement")
    level, message, _ = statuses["health_estimator: measurement"]
    assert level in (b"\x01", b"\x03")        # WARN (bad inputs) or STALE (camera silent)
    assert statuses["health_estimator: positional accuracy"][0] == b"\x03"   # no estimate yet
    # The camera never delivered a valid frame: after the timeout the measurement is STALE.
    assert ros.spin_until(lambda: statuses["health_estimator: measurement"][0] == b"\x03", 5.0)
    assert "no camera" in statuses["health_estimator: measurement"][1]


def _processes_mentioning(text: str) -> list[int]:
    """Return the pids whose command line contains text."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if text in cmdline and int(entry.name) != os.getpid():
                found.append(int(entry.name))
    return found


_ORPHAN = """
import signal, subprocess, sys, time, os
from robot_phm.io.process import PARENT_ENV
child = subprocess.Popen([sys.executable, "-c", (
    "import signal, time\\n"
    "from robot_phm.io.process import die_with_parent\\n"
    "die_with_parent()\\n"
    "signal.signal(signal.SIGTERM, signal.SIG_IGN)\\n"   # a node that does not stop on SIGTERM
    "print('ready', flush=True)\\n"
    "time.sleep(120)\\n")], env={**os.environ, PARENT_ENV: str(os.getpid())},
    stdout=subprocess.PIPE, text=True)
assert child.stdout.readline().strip() == "ready"
print(child.pid, flush=True)
time.sleep(120)
"""


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/status").read_text().split("State:")[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def test_a_node_that_ignores_sigterm_still_ends_after_its_launcher(tmp_path):
    parent = subprocess.Popen([sys.executable, "-c", _ORPHAN], stdout=subprocess.PIPE, text=True,
                              start_new_session=True)
    child = None
    try:
        child = int(_lines_until(parent, "", 60.0)[-1])
        assert _running(child)
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        deadline = time.monotonic() + 15.0
        while _running(child) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _running(child), "the orphaned node ignored SIGTERM and is still running"
    finally:
        if child is not None and _running(child):
            os.kill(child, signal.SIGKILL)
        if parent.poll() is None:
            parent.kill()


def test_nodes_never_outlive_a_killed_launcher(tmp_path):
    config = _launch_file(tmp_path, (
        "  - {name: joint_state_bridge, executable: joint_state_bridge}\n"
        "  - {name: loop_executor, executable: loop_executor, parameters: {use_sim_time: true}}\n"))
    # The parameter files go under tmp_path: every node's command line names it.
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    proc = subprocess.Popen([ROBOT_PHM, "launch", str(config)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True, env=env)
    try:
        seen = "".join(_lines_until(proc, "ready:", 60.0))
        seen += "".join(_lines_until(proc, "ready:", 60.0))
        assert "[joint_state_bridge]" in seen and "[loop_executor]" in seen, seen
        nodes = [p for p in _processes_mentioning(str(tmp_path)) if p != proc.pid]
        assert len(nodes) == 2, nodes
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.monotonic() + 20.0
        while _processes_mentioning(str(tmp_path)) and time.monotonic() < deadline:
            time.sleep(0.2)
        left = _processes_mentioning(str(tmp_path))
        assert not left, f"nodes left running after the launcher was killed: {left}"
    finally:
        for pid in _processes_mentioning(str(tmp_path)):
            os.kill(pid, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def test_launch_parameters_are_checked_before_anything_starts(tmp_path):
    config = _launch_file(tmp_path, (
        "  - {name: joint_state_bridge, executable: joint_state_bridge,"
        " parameters: {time_scale: 5, home: [0, -1.57, 1.57, -1.57, -1.57, 0]}}\n"
        "  - {name: health_estimator, executable: health_estimator, namespace: cell_a,"
        " parameters: {order: two, min_pose: 5, use_sim_time: true}}\n"))
    result = subprocess.run([ROBOT_PHM, "launch", str(config)], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr and "[joint_state_bridge]" not in result.stdout
    assert ("node joint_state_bridge: parameter time_scale: 5 is an integer; ROS needs a float "
            "here (write 5.0)") in result.stderr
    assert "parameter home: item 0 is an integer" in result.stderr
    assert "node cell_a/health_estimator: parameter order: 'two' is not an integer" in result.stderr
    # A misspelt name is refused too (ROS would ignore it and the node run on its default),
    # with the nearest declared one, unless the rare deliberate case is asked for.
    assert ("node cell_a/health_estimator: unknown parameter 'min_pose' (did you mean "
            "min_poses?)") in result.stderr
    assert "--allow-unknown-parameters" in result.stderr
    from robot_phm.launch import load_launch

    config = _launch_file(tmp_path, "  - {name: health_estimator, executable: health_estimator,"
                                    " parameters: {min_pose: 5}}\n")
    alone = subprocess.run([ROBOT_PHM, "launch", str(config)], capture_output=True, text=True,
                           timeout=60)
    assert alone.returncode == 2 and "[health_estimator]" not in alone.stdout, alone.stderr
    specs, _ = load_launch(config, allow_unknown_parameters=True)
    assert specs[0].parameters == {"min_pose": 5}
    # ROS 2's QoS overrides are names rclpy declares for a topic: let through, values typed.
    from robot_phm.launch import NodeSpec
    from robot_phm.launch.check import check_parameters

    topic = "qos_overrides./stereo/left/image_raw.subscription"
    errors, unknown = check_parameters([NodeSpec("stereo_camera", "stereo_camera", {
        f"{topic}.reliability": "best_effort", f"{topic}.depth": "5"})])
    assert unknown == [] and errors == [f"node stereo_camera: parameter {topic}.depth: '5' is "
                                        "not an integer"]


def _busy_port():
    import socket

    holder = socket.socket()
    holder.bind(("127.0.0.1", 0))
    holder.listen()
    return holder


def test_an_optional_node_that_dies_does_not_stop_the_measurement(ros, tmp_path):
    holder = _busy_port()                       # the exporter's port is taken: it cannot start
    port = holder.getsockname()[1]
    config = _launch_file(tmp_path, (
        "  - {name: joint_state_bridge, executable: joint_state_bridge}\n"
        f"  - {{name: metrics_exporter, executable: metrics_exporter,"
        f" parameters: {{port: {port}}}}}\n"))
    proc = subprocess.Popen([ROBOT_PHM, "launch", str(config)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        lines = "".join(_lines_until(proc, "the measurement goes on", 60.0))
        assert "optional node metrics_exporter exited with status 2" in lines, lines
        assert "Address already in use" in lines.split("optional node metrics_exporter")[1]
        # The bridge still streams joint states after the exporter is gone.
        heard = []
        ros.node("joints_probe").create_subscription(JointState, topics.JOINT_STATES,
                                                     heard.append, 10)
        assert ros.spin_until(lambda: len(heard) > 10, 30.0)
        assert proc.poll() is None
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        holder.close()
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=30)


def test_a_node_marked_required_stops_the_graph_and_required_must_be_a_flag(tmp_path):
    from robot_phm.io.config_file import ConfigError
    from robot_phm.launch import load_launch

    holder = _busy_port()
    port = holder.getsockname()[1]
    config = _launch_file(tmp_path, (
        "  - {name: joint_state_bridge, executable: joint_state_bridge}\n"
        f"  - {{name: metrics_exporter, executable: metrics_exporter, required: true,"
        f" parameters: {{port: {port}}}}}\n"))
    try:
        result = subprocess.run([ROBOT_PHM, "launch", str(config)], capture_output=True,
                                text=True, timeout=90)
    finally:
        holder.close()
    assert result.returncode == 1
    assert "node metrics_exporter exited with status 2" in result.stderr
    assert "stopping the others" in result.stderr
    for bad, error in (("required: maybe", "required: expected true or false"),
                       ("requried: false", "unknown key(s) requried")):
        path = _launch_file(tmp_path, f"  - {{name: a, executable: metrics_exporter, {bad}}}\n")
        with pytest.raises(ConfigError, match=re.escape(error)):
            load_launch(path)


def test_graph_nodes_leave_the_default_qos_event_handlers_off_but_on_a_drivers_topics(ros):
    """Each default handler is rebuilt into the executor's wait set on every wake-up (a third
    of a core on a 125 Hz joint stream): our own topics go without, a driver's keep them."""
    from sensor_msgs.msg import JointState

    from robot_phm.nodes.common import JOINT_STREAM

    node = ros.node("qos_events_probe")
    assert node.create_subscription(JointState, "/joint_states", lambda m: None,
                                    JOINT_STREAM).event_handlers == []
    assert node.create_publisher(JointState, "/joint_states", JOINT_STREAM).event_handlers == []
    driver = node.create_subscription(JointState, "/ur/joint_states", lambda m: None, 10,
                                      external=True)
    assert len(driver.event_handlers) >= 1


def test_the_project_runs_blas_on_one_thread():
    import os
    import subprocess
    import sys

    code = ("import os; os.environ.pop('OPENBLAS_NUM_THREADS', None); import numpy; "
            "from threadpoolctl import threadpool_info; "
            "from robot_phm.io.process import single_blas_thread; single_blas_thread(); "
            "print(max(i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas'))")
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "1"
