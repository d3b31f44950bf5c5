"""Joint interpolation at camera stamps, the combination of a static window's frames, and the
controller's conditions at its poses."""

from __future__ import annotations

from bisect import bisect_left
from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from ..kinematics.se3 import make_transform, so3_exp, so3_log


class JointBuffer:
    """Recent joint samples (stamp s, q (n,) rad) for interpolation; bad samples are refused.

    A gap longer than max_gap between two samples is bridged only when the arm was at rest
    across it (every joint within rest_tolerance rad, a few times the encoder noise, up to
    max_rest_gap s): a joint stream that lost samples under load still pairs the camera frames
    of a static window, never those of a motion.
    """

    def __init__(self, seconds: float = 30.0, max_gap: float = 0.05,
                 rest_tolerance: float = 1e-4, max_rest_gap: float = 5.0):
        self.seconds, self.max_gap = seconds, max_gap
        self.rest_tolerance, self.max_rest_gap = rest_tolerance, max_rest_gap
        self.stamps: deque = deque()
        self.values: deque = deque()

    def add(self, stamp: float, q: np.ndarray) -> str | None:
        """Keep a sample; return None, or why it was refused."""
        q = np.asarray(q, dtype=float)
        if q.ndim != 1 or (self.values and q.shape != self.values[-1].shape) \
                or not np.all(np.isfinite(q)) or not np.isfinite(stamp):
            return "joint state with non-finite values"
        if self.stamps and stamp <= self.stamps[-1]:
            return "joint state out of order or duplicate"
        self.stamps.append(stamp)
        self.values.append(q)
        while self.stamps and self.stamps[0] < stamp - self.seconds:
            self.stamps.popleft()
            self.values.popleft()
        return None

    def at(self, stamp: float) -> np.ndarray | None:
        """Return q interpolated at stamp, or None if no samples bracket it within max_gap."""
        q, _, _ = self.lookup(stamp)
        return q

    def lookup(self, stamp: float) -> tuple[np.ndarray | None, str, float]:
        """Return (q interpolated at stamp, "", its variance in units of one sample's) or (None,
        why there is none, nan). Linear interpolation at fraction f between two samples of
        independent noise has (1 - f)^2 + f^2 of a sample's variance (1/2 halfway)."""
        stamps = self.stamps
        i = bisect_left(stamps, stamp)
        if i < len(stamps) and stamps[i] == stamp:
            return self.values[i].copy(), "", 1.0
        if not stamps:
            return None, "no joint states received", np.nan
        if i == len(stamps):
            return None, "joint states have not reached its stamp", np.nan
        if i == 0:
            return None, "its stamp is older than the buffered joint states", np.nan
        t0, t1 = stamps[i - 1], stamps[i]
        if t1 - t0 > self.max_gap:
            moved = float(np.max(np.abs(self.values[i] - self.values[i - 1])))
            if t1 - t0 > self.max_rest_gap or moved > self.rest_tolerance:
                why = "while the arm moved" if moved > self.rest_tolerance else "(too long)"
                return None, (f"joint states have a gap of more than {self.max_gap:g} s at its "
                              f"stamp {why}"), np.nan
        f = (stamp - t0) / (t1 - t0)
        return (1 - f) * self.values[i - 1] + f * self.values[i], "", (1 - f) ** 2 + f ** 2

    @property
    def latest(self) -> float | None:
        return self.stamps[-1] if self.stamps else None


@dataclass
class Frame:
    """One camera measurement paired with the joints at its stamp."""

    stamp: float
    joints: np.ndarray           # (6,) rad
    camera_from_target: np.ndarray   # (4, 4)
    covariance: np.ndarray       # (6, 6) x y z rx ry rz
    joint_variance: float = 1.0  # the joints' variance in units of one encoder sample's

    def to_dict(self) -> dict:
        return {"stamp": self.stamp, "joints": self.joints.tolist(),
                "camera_from_target": self.camera_from_target.reshape(-1).tolist(),
                "covariance": self.covariance.reshape(-1).tolist(),
                "joint_variance": self.joint_variance}

    @classmethod
    def from_dict(cls, d: dict) -> "Frame":
        return cls(float(d["stamp"]), np.array(d["joints"], float),
                   np.array(d["camera_from_target"], float).reshape(4, 4),
                   np.array(d["covariance"], float).reshape(6, 6),
                   float(d.get("joint_variance", 1.0)))    # journals before 2026-12-21: 1


@dataclass
class PoseMeasurement:
    """A static window's combined measurement, ready for the estimator."""

    pose_index: int
    stamp: float
    joints: np.ndarray
    joint_covariance: np.ndarray
    camera_from_target: np.ndarray
    covariance: np.ndarray
    frames: int
    outliers: int


