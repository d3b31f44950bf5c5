"""`robot-phm demo` stopped with Ctrl-C mid-loop, then run again (issue 40): the first stops its
graph without a traceback and says what it kept; the second sets the interrupted run's journal
aside before its graph starts, so nothing of the first run changes it. (The estimator's side of
the re-run, a whole baseline and the change verdicts, is test_estimator_restart's.)"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from robot_phm.io.config_file import config_path

ROBOT_PHM = str(Path(sys.executable).parent / "robot-phm")


def _demo(out: Path):
    return subprocess.Popen([ROBOT_PHM, "demo", "--loops", "2", "--loop",
                             str(config_path("ur3_loop_short.yaml")), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, env={**os.environ, "COLUMNS": "200"})


def _interrupt(proc, when, timeout: float) -> str:
    """Send SIGINT (Ctrl-C) once when() holds (bounded); return what the demo printed. It must
    end by itself within 90 s (its graph stopped); else it is killed and the test fails."""
    deadline = time.monotonic() + timeout
    ended = False
    try:
        while not when() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=90)
        ended = True
    except subprocess.TimeoutExpired:
        pass
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    printed = proc.stdout.read()
    assert ended, f"the demo did not end within 90 s of Ctrl-C:\n{printed[-3000:]}"
    assert proc.returncode == 130, printed[-3000:]
    return printed


def test_a_demo_stopped_with_ctrl_c_and_run_again(tmp_path):
    journal = tmp_path / "demo" / "journal"

    def windows_journaled():
        return sum(p.read_text().count('"kind": "window"') for p in journal.glob("*.jsonl"))

    printed = _interrupt(_demo(tmp_path), lambda: journal.is_dir() and windows_journaled() >= 3,
                         240)
    assert "Traceback" not in printed, printed
    assert "Ctrl-C: stopping the graph" in printed and "stopped: 0 loop(s) assessed" in printed
    assert windows_journaled() >= 3                       # the loop in progress is kept
    # Again: the earlier run's journal is set aside first (stopped as soon as it says so).
    printed = _interrupt(_demo(tmp_path), lambda: (tmp_path / "demo" / "journal.1").is_dir(),
                         120)
    assert "Traceback" not in printed, printed
    assert "the estimator's journal of the earlier run is kept as" in printed, printed
    kept = list((tmp_path / "demo" / "journal.1").glob("*.jsonl"))
    assert kept and '"kind": "window"' in kept[0].read_text()
