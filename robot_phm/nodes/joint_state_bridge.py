"""Joint-state bridge: /joint_states from the robot (simulated, ur_rtde, or the UR ROS driver),
trajectory commands to it, the robot's state and diagnostics.

Publishes sensor_msgs/JointState on /joint_states (UR joint names, kinematic order, stamped at
sample time, velocity filled), std_msgs/String JSON on /phm/robot_state, the controller's
conditions (joint temperatures, speed scaling, payload) as JSON on /phm/joint_conditions once a
second of sample time, /diagnostics; takes
trajectory_msgs/JointTrajectory on /phm/joint_trajectory (an empty one stops the arm). The
`pybullet` backend also publishes /clock and the simulation-only true target pose.
"""

from __future__ import annotations

import json
from collections import deque

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, Temperature
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from ..io import topics
from ..io.config_file import config_path
from ..io.messages import (diagnostic_status, joint_order, joint_state, joint_trajectory,
                           pose_stamped, seconds_to_stamp, stamp_to_seconds, trajectory_points)
from ..io.samples import conditions_record
from ..io.topics import local
from .common import (JOINT_STREAM, LATCHED_LISTENER, DiagnosticsPublisher, GraphNode, declare,
                     declare_choice, declare_robot, node_label, now_seconds, run)

BACKENDS = ("pybullet", "rtde", "ros")
UR_LINKS = ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link",
            "wrist_3_link")          # ur_modern_driver's temperature frames: each joint's link


