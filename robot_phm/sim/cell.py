"""The simulated cell (a UR3 by default, any arm its cell file names): a controller that
follows joint trajectories, encoders that read with noise, true kinematics with the hidden
errors, and protective stops on collision (PyBullet).

Time is simulated: `step()` advances it by one controller period. Nothing here knows ROS.
"""

from __future__ import annotations

import numpy as np

from ..io.samples import JointSample
from ..planning.cell import Cell
from ..planning.collision import CollisionWorld
from .trajectory import JointMotion
from .truth import SimTruth


class SimCell:
    """An arm in its cell, stepped at `rate` Hz of simulated time."""

    def __init__(self, cell: Cell, truth: SimTruth, *, rate: float = 125.0,
                 home=None, seed: int = 0,
                 max_acceleration: float = 3.0, collision_check_every: int = 5,
                 start_time: float = 0.0):
        self.cell = cell
        self.robot = cell.robot
        self.truth = truth
        self.dt = 1.0 / rate
        self.t = float(start_time)
        self.loops_ended = 0            # assessment loops finished: the truth's per-loop wear
        self.rng = np.random.default_rng(seed)
        if home is None:                                  # UR's home, or every joint at 0
            home = ((0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0) if self.robot.is_ur
                    else np.clip(0.0, self.robot.lower, self.robot.upper))
        self.q_cmd = np.array(home, dtype=float)         # what the controller drives to
        self.qd_cmd = np.zeros(self.robot.n_joints)
        self.q_link = self.q_cmd.copy()                   # true joint angle behind the gears
        self.motion: JointMotion | None = None
        self.motion_start = 0.0
        self.max_acceleration = max_acceleration
        self.protective_stop: str | None = None
        self.emergency_stop = False
        self.world = CollisionWorld(cell)
        self._check_every = collision_check_every
        self._steps = 0
        # The arm's thermal state (sim/thermal.py): cold at the start, read with its own noise
        # (a generator of its own: the encoders' draws stay as they were without it).
        thermal = truth.thermal
        self.temperatures = None if thermal is None else thermal.cold(thermal.hour(self.t))
        self._thermal_rng = np.random.default_rng(seed + 7919)

    def close(self) -> None:
        self.world.close()

    @property
    def moving(self) -> bool:
        return self.motion is not None

    @property
    def mode(self) -> str:
        return "IDLE" if (self.protective_stop or self.emergency_stop) else "RUNNING"

    def command(self, points: np.ndarray, times: np.ndarray) -> str | None:
        """Start a trajectory through joint points (M, 6) at times (M,) s; return why not, or None.

        Joint positions are taken literally (no 2 pi wrapping), like the UR controller does.
        """
        points = np.atleast_2d(np.asarray(points, dtype=float))
        if points.shape[1] != self.robot.n_joints or not np.all(np.isfinite(points)):
            return f"trajectory points must be {self.robot.n_joints} finite joint positions"
        outside = ~self.robot.within_limits(points, 1e-9)
        if outside.any():
            i = int(np.argmax(outside))
            return f"point {i} is outside the joint limits: {np.round(points[i], 3).tolist()}"
        if self.protective_stop:
            return f"protective stop ({self.protective_stop}); reset it first"
        if self.emergency_stop:
            return "emergency stop"
        self.motion = JointMotion(self.q_cmd, points, times, self.robot.max_speed,
                                  self.max_acceleration)
        self.motion_start = self.t
        return None

    def stop(self) -> None:
        """Stop where the arm is (a controlled stop: the trajectory is dropped)."""
        self.motion = None
        self.qd_cmd = np.zeros(self.robot.n_joints)

    def reset_protective_stop(self) -> None:
        self.protective_stop = None

    def step(self) -> JointSample:
        """Advance one controller period; return the encoder sample at the new time."""
        self.t += self.dt
        self._steps += 1
        if self.motion is not None:
            q, qd = self.motion.sample(self.t - self.motion_start)
            if self._steps % self._check_every == 0:
                hit = self.world.collision(q)
                if hit:
                    self.protective_stop = hit
                    self.stop()
                    q, qd = self.q_cmd, np.zeros(self.robot.n_joints)
            if self.motion is not None and self.t - self.motion_start >= self.motion.duration:
                self.motion = None
            self.q_cmd, self.qd_cmd = q, qd
        self._follow_backlash()
        noise = self.rng.normal(scale=self.truth.encoder_noise, size=self.robot.n_joints)
        return JointSample(self.t, self.q_cmd + noise, self.qd_cmd.copy(),
                           temperatures=self._warm())

    def _warm(self) -> np.ndarray | None:
        """Advance the joints' temperatures one step (their duty: the share of their top
        speed they move at); return the controller's reading of them."""
        thermal = self.truth.thermal
        if thermal is None:
            return None
        duty = np.minimum(np.abs(self.qd_cmd) / self.robot.max_speed, 1.0)
        self.temperatures = thermal.step(self.temperatures, self.dt * thermal.time_scale,
                                         thermal.hour(self.t), duty)
        return self.temperatures + self._thermal_rng.normal(
            scale=thermal.sensor_noise_k, size=self.robot.n_joints)

    def _follow_backlash(self) -> None:
        """The link lags the motor by up to half the backlash, on the side it was last pushed."""
        half = 0.5 * self.truth.backlash
        self.q_link = np.clip(self.q_link, self.q_cmd - half, self.q_cmd + half)

    def true_camera_from_target(self) -> np.ndarray:
        """Return the target's true pose (4, 4) in the rig's left optical frame, now."""
        return self.truth.model(self.robot, self.t, self.loops_ended,
                                self.temperatures).camera_from_target(self.q_link[None])[0]
