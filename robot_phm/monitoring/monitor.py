"""The health monitor: streams in (joints, camera poses, static windows, loop events), an
assessment out when a loop completes. Shared by the estimator node and `robot-phm replay`."""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from ..estimation import Measurements
from ..kinematics import RobotModel
from .journal import LoopJournal
from .windows import Frame, JointBuffer, combine_window


@dataclass
class LoopData:
    loop_id: str
    frames: list = field(default_factory=list)
    windows: list = field(default_factory=list)
    status: str = "running"          # running, complete, aborted, assessed
    reason: str = ""
    started: float | None = None


class HealthMonitor:
    """Collect a loop's data, restore it from the journal, and assess it."""

    def __init__(self, robot: RobotModel, *, order: int = 2, journal: LoopJournal | None = None,
                 min_poses: int = 20, min_frames: int = 2):
        self.robot = robot
        self.order = order
        self.journal = journal
        self.min_poses = min_poses
        self.min_frames = min_frames
        self.joints = JointBuffer()
        self.loops: dict[str, LoopData] = {}
        self.active: str | None = None
        self.counts: Counter = Counter()       # bad inputs, by reason
        self.notes: Counter = Counter()        # what happens in normal operation, for the record
        self.last_camera_time: float | None = None
        self.last_joint_time: float | None = None
        if journal is not None:
            self._restore()

    # --- inputs -----------------------------------------------------------------------------
    def on_joints(self, stamp: float, q: np.ndarray) -> None:
        refused = self.joints.add(stamp, q)
        if refused:
            self.counts[refused] += 1
        else:
            self.last_joint_time = stamp

    def on_camera(self, stamp: float, camera_from_target: np.ndarray, covariance: np.ndarray):
        if not (np.all(np.isfinite(camera_from_target)) and np.all(np.isfinite(covariance))):
            self.counts["camera pose with non-finite values"] += 1
            return
        cov = 0.5 * (covariance + covariance.T)
        if np.any(np.linalg.eigvalsh(cov) <= 0):
            self.counts["camera pose with a covariance that is not positive definite"] += 1
            return
        if self.last_camera_time is not None and stamp <= self.last_camera_time:
            self.counts["camera pose out of order or duplicate"] += 1
            return
        self.last_camera_time = stamp
        joints = self.joints.at(stamp)
        if joints is None:
            self.counts["camera pose without joint states at its stamp"] += 1
            return
        if self.active is None:
            self.notes["camera frames outside a loop"] += 1
            return
        frame = Frame(stamp, joints, camera_from_target, cov)
        self.loops[self.active].frames.append(frame)
        self._journal(self.active, "frame", frame.to_dict())

    def on_window(self, info: dict) -> None:
        loop_id = info.get("loop_id")
        if loop_id not in self.loops:
            self.counts["static window of an unknown loop"] += 1
            return
        self.loops[loop_id].windows.append(info)
        self._journal(loop_id, "window", info)

    def on_loop_status(self, info: dict) -> str | None:
        """Take a loop event; return the loop id when a loop has completed (assess it)."""
        loop_id, event = info.get("loop_id"), info.get("event")
        if not loop_id or event not in ("started", "complete", "aborted"):
            self.counts["loop status not understood"] += 1
            return None
        known = self.loops.get(loop_id)
        if known is not None and (known.status != "running" or event == "started"):
            # The loop status topic is latched: a (re)subscribing monitor hears the last event
            # again. Nothing is repeated, above all no assessment.
            self.notes["loop event heard again"] += 1
            return None
        if event == "started":
            data = LoopData(loop_id, started=info.get("stamp"))
            data.status = "running"
            self.loops[loop_id] = data
            self.active = loop_id
        elif loop_id in self.loops:
            data = self.loops[loop_id]
            data.status, data.reason = event, info.get("reason", "")
            if self.active == loop_id:
                self.active = None
        else:
            self.counts["loop status of an unknown loop"] += 1
            return None
        self._journal(loop_id, "loop", info)
        return loop_id if event == "complete" else None

    # --- state ------------------------------------------------------------------------------
    def _journal(self, loop_id: str, kind: str, payload: dict) -> None:
        if self.journal is not None:
            self.journal.append(loop_id, kind, payload)

    def _restore(self) -> None:
        for loop_id in self.journal.loops():
            data = LoopData(loop_id)
            records = self.journal.read(loop_id)
            if any(r.get("kind") == "assessed" for r in records):
                # Done with: its assessment is in the history; keep only that it exists.
                data.status = "assessed"
                self.loops[loop_id] = data
                continue
            for record in records:
                kind = record.pop("kind")
                if kind == "frame":
                    data.frames.append(Frame.from_dict(record))
                elif kind == "window":
                    data.windows.append(record)
                elif kind == "loop":
                    if record["event"] == "started":
                        data.started, data.status = record.get("stamp"), "running"
                    else:
                        data.status, data.reason = record["event"], record.get("reason", "")
            self.loops[loop_id] = data
            if data.status == "running":
                self.active = loop_id
            if data.frames:
                self.last_camera_time = max(self.last_camera_time or -np.inf,
                                            data.frames[-1].stamp)
        self.notes["loops restored from the journal"] = len(self.loops)

    def pending(self) -> list[str]:
        """Return loops that completed but were not assessed yet (e.g. before a restart)."""
        return [k for k, d in self.loops.items() if d.status == "complete"]

    def mark_assessed(self, loop_id: str) -> None:
        if loop_id in self.loops:
            self.loops[loop_id].status = "assessed"
            self._journal(loop_id, "assessed", {"time": time.time()})
            if self.journal is not None:
                self.journal.close(loop_id)

    # --- measurements -----------------------------------------------------------------------
    def measurements(self, loop_id: str) -> tuple[Measurements, dict]:
        """Return the loop's combined static-window measurements and what was skipped."""
        data = self.loops[loop_id]
        stamps = np.array([f.stamp for f in data.frames])
        poses, skipped, commanded = [], [], {}
        for window in data.windows:
            inside = (stamps >= window["start"]) & (stamps <= window["end"])
            frames = [f for f, k in zip(data.frames, inside) if k]
            pose, why = combine_window(frames, int(window["pose_index"]),
                                       min_frames=self.min_frames)
            if pose is None:
                skipped.append(why)
            else:
                poses.append(pose)
                commanded[pose.pose_index] = window.get("joints")
        if len(poses) < max(self.min_poses, 1):
            raise ValueError(f"loop {loop_id}: {len(poses)} usable poses (< {self.min_poses}); "
                             + ("; ".join(skipped[:3]) or f"{len(data.windows)} windows"))
        meas = Measurements(np.array([p.joints for p in poses]),
                            np.array([p.camera_from_target for p in poses]),
                            np.array([p.joint_covariance for p in poses]),
                            np.array([p.covariance for p in poses]),
                            np.array([p.stamp for p in poses]))
        info = {"windows": len(data.windows), "poses": len(poses), "skipped": skipped,
                "frames": int(sum(p.frames for p in poses)),
                "frame_outliers": int(sum(p.outliers for p in poses)),
                "status": data.status, "reason": data.reason,
                "commanded_joints": {str(k): v for k, v in commanded.items() if v is not None}}
        return meas, info
