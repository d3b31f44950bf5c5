"""Motions between loop poses: straight TCP lines and joint-space moves, checked and timed.

A straight line is followed by IK at sample spacing (a UR arm's analytic branches, any other arm's
Newton from the sample before), tracking the branch continuously from the start; it must stay away
from singularities, inside the limits and collision-free. A joint move interpolates linearly in
joint space (what moveJ does) and is checked for collisions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..kinematics import RobotModel, forward, inverse_many, jacobian
from ..kinematics.inverse import newton
from .collision import CollisionWorld

LINEAR_STEP = 0.01            # m between samples of a straight line
ROTATION_STEP = np.radians(2.0)
JOINT_STEP = np.radians(2.0)  # largest joint change between samples of a joint move
MAX_TRACKING_JUMP = 0.15      # rad between neighbouring line samples: more is a branch flip
AMBIGUOUS_ROTATION = np.radians(5.0)   # straight lines must turn the tool less than 175 deg


@dataclass(frozen=True)
class Singularity:
    """Margins from singularities (METHOD.md section 5): a UR arm's three by name; any other
    arm's by the condition number of its Jacobian (positions in units of its reach)."""

    wrist: float = np.radians(10.0)      # |sin q5| >= sin(wrist)
    elbow: float = np.radians(10.0)      # |sin q3| >= sin(elbow)
    shoulder: float = 0.05               # wrist centre this far (m) from joint 1's axis plane
    condition: float = 60.0              # other arms: cond(J) below this

    @staticmethod
    def shoulder_gap_sq(robot: RobotModel, q: np.ndarray) -> np.ndarray:
        """Return c^2 (N,) m^2: the wrist centre's squared distance from the plane through joint
        1's axis and the shoulder offset (the radial distance c of the IK, r^2 = c^2 + d4^2)."""
        pose = forward(robot, np.atleast_2d(q))
        p5 = pose[:, :3, 3] - robot.d[5] * pose[:, :3, 2]
        return p5[:, 0] ** 2 + p5[:, 1] ** 2 - robot.d[3] ** 2

    @staticmethod
    def jacobian_condition(robot: RobotModel, q: np.ndarray) -> np.ndarray:
        """Return cond(J) (N,) of the flange Jacobian with its position rows over the reach."""
        jac = jacobian(robot, np.atleast_2d(q))
        jac[:, :3] /= max(robot.reach(), 1e-3)
        sv = np.linalg.svd(jac, compute_uv=False)
        return sv[:, 0] / np.maximum(sv[:, -1], 1e-300)

    def clear(self, robot: RobotModel, q: np.ndarray) -> np.ndarray:
        """Return (N,) bool: configurations q (N, n) that keep all margins."""
        q = np.atleast_2d(q)
        if not robot.is_ur:
            return self.jacobian_condition(robot, q) < self.condition
        return ((np.abs(np.sin(q[:, 4])) >= np.sin(self.wrist))
                & (np.abs(np.sin(q[:, 2])) >= np.sin(self.elbow))
                & (self.shoulder_gap_sq(robot, q) >= self.shoulder ** 2))

    def reason(self, robot: RobotModel, q: np.ndarray) -> str | None:
        """Return None if q (n,) keeps the margins, else which singularity is near."""
        if not robot.is_ur:
            cond = float(self.jacobian_condition(robot, q)[0])
            if cond >= self.condition:
                return f"near a singularity (Jacobian condition {cond:.0f})"
            return None
        if abs(np.sin(q[4])) < np.sin(self.wrist):
            return f"wrist singularity (q5 = {np.degrees(q[4]):.1f} deg)"
        if abs(np.sin(q[2])) < np.sin(self.elbow):
            return f"elbow singularity (q3 = {np.degrees(q[2]):.1f} deg)"
        c = np.sqrt(max(float(self.shoulder_gap_sq(robot, q)[0]), 0.0))
        if c < self.shoulder:
            return f"shoulder singularity (wrist centre {c * 1e3:.0f} mm from joint 1's axis)"
        return None


def trapezoid_time(distance: np.ndarray, speed: np.ndarray, acceleration: np.ndarray) -> np.ndarray:
    """Return the time (s) of a rest-to-rest trapezoidal (or triangular) move of `distance`."""
    distance = np.abs(np.asarray(distance, dtype=float))
    ramp = speed ** 2 / acceleration
    return np.where(distance < ramp, 2 * np.sqrt(distance / acceleration),
                    distance / speed + speed / acceleration)


def trapezoid_fraction(t: float, duration: float, distance: float, speed: float,
                        acceleration: float) -> tuple[float, float]:
    """Return (s, ds/dt) in [0, 1] of a rest-to-rest trapezoid of `duration` over `distance`."""
    if duration <= 0 or distance <= 0:
        return 1.0, 0.0
    # Pick the peak speed that makes the trapezoid last exactly `duration` at this acceleration.
    disc = max(duration ** 2 / 4 - distance / acceleration, 0.0)
    v = min(speed, acceleration * (duration / 2 - np.sqrt(disc)))
    ramp = v / acceleration
    t = min(max(t, 0.0), duration)
    if t < ramp:
        s, ds = 0.5 * acceleration * t * t, acceleration * t
    elif t > duration - ramp:
        r = duration - t
        s, ds = distance - 0.5 * acceleration * r * r, acceleration * r
    else:
        s, ds = 0.5 * acceleration * ramp * ramp + v * (t - ramp), v
    return min(s / distance, 1.0), ds / distance


