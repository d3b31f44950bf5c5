"""A probe node that listens to a running graph as its nodes hear each other: what the demos
and `bench graph` watch (rclpy lives in nodes/; the processes are the launcher's)."""

from __future__ import annotations

import json
import os
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ..io import topics
from ..io.messages import stamp_to_seconds
from .common import CAMERA_POSES, GraphNode


class CellProbe:
    """What one cell of the graph says, heard as its nodes hear each other: the static windows,
    loop events and assessments, each camera pose's stamp with its arrival time (time.monotonic,
    comparable across processes), the executor's and estimator's diagnostics.

    namespace: the cell's ("/cell_a"), or "" for a graph in the root namespace.
    """

    def __init__(self, sim: "GraphProbe", namespace: str = ""):
        self.sim, self.namespace = sim, namespace.strip("/")
        self.windows, self.events, self.records, self.camera = [], [], [], []
        self.executor_values: dict = {}
        self.estimator_inputs = ""          # the estimator's measurement status, as it says it
        node = sim.node
        node.create_subscription(String, self.topic(topics.STATIC_WINDOW),
                                 lambda m: self.windows.append(json.loads(m.data)), 100)
        node.create_subscription(String, self.topic(topics.LOOP_STATUS),
                                 lambda m: self.events.append(json.loads(m.data)), 100)
        node.create_subscription(String, self.topic(topics.ASSESSMENT),
                                 lambda m: self.records.append(json.loads(m.data)), 10)
        # An independent count of what the camera published, to check that the estimator kept all.
        node.create_subscription(PoseWithCovarianceStamped, self.topic(topics.TARGET_POSE),
                                 lambda m: self.camera.append((stamp_to_seconds(m.header.stamp),
                                                               time.monotonic())), CAMERA_POSES)
        self.client = node.create_client(Trigger, self.topic("/loop_executor/run"))
        self.check_client = node.create_client(Trigger, self.topic("/loop_executor/check"))
        self._trigger = Trigger

    def topic(self, name: str) -> str:
        """Return a root-namespace name (topics.*) as this cell's."""
        return f"/{self.namespace}{name}" if self.namespace else name

    def on_status(self, status) -> None:
        label = f"{self.namespace}/" if self.namespace else ""
        if status.name == f"{label}loop_executor: loop":
            self.executor_values.update({v.key: v.value for v in status.values})
        elif status.name == f"{label}health_estimator: measurement":
            self.estimator_inputs = status.message

    def wait_ready(self, listeners: int = 3) -> None:
        """Wait for the executor, and for `listeners` subscribers of its windows and events."""
        spin_until = self.sim.spin_until
        if not spin_until(self.client.service_is_ready, 60):
            raise RuntimeError(f"{self.topic('/loop_executor')} did not come up within 60 s")
        # The loop's first events must reach the estimator and the recording: wait until the
        # executor's publishers have matched them (and this probe), as its diagnostics say.
        wanted = {"window listeners": listeners, "status listeners": listeners}
        if not spin_until(lambda: all(int(self.executor_values.get(k, 0)) >= n
                                      for k, n in wanted.items()), 60):
            raise RuntimeError(f"the estimator and the recorder did not connect to the loop "
                               f"executor within 60 s ({self.executor_values or 'no diagnostics'})")
        # ... and the estimator must be hearing joints and camera (a camera pose from before its
        # first joint state could not be paired), the executor the camera (its windows count
        # camera poses).
        if not spin_until(lambda: self.estimator_inputs and not self.estimator_inputs
                          .startswith("no ") and int(self.executor_values.get(
                              "camera poses heard", 0)) > 0, 60):
            raise RuntimeError(f"the estimator or the executor hears no joints or camera within "
                               f"60 s ({self.estimator_inputs or 'no diagnostics'}; executor: "
                               f"{self.executor_values.get('camera poses heard', 0)} camera poses)")

    def start_loop(self, check: bool = False) -> None:
        """Ask the executor to run its loop (check: its check loop), retrying while it cannot
        yet (no joint states heard)."""
        client = self.check_client if check else self.client
        for _ in range(120):
            future = client.call_async(self._trigger.Request())
            self.sim.spin_until(future.done, 10)
            if future.result() and future.result().success:
                return
            time.sleep(0.5)
        raise RuntimeError(f"the loop did not start: {future.result().message}")

    def ended(self) -> list[dict]:
        """Return the loop events heard so far that end a loop (complete or aborted)."""
        return [e for e in self.events if e["event"] in ("complete", "aborted")]

    def camera_in(self, loop_id: str) -> list[tuple[float, float]]:
        """Return the camera poses (stamp, arrival) the probe heard inside the loop's events."""
        span = [e["stamp"] for e in self.events if e["loop_id"] == loop_id]
        heard = {}
        for stamp, arrival in self.camera:
            if min(span) <= stamp <= max(span):
                heard.setdefault(stamp, (stamp, arrival))     # a pose heard twice counts once
        return list(heard.values())


class GraphProbe:
    """A node that listens to a running graph (CellProbe, one per namespace in `cells`): the
    statuses on /diagnostics, the dashboards' endpoints. With one cell, the probe's attributes
    are the cell's (probe.records, probe.start_loop(), ...).

    check: called at every spin step (e.g. to raise when a node of the graph has died).
    """

    def __init__(self, env: dict, cells=("",), check=None):
        self.env, self.namespaces, self.check = env, cells, check
        self.endpoints: dict = {}           # dashboard node -> where it listens
        self.status_names: set[str] = set()   # every diagnostics status heard
        self.cells: list[CellProbe] = []

    def __getattr__(self, name):
        if name == "cells" or not self.__dict__.get("cells"):
            raise AttributeError(name)
        return getattr(self.cells[0], name)

    def __enter__(self):
        os.environ.update(self.env)    # the probe talks to the nodes like they talk to each other
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = GraphNode("demo_probe", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.cells = [CellProbe(self, namespace) for namespace in self.namespaces]

        def on_diagnostics(msg):
            for status in msg.status:
                self.status_names.add(status.name)
                for cell in self.cells:
                    cell.on_status(status)
                if status.name.endswith(": server"):
                    values = {v.key: v.value for v in status.values}
                    if "endpoint" in values:
                        self.endpoints[status.name.split(":")[0]] = values["endpoint"]
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diagnostics, 10)
        return self

    def __exit__(self, *exc):
        self.node.destroy_node()
        self.executor.shutdown()
        rclpy.shutdown(context=self.context)

    def spin_until(self, predicate, seconds: float) -> bool:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not predicate():
            self.executor.spin_once(timeout_sec=0.1)
            if self.check is not None:
                self.check()
        return predicate()
