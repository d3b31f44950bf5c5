"""A small approximate-time synchroniser for two streams (message_filters is not available)."""

from __future__ import annotations

from collections import deque


class PairSync:
    """Pair items of two streams whose stamps (s) differ by at most `tolerance`.

    push(side, stamp, item) returns a list of (stamp_a, item_a, stamp_b, item_b) pairs completed
    by this item; each item is used at most once, and an item older than the newest pair is
    dropped (counted in `dropped`). tolerance 0 is exact synchronisation. An item more than
    `restart_after` s older than the newest pair means the stamps stepped back (a camera
    restarted, the clock was set): the queues start again from it (counted in `restarts`),
    where dropping it would drop every later image too.
    """

    def __init__(self, tolerance: float, queue_size: int = 10, restart_after: float = 1.0):
        self.tolerance = tolerance
        self.restart_after = restart_after
        self.queues = (deque(maxlen=queue_size), deque(maxlen=queue_size))
        self.dropped = 0
        self.restarts = 0
        self.last_pair_stamp = float("-inf")

    def push(self, side: int, stamp: float, item) -> list[tuple]:
        if stamp < self.last_pair_stamp - self.restart_after:
            self.restarts += 1
            self.dropped += len(self.queues[0]) + len(self.queues[1])
            for queue in self.queues:
                queue.clear()
            self.last_pair_stamp = float("-inf")
        if stamp <= self.last_pair_stamp:
            self.dropped += 1
            return []
        mine, other = self.queues[side], self.queues[1 - side]
        if len(mine) == mine.maxlen:
            self.dropped += 1
        mine.append((stamp, item))
        if not other:
            return []
        best = min(range(len(other)), key=lambda i: abs(other[i][0] - stamp))
        if abs(other[best][0] - stamp) > self.tolerance:
            return []
        other_stamp, other_item = other[best]
        # Everything up to the partner on the other side and up to this item on this one is
        # either used now or too old to pair later.
        for _ in range(best + 1):
            other.popleft()
        self.dropped += best
        self.dropped += len(mine) - 1
        mine.clear()
        self.last_pair_stamp = max(stamp, other_stamp)
        pair = (stamp, item, other_stamp, other_item) if side == 0 else (
            other_stamp, other_item, stamp, item)
        return [pair]
