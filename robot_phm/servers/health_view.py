"""The health figures per robot, as plant dashboards show them, gathered from the diagnostics.

The estimator publishes everything a dashboard needs as DiagnosticStatus values (strings):
`<node>: positional accuracy`, `<node>: joint N`, `<node>: measurement`, `<node>: trend`,
`<node>: active model`, `<node>: check`, `<node>: conditions`, with
the robot id as hardware_id. HealthBoard turns a stream of such statuses into one typed,
SI-unit view per robot; the OPC UA server, the Prometheus exporter and the Foxglove bridge all
serve that view, so they show the same numbers. No ROS here: nodes/ feeds it.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
JOINTS = range(1, 7)

# (field, diagnostic value key, unit) of the accuracy figures.
ACCURACY = [("mean_position_error", "mean_error_m", "m"),
            ("std_position_error", "std_error_m", "m"), ("max_position_error", "max_error_m", "m"),
            ("mean_orientation_error", "mean_orientation_error_rad", "rad"),
            ("std_orientation_error", "std_orientation_error_rad", "rad"),
            ("max_orientation_error", "max_orientation_error_rad", "rad"),
            ("chi2_per_dof", "chi2_per_dof", ""), ("poses", "poses", ""),
            ("last_assessment_time", "assessment_time", "s")]
JOINT = [("mean_tcp_error", "mean_tcp_error_m", "m"), ("max_tcp_error", "max_tcp_error_m", "m"),
         ("max_orientation_error", "max_orientation_error_rad", "rad"), ("share", "share", "")]
CHANGE = [("p_value", "change_p_value", ""), ("size_rms", "change_size_rms_m", "m"),
          ("size_rms_low", "change_size_rms_low_m", "m"),
          ("size_rms_high", "change_size_rms_high_m", "m"),
          ("statistic", "change_statistic", ""), ("dof", "change_dof", ""),
          ("cause_joint", "change_cause_joint", ""), ("rig_p_value", "rig_p_value", ""),
          ("drift_p_value", "drift_p_value", "")]
LIFE = [("hours_to_threshold", "hours_to_threshold", "h"),
        ("hours_to_threshold_low", "hours_to_threshold_low", "h"),
        ("hours_to_threshold_high", "hours_to_threshold_high", "h")]
INPUTS = [("joint_age", "joint_age_s", "s"), ("camera_age", "camera_age_s", "s"),
          ("frames", "frames", ""), ("windows", "windows", "")]
# The robot's active model (the one compensation uses): which assessment's, how old.
ACTIVE = [("assessment_id", "assessment_id", ""), ("age", "age_s", "s")]
# The latest check loop against the active model (assessment.check).
CHECK = [("p_value", "check_p_value", ""), ("rig_p_value", "check_rig_p_value", ""),
         ("poses", "check_poses", ""), ("against_assessment", "check_against_assessment", ""),
         ("detectable_95", "check_detectable_95_m", "m"),
         ("cause_joint", "check_cause_joint", "")]

# The latest loop's conditions (assessment.thermal): the controller's joint temperatures, how
# fast they changed, the thermal part its change test left out, its figure at 20 degC.
CONDITIONS = [*[(f"temperature_j{j}", f"temp_j{j}_c", "degC") for j in JOINTS],
              ("temperature_rate_max", "temp_rate_max_k_per_h", "K/h"),
              ("ambient", "ambient_c", "degC"), ("thermal_part", "thermal_part_m", "m"),
              ("mean_error_at_20c", "mean_error_at_20c_m", "m"),
              ("speed_scaling", "speed_scaling_mean", ""), ("payload", "payload_kg", "kg")]


def _number(text) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


@dataclass
class RobotHealth:
    """One robot's figures; numbers are float (nan when not known yet), SI units."""

    robot_id: str
    level: int = 3
    message: str = "no diagnostics yet"
    accuracy: dict = field(default_factory=lambda: {k: math.nan for k, _, _ in ACCURACY})
    joints: dict = field(default_factory=lambda: {
        j: {**{k: math.nan for k, _, _ in JOINT}, "dominant_component": "", "level": 3}
        for j in JOINTS})
    change: dict = field(default_factory=lambda: {**{k: math.nan for k, _, _ in CHANGE},
                                                  "cause_component": "", "rig_moved": False,
                                                  "level": 3, "message": ""})
    life: dict = field(default_factory=lambda: {k: math.nan for k, _, _ in LIFE})
    inputs: dict = field(default_factory=lambda: {**{k: math.nan for k, _, _ in INPUTS},
                                                  "level": 3, "message": "", "bad_inputs": 0})
    active_model: dict = field(default_factory=lambda: {
        **{k: math.nan for k, _, _ in ACTIVE}, "checks_passed": False, "decided_by": "",
        "message": "no diagnostics yet"})
    check: dict = field(default_factory=lambda: {**{k: math.nan for k, _, _ in CHECK},
                                                 "loop_id": "", "level": 3,
                                                 "message": "no check loop yet"})
    conditions: dict = field(default_factory=lambda: {
        **{k: math.nan for k, _, _ in CONDITIONS}, "warming": False,
        "message": "no conditions yet"})
    statuses: dict = field(default_factory=dict)      # part -> (level, message)

    @property
    def level_name(self) -> str:
        return LEVELS.get(self.level, "STALE")


