"""Conversions between ROS messages and numpy (with io/images.py for camera messages: the only
modules below nodes/ that know messages)."""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseStamped, PoseWithCovarianceStamped

from ..kinematics.se3 import pose_from_xyz_quat, quat_from_rotation

LEVELS = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN,
          "ERROR": DiagnosticStatus.ERROR, "STALE": DiagnosticStatus.STALE}


def stamp_to_seconds(stamp: Time) -> float:
    """Return seconds of a Time (or a Duration: both have sec and nanosec)."""
    return stamp.sec + 1e-9 * stamp.nanosec


def seconds_to_stamp(seconds: float) -> Time:
    sec = int(np.floor(seconds))
    nanosec = int(round((seconds - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return Time(sec=sec, nanosec=nanosec)


def pose_to_matrix(pose: Pose) -> np.ndarray:
    """Return a (4, 4) transform from a geometry_msgs/Pose; raise ValueError if it is invalid."""
    xyz = np.array([pose.position.x, pose.position.y, pose.position.z])
    quat = np.array([pose.orientation.x, pose.orientation.y, pose.orientation.z,
                     pose.orientation.w])
    if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(quat))):
        raise ValueError("pose has non-finite values")
    norm = np.linalg.norm(quat)
    if abs(norm - 1.0) > 1e-3:
        raise ValueError(f"pose quaternion has norm {norm:.4g}, expected 1")
    return pose_from_xyz_quat(xyz, quat / norm)


def matrix_to_pose(transform: np.ndarray) -> Pose:
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in transform[:3, 3])
    q = quat_from_rotation(transform[:3, :3])
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (
        float(v) for v in q)
    return pose


def pose_stamped(transform: np.ndarray, stamp: float, frame_id: str) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp = seconds_to_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.pose = matrix_to_pose(transform)
    return msg


def pose_with_covariance(transform: np.ndarray, covariance: np.ndarray, stamp: float,
                         frame_id: str) -> PoseWithCovarianceStamped:
    """Return the message; covariance (6, 6) in the order x y z rx ry rz (REP-103)."""
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = seconds_to_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.pose.pose = matrix_to_pose(transform)
    msg.pose.covariance = [float(v) for v in np.asarray(covariance, dtype=float).reshape(36)]
    return msg


def covariance_of(msg: PoseWithCovarianceStamped) -> np.ndarray:
    return np.array(msg.pose.covariance, dtype=float).reshape(6, 6)


def level_of(status: DiagnosticStatus) -> int:
    """Return a DiagnosticStatus's level as an int (rclpy gives the byte field as bytes)."""
    return status.level[0] if isinstance(status.level, bytes) else int(status.level)


def diagnostic_status(name: str, level: str, message: str, hardware_id: str,
                      values: dict) -> DiagnosticStatus:
    """Return a DiagnosticStatus as diagnostic_updater would: numbers as plain text, unit in key."""
    status = DiagnosticStatus()
    status.name = name
    status.level = LEVELS[level]
    status.message = message
    status.hardware_id = hardware_id
    status.values = [KeyValue(key=str(k), value=value_text(v)) for k, v in values.items()]
    return status


def value_text(value) -> str:
    """Return a diagnostics value as diagnostic_updater writes it: numbers as plain text."""
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (float, np.floating)):
        return f"{float(value):.6g}"
    return str(value)


def joint_order(names, expected, prefix: str = "") -> np.ndarray:
    """Return indices that put a message's joints (names) in `expected` order.

    Names may carry `prefix` (as the UR driver's tf_prefix); raises ValueError naming the
    missing and unknown joints.
    """
    names = [n[len(prefix):] if prefix and n.startswith(prefix) else n for n in names]
    missing = [n for n in expected if n not in names]
    if missing:
        unknown = [n for n in names if n not in expected]
        raise ValueError(f"joints missing: {', '.join(missing)}"
                         + (f"; unknown: {', '.join(unknown)}" if unknown else ""))
    return np.array([names.index(n) for n in expected])


def joint_state(stamp: float, names, q: np.ndarray, qd: np.ndarray):
    """Return a sensor_msgs/JointState (effort filled with zeros: rosbags rejects empty arrays)."""
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.header.stamp = seconds_to_stamp(stamp)
    msg.name = list(names)
    msg.position = [float(v) for v in q]
    msg.velocity = [float(v) for v in qd]
    msg.effort = [0.0] * len(msg.name)
    return msg


def trajectory_points(msg, expected, prefix: str = "") -> tuple[np.ndarray, np.ndarray]:
    """Return (positions (M, 6) in `expected` order, times_from_start (M,) s) of a JointTrajectory."""
    order = joint_order(msg.joint_names, expected, prefix)
    points = np.array([[p.positions[i] for i in order] for p in msg.points], dtype=float)
    times = np.array([stamp_to_seconds(p.time_from_start) for p in msg.points])
    if points.size and not np.all(np.isfinite(points)):
        raise ValueError("trajectory has non-finite positions")
    if len(times) > 1 and np.any(np.diff(times) < 0):
        raise ValueError("trajectory times_from_start are not increasing")
    return points.reshape(-1, len(expected)), times


def joint_trajectory(names, points: np.ndarray, times: np.ndarray):
    """Return a trajectory_msgs/JointTrajectory (no points: the stop command)."""
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    msg = JointTrajectory()
    msg.joint_names = list(names)
    for q, t in zip(points, times):
        point = JointTrajectoryPoint()
        point.positions = [float(v) for v in q]
        stamp = seconds_to_stamp(t)
        point.time_from_start = Duration(sec=stamp.sec, nanosec=stamp.nanosec)
        msg.points.append(point)
    return msg
