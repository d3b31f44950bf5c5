"""The stereo camera node with its sim, v4l2 (video file) and topics backends, over real DDS."""

import cv2
import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from robot_phm.io import topics
from robot_phm.io.config_file import config_path
from robot_phm.io.images import encode_image
from robot_phm.io.messages import (covariance_of, pose_stamped, pose_to_matrix,
                                   stamp_to_seconds)
from robot_phm.nodes.stereo_camera import StereoCameraNode
from robot_phm.sensing.render import StereoRenderer, random_target_poses
from robot_phm.sensing.rig import load_rig
from robot_phm.sensing.target import load_target


@pytest.fixture(scope="module")
def scene():
    rig = load_rig(config_path("stereo_rig.yaml"))
    target = load_target(config_path("charuco_target.yaml"))
    return rig, target, random_target_poses(rig, target, 3, seed=21)


class Probe:
    """Collects the camera node's poses and diagnostics (of one hardware_id, if given)."""

    def __init__(self, ros, hardware_id: str | None = None):
        self.hardware_id = hardware_id
        self.node = ros.node("probe")
        self.poses, self.diagnostics = [], []
        self.node.create_subscription(PoseWithCovarianceStamped, topics.TARGET_POSE,
                                      self.poses.append, qos_profile_sensor_data)
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                                      self.diagnostics.append, 10)

    def last_status(self):
        for msg in reversed(self.diagnostics):
            for status in msg.status:
                if status.name == "stereo_camera: measurement" and self.hardware_id in (
                        None, status.hardware_id):
                    return status, {kv.key: kv.value for kv in status.values}
        return None, {}


def _camera(ros, **params):
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    return ros.add(StereoCameraNode(context=ros.context, parameter_overrides=overrides))


def test_sim_backend_measures_the_true_pose_and_counts_bad_input(ros, scene):
    rig, target, poses = scene
    camera = _camera(ros, backend="sim", frame_rate=20.0)
    probe = Probe(ros)
    truth_pub = probe.node.create_publisher(PoseStamped, topics.SIM_TRUE_TARGET_POSE,
                                            qos_profile_sensor_data)
    assert ros.spin_until(lambda: truth_pub.get_subscription_count() > 0
                          and camera.pose_pub.get_subscription_count() > 0)
    sent = {}
    for i, pose in enumerate(poses):
        stamp = 100.0 + i
        sent[stamp] = pose
        truth_pub.publish(pose_stamped(pose, stamp, topics.LEFT_OPTICAL_FRAME))
        assert ros.spin_until(lambda: len(probe.poses) > i, timeout=15.0)
    for msg in probe.poses:
        stamp = stamp_to_seconds(msg.header.stamp)
        assert msg.header.frame_id == topics.LEFT_OPTICAL_FRAME
        got = pose_to_matrix(msg.pose.pose)
        assert np.linalg.norm(got[:3, 3] - sent[stamp][:3, 3]) < 3e-4
        assert np.all(np.linalg.eigvalsh(covariance_of(msg)) > 0)
    bad = pose_stamped(poses[0], 200.0, topics.LEFT_OPTICAL_FRAME)
    bad.pose.position.x = float("nan")
    truth_pub.publish(bad)

    def counted():
        _, values = probe.last_status()
        return values.get("bad input true pose: pose has non-finite values") == "1"

    assert ros.spin_until(counted, timeout=10.0)
    status, values = probe.last_status()
    assert status.level == b"\x00" and values["accepted"] == "3" and values["backend"] == "sim"
    assert status.hardware_id == "stereo-rig"


def test_v4l2_backend_reads_a_side_by_side_stream(ros, scene, tmp_path):
    rig, target, poses = scene
    renderer = StereoRenderer(rig, target)
    path = str(tmp_path / "stereo.avi")
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"FFV1"), 10.0, (2560, 1024), False)
    assert writer.isOpened()
    for i in range(4):
        left, right = renderer.render(poses[i % len(poses)], seed=i)
        writer.write(np.hstack([left, right]))
    writer.release()
    camera = _camera(ros, backend="v4l2", stereo_device=path, frame_rate=20.0)
    probe = Probe(ros)
    assert ros.spin_until(lambda: len(probe.poses) >= 4, timeout=20.0)
    first = pose_to_matrix(probe.poses[0].pose.pose)
    assert np.linalg.norm(first[:3, 3] - poses[0][:3, 3]) < 3e-4
    assert ros.spin_until(lambda: camera.monitor.bad_inputs["camera delivered no frame"] > 0)


