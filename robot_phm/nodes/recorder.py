"""Bag recorder node: every topic of the graph (or a list) into one MCAP file (ros2 profile)."""

from __future__ import annotations

import importlib

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from ..io.bag import McapRecorder
from .common import GraphNode, declare, run


def _message_class(typename: str):
    package, _, name = typename.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


class RecorderNode(GraphNode):
    def __init__(self, **kwargs):
        super().__init__("bag_recorder", **kwargs)
        self.recorder = McapRecorder(declare(self, "path", "out/run.mcap", "MCAP file to write"))
        self.only = set(declare(self, "topics", [""], "topics to record (empty: all)")) - {""}
        self.exclude = set(declare(self, "exclude", [""], "topics not to record")) - {""}
        self.subscribed: set[str] = set()
        self.create_timer(0.5, self._discover)
        self._discover()

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if (topic in self.subscribed or topic in self.exclude
                    or (self.only and topic not in self.only)):
                continue
            if topic.startswith("/rosout") or topic == "/parameter_events" or not types:
                continue
            typename = types[0]
            try:
                cls = _message_class(typename)
            except (ImportError, AttributeError, ValueError):
                continue
            # Match the publishers: reliable topics (windows, loop events) must not drop a
            # message; a best-effort subscription is the only one that hears best-effort ones;
            # a latched topic (loop events) gives a late subscription its last message.
            offered = [info.qos_profile for info in self.get_publishers_info_by_topic(topic)]
            if not offered:
                continue             # known from a subscriber only: wait for its publisher
            reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
            latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
            qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE if reliable
                             else ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                             else DurabilityPolicy.VOLATILE)
            self.create_subscription(cls, topic, lambda data, t=topic, n=typename: self._on(
                t, n, data), qos, raw=True)
            self.subscribed.add(topic)

    def _on(self, topic: str, typename: str, data: bytes) -> None:
        now = self.get_clock().now().nanoseconds
        self.recorder.write(topic, typename, data, now)

    def destroy_node(self):
        self.recorder.close()
        return super().destroy_node()


def main(args=None) -> None:
    run(RecorderNode, args)


if __name__ == "__main__":
    main()
