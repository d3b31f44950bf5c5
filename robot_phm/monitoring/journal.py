"""The loop journal: every frame, window and loop event appended to disk as it arrives, so a
restarted estimator picks up where it was (JSON lines, one file per loop, flushed and fsynced)."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path


class LoopJournal:
    def __init__(self, folder):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._handles: dict[str, object] = {}

    def _path(self, loop_id: str) -> Path:
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in loop_id)
        return self.folder / f"{safe}.jsonl"

    def append(self, loop_id: str, kind: str, payload: dict) -> None:
        handle = self._handles.get(loop_id)
        if handle is None:
            handle = self._handles[loop_id] = open(self._path(loop_id), "a", encoding="utf-8")
        handle.write(json.dumps({"kind": kind, **payload}) + "\n")
        handle.flush()
        os.fsync(handle.fileno())

    def close(self, loop_id: str | None = None) -> None:
        for key in ([loop_id] if loop_id else list(self._handles)):
            handle = self._handles.pop(key, None)
            if handle is not None:
                handle.close()

    def loops(self) -> list[str]:
        """Return the loop ids with a journal, oldest first."""
        files = sorted(self.folder.glob("*.jsonl"), key=lambda p: p.stat().st_mtime)
        return [p.stem for p in files]

    def read(self, loop_id: str) -> list[dict]:
        """Return the journal's records; a torn last line (killed mid-write) is skipped."""
        path = self._path(loop_id)
        if not path.exists():
            return []
        records = []
        for line in path.read_text(encoding="utf-8").splitlines():
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                continue
        return records

    def prune(self, keep_loops: int = 0, keep_days: float = 0.0,
              now: float | None = None) -> list[str]:
        """Delete assessed journals beyond the newest keep_loops, or older than keep_days
        (0: no limit of that kind); return the loop ids removed. A journal that is not marked
        assessed (its loop is still open, or its assessment is not in the history yet) is
        never removed."""
        now = time.time() if now is None else now
        assessed = [p for p in sorted(self.folder.glob("*.jsonl"), key=lambda p: p.stat().st_mtime)
                    if p.stem not in self._handles and _last_kind(p) == "assessed"]
        doomed = set()
        if keep_loops > 0 and len(assessed) > keep_loops:
            doomed.update(assessed[:len(assessed) - keep_loops])
        if keep_days > 0:
            doomed.update(p for p in assessed if now - p.stat().st_mtime > keep_days * 86400.0)
        for path in doomed:
            path.unlink(missing_ok=True)
        return sorted(p.stem for p in doomed)


def _last_kind(path: Path) -> str | None:
    """Return the kind of a journal's last complete record (reads only the file's tail)."""
    with open(path, "rb") as handle:
        handle.seek(0, 2)
        handle.seek(max(0, handle.tell() - 4096))
        lines = handle.read().splitlines()
    for line in reversed(lines):
        try:
            return json.loads(line).get("kind")
        except (ValueError, AttributeError):
            continue
    return None
