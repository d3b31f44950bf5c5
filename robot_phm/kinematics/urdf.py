"""URDF export of a robot model with simple cylinder collision geometry.

Each joint transform A_j = Rz(q_j) origins[j] is split so that joint j+1's origin is the constant
origins[j] (for a DH arm Tz(d_j) Tx(a_j) Rx(alpha_j)): the URDF's FK at tool0 is then `forward`
exactly. For the UR shorthands link names follow UR's description (base_link_inertia is folded into
base_link; base_link is the DH base here, i.e. UR's `base` frame); other arms get link_0 .. link_n.
"""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

import numpy as np

from .robots import RobotModel

LINK_NAMES = ("base_link", "shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link",
              "wrist_2_link", "wrist_3_link")
FLANGE_LINK = "tool0"


def rpy_from_rotation(rot: np.ndarray) -> tuple[float, float, float]:
    """Return URDF fixed-axis roll, pitch, yaw (rad) with R = Rz(yaw) Ry(pitch) Rx(roll)."""
    pitch = np.arctan2(-rot[2, 0], np.hypot(rot[0, 0], rot[1, 0]))
    roll = np.arctan2(rot[2, 1], rot[2, 2])
    yaw = np.arctan2(rot[1, 0], rot[0, 0])
    return float(roll), float(pitch), float(yaw)


def _origin(xyz, rpy=(0.0, 0.0, 0.0)) -> str:
    return (f'<origin xyz="{xyz[0]:.17g} {xyz[1]:.17g} {xyz[2]:.17g}" '
            f'rpy="{rpy[0]:.17g} {rpy[1]:.17g} {rpy[2]:.17g}"/>')


def link_names(robot: RobotModel) -> tuple[str, ...]:
    """Return the n + 1 link names robot_to_urdf writes (base first), then the flange's."""
    if robot.is_ur:
        return LINK_NAMES
    return tuple(f"link_{j}" for j in range(robot.n_joints + 1))


def _cylinder_between(start: np.ndarray, end: np.ndarray, radius: float) -> str:
    """Return a collision element: a cylinder from start to end (link coordinates, m)."""
    axis = end - start
    length = float(np.linalg.norm(axis))
    u = axis / length
    # A URDF cylinder lies along its local z; tilt z onto u.
    pitch = float(np.arccos(np.clip(u[2], -1, 1)))
    yaw = float(np.arctan2(u[1], u[0]))
    rot = (np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
           @ np.array([[np.cos(pitch), 0, np.sin(pitch)], [0, 1, 0],
                       [-np.sin(pitch), 0, np.cos(pitch)]]))
    mid = 0.5 * (start + end)
    return (f"    <collision>{_origin(mid, rpy_from_rotation(rot))}"
            f'<geometry><cylinder radius="{radius:.6g}" length="{length:.9g}"/></geometry>'
            f"</collision>\n")


def _link(name: str, mass: float, segments: list[tuple[np.ndarray, np.ndarray]],
          radius: float) -> str:
    body = [f"  <link name={quoteattr(name)}>\n"]
    centre = np.zeros(3) if not segments else np.mean([0.5 * (s + e) for s, e in segments], axis=0)
    inertia = max(mass * radius * radius / 2, 1e-6)
    body.append(f"    <inertial>{_origin(centre)}<mass value=\"{mass:.6g}\"/>"
                f'<inertia ixx="{inertia:.6g}" ixy="0" ixz="0" iyy="{inertia:.6g}" iyz="0" '
                f'izz="{inertia:.6g}"/></inertial>\n')
    for start, end in segments:
        if np.linalg.norm(end - start) > 1e-9:
            body.append(_cylinder_between(start, end, radius))
    body.append("  </link>\n")
    return "".join(body)


def robot_to_urdf(robot: RobotModel, *, joint_effort: float = 150.0,
                  origins: np.ndarray | None = None) -> str:
    """Return a URDF document (str) for `robot`: links, revolute joints, collision cylinders.

    tool0 is the flange; its FK equals `forward(robot, q)` for every q. origins: the joints'
    and tool0's origins (n + 1, 4, 4) in place of the robot's (`RobotModel.origins`), e.g. with
    identified constant errors; the collision geometry stays nominal.
    """
    origins = robot.origins if origins is None else np.asarray(origins, dtype=float)
    radius = robot.link_radius
    names = link_names(robot)
    masses = list(robot.link_masses) + [1.0] * robot.n_joints
    parts = [f'<?xml version="1.0"?>\n<robot name={quoteattr(robot.name)}>\n']
    # Base: a pedestal cylinder below the shoulder, ending under joint 1's housing.
    parts.append(_link(names[0], 2.0, [(np.zeros(3), np.array([0, 0, 0.05]))], radius * 1.2))
    for j in range(robot.n_joints):
        # The link after joint j carries the segment along its z and then to the next joint.
        end = robot.origins[j + 1][:3, 3]
        knee = np.array([0.0, 0.0, end[2]])
        start = np.array([0, 0, 0.05]) if j == 0 and robot.is_ur else np.zeros(3)
        segments = [(start, knee), (knee, end)]
        parts.append(_link(names[j + 1], masses[j], segments,
                           radius * (0.8 if j >= robot.n_joints // 2 else 1.0)))
    parts.append(_link(FLANGE_LINK, 1e-3, [], 0.01))
    for j in range(robot.n_joints):
        parent_const = origins[j]
        parts.append(
            f"  <joint name={quoteattr(robot.joint_names[j])} type=\"revolute\">"
            f"<parent link={quoteattr(names[j])}/><child link={quoteattr(names[j + 1])}/>"
            f"{_origin(parent_const[:3, 3], rpy_from_rotation(parent_const[:3, :3]))}"
            f'<axis xyz="0 0 1"/><limit lower="{robot.lower[j]:.17g}" upper="{robot.upper[j]:.17g}" '
            f'effort="{joint_effort:g}" velocity="{robot.max_speed[j]:.6g}"/></joint>\n')
    last = origins[-1]
    parts.append(
        f'  <joint name="flange_fixed" type="fixed"><parent link={quoteattr(names[-1])}/>'
        f"<child link={quoteattr(FLANGE_LINK)}/>"
        f"{_origin(last[:3, 3], rpy_from_rotation(last[:3, :3]))}</joint>\n")
    parts.append("</robot>\n")
    return "".join(parts)
