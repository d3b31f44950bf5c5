import os

# One BLAS thread per process, set before numpy loads (node processes the tests start inherit
# it): the matrices are small, and OpenBLAS threads spin while they wait, so beside a second
# worker and a simulated graph on two cores they cost CPU the tests need (measured: a monitor
# test with one other core busy, 13.8 core-s with the default threads, 8.0 with one).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from robot_phm.kinematics import load_robot  # noqa: E402


@pytest.fixture
def ur3():
    return load_robot("ur3")


@pytest.fixture(scope="session")
def iiwa():
    """The shipped 7-joint arm (config/robots/kuka_iiwa14.urdf)."""
    return load_robot("kuka_iiwa14.urdf")


@pytest.fixture(scope="session")
def kr6():
    """The shipped 6-joint industrial arm, wrist offset (config/robots/kuka_kr6_r900.urdf)."""
    return load_robot("kuka_kr6_r900.urdf")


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


# Under `pytest -n 2 --dist loadgroup` (make test) the tests that run simulated graphs or node
# processes share one worker and so run one after the other, each with the other core busy
# with the pure computations: the condition every live test must pass in anyway, without two
# graphs competing for the same two cores. Measured on fresh clones (2-core machine, idle,
# `make test` with the set-up, three in a row, 2026-12-24): 8:45, 9:22 and 8:53 (tests 8:06-8:38;
# before the scheduler below, 2026-12-22: 10:21-11:46). The live worker is the critical path
# (the shipped 64-pose graph ~168 s, the two-cell fleet, one cell the 7-joint arm, ~115-140 s,
# the active-model graph with its check loops ~80 s, the estimator restart ~53 s); the other
# worker's pure tests take about as long. Before BLAS ran on one thread per process (above) the
# same tests took ~1,300 core-seconds: OpenBLAS's spinning threads. Splitting the live tests
# into two groups that run side by side was tried twice, before that fix, and was slower (11:45
# and 11:25 against 11:01): the graphs then slow each other down.
# In the live group's order: the long graphs first, a file of short tests last. xdist hands a
# worker its next unit of work when one test of its current unit is left (a worker runs a test
# only once it holds the next), and that unit then runs after the live group, on the critical
# path.
LIVE_ORDER = ("test_shipped_graph.py", "test_fleet_graph.py", "test_estimator_restart.py",
              "test_active_model_graph.py", "test_demo_interrupt.py", "test_bridge_backends.py",
              "test_camera_node.py")
LIVE_FILES = set(LIVE_ORDER)
# ROS tests of servers in the test's own process, or of one or two light node processes (no
# camera rendering, no fixed ports): they run beside the graphs, on the other worker (its own
# DDS domain), as beside the pure tests. In the live group they lengthened the suite by their
# two minutes: the live worker is the suite's critical path.
BESIDE_GRAPHS = {"test_dashboards.py", "test_cell_graph.py", "test_compensator_node.py",
                 "test_launch_estimator.py"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.name not in BESIDE_GRAPHS and (
                item.path.name in LIVE_FILES or "ros" in getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.xdist_group("live"))
        else:
            # One file's tests on one worker: its module fixtures are built once (the planned
            # 64-pose loop, 37 s, was built on both workers when its tests were split).
            item.add_marker(pytest.mark.xdist_group(item.path.name))
    # (A stable sort by file: each file's tests stay together and in their order.)
    items.sort(key=lambda i: LIVE_ORDER.index(i.path.name) if i.path.name in LIVE_ORDER
               else len(LIVE_ORDER))


def pytest_xdist_make_scheduler(config, log):
    """loadgroup, with the live group handed out first and its worker given nothing else until
    one live test is left (see LIVE_ORDER): measured, xdist's own rule (a next unit when two
    are left) put test_monitoring's 25 s before and test_rig_calibration's 18 s after the live
    graphs, on the critical path, while the other worker ran out of work."""
    from xdist.scheduler import LoadGroupScheduling

    class LiveAlone(LoadGroupScheduling):
        def _assign_work_unit(self, node):
            if "live" in self.workqueue and not any(self.assigned_work.values()):
                self.workqueue.move_to_end("live", last=False)
            super()._assign_work_unit(node)

        def _reschedule(self, node):
            live = self.assigned_work.get(node, {}).get("live")
            if live and list(live.values()).count(False) > 1:
                return
            super()._reschedule(node)

    return LiveAlone(config, log) if config.getvalue("dist") == "loadgroup" else None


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


@pytest.fixture(scope="session")
def rig():
    """The shipped stereo rig."""
    from robot_phm.io.config_file import config_path
    from robot_phm.sensing.rig import load_rig

    return load_rig(config_path("stereo_rig.yaml"))


@pytest.fixture(scope="session")
def target():
    """The shipped ChArUco target."""
    from robot_phm.io.config_file import config_path
    from robot_phm.sensing.target import load_target

    return load_target(config_path("charuco_target.yaml"))
