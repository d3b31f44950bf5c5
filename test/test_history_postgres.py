"""The history on a real PostgreSQL server: the same figures as SQLite, roles, concurrent writers,
a writer killed mid-transaction, and a server restart while writers run."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from robot_phm.cli import main
from robot_phm.storage.history import History, HistoryError, HistoryQueued
from robot_phm.storage.schema import SCHEMA_VERSION

ROBOT_PHM = str(Path(sys.executable).parent / "robot-phm")


def _record(robot_id: str, i: int, mean: float | None = None) -> dict:
    mean = 1e-4 + 2e-6 * i if mean is None else mean
    stats = {"mean": mean, "std": 2e-5, "max": 3 * mean}
    return {"robot_id": robot_id, "loop_id": f"loop{i}", "poses": 30,
            "time": 1.0e9 + 3600.0 * i, "fit": {"chi2_per_dof": 1.0 + 0.01 * i},
            "accuracy": {"position_3d": stats, "orientation": stats},
            "root_cause": [{"joint": 2}]}


def _fill(history: History, robots=("cell_a", "cell_b"), n=6) -> None:
    for i in range(n):
        for k, robot_id in enumerate(robots):
            history.add(_record(robot_id, i, 1e-4 + (1 + k) * 3e-6 * i), {"i": i})


_database_count = 0


def _database(postgres) -> str:
    global _database_count
    _database_count += 1
    return postgres.database(f"fleet{os.getpid()}_{_database_count}")


def test_postgres_and_sqlite_give_the_same_history(postgres, tmp_path, capsys):
    pg, lite = History(_database(postgres)), History(tmp_path / "h.sqlite")
    for history in (pg, lite):
        _fill(history)
        history.set_baseline(3)                          # cell_b's second assessment
    assert pg.schema_version() == lite.schema_version() == SCHEMA_VERSION
    assert pg.rows() == lite.rows()
    for robot_id in ("cell_a", "cell_b"):
        assert pg.trend(robot_id, threshold=0.2e-3) == lite.trend(robot_id, threshold=0.2e-3)
    assert pg.fleet(threshold=0.2e-3) == lite.fleet(threshold=0.2e-3)
    (a, model_a), (b, model_b) = pg.record(5), lite.record(5)
    assert a.pop("uid") != b.pop("uid") and (a, model_a) == (b, model_b)
    outputs = []
    for location in (pg.location, str(lite.location)):
        assert main(["history", "--db", location]) == 0
        outputs.append(capsys.readouterr().out)
    for out in outputs:                                   # the fleet: one line per robot
        assert "fleet in" in out
        lines = [line for line in out.splitlines() if "cell_" in line]
        assert len(lines) == 2 and "loop5" in lines[0] and "loop5" in lines[1]
        assert "h (95 %" in out                           # a remaining life with its band
    assert main(["history", "--db", pg.location, "--robot-id", "cell_b"]) == 0
    one = capsys.readouterr().out
    assert "assessments in" in one and "cell_a" not in one and "baseline" in one


def test_an_assessment_sent_twice_is_stored_once(postgres):
    history = History(_database(postgres))
    record = {**_record("r1", 0), "uid": "3f2c"}
    first = history.add(record, {})
    assert history.add(record, {}) == first               # a retry after a lost reply
    assert len(history.rows()) == 1


def test_roles_writers_own_robots_readers_read(postgres, capsys):
    url = _database(postgres)
    owner = History(url)
    _fill(owner, n=2)
    writer, reader = postgres.role("cell_a_writer"), postgres.role("dashboard")
    name = url.rsplit("/", 1)[1]
    assert main(["db", "grant", "--db", url, "--writer", writer, "--robot-id", "cell_a"]) == 0
    assert main(["db", "grant", "--db", url, "--reader", reader]) == 0
    capsys.readouterr()
    mine = History(postgres.url(name, writer))
    assert {r["robot_id"] for r in mine.rows()} == {"cell_a"}    # reads its own robot only
    new = mine.add(_record("cell_a", 7), {})
    with pytest.raises(HistoryError, match="row-level security"):
        mine.add(_record("cell_b", 7), {})
    with pytest.raises(HistoryError, match="cell_b_writer|permission denied|role"):
        History(postgres.url(name, "cell_b_writer"))             # no such role: refused login
    with pytest.raises(HistoryError, match="cannot write to this history"):
        History(postgres.url(name, reader))                      # a reader is not a writer
    board = History(postgres.url(name, reader), writable=False)
    assert {r["robot_id"] for r in board.rows()} == {"cell_a", "cell_b"}
    assert new in [r["id"] for r in board.rows("cell_a")]
    with pytest.raises(HistoryError, match="could not be stored"):
        board.add(_record("cell_a", 8), {})
    assert main(["history", "--db", postgres.url(name, reader)]) == 0
    assert "cell_b" in capsys.readouterr().out
    # Decisions on models: a writer decides for its own robots only; a reader reads them.
    assert mine.decide(new, "accept", by="ann")["assessment_id"] == new
    cell_b = next(r["id"] for r in owner.rows("cell_b"))
    with pytest.raises(HistoryError):
        mine.decide(cell_b, "accept", by="ann")                  # not its robot
    assert board.active("cell_a")["decided_by"] == "ann"
    with pytest.raises(HistoryError, match="could not be stored"):
        board.decide(new, "accept", by="eve")
    # Check loops: a writer stores its own robots' (once, however often sent); a reader reads.
    check = _check_record("cell_a", new)
    assert mine.add_check(check) == mine.add_check(check)
    with pytest.raises(HistoryError, match="could not be stored"):
        mine.add_check(_check_record("cell_b", cell_b))
    with pytest.raises(HistoryError, match="could not be stored"):
        board.add_check(_check_record("cell_a", new))
    (row,) = board.checks("cell_a")
    assert row["model_assessment_id"] == new and row["level"] == "OK" and row["poses"] == 11


def _check_record(robot_id: str, against: int) -> dict:
    return {"uid": f"check-{robot_id}-{against}", "time": 100.0, "stamp": 5.0,
            "robot_id": robot_id, "loop_id": "ur3_check-0001", "poses": 11,
            "check": {"assessment_id": against, "arm": {"p_value": 0.4},
                      "verdict": {"level": "OK", "message": "no change"}}}


def test_credentials_never_come_from_the_command_line(postgres, tmp_path):
    url = _database(postgres)
    History(url).close()
    secret = postgres.passwords["phm_admin"]
    with_password = url.replace("phm_admin@", f"phm_admin:{secret}@")
    result = subprocess.run([ROBOT_PHM, "history", "--db", with_password], capture_output=True,
                            text=True, timeout=60, env=postgres.env())
    assert result.returncode == 2 and "a password in the URL" in result.stderr
    assert secret not in result.stderr + result.stdout
    no_pass = {k: v for k, v in postgres.env().items() if not k.startswith("PG")}
    no_pass.update(PGPASSFILE=str(tmp_path / "none"), HOME=str(tmp_path))
    result = subprocess.run([ROBOT_PHM, "history", "--db", url], capture_output=True,
                            text=True, timeout=60, env=no_pass)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert f"{url}: " in result.stderr and "password" in result.stderr
    result = subprocess.run([ROBOT_PHM, "history", "--db", url], capture_output=True,
                            text=True, timeout=60, env=postgres.env())
    assert result.returncode == 0, result.stderr      # the password file is enough


def test_a_service_file_names_the_database(postgres, tmp_path):
    url = _database(postgres)
    History(url).close()
    services = tmp_path / "pg_service.conf"
    services.write_text(f"[fleet]\nhost=127.0.0.1\nport={postgres.port}\n"
                        f"dbname={url.rsplit('/', 1)[1]}\nuser=phm_admin\n")
    env = {**postgres.env(), "PGSERVICEFILE": str(services)}
    result = subprocess.run([ROBOT_PHM, "history", "--db", "postgresql://?service=fleet",
                             "--fleet"], capture_output=True, text=True, timeout=60, env=env)
    assert result.returncode == 0, result.stderr
    assert "fleet in postgresql://?service=fleet" in result.stdout


def test_a_newer_schema_on_postgres_is_refused(postgres):
    url = _database(postgres)
    History(url).close()
    postgres.sql("UPDATE meta SET value='9' WHERE key='schema_version'", url.rsplit("/", 1)[1])
    with pytest.raises(HistoryError, match="schema version 9 is newer"):
        History(url)


# A writer process: adds `count` assessments of its robot, paced, and says what became of each.
WRITER = """
import sys, time
from robot_phm.storage.history import History, HistoryQueued
url, robot_id, count, pace, outbox = sys.argv[1], sys.argv[2], int(sys.argv[3]), \\
    float(sys.argv[4]), sys.argv[5] or None
