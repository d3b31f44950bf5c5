"""Bad history files and bad replays: each gets a clear error, and nothing recorded is lost."""

import hashlib
import shutil
import socket
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from robot_phm.cli import main
from robot_phm.storage.history import History, HistoryError

ROBOT_PHM = str(Path(sys.executable).parent / "robot-phm")
BAGS = Path(__file__).resolve().parents[1] / "bags"


def _record(i: int, mean: float = 1e-4) -> dict:
    stats = {"mean": mean, "std": 2e-5, "max": 3e-4}
    return {"robot_id": "r1", "loop_id": f"loop{i}", "poses": 30, "time": 1.0e9 + 3600 * i,
            "fit": {"chi2_per_dof": 1.0}, "accuracy": {"position_3d": stats, "orientation": stats},
            "root_cause": [{"joint": 2}]}


def _history(path, n=3) -> Path:
    history = History(path)
    for i in range(n):
        history.add(_record(i, 1e-4 + 1e-6 * i), {"model": i})
    history.close()
    return path


def test_null_metrics_are_shown_as_missing(tmp_path, capsys):
    db = _history(tmp_path / "h.sqlite")
    with sqlite3.connect(db) as raw:
        raw.execute("UPDATE assessments SET mean_error_m=NULL, max_error_m=NULL, "
                    "chi2_per_dof=NULL, root_cause_joint=NULL WHERE id=2")
    assert main(["history", "--db", str(db)]) == 0
    out = capsys.readouterr().out
    assert "loop1" in out and " - " in out
    assert "vs baseline" in out


def test_a_corrupt_summary_names_the_file_and_row(tmp_path, capsys):
    db = _history(tmp_path / "h.sqlite")
    with sqlite3.connect(db) as raw:
        raw.execute("UPDATE assessments SET summary='{not json' WHERE id=3")
    assert main(["history", "--db", str(db)]) == 2
    err = capsys.readouterr().err
    assert f"{db}: assessment 3: column summary is not valid JSON" in err


def test_another_programs_sqlite_file_is_never_written(tmp_path, capsys):
    foreign = tmp_path / "crm.sqlite"
    with sqlite3.connect(foreign) as raw:
        raw.execute("CREATE TABLE customers (id INTEGER PRIMARY KEY, name TEXT)")
        raw.execute("INSERT INTO customers (name) VALUES ('ACME')")
    digest = hashlib.sha256(foreign.read_bytes()).hexdigest()
    assert main(["history", "--db", str(foreign)]) == 2
    assert "a SQLite file of another program (tables customers)" in capsys.readouterr().err
    with pytest.raises(HistoryError, match="another program"):
        History(foreign)                                   # not as a writer either
    assert hashlib.sha256(foreign.read_bytes()).hexdigest() == digest
    assert sorted(p.name for p in tmp_path.iterdir()) == ["crm.sqlite"]
    with sqlite3.connect(foreign) as raw:                 # a table named like ours is not enough
        raw.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT)")
    digest = hashlib.sha256(foreign.read_bytes()).hexdigest()
    with pytest.raises(HistoryError, match="another program"):
        History(foreign)
    assert hashlib.sha256(foreign.read_bytes()).hexdigest() == digest


def test_a_mistyped_path_is_not_found_and_not_created(tmp_path, capsys):
    missing = tmp_path / "histroy.sqlite"
    assert main(["history", "--db", str(missing)]) == 2
    assert "history not found" in capsys.readouterr().err
    assert main(["baseline", "set", "1", "--db", str(missing)]) == 2
    assert not missing.exists()


