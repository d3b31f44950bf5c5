"""Assessment history: every assessment, a baseline per robot, trends and the fleet's view.

One implementation over two stores (storage/backends.py): a SQLite file (a path: one cell), or
a PostgreSQL database (a postgresql:// URL: a fleet). The schema is versioned (table `meta`) and
the same for both: a history of a newer schema is refused, an older one is brought up to date
when opened for writing (schema.py's MIGRATIONS, in one transaction). Every assessment is written in one
transaction with a unique id of its own (`uid`), so a writer that retries after a lost reply
never stores it twice; with an outbox folder, an assessment that cannot be stored now (the
server restarts) waits there, on disk, and is sent with the next one.
"""

from __future__ import annotations

import json
import logging
import os
import sqlite3
import time
import uuid
from pathlib import Path

import numpy as np

from ..assessment.drift import remaining_life
from . import backends
from .backends import READER_ROLE, WRITER_ROLE, StoreError, open_store, redacted
from .files import write_text_atomic
from .schema import (ACCESS, BASE, BASE_VERSION, MIGRATIONS, SCHEMA_VERSION,
                     schema_statements)

CHANGE_COLUMNS = ("change_p_value", "change_size_m", "change_level", "change_cause",
                  "drift_p_value")
METRICS = ("mean_error_m", "std_error_m", "max_error_m", "mean_orientation_rad",
           "max_orientation_rad", "chi2_per_dof")
_INSERT_COLUMNS = ("uid", "time", "stamp", "robot_id", "loop_id", "poses", "chi2_per_dof",
                   "mean_error_m", "std_error_m", "max_error_m", "mean_orientation_rad",
                   "max_orientation_rad", "root_cause_joint", *CHANGE_COLUMNS, "summary", "model")
# Remaining life is fitted to at most this many latest assessments since the baseline.
LIFE_WINDOW = 200


class HistoryError(ValueError):
    """The history is not usable (another program's file, a newer schema, refused, ...)."""


class HistoryQueued(HistoryError):
    """The assessment could not be stored now; it waits in the outbox and is sent later."""