def test_topics_backend_pairs_images_and_rejects_bad_ones(ros, scene):
    rig, target, poses = scene
    left, right = StereoRenderer(rig, target).render(poses[1], seed=5)
    camera = _camera(ros, backend="topics", sync_tolerance_s=0.001)
    probe = Probe(ros)
    pubs = [probe.node.create_publisher(Image, t, 10) for t in (topics.LEFT_IMAGE,
                                                                topics.RIGHT_IMAGE)]
    assert ros.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs)
                          and camera.pose_pub.get_subscription_count() > 0)
    pubs[0].publish(encode_image(left, "mono8", "left", 5.0))
    pubs[1].publish(encode_image(right, "mono8", "right", 5.0004))
    assert ros.spin_until(lambda: len(probe.poses) == 1, timeout=10.0)
    assert stamp_to_seconds(probe.poses[0].header.stamp) == pytest.approx(5.0002, abs=1e-6)
    odd = encode_image(left, "mono8", "left", 6.0)
    odd.encoding = "yuv422"
    pubs[0].publish(odd)
    assert ros.spin_until(lambda: camera.monitor.bad_inputs[
        "left image: image encoding 'yuv422' is not supported (mono8, 8UC1, mono16, rgb8, bgr8, "
        "bayer_rggb8, bayer_bggr8, bayer_gbrg8, bayer_grbg8)"] == 1)


def test_image_qos_follows_ros_2s_qos_overrides(ros, scene):
    # A driver that publishes best effort (sensor data QoS) does not match the reliable default;
    # the user sets the override, as for any ROS 2 node that offers them.
    rig, target, poses = scene
    left, right = StereoRenderer(rig, target).render(poses[2], seed=6)
    overrides = {f"qos_overrides.{t}.subscription.reliability": "best_effort"
                 for t in (topics.LEFT_IMAGE, topics.RIGHT_IMAGE)}
    camera = _camera(ros, backend="topics", **overrides)
    assert camera.get_parameter(f"qos_overrides.{topics.LEFT_IMAGE}.subscription.depth").value == 10
    probe = Probe(ros)
    pubs = [probe.node.create_publisher(Image, t, qos_profile_sensor_data)
            for t in (topics.LEFT_IMAGE, topics.RIGHT_IMAGE)]
    assert ros.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs))
    for pub, image in zip(pubs, (left, right)):
        pub.publish(encode_image(image, "mono8", "stereo", 8.0))
    assert ros.spin_until(lambda: len(probe.poses) == 1, timeout=10.0)


def test_parameters_load_from_the_shipped_yaml(ros):
    camera = ros.add(StereoCameraNode(context=ros.context, cli_args=[
        "--ros-args", "--params-file", str(config_path("stereo_camera.yaml"))]))
    assert camera.backend == "sim"
    assert camera.get_parameter("max_skew_s").value == pytest.approx(0.002)
    descriptor = camera.describe_parameter("frame_rate")
    assert "frames per second" in descriptor.description


def test_bad_topic_parameters_are_refused(ros):
    with pytest.raises(ValueError, match="parameter max_queued_pairs: 0 must be >= 1"):
        StereoCameraNode(context=ros.context, parameter_overrides=[
            Parameter("backend", value="topics"), Parameter("max_queued_pairs", value=0)])
    with pytest.raises(ValueError, match="parameter image_transport: 'theora' is not one of"):
        StereoCameraNode(context=ros.context, parameter_overrides=[
            Parameter("backend", value="topics"), Parameter("image_transport", value="theora")])


def test_unknown_backend_is_refused(ros):
    with pytest.raises(ValueError, match="parameter backend: 'usb' is not one of"):
        StereoCameraNode(context=ros.context, parameter_overrides=[Parameter("backend",
                                                                             value="usb")])


