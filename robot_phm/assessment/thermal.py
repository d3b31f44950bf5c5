"""Like with like: loops compared at one temperature, the thermal part identified and carried.

A loop's fit holds at the temperatures its joints had (its conditions' mean). The thermal model
(model/thermal.py) moves a fit to other temperatures by J(dT) theta, linear in the sensitivity
theta (2n: each link's expansion, each joint's zero turn per kelvin).

- `thermal_pooled` pools a baseline's loops and identifies theta from them at once: each loop i's
  parameters are d + J(T_i - T_0) theta with its covariance, theta has the material's prior
  (ThermalSensitivity.prior); one linear least-squares problem in (d, theta). Loops at one
  temperature leave theta at its prior; loops across a warm-up determine it.
- `ThermalBaseline.at(T)` is that baseline as it would be at temperatures T, with the covariance
  of d + J(T - T_0) theta (d's, theta's and their cross terms): the change test compares a new
  loop with the baseline at the new loop's temperatures, and the thermal part's uncertainty is in
  the test's covariance.
- `referred` moves one fit to other temperatures (ISO 1's 20 degC, or the baseline's), adding
  J C_theta J' to its covariance: the figures reported at a reference temperature.
- `one_temperature` moves each pose's measurement of a loop to the loop's mean temperature
  before it is fitted: an arm warming during the loop otherwise changes under the fit.

Every increment is slid into the fit's gauge (change.in_gauge) so that pooling compares like
with like. The sensitivity identified from the baseline is treated as independent of each new
loop; the drift test refers its series to the baseline's temperature with the same theta (the
correlation that shared theta gives the series is not carried: stated in how-it-works.md).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from ..estimation.initial import initial_transforms
from ..estimation.measurements import Measurements
from ..kinematics.robots import RobotModel
from ..model import JointErrorModel, ParameterLayout
from ..model.gauge import gauge_indices, gauge_null_directions
from ..model.thermal import ThermalSensitivity, thermal_jacobian
from .accuracy import mean_tcp_change
from .change import Fit, in_gauge, pool_noise, tangent


def _jacobian(model: JointErrorModel, change) -> np.ndarray:
    """Return J(change) (P, 2n) in the model's gauge."""
    jac = thermal_jacobian(model.robot, model.layout, change)
    return in_gauge(jac, gauge_null_directions(model), gauge_indices(model.robot, model.layout))


@dataclass(frozen=True)
class ThermalBaseline:
    """A pooled baseline at the joints' temperatures `temperatures` (n,) degC, the sensitivity
    its loops (and the prior) gave, and the covariance between the two (P, 2n)."""

    fit: Fit
    temperatures: np.ndarray
    sensitivity: ThermalSensitivity
    cross: np.ndarray
    loops: int

    def at(self, temperatures) -> Fit:
        """Return the baseline as it would be at the joints' temperatures (n,) degC."""
        jac = _jacobian(self.fit.model, np.asarray(temperatures, float) - self.temperatures)
        cov = (self.fit.covariance + jac @ self.cross.T + self.cross @ jac.T
               + jac @ self.sensitivity.covariance @ jac.T)
        return replace(self.fit, model=self.fit.model.retract(jac @ self.sensitivity.theta),
                       covariance=(cov + cov.T) / 2)