def synchronised_profile(delta: np.ndarray, speed: np.ndarray,
                         acceleration) -> tuple[float, float] | None:
    """Return (speed, acceleration) of the shared profile s(t) in [0, 1] of a synchronised move.

    All joints start and stop together, so the most constrained joint bounds the profile:
    |delta_j| ds/dt <= speed_j and |delta_j| d2s/dt2 <= acceleration_j. None: nothing moves.
    """
    delta = np.abs(np.asarray(delta, dtype=float))
    moving = delta > 1e-12
    if not moving.any():
        return None
    acceleration = np.broadcast_to(np.asarray(acceleration, dtype=float), delta.shape)
    return (float(np.min(np.asarray(speed)[moving] / delta[moving])),
            float(np.min(acceleration[moving] / delta[moving])))


@dataclass(frozen=True)
class Motion:
    """Limits of the loop's motions: joint speed/acceleration (rad/s, rad/s^2), TCP (m/s, m/s^2)."""

    joint_speed: np.ndarray
    joint_acceleration: float = 1.4
    linear_speed: float = 0.25
    linear_acceleration: float = 1.2

    def joint_move_time(self, q_from: np.ndarray, q_to: np.ndarray) -> float:
        """Return the time (s) of a synchronised joint move (all joints start and stop together)."""
        profile = synchronised_profile(np.asarray(q_to, float) - np.asarray(q_from, float),
                                       self.joint_speed, self.joint_acceleration)
        return 0.0 if profile is None else float(trapezoid_time(1.0, *profile))

    def linear_move_time(self, path: np.ndarray, length: float) -> float:
        """Return the time (s) of a straight move of `length` m through joint samples (M, 6)."""
        tcp = float(trapezoid_time(length, self.linear_speed, self.linear_acceleration))
        joint_bound = float(np.sum(np.max(np.abs(np.diff(path, axis=0)) / self.joint_speed,
                                          axis=1)))
        return max(tcp, joint_bound)