class HealthBoard:
    """Collect estimator statuses into RobotHealth per robot id; safe across threads."""

    def __init__(self, estimator_name: str = "health_estimator"):
        self.estimator_name = estimator_name
        self.robots: dict[str, RobotHealth] = {}
        self.lock = threading.Lock()
        self.ignored = 0                       # statuses that were not the estimator's

    def update(self, name: str, level: int, message: str, hardware_id: str,
               values: dict[str, str]) -> str | None:
        """Take one DiagnosticStatus; return the robot id it updated, or None if not ours."""
        # "health_estimator: trend", or "cell_a/health_estimator: trend" in a namespace: the
        # robots of several cells are kept apart by their ids (hardware_id), not by the names.
        node, _, part = name.partition(": ")
        if node.rsplit("/", 1)[-1] != self.estimator_name or not part or not hardware_id:
            self.ignored += 1
            return None
        with self.lock:
            robot = self.robots.setdefault(hardware_id, RobotHealth(hardware_id))
            robot.statuses[part] = (int(level), message)
            if part == "positional accuracy":
                for key, source, _ in ACCURACY:
                    robot.accuracy[key] = _number(values.get(source))
            elif part.startswith("joint "):
                number = part[len("joint "):].strip()
                joint = int(number) if number.isdigit() else None
                if joint in robot.joints:
                    row = robot.joints[joint]
                    for key, source, _ in JOINT:
                        row[key] = _number(values.get(source))
                    row["dominant_component"] = values.get("dominant_component", "")
                    row["level"] = int(level)
            elif part == "trend":
                for key, source, _ in CHANGE:
                    robot.change[key] = _number(values.get(source))
                robot.change["cause_component"] = values.get("change_cause_component", "")
                robot.change["rig_moved"] = values.get("rig_moved") == "true"
                robot.change["level"], robot.change["message"] = int(level), message
                for key, source, _ in LIFE:
                    robot.life[key] = _number(values.get(source))
            elif part == "active model":
                for key, source, _ in ACTIVE:
                    robot.active_model[key] = _number(values.get(source))
                robot.active_model["checks_passed"] = values.get("checks_passed") == "true"
                robot.active_model["decided_by"] = values.get("decided_by", "")
                robot.active_model["message"] = message
            elif part == "check":
                for key, source, _ in CHECK:
                    robot.check[key] = _number(values.get(source))
                robot.check["loop_id"] = values.get("check_loop_id", "")
                robot.check["level"], robot.check["message"] = int(level), message
            elif part == "conditions":
                for key, source, _ in CONDITIONS:
                    robot.conditions[key] = _number(values.get(source))
                robot.conditions["warming"] = values.get("warming") == "true"
                robot.conditions["message"] = message
            elif part == "measurement":
                for key, source, _ in INPUTS:
                    robot.inputs[key] = _number(values.get(source))
                robot.inputs["bad_inputs"] = int(sum(_number(v) for k, v in values.items()
                                                     if k.startswith("bad input ")))
                robot.inputs["level"], robot.inputs["message"] = int(level), message
            # The overall level is the worst part's (STALE counts as worst but one: an ERROR
            # of a known part outranks not knowing another).
            rank = {0: 0, 1: 1, 3: 2, 2: 3}
            worst_part, (worst, text) = max(robot.statuses.items(),
                                            key=lambda kv: rank.get(kv[1][0], 2))
            robot.level = worst
            if worst == 0:
                text = robot.statuses.get("positional accuracy", (0, text))[1]
            robot.message = text if worst == 0 else f"{worst_part}: {text}"
        return hardware_id

    def snapshot(self) -> dict[str, RobotHealth]:
        """Return a copy of every robot's figures (for a server thread to read at leisure)."""
        import copy

        with self.lock:
            return copy.deepcopy(self.robots)
