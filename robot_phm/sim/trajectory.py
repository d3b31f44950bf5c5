"""Joint trajectories as a controller follows them: within speed and acceleration limits."""

from __future__ import annotations

import numpy as np

from ..planning.segments import synchronised_profile, trapezoid_fraction, trapezoid_time


class JointMotion:
    """A commanded motion from q_start through points (M, n) at times (M,) s after start.

    One point: a synchronised trapezoid (moveJ), stretched to the speed and acceleration limits.
    Several points (a sampled straight line): linear interpolation between them, each segment
    stretched if it would exceed the speed limits (acceleration inside dense paths is left to
    the planner's timing).
    """

    def __init__(self, q_start: np.ndarray, points: np.ndarray, times: np.ndarray,
                 max_speed: np.ndarray, max_acceleration: np.ndarray):
        self.q_start = np.asarray(q_start, dtype=float)
        self.points = np.atleast_2d(np.asarray(points, dtype=float))
        times = np.atleast_1d(np.asarray(times, dtype=float))
        self.max_speed = np.asarray(max_speed, dtype=float)
        self.max_acceleration = np.broadcast_to(np.asarray(max_acceleration, float),
                                                self.q_start.shape)
        if len(self.points) == 1:
            # One normalised profile s(t) in [0, 1] for all joints, within every joint's limits.
            profile = synchronised_profile(self.points[0] - self.q_start, self.max_speed,
                                           self.max_acceleration)
            self.s_speed, self.s_acc = profile or (1.0, 1.0)
            minimum = 0.0 if profile is None else float(trapezoid_time(1.0, *profile))
            self.times = np.array([max(float(times[0]), minimum)])
        else:
            knots = np.vstack([self.q_start, self.points])
            steps = np.max(np.abs(np.diff(knots, axis=0)) / self.max_speed, axis=1)
            wanted = np.diff(np.r_[0.0, times])
            self.times = np.cumsum(np.maximum(wanted, steps))
        self.duration = float(self.times[-1])

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Return commanded (q (n,), qd (n,)) at t s after the start."""
        if len(self.points) == 1:
            s, ds = trapezoid_fraction(t, self.duration, 1.0, self.s_speed, self.s_acc)
            delta = self.points[0] - self.q_start
            return self.q_start + s * delta, ds * delta
        knots = np.vstack([self.q_start, self.points])
        times = np.r_[0.0, self.times]
        if t >= self.duration:
            return knots[-1].copy(), np.zeros(len(self.q_start))
        i = int(np.searchsorted(times, max(t, 0.0), side="right")) - 1
        span = times[i + 1] - times[i]
        f = (t - times[i]) / span if span > 0 else 1.0
        return knots[i] + f * (knots[i + 1] - knots[i]), (knots[i + 1] - knots[i]) / span
