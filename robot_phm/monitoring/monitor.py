"""The health monitor: streams in (joints, camera poses, static windows, loop events), an
assessment out when a loop completes. Shared by the estimator node and `robot-phm replay`.

Camera frames and joint states arrive on separate streams with no order between them: a frame
may arrive before the joint states of its stamp (a 250-500 Hz stream queues behind under load,
by several seconds on a slow machine). A frame therefore waits until the joint stream has passed
its stamp: for as long as joint states keep arriving (up to MAX_WAIT_FACTOR x `sync_wait_s`), and
for `sync_wait_s` once they stop; a completed loop is handed out for assessment only once every
frame up to its end has been paired (or dropped with its reason) and the camera has passed its
end, or `sync_wait_s` after its completion arrived.
"""

from __future__ import annotations

import time
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from ..assessment.thermal import TemperatureTrack
from ..estimation import Measurements
from ..io.samples import conditions_record
from ..kinematics import RobotModel
from .journal import LoopJournal
from .windows import Frame, JointBuffer, combine_window, controller_summary, temperatures_at


@dataclass
class LoopData:
    loop_id: str
    frames: list = field(default_factory=list)
    windows: list = field(default_factory=list)
    status: str = "running"          # running, complete, aborted, assessed
    reason: str = ""
    started: float | None = None     # stamps (s) of its first and last event
    ended: float | None = None
    completed_at: float | None = None   # arrival time (s, the monitor's clock) of "complete"
    executor_counts: dict | None = None  # the executor's final frames per window, at completion
    loop_kind: str = "full"          # "check": a check loop, tested against the accepted model
    conditions: list = field(default_factory=list)   # the controller's, as they came (dicts)

    def covers(self, stamp: float) -> bool:
        return ((self.started is None or stamp >= self.started)
                and (self.ended is None or stamp <= self.ended))


@dataclass
class WaitingFrame:
    stamp: float
    camera_from_target: np.ndarray
    covariance: np.ndarray
    received: float


MAX_WAIT_FACTOR = 12     # a frame waits at most this many sync_wait_s while joints still arrive


