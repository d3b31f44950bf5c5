"""Fixed-loop files (YAML): the poses a loop visits, in order, and how each is reached.

Readable without this package: plain YAML, SI units, joints in rad in `joint_names` order, TCP
poses as base_from_tool0 (the flange, TCP offset zero) with position (m) and quaternion (x, y, z, w).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..io.config_file import (ConfigError, dump_yaml, load_yaml, read_transform, resolve,
                              transform_to_dict)
from ..kinematics import is_urdf_spec, load_robot
from ..kinematics.robots import split_urdf_spec
from ..storage.files import write_text_atomic
from .cell import robot_spec

LOOP_FORMAT = "robot_phm.fixed_loop"
LOOP_VERSION = 1
MOTIONS = ("joint", "linear")


@dataclass
class LoopPose:
    """One stop of the loop: joints (n,) rad, base_from_tool0 (4, 4), how it is reached."""

    name: str
    joints: np.ndarray
    base_from_flange: np.ndarray
    motion: str            # 'joint' (moveJ) or 'linear' (moveL) from the previous pose
    dwell: float           # s at rest at this pose
    move_time: float = 0.0  # predicted s of the motion that reaches it


@dataclass
class Loop:
    """A fixed loop: robot, poses in execution order, planner settings and scores."""

    robot: str
    joint_names: list[str]
    poses: list[LoopPose]
    cell: str | None = None            # cell file (absolute, or relative to the loop file)
    settings: dict = field(default_factory=dict)
    scores: dict = field(default_factory=dict)
    verified: bool = False             # every segment checked by the planner
    source: Path | None = None

    @property
    def joints(self) -> np.ndarray:
        """Return all poses' joints (N, n) rad."""
        return np.array([p.joints for p in self.poses])

    def cell_path(self) -> Path | None:
        if self.cell is None:
            return None
        return resolve(self.source, self.cell) if self.source else Path(self.cell)


def _round(values, digits=9) -> list[float]:
    return [round(float(v), digits) + 0.0 for v in values]


def _round_scores(value):
    """Round floats in nested scores to 4 significant digits, so files are stable."""
    if isinstance(value, dict):
        return {k: _round_scores(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_round_scores(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(f"{float(value):.4g}")
    if isinstance(value, np.integer):
        return int(value)
    return value


def loop_to_dict(loop: Loop, folder: Path | None = None) -> dict:
    """Return the YAML document of a loop; the cell and a URDF are made relative to `folder`."""
    cell, robot = loop.cell, loop.robot
    if cell is not None and folder is not None:
        cell = os.path.relpath(Path(cell).resolve(), Path(folder).resolve())
    if is_urdf_spec(robot) and folder is not None:
        urdf, rest = split_urdf_spec(robot)
        if Path(urdf).is_file():
            robot = os.path.relpath(Path(urdf).resolve(), Path(folder).resolve()) + rest
    return {
        "format": LOOP_FORMAT, "version": LOOP_VERSION, "robot": robot,
        "joint_names": list(loop.joint_names), "tcp_frame": "tool0", "cell": cell,
        "verified": bool(loop.verified), "settings": _round_scores(loop.settings),
        "scores": _round_scores(loop.scores),
        "poses": [{"name": p.name, "joints": _round(p.joints),
                   "tcp": transform_to_dict(p.base_from_flange), "motion": p.motion,
                   "dwell": float(p.dwell), "move_time": round(float(p.move_time), 3)}
                  for p in loop.poses],
    }


def save_loop(loop: Loop, path) -> Path:
    """Write the loop atomically as YAML."""
    path = Path(path)
    doc = loop_to_dict(loop, path.parent)
    header = ("# Fixed measurement loop written by `robot-phm plan`. Joints in rad, positions in m,\n"
              "# quaternions xyzw; tcp is base_from_tool0. Format: README.md, 'Loop files'.\n")
    return write_text_atomic(path, header + dump_yaml(doc))


def load_loop(path) -> Loop:
    """Return the loop in a robot_phm.fixed_loop file; errors name the pose and field."""
    path = Path(path)
    doc = load_yaml(path, LOOP_FORMAT)
    if doc.integer("version") > LOOP_VERSION:
        raise ConfigError(f"{path}: version {doc.data['version']} is newer than this reader "
                          f"({LOOP_VERSION})")
    name = robot_spec(path, doc.text("robot"), f"{path}: robot")
    robot = load_robot(name)
    names = doc.data.get("joint_names")
    if names != list(robot.joint_names):
        raise ConfigError(f"{path}: joint_names {names!r} do not match the {name}'s "
                          f"{list(robot.joint_names)!r}")
    poses = []
    for item in doc.sections("poses"):
        q = item.array("joints", (robot.n_joints,))
        if not robot.within_limits(q, tolerance=1e-9):
            raise ConfigError(f"{item.where}.joints: outside the {name}'s joint limits")
        poses.append(LoopPose(item.text("name"), q, read_transform(item.section("tcp")),
                              item.text("motion", choices=MOTIONS),
                              item.number("dwell", minimum=0.0),
                              item.number("move_time", 0.0, minimum=0.0)))
    if not poses:
        raise ConfigError(f"{path}: poses is empty")
    cell = doc.data.get("cell")
    if cell is not None and not isinstance(cell, str):
        raise ConfigError(f"{path}: cell: expected a file name")
    return Loop(name, list(names), poses, cell, dict(doc.data.get("settings") or {}),
                dict(doc.data.get("scores") or {}), doc.data.get("verified") is True, path)
