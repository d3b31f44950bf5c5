import os

import numpy as np
import pytest

from robot_phm.kinematics import load_robot


@pytest.fixture
def ur3():
    return load_robot("ur3")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


# ROS 2 tests stay on loopback and in a domain of their own (ROS2_NOTES.md), set before any
# rclpy.init in this process and inherited by the node processes that tests start.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 90))
# Tests kill node processes with SIGKILL; Fast DDS's shared-memory transport can keep the dead
# process's segments locked, so the tests talk over UDP on loopback only.
os.environ.setdefault("FASTDDS_BUILTIN_TRANSPORTS", "UDPv4")


@pytest.fixture
def ros():
    """Yield a fresh rclpy context with an executor; everything is destroyed afterwards."""
    from ros_helpers import RosHarness

    harness = RosHarness()
    try:
        yield harness
    finally:
        harness.close()