class JointStateBridge(GraphNode):
    def __init__(self, **kwargs):
        super().__init__("joint_state_bridge", **kwargs)
        self.backend_name = declare_choice(self, "backend", "pybullet", BACKENDS, "robot source")
        robot, self.robot = declare_robot(self)
        self.prefix = declare(self, "joint_prefix", "", "prefix of the published joint names")
        self.rate = declare(self, "rate", 125.0, "joint state rate (Hz; the sim's step rate)")
        self.hardware_id = declare(self, "hardware_id", f"{self.robot.name}-sim",
                                   "diagnostics hardware_id")
        self.names = [self.prefix + n for n in self.robot.joint_names]
        self.joint_pub = self.create_publisher(JointState, local(topics.JOINT_STATES), JOINT_STREAM)
        self.state_pub = self.create_publisher(String, local(topics.ROBOT_STATE), 10)
        self.conditions_pub = self.create_publisher(String, local(topics.JOINT_CONDITIONS), 10)
        self.conditions_period = declare(self, "conditions_period", 1.0,
                                         "joint conditions period (s of sample time)")
        self.conditions: dict | None = None       # the latest published
        self.create_subscription(JointTrajectory, local(topics.JOINT_COMMAND), self._on_command, 10)
        self.published = deque(maxlen=500)        # sample stamps, for the rate
        self.last_stamp = -np.inf
        self.counts = {"commands": 0, "refused": 0, "stops": 0}
        self.last_refusal = ""
        self.backend = None
        getattr(self, f"_start_{self.backend_name}")()
        self.create_timer(0.1, self._publish_state)
        self.diagnostics = DiagnosticsPublisher(self, self._statuses)
        self.get_logger().info(f"ready: {self.backend_name} backend, {robot} "
                               f"({self.robot.n_joints} joints), {self.rate:g} Hz")

    # --- backends -------------------------------------------------------------------------
    def _start_pybullet(self) -> None:
        from ..planning.cell import load_cell
        from ..sim.backend import SimBackend
        from ..sim.cell import SimCell
        from ..sim.truth import load_sim_truth

        cell = load_cell(declare(self, "cell_file", str(config_path("ur3_cell.yaml")),
                                 "cell YAML (robot, table, rig placement, target)"))
        if cell.robot.chain_digest != self.robot.chain_digest:
            raise ValueError(f"parameter cell_file: a cell of the {cell.robot.source}, the robot "
                             f"parameter names the {self.robot.source}")
        truth = load_sim_truth(declare(self, "truth_file", str(config_path("sim_truth.yaml")),
                                       "hidden truth YAML (joint errors, wear, noise)"), cell)
        ur_home = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]
        home = declare(self, "home", [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0],
                       "initial joints (rad; default UR's home, for another arm every joint at 0)")
        if not self.robot.is_ur and list(home) == ur_home:     # not given: the other arm's 0
            home = np.clip(0.0, self.robot.lower, self.robot.upper).tolist()
        if len(home) != self.robot.n_joints:
            raise ValueError(f"parameter home: {len(home)} joints, the {self.robot.name} has "
                             f"{self.robot.n_joints}")
        scale = declare(self, "time_scale", 1.0, "simulated seconds per wall second")
        truth_every = max(1, round(self.rate / declare(self, "truth_rate", 25.0,
                                                       "true target pose rate (Hz, sim)")))
        # Every node on simulated time handles each /clock message in Python: keep it modest.
        self.clock_every = max(1, round(self.rate / declare(self, "clock_rate", 50.0,
                                                            "/clock rate (Hz, sim)")))
        sim = SimCell(cell, truth, rate=self.rate, home=home,
                      seed=declare(self, "seed", 0, "encoder noise seed"),
                      start_time=declare(self, "start_time", 0.0, "simulated time at start (s); "
                                         "wear follows it"))
        self.backend = SimBackend(sim, scale, truth_every)
        if truth.hours_per_loop > 0:            # the arm ages between loops (a demo's truth)
            self.loops_heard: set = set()
            self.create_subscription(String, local(topics.LOOP_STATUS), self._on_loop_status,
                                     LATCHED_LISTENER)
        self.clock_pub = self.create_publisher(Clock, local(topics.CLOCK), 10)
        self.truth_pub = self.create_publisher(PoseStamped, local(topics.SIM_TRUE_TARGET_POSE),
                                               qos_profile_sensor_data)
        self.create_timer(min(0.004, 1.0 / self.rate / scale), self._poll)

    def _on_loop_status(self, msg: String) -> None:
        try:
            info = json.loads(msg.data)
        except ValueError:
            self._bad_input("loop status is not JSON")
            return
        if not isinstance(info, dict):
            self._bad_input("loop status is not a JSON object")
            return
        loop_id = info.get("loop_id")
        if info.get("event") in ("complete", "aborted") and loop_id not in self.loops_heard:
            self.loops_heard.add(loop_id)
            self.backend.sim.loops_ended += 1

    def _start_rtde(self) -> None:
        from ..io.ur_rtde_client import RtdeRobot

        if not self.robot.is_ur:
            raise ValueError(f"parameter backend: rtde drives UR arms; the {self.robot.name} "
                             "needs the ros backend (its driver's joint states and trajectories)")
        self.backend = RtdeRobot(
            declare(self, "robot_ip", "192.168.1.10", "controller address"),
            frequency=declare(self, "rtde_frequency", 125.0, "RTDE rate: 125 (CB3), 500 (e-Series)"),
            control=declare(self, "control", True, "send motions (RTDEControlInterface)"),
            robot=self.robot,
            joint_speed=declare(self, "joint_speed", 1.05, "moveJ speed (rad/s)"),
            joint_acceleration=declare(self, "joint_acceleration", 1.4, "moveJ acceleration"),
            linear_speed=declare(self, "linear_speed", 0.25, "moveL speed (m/s)"),
            linear_acceleration=declare(self, "linear_acceleration", 1.2, "moveL acceleration"),
            clock=lambda: now_seconds(self))
        self.create_timer(0.5 / self.rate, self._poll)

    def _start_ros(self) -> None:
        self.driver_prefix = declare(self, "driver_prefix", "", "the driver's joint name prefix")
        self.driver_command = self.create_publisher(JointTrajectory, declare(
            self, "driver_command_topic", local(topics.UR_DRIVER_COMMAND),
            "the driver's trajectory topic"), 10, external=True)
        self.driver_state = {"connected": False, "mode": "UNKNOWN", "protective_stop": False,
                             "emergency_stop": False, "moving": False}
        self.create_subscription(JointState, declare(
            self, "driver_joint_states_topic", "/ur/joint_states", "the driver's joint states "
            "(remap it away from /joint_states)"), self._on_driver_joints, qos_profile_sensor_data,
            external=True)
        # The official UR drivers publish no joint temperatures; a driver (or node) that does,
        # as sensor_msgs/Temperature per joint, is named here.
        temperature_topic = declare(self, "driver_temperature_topic", "",
                                    "sensor_msgs/Temperature per joint (frame_id: the joint "
                                    "or its link); empty: the driver publishes none")
        self.driver_temperatures = np.full(self.robot.n_joints, np.nan)
        if temperature_topic:
            # one message per joint, in a burst: a queue for several bursts
            self.create_subscription(Temperature, temperature_topic, self._on_driver_temperature,
                                     QoSProfile(depth=8 * self.robot.n_joints,
                                                reliability=ReliabilityPolicy.BEST_EFFORT),
                                     external=True)

    def _on_driver_joints(self, msg: JointState) -> None:
        try:
            order = joint_order(msg.name, self.robot.joint_names, self.driver_prefix)
        except ValueError as exc:
            self._bad_input(f"driver joint states: {exc}")
            return
        q = np.array(msg.position)[order]
        qd = np.array(msg.velocity)[order] if len(msg.velocity) == len(msg.name) \
            else np.zeros(len(q))
        self.driver_state.update(connected=True, mode="RUNNING",
                                 moving=bool(np.max(np.abs(qd)) > 1e-3))
        self._publish_joints(stamp_to_seconds(msg.header.stamp), q, qd)

    def _on_driver_temperature(self, msg: Temperature) -> None:
        """One joint's temperature (sensor_msgs/Temperature, degC) as ur_modern_driver sent
        them: frame_id the joint's name (with the driver's prefix) or, on a UR, its link's."""
        name = msg.header.frame_id
        for names in (self.robot.joint_names, UR_LINKS if self.robot.is_ur else ()):
            keys = [self.driver_prefix + n for n in names]
            if name in keys:
                self.driver_temperatures[keys.index(name)] = float(msg.temperature)
                break
        else:
            self._bad_input(f"driver temperature of an unknown frame {name!r}")
            return
        if np.all(np.isfinite(self.driver_temperatures)):
            self._conditions(stamp_to_seconds(msg.header.stamp), self.driver_temperatures)

    # --- common ---------------------------------------------------------------------------
    def _poll(self) -> None:
        for sample in self.backend.poll():
            self._publish_joints(sample.stamp, sample.q, sample.qd)
            if sample.temperatures is not None:
                self._conditions(sample.stamp, sample.temperatures, sample.speed_scaling,
                                 sample.payload_kg)
            if self.backend_name == "pybullet":
                tick = round(sample.stamp * self.rate)
                if tick % self.clock_every == 0:
                    self.clock_pub.publish(Clock(clock=seconds_to_stamp(sample.stamp)))
                if sample.true_camera_from_target is not None:
                    self.truth_pub.publish(pose_stamped(sample.true_camera_from_target,
                                                        sample.stamp, topics.LEFT_OPTICAL_FRAME))

    def _publish_joints(self, stamp: float, q: np.ndarray, qd: np.ndarray) -> None:
        if stamp <= self.last_stamp:
            self._bad_input("joint sample stamp not increasing")
            return
        self.last_stamp = stamp
        self.published.append(stamp)
        self.joint_pub.publish(joint_state(stamp, self.names, q, qd))

    def _conditions(self, stamp: float, temperatures, speed_scaling=None,
                    payload_kg=None) -> None:
        """Publish the controller's conditions once a conditions_period of sample time (at
        once when its clock stepped back: a restarted controller or simulation)."""
        if self.conditions is not None and \
                0.0 <= stamp - self.conditions["stamp"] < self.conditions_period:
            return
        try:
            record = conditions_record({"stamp": stamp, "joint_temperatures_c": np.round(
                np.asarray(temperatures, dtype=float), 3).tolist()}, self.robot.n_joints)
        except ValueError as exc:
            self._bad_input(str(exc))
            return
        # what the controller has none of goes out as null
        self.conditions = {**record, "speed_scaling": speed_scaling, "payload_kg": payload_kg}
        self.conditions_pub.publish(String(data=json.dumps(self.conditions)))

    def _on_command(self, msg: JointTrajectory) -> None:
        if not msg.points:
            self.counts["stops"] += 1
            if self.backend_name == "ros":
                self.driver_command.publish(msg)
            else:
                self.backend.stop()
            return
        try:
            points, times = trajectory_points(msg, self.robot.joint_names, self.prefix)
        except ValueError as exc:
            self._refuse(f"bad trajectory: {exc}")
            return
        outside = ~self.robot.within_limits(points, 1e-9)
        if outside.any():
            i = int(np.argmax(outside))
            reason = (f"point {i} is outside the {self.robot.name}'s joint limits: "
                      f"{np.round(points[i], 3).tolist()}")
        elif self.backend_name == "ros":
            reason = None
            self.driver_command.publish(joint_trajectory(
                [self.driver_prefix + n for n in self.robot.joint_names], points, times))
        else:
            reason = self.backend.command(points, times)
        if reason:
            self._refuse(reason)
        else:
            self.counts["commands"] += 1

    def _refuse(self, reason: str) -> None:
        self.counts["refused"] += 1
        self.last_refusal = reason
        self.get_logger().warning(f"command refused: {reason}")

    def _bad_input(self, reason: str) -> None:
        key = f"bad input {reason}"
        self.counts[key] = self.counts.get(key, 0) + 1

    def _state(self) -> dict:
        state = self.driver_state if self.backend_name == "ros" else self.backend.state()
        return {**state, "backend": self.backend_name, "commands_accepted": self.counts["commands"],
                "commands_refused": self.counts["refused"], "last_refusal": self.last_refusal,
                "stamp": self.last_stamp if np.isfinite(self.last_stamp) else None}

    def _publish_state(self) -> None:
        self.state_pub.publish(String(data=json.dumps(self._state())))

    def _rate(self) -> float:
        stamps = np.array(self.published)
        return (len(stamps) - 1) / np.ptp(stamps) if len(stamps) > 2 and np.ptp(stamps) > 0 else 0.0

    def _statuses(self):
        state = self._state()
        rate = self._rate()
        values = {"joint_state_rate_hz": rate, "connected": state["connected"],
                  "robot_mode": state["mode"], "protective_stop": state["protective_stop"],
                  "emergency_stop": state["emergency_stop"], "moving": state.get("moving", False),
                  **self.counts, "last_refusal": self.last_refusal,
                  "joint_temperatures_c": (
                      self.conditions["joint_temperatures_c"] if self.conditions else
                      "none: the UR driver publishes no joint temperatures (set "
                      "driver_temperature_topic, or use the rtde backend)"
                      if self.backend_name == "ros" else "none yet")}
        if not state["connected"]:
            level, message = "ERROR", "not connected to the robot"
        elif state["emergency_stop"] or state["protective_stop"]:
            level = "ERROR"
            message = "emergency stop" if state["emergency_stop"] else (
                f"protective stop {state.get('protective_stop_reason', '')}".strip())
        elif not self.published:
            level, message = "STALE", "no joint samples yet"
        elif rate < 0.8 * self.rate and self.backend_name != "ros":
            level, message = "WARN", f"joint states at {rate:.0f} Hz < {self.rate:.0f} Hz"
        else:
            level, message = "OK", f"{state['mode']}, {rate:.0f} Hz"
        yield diagnostic_status(f"{node_label(self)}: robot", level, message, self.hardware_id,
                                values)

    def destroy_node(self):
        if self.backend is not None and hasattr(self.backend, "close"):
            self.backend.close()
            self.backend = None
        return super().destroy_node()


def main(args=None) -> None:
    run(JointStateBridge, args)


if __name__ == "__main__":
    main()
