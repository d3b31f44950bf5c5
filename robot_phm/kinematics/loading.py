"""`load_robot`: a robot model by name, a UR shorthand or a URDF file; the one place that knows
both readers (robots.py, from_urdf.py), so neither imports the other's way in."""

from __future__ import annotations

from .from_urdf import load_urdf_spec
from .robots import RobotModel, is_urdf_spec, ur_robot


def load_robot(name: str = "ur3", *, prefix: str = "") -> RobotModel:
    """Return the robot model `name`: a shorthand ('ur3', 'ur3e', 'ur5', 'ur10') or a URDF file,
    `FILE.urdf` (the chain from the root link to the only leaf), `FILE.urdf:tip_link` or
    `FILE.urdf:base_link:tip_link`.

    `prefix` is prepended to the joint names, as the UR ROS 2 driver's tf_prefix does.
    """
    if is_urdf_spec(name):
        return load_urdf_spec(str(name), prefix=prefix)
    return ur_robot(name, prefix=prefix)
