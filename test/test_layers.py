"""The house's floors: imports run down or sideways, never up; no circles; rclpy only in nodes/.

Read from the source (ast), every import counted, also those inside functions. The floors, from
the bottom: kinematics -> model -> estimation / assessment -> storage / io -> sensing /
monitoring / planning -> sim / servers -> nodes -> launch / demos / bench / cli.
"""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "robot_phm"
FLOORS = [("kinematics",), ("model",), ("estimation", "assessment"), ("storage", "io"),
          ("sensing", "monitoring", "planning"), ("sim", "servers"), ("nodes",),
          ("launch", "demos", "bench", "cli")]
FLOOR = {name: i for i, names in enumerate(FLOORS) for name in names}


def _module(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports() -> dict[str, list[tuple[str, bool, int]]]:
    """Return {module: [(imported module, at module level, line)]} of robot_phm's modules."""
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        module = _module(path)
        package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
        tree = ast.parse(path.read_text(), str(path))
        top = {id(n) for n in tree.body} | {id(n) for s in tree.body if isinstance(s, ast.If)
                                             for n in s.body}
        rows = []
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = ".".join(package[:len(package) - node.level + 1])
                    targets = ([f"{base}.{node.module}"] if node.module
                               else [f"{base}.{a.name}" for a in node.names])
                else:
                    targets = [node.module or ""]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            rows += [(t, id(node) in top, node.lineno) for t in targets]
        found[module] = rows
    return found


def _floor_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_every_module_sits_on_a_floor():
    loose = [m for m in imports() if m != "robot_phm" and _floor_of(m) not in FLOOR]
    assert not loose, f"modules outside the floors' packages: {loose}"


def test_no_import_runs_upward():
    upward = []
    for module, rows in imports().items():
        here = _floor_of(module)
        for target, _, line in rows:
            there = _floor_of(target) if target.startswith("robot_phm.") else None
            if there and here in FLOOR and there in FLOOR and FLOOR[there] > FLOOR[here]:
                upward.append(f"{module}:{line} -> {target}")
    assert not upward, upward


def test_rclpy_only_in_nodes():
    outside = [f"{m}:{line}" for m, rows in imports().items() for t, _, line in rows
               if t.split(".")[0] == "rclpy" and _floor_of(m) != "nodes"]
    assert not outside, outside


def _cycle(graph: dict[str, set[str]]) -> list[str]:
    """Return one cycle of a directed graph as a list of nodes, or []."""
    state, stack = {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == "open":
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        state[node] = "done"
        stack.pop()
        return []

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return []


def test_no_import_circles_between_packages_or_modules():
    found = imports()
    modules = set(found)

    def resolve(target: str) -> str | None:
        while target and target not in modules:
            target = target.rpartition(".")[0]
        return target or None

    packages: dict[str, set[str]] = {}
    at_import: dict[str, set[str]] = {}
    for module, rows in found.items():
        for target, top, _ in rows:
            if not target.startswith("robot_phm."):
                continue
            a, b = _floor_of(module), _floor_of(target)
            if a and b and a != b:
                packages.setdefault(a, set()).add(b)
            resolved = resolve(target)
            if top and resolved and resolved != module and not module.startswith(resolved + "."):
                at_import.setdefault(module, set()).add(resolved)
    assert not _cycle(packages), f"packages import each other: {_cycle(packages)}"
    assert not _cycle(at_import), f"modules import each other at import: {_cycle(at_import)}"


def test_the_checks_see_a_circle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": {"c"}}) == []
