"""The cell the loop is planned for: robot, table, obstacles, stereo rig and target, from YAML."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..io.config_file import ConfigError, Section, config_path, load_yaml, read_transform, resolve
from ..kinematics import ROBOT_NAMES, RobotModel, is_urdf_spec, load_robot
from ..kinematics.robots import split_urdf_spec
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

    Frames: base is the robot's base (a UR shorthand's DH base, a URDF's base link); the rig's
    reference frame is the left camera's optical frame, placed at base_from_rig. The table top is
    the plane z = table_height in the base frame.
    """

    robot: RobotModel
    rig: StereoRig
    target: CharucoTarget
    base_from_rig: np.ndarray          # (4, 4) base <- left optical frame
    table_height: float = 0.0
    clearance: float = 0.02            # minimum distance of links to table and obstacles (m)
    obstacles: tuple[Box, ...] = ()
    max_view_angle: float = np.radians(50.0)
    max_distance: float = 1.6          # board centre from each camera (m): detection's reach
    image_margin_px: float = 30.0
    source: Path | None = None
    files: dict = field(default_factory=dict)

    def __post_init__(self):
        shoulder = float(self.robot.shoulder()[2])
        if self.table_height >= shoulder:
            raise ConfigError(f"cell: the table top ({self.table_height:g} m) must be below the "
                              f"shoulder axis ({shoulder:g} m above the base)")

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


def robot_spec(file, spec: str, where: str) -> str:
    """Return a robot named in a file: a shorthand as it is, a URDF (`X.urdf[:base]:tip`)
    relative to the file that names it; a clear error for neither."""
    if not is_urdf_spec(spec):
        if spec not in ROBOT_NAMES:
            raise ConfigError(f"{where}: {spec!r} is not one of {', '.join(ROBOT_NAMES)} nor a "
                              "URDF file (X.urdf[:base_link]:tip_link)")
        return spec
    urdf, rest = split_urdf_spec(spec)
    if not Path(urdf).is_absolute() and (Path(file).parent / urdf).is_file():
        return str(Path(file).parent / urdf) + rest
    return spec


def load_cell(path) -> Cell:
    """Return the cell described by a robot_phm.cell YAML file (rig and target files relative)."""
    path = Path(path)
    doc = load_yaml(path, CELL_FORMAT)
    name = robot_spec(path, doc.text("robot"), f"{doc.where}.robot")
    robot = load_robot(name)
    if doc.has("joint_limits_deg"):
        limits = doc.section("joint_limits_deg")
        lower = np.radians(limits.array("lower", (robot.n_joints,)))
        upper = np.radians(limits.array("upper", (robot.n_joints,)))
        if np.any(lower >= upper) or np.any(lower < robot.lower - 1e-9) or np.any(upper > robot.upper + 1e-9):
            raise ConfigError(f"{limits.where}: need lower < upper inside the {name} limits "
                              f"(+-{np.degrees(robot.upper[0]):.0f} deg)")
        robot = robot.with_limits(lower, upper)
    rig_file, target_file = resolve(path, doc.text("rig")), resolve(path, doc.text("target"))
    table = doc.section("table", {})
    height = table.number("height", 0.0)
    if height >= robot.shoulder()[2]:
        raise ConfigError(f"{table.where}.height: the table top ({height:g} m) must be below the "
                          f"shoulder axis ({robot.shoulder()[2]:g} m above the base)")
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
                max_distance=view.number("max_distance_m", 1.6, minimum=0.1),
                source=path, files={"rig": str(rig_file), "target": str(target_file)})


def default_cell_path(robot: str = "ur3") -> Path:
    """Return the shipped cell file for a robot (config/<robot>_cell.yaml; for a URDF,
    config/<its file's stem>_cell.yaml)."""
    if is_urdf_spec(robot):
        robot = Path(split_urdf_spec(robot)[0]).stem
    return config_path(f"{robot}_cell.yaml")
