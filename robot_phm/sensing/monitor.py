"""Running health figures of the stereo measurement, for the camera node's diagnostics."""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from .stereo import StereoMeasurement


@dataclass(frozen=True)
class MonitorThresholds:
    """When the measurement status goes WARN or ERROR (declared as node parameters)."""

    min_detection_rate: float = 0.5       # accepted / frames over the window: WARN below
    rig_check_z: float = 5.0              # |board scale error| / its sd over the frames: WARN above
    rig_check_frames: int = 10            # the latest accepted frames the rig check combines
    max_reprojection_px: float = 0.3      # mean RMS over the window: WARN above
    input_timeout: float = 2.0            # s without frames: STALE


@dataclass
class MeasurementMonitor:
    """Count frames, rejections (with reasons) and bad inputs; summarise a recent window."""

    window: int = 50
    frames: int = 0
    accepted: int = 0
    rejected: Counter = field(default_factory=Counter)
    bad_inputs: Counter = field(default_factory=Counter)
    last_frame_time: float | None = None
    _recent: deque = field(init=False)

    def __post_init__(self):
        self._recent = deque(maxlen=self.window)

    def record(self, result: StereoMeasurement, now: float) -> None:
        self.frames += 1
        self.last_frame_time = now
        if result.accepted:
            self.accepted += 1
        else:
            self.rejected[result.rejection] += 1
        self._recent.append((now, result.accepted, result.reprojection_rms_px, result.skew,
                             result.self_check.get("scale_error"),
                             result.self_check.get("distance_error_rms_m"),
                             result.self_check.get("scale_sd") if result.accepted else None))

    def rig_check(self, frames: int) -> dict:
        """Return the board scale the views agree on over the latest accepted frames, and its z.

        Inverse-variance mean of the frames' scale errors and its sd; z = mean / sd is N(0, 1)
        while the rig calibration (and the board's printed size) are right. A wrong baseline or
        distortion, or a board at the wrong scale, drives it many sd out.
        """
        rows = [(r[4], r[6]) for r in self._recent if r[6] is not None and r[6] > 0][-frames:]
        if not rows:
            return {"rig_check_frames": 0}
        error, sd = np.array(rows).T
        weight = 1.0 / sd ** 2
        mean = float((weight * error).sum() / weight.sum())
        mean_sd = float(1.0 / np.sqrt(weight.sum()))
        return {"rig_check_frames": len(rows), "rig_check_scale_error": mean,
                "rig_check_scale_sd": mean_sd, "rig_check_z": mean / mean_sd}

    def bad_input(self, reason: str) -> None:
        self.bad_inputs[reason] += 1

    def status(self, now: float, limits: MonitorThresholds) -> tuple[str, str, dict]:
        """Return (level, message, values) for a DiagnosticStatus."""
        values: dict = {"frames": self.frames, "accepted": self.accepted,
                        "rejected": sum(self.rejected.values())}
        values.update({f"rejected {k}": v for k, v in sorted(self.rejected.items())})
        values.update({f"bad input {k}": v for k, v in sorted(self.bad_inputs.items())})
        if self.last_frame_time is None or now - self.last_frame_time > limits.input_timeout:
            waited = "no frame yet" if self.last_frame_time is None else (
                f"no frame for {now - self.last_frame_time:.1f} s")
            return "STALE", waited, values
        recent = list(self._recent)
        stamps = np.array([r[0] for r in recent])
        rate = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 1 and np.ptp(
            stamps) > 0 else 0.0
        detection = float(np.mean([r[1] for r in recent]))

        def mean_of(i):
            v = [r[i] for r in recent if r[i] is not None]
            return float(np.mean(v)) if v else float("nan")

        def last_of(i):
            v = [r[i] for r in recent if r[i] is not None]
            return float(v[-1]) if v else float("nan")

        values.update({"frame_rate_hz": rate, "detection_rate": detection,
                       "reprojection_rms_px": mean_of(2), "sync_skew_s": last_of(3),
                       "self_check_scale_error": last_of(4),
                       "self_check_distance_rms_m": last_of(5)})
        problems = []
        if detection < limits.min_detection_rate:
            problems.append(f"target found in {100 * detection:.0f}% of frames")
        check = self.rig_check(limits.rig_check_frames)
        values.update(check)
        values["rig_check"], values["rig_check_message"] = "not enough frames", ""
        if check["rig_check_frames"] >= min(3, limits.rig_check_frames):
            values["rig_check"] = "consistent"
            if abs(check["rig_check_z"]) > limits.rig_check_z:
                values["rig_check"] = "inconsistent"
                values["rig_check_message"] = (
                    f"rig calibration inconsistent: the two views see the board "
                    f"{check['rig_check_scale_error'] * 1e6:+.0f} +- "
                    f"{check['rig_check_scale_sd'] * 1e6:.0f} ppm off its size "
                    f"({abs(check['rig_check_z']):.0f} sd, {check['rig_check_frames']} frames): "
                    f"recalibrate the rig or check the board")
                problems.append(values["rig_check_message"])
        if np.isfinite(values["reprojection_rms_px"]) and (
                values["reprojection_rms_px"] > limits.max_reprojection_px):
            problems.append(f"reprojection {values['reprojection_rms_px']:.2f} px")
        if problems:
            return "WARN", "; ".join(problems), values
        return "OK", f"{rate:.1f} frames/s, {100 * detection:.0f}% detected", values