def thermal_pooled(fits: list[Fit], temperatures, prior: ThermalSensitivity | None = None
                   ) -> ThermalBaseline:
    """Return the baseline of several loops of an unchanged arm and rig at their mean
    temperatures, with the thermal sensitivity they show (see module); temperatures (L, n)
    degC, each loop's joints' mean. One loop gives the loop and the prior."""
    if not fits:
        raise ValueError("thermal_pooled needs at least one fit")
    temps = np.asarray(temperatures, dtype=float)
    ref = fits[0].model
    layout, n = ref.layout, ref.robot.n_joints
    if temps.shape != (len(fits), n):
        raise ValueError(f"thermal_pooled needs {n} joint temperatures per fit "
                         f"({len(fits)} fits), got {temps.shape}")
    prior = prior or ThermalSensitivity.prior(n)
    mean = temps.mean(axis=0)
    gauge, nulls = gauge_indices(ref.robot, layout), gauge_null_directions(ref)
    free = np.flatnonzero(np.all([np.diag(f.covariance) > 0 for f in fits], axis=0))
    k = len(free)
    # theta = theta0 + S u with S the prior's root: u ~ N(0, I) a priori, and the normal
    # equations stay well scaled (metres and 1e-5 per kelvin alike).
    root = np.linalg.cholesky(prior.covariance)
    info = np.zeros((k + 2 * n, k + 2 * n))
    rhs = np.zeros(k + 2 * n)
    info[k:, k:] = np.eye(2 * n)
    for fit, t in zip(fits, temps):
        if fit.model.layout.n_parameters != layout.n_parameters:
            raise ValueError("thermal_pooled needs fits of one layout (order, compliance)")
        jac = in_gauge(thermal_jacobian(ref.robot, layout, t - mean), nulls, gauge)[free]
        delta = in_gauge(tangent(ref, fit.model), nulls, gauge)[free] - jac @ prior.theta
        a = np.c_[np.eye(k), jac @ root]
        w = np.linalg.inv(fit.covariance[np.ix_(free, free)])
        info += a.T @ w @ a
        rhs += a.T @ w @ delta
    cov = np.linalg.inv(info)
    cov = (cov + cov.T) / 2
    x = cov @ rhs
    step = np.zeros(layout.n_parameters)
    step[free] = x[:k]
    covariance = np.zeros((layout.n_parameters, layout.n_parameters))
    covariance[np.ix_(free, free)] = cov[:k, :k]
    cross = np.zeros((layout.n_parameters, 2 * n))
    cross[free] = cov[:k, k:] @ root.T
    theta = ThermalSensitivity(prior.theta + root @ x[k:], root @ cov[k:, k:] @ root.T)
    return ThermalBaseline(Fit(ref.retract(step), covariance, *pool_noise(fits)), mean, theta,
                           cross, len(fits))


def referred(fit: Fit, temperatures_from, temperatures_to,
             sensitivity: ThermalSensitivity) -> Fit:
    """Return a loop's fit at its joints' temperatures `temperatures_from` moved to
    `temperatures_to` (each (n,) degC), the sensitivity's uncertainty added."""
    jac = _jacobian(fit.model, np.asarray(temperatures_to, float)
                    - np.asarray(temperatures_from, float))
    cov = fit.covariance + jac @ sensitivity.covariance @ jac.T
    return replace(fit, model=fit.model.retract(jac @ sensitivity.theta),
                   covariance=(cov + cov.T) / 2)


def stored_fit_at(fit: Fit, summary: dict, temperatures, q_eval) -> tuple[Fit, dict]:
    """Return a stored model's fit (its summary's conditions and sensitivity: model.json's
    fit) moved to the joints' `temperatures` (n,) degC, and what was done: the temperatures from
    and to, where the sensitivity came from and the thermal part's mean TCP change over q_eval.
    The like-with-like step of `robot-phm compare` and of a check loop."""
    sens, source = stored_sensitivity(summary, fit.model.robot.n_joints)
    before, after = temperatures_of(summary), np.asarray(temperatures, dtype=float)
    info = {"from_temperature_c": before.round(3).tolist(),
            "temperature_c": after.round(3).tolist(), "sensitivity": source,
            "tcp_m": thermal_tcp_m(fit.model, before, after, sens, q_eval)}
    return referred(fit, before, after, sens), info


def model_at(model: JointErrorModel, temperatures_from, temperatures_to,
             sensitivity: ThermalSensitivity) -> JointErrorModel:
    """Return a model that holds at `temperatures_from` as it is at `temperatures_to` (each
    (n,) degC): what compensates the arm at its present temperature."""
    change = np.asarray(temperatures_to, float) - np.asarray(temperatures_from, float)
    return model.retract(thermal_jacobian(model.robot, model.layout, change)
                         @ sensitivity.theta)


def one_temperature(meas: Measurements, robot: RobotModel, temperatures,
                    sensitivity: ThermalSensitivity) -> Measurements:
    """Return a loop's measurements as they would have been at the loop's mean temperature:
    each pose i moved by what the thermal model predicts between its joints' temperatures
    temperatures[i] (n,) and the mean. The prediction runs on the nominal arm with the camera
    and target fitted to the loop (estimation.initial): the correction is first order in the
    thermal part, but it acts in the target's frame, which the camera and target fix."""
    temps = np.asarray(temperatures, dtype=float)
    if temps.shape != (len(meas), robot.n_joints):
        raise ValueError(f"one_temperature needs {robot.n_joints} joint temperatures per "
                         f"pose ({len(meas)} poses), got {temps.shape}")
    layout = ParameterLayout.from_range(0, meas.joints.min(axis=0) - 1e-3,
                                        meas.joints.max(axis=0) + 1e-3)
    model = JointErrorModel.nominal(robot, layout,
                                    *initial_transforms(robot, meas.joints, meas.measured))
    mean = temps.mean(axis=0)
    measured = np.array(meas.measured, dtype=float)
    for i, (q, t) in enumerate(zip(meas.joints, temps)):
        there = model.retract(thermal_jacobian(robot, layout, t - mean) @ sensitivity.theta)
        at_mean, at_t = model.camera_from_target(q), there.camera_from_target(q)
        if measured.ndim == 3:
            # measured_i ~ (camera-frame noise) at_t: moved to (noise) at_mean
            measured[i] = measured[i] @ np.linalg.inv(at_t) @ at_mean
        else:
            measured[i] = measured[i] + at_mean[:3, 3] - at_t[:3, 3]
    return replace(meas, measured=measured)