class HealthMonitor:
    """Collect a loop's data, restore it from the journal, and assess it."""

    def __init__(self, robot: RobotModel, *, order: int = 2, journal: LoopJournal | None = None,
                 min_poses: int = 20, min_frames: int = 2, sync_wait_s: float = 5.0,
                 clock=time.monotonic, systematic=None):
        """sync_wait_s: how long (s of `clock`) a camera frame waits for its joint states.
        systematic: the instrument's shared error at a loop's measured poses, a function of
        camera_from_target (N, 4, 4) returning modes (k, N, 6) (Measurements.systematic; e.g.
        the rig calibration's, rig_error.systematic_modes), or None."""
        if not sync_wait_s > 0:
            raise ValueError(f"sync_wait_s must be positive, got {sync_wait_s}")
        self.robot = robot
        self.order = order
        self.journal = journal
        self.min_poses = min_poses
        self.min_frames = min_frames
        self.sync_wait = sync_wait_s
        self.clock = clock
        self.systematic = systematic
        self.joints = JointBuffer()
        self.waiting: deque[WaitingFrame] = deque()
        self._handed: set[str] = set()         # loops returned by take_ready()
        # Frames paired while no loop covered their stamp, kept for a while: a loop's "started"
        # event may arrive after frames stamped after its start (another stream).
        self._unassigned: deque[Frame] = deque()
        self.loops: dict[str, LoopData] = {}
        self.active: str | None = None
        self.counts: Counter = Counter()       # bad inputs, by reason
        self.notes: Counter = Counter()        # what happens in normal operation, for the record
        self.last_camera_time: float | None = None
        self.last_joint_time: float | None = None
        self.joint_arrival: float | None = None     # when the latest joint state arrived (clock)
        self.last_conditions: dict | None = None   # a loop starts with the latest before it
        self.warm_up = TemperatureTrack()          # the warm-up advice, from every conditions
        if journal is not None:
            self._restore()

    def loop_inputs(self) -> dict:
        """Return the measurement status's view of the loop in progress: active_loop, frames,
        windows and frames waiting for their joints, the warm-up advice (None without joint
        temperatures; monitoring.diagnostics.health_statuses)."""
        data = self.loops.get(self.active) if self.active else None
        return {"active_loop": self.active, "frames": len(data.frames) if data else 0,
                "windows": len(data.windows) if data else 0, "waiting": len(self.waiting),
                "warm_up": self.warm_up.advice() if self.last_conditions else None}

    # --- inputs -----------------------------------------------------------------------------
    def on_joints(self, stamp: float, q: np.ndarray) -> None:
        refused = self.joints.add(stamp, q)
        if refused:
            self.counts[refused] += 1
            return
        self.last_joint_time = stamp
        self.joint_arrival = self.clock()
        if self.waiting and stamp >= self.waiting[0].stamp:
            self._release()

    def on_camera(self, stamp: float, camera_from_target: np.ndarray, covariance: np.ndarray,
                  received: float | None = None) -> None:
        """Take a camera frame; `received`: its arrival time on the monitor's clock (default now)."""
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
        self.waiting.append(WaitingFrame(stamp, np.asarray(camera_from_target, float), cov,
                                         self.clock() if received is None else received))
        self._release()

    def poll(self, now: float | None = None) -> None:
        """Drop frames whose joint states will not come (call it often): the joint stream has
        been silent for sync_wait_s, or a frame waited MAX_WAIT_FACTOR x sync_wait_s although
        joint states kept arriving (they never reached its stamp)."""
        now = self.clock() if now is None else now
        silent = self.joint_arrival is None or now - self.joint_arrival > self.sync_wait
        limit = self.sync_wait if silent else MAX_WAIT_FACTOR * self.sync_wait
        while self.waiting and now - self.waiting[0].received > limit:
            self.waiting.popleft()
            self.counts[f"camera pose whose joint states did not arrive (joint states silent for "
                        f"{self.sync_wait:g} s)" if silent else
                        f"camera pose whose joint states did not reach its stamp within "
                        f"{limit:g} s"] += 1

    def end_of_input(self, reason: str = "the input ended before the joint states reached its "
                     "stamp") -> None:
        """Settle everything now (a replayed bag ended): pair or drop every waiting frame and
        make every completed loop ready."""
        self._release()
        while self.waiting:
            self.waiting.popleft()
            self.counts[f"camera pose dropped: {reason}"] += 1
        for data in self.loops.values():
            if data.status == "complete":
                data.completed_at = -np.inf

    def take_ready(self, now: float | None = None) -> list[str]:
        """Return completed loops whose frames are all in (each once): assess them."""
        now = self.clock() if now is None else now
        ready = []
        for loop_id, data in self.loops.items():
            if data.status != "complete" or loop_id in self._handed:
                continue
            end = data.ended if data.ended is not None else np.inf
            if self.waiting and self.waiting[0].stamp <= end:
                continue                    # its frames are still waiting for joint states
            camera_passed = self.last_camera_time is not None and self.last_camera_time > end
            arrived = now if data.completed_at is None else data.completed_at
            if camera_passed or now - arrived > self.sync_wait:
                self._handed.add(loop_id)
                ready.append(loop_id)
        return ready

    def _release(self) -> None:
        """Pair waiting frames whose stamp the joint stream has passed, oldest first."""
        latest = self.joints.latest
        while self.waiting and latest is not None and latest >= self.waiting[0].stamp:
            self._pair(self.waiting.popleft())

    def _pair(self, waiting: WaitingFrame) -> None:
        joints, why, variance = self.joints.lookup(waiting.stamp)
        if joints is None:
            self.counts[f"camera pose without joint states: {why}"] += 1
            return
        frame = Frame(waiting.stamp, joints, waiting.camera_from_target, waiting.covariance,
                      variance)
        loop_id = self._loop_at(waiting.stamp)
        if loop_id is None:
            self.notes["camera frames outside a loop"] += 1
            self._unassigned.append(frame)
            while self._unassigned and self._unassigned[0].stamp < frame.stamp - self.joints.seconds:
                self._unassigned.popleft()
            return
        self._keep(loop_id, frame, waiting.received)

    def _keep(self, loop_id: str, frame: Frame, received: float | None = None) -> None:
        self.loops[loop_id].frames.append(frame)
        # When it arrived and when it was kept (the monitor's clock): the latency figures.
        times = {} if received is None else {"received": received, "journaled": self.clock()}
        self._journal(loop_id, "frame", {**frame.to_dict(), **times})

    def _loop_at(self, stamp: float) -> str | None:
        """Return the latest unassessed loop whose events span the stamp."""
        for loop_id in reversed(list(self.loops)):
            data = self.loops[loop_id]
            if data.status != "assessed" and loop_id not in self._handed and data.covers(stamp):
                return loop_id
        return None

    def on_conditions(self, info: dict) -> None:
        """Take the controller's conditions ({"stamp", "joint_temperatures_c" (n,) degC,
        "speed_scaling", "payload_kg"}: /phm/joint_conditions); the loop they fall in journals
        them, and a loop that starts takes the latest before it."""
        try:
            record = conditions_record(info, self.robot.n_joints)
        except ValueError as exc:
            self.counts[str(exc)] += 1
            return
        stamp = record["stamp"]
        self.last_conditions = record
        self.warm_up.add(stamp, record["joint_temperatures_c"])
        loop_id = self._loop_at(stamp)
        if loop_id is not None:
            self.loops[loop_id].conditions.append(record)
            self._journal(loop_id, "conditions", record)

    def on_window(self, info: dict) -> None:
        loop_id = info.get("loop_id")
        if loop_id not in self.loops:
            self.counts["static window of an unknown loop"] += 1
            return
        self.loops[loop_id].windows.append(info)
        self._journal(loop_id, "window", info)

    def on_loop_status(self, info: dict, received: float | None = None) -> None:
        """Take a loop event; a completed loop is handed out by take_ready() once its frames
        are in."""
        loop_id, event = info.get("loop_id"), info.get("event")
        if not loop_id or event not in ("started", "complete", "aborted"):
            self.counts["loop status not understood"] += 1
            return None
        stamp = info.get("stamp")
        if stamp is not None and not (isinstance(stamp, (int, float)) and np.isfinite(stamp)):
            self.counts["loop status with a stamp that is not a number"] += 1
            return None
        known = self.loops.get(loop_id)
        if known is not None and (known.status != "running" or event == "started"):
            # The loop status topic is latched: a (re)subscribing monitor hears the last event
            # again. Nothing is repeated, above all no assessment.
            self.notes["loop event heard again"] += 1
            return None
        if event == "started":
            robot = info.get("robot", self.robot.name)
            if robot != self.robot.name:
                self.counts[f"loop of a {robot}, but this monitor models a {self.robot.name}"] += 1
                return None
            chain = info.get("robot_chain", self.robot.chain_digest)
            if chain != self.robot.chain_digest:
                self.counts[f"loop of another {robot} chain ({chain}), this monitor models "
                            f"{self.robot.chain_digest}"] += 1
                return None
            self._end_interrupted(loop_id, stamp)
            data = LoopData(loop_id, started=stamp,
                            loop_kind="check" if info.get("loop_kind") == "check" else "full")
            data.status = "running"
            self.loops[loop_id] = data
            self.active = loop_id
            self._journal(loop_id, "loop", info)
            if self.last_conditions is not None:     # what held when it started
                data.conditions.append(self.last_conditions)
                self._journal(loop_id, "conditions", self.last_conditions)
            late = [f for f in self._unassigned if data.covers(f.stamp)]
            for frame in late:                  # frames that overtook the loop's start
                self._keep(loop_id, frame)
                self.notes["camera frames outside a loop"] -= 1
                self.notes["camera frames taken in after their loop's start arrived"] += 1
            self._unassigned = deque(f for f in self._unassigned if not data.covers(f.stamp))
            return None
        elif loop_id in self.loops:
            data = self.loops[loop_id]
            data.status, data.reason, data.ended = event, info.get("reason", ""), stamp
            data.completed_at = self.clock() if received is None else received
            data.executor_counts = info.get("window_frames")
            if self.active == loop_id:
                self.active = None
        else:
            self.counts["loop status of an unknown loop"] += 1
            return None
        self._journal(loop_id, "loop", info)
        return None

    def _end_interrupted(self, loop_id: str, stamp: float | None) -> None:
        """A cell runs one loop at a time: a loop still running when another starts was
        interrupted (its executor or the whole run stopped, e.g. Ctrl-C). It ends as aborted
        at its last data, said in the journal and the notes, so it takes no frame of the new
        one. A start stamped before that data means the clock stepped back (a new simulation,
        a restarted controller): said, and the camera's order check starts again from here."""
        latest = self.last_camera_time
        for other_id, other in self.loops.items():
            if other_id == loop_id or other.status != "running":
                continue
            last = max([f.stamp for f in other.frames] + [float(w.get("end", -np.inf))
                                                          for w in other.windows]
                       + [other.started if other.started is not None else -np.inf])
            other.status, other.ended = "aborted", (last if np.isfinite(last) else other.started)
            other.reason = (f"interrupted: loop {loop_id} started before it ended "
                            f"({len(other.windows)} windows kept in the journal)")
            self._journal(other_id, "loop", {"event": "aborted", "loop_id": other_id,
                                             "stamp": other.ended, "reason": other.reason})
            self.notes["loops interrupted by the next loop's start"] += 1
            if self.active == other_id:
                self.active = None
            if np.isfinite(last):
                latest = max(latest if latest is not None else -np.inf, last)
        if stamp is not None and latest is not None and stamp < latest:
            self.notes["clock stepped back at a loop's start"] += 1
            self.last_camera_time = None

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
                elif kind == "conditions":
                    data.conditions.append(record)
                elif kind == "loop":
                    if record["event"] == "started":
                        data.started, data.status = record.get("stamp"), "running"
                        data.loop_kind = "check" if record.get("loop_kind") == "check" else "full"
                    else:
                        data.status, data.reason = record["event"], record.get("reason", "")
                        data.ended = record.get("stamp")
                        data.executor_counts = record.get("window_frames")
            self.loops[loop_id] = data
            if data.status == "running":
                self.active = loop_id
        # The camera's order check is this process's: a run after this one's journal may start
        # its clock anew (a new simulation), and its frames are not duplicates of these.
        self.notes["loops restored from the journal"] = len(self.loops)

    def pending(self) -> list[str]:
        """Return loops that completed but were not assessed yet (e.g. before a restart)."""
        return [k for k, d in self.loops.items() if d.status == "complete"]

    def restored_ready(self) -> list[str]:
        """Hand out the loops that completed before a restart (their frames are journaled)."""
        ready = [k for k in self.pending() if k not in self._handed]
        self._handed.update(ready)
        return ready

    def mark_assessed(self, loop_id: str) -> None:
        """Record that the loop's assessment is stored; its frames are let go (memory stays
        bounded over many loops; the journal keeps them until it is pruned)."""
        if loop_id in self.loops:
            data = self.loops[loop_id]
            data.status, data.frames, data.windows, data.conditions = "assessed", [], [], []
            self._journal(loop_id, "assessed", {"time": time.time()})
            if self.journal is not None:
                self.journal.close(loop_id)

    def prune_journal(self, keep_loops: int = 0, keep_days: float = 0.0) -> list[str]:
        """Delete assessed loops' journals beyond the retention (see LoopJournal.prune)."""
        if self.journal is None:
            return []
        removed = self.journal.prune(keep_loops, keep_days)
        for loop_id in removed:
            if self.loops.get(loop_id) is not None and self.loops[loop_id].status == "assessed":
                del self.loops[loop_id]
        return removed

    # --- measurements -----------------------------------------------------------------------
    def measurements(self, loop_id: str) -> tuple[Measurements, dict]:
        """Return the loop's combined static-window measurements and what was skipped (a check
        loop needs 3 poses, a full one min_poses)."""
        data = self.loops[loop_id]
        least = 3 if data.loop_kind == "check" else max(self.min_poses, 1)
        stamps = np.array([f.stamp for f in data.frames])
        poses, skipped, commanded, counted = [], [], {}, []
        for window in data.windows:
            inside = (stamps >= window["start"]) & (stamps <= window["end"])
            frames = [f for f, k in zip(data.frames, inside) if k]
            # What the executor counted in the window (its final count, late frames included,
            # when the loop completed; else at the window's close), and what reached us.
            index = int(window["pose_index"])
            final = (data.executor_counts or {}).get(str(index), window.get("frames"))
            counted.append([index, final, len(frames)])
            pose, why = combine_window(frames, int(window["pose_index"]),
                                       min_frames=self.min_frames)
            if pose is None:
                skipped.append(why)
            else:
                poses.append(pose)
                # the loop's own joints: a compensated loop commands others, by arc-seconds
                commanded[pose.pose_index] = window.get("nominal_joints", window.get("joints"))
        if len(poses) < least:
            raise ValueError(f"loop {loop_id}: {len(poses)} usable poses (< {least}); "
                             + ("; ".join(skipped[:3]) or f"{len(data.windows)} windows"))
        measured = np.array([p.camera_from_target for p in poses])
        pose_stamps = np.array([p.stamp for p in poses])
        meas = Measurements(np.array([p.joints for p in poses]), measured,
                            np.array([p.joint_covariance for p in poses]),
                            np.array([p.covariance for p in poses]), pose_stamps,
                            None if self.systematic is None else self.systematic(measured),
                            temperatures_at(data.conditions, pose_stamps))
        info = {"windows": len(data.windows), "poses": len(poses), "skipped": skipped,
                "frames": int(sum(p.frames for p in poses)),
                "frame_outliers": int(sum(p.outliers for p in poses)),
                # a frame paired before the loop's end was known may lie past it
                "frames_journaled": int(sum(data.covers(f.stamp) for f in data.frames)),
                "window_frames": counted,     # [pose index, executor's count, journaled]
                "status": data.status, "reason": data.reason, "loop_kind": data.loop_kind,
                "controller": controller_summary(data.conditions),
                "commanded_joints": {str(k): v for k, v in commanded.items() if v is not None}}
        return meas, info

