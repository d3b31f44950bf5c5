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
from robot_phm.io.messages import (covariance_of, mono_image, pose_stamped, pose_to_matrix,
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
    """Collects the camera node's poses and diagnostics."""

    def __init__(self, ros):
        self.node = ros.node("probe")
        self.poses, self.diagnostics = [], []
        self.node.create_subscription(PoseWithCovarianceStamped, topics.TARGET_POSE,
                                      self.poses.append, qos_profile_sensor_data)
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                                      self.diagnostics.append, 10)

    def last_status(self):
        for msg in reversed(self.diagnostics):
            for status in msg.status:
                if status.name == "stereo_camera: measurement":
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
    pubs = [probe.node.create_publisher(Image, t, qos_profile_sensor_data)
            for t in (topics.LEFT_IMAGE, topics.RIGHT_IMAGE)]
    assert ros.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs)
                          and camera.pose_pub.get_subscription_count() > 0)
    pubs[0].publish(mono_image(left, 5.0, "left"))
    pubs[1].publish(mono_image(right, 5.0004, "right"))
    assert ros.spin_until(lambda: len(probe.poses) == 1, timeout=10.0)
    assert stamp_to_seconds(probe.poses[0].header.stamp) == pytest.approx(5.0002, abs=1e-6)
    odd = mono_image(left, 6.0, "left")
    odd.encoding = "yuv422"
    pubs[0].publish(odd)
    assert ros.spin_until(lambda: camera.monitor.bad_inputs[
        "left image: image encoding 'yuv422' is not supported (mono8, mono16, rgb8, bgr8)"] == 1)


def test_parameters_load_from_the_shipped_yaml(ros):
    camera = ros.add(StereoCameraNode(context=ros.context, cli_args=[
        "--ros-args", "--params-file", str(config_path("stereo_camera.yaml"))]))
    assert camera.backend == "sim"
    assert camera.get_parameter("max_skew_s").value == pytest.approx(0.002)
    descriptor = camera.describe_parameter("frame_rate")
    assert "frames per second" in descriptor.description


def test_unknown_backend_is_refused(ros):
    with pytest.raises(ValueError, match="parameter backend: 'usb' is not one of"):
        StereoCameraNode(context=ros.context, parameter_overrides=[Parameter("backend",
                                                                             value="usb")])