def test_a_history_path_that_is_a_folder_gets_a_clear_error(tmp_path, capsys):
    folder = tmp_path / "data"
    folder.mkdir()
    for argv in (["history", "--db", str(folder)], ["baseline", "set", "1", "--db", str(folder)],
                 ["db", "migrate", "--db", str(folder)]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert f"{folder}: a folder, not a history file" in err and "Traceback" not in err
    with pytest.raises(HistoryError, match="a folder"):
        History(folder)                                    # a writer (the estimator) too
    assert list(folder.iterdir()) == []


def test_processes_creating_the_same_history_at_once(tmp_path):
    """Four processes create the same 15 new histories at the same moments: no "locked"."""
    script = f"""
import sys, time
from robot_phm.storage.history import History
start = float(sys.argv[1])
for i in range(15):
    while time.time() < start + 0.2 * i:
        time.sleep(0.001)
    h = History({str(tmp_path)!r} + f"/h{{i}}.sqlite")
    h.add({{"robot_id": "r", "loop_id": sys.argv[2], "poses": 1, "time": 1.0,
           "fit": {{"chi2_per_dof": 1.0}},
           "accuracy": {{"position_3d": {{"mean": 1, "std": 1, "max": 1}},
                        "orientation": {{"mean": 1, "std": 1, "max": 1}}}},
           "root_cause": [{{"joint": 1}}]}}, {{}})
    h.close()
"""
    import time

    start = time.time() + 2.0
    procs = [subprocess.Popen([sys.executable, "-c", script, str(start), f"p{k}"],
                              stderr=subprocess.PIPE, text=True) for k in range(4)]
    errors = []
    for proc in procs:
        try:
            _, err = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
        if proc.returncode:
            errors.append(err)
    assert not errors, errors[0]
    for i in range(15):
        rows = History(tmp_path / f"h{i}.sqlite").rows()
        assert sorted(r["loop_id"] for r in rows) == ["p0", "p1", "p2", "p3"]


def _as_root_without_overrides(args):
    """Run a command as root, but bound by file permissions (no CAP_DAC_OVERRIDE)."""
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        pytest.skip("setpriv (Debian package util-linux) is needed to drop root's overrides")
    return [setpriv, "--bounding-set=-dac_override,-dac_read_search,-fowner", *args]


def test_replay_into_a_read_only_history_fails_before_replaying(tmp_path):
    db = _history(tmp_path / "ro.sqlite")
    db.chmod(0o444)
    tmp_path.chmod(0o555)
    try:
        result = subprocess.run(_as_root_without_overrides(
            [ROBOT_PHM, "replay", str(BAGS / "sample_run.mcap"), "--history", str(db)]),
            capture_output=True, text=True, timeout=120)
    finally:
        tmp_path.chmod(0o755)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    assert f"{db}: cannot write to this history" in result.stderr
    assert "messages read" not in result.stdout          # refused up front, not after the replay
    assert len(History(db, writable=False).rows()) == 3  # what it held is intact


def _bag(path, messages):
    """Write (topic, typename, message) triples as an MCAP bag, 10 ms apart."""
    from robot_phm.io.bag import McapRecorder, typestore

    recorder = McapRecorder(path)
    for i, (topic, typename, message) in enumerate(messages):
        recorder.write(topic, typename, typestore().serialize_cdr(message, typename),
                       10_000_000 * (i + 1))
    recorder.close()
    return path


def test_replay_of_a_bag_with_other_types_on_our_topics(tmp_path):
    from robot_phm.io.bag import BagError, typestore
    from robot_phm.kinematics import load_robot
    from robot_phm.monitoring.replay import replay_bag

    String = typestore().types["std_msgs/msg/String"]
    bag = _bag(tmp_path / "foreign.mcap", [("/stereo/target_pose", "std_msgs/msg/String",
                                            String(data="hello"))])
    with pytest.raises(BagError, match="topic /stereo/target_pose carries std_msgs/msg/String, "
                                       "expected geometry_msgs/msg/PoseWithCovarianceStamped"):
        replay_bag(bag, load_robot("ur3"))
    result = subprocess.run([ROBOT_PHM, "replay", str(bag)], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2 and "Traceback" not in result.stderr


def test_replay_with_another_robot_model_is_refused(tmp_path):
    from robot_phm.io.bag import BagError
    from robot_phm.kinematics import load_robot
    from robot_phm.monitoring.replay import replay_bag

    with pytest.raises(BagError, match="was run on a ur3; replaying it with the ur5 model"):
        replay_bag(BAGS / "sample_run.mcap", load_robot("ur5"))


def test_a_database_url_never_becomes_a_path(tmp_path):
    """A URL is a database to reach (or a clear error), never a folder named "postgresql:"."""
    with socket.socket() as probe:                      # a loopback port nobody listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    url = f"postgresql://plant@127.0.0.1:{port}/phm"
    result = subprocess.run([ROBOT_PHM, "replay", str(BAGS / "sample_run.mcap"), "--history",
                             url], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert f"{url}: connection" in result.stderr and "refused" in result.stderr
    assert "Traceback" not in result.stderr and "messages read" not in result.stdout
    assert list(tmp_path.iterdir()) == []                 # no folder named "postgresql:"
    with pytest.raises(HistoryError, match="a database URL of a kind this version does not"):
        History("sqlite:///x.sqlite")
    with pytest.raises(HistoryError, match=r"postgresql://plant:\*\*\*@db/phm: a password in "
                                           "the URL; give it in PGPASSWORD"):
        History("postgresql://plant:secret@db/phm")
    assert list(tmp_path.iterdir()) == []
