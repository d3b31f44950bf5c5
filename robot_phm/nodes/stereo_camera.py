"""Stereo camera node: target pose with covariance from a simulated, V4L2 or topic-fed rig.

Publishes geometry_msgs/PoseWithCovarianceStamped on /stereo/target_pose (target in the rig's left
optical frame, stamp = exposure mid-point, covariance x y z rx ry rz), optionally the images, and
/diagnostics. Backends: `sim` renders the true target pose that the simulated cell publishes;
`v4l2` grabs two cv2.VideoCapture devices (or one side-by-side device), software-synchronised
with the skew measured; `topics` pairs two image streams of a camera driver by stamp
(sensor_msgs/Image in any of io.images.ENCODINGS, or CompressedImage), compares the driver's
CameraInfo with the rig file, and measures the pairs in a worker thread: the callbacks only
decode and pair, so no image waits in DDS while a pair is measured; when the worker falls
behind, whole pairs are dropped, oldest first, and counted as such.
"""

from __future__ import annotations

import threading
from collections import deque

import cv2
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from ..io import topics
from ..io.config_file import config_path
from ..io.images import camera_info_topic, compressed_to_grey, encode_image, image_to_grey
from ..io.messages import (diagnostic_status, pose_to_matrix, pose_with_covariance,
                           stamp_to_seconds)
from ..io.sync import PairSync
from ..sensing.monitor import MeasurementMonitor, MonitorThresholds
from ..sensing.rig import load_rig
from ..sensing.stereo import Acceptance, StereoPoseEstimator
from ..sensing.target import load_target
from ..io.topics import local
from .common import (CAMERA_POSES, IMAGES, DiagnosticsPublisher, GraphNode, declare,
                     declare_choice, node_label, now_seconds, overridable, run)

BACKENDS = ("sim", "v4l2", "topics")


