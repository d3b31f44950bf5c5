"""The simulated arm's thermal state: how its joints warm, the room's day, what that does to the
chain (model/thermal.py's effects with the truth's own sensitivities).

Each joint's temperature T_j follows a first-order law towards the room's temperature plus a rise
that its work drives:
    dT_j/dt = (ambient(t) + holding_j powered + rise_j duty_j(t) - T_j) / time_constant_j
duty_j in [0, 1]: the joint's share of its rated speed (the simulated cell: |qd_j| / max speed,
averaged over the last second; the bench's plant day: 1 in production, 0 at a break). A
powered arm holding against gravity warms by holding_j (its motors carry the load). The room
follows a day: ambient_c + ambient_swing_k cos(2 pi (hour - ambient_peak_hour) / 24).

Defaults: a UR3-sized arm warming by 10-20 K in an hour or two of work (time constants 25-45
min), aluminium links (23e-6 per kelvin) and zero turns of about a microradian per kelvin.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..io.config_file import ConfigError
from ..model.thermal import thermal_increment

DEFAULT_TIME_CONSTANT_S = (2700.0, 2700.0, 2400.0, 1800.0, 1500.0, 1500.0)
DEFAULT_RISE_K = (10.0, 18.0, 15.0, 10.0, 8.0, 8.0)
DEFAULT_HOLDING_K = (1.0, 4.0, 3.0, 1.0, 0.5, 0.5)
DEFAULT_EXPANSION = (23.4e-6, 22.7e-6, 23.2e-6, 23.6e-6, 22.4e-6, 23.0e-6)
DEFAULT_ZERO_OFFSET = (1.0e-6, -1.5e-6, 0.8e-6, 0.5e-6, -0.7e-6, 0.3e-6)


def _per_joint(values, n: int) -> np.ndarray:
    """Return values (n,): the UR-sized defaults have 6; a 7-joint arm repeats the last."""
    v = np.asarray(values, dtype=float).reshape(-1)
    return v[:n] if len(v) >= n else np.r_[v, np.full(n - len(v), v[-1])]


@dataclass(frozen=True)
class ThermalTruth:
    """What warms the simulated arm and what warming does to it (see module). Temperatures in
    degC, rises in K, time constants in s, expansion in 1/K, zero offsets in rad/K."""

    n_joints: int = 6
    time_constant_s: np.ndarray = field(default=None)
    rise_k: np.ndarray = field(default=None)
    holding_k: np.ndarray = field(default=None)
    expansion_per_k: np.ndarray = field(default=None)
    zero_offset_rad_per_k: np.ndarray = field(default=None)
    ambient_c: float = 20.0
    ambient_swing_k: float = 0.0
    ambient_peak_hour: float = 15.0
    start_hour: float = 6.0              # the hour of the day at simulated time 0
    time_scale: float = 1.0              # thermal seconds per simulated second (a demo's hours)
    sensor_noise_k: float = 0.05         # the controller's reading, per joint and sample
    reference_c: float = 20.0            # the truth's coefficients hold with every joint here

    def __post_init__(self):
        n = self.n_joints
        for name, default in (("time_constant_s", DEFAULT_TIME_CONSTANT_S),
                              ("rise_k", DEFAULT_RISE_K), ("holding_k", DEFAULT_HOLDING_K),
                              ("expansion_per_k", DEFAULT_EXPANSION),
                              ("zero_offset_rad_per_k", DEFAULT_ZERO_OFFSET)):
            value = getattr(self, name)
            object.__setattr__(self, name, _per_joint(default if value is None else value, n))
        if np.any(self.time_constant_s <= 0):
            raise ConfigError(f"thermal.time_constant_s must be > 0, got {self.time_constant_s}")
        if self.time_scale <= 0:
            raise ConfigError(f"thermal.time_scale must be > 0, got {self.time_scale}")

    @property
    def theta(self) -> np.ndarray:
        """The sensitivity in model/thermal.py's order: expansions, then zero offsets."""
        return np.r_[self.expansion_per_k, self.zero_offset_rad_per_k]

    def increment(self, robot, layout, temperatures) -> np.ndarray:
        """Return the coefficient increment (layout's shape) of the joints at `temperatures`
        (n,) degC against the truth's reference: what warming does to the chain."""
        return thermal_increment(robot, layout, self.theta,
                                 np.asarray(temperatures, float) - self.reference_c)

    def ambient(self, hour) -> np.ndarray:
        """Return the room's temperature (degC) at hours of the day."""
        return self.ambient_c + self.ambient_swing_k * np.cos(
            2 * np.pi * (np.asarray(hour, float) - self.ambient_peak_hour) / 24.0)

    def hour(self, t: float) -> float:
        """Return the hour of the day at simulated time t (s)."""
        return self.start_hour + t * self.time_scale / 3600.0

    def cold(self, hour: float = None) -> np.ndarray:
        """Return the joints' temperatures (n,) of an arm that stood unpowered overnight."""
        return np.full(self.n_joints, float(self.ambient(self.start_hour if hour is None
                                                         else hour)))

    def step(self, temperatures, dt: float, hour: float, duty, powered: bool = True
             ) -> np.ndarray:
        """Return the joints' temperatures dt thermal seconds on, with the duty (n,) or scalar
        and the room held at its value at `hour` over the step (exact for a constant drive)."""
        target = self.ambient(hour) + (self.holding_k if powered else 0.0) \
            + self.rise_k * np.asarray(duty, float)
        decay = np.exp(-dt / self.time_constant_s)
        return target + (np.asarray(temperatures, float) - target) * decay


def load_thermal(section, n_joints: int) -> ThermalTruth:
    """Return the thermal truth of a sim_truth file's `thermal:` section (io.config_file)."""
    def arr(key):
        return section.array(key, (n_joints,)) if section.has(key) else None

    return ThermalTruth(
        n_joints, arr("time_constant_s"), arr("rise_k"), arr("holding_k"),
        arr("expansion_per_k"), arr("zero_offset_rad_per_k"),
        section.number("ambient_c", 20.0), section.number("ambient_swing_k", 0.0, minimum=0.0),
        section.number("ambient_peak_hour", 15.0), section.number("start_hour", 6.0),
        section.number("time_scale", 1.0, minimum=1e-9),
        section.number("sensor_noise_k", 0.05, minimum=0.0),
        section.number("reference_c", 20.0))