history = History(url, outbox=outbox)
stats = {"mean": 1e-4, "std": 2e-5, "max": 3e-4}
for i in range(count):
    record = {"robot_id": robot_id, "loop_id": f"{robot_id}-{i}", "poses": 30,
              "time": 1.0e9 + i, "fit": {"chi2_per_dof": 1.0},
              "accuracy": {"position_3d": stats, "orientation": stats},
              "root_cause": [{"joint": 2}]}
    try:
        print("stored", i, history.add(record, {"i": i}), flush=True)
    except HistoryQueued as exc:
        print("queued", i, exc, flush=True)
    time.sleep(pace)
deadline = time.monotonic() + 60
while history.pending() and time.monotonic() < deadline:
    try:
        print("flushed", history.flush(), flush=True)
    except Exception as exc:
        time.sleep(0.2)
print("done", len(history.pending()), flush=True)
"""


def _writers(postgres, url, n, count, pace=0.0, outbox_root=None):
    procs = []
    for k in range(n):
        outbox = "" if outbox_root is None else str(outbox_root / f"w{k}")
        procs.append(subprocess.Popen(
            [sys.executable, "-c", WRITER, url, f"arm{k}", str(count), str(pace), outbox],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=postgres.env()))
    return procs


def _finish(procs, timeout=120):
    outputs = []
    try:
        for proc in procs:
            out, err = proc.communicate(timeout=timeout)
            assert proc.returncode == 0, err
            outputs.append(out)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return outputs


def _check_complete(history, n, count):
    rows = history.rows()
    assert len(rows) == n * count                       # none lost, none twice
    assert len({r["loop_id"] for r in rows}) == n * count
    for k in range(n):
        assert sum(r["robot_id"] == f"arm{k}" for r in rows) == count
    assert sorted(history.robots()) == sorted(f"arm{k}" for k in range(n))
    assert all(r["baseline"] == r["loop_id"].endswith("-0") for r in rows)


def test_eight_writers_lose_nothing(postgres):
    url = _database(postgres)
    History(url).close()
    _finish(_writers(postgres, url, 8, 50))
    _check_complete(History(url, writable=False), 8, 50)


def test_a_writer_killed_mid_transaction_leaves_no_partial_row(postgres):
    url = _database(postgres)
    name = url.rsplit("/", 1)[1]
    History(url).close()
    import psycopg

    # Hold the baselines table: the writer's transaction has inserted its assessment and then
    # waits for the baseline's lock, mid-transaction, where it is killed.
    blocker = psycopg.connect(url, password=postgres.passwords["phm_admin"])
    procs = []
    try:
        blocker.execute("LOCK TABLE baselines IN EXCLUSIVE MODE")
        procs = _writers(postgres, url, 1, 1)
        deadline = time.monotonic() + 60
        waiting = []
        while not waiting and time.monotonic() < deadline:
            waiting = postgres.sql("SELECT pid FROM pg_stat_activity WHERE wait_event_type = "
                                   "'Lock' AND query LIKE 'INSERT INTO baselines%'", name)
            time.sleep(0.05)
        assert waiting, "the writer never reached its baseline insert"
        procs[0].send_signal(signal.SIGKILL)
        procs[0].wait(timeout=10)
    finally:
        blocker.rollback()
        blocker.close()
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    deadline = time.monotonic() + 30
    while postgres.sql("SELECT count(*) FROM pg_stat_activity WHERE pid = %s", name,
                       (waiting[0][0],))[0][0] and time.monotonic() < deadline:
        time.sleep(0.05)
    assert postgres.sql("SELECT count(*) FROM assessments", name) == [(0,)]
    assert postgres.sql("SELECT count(*) FROM baselines", name) == [(0,)]
    history = History(url)
    history.add(_record("arm0", 0), {})                   # the history works on
    assert len(history.rows()) == 1 and history.rows()[0]["baseline"]


def test_a_server_restart_while_writers_run_loses_nothing(postgres, tmp_path):
    url = _database(postgres)
    History(url).close()
    procs = _writers(postgres, url, 8, 50, pace=0.05, outbox_root=tmp_path)
    try:
        # The restart comes while every writer runs: each has stored, 80 in all. (Waiting for 80
        # alone let the server stop before a writer slowed by a busy machine had connected; the
        # estimator retries an open that fails, this script does not.)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            rows, robots = postgres.sql("SELECT count(*), count(DISTINCT robot_id) FROM "
                                        "assessments", url.rsplit("/", 1)[1])[0]
            if rows >= 80 and robots == 8:
                break
            time.sleep(0.05)
        postgres.stop()                                   # fast: every session is ended
        time.sleep(1.0)
        postgres.start()
    finally:
        outputs = _finish(procs)
    queued = sum(line.startswith("queued") for out in outputs for line in out.splitlines())
    assert queued > 0, "no writer saw the server go away: the test tested nothing"
    assert all(out.splitlines()[-1] == "done 0" for out in outputs), outputs
    _check_complete(History(url, writable=False), 8, 50)


def test_an_unreadable_waiting_assessment_is_kept_aside(tmp_path):
    outbox = tmp_path / "outbox"
    history = History(tmp_path / "h.sqlite", outbox=outbox)
    outbox.mkdir()
    (outbox / "0001-torn.json").write_text('{"record": ')
    with pytest.raises(HistoryQueued, match="cannot be read"):
        history.add(_record("r1", 0), {})
    assert (outbox / "0001-torn.unreadable").exists()
    assert history.flush() == 1                           # the new one went on
    assert [r["loop_id"] for r in history.rows()] == ["loop0"]
    assert json.loads((outbox / "0001-torn.unreadable").read_text() + '1}') == {"record": 1}


def test_a_recording_of_two_cells_replays_per_cell_into_one_history(postgres, tmp_path,
                                                                     capsys):
    """The sample run recorded as two cells (/cell_a, /cell_b) is replayed cell by cell, with
    each cell's robot id, into one PostgreSQL history."""
    from robot_phm.io.bag import McapRecorder, read_messages, typestore

    bags = Path(__file__).resolve().parents[1] / "bags"
    bag = tmp_path / "two_cells.mcap"
    recorder, store = McapRecorder(bag), typestore()
    for topic, typename, log_time, msg in read_messages(bags / "sample_run.mcap"):
        for cell in ("/cell_a", "/cell_b"):
            name = topic if topic == "/diagnostics" else cell + topic
            recorder.write(name, typename, store.serialize_cdr(msg, typename), log_time)
    recorder.close()
    url = _database(postgres)
    for cell in ("cell_a", "cell_b"):
        assert main(["replay", str(bag), "--namespace", f"/{cell}", "--robot-id",
                     f"ur3-{cell}", "--history", url]) == 0
    assert main(["replay", str(bag), "--namespace", "/cell_c"]) == 2
    err = capsys.readouterr().err
    assert "no messages on /cell_c/joint_states" in err and "no cell in this namespace" in err
    rows = History(url, writable=False).rows()
    assert sorted(r["robot_id"] for r in rows) == ["ur3-cell_a", "ur3-cell_b"]
    assert rows[0]["mean_error_m"] == pytest.approx(rows[1]["mean_error_m"], rel=1e-9)


