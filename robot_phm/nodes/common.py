"""What every node does the same way: parameters with descriptors, main(), diagnostics."""

from __future__ import annotations

import sys

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSPolicyKind, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions

from ..io import topics
from ..io.process import die_with_parent, single_blas_thread


# /phm/loop_status is latched: a node (estimator, recorder) whose subscription matches late
# still hears the event in progress. Events are seconds apart, so one kept sample suffices.
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
LATCHED_LISTENER = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)

# Queue depths are rate x the worst latency a stream must ride out (a reader held up by a busy
# machine, a journal fsync, a garbage collection): KEEP_LAST drops the oldest sample beyond it.
WORST_LATENCY_S = 10.0
# Joint states, 125 Hz (CB3) to 500 Hz (e-Series RTDE): reliable, 10 s at 500 Hz. A camera frame
# is paired with the joints at its stamp, so a lost joint sample can cost a frame.
JOINT_STREAM = QoSProfile(depth=int(500 * WORST_LATENCY_S), reliability=ReliabilityPolicy.RELIABLE)
# Camera poses, 10-30 Hz: few and precious (every one is a measurement): reliable, 60 s at 30 Hz.
# A best-effort subscriber (a plotting tool) still matches this reliable publisher.
CAMERA_POSES = QoSProfile(depth=30 * 60, reliability=ReliabilityPolicy.RELIABLE)
# Camera images, 1-4 MB each: reliable, so that a sample whose DDS fragments did not all arrive
# (a socket buffer full under a multi-MB burst) is repaired instead of lost with its pair; the
# subscriber's callback only queues the image, so a short history suffices. Measured with a
# driver sending bgr8 1280 x 1024 pairs: best effort, depth 5 (sensor data) lost a third of the
# pairs on one host, over shared memory and over UDP.
IMAGES = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def overridable() -> QoSOverridingOptions:
    """Return ROS 2's QoS overriding options for a topic of another program: the parameters
    `qos_overrides.<topic>.<publisher|subscription>.<reliability|durability|history|depth>`
    (read-only, set at start, as every ROS 2 node that offers them)."""
    return QoSOverridingOptions(policy_kinds=(QoSPolicyKind.RELIABILITY, QoSPolicyKind.DURABILITY,
                                              QoSPolicyKind.HISTORY, QoSPolicyKind.DEPTH))


def declare(node: Node, name: str, default, description: str, *, read_only: bool = True):
    """Declare a parameter with a descriptor and return its value."""
    node.declare_parameter(name, default,
                           ParameterDescriptor(description=description, read_only=read_only))
    return node.get_parameter(name).value


def declare_choice(node: Node, name: str, default: str, choices, description: str) -> str:
    """Declare a string parameter that must be one of `choices`; refuse others by name."""
    value = declare(node, name, default, f"{description}: one of {', '.join(choices)}")
    if value not in choices:
        raise ValueError(f"parameter {name}: {value!r} is not one of {tuple(choices)}")
    return value


def declare_order(node: Node, default):
    """Declare the `order` parameter (a Chebyshev order, or 'auto': chosen by cross-validation
    at the baseline and kept for the robot's history) and return 'auto' or the int; it takes
    an integer or a string (dynamic typing), a bad one is refused naming the parameter."""
    node.declare_parameter("order", default, ParameterDescriptor(
        description="Chebyshev order K of the joint errors, or auto (chosen by 5-fold "
                    "cross-validation at the baseline, kept for the robot's history)",
        read_only=True, dynamic_typing=True))
    value = node.get_parameter("order").value
    if value == "auto":
        return value
    try:
        order = int(value)
    except (TypeError, ValueError):
        order = -1
    if not 0 <= order <= 9 or (isinstance(value, float) and value != order):
        raise ValueError(f"parameter order: {value!r} is neither auto nor a whole number 0..9")
    return order


def declare_robot(node: Node, default: str = "ur3"):
    """Declare the `robot` parameter (a UR shorthand or a URDF, FILE.urdf[:base_link]:tip_link)
    and return (its value, the RobotModel); a bad one is refused naming the parameter."""
    from ..kinematics import ROBOT_NAMES, load_robot

    value = declare(node, "robot", default, f"robot model: one of {', '.join(ROBOT_NAMES)} or a "
                    "URDF file, FILE.urdf[:base_link]:tip_link")
    try:
        return value, load_robot(value)
    except (OSError, ValueError) as exc:
        raise ValueError(f"parameter robot: {exc}") from None


def now_seconds(node: Node) -> float:
    """Return the node's clock (sim time when use_sim_time is set) in seconds."""
    return node.get_clock().now().nanoseconds * 1e-9


def node_label(node: Node) -> str:
    """Return the node's name as its diagnostics show it: with its namespace when it has one
    ("cell_a/health_estimator"), so the statuses of several cells on /diagnostics stay apart."""
    namespace = node.get_namespace().strip("/")
    return f"{namespace}/{node.get_name()}" if namespace else node.get_name()


class DiagnosticsPublisher:
    """Publish the node's statuses on /diagnostics at a fixed period (diagnostic_updater style)."""

    def __init__(self, node: Node, collect, period: float = 1.0):
        self.node = node
        self.collect = collect
        self.publisher = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        self.timer = node.create_timer(period, self.publish)

    def publish(self) -> None:
        msg = DiagnosticArray()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.status = list(self.collect())
        self.publisher.publish(msg)


class GraphNode(Node):
    """A node of this graph: its publishers and subscriptions go without rclpy's default QoS
    event handlers, unless they talk to another program (`external=True`).

    rclpy gives every publisher and subscription an incompatible-QoS handler, and the executor
    puts each into its wait set again on every wake-up: on a 125 Hz joint stream at 2x that
    cost the loop executor a third of a core (measured: 0.34 core with them, 0.21 without).
    Between the project's own nodes the QoS are fixed in this module and tested; a topic of
    another program (a camera or robot driver) keeps the handler, so a mismatch is logged."""

    def create_subscription(self, *args, external: bool = False, **kwargs):
        if not external:
            kwargs.setdefault("event_callbacks",
                              SubscriptionEventCallbacks(use_default_callbacks=False))
        return super().create_subscription(*args, **kwargs)

    def create_publisher(self, *args, external: bool = False, **kwargs):
        if not external:
            kwargs.setdefault("event_callbacks",
                              PublisherEventCallbacks(use_default_callbacks=False))
        return super().create_publisher(*args, **kwargs)


def run(node_class, args=None) -> None:
    """Init rclpy, spin one node until Ctrl-C or shutdown, and clean up (Jazzy-safe)."""
    die_with_parent()              # never outlive the launcher, even a SIGKILLed one
    single_blas_thread()
    rclpy.init(args=sys.argv if args is None else args)
    node = None
    try:
        try:
            node = node_class()
        except (ValueError, OSError) as exc:   # a parameter that can never work, a port
            # already taken, a file it cannot read: say so, exit 2
            print(f"{node_class.__name__}: error: {exc}", file=sys.stderr)
            raise SystemExit(2) from None
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
