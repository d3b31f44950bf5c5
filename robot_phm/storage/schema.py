"""The history's schema: the tables of a new history (BASE), the steps that bring an older one
up to date (MIGRATIONS), PostgreSQL's roles and row-level security (ACCESS); `{id}`, `{ref}`,
`{real}` are filled in per dialect (backends.DIALECTS) by `schema_statements`."""

from __future__ import annotations

from .backends import DIALECTS, READER_ROLE, WRITER_ROLE

SCHEMA_VERSION = 5
# The schema of a new history is BASE (version BASE_VERSION) and then every migration after it;
# an older history runs the migrations from its own version. {id}, {ref}, {real}: DIALECTS.
BASE_VERSION = 2
BASE = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS assessments (
    id {id},
    time {real} NOT NULL,               -- seconds since the epoch (wall clock of the assessment)
    stamp {real},                       -- the loop's own time (s, the graph's clock)
    robot_id TEXT NOT NULL,
    loop_id TEXT NOT NULL,
    poses INTEGER NOT NULL,
    chi2_per_dof {real},
    mean_error_m {real}, std_error_m {real}, max_error_m {real},
    mean_orientation_rad {real}, max_orientation_rad {real},
    root_cause_joint INTEGER,
    change_p_value {real},              -- change test against the baseline (arm, rig fitted out)
    change_size_m {real},               -- its RMS target position change (noise corrected)
    change_level TEXT,                  -- OK / WARN (significant and above the practical size)
    change_cause TEXT,                  -- the verdict in words
    drift_p_value {real},               -- trend test since the baseline
    summary TEXT NOT NULL,              -- JSON: the whole assessment record
    model TEXT NOT NULL                 -- JSON: model.json content
);
CREATE INDEX IF NOT EXISTS assessments_robot_time ON assessments (robot_id, time);
CREATE TABLE IF NOT EXISTS baselines (
    robot_id TEXT PRIMARY KEY,
    assessment_id {ref} NOT NULL REFERENCES assessments (id)
);
"""
# Each step takes a history from version k to k + 1.
MIGRATIONS = {
    1: ["ALTER TABLE assessments ADD COLUMN change_p_value {real}",
        "ALTER TABLE assessments ADD COLUMN change_size_m {real}",
        "ALTER TABLE assessments ADD COLUMN change_level TEXT",
        "ALTER TABLE assessments ADD COLUMN change_cause TEXT",
        "ALTER TABLE assessments ADD COLUMN drift_p_value {real}"],
    # the assessment's own id: a retried write finds it stored and adds nothing
    2: ["ALTER TABLE assessments ADD COLUMN uid TEXT",
        "CREATE UNIQUE INDEX IF NOT EXISTS assessments_uid ON assessments (uid)"],
    # who accepted which model, and which one was made active when (never updated: a log)
    3: ["""CREATE TABLE IF NOT EXISTS model_decisions (
            id {id},
            robot_id TEXT NOT NULL,
            assessment_id {ref} NOT NULL REFERENCES assessments (id),
            action TEXT NOT NULL,           -- accept (and make active) / activate (roll back)
            decided_by TEXT NOT NULL,
            time {real} NOT NULL,           -- seconds since the epoch
            reason TEXT NOT NULL)"""],
    # check loops: measurements tested against the accepted model (no model of their own)
    4: ["""CREATE TABLE IF NOT EXISTS checks (
            id {id},
            uid TEXT NOT NULL UNIQUE,       -- the check's own id: a retried write adds nothing
            time {real} NOT NULL,           -- seconds since the epoch
            stamp {real},                   -- the loop's own time (s, the graph's clock)
            robot_id TEXT NOT NULL,
            loop_id TEXT NOT NULL,
            poses INTEGER NOT NULL,
            model_assessment_id {ref} NOT NULL REFERENCES assessments (id),  -- tested against
            p_value {real},                 -- the arm's (rig fitted out)
            level TEXT NOT NULL,            -- OK / WARN
            verdict TEXT NOT NULL,          -- in words
            summary TEXT NOT NULL)""",     # JSON: the whole check record
        "CREATE INDEX IF NOT EXISTS checks_robot_time ON checks (robot_id, time)"],
}
# PostgreSQL only: who may do what (SQLite has the file's permissions). Writers read and add
# rows of the robots `writers` lists for their login role; readers read everything.
_MINE = "robot_id IN (SELECT w.robot_id FROM writers w WHERE w.role_name = current_user)"
ACCESS = [
    f"""DO $$ BEGIN
        IF NOT EXISTS (SELECT FROM pg_roles WHERE rolname = '{WRITER_ROLE}') THEN
            CREATE ROLE {WRITER_ROLE} NOLOGIN; END IF;
        IF NOT EXISTS (SELECT FROM pg_roles WHERE rolname = '{READER_ROLE}') THEN
            CREATE ROLE {READER_ROLE} NOLOGIN; END IF;
    END $$""",
    "CREATE TABLE IF NOT EXISTS writers (role_name TEXT NOT NULL, robot_id TEXT NOT NULL, "
    "PRIMARY KEY (role_name, robot_id))",
    "REVOKE ALL ON meta, assessments, baselines, writers, model_decisions, checks FROM PUBLIC",
    f"GRANT SELECT ON meta, assessments, baselines, writers, model_decisions, checks TO "
    f"{READER_ROLE}, {WRITER_ROLE}",
    f"GRANT INSERT ON assessments, model_decisions, checks TO {WRITER_ROLE}",
    f"GRANT INSERT, UPDATE ON baselines TO {WRITER_ROLE}",
    "ALTER TABLE assessments ENABLE ROW LEVEL SECURITY",
    "ALTER TABLE baselines ENABLE ROW LEVEL SECURITY",
    "ALTER TABLE model_decisions ENABLE ROW LEVEL SECURITY",
    "ALTER TABLE checks ENABLE ROW LEVEL SECURITY",
] + [statement for table in ("assessments", "baselines", "model_decisions", "checks")
     for statement in (
    f"DROP POLICY IF EXISTS readers_read ON {table}",
    f"CREATE POLICY readers_read ON {table} FOR SELECT TO {READER_ROLE} USING (true)",
    f"DROP POLICY IF EXISTS writers_read ON {table}",
    f"CREATE POLICY writers_read ON {table} FOR SELECT TO {WRITER_ROLE} USING ({_MINE})",
    f"DROP POLICY IF EXISTS writers_add ON {table}",
    f"CREATE POLICY writers_add ON {table} FOR INSERT TO {WRITER_ROLE} WITH CHECK ({_MINE})",
)] + [
    "DROP POLICY IF EXISTS writers_choose ON baselines",
    f"CREATE POLICY writers_choose ON baselines FOR UPDATE TO {WRITER_ROLE} USING ({_MINE}) "
    f"WITH CHECK ({_MINE})",
]


def schema_statements(dialect: str, statements) -> list[str]:
    words = DIALECTS[dialect]
    out = []
    for text in statements:
        for statement in text.split(";") if "$$" not in text else [text]:
            lines = [line.split("--")[0] for line in statement.splitlines()]
            if "".join(lines).strip():
                out.append("\n".join(lines).format(**words))
    return out
