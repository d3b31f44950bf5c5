"""Assessment history in SQLite: every assessment, a baseline per robot, trends.

WAL journal mode and one transaction per write keep the file consistent when the writer is
killed; the schema is versioned (table `meta`): a file of a newer schema is refused, an older
one is brought up to date when opened for writing (MIGRATIONS, in one transaction).
"""

from __future__ import annotations

import json
import re
import sqlite3
import time
from pathlib import Path

import numpy as np

from ..assessment.drift import remaining_life

SCHEMA_VERSION = 2
_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS assessments (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    time REAL NOT NULL,                 -- seconds since the epoch (wall clock of the assessment)
    stamp REAL,                         -- the loop's own time (s, the graph's clock)
    robot_id TEXT NOT NULL,
    loop_id TEXT NOT NULL,
    poses INTEGER NOT NULL,
    chi2_per_dof REAL,
    mean_error_m REAL, std_error_m REAL, max_error_m REAL,
    mean_orientation_rad REAL, max_orientation_rad REAL,
    root_cause_joint INTEGER,
    change_p_value REAL,                -- change test against the baseline (arm, rig fitted out)
    change_size_m REAL,                 -- its RMS target position change (noise corrected)
    change_level TEXT,                  -- OK / WARN (significant and above the practical size)
    change_cause TEXT,                  -- the verdict in words
    drift_p_value REAL,                 -- trend test since the baseline
    summary TEXT NOT NULL,              -- JSON: the whole assessment record
    model TEXT NOT NULL                 -- JSON: model.json content
);
CREATE INDEX IF NOT EXISTS assessments_robot_time ON assessments (robot_id, time);
CREATE TABLE IF NOT EXISTS baselines (
    robot_id TEXT PRIMARY KEY,
    assessment_id INTEGER NOT NULL REFERENCES assessments (id)
);
"""
# Each step takes a file from version k to k + 1.
MIGRATIONS = {
    1: ["ALTER TABLE assessments ADD COLUMN change_p_value REAL",
        "ALTER TABLE assessments ADD COLUMN change_size_m REAL",
        "ALTER TABLE assessments ADD COLUMN change_level TEXT",
        "ALTER TABLE assessments ADD COLUMN change_cause TEXT",
        "ALTER TABLE assessments ADD COLUMN drift_p_value REAL"],
}
CHANGE_COLUMNS = ("change_p_value", "change_size_m", "change_level", "change_cause",
                  "drift_p_value")
METRICS = ("mean_error_m", "std_error_m", "max_error_m", "mean_orientation_rad",
           "max_orientation_rad", "chi2_per_dof")


_URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")


class HistoryError(ValueError):
    """The history file is not usable (another program's file, a newer schema, ...)."""


class History:
    """An assessment history file.

    create=False: the file must exist (a reader: `robot-phm history`); a mistyped path is "not
    found", never an empty new history. A SQLite file of another program (tables but no
    robot_phm schema) is refused and left untouched. writable=True checks up front that the
    file can be written, so a long replay does not fail at its end.
    """

    def __init__(self, path, *, create: bool = True, writable: bool = True):
        if _URL.match(str(path)):
            # A URL taken as a path would become a folder named "postgresql:" holding a SQLite
            # file: the history would seem kept and be lost to the fleet.
            raise HistoryError(f"{path}: a database URL; this version keeps histories in SQLite "
                               "files only: give a file path")
        self.path = Path(path)
        if not self.path.exists():
            if not create:
                raise HistoryError(f"{self.path}: history not found")
            self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.db = sqlite3.connect(self.path, timeout=30.0, check_same_thread=False)
            tables = {r[0] for r in self.db.execute(
                "SELECT name FROM sqlite_master WHERE type='table'")}
            if tables and not {"meta", "assessments"} <= tables:
                raise HistoryError(f"{self.path}: a SQLite file of another program (tables "
                                   f"{', '.join(sorted(tables))}), not a robot_phm history; "
                                   "left untouched")
            if writable:
                self._set_up()
            elif not tables:
                raise HistoryError(f"{self.path}: an empty file, not a robot_phm history")
            self._check_version()
        except sqlite3.DatabaseError as exc:
            if isinstance(exc, sqlite3.OperationalError) and "readonly" in str(exc):
                raise HistoryError(f"{self.path}: cannot write to this history ({exc})") from None
            raise HistoryError(f"{self.path}: not a robot_phm history ({exc})") from None

    def _set_up(self) -> None:
        """Create the schema in one write transaction taken up front (BEGIN IMMEDIATE waits for
        another process creating the same file, where a read-then-write would fail "locked")."""
        # Switching to WAL does not wait for the busy handler while another process switches
        # the same new file: retry it for as long as the busy timeout would have waited.
        deadline = time.monotonic() + 30.0
        while True:
            try:
                self.db.execute("PRAGMA journal_mode=WAL")
                break
            except sqlite3.OperationalError as exc:
                if "locked" not in str(exc) or time.monotonic() > deadline:
                    raise
                time.sleep(0.01)
        self.db.execute("PRAGMA synchronous=NORMAL")
        self.db.execute("PRAGMA foreign_keys=ON")
        self.db.commit()
        self.db.execute("BEGIN IMMEDIATE")
        try:
            for statement in _SCHEMA.split(";"):
                if statement.strip():
                    self.db.execute(statement)
            row = self.db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
            if row is None:
                self.db.execute("INSERT INTO meta VALUES ('schema_version', ?)",
                                (str(SCHEMA_VERSION),))
            else:
                for version in range(int(row[0]), SCHEMA_VERSION):
                    for statement in MIGRATIONS[version]:
                        self.db.execute(statement)
                    self.db.execute("UPDATE meta SET value=? WHERE key='schema_version'",
                                    (str(version + 1),))
            self.db.commit()
        except BaseException:
            self.db.rollback()
            raise

    def _check_version(self) -> None:
        row = self.db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
        if row is None:
            raise HistoryError(f"{self.path}: no schema version; not a robot_phm history")
        if int(row[0]) > SCHEMA_VERSION:
            raise HistoryError(f"{self.path}: schema version {row[0]} is newer than this "
                               f"program's ({SCHEMA_VERSION})")

    def close(self) -> None:
        self.db.close()

    def add(self, record: dict, model: dict) -> int:
        """Store one assessment record (see monitoring.assess) in one transaction; return its id."""
        try:
            return self._add(record, model)
        except sqlite3.Error as exc:
            raise HistoryError(f"{self.path}: the assessment could not be stored ({exc})") from None

    def _add(self, record: dict, model: dict) -> int:
        acc = record["accuracy"]
        change = (record.get("change") or {})
        base, drift = change.get("vs_baseline") or {}, change.get("drift") or {}
        with self.db:
            cur = self.db.execute(
                "INSERT INTO assessments (time, stamp, robot_id, loop_id, poses, chi2_per_dof, "
                "mean_error_m, std_error_m, max_error_m, mean_orientation_rad, "
                "max_orientation_rad, root_cause_joint, " + ", ".join(CHANGE_COLUMNS)
                + ", summary, model) VALUES (" + ", ".join(["?"] * 19) + ")",
                (record.get("time", time.time()), record.get("stamp"), record["robot_id"],
                 record["loop_id"], record["poses"], record["fit"]["chi2_per_dof"],
                 acc["position_3d"]["mean"], acc["position_3d"]["std"],
                 acc["position_3d"]["max"], acc["orientation"]["mean"],
                 acc["orientation"]["max"], record["root_cause"][0]["joint"],
                 base.get("arm", {}).get("p_value"), base.get("arm", {}).get("size_rms_m"),
                 base.get("verdict", {}).get("level"), base.get("verdict", {}).get("message"),
                 drift.get("p_value"), json.dumps(record), json.dumps(model)))
            new_id = int(cur.lastrowid)
            # The first assessment of a robot is its baseline until one is chosen.
            self.db.execute("INSERT OR IGNORE INTO baselines VALUES (?, ?)",
                            (record["robot_id"], new_id))
        return new_id

    def set_baseline(self, assessment_id: int) -> str:
        row = self.db.execute("SELECT robot_id FROM assessments WHERE id=?",
                              (assessment_id,)).fetchone()
        if row is None:
            raise HistoryError(f"{self.path}: no assessment with id {assessment_id}")
        with self.db:
            self.db.execute("INSERT OR REPLACE INTO baselines VALUES (?, ?)", (row[0], assessment_id))
        return row[0]

    def rows(self, robot_id: str | None = None) -> list[dict]:
        # a reader of an older file (not migrated: opened read-only) sees no change columns
        present = {r[1] for r in self.db.execute("PRAGMA table_info(assessments)")}
        extra = "".join(f", {c}" if c in present else f", NULL AS {c}" for c in CHANGE_COLUMNS)
        sql = ("SELECT id, time, stamp, robot_id, loop_id, poses, " + ", ".join(METRICS)
               + ", root_cause_joint" + extra + " FROM assessments")
        args: tuple = ()
        if robot_id is not None:
            sql += " WHERE robot_id=?"
            args = (robot_id,)
        cur = self.db.execute(sql + " ORDER BY time, id", args)
        names = [c[0] for c in cur.description]
        baselines = dict(self.db.execute("SELECT robot_id, assessment_id FROM baselines"))
        out = []
        for row in cur.fetchall():
            d = dict(zip(names, row))
            d["baseline"] = baselines.get(d["robot_id"]) == d["id"]
            out.append(d)
        return out

    def record(self, assessment_id: int) -> tuple[dict, dict]:
        row = self.db.execute("SELECT summary, model FROM assessments WHERE id=?",
                              (assessment_id,)).fetchone()
        if row is None:
            raise HistoryError(f"{self.path}: no assessment with id {assessment_id}")
        out = []
        for column, text in zip(("summary", "model"), row):
            try:
                out.append(json.loads(text))
            except (TypeError, ValueError) as exc:
                raise HistoryError(f"{self.path}: assessment {assessment_id}: column {column} is "
                                   f"not valid JSON ({exc})") from None
        return out[0], out[1]

    def baseline(self, robot_id: str) -> dict | None:
        row = self.db.execute("SELECT assessment_id FROM baselines WHERE robot_id=?",
                              (robot_id,)).fetchone()
        return None if row is None else next(r for r in self.rows(robot_id) if r["id"] == row[0])

    def trend(self, robot_id: str, metric: str = "mean_error_m",
              threshold: float | None = None) -> dict:
        """Return the robot's trend: the metric (mean error by default) latest, at the baseline
        and the previous assessment; its remaining useful life to `threshold` with a 95 % band
        (assessment.drift.remaining_life, Theil-Sen); and the latest assessment's change tests
        (record "change": against the baseline and the previous one, drift since the baseline).
        """
        rows = [r for r in self.rows(robot_id) if r[metric] is not None]
        if not rows:
            return {"assessments": 0}
        values = np.array([r[metric] for r in rows], dtype=float)
        hours = np.array([r["time"] for r in rows], dtype=float) / 3600.0
        base = next((r for r in rows if r["baseline"]), rows[0])
        out = {"assessments": len(rows), "metric": metric, "latest": float(values[-1]),
               "baseline": float(base[metric]), "baseline_id": base["id"],
               "change_vs_baseline": float(values[-1] - base[metric]),
               "change_vs_previous": float(values[-1] - values[-2]) if len(rows) > 1 else 0.0,
               "rate_per_hour": None, "hours_to_threshold": None, "threshold": threshold}
        if threshold is not None:
            life = remaining_life(hours, values, threshold)
            out["remaining_life"] = life
            out["rate_per_hour"] = life.get("rate_per_hour")
            out["rate_per_hour_95"] = life.get("rate_per_hour_95")
            out["hours_to_threshold"] = life["hours"]
            out["hours_to_threshold_95"] = life["hours_95"]
        out["change"] = self.record(rows[-1]["id"])[0].get("change")
        return out
