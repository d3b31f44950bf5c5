"""The cell the loop is planned for: robot, table, obstacles, stereo rig and target, from YAML."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..io.config_file import ConfigError, Section, config_path, load_yaml, read_transform, resolve
from ..kinematics import ROBOT_NAMES, RobotModel, load_robot
from ..kinematics.se3 import invert
from ..sensing.rig import StereoRig, load_rig, look_at
from ..sensing.target import CharucoTarget, load_target

CELL_FORMAT = "robot_phm.cell"


@dataclass(frozen=True)
class Box:
    """An axis-aligned obstacle in the base frame: centre (3,) and full size (3,) m."""

    name: str
    centre: np.ndarray
    size: np.ndarray


@dataclass(frozen=True)
class Cell:
    """Everything the planner and the simulated cell need to know about the work cell.

    Frames: base is the robot's DH base; the rig's reference frame is the left camera's optical
    frame, placed at base_from_rig. The table top is the plane z = table_height in the base frame.
    """

    robot: RobotModel
    rig: StereoRig
    target: CharucoTarget
    base_from_rig: np.ndarray          # (4, 4) base <- left optical frame
    table_height: float = 0.0
    clearance: float = 0.02            # minimum distance of links to table and obstacles (m)
    obstacles: tuple[Box, ...] = ()
    max_view_angle: float = np.radians(50.0)
    image_margin_px: float = 30.0
    source: Path | None = None
    files: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.table_height >= self.robot.d[0]:
            raise ConfigError(f"cell: the table top ({self.table_height:g} m) must be below the "
                              f"shoulder axis ({self.robot.d[0]:g} m above the base)")

    @property
    def camera_from_base(self) -> np.ndarray:
        """Return the nominal left-camera <- base transform (the estimator's X)."""
        return invert(self.base_from_rig)

    def camera_centres(self) -> np.ndarray:
        """Return both optical centres (2, 3) m in the base frame."""
        right = self.base_from_rig[:3, :3] @ self.rig.right_centre_in_left() + self.base_from_rig[:3, 3]
        return np.stack([self.base_from_rig[:3, 3], right])


def _rig_pose(section: Section) -> np.ndarray:
    if section.has("eye"):
        eye, target = section.array("eye", (3,)), section.array("look_at", (3,))
        if np.linalg.norm(target - eye) < 1e-3:
            raise ConfigError(f"{section.where}: eye and look_at coincide")
        return look_at(eye, target)
    return read_transform(section)


def load_cell(path) -> Cell:
    """Return the cell described by a robot_phm.cell YAML file (rig and target files relative)."""
    path = Path(path)
    doc = load_yaml(path, CELL_FORMAT)
    name = doc.text("robot", choices=ROBOT_NAMES)
    robot = load_robot(name)
    if doc.has("joint_limits_deg"):
        limits = doc.section("joint_limits_deg")
        lower = np.radians(limits.array("lower", (6,)))
        upper = np.radians(limits.array("upper", (6,)))
        if np.any(lower >= upper) or np.any(lower < robot.lower - 1e-9) or np.any(upper > robot.upper + 1e-9):
            raise ConfigError(f"{limits.where}: need lower < upper inside the {name} limits "
                              f"(+-{np.degrees(robot.upper[0]):.0f} deg)")
        robot = robot.with_limits(lower, upper)
    rig_file, target_file = resolve(path, doc.text("rig")), resolve(path, doc.text("target"))
    table = doc.section("table", {})
    height = table.number("height", 0.0)
    if height >= robot.d[0]:
        raise ConfigError(f"{table.where}.height: the table top ({height:g} m) must be below the "
                          f"shoulder axis ({robot.d[0]:g} m above the base)")
    obstacles = []
    if doc.has("obstacles"):
        for item in doc.sections("obstacles"):
            size = item.array("size", (3,))
            if np.any(size <= 0):
                raise ConfigError(f"{item.where}.size: must be positive")
            obstacles.append(Box(item.text("name"), item.array("centre", (3,)), size))
    view = doc.section("visibility", {})
    return Cell(robot=robot, rig=load_rig(rig_file), target=load_target(target_file),
                base_from_rig=_rig_pose(doc.section("rig_pose")), table_height=height,
                clearance=table.number("clearance", 0.02, minimum=0.0),
                obstacles=tuple(obstacles),
                max_view_angle=np.radians(view.number("max_view_angle_deg", 50.0, minimum=1.0,
                                                      maximum=89.0)),
                image_margin_px=view.number("image_margin_px", 30.0, minimum=0.0),
                source=path, files={"rig": str(rig_file), "target": str(target_file)})


def default_cell_path(robot: str = "ur3") -> Path:
    """Return the shipped cell file for a robot (config/<robot>_cell.yaml)."""
    return config_path(f"{robot}_cell.yaml")
