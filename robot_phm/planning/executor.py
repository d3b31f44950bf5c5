"""Running a fixed loop: motions, arrival, settling, static windows, aborts. Pure state machine;
the loop executor node feeds it joint samples, robot state and time, and carries out its actions.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..kinematics import RobotModel
from .loop_file import Loop
from .segments import Motion, linear_path, path_times

STATES = ("idle", "moving", "settling", "dwelling", "finishing", "done", "aborted")


@dataclass(frozen=True)
class ExecutionLimits:
    """Tolerances and timeouts of a run (rad, rad/s, s)."""

    position_tolerance: float = 2e-3      # every joint this close to the pose
    rest_speed: float = 5e-3              # every joint slower than this
    settle_time: float = 0.3              # at rest this long before the window opens
    stale_after: float = 0.5              # no joint sample for this long: abort
    timeout_factor: float = 3.0           # a motion may take this x its predicted time
    timeout_margin: float = 5.0           # ... plus this
    resend_after: float = 1.0             # at rest, not there, this long after a command: resend
    min_frames: int = 0                   # camera frames a window waits for (0: dwell only) ...
    max_dwell_factor: float = 3.0         # ... for at most this x the pose's dwell when the
                                          # camera is silent (dead, or the target hidden), ...
    lagging_dwell_factor: float = 20.0    # ... and this x while it keeps delivering frames
    camera_patience: float = 2.0          # (s, steady) a frame heard this recently: alive
    finish_wait: float = 10.0             # after the last window, wait this long at most for
                                          # camera frames of its span still on their way (as
                                          # long as the estimator's sync_wait_s: under load
                                          # the camera lagged more than 2 s)


@dataclass
class Action:
    """What the node must do: 'command' (points, times), 'stop', 'window' or 'loop' (info)."""

    kind: str
    points: np.ndarray | None = None
    times: np.ndarray | None = None
    info: dict = field(default_factory=dict)


def _runnable(loop: Loop, robot: RobotModel, what: str) -> None:
    if not loop.verified:
        raise ValueError(f"the {what} is not verified: every segment must be checked by the "
                         "planner (robot-phm plan, or plan --show to re-check)")
    if len(loop.joints[0]) != robot.n_joints:
        raise ValueError(f"the {what} has {len(loop.joints[0])} joints, the {robot.name} "
                         f"{robot.n_joints}")
    outside = ~robot.within_limits(loop.joints, 1e-9)
    if outside.any():
        raise ValueError(f"{what} pose {loop.poses[int(np.argmax(outside))].name} is outside "
                         f"the {robot.name}'s joint limits")


class LoopExecutor:
    """Runs the full loop, or its check loop (a few of its poses, planning/check_loop.py):
    start(kind=...) picks which."""

    def __init__(self, loop: Loop, robot: RobotModel, motion: Motion,
                 limits: ExecutionLimits | None = None, check_loop: Loop | None = None):
        _runnable(loop, robot, "loop")
        self.loops = {"full": loop}
        if check_loop is not None:
            _runnable(check_loop, robot, "check loop")
            if check_loop.settings.get("kind") != "check":
                raise ValueError("the check loop is not a check loop (robot-phm plan --check "
                                 "writes one)")
            self.loops["check"] = check_loop
        self.kind = "full"
        self.loop, self.robot, self.motion = loop, robot, motion
        self.limits = limits or ExecutionLimits()
        self.state = "idle"
        self.index = 0
        self.loop_id = ""
        self.last_error = ""
        self.q = None
        self.qd = None
        self.sample_time = None
        self.received = None
        self.robot_state: dict = {}
        self._refused_at_command = 0
        self._deadline = 0.0
        self._since = 0.0
        self._sent = 0.0
        self._started_moving = False
        self._command: Action | None = None
        self._frames: list[float] = []
        # Camera frames per closed window, counted on: a frame of a window's span that arrives
        # after the window closed (the camera's latency) still belongs to it. The final counts go
        # out with the loop's completion, once the camera has passed the last window's end.
        self.window_frames: dict[int, int] = {}
        # The loop's straight lines, followed by IK before any run: a numerical arm's take
        # ~0.1 s each (the analytic UR one's ~1 ms), too long inside a running loop, where the
        # callbacks that see the joint states would wait (measured: stale joint states aborted
        # a 7-joint loop at its linear poses with one core busy).
        self._lines: dict = {}
        for each in self.loops.values():
            for i in range(1, len(each.poses)):
                if each.poses[i].motion == "linear":
                    self._line(i, each.poses[i - 1].joints, each)
        self._spans: list[tuple[int, float, float]] = []
        self._last_frame = -np.inf
        self._recent: deque = deque(maxlen=64)     # stamps of the frames heard lately
        self._heard_at: float | None = None         # steady time the last frame was heard
        self._complete: Action | None = None
        self.commands: np.ndarray | None = None     # (N, 6) compensated joints, or nominal

    def joints(self, index: int) -> np.ndarray:
        """Return what pose `index` is commanded at: the loop's joints, or their compensation."""
        return self.loop.poses[index].joints if self.commands is None else self.commands[index]

    @property
    def progress(self) -> str:
        return f"{min(self.index, len(self.loop.poses))}/{len(self.loop.poses)}"

    def start(self, now: float, loop_id: str, from_index: int = 0,
              steady: float | None = None, commands: np.ndarray | None = None,
              compensation: dict | None = None, kind: str = "full") -> list[Action]:
        """Begin (or resume) the loop (kind 'full') or the check loop ('check') at pose
        `from_index`; returns the first actions.

        commands: (N, 6) the joints to command at each pose instead of the loop's (a
        compensated loop); compensation: what made them, on record in the started event."""
        if self.state in ("moving", "settling", "dwelling", "finishing"):
            raise ValueError(f"a loop is already running ({self.loop_id}, pose {self.progress})")
        if kind not in self.loops:
            raise ValueError("no check loop to run (the executor's check_loop_file)"
                             if kind == "check" else f"unknown loop kind {kind!r}")
        if kind != self.kind and from_index:
            raise ValueError(f"the last run was the {self.kind} loop: resume that, or start "
                             f"the {kind} loop from its first pose")
        self.kind, self.loop = kind, self.loops[kind]
        if not 0 <= from_index < len(self.loop.poses):
            raise ValueError(f"resume index {from_index} is outside 0..{len(self.loop.poses) - 1}")
        if self.q is None or self.sample_time is None:
            raise ValueError("no joint states received yet")
        age = (now if steady is None else steady) - self.received
        if age > self.limits.stale_after:
            raise ValueError(f"no joint states received for {age:.1f} s")
        problem = self._robot_problem()
        if problem:
            raise ValueError(f"robot not ready: {problem}")
        if commands is not None:
            commands = np.asarray(commands, dtype=float)
            if commands.shape != self.loop.joints.shape or not np.all(np.isfinite(commands)):
                raise ValueError(f"compensated commands must be finite, shape "
                                 f"{self.loop.joints.shape}")
            if not np.all(self.robot.within_limits(commands, 1e-9)):
                raise ValueError("a compensated command is outside the joint limits")
        self.commands = commands
        self.loop_id, self.index, self.last_error = loop_id, from_index, ""
        self.window_frames, self._spans, self._complete = {}, [], None
        # The robot model goes on record: a recording replayed with another model is refused.
        started = Action("loop", info={"event": "started", "loop_id": loop_id, "loop_kind": kind,
                                       "loop_file": (self.loop.source.name if self.loop.source
                                                     else ""),
                                       "from_index": from_index, "poses": len(self.loop.poses),
                                       "robot": self.robot.name,
                                       "robot_chain": self.robot.chain_digest, "stamp": now,
                                       "compensation": compensation})
        return [started, *self._move(now, first=True)]

    def on_joints(self, stamp: float, q: np.ndarray, qd: np.ndarray,
                  received: float | None = None) -> None:
        """Take a joint sample (stamp on the node's clock); `received` is steady time (s).

        A sample up to a second older than the latest is dropped: after a bridge restarts, the
        dead one's last samples (still queued) must not make the arm look as if it were moving.
        One further back is a source whose clock started again, and is taken."""
        if self.sample_time is not None and self.sample_time - 1.0 < stamp <= self.sample_time:
            return
        self.sample_time, self.q, self.qd = stamp, np.asarray(q, float), np.asarray(qd, float)
        self.received = stamp if received is None else received

    def on_robot_state(self, state: dict) -> None:
        self.robot_state = state

    def on_frame(self, stamp: float, received: float | None = None) -> None:
        """Take the stamp (s, the node's clock) of an accepted camera measurement; `received`
        is steady time (s) when it was heard (default: the stamp)."""
        self._heard_at = stamp if received is None else received
        self._last_frame = max(self._last_frame, stamp)
        self._recent.append(stamp)
        if self.state == "dwelling" and stamp >= self._since:
            self._frames.append(stamp)
        for index, start, end in self._spans[-2:]:          # late frames of closed windows
            if start <= stamp <= end:
                self.window_frames[index] += 1

    def abort(self, now: float, reason: str) -> list[Action]:
        if self.state not in ("moving", "settling", "dwelling"):
            return []
        self.state, self.last_error = "aborted", reason
        return [Action("stop"), Action("loop", info={
            "event": "aborted", "loop_id": self.loop_id, "reason": reason,
            "resume_from": self.index, "stamp": now})]

    def tick(self, now: float, steady: float | None = None) -> list[Action]:
        """Advance the state machine at time now (s, the node's clock).

        Staleness is judged on `steady` (s, a clock that runs even when simulated time stops
        because the simulator died) against the steady time the last sample was received.
        """
        if self.state == "finishing":
            if self._last_frame > self._spans[-1][2] or now - self._spans[-1][2] > \
                    self.limits.finish_wait:
                self.state = "done"
                self._complete.info["window_frames"] = {str(k): v for k, v in
                                                        self.window_frames.items()}
                return [self._complete]
            return []
        if self.state not in ("moving", "settling", "dwelling"):
            return []
        lim = self.limits
        steady = now if steady is None else steady
        if self.sample_time is None or steady - self.received > lim.stale_after:
            age = ("none received" if self.sample_time is None
                   else f"last one {steady - self.received:.2f} s ago")
            return self.abort(now, f"joint states stale ({age}) at pose {self.index}")
        problem = self._robot_problem()
        if problem:
            return self.abort(now, f"{problem} at pose {self.index}")
        target = self.joints(self.index)
        there = np.max(np.abs(self.q - target)) <= lim.position_tolerance
        still = np.max(np.abs(self.qd)) <= lim.rest_speed
        self._started_moving = self._started_moving or not still
        if self.state == "moving":
            if there and still:
                self.state, self._since = "settling", now
            elif still and not self._started_moving and now - self._sent > lim.resend_after:
                # A bridge that has just (re)started may not have heard the command yet.
                self._sent = now
                return [self._command]
            elif now > self._deadline:
                return self.abort(now, f"pose {self.index} ({self.loop.poses[self.index].name}) "
                                       f"not reached in {self._deadline - self._since:.1f} s")
        elif self.state == "settling":
            if not (there and still):
                self._since = now
            elif now - self._since >= lim.settle_time:
                # a frame stamped at the very start may have been heard before this tick
                self.state, self._since = "dwelling", now
                self._frames = [t for t in self._recent if t >= now]
        elif self.state == "dwelling":
            if not (there and still):
                return self.abort(now, f"the robot moved during the static window of pose "
                                       f"{self.index}")
            pose = self.loop.poses[self.index]
            elapsed = now - self._since
            frames = sum(1 for t in self._frames if t <= now)
            # A camera that falls behind (a busy machine) gets time as long as its frames keep
            # coming; a silent one (dead, or a person in its view) up to max_dwell_factor.
            alive = self._heard_at is not None and steady - self._heard_at <= lim.camera_patience
            cap = lim.lagging_dwell_factor if alive else lim.max_dwell_factor
            if elapsed >= pose.dwell and (frames >= lim.min_frames or elapsed >= cap * pose.dwell):
                window = Action("window", info={
                    "loop_id": self.loop_id, "pose_index": self.index, "pose_name": pose.name,
                    "start": self._since, "end": now,
                    "joints": [float(v) for v in self.joints(self.index)], "frames": frames,
                    **({} if self.commands is None else {
                        "nominal_joints": [float(v) for v in pose.joints]})})
                self.window_frames[self.index] = frames
                self._spans.append((self.index, self._since, now))
                self.index += 1
                if self.index == len(self.loop.poses):
                    self.state = "finishing"
                    self._complete = Action("loop", info={"event": "complete",
                                                          "loop_id": self.loop_id,
                                                          "poses": len(self.loop.poses),
                                                          "stamp": now})
                    return [window, *self.tick(now, steady)]
                return [window, *self._move(now)]
        return []

    def _robot_problem(self) -> str | None:
        state = self.robot_state
        if state.get("emergency_stop"):
            return "emergency stop"
        if state.get("protective_stop"):
            return f"protective stop ({state.get('protective_stop_reason') or 'robot'})"
        if state and not state.get("connected", True):
            return "robot disconnected"
        if self.state == "moving" and state.get("commands_refused", 0) > self._refused_at_command:
            return f"command refused: {state.get('last_refusal', '')}"
        return None

    def _line(self, index: int, start: np.ndarray, loop: Loop | None = None):
        """Return linear_path to pose `index` (of `loop`, default the running one) from `start`,
        computed once per start joints and target."""
        target = (loop or self.loop).poses[index].base_from_flange
        key = (index, np.asarray(start, dtype=float).tobytes(), target.tobytes())
        if key not in self._lines:
            path, length = linear_path(self.robot, start, target)
            self._lines[key] = (path, length)
        path, length = self._lines[key]
        return (None if path is None else path.copy()), length      # the caller edits its end

    def _move(self, now: float, first: bool = False) -> list[Action]:
        pose = self.loop.poses[self.index]
        goal = self.joints(self.index)
        start = self.q if first else self.joints(self.index - 1)
        if pose.motion == "linear" and not first:
            path, length = self._line(self.index, start)
            if path is None:
                # Only reached from the dwelling state (first moves are joint moves), so the
                # run is active and abort() applies.
                return self.abort(now, f"straight line to {pose.name}: {length}")
            path[-1] = goal            # the line is nominal; the pose itself is compensated
            points, times = path[1:], path_times(path, length, self.motion)
        else:
            points = goal[None]
            times = np.array([self.motion.joint_move_time(start, goal)])
        self.state, self._since = "moving", now
        self._deadline = now + self.limits.timeout_factor * times[-1] + self.limits.timeout_margin
        self._refused_at_command = self.robot_state.get("commands_refused", 0)
        self._command, self._sent, self._started_moving = Action("command", points, times), now, False
        return [self._command]