def combine_window(frames: list[Frame], pose_index: int, *, min_frames: int = 2,
                   joint_sigma_floor: float = 2e-5, outlier_factor: float = 5.0,
                   inflation_alpha: float = 0.01):
    """Return (PoseMeasurement, None) from a window's frames, or (None, reason).

    Frames whose position is further than outlier_factor robust standard deviations (MAD, but
    never less than the frames' own predicted sigma) from the median are dropped. The mean pose
    is the mean of the (dt, dphi) deviations from the median-nearest frame; its covariance is the
    mean predicted one over n, inflated by the ratio of observed to predicted position scatter
    when the frames scatter significantly more than predicted (the ratio beyond its chi2 quantile
    at inflation_alpha: a vibrating or drifting target). Inflating whenever the ratio exceeded 1
    overstated windows whose frames were as predicted by 11 % in variance on average (the
    ratio's upper half, for 8-10 frames). Joints: the mean, its variance per joint the stated
    encoder noise joint_sigma_floor^2 times the readings' interpolation factor, over n; or the
    readings' own variance over n where it is significantly larger (at inflation_alpha). Taking
    the larger of the two at every window overstated the joints' variance 1.6 times (readings
    interpolated between samples have half to all of a sample's variance, 2/3 on average, and
    the larger of two estimates is biased up).
    """
    if len(frames) < min_frames:
        return None, f"window of pose {pose_index} has {len(frames)} camera frames (< {min_frames})"
    positions = np.array([f.camera_from_target[:3, 3] for f in frames])
    median = np.median(positions, axis=0)
    dist = np.linalg.norm(positions - median, axis=1)
    predicted = np.sqrt(np.mean([np.trace(f.covariance[:3, :3]) for f in frames]))
    scale = max(1.4826 * np.median(dist), predicted)
    keep = dist <= outlier_factor * scale
    used = [f for f, k in zip(frames, keep) if k]
    if len(used) < min_frames:
        return None, f"window of pose {pose_index}: {len(used)} frames left after outliers"
    ref = used[int(np.argmin(dist[keep]))].camera_from_target
    dev = np.array([np.r_[f.camera_from_target[:3, 3] - ref[:3, 3],
                          so3_log(f.camera_from_target[:3, :3] @ ref[:3, :3].T)] for f in used])
    mean_dev = dev.mean(axis=0)
    pose = make_transform(so3_exp(mean_dev[3:]) @ ref[:3, :3], ref[:3, 3] + mean_dev[:3])
    n = len(used)
    sample = np.cov(dev.T) if n > 1 else np.zeros((6, 6))
    predicted_cov = np.mean([f.covariance for f in used], axis=0)
    # A few frames give a rank-deficient sample covariance: keep the predicted shape and inflate
    # it when the frames scatter significantly more than predicted (the trace ratio of n frames
    # is about chi2 with 3 (n - 1) dof over its dof when they scatter as predicted).
    ratio = np.trace(sample[:3, :3]) / np.trace(predicted_cov[:3, :3])
    dof = 3 * (n - 1)
    inflation = ratio if n > 1 and ratio > chi2.ppf(1 - inflation_alpha, dof) / dof else 1.0
    cov = inflation * predicted_cov / n
    joints = np.array([f.joints for f in used])
    joint_var = np.full(joints.shape[1], joint_sigma_floor ** 2 * np.mean(
        [f.joint_variance for f in used]))
    if n > 1:
        sample_var = joints.var(axis=0, ddof=1)
        larger = sample_var > joint_var * chi2.ppf(1 - inflation_alpha, n - 1) / (n - 1)
        joint_var = np.where(larger, sample_var, joint_var)
    return PoseMeasurement(pose_index, float(np.mean([f.stamp for f in used])), joints.mean(axis=0),
                           np.diag(joint_var / n), pose, cov, n, int(len(frames) - n)), None


def temperatures_at(conditions: list, stamps: np.ndarray) -> np.ndarray | None:
    """Return the joints' temperatures (N, n) at the poses' stamps, interpolated in the loop's
    conditions (held at its first and last); None without any."""
    if not conditions:
        return None
    records = sorted(conditions, key=lambda c: c["stamp"])
    at = np.array([c["stamp"] for c in records])
    temps = np.array([c["joint_temperatures_c"] for c in records])
    return np.column_stack([np.interp(stamps, at, t) for t in temps.T])


def controller_summary(conditions: list) -> dict | None:
    """Return what the controller was set to over the loop: speed scaling (its mean and least)
    and the payload (its last), each where the controller said."""
    if not conditions:
        return None
    out: dict = {"samples": len(conditions)}
    scaling = [c["speed_scaling"] for c in conditions if "speed_scaling" in c]
    if scaling:
        out["speed_scaling_mean"] = float(np.mean(scaling))
        out["speed_scaling_min"] = float(np.min(scaling))
    payload = [c["payload_kg"] for c in conditions if "payload_kg" in c]
    if payload:
        out["payload_kg"] = float(payload[-1])
    return out
