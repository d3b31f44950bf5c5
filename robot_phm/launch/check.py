"""Check a launch file's parameters against what each node declares, before anything starts.

The nodes' `declare(...)` calls are the one place their parameters are defined; they are read
here from the node modules' source (not imported: no ROS, no side effects). ROS parameters are
statically typed: a float parameter given the integer 5 or a string given to an integer makes
the node die at start, so such a value is an error here; a name the node does not declare is
most likely misspelt (ROS would ignore it silently and the node run on its default): it is
returned apart, with the nearest declared name, for the launcher to refuse.
"""

from __future__ import annotations

import ast
import re
from functools import lru_cache
from pathlib import Path

MODULES = {"joint_state_bridge": "joint_state_bridge", "stereo_camera": "stereo_camera",
           "loop_executor": "loop_executor", "health_estimator": "health_estimator",
           "bag_recorder": "recorder", "sim_camera_driver": "sim_camera_driver",
           "compensator": "compensator",
           # Nodes that share a module: (module, the classes whose declarations are theirs).
           "opcua_server": ("dashboards", ("_DashboardNode", "OpcUaServerNode")),
           "metrics_exporter": ("dashboards", ("_DashboardNode", "MetricsExporterNode")),
           "foxglove_bridge": ("dashboards", ("_DashboardNode", "FoxgloveBridgeNode"))}
BUILT_IN = {"use_sim_time": bool}       # declared by rclpy itself
# ROS 2's QoS overrides, declared by rclpy for the topics a node offers them on (io of other
# programs: the camera's image subscriptions and pose publisher, the driver stand-in's images).
QOS_OVERRIDE = re.compile(r"qos_overrides\./[\w/~]+\.(publisher|subscription)\."
                          r"(reliability|durability|history|depth)")
QOS_TYPES = {"reliability": str, "durability": str, "history": str, "depth": int}
UNKNOWN = object()                       # default not a literal: any type is let through
ORDER = object()                         # nodes.common.declare_order: an integer or 'auto'


def _literal_type(node: ast.expr):
    """Return the Python type of a default written in the source (list -> (list, item type))."""
    if isinstance(node, ast.Constant) and node.value is not None:
        return type(node.value)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):     # -1, -1.5708
        return _literal_type(node.operand)
    if isinstance(node, ast.JoinedStr) or (isinstance(node, ast.Call) and isinstance(
            node.func, ast.Name) and node.func.id == "str"):
        return str
    if isinstance(node, ast.List) and node.elts:
        kinds = {_literal_type(e) for e in node.elts}
        return (list, kinds.pop()) if len(kinds) == 1 else UNKNOWN
    return UNKNOWN


@lru_cache(maxsize=None)
def declared_parameters(executable: str) -> dict:
    """Return {name: type} of the parameters the node declares (type UNKNOWN if not literal)."""
    module, classes = MODULES[executable], None
    if isinstance(module, tuple):
        module, classes = module
    source = Path(__file__).parents[1] / "nodes" / f"{module}.py"
    tree = ast.parse(source.read_text(), str(source))
    scopes = [tree] if classes is None else [
        n for n in tree.body if isinstance(n, ast.ClassDef) and n.name in classes]
    found = dict(BUILT_IN)
    for call in (c for scope in scopes for c in ast.walk(scope)):
        if (isinstance(call, ast.Call) and isinstance(call.func, ast.Name)
                and call.func.id in ("declare", "declare_choice") and len(call.args) >= 3
                and isinstance(call.args[1], ast.Constant) and isinstance(call.args[1].value, str)):
            found[call.args[1].value] = _literal_type(call.args[2])
        elif (isinstance(call, ast.Call) and isinstance(call.func, ast.Name)
                and call.func.id == "declare_robot"):
            found["robot"] = str                 # nodes.common.declare_robot's one parameter
        elif (isinstance(call, ast.Call) and isinstance(call.func, ast.Name)
                and call.func.id == "declare_order"):
            found["order"] = ORDER               # an integer or 'auto' (dynamic typing)
    return found


def _type_name(kind) -> str:
    if isinstance(kind, tuple):
        return f"a list of {_type_name(kind[1])}s"
    return {bool: "a boolean", int: "an integer", float: "a float", str: "a string"}[kind]


def _value_error(value, kind) -> str | None:
    """Say why value does not fit a ROS parameter of type kind, or None."""
    if kind is UNKNOWN:
        return None
    if kind is ORDER:
        return None if value == "auto" or type(value) is int else (
            f"{value!r} is not an integer or auto")
    if isinstance(kind, tuple):
        if not isinstance(value, list):
            return f"{value!r} is not a list"
        for item in value:
            problem = _value_error(item, kind[1])
            if problem:
                return f"item {problem}"
        return None
    if kind is float and type(value) is int:
        return f"{value!r} is an integer; ROS needs a float here (write {float(value)!r})"
    if type(value) is not kind:
        return f"{value!r} is not {_type_name(kind)}"
    return None


def check_parameters(specs) -> tuple[list[str], list[str]]:
    """Return (errors, unknown) of the node specs' parameters: values a node would die of, and
    names the node does not declare, each with the nearest declared name."""
    errors, unknown = [], []
    for spec in specs:
        declared = declared_parameters(spec.executable)
        for name, value in spec.parameters.items():
            qos = QOS_OVERRIDE.fullmatch(name)
            if qos:
                problem = _value_error(value, QOS_TYPES[qos.group(2)])
                if problem:
                    errors.append(f"node {spec.label}: parameter {name}: {problem}")
                continue
            if name not in declared:
                unknown.append(f"node {spec.label}: unknown parameter {name!r} "
                               f"({_nearest(name, declared)})")
                continue
            problem = _value_error(value, declared[name])
            if problem:
                errors.append(f"node {spec.label}: parameter {name}: {problem}")
    return errors, unknown


def _nearest(name: str, declared) -> str:
    """Say which declared name `name` is most likely a misspelling of."""
    from difflib import get_close_matches

    close = get_close_matches(name, list(declared), n=1, cutoff=0.5)
    if close:
        return f"did you mean {close[0]}?"
    return f"none is close; it declares {', '.join(sorted(declared))}"
