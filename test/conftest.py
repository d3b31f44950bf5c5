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
# Under pytest-xdist the workers run at once: each gets a domain of its own (workers inherit the
# controller's environment, so a domain set there would be shared).
_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "")
if _WORKER.startswith("gw"):
    os.environ["ROS_DOMAIN_ID"] = str(10 + (os.getppid() % 40) * 2 + int(_WORKER[2:]) % 2)
else:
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


# Under `pytest -n 2 --dist loadgroup` (make test) the tests that run a simulated arm (the
# whole graphs, the bridge and executor processes, the restarted estimator, the RTDE emulator)
# share one worker and so run one after the other, never two at once: each runs with the other
# core busy, the condition every live test must pass in anyway, without two simulations
# competing for the same two cores. The other tests that start ROS nodes (dashboards, the
# launcher, the camera node) are light: they form a second group, which runs one after the
# other on the other worker between the pure computations. Measured on the 2-core machine: the
# suite is bound by the two cores' work (about 1,100 core-seconds, three quarters of it the
# simulated graphs); with every live test in one group it took 600 s, the light ones beside
# it save their 90 s. (Putting the in-process 8x bridges of test_cell_graph beside a whole graph
# made them go stale: they stay in the first group.)
SIMULATION_FILES = {"test_graph_e2e.py", "test_shipped_graph.py", "test_fleet_graph.py",
                    "test_cell_graph.py", "test_estimator_restart.py", "test_bridge_backends.py"}
NODE_FILES = {"test_dashboards.py", "test_launch_estimator.py", "test_camera_node.py"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.name in SIMULATION_FILES:
            item.add_marker(pytest.mark.xdist_group("simulation"))
        elif item.path.name in NODE_FILES or "ros" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.xdist_group("nodes"))


@pytest.fixture(scope="session")
def postgres():
    """Yield a throw-away PostgreSQL server of this test process (skipped where none can run);
    clients find their passwords through PGPASSFILE, as on a plant."""
    from robot_phm.storage.local_postgres import LocalPostgres, ServerMissing

    try:
        server = LocalPostgres()
    except ServerMissing as exc:
        pytest.skip(str(exc))
    before = os.environ.get("PGPASSFILE")
    os.environ["PGPASSFILE"] = str(server.passfile)
    try:
        yield server
    finally:
        server.close()
        if before is None:
            os.environ.pop("PGPASSFILE", None)
        else:
            os.environ["PGPASSFILE"] = before
