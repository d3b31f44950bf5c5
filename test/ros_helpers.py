"""Per-test rclpy context, executor and bounded spinning (no launch_testing on PyPI)."""

from __future__ import annotations

import time

import numpy as np

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor


class RosHarness:
    def __init__(self):
        self.context = Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes = []

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def node(self, name: str):
        from robot_phm.nodes.common import GraphNode

        return self.add(GraphNode(name, context=self.context))

    def spin_until(self, predicate, timeout: float = 10.0, step: float = 0.05) -> bool:
        """Spin until predicate() is true or timeout (s) passes; return whether it became true."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=step)
        return bool(predicate())

    def close(self) -> None:
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()
        rclpy.shutdown(context=self.context)


class NodeProcess:
    """A node started as its own process (console script in the venv), always stopped at the end.

    Output goes to a log file, shown by `tail()` when a test needs to say what went wrong.
    """

    def __init__(self, script: str, params: dict, log_dir, name: str | None = None,
                 env: dict | None = None):
        import os
        import subprocess
        import sys
        from pathlib import Path

        self.name = name or script
        self.log_path = Path(log_dir) / f"{self.name}.log"
        args = [str(Path(sys.executable).parent / script), "--ros-args"]
        for key, value in params.items():
            text = ("true" if value else "false") if isinstance(value, bool) else (
                "[" + ", ".join(repr(float(v)) for v in value) + "]" if isinstance(value, (list, tuple))
                else str(value))
            args += ["-p", f"{key}:={text}"]
        self.log = open(self.log_path, "w")
        # The node dies with this test process, however it ends (see robot_phm.io.process).
        env = {**os.environ, **(env or {}), "ROBOT_PHM_PARENT_PID": str(os.getpid())}
        self.process = subprocess.Popen(args, stdout=self.log, stderr=subprocess.STDOUT,
                                        env=env, start_new_session=True)

    def alive(self) -> bool:
        return self.process.poll() is None

    def kill(self) -> None:
        import signal

        if self.alive():
            self.process.send_signal(signal.SIGKILL)
        self.process.wait(timeout=10)

    def stop(self, timeout: float = 10.0) -> None:
        import signal
        import subprocess

        if self.alive():
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5)
        self.log.close()

    def tail(self, lines: int = 30) -> str:
        if not self.log.closed:
            self.log.flush()
        return "\n".join(self.log_path.read_text().splitlines()[-lines:])


class LoopFeed:
    """What a cell publishes to the estimator, sent by a test: joint states, camera poses,
    static windows and loop events on the default topics (rig and truth chosen by the test)."""

    COV = np.diag([4e-10] * 3 + [2.5e-9] * 3)

    def __init__(self, ros, node, joint_names):
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        from robot_phm.io import topics
        from robot_phm.nodes.common import CAMERA_POSES, LATCHED

        self.ros, self.joint_names = ros, list(joint_names)
        self.pubs = {"joints": node.create_publisher(JointState, topics.JOINT_STATES, 200),
                     "camera": node.create_publisher(PoseWithCovarianceStamped,
                                                     topics.TARGET_POSE, CAMERA_POSES),
                     "window": node.create_publisher(String, topics.STATIC_WINDOW, 100),
                     "loop": node.create_publisher(String, topics.LOOP_STATUS, LATCHED)}

    def connected(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in self.pubs.values())

    def event(self, kind: str, loop_id: str, stamp: float, **extra) -> None:
        self._send("loop", {"event": kind, "loop_id": loop_id, "stamp": stamp, **extra})

    def window(self, loop_id: str, index: int, joints, camera_from_target, t: float) -> float:
        """Send one pose's 0.4 s: joints at 50 Hz, 4 camera frames (`camera_from_target` at
        `joints`), then its static window; return the time of the next pose's start."""
        from robot_phm.io.messages import joint_state, pose_with_covariance

        start = t
        for k in range(20):
            t += 0.02
            self.pubs["joints"].publish(joint_state(t, self.joint_names, joints,
                                                    np.zeros(len(joints))))
            if k % 5 == 3:
                self.ros.spin_until(lambda: False, 0.05)   # the joints arrive before the frame
                self.pubs["camera"].publish(pose_with_covariance(camera_from_target, self.COV,
                                                                 t - 0.01, "left"))
        self._send("window", {"loop_id": loop_id, "pose_index": index, "start": start,
                              "end": t, "joints": list(map(float, joints))})
        self.ros.spin_until(lambda: False, 0.05)
        return t + 0.5

    def _send(self, which: str, data: dict) -> None:
        import json

        from std_msgs.msg import String

        self.pubs[which].publish(String(data=json.dumps(data)))