@pytest.mark.parametrize("transports", ["UDPv4", "DEFAULT"])
def test_a_drivers_full_size_colour_pairs_are_all_measured(ros, tmp_path, transports):
    # As on a real cell: a driver process sends bgr8 1280 x 1024 pairs (3.9 MB per image,
    # reliable, equal stamps) to the camera node's own process; over UDP only (as from another
    # host) and over Fast DDS's default transports (shared memory on one host). Before the
    # images were subscribed reliably a third of the pairs were lost, mostly as one half.
    from ros_helpers import NodeProcess

    pairs = 30
    env = {"FASTDDS_BUILTIN_TRANSPORTS": transports}
    # Topics of this test alone: a killed process of an earlier test (a recorder subscribed to
    # every topic) stays in DDS discovery until its lease ends, and the driver, which starts
    # when its topics have subscribers, would start before the camera matched it.
    names = {"left_topic": f"/{transports.lower()}/left/image_raw",
             "right_topic": f"/{transports.lower()}/right/image_raw"}
    camera = NodeProcess("stereo_camera", {"backend": "topics", "max_queued_pairs": pairs,
                                           "hardware_id": f"rig-{transports}", **names},
                         tmp_path, env=env)
    driver = NodeProcess("sim_camera_driver", {"encoding": "bgr8", "pairs": pairs,
                                               "frame_rate": 5.0, **names}, tmp_path, env=env)
    probe = Probe(ros, hardware_id=f"rig-{transports}")
    try:
        def measured():
            _, values = probe.last_status()
            return values.get("pairs_measured") == str(pairs)

        assert ros.spin_until(measured, timeout=120.0), (
            f"{probe.last_status()[1]}\n{camera.tail()}\n{driver.tail()}")
        status, values = probe.last_status()
        assert values["images_left"] == values["images_right"] == str(pairs)
        assert values["pairs_formed"] == str(pairs) and values["unpaired_images"] == "0"
        assert values["pairs_dropped_busy"] == "0" and values["accepted"] == str(pairs)
        assert values["camera_info_left"] == values["camera_info_right"] == (
            "agrees with the rig file")
        assert status.level == b"\x00", status.message
    finally:
        driver.stop()
        camera.stop()


def test_a_camera_too_slow_for_its_driver_drops_whole_pairs_and_counts_them(ros, scene):
    import time

    rig, target, poses = scene
    left, right = StereoRenderer(rig, target).render(poses[0], seed=2)
    camera = _camera(ros, backend="topics", max_queued_pairs=2)
    measure = camera.estimator.measure

    def slow(*args, **kwargs):          # a node made too slow on purpose: 0.3 s per pair
        time.sleep(0.3)
        return measure(*args, **kwargs)

    camera.estimator.measure = slow
    probe = Probe(ros)
    pubs = [probe.node.create_publisher(Image, t, 10) for t in (topics.LEFT_IMAGE,
                                                                topics.RIGHT_IMAGE)]
    assert ros.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs))
    for k in range(20):
        for pub, image in zip(pubs, (left, right)):
            pub.publish(encode_image(image, "mono8", "stereo", 10.0 + 0.05 * k))
        ros.spin_until(lambda: False, 0.05)
    assert ros.spin_until(lambda: camera.counts["pairs_formed"] == 20)
    assert ros.spin_until(lambda: not camera.pairs and camera.counts["pairs_measured"]
                          + camera.counts["pairs_dropped_busy"] == 20, timeout=20.0)
    assert camera.counts["pairs_dropped_busy"] > 0 and camera.sync.dropped == 0
    assert camera.counts["images_left"] == camera.counts["images_right"] == 20


def test_compressed_bayer_pairs_and_a_drivers_camera_info(ros, scene):
    from sensor_msgs.msg import CameraInfo, CompressedImage

    from robot_phm.io.images import camera_info, compressed_image, mosaic

    rig, target, poses = scene
    left, right = StereoRenderer(rig, target).render(poses[1], seed=4)
    _camera(ros, backend="topics", image_transport="compressed")
    probe = Probe(ros)
    pubs = [probe.node.create_publisher(CompressedImage, t + "/compressed", 10)
            for t in (topics.LEFT_IMAGE, topics.RIGHT_IMAGE)]
    infos = [probe.node.create_publisher(CameraInfo, t, 5)
             for t in ("/stereo/left/camera_info", "/stereo/right/camera_info")]
    assert ros.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs + infos))
    wrong = camera_info(rig.left)
    wrong.k[0] += 6.0                   # the driver carries another calibration
    infos[0].publish(wrong)
    infos[1].publish(camera_info(rig.right))
    for pub, image in zip(pubs, (left, right)):
        msg = encode_image(image, "bayer_rggb8", "stereo", 7.0)
        msg.data = mosaic(np.repeat(image[:, :, None], 3, axis=2), "bayer_rggb8").tobytes()
        pub.publish(compressed_image(msg))
    assert ros.spin_until(lambda: len(probe.poses) == 1, timeout=15.0)
    got = pose_to_matrix(probe.poses[0].pose.pose)
    assert np.linalg.norm(got[:3, 3] - poses[1][:3, 3]) < 3e-4

    def warned():
        status, values = probe.last_status()
        return status is not None and status.level == b"\x01" and "fx 1806.00 px" in values.get(
            "camera_info_left", "")

    assert ros.spin_until(warned, timeout=10.0)
    status, values = probe.last_status()
    assert "left camera_info differs from the rig file" in status.message
    assert values["camera_info_right"] == "agrees with the rig file"
