"""Collision and line-of-sight checks of a cell in PyBullet (DIRECT mode, no GUI).

The robot comes from its own URDF, or for a UR shorthand from the exported one (kinematics/urdf.py,
cylinders per link); the target plate,
the table and the obstacles are boxes. Link pairs that touch in every configuration (neighbours
along the chain) are not checked against each other.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from ..io.process import quiet_output

with quiet_output():               # PyBullet prints its build time on import
    import pybullet
    from pybullet_utils.bullet_client import BulletClient

from ..kinematics import forward
from ..kinematics.se3 import quat_from_rotation
from ..kinematics.urdf import robot_to_urdf
from .cell import Cell

BASE = -1                      # PyBullet's index of the root link (base_link)


class CollisionWorld:
    """A PyBullet scene of the cell that answers `collision(q)` and `occluded(q)`.

    Link indices follow PyBullet (-1 the URDF's root link; for a UR shorthand 0 shoulder ...
    5 wrist_3, 6 tool0); the robot's joints are found by name.
    """

    def __init__(self, cell: Cell):
        self.cell = cell
        robot = cell.robot
        with quiet_output():           # and "argv[0]=" on connect
            self.client = BulletClient(connection_mode=pybullet.DIRECT)
        with tempfile.TemporaryDirectory() as tmp:
            urdf = Path(tmp) / "robot.urdf"
            urdf.write_text(robot.urdf or robot_to_urdf(robot))
            # The URDF's root sits where the chain's base link is the cell's base frame.
            root = np.linalg.inv(robot.root_from_base)
            self.robot_id = self.client.loadURDF(
                str(urdf), basePosition=root[:3, 3].tolist(),
                baseOrientation=quat_from_rotation(root[:3, :3]).tolist(), useFixedBase=True)
        info = [self.client.getJointInfo(self.robot_id, i)
                for i in range(self.client.getNumJoints(self.robot_id))]
        by_name = {row[1].decode(): row[0] for row in info}
        missing = [n for n in robot.joint_names if n not in by_name]
        if missing:
            raise ValueError(f"PyBullet finds no joint {missing[0]!r} in the {robot.name}'s URDF")
        self.joint_indices = [by_name[n] for n in robot.joint_names]
        w, h = cell.target.size
        margin, thick = cell.target.plate_margin, cell.target.plate_thickness
        self._plate_half = np.array([w / 2 + margin, h / 2 + margin, max(thick, 1e-3) / 2])
        self.plate_id = self._box(self._plate_half, np.zeros(3))
        self.table_id = self._box(np.array([2.0, 2.0, 0.05]),
                                  np.array([0.0, 0.0, cell.table_height - 0.05]))
        self.obstacle_ids = {box.name: self._box(box.size / 2, box.centre) for box in cell.obstacles}
        base_name = self.client.getBodyInfo(self.robot_id)[0].decode()
        self.names = {BASE: base_name, **{row[0]: row[12].decode() for row in info}}
        # How many of the chain's joints move each link (a link on a fixed joint moves with its
        # parent): neighbours along the chain touch by construction, the base and the first
        # link stand on the table, the last two carry the plate.
        chain = set(self.joint_indices)
        moved = {BASE: 0}
        for row in info:                  # PyBullet lists parents before children
            moved[row[0]] = moved[row[16]] + (row[0] in chain)
        links = sorted(moved)
        n = robot.n_joints
        self.self_pairs = [(a, b) for a in links for b in links
                           if a < b and abs(moved[a] - moved[b]) >= 2]
        self.table_links = [k for k in links if moved[k] >= 2]
        self.obstacle_links = links
        self.plate_links = [k for k in links if moved[k] <= n - 2]

    def close(self) -> None:
        if self.client is not None:
            self.client.disconnect()
            self.client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _box(self, half_extents: np.ndarray, centre: np.ndarray) -> int:
        shape = self.client.createCollisionShape(pybullet.GEOM_BOX,
                                                 halfExtents=[float(v) for v in half_extents])
        return self.client.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape,
                                           basePosition=[float(v) for v in centre])

    def set_configuration(self, q: np.ndarray) -> np.ndarray:
        """Place robot and plate at joints q (6,) rad; return base_from_target (4, 4)."""
        for j, angle in zip(self.joint_indices, q):
            self.client.resetJointState(self.robot_id, j, float(angle))
        base_from_target = forward(self.cell.robot, q) @ self.cell.target.flange_from_target
        plate_centre = base_from_target @ np.r_[self.cell.target.centre
                                                + [0, 0, self._plate_half[2]], 1.0]
        self.client.resetBasePositionAndOrientation(
            self.plate_id, plate_centre[:3].tolist(),
            quat_from_rotation(base_from_target[:3, :3]).tolist())
        return base_from_target

    def _near(self, body_a, body_b, distance, link_a=None, link_b=None) -> bool:
        kwargs = {}
        if link_a is not None:
            kwargs["linkIndexA"] = link_a
        if link_b is not None:
            kwargs["linkIndexB"] = link_b
        return bool(self.client.getClosestPoints(body_a, body_b, distance, **kwargs))

    def collision(self, q: np.ndarray) -> str | None:
        """Return None if configuration q (6,) is free, else which parts touch."""
        self.set_configuration(q)
        clearance = self.cell.clearance
        for a, b in self.self_pairs:
            if self._near(self.robot_id, self.robot_id, 0.0, a, b):
                return f"{self.names[a]} hits {self.names[b]}"
        for link in self.plate_links:
            if self._near(self.plate_id, self.robot_id, 0.0, None, link):
                return f"target plate hits {self.names[link]}"
        for link in self.table_links:
            if self._near(self.table_id, self.robot_id, clearance, None, link):
                return f"{self.names[link]} within {clearance * 1e3:.0f} mm of the table"
        if self._near(self.table_id, self.plate_id, clearance):
            return f"target plate within {clearance * 1e3:.0f} mm of the table"
        for name, body in self.obstacle_ids.items():
            if self._near(body, self.plate_id, clearance):
                return f"target plate within {clearance * 1e3:.0f} mm of {name}"
            for link in self.obstacle_links:
                if self._near(body, self.robot_id, clearance, None, link):
                    return f"{self.names[link]} within {clearance * 1e3:.0f} mm of {name}"
        return None

    def occluded(self, q: np.ndarray, eyes: np.ndarray, points_target: np.ndarray) -> str | None:
        """Return None if every eye (E, 3) sees every target point (M, 3), else what blocks it."""
        base_from_target = self.set_configuration(q)
        pts = points_target @ base_from_target[:3, :3].T + base_from_target[:3, 3]
        starts, ends = [], []
        for eye in eyes:
            for p in pts:
                ray = p - eye
                # Start 5 cm out of the lens (the camera's own housing does not count) and stop
                # 2 mm before the printed face (nor does the plate itself).
                starts.append((eye + 0.05 * ray / np.linalg.norm(ray)).tolist())
                ends.append((p - 0.002 * ray / np.linalg.norm(ray)).tolist())
        for hit in self.client.rayTestBatch(starts, ends):
            if hit[0] >= 0:
                body, link = hit[0], hit[1]
                if body == self.robot_id:
                    return f"line of sight blocked by {self.names.get(link, link)}"
                if body == self.plate_id:
                    return "line of sight blocked by the target plate (seen from behind)"
                name = next((n for n, b in self.obstacle_ids.items() if b == body), "the table")
                return f"line of sight blocked by {name}"
        return None