def test_the_history_over_verified_tls_and_what_is_refused(tmp_path, monkeypatch):
    """A server with TLS only: sslmode=verify-full against the plant's CA stores and reads; a
    server certificate of another CA is refused by the client; a connection without TLS is
    refused by the server; a URL to another host without verify-full gets a warning."""
    from robot_phm.storage.backends import tls_warning
    from robot_phm.storage.local_postgres import LocalPostgres, ServerMissing
    from tls_helpers import TestCA

    ca, other = TestCA(tmp_path / "ca"), TestCA(tmp_path / "other", "another CA")
    try:
        server = LocalPostgres(tls=ca.issue("postgres", server=True))
    except ServerMissing as exc:
        pytest.skip(str(exc))
    try:
        monkeypatch.setenv("PGPASSFILE", str(server.passfile))
        url = server.database("tls")
        verified = f"{url}?sslmode=verify-full&sslrootcert={ca.cert_path}"
        history = History(verified)
        history.add(_record("cell_a", 1), {"i": 1})
        assert [r["loop_id"] for r in history.rows("cell_a")] == ["loop1"]
        assert history.tls_warning == ""
        history.close()
        with pytest.raises(HistoryError, match="certificate verify failed"):
            History(f"{url}?sslmode=verify-full&sslrootcert={other.cert_path}")
        with pytest.raises(HistoryError, match="no encryption|pg_hba.conf rejects"):
            History(f"{url}?sslmode=disable")
    finally:
        server.close()
    for url, warned in (("postgresql://w@db.plant:5432/phm?sslmode=disable", True),
                        ("postgresql://w@10.0.0.5/phm", True),
                        ("postgresql://w@db.plant/phm?sslmode=verify-full&sslrootcert=ca.crt",
                         False),
                        ("postgresql://w@127.0.0.1:5432/phm?sslmode=disable", False),
                        (str(tmp_path / "history.sqlite"), False)):
        assert bool(tls_warning(url)) == warned, url
    assert "sslmode=disable to db.plant" in tls_warning(
        "postgresql://w@db.plant:5432/phm?sslmode=disable")
    # libpq's own view: the host as a parameter, the environment, a service file.
    assert "to db.plant" in tls_warning("postgresql:///phm?host=db.plant")
    assert tls_warning("postgresql:///phm?host=/var/run/postgresql") == ""      # a socket
    monkeypatch.setenv("PGHOST", "db.plant")
    assert "to db.plant" in tls_warning("postgresql:///phm")
    monkeypatch.setenv("PGSSLMODE", "verify-full")
    assert tls_warning("postgresql://w@db.plant/phm") == ""
    monkeypatch.delenv("PGSSLMODE")
    monkeypatch.delenv("PGHOST")
    services = tmp_path / "pg_service.conf"
    services.write_text("[plant]\nhost=db.plant\nsslmode=disable\ndbname=phm\n"
                        "[verified]\nhost=db.plant\nsslmode=verify-full\ndbname=phm\n")
    monkeypatch.setenv("PGSERVICEFILE", str(services))
    assert "sslmode=disable to db.plant" in tls_warning("postgresql:///?service=plant")
    assert tls_warning("postgresql:///?service=verified") == ""


@pytest.mark.parametrize("store", ["sqlite", "postgresql"])
def test_sql_in_a_robot_id_is_only_a_name(postgres, tmp_path, store):
    location = str(tmp_path / "h.sqlite") if store == "sqlite" else _database(postgres)
    history = History(location)
    history.add(_record("cell_a", 1), {})
    evil = "x'); DROP TABLE assessments; --"
    history.add(_record(evil, 2), {})
    assert [r["robot_id"] for r in history.rows(evil)] == [evil]
    assert [r["robot_id"] for r in history.rows("x' OR '1'='1")] == []
    assert {r["robot_id"] for r in history.rows()} == {"cell_a", evil}
    history.close()
    again = History(location, create=False)               # the table is still there
    assert len(again.rows()) == 2
    again.close()
