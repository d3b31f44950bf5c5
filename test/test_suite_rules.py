"""Rules of the suite itself: a test asserts behaviour, never a wall-clock duration.

A duration depends on the machine and on what else runs on it (CI is a shared 2-core machine);
an assertion on one fails by chance. Figures belong to the benchmarks that print them
(`robot-phm bench ...`). Clocks may bound a wait (`while time.monotonic() < deadline`), but no
`assert` may read one, directly or through a name computed from one.
"""

import ast
from pathlib import Path

CLOCKS = {"monotonic", "perf_counter", "time", "monotonic_ns", "perf_counter_ns", "time_ns",
          "process_time", "thread_time"}


def _reads_a_clock(node: ast.AST) -> bool:
    for sub in ast.walk(node):
        if (isinstance(sub, ast.Call) and isinstance(sub.func, ast.Attribute)
                and sub.func.attr in CLOCKS and isinstance(sub.func.value, ast.Name)
                and sub.func.value.id == "time"):
            return True
    return False


def _names(node: ast.AST) -> set[str]:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name)}


def _assignments(node: ast.AST):
    """Yield (target, value) of an assignment, element by element for `a, b = x, y`."""
    if isinstance(node, ast.Assign):
        for target in node.targets:
            if (isinstance(target, ast.Tuple) and isinstance(node.value, ast.Tuple)
                    and len(target.elts) == len(node.value.elts)):
                yield from zip(target.elts, node.value.elts)
            else:
                yield target, node.value
    elif isinstance(node, (ast.AugAssign, ast.AnnAssign)) and node.value is not None:
        yield node.target, node.value


def timed_assertions(source: str, filename: str) -> list[str]:
    """Return 'file:line' of every assert that reads a clock, directly or through a variable
    assigned (in the same function) from a clock or from such a variable."""
    tree = ast.parse(source, filename)
    found = []
    functions = [n for n in ast.walk(tree)
                 if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
    for scope in functions:
        body = list(ast.walk(scope))
        timed: set[str] = set()
        changed = True
        while changed:                  # names from clocks, and names from those names
            changed = False
            for target, value in (pair for node in body for pair in _assignments(node)):
                if _reads_a_clock(value) or _names(value) & timed:
                    new = _names(target) - timed
                    if new:
                        timed |= new
                        changed = True
        for node in body:
            if isinstance(node, ast.Assert) and (_reads_a_clock(node.test)
                                                 or _names(node.test) & timed):
                found.append(f"{filename}:{node.lineno}")
    return sorted(set(found), key=lambda where: int(where.rsplit(":", 1)[1]))


def test_no_test_asserts_a_wall_clock_duration():
    here = Path(__file__).parent
    found = []
    for path in sorted(here.glob("*.py")):
        found += timed_assertions(path.read_text(), path.name)
    assert not found, ("assertions on a wall-clock time (move the figure to a benchmark; a "
                       f"test asserts behaviour): {', '.join(found)}")


def test_the_rule_sees_durations_directly_and_through_names():
    timed = '''
import time
def test_a():
    started = time.monotonic()
    work()
    elapsed = time.monotonic() - started
    assert elapsed < 30.0
def test_b():
    t0 = time.CLOCK()
    assert time.CLOCK() - t0 < 1
def test_c():
    found, deadline = [], time.monotonic() + 20
    while time.monotonic() < deadline and not done():
        pass
    assert done() and not found
'''.replace("CLOCK", "perf_counter")     # written so that no line here reads as a timed test
    assert timed_assertions(timed, "x.py") == ["x.py:7", "x.py:10"]
