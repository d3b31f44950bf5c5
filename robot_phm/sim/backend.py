"""The simulated cell as a joint-state bridge backend: stepped against the wall clock."""

from __future__ import annotations

import time

import numpy as np

from ..io.samples import JointSample
from .cell import SimCell


class SimBackend:
    """Run a SimCell at time_scale x real time; poll() returns the samples that fell due.

    Every `truth_every`-th sample carries the true target pose at its own stamp (computed right
    after that step, not after the batch: the camera renders it as the measurement at that
    stamp).
    """

    max_steps_per_poll = 100

    def __init__(self, sim: SimCell, time_scale: float = 1.0, truth_every: int = 0):
        if time_scale <= 0:
            raise ValueError(f"time_scale must be positive, got {time_scale}")
        self.sim = sim
        self.time_scale = time_scale
        self.truth_every = truth_every
        self._wall_start = time.monotonic()
        self._steps = 0

    @property
    def sim_time(self) -> float:
        return self.sim.t

    def poll(self) -> list[JointSample]:
        due = int(round((time.monotonic() - self._wall_start) * self.time_scale / self.sim.dt))
        n = min(due - self._steps, self.max_steps_per_poll)
        samples = []
        for _ in range(max(n, 0)):
            sample = self.sim.step()
            tick = round(sample.stamp / self.sim.dt)
            if self.truth_every and tick % self.truth_every == 0:
                sample.true_camera_from_target = self.sim.true_camera_from_target()
            samples.append(sample)
        self._steps = max(self._steps + len(samples), due - self.max_steps_per_poll)
        return samples

    def command(self, points: np.ndarray, times: np.ndarray) -> str | None:
        return self.sim.command(points, times)

    def stop(self) -> None:
        self.sim.stop()

    def state(self) -> dict:
        return {"connected": True, "mode": self.sim.mode,
                "protective_stop": self.sim.protective_stop is not None,
                "protective_stop_reason": self.sim.protective_stop or "",
                "emergency_stop": self.sim.emergency_stop, "moving": self.sim.moving}

    def close(self) -> None:
        self.sim.close()