class StereoCameraNode(GraphNode):
    def __init__(self, **kwargs):
        super().__init__("stereo_camera", **kwargs)
        self.backend = declare_choice(self, "backend", "sim", BACKENDS, "image source")
        rig_file = declare(self, "rig_file", str(config_path("stereo_rig.yaml")), "rig YAML")
        target_file = declare(self, "target_file", str(config_path("charuco_target.yaml")),
                              "target YAML")
        self.frame_id = declare(self, "frame_id", topics.LEFT_OPTICAL_FRAME,
                                "frame of the published pose (the rig's left optical frame)")
        self.hardware_id = declare(self, "hardware_id", "stereo-rig", "diagnostics hardware_id")
        rate = declare(self, "frame_rate", 10.0, "frames per second (sim, v4l2)")
        self.exposure = declare(self, "exposure_s", 0.004, "exposure time (s): stamp = start + "
                                "exposure / 2 (v4l2); the sim renders the pose at the stamp")
        self.publish_images = declare(self, "publish_images", False, "also publish the images")
        self.seed = declare(self, "seed", 0, "sim: noise seed of the first frame")
        acceptance = Acceptance(
            min_corners=declare(self, "min_corners", 8, "corners seen in both views to accept"),
            max_reprojection_px=declare(self, "max_reprojection_px", 0.5, "reject above (px RMS)"),
            max_rigid_rms=declare(self, "max_rigid_rms_m", 0.002, "rigid-body check limit (m)"),
            max_skew=declare(self, "max_skew_s", 0.002, "reject views further apart (s)"))
        self.limits = MonitorThresholds(
            min_detection_rate=declare(self, "warn_detection_rate", 0.5, "WARN below"),
            rig_check_z=declare(self, "rig_check_z", 5.0, "rig self-check: WARN when the board "
                                "scale the views agree on is more than this many sd off"),
            rig_check_frames=declare(self, "rig_check_frames", 10,
                                     "rig self-check: latest accepted frames combined"),
            input_timeout=declare(self, "input_timeout_s", 2.0, "STALE after (s)"))
        refinement = declare(self, "corner_refinement", "model", "model (X-junction fit, "
                             "unbiased on sharp optics) or subpix (cv2.cornerSubPix alone)")
        self.rig, self.target = load_rig(rig_file), load_target(target_file)
        self.estimator = StereoPoseEstimator(self.rig, self.target, acceptance,
                                             refinement=refinement)
        self.monitor = MeasurementMonitor()
        self.lock = threading.Lock()           # the monitor: the worker, callbacks, diagnostics
        self.pose_pub = self.create_publisher(PoseWithCovarianceStamped, local(topics.TARGET_POSE),
                                              CAMERA_POSES, qos_overriding_options=overridable())
        self.image_pubs = (self.create_publisher(Image, local(topics.LEFT_IMAGE),
                                                 qos_profile_sensor_data),
                           self.create_publisher(Image, local(topics.RIGHT_IMAGE),
                                                 qos_profile_sensor_data))
        self.frame_count = 0
        getattr(self, f"_start_{self.backend}")(rate)
        self.diagnostics = DiagnosticsPublisher(self, self._statuses)
        self.get_logger().info(f"ready: {self.backend} backend, rig baseline "
                               f"{self.rig.baseline * 1e3:.0f} mm")

    # --- backends -------------------------------------------------------------------------
    def _start_sim(self, rate: float) -> None:
        from ..sensing.render import StereoRenderer

        self.renderer = StereoRenderer(self.rig, self.target)
        self.truth, self.truth_rendered = None, None
        self.create_subscription(PoseStamped, local(topics.SIM_TRUE_TARGET_POSE), self._on_truth,
                                 qos_profile_sensor_data)
        self.create_timer(1.0 / rate, self._sim_frame)

    def _on_truth(self, msg: PoseStamped) -> None:
        try:
            self.truth = (stamp_to_seconds(msg.header.stamp), pose_to_matrix(msg.pose))
        except ValueError as exc:
            self._bad_input(f"true pose: {exc}")

    def _sim_frame(self) -> None:
        if self.truth is None or self.truth is self.truth_rendered:
            return
        self.truth_rendered = self.truth
        stamp, camera_from_target = self.truth
        left, right = self.renderer.render(camera_from_target, seed=self.seed + self.frame_count)
        self._process(left, right, stamp, stamp)

    def _start_v4l2(self, rate: float) -> None:
        stereo = declare(self, "stereo_device", "", "one side-by-side device (index or path)")
        left = declare(self, "left_device", "0", "left device (index or path)")
        right = declare(self, "right_device", "1", "right device (index or path)")
        self.captures = [self._open(d) for d in ([stereo] if stereo else [left, right])]
        self.create_timer(1.0 / rate, self._v4l2_frame)

    def _open(self, device: str):
        capture = cv2.VideoCapture(int(device) if device.isdigit() else device)
        if not capture.isOpened():
            raise RuntimeError(f"cannot open video device {device!r}")
        return capture

    def _v4l2_frame(self) -> None:
        grabbed, stamps = [], []
        for capture in self.captures:            # grab first, decode later: keeps the skew small
            grabbed.append(capture.grab())
            stamps.append(now_seconds(self))
        frames = [c.retrieve()[1] if ok else None for c, ok in zip(self.captures, grabbed)]
        if any(f is None for f in frames):
            self._bad_input("camera delivered no frame")
            return
        grey = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) if f.ndim == 3 else f for f in frames]
        if len(grey) == 1:                     # side by side: left half, right half
            half = grey[0].shape[1] // 2
            grey, stamps = [grey[0][:, :half], grey[0][:, half:]], stamps * 2
        self._process(grey[0], grey[1], stamps[0], stamps[1], exposure=self.exposure)

    def _start_topics(self, rate: float) -> None:
        tolerance = declare(self, "sync_tolerance_s", 0.001, "pair images closer than this "
                            "(0: exact stamps)")
        transport = declare_choice(self, "image_transport", "raw", ("raw", "compressed"),
                                   "raw: sensor_msgs/Image on the topics; compressed: "
                                   "CompressedImage on <topic>/compressed")
        self.queue_pairs = declare(self, "max_queued_pairs", 4, "pairs waiting to be measured; "
                                   "beyond it the oldest pair is dropped (node busy)")
        if self.queue_pairs < 1:
            raise ValueError(f"parameter max_queued_pairs: {self.queue_pairs} must be >= 1")
        check_info = declare(self, "check_camera_info", True, "compare the driver's CameraInfo "
                             "(beside each image topic) with the rig file; WARN on a mismatch")
        self.sync = PairSync(tolerance)
        self.counts = {"images_left": 0, "images_right": 0, "pairs_formed": 0,
                       "pairs_measured": 0, "pairs_dropped_busy": 0}
        self.skew_max = 0.0
        self.camera_info: dict = {}           # side -> mismatches ([] when it agrees)
        self.pairs: deque = deque()
        self.wake = threading.Condition()
        self.stopping = False
        names = (declare(self, "left_topic", local(topics.LEFT_IMAGE), "left images"),
                 declare(self, "right_topic", local(topics.RIGHT_IMAGE), "right images"))
        kind, suffix = (Image, "") if transport == "raw" else (CompressedImage, "/compressed")
        self.decode = image_to_grey if transport == "raw" else compressed_to_grey
        for side, topic in enumerate(names):
            self.create_subscription(kind, topic + suffix,
                                     lambda msg, s=side: self._on_image(s, msg), IMAGES,
                                     external=True, qos_overriding_options=overridable())
            if check_info:
                self.create_subscription(CameraInfo, camera_info_topic(topic),
                                         lambda msg, s=side: self._on_camera_info(s, msg),
                                         QoSProfile(depth=5), external=True)
        self.worker = threading.Thread(target=self._measure_pairs, name="stereo-measure",
                                       daemon=True)
        self.worker.start()

    def _on_image(self, side: int, msg) -> None:
        label = ("left", "right")[side]
        self.counts[f"images_{label}"] += 1
        try:
            grey = self.decode(msg)
        except (ValueError, cv2.error) as exc:
            self._bad_input(f"{label} image: {exc}")
            return
        for stamp_l, left, stamp_r, right in self.sync.push(side, stamp_to_seconds(
                msg.header.stamp), grey):
            self.counts["pairs_formed"] += 1
            self.skew_max = max(self.skew_max, abs(stamp_r - stamp_l))
            with self.wake:
                if len(self.pairs) >= self.queue_pairs:
                    self.pairs.popleft()
                    self.counts["pairs_dropped_busy"] += 1
                self.pairs.append((left, right, stamp_l, stamp_r))
                self.wake.notify()

    def _measure_pairs(self) -> None:
        while True:
            with self.wake:
                self.wake.wait_for(lambda: self.pairs or self.stopping)
                if self.stopping:
                    return
                pair = self.pairs.popleft()
            try:
                self._process(*pair)
            except Exception as exc:       # noqa: BLE001 - the worker must outlive any pair
                self._bad_input(f"measurement failed: {type(exc).__name__}: {exc}")
                self.get_logger().error(f"pair at {pair[2]:.3f} s: {type(exc).__name__}: {exc}")
            self.counts["pairs_measured"] += 1

    def _on_camera_info(self, side: int, msg: CameraInfo) -> None:
        camera = (self.rig.left, self.rig.right)[side]
        found = camera.differences((msg.width, msg.height), msg.k, msg.d)
        label = ("left", "right")[side]
        if found != self.camera_info.get(label):
            if found:
                self.get_logger().warning(f"{label} camera_info differs from the rig file: "
                                          f"{'; '.join(found)}")
            self.camera_info[label] = found

    def destroy_node(self):
        if self.backend == "topics":
            with self.wake:
                self.stopping = True
                self.wake.notify()
            self.worker.join(timeout=5.0)
        return super().destroy_node()

    # --- common ---------------------------------------------------------------------------
    def _process(self, left, right, stamp_left, stamp_right, exposure: float = 0.0) -> None:
        self.frame_count += 1
        for side, image, camera in ((0, left, self.rig.left), (1, right, self.rig.right)):
            if image.shape[::-1] != tuple(camera.image_size):
                self._bad_input(f"{('left', 'right')[side]} image size "
                                f"{image.shape[1]}x{image.shape[0]} is not the rig's")
                return
        try:
            result = self.estimator.measure(left, right, stamp_left=stamp_left,
                                            stamp_right=stamp_right, exposure=exposure)
        except (ValueError, ArithmeticError, cv2.error) as exc:     # LinAlgError is a ValueError
            # A frame the maths cannot handle is a bad frame, never the end of the camera.
            self._bad_input(f"measurement failed: {type(exc).__name__}: {exc}")
            self.get_logger().warning(f"frame {self.frame_count}: measurement failed: {exc}")
            return
        with self.lock:
            self.monitor.record(result, now_seconds(self))
        if result.accepted:
            self.pose_pub.publish(pose_with_covariance(result.camera_from_target,
                                                       result.covariance, result.stamp,
                                                       self.frame_id))
        if self.publish_images:
            for pub, image, stamp in zip(self.image_pubs, (left, right), (stamp_left, stamp_right)):
                pub.publish(encode_image(image, "mono8", self.frame_id, stamp + exposure / 2))

    def _bad_input(self, reason: str) -> None:
        with self.lock:
            self.monitor.bad_input(reason)

    def _statuses(self):
        with self.lock:
            level, message, values = self.monitor.status(now_seconds(self), self.limits)
        values["backend"] = self.backend
        if self.backend == "topics":
            values.update(self.counts)
            values["unpaired_images"] = self.sync.dropped
            values["pairs_queued"] = len(self.pairs)
            values["pairing_skew_max_s"] = self.skew_max
            for label, found in self.camera_info.items():
                values[f"camera_info_{label}"] = "; ".join(found) or "agrees with the rig file"
            mismatched = [label for label, found in self.camera_info.items() if found]
            if mismatched and level == "OK":
                level = "WARN"
                message = (f"{' and '.join(mismatched)} camera_info differs from the rig file "
                           f"({'; '.join(self.camera_info[mismatched[0]])})")
        yield diagnostic_status(f"{node_label(self)}: measurement", level, message,
                                self.hardware_id, values)


def main(args=None) -> None:
    run(StereoCameraNode, args)


if __name__ == "__main__":
    main()
