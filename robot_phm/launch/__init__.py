"""The launcher: a robot_phm.launch file's nodes as processes (launch_ros is not on PyPI), its
parameters checked against what each node declares before anything starts (check)."""

from .graph import EXECUTABLES, MEASURING, Exit, Graph, NodeSpec, launch, load_launch

__all__ = ["EXECUTABLES", "MEASURING", "Exit", "Graph", "NodeSpec", "launch", "load_launch"]