class Outbox:
    """Assessments waiting to be stored: one JSON file each (written atomically), oldest first."""

    def __init__(self, folder):
        self.folder = Path(folder)

    def put(self, record: dict, model: dict) -> Path:
        name = f"{record['time']:017.6f}-{record['uid']}.json"
        return write_text_atomic(self.folder / name,
                                 json.dumps({"record": record, "model": model}))

    def pending(self) -> list[Path]:
        return sorted(self.folder.glob("*.json")) if self.folder.is_dir() else []

    @staticmethod
    def load(path: Path) -> tuple[dict, dict]:
        """Return a waiting (record, model); one that cannot be read is kept aside, renamed
        *.unreadable (a person can look at it), and HistoryError says so."""
        try:
            item = json.loads(path.read_text(encoding="utf-8"))
            return item["record"], item["model"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            aside = path.with_suffix(".unreadable")
            os.replace(path, aside)
            raise HistoryError(f"{path}: a waiting assessment that cannot be read ({exc}); "
                               f"kept as {aside.name}") from None


def check_location(location) -> None:
    """Raise HistoryError for a history location that can never work (see backends)."""
    try:
        backends.check_location(location)
    except StoreError as exc:
        raise HistoryError(str(exc)) from None


class History:
    """An assessment history: a SQLite file path or a postgresql:// URL.

    create=False: it must exist (a reader: `robot-phm history`); a mistyped path is "not found",
    never an empty new history. A SQLite file of another program (tables but no robot_phm schema)
    is refused and left untouched. writable=True checks up front that it can be written, so a
    long replay does not fail at its end. outbox: a folder where assessments that cannot be
    stored now wait (add() raises HistoryQueued) until a later add() or flush() stores them.
    """

    def __init__(self, location, *, create: bool = True, writable: bool = True, outbox=None):
        self.location = str(location)
        self.outbox = None if outbox is None else Outbox(outbox)
        # A database across the plant's network without verified TLS: said, not refused.
        self.tls_warning = backends.tls_warning(location)
        if self.tls_warning:
            logging.getLogger("robot_phm.history").warning(self.tls_warning)
        try:
            self.store = open_store(location, create=create)
        except StoreError as exc:
            text, shown = str(exc), redacted(str(location))
            where = "" if text.startswith(shown) else f"{shown}: "
            raise HistoryError(f"{where}{text}") from None
        self.path = self.store.path if self.store.dialect == "sqlite" else self.location
        try:
            tables = self.store.tables()
            if tables and not {"meta", "assessments"} <= tables:
                raise HistoryError(f"{self.path}: a {self._kind()} of another program (tables "
                                   f"{', '.join(sorted(tables))}), not a robot_phm history; "
                                   "left untouched")
            if writable:
                self._set_up(tables)
            elif not tables:
                raise HistoryError(f"{self.path}: an empty {self._kind()}, not a robot_phm history")
            self._check_version()
        except (sqlite3.DatabaseError, StoreError) as exc:
            self.store.close()
            if "readonly" in str(exc) or "permission denied" in str(exc):
                hint = ("; the database's owner creates or updates its schema with `robot-phm db "
                        "migrate`" if self.store.dialect == "postgresql" else "")
                raise HistoryError(f"{self.path}: cannot write to this history ({exc}){hint}") \
                    from None
            raise HistoryError(f"{self.path}: not a robot_phm history ({exc})") from None
        except HistoryError:
            self.store.close()
            raise

    def _kind(self) -> str:
        return "SQLite file" if self.store.dialect == "sqlite" else "PostgreSQL database"

    def _set_up(self, tables: set[str]) -> None:
        """Create or migrate the schema in one transaction (taken up front: writers creating
        the same new history wait for each other instead of failing)."""
        dialect = self.store.dialect
        if dialect == "postgresql" and "meta" in tables and self.schema_version() == SCHEMA_VERSION:
            # Up to date: a writer needs no DDL rights, only its own INSERT.
            _, rows = self.store.query("SELECT has_table_privilege('assessments', 'INSERT')")
            if not rows[0][0]:
                raise HistoryError(f"{self.path}: cannot write to this history (this role may "
                                   "not add assessments; see `robot-phm db grant`)")
            return
        self.store.prepare()
        with self.store.transaction(schema=True) as run:
            for statement in schema_statements(dialect, [BASE]):
                run(statement)
            row = run("SELECT value FROM meta WHERE key='schema_version'").fetchone()
            if row is None:
                run("INSERT INTO meta VALUES ('schema_version', ?)", (str(BASE_VERSION),))
            version = BASE_VERSION if row is None else int(row[0])
            for step in range(version, SCHEMA_VERSION):
                for statement in schema_statements(dialect, MIGRATIONS[step]):
                    run(statement)
                run("UPDATE meta SET value=? WHERE key='schema_version'", (str(step + 1),))
            if dialect == "postgresql" and version <= SCHEMA_VERSION:
                for statement in schema_statements(dialect, ACCESS):
                    run(statement)

    def schema_version(self) -> int | None:
        _, rows = self.store.query("SELECT value FROM meta WHERE key='schema_version'")
        return int(rows[0][0]) if rows else None

    def _check_version(self) -> None:
        version = self.schema_version()
        if version is None:
            raise HistoryError(f"{self.path}: no schema version; not a robot_phm history")
        if version > SCHEMA_VERSION:
            raise HistoryError(f"{self.path}: schema version {version} is newer than this "
                               f"program's ({SCHEMA_VERSION})")

    def _query(self, sql: str, args=()) -> list[dict]:
        try:
            names, rows = self.store.query(sql, args)
        except (sqlite3.Error, StoreError) as exc:
            raise HistoryError(f"{self.path}: {exc}") from None
        return [dict(zip(names, row)) for row in rows]

    def close(self) -> None:
        self.store.close()

    def add(self, record: dict, model: dict) -> int:
        """Store one assessment record (see monitoring.assess) in one transaction; return its id.

        A record's "uid" (monitoring.assess gives each assessment one; a new one if absent)
        makes the write idempotent: storing it again returns the same id. With an outbox, what
        waits there is stored first (in order), and a record that cannot be stored now is put
        there: HistoryQueued says so; nothing is lost.
        """
        record = {**record, "uid": record.get("uid") or uuid.uuid4().hex,
                  "time": record.get("time", time.time())}
        try:
            if self.outbox is not None:
                self.flush()
            return self._add(record, model)
        except HistoryError as exc:
            if self.outbox is None:
                raise
            self.outbox.put(record, model)
            raise HistoryQueued(f"{exc}; the assessment waits in {self.outbox.folder} "
                                f"({len(self.pending())} waiting)") from None

    def pending(self) -> list[Path]:
        """Return the outbox's waiting assessments, oldest first."""
        return [] if self.outbox is None else self.outbox.pending()

    def flush(self) -> int:
        """Store the outbox's assessments, oldest first; return how many were stored. Raises
        HistoryError (the rest keeps waiting) when the history still cannot take them."""
        stored = 0
        for path in self.pending():
            self._add(*Outbox.load(path))
            path.unlink()
            stored += 1
        return stored

    def _add(self, record: dict, model: dict) -> int:
        acc = record["accuracy"]
        change = (record.get("change") or {})
        base, drift = change.get("vs_baseline") or {}, change.get("drift") or {}
        values = (record["uid"], record["time"], record.get("stamp"), record["robot_id"],
                  record["loop_id"], record["poses"], record["fit"]["chi2_per_dof"],
                  acc["position_3d"]["mean"], acc["position_3d"]["std"],
                  acc["position_3d"]["max"], acc["orientation"]["mean"],
                  acc["orientation"]["max"], record["root_cause"][0]["joint"],
                  base.get("arm", {}).get("p_value"), base.get("arm", {}).get("size_rms_m"),
                  base.get("verdict", {}).get("level"), base.get("verdict", {}).get("message"),
                  drift.get("p_value"), json.dumps(record), json.dumps(model))
        try:
            with self.store.transaction() as run:
                run(f"INSERT INTO assessments ({', '.join(_INSERT_COLUMNS)}) VALUES "
                    f"({', '.join(['?'] * len(_INSERT_COLUMNS))}) ON CONFLICT (uid) DO NOTHING",
                    values)
                new_id = int(run("SELECT id FROM assessments WHERE uid=?",
                                 (record["uid"],)).fetchone()[0])
                # The first assessment of a robot is its baseline until one is chosen.
                run("INSERT INTO baselines VALUES (?, ?) ON CONFLICT (robot_id) DO NOTHING",
                    (record["robot_id"], new_id))
        except (sqlite3.Error, StoreError) as exc:
            raise HistoryError(f"{self.path}: the assessment could not be stored ({exc})") from None
        return new_id

    def set_baseline(self, assessment_id: int) -> str:
        rows = self._query("SELECT robot_id FROM assessments WHERE id=?", (assessment_id,))
        if not rows:
            raise HistoryError(f"{self.path}: no assessment with id {assessment_id}")
        robot_id = rows[0]["robot_id"]
        try:
            with self.store.transaction() as run:
                run("INSERT INTO baselines VALUES (?, ?) ON CONFLICT (robot_id) DO UPDATE "
                    "SET assessment_id = excluded.assessment_id", (robot_id, assessment_id))
        except (sqlite3.Error, StoreError) as exc:
            raise HistoryError(f"{self.path}: the baseline could not be set ({exc})") from None
        return robot_id

    def decide(self, assessment_id: int, action: str, *, by: str, reason: str = "",
               now: float | None = None) -> dict:
        """Record a decision on an assessment's model and return the robot's active model row.

        action 'accept': the model (its checks passed, or `reason` says why it is accepted
        anyway) becomes the robot's active model; 'activate': an earlier accepted model becomes
        active again (rollback). Decisions are only added, never changed: the log of who
        decided what and when."""
        if action not in ("accept", "activate"):
            raise HistoryError(f"unknown decision {action!r} (accept or activate)")
        if not by.strip():
            raise HistoryError("a decision needs who made it")
        rows = self._query("SELECT robot_id FROM assessments WHERE id=?", (assessment_id,))
        if not rows:
            raise HistoryError(f"{self.path}: no assessment with id {assessment_id}")
        robot_id = rows[0]["robot_id"]
        if action == "activate" and not any(
                d["assessment_id"] == assessment_id and d["action"] == "accept"
                for d in self.decisions(robot_id)):
            raise HistoryError(f"assessment {assessment_id}'s model was never accepted: accept "
                               "it first (`robot-phm model accept`)")
        try:
            with self.store.transaction() as run:
                run("INSERT INTO model_decisions (robot_id, assessment_id, action, decided_by, "
                    "time, reason) VALUES (?, ?, ?, ?, ?, ?)",
                    (robot_id, assessment_id, action, by, time.time() if now is None else now,
                     reason))
        except (sqlite3.Error, StoreError) as exc:
            raise HistoryError(f"{self.path}: the decision could not be stored ({exc})") from None
        return self.active(robot_id)

    def add_check(self, record: dict) -> int:
        """Store a check loop's record (monitoring.assess.check_loop: record["check"] is its
        test against the accepted model, record["check"]["assessment_id"] that model's
        assessment); return its id. Idempotent by its "uid", as add."""
        check = record["check"]
        values = (record["uid"], record["time"], record.get("stamp"), record["robot_id"],
                  record["loop_id"], record["poses"], check["assessment_id"],
                  check["arm"]["p_value"], check["verdict"]["level"],
                  check["verdict"]["message"], json.dumps(record))
        try:
            with self.store.transaction() as run:
                run("INSERT INTO checks (uid, time, stamp, robot_id, loop_id, poses, "
                    "model_assessment_id, p_value, level, verdict, summary) VALUES "
                    f"({', '.join(['?'] * len(values))}) ON CONFLICT (uid) DO NOTHING", values)
                return int(run("SELECT id FROM checks WHERE uid=?",
                               (record["uid"],)).fetchone()[0])
        except (sqlite3.Error, StoreError) as exc:
            raise HistoryError(f"{self.path}: the check could not be stored ({exc})") from None

    def checks(self, robot_id: str) -> list[dict]:
        """Return the robot's check loops, oldest first (without their records)."""
        if "checks" not in self.store.tables():                # a reader of an older file
            return []
        return self._query("SELECT id, time, stamp, robot_id, loop_id, poses, "
                           "model_assessment_id, p_value, level, verdict FROM checks "
                           "WHERE robot_id=? ORDER BY time, id", (robot_id,))

    def decisions(self, robot_id: str) -> list[dict]:
        """Return the robot's decisions on its models, oldest first."""
        if "model_decisions" not in self.store.tables():       # a reader of an older file
            return []
        return self._query("SELECT id, robot_id, assessment_id, action, decided_by, time, "
                           "reason FROM model_decisions WHERE robot_id=? ORDER BY id",
                           (robot_id,))

    def active(self, robot_id: str) -> dict | None:
        """Return the robot's active model's decision (the latest; None: no model accepted)."""
        decisions = self.decisions(robot_id)
        return decisions[-1] if decisions else None

    def grant(self, role: str, *, robot_ids=(), reader: bool = False) -> None:
        """PostgreSQL: let a login role write (its robots' rows) or read (every row)."""
        if self.store.dialect != "postgresql":
            raise HistoryError(f"{self.path}: a SQLite history has no roles; its file's "
                               "permissions say who may read and write it")
        if not reader and not robot_ids:
            raise HistoryError("a writer needs the robot ids it may write (--robot-id)")
        try:
            self.store.grant(READER_ROLE if reader else WRITER_ROLE, role)
            with self.store.transaction() as run:
                for robot_id in robot_ids:
                    run("INSERT INTO writers VALUES (?, ?) ON CONFLICT DO NOTHING",
                        (role, robot_id))
        except StoreError as exc:
            raise HistoryError(f"{self.path}: {role} could not be granted ({exc})") from None

    def robots(self) -> list[str]:
        return [r["robot_id"] for r in self._query(
            "SELECT DISTINCT robot_id FROM assessments ORDER BY robot_id")]

    def rows(self, robot_id: str | None = None) -> list[dict]:
        # a reader of an older file (not migrated: opened read-only) sees no change columns
        try:
            present = self.store.columns("assessments")
        except (sqlite3.Error, StoreError) as exc:
            raise HistoryError(f"{self.path}: {exc}") from None
        extra = "".join(f", {c}" if c in present else f", NULL AS {c}" for c in CHANGE_COLUMNS)
        sql = ("SELECT id, time, stamp, robot_id, loop_id, poses, " + ", ".join(METRICS)
               + ", root_cause_joint" + extra + " FROM assessments")
        args: tuple = ()
        if robot_id is not None:
            sql += " WHERE robot_id=?"
            args = (robot_id,)
        out = self._query(sql + " ORDER BY time, id", args)
        baselines = {r["robot_id"]: r["assessment_id"]
                     for r in self._query("SELECT robot_id, assessment_id FROM baselines")}
        for d in out:
            d["baseline"] = baselines.get(d["robot_id"]) == d["id"]
        return out

    def record(self, assessment_id: int) -> tuple[dict, dict]:
        rows = self._query("SELECT summary, model FROM assessments WHERE id=?", (assessment_id,))
        if not rows:
            raise HistoryError(f"{self.path}: no assessment with id {assessment_id}")
        out = []
        for column in ("summary", "model"):
            try:
                out.append(json.loads(rows[0][column]))
            except (TypeError, ValueError) as exc:
                raise HistoryError(f"{self.path}: assessment {assessment_id}: column {column} is "
                                   f"not valid JSON ({exc})") from None
        return out[0], out[1]

    def baseline(self, robot_id: str) -> dict | None:
        return next((r for r in self.rows(robot_id) if r["baseline"]), None)

    def trend(self, robot_id: str, metric: str = "mean_error_m",
              threshold: float | None = None, rows: list[dict] | None = None) -> dict:
        """Return the robot's trend: the metric (mean error by default) latest, at the baseline
        and the previous assessment; its remaining useful life to `threshold` with a 95 % band
        (assessment.drift.remaining_life, Theil-Sen over the latest LIFE_WINDOW assessments since
        the baseline); and the latest assessment's change tests (record "change": against the
        baseline and the previous one, drift since the baseline). rows: the robot's rows, if
        already read.
        """
        rows = [r for r in (self.rows(robot_id) if rows is None else rows)
                if r[metric] is not None]
        if not rows:
            return {"assessments": 0}
        base = next((r for r in rows if r["baseline"]), rows[0])
        values = np.array([r[metric] for r in rows], dtype=float)
        out = {"assessments": len(rows), "metric": metric, "latest": float(values[-1]),
               "baseline": float(base[metric]), "baseline_id": base["id"],
               "change_vs_baseline": float(values[-1] - base[metric]),
               "change_vs_previous": float(values[-1] - values[-2]) if len(rows) > 1 else 0.0,
               "rate_per_hour": None, "hours_to_threshold": None, "threshold": threshold}
        if threshold is not None:
            since = [r for r in rows if (r["time"], r["id"]) >= (base["time"], base["id"])]
            since = since[-LIFE_WINDOW:]
            life = remaining_life(np.array([r["time"] for r in since]) / 3600.0,
                                  np.array([r[metric] for r in since]), threshold)
            out["remaining_life"] = life
            out["rate_per_hour"] = life.get("rate_per_hour")
            out["rate_per_hour_95"] = life.get("rate_per_hour_95")
            out["hours_to_threshold"] = life["hours"]
            out["hours_to_threshold_95"] = life["hours_95"]
        out["change"] = self.record(rows[-1]["id"])[0].get("change")
        return out

    def fleet(self, threshold: float | None = None) -> list[dict]:
        """Return one line per robot: its latest row and its trend (see trend())."""
        rows = self.rows()
        by_robot: dict[str, list[dict]] = {}
        for row in rows:
            by_robot.setdefault(row["robot_id"], []).append(row)
        out = []
        for robot_id in sorted(by_robot):
            mine = by_robot[robot_id]
            out.append({"robot_id": robot_id, "latest": mine[-1],
                        "trend": self.trend(robot_id, threshold=threshold, rows=mine)})
        return out