def _branch_continuous(previous: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """Return the candidate (8, 6) nearest previous (6,), unwrapped next to it (no 2 pi jumps)."""
    diff = np.mod(candidates - previous + np.pi, 2 * np.pi) - np.pi
    dist = np.where(np.isnan(diff).any(axis=1), np.inf, np.abs(diff).max(axis=1))
    best = int(np.argmin(dist))
    return previous + diff[best], dist[best]


def linear_path(robot: RobotModel, q_start: np.ndarray, base_from_flange_end: np.ndarray):
    """Return (joint samples (M, 6), length m) following a straight flange line, or a reason.

    Position moves on a line and orientation by slerp; IK is tracked from q_start. Returns
    (None, reason) when IK breaks (out of reach, or a jump larger than MAX_TRACKING_JUMP).
    """
    start = forward(robot, q_start)
    length = float(np.linalg.norm(base_from_flange_end[:3, 3] - start[:3, 3]))
    rotations = Rotation.from_matrix(np.stack([start[:3, :3], base_from_flange_end[:3, :3]]))
    angle = float(np.linalg.norm((rotations[1] * rotations[0].inv()).as_rotvec()))
    if angle > np.pi - AMBIGUOUS_ROTATION:
        # Near 180 deg the slerp's direction (and so the way the wrist turns) flips with noise.
        return None, (f"straight line turns the tool {np.degrees(angle):.1f} deg: the direction is "
                      "ambiguous near 180 deg")
    n = max(2, int(np.ceil(max(length / LINEAR_STEP, angle / ROTATION_STEP))) + 1)
    s = np.linspace(0.0, 1.0, n)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Slerp([0.0, 1.0], rotations)(s).as_matrix()
    poses[:, :3, 3] = (1 - s)[:, None] * start[:3, 3] + s[:, None] * base_from_flange_end[:3, 3]
    if not robot.is_ur:
        return _tracked_path(robot, poses, q_start, s, length)
    solutions, _ = inverse_many(robot, poses, q6_reference=q_start[5])
    path = np.empty((n, 6))
    path[0] = q_start
    for i in range(1, n):
        path[i], jump = _branch_continuous(path[i - 1], solutions[i])
        if not np.isfinite(jump):
            return None, f"straight line leaves the reach {100 * s[i]:.0f}% of the way"
        if jump > MAX_TRACKING_JUMP:
            return None, (f"IK not continuous {100 * s[i]:.0f}% of the way (a joint would jump "
                          f"{np.degrees(jump):.0f} deg: branch flip)")
    return path, length


def _tracked_path(robot: RobotModel, poses: np.ndarray, q_start: np.ndarray, s: np.ndarray,
                  length: float):
    """A numerical arm's straight line: each sample by Newton from the one before (the
    least-norm step, so a redundant arm's self-motion stays still). For a redundant arm where
    the line ends on its self-motion depends on this path: the planner stores that end as the
    pose's joints and the executor follows the same computation (verify_loop checks both)."""
    path = np.empty((len(poses), robot.n_joints))
    path[0] = q_start
    for i in range(1, len(poses)):
        q, err = newton(robot, poses[i:i + 1], path[i - 1:i], 30)
        if err[0] >= 1e-9:
            return None, f"straight line leaves the reach {100 * s[i]:.0f}% of the way"
        jump = float(np.abs(q[0] - path[i - 1]).max())
        if jump > MAX_TRACKING_JUMP:
            return None, (f"IK not continuous {100 * s[i]:.0f}% of the way (a joint would jump "
                          f"{np.degrees(jump):.0f} deg)")
        path[i] = q[0]
    return path, length


def check_linear(world: CollisionWorld, singularity: Singularity, q_start: np.ndarray,
                 base_from_flange_end: np.ndarray):
    """Return (joint samples (M, 6), length) of a verified straight move, or (None, reason)."""
    robot = world.cell.robot
    path, length = linear_path(robot, q_start, base_from_flange_end)
    if path is None:
        return None, length
    inside = robot.within_limits(path, tolerance=1e-9)
    if not np.all(inside):
        i = int(np.argmin(inside))
        return None, f"straight line leaves the joint limits at sample {i} of {len(path)}"
    for i, q in enumerate(path):
        reason = singularity.reason(robot, q) or world.collision(q)
        if reason:
            return None, f"straight line: {reason} at {100 * i / (len(path) - 1):.0f}%"
    return path, length


def joint_path(q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
    """Return samples (M, 6) of a joint-space line, no joint moving more than JOINT_STEP apart."""
    n = max(2, int(np.ceil(np.max(np.abs(q_to - q_from)) / JOINT_STEP)) + 1)
    s = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - s) * q_from + s * q_to


def check_joint_move(world: CollisionWorld, q_from: np.ndarray, q_to: np.ndarray):
    """Return (joint samples (M, 6), None) of a verified joint move, or (None, reason)."""
    path = joint_path(q_from, q_to)
    for i, q in enumerate(path[1:-1], start=1):
        reason = world.collision(q)
        if reason:
            return None, f"joint move: {reason} at {100 * i / (len(path) - 1):.0f}%"
    return path, None


def verify_loop(world: CollisionWorld, singularity: Singularity, motion: Motion, poses) -> tuple:
    """Re-check every segment of a loop's poses (LoopPose list) in order.

    Returns (problems: list of str, move_times: (N,) s). The first pose is reached by a joint move
    from wherever the robot is, so only its own configuration is checked.
    """
    robot = world.cell.robot
    problems, times = [], np.zeros(len(poses))
    first = world.collision(poses[0].joints)
    if first:
        problems.append(f"{poses[0].name}: {first}")
    for i in range(1, len(poses)):
        prev, pose = poses[i - 1], poses[i]
        if pose.motion == "linear":
            path, info = check_linear(world, singularity, prev.joints, pose.base_from_flange)
            if path is not None and np.max(np.abs(path[-1] - pose.joints)) > 1e-4:
                path, info = None, "the straight line ends in other joint angles than the file's"
            if path is not None:
                times[i] = motion.linear_move_time(path, info)
        else:
            path, info = check_joint_move(world, prev.joints, pose.joints)
            times[i] = motion.joint_move_time(prev.joints, pose.joints)
            reached = forward(robot, pose.joints)
            if path is not None and np.max(np.abs(reached - pose.base_from_flange)) > 1e-6:
                path, info = None, "its joints do not reach its tcp pose"
        if path is None:
            problems.append(f"{prev.name} -> {pose.name} ({pose.motion}): {info}")
    return problems, times


def path_times(path: np.ndarray, length: float, motion: Motion) -> np.ndarray:
    """Return times (M-1,) s at which a straight move reaches path[1:] (M, 6).

    The TCP follows a trapezoid in arclength over linear_move_time; samples are equally spaced
    along the line, so sample i sits at fraction i / (M - 1).
    """
    duration = motion.linear_move_time(path, length)
    n = len(path) - 1
    # Invert s(t) of a trapezoid with the TCP's acceleration stretched to `duration`.
    t_grid = np.linspace(0.0, duration, 50 * n + 1)
    s_grid = np.array([trapezoid_fraction(t, duration, max(length, 1e-9), motion.linear_speed,
                                           motion.linear_acceleration)[0] for t in t_grid])
    s_grid = np.maximum.accumulate(s_grid)
    times = np.interp(np.arange(1, n + 1) / n, s_grid, t_grid)
    times[-1] = duration
    return np.maximum.accumulate(times)
