"""robot_phm: quick positional health assessment of robot arms (NIST method), ROS 2 Jazzy."""

__version__ = "0.1.0"