# A loop is comparable when no joint's temperature changes faster than this: 0.25 K over a
# 5-minute loop, which moves the UR3's upper arm (0.24 m, 23e-6/K) by 1.4 um, below twice the
# chain's noise per pose, even before one_temperature's correction.
RATE_LIMIT_K_PER_H = 3.0


def loop_conditions(meas: Measurements, rate_limit: float = RATE_LIMIT_K_PER_H) -> dict | None:
    """Return a loop's conditions from its readings' temperatures (None if it has none): per
    joint the mean (degC), the spread (max - min, K) and the rate of change (K/h, the slope
    over the stamps; None without stamps), the room's mean, and whether it was still warming
    (some joint faster than rate_limit)."""
    if meas.temperatures is None:
        return None
    t = meas.temperatures
    out = {"joint_temperature_c": t.mean(axis=0).round(3).tolist(),
           "joint_spread_k": np.ptp(t, axis=0).round(3).tolist(),
           "joint_rate_k_per_h": None, "fastest_rate_k_per_h": None,
           "ambient_c": None if meas.ambient is None else round(float(meas.ambient.mean()), 3),
           "rate_limit_k_per_h": rate_limit, "warming": False}
    if meas.stamps is not None and np.ptp(meas.stamps) > 0:
        hours = (meas.stamps - meas.stamps[0]) / 3600.0
        rate = np.polyfit(hours, t, 1)[0]
        fastest = int(np.argmax(np.abs(rate)))
        out.update({"joint_rate_k_per_h": rate.round(3).tolist(),
                    "fastest_rate_k_per_h": round(float(rate[fastest]), 3),
                    "fastest_joint": fastest + 1,
                    "warming": bool(abs(rate[fastest]) > rate_limit)})
    return out


def conditions_text(conditions: dict | None) -> str:
    """Return a loop's conditions in one line."""
    if not conditions:
        return "no temperatures recorded"
    temps = "/".join(f"{v:.1f}" for v in conditions["joint_temperature_c"])
    text = f"joints {temps} degC"
    if conditions.get("ambient_c") is not None:
        text += f", room {conditions['ambient_c']:.1f} degC"
    rate = conditions.get("fastest_rate_k_per_h")
    if rate is not None:
        text += f", fastest {rate:+.1f} K/h (joint {conditions['fastest_joint']})"
        if conditions["warming"]:
            text += (f": still warming (faster than {conditions['rate_limit_k_per_h']:g} K/h),"
                     " compared through the thermal model")
    return text


def thermal_tcp_m(model: JointErrorModel, temperatures_from, temperatures_to,
                  sensitivity: ThermalSensitivity, q_eval) -> float:
    """Return the thermal part of a change: the mean TCP (flange) position change (m) over
    q_eval that the thermal model predicts between two sets of joint temperatures, base and
    tool aligned as the figures are (what no loop sees is no change)."""
    return mean_tcp_change(model, model_at(model, temperatures_from, temperatures_to,
                                           sensitivity), q_eval)


def temperatures_of(summary: dict) -> np.ndarray | None:
    """Return a fit's joints' mean temperatures (degC) from its summary's conditions, or None."""
    conditions = (summary or {}).get("conditions")
    return None if not conditions else np.asarray(conditions["joint_temperature_c"], float)


def stored_sensitivity(summary: dict, n_joints: int) -> tuple[ThermalSensitivity, str]:
    """Return the thermal sensitivity a model's fit summary carries ("thermal", written by the
    estimator from its baseline's loops), else the material's prior; and which it is."""
    data = (summary or {}).get("thermal")
    if data:
        return ThermalSensitivity.from_dict(data), "its baseline's loops"
    return ThermalSensitivity.prior(n_joints), "the material's prior"


