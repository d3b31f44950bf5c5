"""Hidden truth of the simulated cell: joint errors (with wear), encoder noise, backlash,
and the true camera and target transforms. Loaded from a robot_phm.sim_truth YAML file."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..io.config_file import ConfigError, load_yaml
from ..kinematics.se3 import make_transform, so3_exp
from ..model import ERROR_COMPONENTS, JointErrorModel, ParameterLayout
from ..planning.cell import Cell
from .synthetic import realistic_truth
from .thermal import ThermalTruth, load_thermal

SIM_TRUTH_FORMAT = "robot_phm.sim_truth"


def _perturb(transform: np.ndarray, twist) -> np.ndarray:
    """Return transform with a small (dx, dy, dz, rx, ry, rz) applied on the left (m, rad)."""
    twist = np.asarray(twist, dtype=float)
    return make_transform(so3_exp(twist[3:]), twist[:3]) @ transform


@dataclass(frozen=True)
class SimTruth:
    """What the monitor must find: coefficients now, their drift, and the sensor imperfections.

    coefficients and wear_per_1000h: (n, 6, K+1) in the layout's units (m, rad). Operating hours
    advance with simulated time and, optionally, by hours_per_loop at the end of each assessment
    loop: hours = start_hours + hours_per_sim_second * t + hours_per_loop * loops_ended. The
    second is how a demo shows months of wear in minutes without the arm wearing during a loop
    (a plant's loops are hours apart; a few minutes of a loop wear it by nothing).

    thermal: how the arm warms and what that does (sim/thermal.py); the coefficients hold with
    every joint at thermal.reference_c, and model(..., temperatures=T) adds the thermal part.
    """

    layout: ParameterLayout
    coefficients: np.ndarray
    wear_per_1000h: np.ndarray
    camera_from_base: np.ndarray
    flange_from_target: np.ndarray
    encoder_noise: float = 2e-5
    backlash: np.ndarray = field(default_factory=lambda: np.zeros(6))
    start_hours: float = 0.0
    hours_per_sim_second: float = 0.0
    hours_per_loop: float = 0.0
    thermal: ThermalTruth | None = None

    def hours(self, t: float, loops_ended: int = 0) -> float:
        return self.start_hours + self.hours_per_sim_second * t + self.hours_per_loop * loops_ended

    def model(self, robot, t: float = 0.0, loops_ended: int = 0,
              temperatures=None) -> JointErrorModel:
        """Return the true model at simulated time t (s), after loops_ended assessment loops,
        with the joints at `temperatures` (n,) degC (None: at the thermal reference)."""
        c = self.coefficients + self.wear_per_1000h * (self.hours(t, loops_ended) / 1000.0)
        if self.thermal is not None and temperatures is not None:
            c = c + self.thermal.increment(robot, self.layout, temperatures)
        return JointErrorModel(robot, self.layout, c, self.camera_from_base,
                               self.flange_from_target)


def _coefficient_table(section, layout: ParameterLayout, key: str) -> np.ndarray:
    out = np.zeros(layout.coefficient_shape)
    if not section.has(key):
        return out
    table = section.section(key)
    for joint_key in table.data:
        if not (isinstance(joint_key, str) and joint_key.startswith("joint")
                and joint_key[5:].isdigit() and 1 <= int(joint_key[5:]) <= layout.n_joints):
            raise ConfigError(f"{table.where}: {joint_key!r} is not joint1..joint{layout.n_joints}")
        joint = table.section(joint_key)
        for comp in joint.data:
            if comp not in ERROR_COMPONENTS:
                raise ConfigError(f"{joint.where}: {comp!r} is not one of "
                                  f"{', '.join(ERROR_COMPONENTS)}")
            values = joint.array(comp).reshape(-1)
            if values.size > layout.n_terms:
                raise ConfigError(f"{joint.where}.{comp}: {values.size} Chebyshev terms, the "
                                  f"order is {layout.order} ({layout.n_terms} terms)")
            out[int(joint_key[5:]) - 1, ERROR_COMPONENTS.index(comp), :values.size] = values
    return out


def load_sim_truth(path, cell: Cell) -> SimTruth:
    """Return the truth described by a robot_phm.sim_truth file for this cell."""
    doc = load_yaml(path, SIM_TRUTH_FORMAT)
    order = doc.integer("order", 2, minimum=0)
    n = cell.robot.n_joints
    limits = np.radians(doc.array("joint_range_deg", (n, 2), default=np.column_stack(
        [np.degrees(cell.robot.lower), np.degrees(cell.robot.upper)])))
    layout = ParameterLayout.from_range(order, limits[:, 0], limits[:, 1])
    coefficients = _coefficient_table(doc, layout, "joint_errors")
    if doc.has("random_errors"):
        rand = doc.section("random_errors")
        coefficients = coefficients + realistic_truth(
            cell.robot, layout, seed=rand.integer("seed", 0),
            scale=rand.number("scale", 1.0, minimum=0.0)).joint_error_coefficients
    backlash = doc.array("backlash_rad", (n,), default=np.zeros(n))
    if np.any(backlash < 0):
        raise ConfigError(f"{path}: backlash_rad must be >= 0")
    hours = doc.section("operating_hours", {})
    return SimTruth(
        layout, coefficients, _coefficient_table(doc, layout, "wear_per_1000h"),
        _perturb(cell.camera_from_base, doc.array("camera_offset", (6,), default=np.zeros(6))),
        _perturb(cell.target.flange_from_target, doc.array("target_offset", (6,),
                                                            default=np.zeros(6))),
        doc.number("encoder_noise_rad", 2e-5, minimum=0.0), backlash,
        hours.number("start", 0.0, minimum=0.0), hours.number("per_sim_second", 0.0, minimum=0.0),
        hours.number("per_loop", 0.0, minimum=0.0),
        load_thermal(doc.section("thermal"), n) if doc.has("thermal") else None)
