"""A stand-in for a stereo camera's ROS driver: rendered pairs on image topics, as drivers send
them.

Publishes sensor_msgs/Image (or sensor_msgs/CompressedImage on `<topic>/compressed`) for the left
and right cameras with equal stamps per pair, and sensor_msgs/CameraInfo beside each image
topic (`.../camera_info`, from the rig file), at `frame_rate` for `pairs` pairs (0: until
stopped). The images are the project's renders of the target at a few random poses around 1 m,
converted to the driver's encoding (mono8, mono16, rgb8, bgr8 or a Bayer mosaic). This is how the
stereo_camera node's `topics` backend is tried as a real cell would feed it, in the tests and by
hand (`sim_camera_driver --ros-args -p encoding:=bgr8`).
"""

from __future__ import annotations

import numpy as np
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from ..io import topics
from ..io.config_file import config_path
from ..io.images import (ENCODINGS, camera_info, camera_info_topic, compressed_image,
                         encode_image)
from ..io.messages import seconds_to_stamp
from ..io.topics import local
from ..sensing.render import StereoRenderer, random_target_poses
from ..sensing.rig import load_rig
from ..sensing.target import load_target
from .common import GraphNode, declare, declare_choice, now_seconds, overridable, run

SENT_IMAGES = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


class SimCameraDriver(GraphNode):
    def __init__(self, **kwargs):
        super().__init__("sim_camera_driver", **kwargs)
        rig = load_rig(declare(self, "rig_file", str(config_path("stereo_rig.yaml")), "rig YAML"))
        target = load_target(declare(self, "target_file", str(config_path(
            "charuco_target.yaml")), "target YAML"))
        self.encoding = declare_choice(self, "encoding", "mono8", ENCODINGS, "image encoding")
        self.transport = declare_choice(self, "transport", "raw", ("raw", "compressed"),
                                        "raw Image or CompressedImage (PNG, lossless)")
        rate = declare(self, "frame_rate", 10.0, "pairs per second")
        if not rate > 0:
            raise ValueError(f"parameter frame_rate: {rate!r} is not a positive rate (pairs/s)")
        self.pairs = declare(self, "pairs", 0, "pairs to publish (0: until stopped)")
        n_poses = declare(self, "poses", 4, "distinct target poses, cycled")
        self.wait = declare(self, "wait_for_subscribers", True, "start sending when both image "
                            "topics have a subscriber (a trial counts every pair)")
        frame_ids = (topics.LEFT_OPTICAL_FRAME, "stereo_right_optical")
        names = (declare(self, "left_topic", local(topics.LEFT_IMAGE), "left images"),
                 declare(self, "right_topic", local(topics.RIGHT_IMAGE), "right images"))
        kind = Image if self.transport == "raw" else CompressedImage
        suffix = "" if self.transport == "raw" else "/compressed"
        # Reliable, keep all: a pair stays until every matched reader acknowledged it. A reader
        # may match the writer seconds after the writer matched it (discovery under load);
        # with keep last 10 the pairs written meanwhile were gone by then (make test failed
        # twice on it: the first 3-4 of 30 left images never arrived, the right ones all did).
        self.image_pubs = [self.create_publisher(kind, n + suffix, SENT_IMAGES, external=True,
                                                 qos_overriding_options=overridable())
                           for n in names]
        self.info_pubs = [self.create_publisher(CameraInfo, camera_info_topic(n),
                                                QoSProfile(depth=5), external=True) for n in names]
        self.infos = [camera_info(c, f) for c, f in zip((rig.left, rig.right), frame_ids)]
        # Rendered once: a driver's cost is the sending, which is what is tried.
        renderer = StereoRenderer(rig, target)
        self.frames = []
        for i, pose in enumerate(random_target_poses(rig, target, n_poses, seed=11)):
            pair = renderer.render(pose, seed=i)
            self.frames.append([self._message(image, f) for image, f in zip(pair, frame_ids)])
        self.sent = 0
        self.timer = self.create_timer(1.0 / rate, self._publish)
        self.get_logger().info(f"ready: {self.encoding} {self.transport} pairs at {rate:g} Hz on "
                               f"{names[0]}, {names[1]}")

    def _message(self, grey: np.ndarray, frame_id: str):
        image = encode_image(grey, self.encoding, frame_id)
        return compressed_image(image) if self.transport == "compressed" else image

    @property
    def subscribed(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in self.image_pubs)

    def _publish(self) -> None:
        if (self.pairs and self.sent >= self.pairs) or (
                self.wait and self.sent == 0 and not self.subscribed):
            return
        stamp = now_seconds(self)
        for pub, info_pub, msg, info in zip(self.image_pubs, self.info_pubs,
                                            self.frames[self.sent % len(self.frames)], self.infos):
            msg.header.stamp = info.header.stamp = seconds_to_stamp(stamp)
            pub.publish(msg)
            info_pub.publish(info)
        self.sent += 1
        if self.pairs and self.sent == self.pairs:
            self.get_logger().info(f"published {self.sent} pairs")


def main(args=None) -> None:
    run(SimCameraDriver, args)


if __name__ == "__main__":
    main()