class TemperatureTrack:
    """The joints' temperatures as the controller reports them (/phm/joint_conditions), kept
    for the warm-up advice: how fast they change now, whether a loop now would be comparable,
    and how long the warm-up has still to go.

    The rate is the slope over the last `window_s`; where the fastest joint's rate falls, it
    falls as a first-order warm-up's does, r(t) = r0 exp(-t / tau): tau from the rate now and a
    window earlier, and the time until r < limit is tau ln(r / limit)."""

    def __init__(self, limit: float = RATE_LIMIT_K_PER_H, window_s: float = 600.0,
                 keep_s: float = 4 * 3600.0):
        self.limit, self.window_s, self.keep_s = float(limit), float(window_s), float(keep_s)
        self.stamps: deque = deque()
        self.temps: deque = deque()
        self.first: float | None = None          # when this series began (power on, a start)
        self.settled_at: float | None = None     # when it first became comparable
        self._looked = -np.inf
        self._advice: tuple[float, dict] | None = None   # (latest stamp, its advice)

    def add(self, stamp: float, temperatures) -> None:
        if self.stamps and stamp <= self.stamps[-1]:
            return
        if self.first is None:
            self.first = float(stamp)
        self.stamps.append(float(stamp))
        self.temps.append(np.asarray(temperatures, dtype=float))
        while self.stamps and self.stamps[0] < stamp - self.keep_s:
            self.stamps.popleft()
            self.temps.popleft()
        if self.settled_at is None and stamp - self._looked >= 0.01 * self.window_s:
            self._looked = stamp                 # when it first settles: the warm-up's length
            rate = self.rate()
            if rate is not None and np.abs(rate).max() <= self.limit:
                self.settled_at = float(stamp)

    def _slope(self, start: float, end: float) -> np.ndarray | None:
        t = np.array(self.stamps)
        inside = (t >= start) & (t <= end)
        if inside.sum() < 3 or np.ptp(t[inside]) < 0.5 * (end - start):
            return None
        temps = np.array(self.temps)[inside]
        return np.polyfit((t[inside] - t[inside][0]) / 3600.0, temps, 1)[0]

    def rate(self) -> np.ndarray | None:
        """Return each joint's rate of change (K/h) over the last window (None: too little)."""
        if not self.stamps:
            return None
        now = self.stamps[-1]
        return self._slope(now - self.window_s, now)

    def advice(self) -> dict:
        """Return {"comparable" (True, False, or None: not known yet), "rate_k_per_h",
        "fastest_joint", "remaining_s" (the warm-up's estimated rest, None when not settling
        or known), "warm_up_s" (from the series' start until it first became comparable),
        "message"}."""
        # asked far more often than the temperatures come (an executor's every tick)
        if self._advice is not None and self.stamps and self._advice[0] == self.stamps[-1]:
            return dict(self._advice[1])
        out = self._advise()
        if self.stamps:
            self._advice = (self.stamps[-1], out)
        return dict(out)

    def _advise(self) -> dict:
        rate, limit = self.rate(), self.limit
        out = {"comparable": None, "rate_k_per_h": None, "fastest_joint": None,
               "remaining_s": None, "warm_up_s": None, "limit_k_per_h": limit}
        if rate is None:
            out["message"] = (f"warm-up not known yet (needs {self.window_s / 60:.0f} min of "
                              "joint temperatures)")
            return out
        j = int(np.argmax(np.abs(rate)))
        now = self.stamps[-1]
        out.update(rate_k_per_h=float(rate[j]), fastest_joint=j + 1,
                   comparable=bool(abs(rate[j]) <= limit))
        if self.settled_at is not None and self.first is not None:
            out["warm_up_s"] = self.settled_at - self.first
        text = f"joint {j + 1} at {rate[j]:+.1f} K/h"
        if out["comparable"]:
            out["message"] = f"comparable: {text} (limit {limit:g} K/h)"
            return out
        before = self._slope(now - 2 * self.window_s, now - self.window_s)
        if before is not None and abs(before[j]) > abs(rate[j]) > 0:
            tau = self.window_s / np.log(abs(before[j]) / abs(rate[j]))
            out["remaining_s"] = float(tau * np.log(abs(rate[j]) / limit))
        out["message"] = (f"still warming: {text} (limit {limit:g} K/h)"
                          + (f", comparable in about {out['remaining_s'] / 60:.0f} min"
                             if out["remaining_s"] is not None else ""))
        return out