def due_loop(now: float, *, full_period: float, check_period: float, last_full: float | None,
             last_check: float | None, full_pending: bool, has_check: bool) -> str | None:
    """Return which loop a periodic executor starts now ("full", "check") or None: the full
    loop when a check fired (full_pending) or its period passed, else the check loop when its
    period passed (periods 0: never on their own)."""
    if full_pending:
        return "full"
    if full_period > 0 and (last_full is None or now - last_full >= full_period):
        return "full"
    if has_check and check_period > 0 and (last_check is None
                                           or now - last_check >= check_period):
        return "check"
    return None



def warm_up_hold(advice: dict | None, waited_s: float, max_wait_s: float) -> str | None:
    """Return why a due periodic loop waits for the arm's warm-up, or None to start it now.

    It waits while the joints' temperatures change faster than the limit (the advice of
    assessment.thermal.TemperatureTrack says not comparable), for at most max_wait_s (a cell
    that never settles is still assessed, and its loops are compared through the thermal
    model); without temperatures, or before enough are known, it does not wait."""
    if not advice or advice.get("comparable") is not False:
        return None
    if waited_s >= max_wait_s:
        return None
    return f"waiting for the warm-up ({advice['message']}; {waited_s / 60:.0f} of at most " \
           f"{max_wait_s / 60:.0f} min)"
