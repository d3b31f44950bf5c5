"""What the benchmarks share: timing a call."""

from __future__ import annotations

import time


def best_of(fn, repeats: int = 3) -> float:
    """Return the shortest wall time (s) of `repeats` calls of fn()."""
    best = float("inf")
    for _ in range(repeats):
        started = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - started)
    return best
