"""The health monitor: bad inputs, aborted loops, restarts, history, diagnostics, and replay."""

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from robot_phm.io.bag import BagError
from robot_phm.io.config_file import config_path
from robot_phm.kinematics import load_robot
from robot_phm.kinematics.se3 import so3_exp
from robot_phm.monitoring.assess import assess_loop
from robot_phm.monitoring.diagnostics import HealthThresholds, health_statuses, joint_figures
from robot_phm.monitoring.journal import LoopJournal
from robot_phm.monitoring.monitor import HealthMonitor
from robot_phm.monitoring.replay import replay_bag
from robot_phm.planning import load_cell, load_loop
from robot_phm.sim.truth import load_sim_truth
from robot_phm.storage.history import History, HistoryError
from robot_phm.storage.schema import SCHEMA_VERSION

BAGS = Path(__file__).resolve().parents[1] / "bags"
COV = np.diag([4e-10] * 3 + [2.5e-9] * 3)


def load_world():
    """Return (the UR3, the sim truth at hour 0, the short loop): what feed_loop measures."""
    cell = load_cell(config_path("ur3_cell.yaml"))
    truth = load_sim_truth(config_path("sim_truth.yaml"), cell).model(cell.robot, 0.0)
    return cell.robot, truth, load_loop(config_path("ur3_loop_short.yaml"))


@pytest.fixture(scope="module")
def world():
    return load_world()


def feed_loop(monitor, truth, loop, loop_id="L1", *, t0=0.0, seed=0, poses=None, end="complete"):
    """Feed a loop's streams: joints at 125 Hz, camera at 5 Hz, windows and events."""
    rng = np.random.default_rng(seed)
    t = t0
    monitor.on_loop_status({"event": "started", "loop_id": loop_id, "stamp": t})
    for i, pose in enumerate(loop.poses[:poses]):
        start = t
        for k in range(250):
            t += 0.008
            monitor.on_joints(t, pose.joints + rng.normal(0, 2e-5, 6))
            if k % 25 == 12:
                measured = truth.camera_from_target(pose.joints[None])[0]
                measured[:3, 3] += rng.normal(0, 2e-5, 3)
                measured[:3, :3] = so3_exp(rng.normal(0, 5e-5, 3)) @ measured[:3, :3]
                monitor.on_camera(t - 0.004, measured, COV)
        monitor.on_window({"loop_id": loop_id, "pose_index": i, "start": start, "end": t,
                           "joints": pose.joints.tolist()})
        t += 1.0
    monitor.on_loop_status({"event": end, "loop_id": loop_id, "stamp": t,
                            "reason": "stopped on request" if end == "aborted" else ""})
    monitor.end_of_input()                     # like a replayed recording that ends here
    ready = monitor.take_ready()
    return ready[0] if ready else None


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_bad_inputs_are_counted_and_the_rest_is_kept(world):
    robot, truth, loop = world
    clock = FakeClock()
    mon = HealthMonitor(robot, min_poses=5, clock=clock, sync_wait_s=2.0)
    mon.on_loop_status({"event": "started", "loop_id": "L", "stamp": 0.0})
    q = loop.poses[0].joints
    for k in range(10):
        mon.on_joints(0.01 * k, q)
    mon.on_joints(0.05, q)                                # out of order
    mon.on_joints(0.2, q * np.nan)                        # NaN
    pose = truth.camera_from_target(q[None])[0]
    mon.on_camera(0.03, pose * np.nan, COV)               # NaN pose
    mon.on_camera(0.03, pose, -COV)                       # not positive definite
    mon.on_camera(0.04, pose, COV)
    mon.on_camera(0.04, pose, COV)                        # duplicate stamp
    mon.on_camera(5.0, pose, COV)                         # joints never reach its stamp
    mon.on_window({"loop_id": "other", "pose_index": 0, "start": 0, "end": 1})
    mon.on_loop_status({"event": "exploded", "loop_id": "L"})
    mon.on_loop_status({"event": "complete", "loop_id": "L", "stamp": "late"})
    clock.now = 1.9
    mon.poll()
    assert len(mon.waiting) == 1                          # still within its wait
    clock.now = 2.1
    mon.poll()
    assert dict(mon.counts) == {
        "joint state out of order or duplicate": 1, "joint state with non-finite values": 1,
        "camera pose with non-finite values": 1,
        "camera pose with a covariance that is not positive definite": 1,
        "camera pose out of order or duplicate": 1,
        "camera pose whose joint states did not arrive (joint states silent for 2 s)": 1,
        "static window of an unknown loop": 1, "loop status not understood": 1,
        "loop status with a stamp that is not a number": 1}
    assert len(mon.loops["L"].frames) == 1 and not mon.waiting


def test_frames_wait_for_joint_states_that_queue_behind(world):
    """A slow machine: the joint stream falls behind (15 s by the end) but keeps coming. Every
    frame waits for its joints (sync_wait_s 2 s is about silence, not lag); when the joint
    stream stops, the frames still waiting are dropped sync_wait_s later, with the reason."""
    robot, truth, loop = world
    clock = FakeClock()
    mon = HealthMonitor(robot, min_poses=1, clock=clock, sync_wait_s=2.0)
    mon.on_loop_status({"event": "started", "loop_id": "L", "stamp": 0.0})
    q = loop.poses[0].joints
    pose = truth.camera_from_target(q[None])[0]
    for k in range(3000):                         # 30 s of wall time in 10 ms steps
        clock.now = 0.01 * k
        if k % 20 == 0:
            mon.on_camera(clock.now + 0.001, pose, COV)
        mon.on_joints(0.5 * clock.now, q)         # joint states delivered at half speed
        mon.poll()
    assert not mon.counts and len(mon.loops["L"].frames) == 75   # stamps 0 .. 15 s paired
    clock.now = 31.0                              # the joint stream stops now
    mon.poll()
    assert len(mon.waiting) == 75 and not mon.counts
    clock.now = 32.1
    mon.poll()
    assert not mon.waiting
    assert mon.counts == {"camera pose whose joint states did not arrive (joint states silent "
                          "for 2 s)": 75}


def _monitor_at_one_pose(world):
    """Return (monitor on a fake clock with a 2 s sync wait, the clock, joints, their pose)."""
    robot, truth, loop = world
    clock = FakeClock()
    q = loop.poses[0].joints
    return (HealthMonitor(robot, min_poses=1, clock=clock, sync_wait_s=2.0), clock, q,
            truth.camera_from_target(q[None])[0])


def test_frames_wait_for_their_joint_states(world):
    """Under load the fast joint stream queues behind: a frame that arrives before the joints
    of its stamp is kept, and the loop is handed out only once its last frames are in."""
    mon, clock, q, pose = _monitor_at_one_pose(world)
    mon.on_loop_status({"event": "started", "loop_id": "L", "stamp": 0.0})
    mon.on_joints(0.0, q)
    for k in range(1, 6):                                 # frames at 0.1 .. 0.5 s, joints behind
        mon.on_camera(0.1 * k, pose, COV)
    mon.on_window({"loop_id": "L", "pose_index": 0, "start": 0.05, "end": 0.45,
                   "joints": q.tolist(), "frames": 5})
    mon.on_loop_status({"event": "complete", "loop_id": "L", "stamp": 0.46})
    assert mon.take_ready() == [] and len(mon.waiting) == 5
    clock.now = 1.0
    for k in range(1, 70):                                # the joints catch up, at 125 Hz
        mon.on_joints(0.008 * k, q)
        mon.poll()
    assert not mon.waiting and not mon.counts
    # The frame at 0.5 s is past the loop's end; the camera has passed it, so the loop is ready.
    assert mon.take_ready() == ["L"] and mon.take_ready() == []
    assert len(mon.loops["L"].frames) == 4
    meas, info = mon.measurements("L")
    assert info["window_frames"] == [[0, 5, 4]] and info["frames_journaled"] == 4


def test_frames_that_overtake_their_loops_start_are_kept(world):
    robot, truth, loop = world
    mon = HealthMonitor(robot, min_poses=1)
    q = loop.poses[0].joints
    pose = truth.camera_from_target(q[None])[0]
    for k in range(100):
        mon.on_joints(0.008 * k, q)
    mon.on_camera(0.3, pose, COV)                          # before the loop: not kept
    mon.on_camera(0.6, pose, COV)                          # after its start, heard first
    mon.on_loop_status({"event": "started", "loop_id": "L", "stamp": 0.5})
    assert [f.stamp for f in mon.loops["L"].frames] == [0.6]
    assert mon.notes["camera frames outside a loop"] == 1


def test_a_completed_loop_waits_for_its_last_frames(world):
    """The loop's completion can overtake its last camera frames (another stream)."""
    mon, clock, q, pose = _monitor_at_one_pose(world)
    mon.on_loop_status({"event": "started", "loop_id": "L", "stamp": 0.0})
    for k in range(100):
        mon.on_joints(0.008 * k, q)
    mon.on_loop_status({"event": "complete", "loop_id": "L", "stamp": 0.5})
    clock.now = 1.0
    assert mon.take_ready() == []                         # the camera has not passed 0.5 s
    mon.on_camera(0.45, pose, COV)                        # the last frame, late
    assert mon.take_ready() == []
    mon.on_camera(0.55, pose, COV)
    assert mon.take_ready() == ["L"] and len(mon.loops["L"].frames) == 1
    # A camera that went silent: the loop is handed out sync_wait_s after its completion.
    mon.on_loop_status({"event": "started", "loop_id": "M", "stamp": 0.7})
    mon.on_loop_status({"event": "complete", "loop_id": "M", "stamp": 0.75})
    clock.now = 2.9
    assert mon.take_ready() == []
    clock.now = 3.1
    assert mon.take_ready() == ["M"]


def test_a_latched_loop_event_heard_again_changes_nothing(world):
    robot, truth, loop = world
    mon = HealthMonitor(robot, min_poses=5)
    assert feed_loop(mon, truth, loop, poses=6) == "L1"
    mon.mark_assessed("L1")
    frames = len(mon.loops["L1"].frames)
    again = {"event": "complete", "loop_id": "L1", "stamp": 99.0}
    assert mon.on_loop_status(again) is None                 # no second assessment
    assert mon.on_loop_status({"event": "started", "loop_id": "L1", "stamp": 0.0}) is None
    assert mon.loops["L1"].status == "assessed" and len(mon.loops["L1"].frames) == frames
    assert mon.active is None and mon.notes["loop event heard again"] == 2
    assert not mon.counts                        # a repeated latched event is not bad input
    mon.on_loop_status({"event": "started", "loop_id": "L2", "stamp": 100.0})
    mon.on_loop_status({"event": "started", "loop_id": "L2", "stamp": 100.0})
    assert mon.active == "L2" and mon.notes["loop event heard again"] == 3


def test_an_aborted_loop_keeps_its_data_and_can_be_assessed(world, tmp_path):
    robot, truth, loop = world
    mon = HealthMonitor(robot, journal=LoopJournal(tmp_path), min_poses=20)
    assert feed_loop(mon, truth, loop, poses=24, end="aborted") is None
    meas, info = mon.measurements("L1")
    assert len(meas) == 24 and info["status"] == "aborted"
    record, _ = assess_loop(mon, "L1", robot_id="r1")
    assert record["root_cause"][0]["joint"] == 2
    mon_short = HealthMonitor(robot, min_poses=20)
    feed_loop(mon_short, truth, loop, poses=5, end="aborted")
    with pytest.raises(ValueError, match="5 usable poses"):
        mon_short.measurements("L1")


def _kill_when(script: str, count: int) -> int:
    """Run a Python script that prints a growing number per line; SIGKILL it once it printed
    `count`; return the last number it printed (what it had done by then)."""
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    last = -1
    try:
        for line in proc.stdout:
            last = int(line)
            if last >= count:
                break
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert last >= count, "the script did not get going"
    return last


def test_restart_loses_no_samples(world, tmp_path):
    """A writer killed with SIGKILL mid-loop leaves a journal that restores every frame."""
    script = f"""
import sys, numpy as np
sys.path.insert(0, {str(Path(__file__).parent)!r})
from test_monitoring import feed_loop
from robot_phm.io.config_file import config_path
from robot_phm.monitoring.journal import LoopJournal
from robot_phm.monitoring.monitor import HealthMonitor
from robot_phm.planning import load_cell, load_loop
from robot_phm.sim.truth import load_sim_truth
cell = load_cell(config_path("ur3_cell.yaml"))
truth = load_sim_truth(config_path("sim_truth.yaml"), cell).model(cell.robot, 0.0)
mon = HealthMonitor(cell.robot, journal=LoopJournal({str(tmp_path)!r}))
class Loud:
    def __getattr__(self, name): return getattr(mon, name)
    def on_camera(self, *a):
        mon.on_camera(*a); print(len(mon.loops["L1"].frames), flush=True)
feed_loop(Loud(), truth, load_loop(config_path("ur3_loop_short.yaml")), end="complete")
import time; time.sleep(60)
"""
    confirmed = _kill_when(script, 40)
    robot, truth, loop = world
    restored = HealthMonitor(robot, journal=LoopJournal(tmp_path))
    assert restored.active == "L1" and restored.loops["L1"].status == "running"
    assert len(restored.loops["L1"].frames) >= confirmed >= 40
    assert restored.loops["L1"].windows                  # the windows came back too


def test_history_survives_a_killed_writer_and_trends(tmp_path):
    db = tmp_path / "history.sqlite"
    script = f"""
import json, sys
from robot_phm.storage.history import History
h = History({str(db)!r})
record = json.loads({json.dumps(_record(0))!r})
i = 0
while True:
    record["time"] = 1.0e9 + 3600.0 * i
    record["accuracy"]["position_3d"]["mean"] = 1e-4 + 1e-6 * i
    h.add(record, {{"model": i}})
    print(i, flush=True)
    i += 1
"""
    written = _kill_when(script, 30)
    history = History(db)
    assert history.store.db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    rows = history.rows("r1")
    assert len(rows) >= written + 1
    assert rows[0]["baseline"] and not rows[-1]["baseline"]
    # The writer goes on for a while after the line that got it killed: a threshold it cannot
    # reach by then (it adds 1 um per row).
    trend = history.trend("r1", threshold=5e-3)
    assert trend["rate_per_hour"] == pytest.approx(1e-6, rel=1e-6)
    assert trend["hours_to_threshold"] == pytest.approx((5e-3 - rows[-1]["mean_error_m"]) / 1e-6,
                                                       rel=1e-6)
    robot_id = history.set_baseline(rows[5]["id"])
    assert robot_id == "r1" and history.baseline("r1")["id"] == rows[5]["id"]
    with pytest.raises(HistoryError, match="no assessment with id 99999"):
        history.set_baseline(99999)
    (tmp_path / "junk.sqlite").write_bytes(b"not a database" * 100)
    with pytest.raises(HistoryError, match="not a robot_phm history"):
        History(tmp_path / "junk.sqlite")


def _record(i: int) -> dict:
    stats = {"mean": 1e-4, "std": 2e-5, "max": 3e-4}
    return {"robot_id": "r1", "loop_id": f"loop{i}", "poses": 30, "time": 1.0e9,
            "fit": {"chi2_per_dof": 1.0}, "accuracy": {"position_3d": stats, "orientation": stats},
            "root_cause": [{"joint": 2}]}


def test_diagnostics_levels_and_figures(world):
    robot, truth, loop = world
    mon = HealthMonitor(robot, min_poses=20)
    feed_loop(mon, truth, loop)
    record, _ = assess_loop(mon, "L1", robot_id="r1")
    limits = HealthThresholds(warn_mean_error_m=1e-3, error_mean_error_m=2e-3,
                              warn_joint_mean_m=0.1e-3, error_joint_mean_m=1e-3)
    inputs = {"joint_age_s": 0.1, "camera_age_s": 0.2, "active_loop": None}
    statuses = {name: (level, values) for name, level, _, values in
                health_statuses(record, None, {}, inputs, limits)}
    assert statuses["positional accuracy"][0] == "OK"
    assert statuses["joint 2"][0] == "WARN"          # the worn joint
    assert statuses["joint 6"][0] == "OK"
    assert statuses["measurement"][0] == "OK" and statuses["trend"][0] == "STALE"
    # Normal events are shown but do not warn; bad inputs do.
    noted = {n: (lvl, v) for n, lvl, _, v in health_statuses(
        record, None, {}, inputs, limits, {"camera frames outside a loop": 40})}["measurement"]
    assert noted[0] == "OK" and noted[1]["note camera frames outside a loop"] == 40
    warned = {n: lvl for n, lvl, _, _ in health_statuses(
        record, None, {"camera pose: NaN": 1}, inputs, limits)}["measurement"]
    assert warned == "WARN"
    # The camera's failed rig self-check is relayed: the poses it sends are biased.
    relayed = {n: (lvl, msg) for n, lvl, msg, _ in health_statuses(
        record, None, {}, {**inputs, "camera_warning": "rig calibration inconsistent: x"},
        limits)}["measurement"]
    assert relayed == ("WARN", "camera: rig calibration inconsistent: x")
    assert sum(k.startswith("joint2.") for k in statuses["joint 2"][1]) == 3   # leading terms
    stale = {n: lvl for n, lvl, _, _ in health_statuses(None, None, {"camera pose: NaN": 2},
                                                         {"joint_age_s": 0.1}, limits)}
    assert stale["positional accuracy"] == "STALE" and stale["measurement"] == "STALE"
    labels, values = joint_figures(record)
    assert len(labels) == len(values) == 19 and labels[0] == "joint1.mean_m"


def test_replaying_the_sample_bag_reproduces_the_stored_assessment():
    stored = json.loads((BAGS / "sample_run.assessment.json").read_text())
    records, counts = replay_bag(BAGS / "sample_run.mcap", load_robot("ur3"), robot_id="ur3-sim")
    assert len(records) == 1
    got = records[0]
    assert got["root_cause"][0]["joint"] == stored["root_cause"][0]["joint"] == 2
    assert abs(got["poses"] - stored["poses"]) <= 2
    mean, ref = got["accuracy"]["position_3d"]["mean"], stored["accuracy"]["position_3d"]["mean"]
    assert mean == pytest.approx(ref, rel=0.1)
    assert counts["messages"]["/joint_states"] > 10_000


def test_bad_bags_get_clear_errors(tmp_path):
    with pytest.raises(BagError, match="no such bag"):
        list(replay_bag(tmp_path / "none.mcap", load_robot("ur3"), robot_id="x"))
    (tmp_path / "junk.mcap").write_bytes(b"\x89MCAP0\r\n" + b"garbage" * 50)
    with pytest.raises(BagError, match="not a readable MCAP file"):
        replay_bag(tmp_path / "junk.mcap", load_robot("ur3"), robot_id="x")
    truncated = tmp_path / "cut.mcap"
    truncated.write_bytes((BAGS / "sample_run.mcap").read_bytes()[:200_000])
    with pytest.raises(BagError):
        replay_bag(truncated, load_robot("ur3"), robot_id="x")


def test_each_assessment_is_tested_for_change_against_the_baseline(world, tmp_path):
    robot, truth, loop = world
    history = History(tmp_path / "h.sqlite")
    # joint 2: ez growing with its angle over the loop's range (on the truth's +-360 deg range a
    # T1 term is mostly a constant over the loop: joint 3's zero offset)
    from robot_phm.model import layout_from_data

    truth = truth.in_layout(layout_from_data(loop.joints, 2))
    c = truth.joint_error_coefficients.copy()
    c[1, 5, 1] += 2e-4
    worn = truth.with_coefficients(c)
    records = []
    for i, model in enumerate((truth, truth, worn, worn)):
        mon = HealthMonitor(robot, min_poses=20)
        feed_loop(mon, model, loop, loop_id=f"L{i}", seed=i)
        records.append(assess_loop(mon, f"L{i}", robot_id="r1", history=history,
                                   now=1e9 + 3600 * i)[0])
    assert records[0]["change"]["vs_baseline"] is None          # the first is the baseline
    same, changed = records[1]["change"], records[2]["change"]
    assert same["vs_baseline"]["verdict"]["level"] == "OK"
    assert same["vs_previous"] is None                          # its previous is the baseline
    assert changed["vs_baseline"]["verdict"]["level"] == "WARN"
    assert changed["vs_baseline"]["verdict"]["cause"]["joint"] == 2
    assert changed["vs_previous"]["arm"]["changed"]
    assert changed["drift"]["status"] == "tested"
    rows = history.rows("r1")
    assert rows[1]["change_level"] == "OK" and rows[2]["change_level"] == "WARN"
    assert rows[2]["change_p_value"] < 0.01 < rows[1]["change_p_value"]
    assert "joint 2" in rows[2]["change_cause"]
    # the loops right after the baseline join it (three by default), unless found changed
    assert changed["vs_baseline"]["baseline_assessments"] == [rows[0]["id"], rows[1]["id"]]
    assert records[3]["change"]["vs_baseline"]["baseline_assessments"] == [rows[0]["id"],
                                                                           rows[1]["id"]]
    assert records[3]["change"]["vs_baseline"]["verdict"]["level"] == "WARN"
    trend = history.trend("r1", threshold=0.5e-3)
    assert trend["change"]["vs_baseline"]["assessment_id"] == rows[0]["id"]
    from robot_phm.monitoring.diagnostics import HealthThresholds, health_statuses
    statuses = {name: (level, message, values) for name, level, message, values in
                health_statuses(records[3], trend, {}, {}, HealthThresholds())}
    level, message, values = statuses["trend"]
    assert level == "WARN" and "joint 2" in message
    assert values["change_cause_joint"] == 2 and values["change_p_value"] < 0.01
    assert values["change_baseline_loops"] == 2


def test_a_loop_stored_without_its_own_change_test_is_not_pooled(world, tmp_path):
    """A loop assessed while the history was away (stored later from the outbox) was never
    compared with the baseline, so nothing says it is unchanged: it does not join the pool."""
    from robot_phm.storage.model_file import model_to_dict

    robot, truth, loop = world
    history = History(tmp_path / "h.sqlite")
    ids = []
    for i in range(3):
        mon = HealthMonitor(robot, min_poses=20)
        feed_loop(mon, truth, loop, loop_id=f"L{i}", seed=10 + i)
        away = i == 1
        record, stored = assess_loop(mon, f"L{i}", robot_id="r1",
                                     history=None if away else history, now=1e9 + 3600 * i)
        if away:
            record["assessment_id"] = history.add(record, model_to_dict(stored))
        ids.append(record["assessment_id"])
    assert "change" not in history.record(ids[1])[0]
    assert record["change"]["vs_baseline"]["baseline_assessments"] == [ids[0]]


def test_an_older_history_is_migrated_and_still_readable(tmp_path):
    import sqlite3

    path = tmp_path / "v1.sqlite"
    db = sqlite3.connect(path)
    db.executescript("""
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE assessments (id INTEGER PRIMARY KEY AUTOINCREMENT, time REAL NOT NULL, stamp REAL,
    robot_id TEXT NOT NULL, loop_id TEXT NOT NULL, poses INTEGER NOT NULL, chi2_per_dof REAL,
    mean_error_m REAL, std_error_m REAL, max_error_m REAL, mean_orientation_rad REAL,
    max_orientation_rad REAL, root_cause_joint INTEGER, summary TEXT NOT NULL, model TEXT NOT NULL);
CREATE TABLE baselines (robot_id TEXT PRIMARY KEY, assessment_id INTEGER NOT NULL);
INSERT INTO meta VALUES ('schema_version', '1');
INSERT INTO assessments (time, robot_id, loop_id, poses, mean_error_m, summary, model)
    VALUES (1e9, 'r1', 'L0', 30, 1e-4, '{}', '{}');
""")
    db.commit()
    db.close()
    old = History(path, create=False, writable=False)          # a reader does not migrate
    assert old.rows("r1")[0]["change_p_value"] is None
    old.close()
    history = History(path)
    assert history.store.db.execute("SELECT value FROM meta").fetchone()[0] == str(SCHEMA_VERSION)
    assert history.rows("r1")[0]["mean_error_m"] == 1e-4
    assert history.rows("r1")[0]["change_level"] is None
    assert history.active("r1") is None            # migrated: no model accepted yet


def test_a_bag_cut_short_is_salvaged_and_assessed(tmp_path):
    data = (BAGS / "sample_run.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:int(0.99 * len(data))])
    records, counts = replay_bag(cut, load_robot("ur3"), robot_id="ur3-sim")
    assert "salvaged" in counts["salvaged"] and "complete chunks" in counts["salvaged"]
    from robot_phm.io.bag import read_messages

    whole = sum(1 for _ in read_messages(BAGS / "sample_run.mcap"))
    assert sum(counts["messages"].values()) >= 0.97 * whole      # all but the torn last chunk
    assert records[0]["root_cause"][0]["joint"] == 2


def test_a_killed_recorder_leaves_a_bag_that_is_salvaged(tmp_path):
    """A writer SIGKILLed mid-recording: every chunk it completed is read back."""
    from robot_phm.io.bag import BagReport, read_messages

    bag = tmp_path / "killed.mcap"
    script = f"""
from mcap.reader import make_reader
from robot_phm.io.bag import McapRecorder
recorder = McapRecorder({str(bag)!r})
with open({str(BAGS / "sample_run.mcap")!r}, "rb") as handle:
    for i, (schema, channel, message) in enumerate(make_reader(handle).iter_messages()):
        recorder.write(channel.topic, schema.name, message.data, message.log_time)
        if i % 500 == 0:
            print(i, flush=True)
"""
    written = _kill_when(script, 10_000)
    report = BagReport()
    salvaged = sum(1 for _ in read_messages(bag, None, report))
    assert report.salvaged and salvaged == report.messages
    # At most the chunk in progress (256 kB, ~1,300 messages here) is lost.
    assert written - 2_000 <= salvaged <= written + 500


def test_journal_retention_prunes_only_assessed_loops(world, tmp_path):
    robot, truth, loop = world
    mon = HealthMonitor(robot, journal=LoopJournal(tmp_path), min_poses=1)
    for i in range(5):
        feed_loop(mon, truth, loop, loop_id=f"L{i}", t0=100.0 * i, poses=2)
        if i < 4:
            mon.mark_assessed(f"L{i}")               # L4 completed, not assessed yet
    mon.on_loop_status({"event": "started", "loop_id": "L5", "stamp": 600.0})   # running
    assert mon.prune_journal(keep_loops=2) == ["L0", "L1"]
    assert sorted(p.stem for p in tmp_path.glob("*.jsonl")) == ["L2", "L3", "L4", "L5"]
    assert "L0" not in mon.loops and mon.loops["L4"].status == "complete"
    assert mon.prune_journal(keep_days=1e-9) == ["L2", "L3"]      # older than ~0 s
    assert sorted(p.stem for p in tmp_path.glob("*.jsonl")) == ["L4", "L5"]
    restored = HealthMonitor(robot, journal=LoopJournal(tmp_path))
    assert restored.pending() == ["L4"] and restored.active == "L5"


def test_optimistic_sigmas_corrected_by_the_fit_do_not_warn_about_accuracy(world):
    robot, truth, loop = world
    mon = HealthMonitor(robot, min_poses=20)
    feed_loop(mon, truth, loop)
    record, _ = assess_loop(mon, "L1", robot_id="r1")
    limits = HealthThresholds(warn_mean_error_m=1e-3, error_mean_error_m=2e-3)
    inputs = {"joint_age_s": 0.1, "camera_age_s": 0.2, "active_loop": None}
    record["fit"]["chi2_per_dof"] = 9.0                # the given sigmas 3x too small
    status = {n: (lvl, msg, v) for n, lvl, msg, v in health_statuses(
        record, None, {}, inputs, limits)}["positional accuracy"]
    assert status[0] == "OK" and "3.0x optimistic, corrected from the data" in status[1]
    assert "sigma_factor_positions" in status[2]
    for v in record["fit"]["variance_factors"].values():
        v["estimated"] = False                         # a fit told to trust them: warn
    assert {n: lvl for n, lvl, _, _ in health_statuses(
        record, None, {}, inputs, limits)}["positional accuracy"] == "WARN"


def test_a_gap_in_the_joint_stream_is_bridged_only_at_rest():
    """Under load DDS delivered a 125 Hz stream with gaps of up to 0.66 s (e2e run, 112 gaps):
    a camera frame in a static window must still pair; one during a motion must not."""
    from robot_phm.monitoring.windows import JointBuffer

    rng = np.random.default_rng(1)
    buf = JointBuffer()
    q = np.array([0.1, -1.2, 1.0, -0.5, 0.3, 0.2])
    for t in (0.0, 0.008, 0.3, 0.308):                         # 0.29 s gap, arm at rest
        buf.add(t, q + rng.normal(scale=2e-5, size=6))
    got, why, variance = buf.lookup(0.15)
    assert why == "" and np.abs(got - q).max() < 1e-4
    assert variance == pytest.approx(0.5 ** 2 + 0.5 ** 2, rel=0.02)     # halfway: half
    assert buf.lookup(0.3)[2] == 1.0                                     # a sample itself
    buf.add(0.7, q + 0.01)                                    # a gap across a motion
    got, why, _ = buf.lookup(0.5)
    assert got is None and "while the arm moved" in why
    buf.add(6.0, q + 0.01)                                    # at rest, but too long
    got, why, _ = buf.lookup(3.0)
    assert got is None and "too long" in why


def test_a_windows_covariance_is_inflated_only_when_its_frames_scatter_more_than_stated():
    from robot_phm.kinematics.se3 import make_transform
    from robot_phm.monitoring.windows import Frame, combine_window

    rng = np.random.default_rng(8)
    sigma = 5e-6
    stated = np.diag([sigma ** 2] * 3 + [1e-10] * 3)

    def window(scale):
        frames = [Frame(float(k), np.zeros(6), make_transform(np.eye(3), np.array(
            [0.0, 0.0, 1.0]) + rng.normal(scale=scale * sigma, size=3)), stated)
            for k in range(9)]
        pose, why = combine_window(frames, 0)
        assert pose is not None, why
        return pose.covariance[0, 0] / (sigma ** 2 / 9)

    # Frames as stated: the window states frame / n (inflating at every ratio above 1 made it
    # 11 % larger on average); frames three times noisier: inflated by what they show.
    as_stated = [window(1.0) for _ in range(300)]
    assert np.mean(as_stated) < 1.02 and np.mean(np.array(as_stated) > 1.0 + 1e-9) < 0.03
    noisy = np.median([window(3.0) for _ in range(100)])
    assert noisy == pytest.approx(9.0, rel=0.25)


def test_a_windows_joint_covariance_is_what_its_interpolated_readings_have():
    from robot_phm.kinematics.se3 import make_transform
    from robot_phm.monitoring.windows import Frame, JointBuffer, combine_window

    # 125 Hz encoder samples with the stated noise, read at 10 Hz camera stamps between them:
    # the window's stated variance of its mean joints against the mean's actual scatter.
    rng = np.random.default_rng(2)
    sigma, q = 2e-5, np.array([0.1, -1.2, 1.0, -0.5, 0.3, 0.2])
    stated, means = [], []
    for w in range(400):
        buf = JointBuffer()
        for k in range(130):
            buf.add(w * 10.0 + k * 0.008, q + rng.normal(scale=sigma, size=6))
        frames = []
        for j in range(9):
            got, _, variance = buf.lookup(w * 10.0 + 0.013 + 0.1 * j)
            frames.append(Frame(0.1 * j, got, make_transform(np.eye(3), np.ones(3)),
                                np.eye(6) * 1e-10, variance))
        pose, _ = combine_window(frames, 0, joint_sigma_floor=sigma)
        stated.append(np.diag(pose.joint_covariance))
        means.append(pose.joints - q)
    ratio = np.var(np.array(means), axis=0).mean() / np.mean(stated)
    assert ratio == pytest.approx(1.0, abs=0.1)     # was 0.61: the floor at every window


def test_an_interrupted_run_changes_nothing_in_the_next(world, tmp_path):
    """A run stopped mid-loop (Ctrl-C) leaves its loop in the journal, stamped on its clock; the
    next run's clock starts at 0 again. Its first loop keeps every frame (they were dropped as
    'out of order' behind the journal's later stamps: 34 of 64 poses), and the interrupted loop
    ends as aborted, said in the journal and the notes, taking none of the new frames."""
    robot, truth, loop = world
    first = HealthMonitor(robot, journal=LoopJournal(tmp_path), min_poses=20)
    first.on_loop_status({"event": "started", "loop_id": "old", "stamp": 500.0})
    t = 500.0
    for i, pose in enumerate(loop.poses[:12]):
        for k in range(50):
            t += 0.008
            first.on_joints(t, pose.joints)
            if k % 25 == 12:
                first.on_camera(t - 0.004, truth.camera_from_target(pose.joints[None])[0], COV)
        first.on_window({"loop_id": "old", "pose_index": i, "start": t - 0.4, "end": t,
                         "joints": pose.joints.tolist()})
        t += 1.0
    del first                                          # the process ends here: Ctrl-C
    again = HealthMonitor(robot, journal=LoopJournal(tmp_path), min_poses=20)
    ready = feed_loop(again, truth, loop, loop_id="new", t0=0.0)
    assert ready == "new"
    meas, info = again.measurements("new")
    assert info["poses"] == len(loop.poses) and not info["skipped"], info["skipped"][:3]
    assert again.counts == {}, again.counts
    old = again.loops["old"]
    assert old.status == "aborted" and "interrupted: loop new started" in old.reason
    assert again.notes["loops interrupted by the next loop's start"] == 1
    assert any(k.startswith("clock stepped back") for k in again.notes), again.notes
    restored = HealthMonitor(robot, journal=LoopJournal(tmp_path), min_poses=20)
    assert restored.loops["old"].status == "aborted"   # the journal says so too


def test_a_loop_the_baseline_cannot_judge_says_why_and_what_to_do(world, tmp_path):
    """A baseline assessed on part of a loop has a narrower joint range: the next whole loop
    is not compared with it, and the note names the joint, how far, and what to do."""
    robot, truth, loop = world
    history = History(tmp_path / "h.sqlite")
    part = HealthMonitor(robot, min_poses=20)
    feed_loop(part, truth, loop, loop_id="part", poses=20)
    assess_loop(part, "part", robot_id="r", history=history, now=1e9)
    whole = HealthMonitor(robot, min_poses=20)
    feed_loop(whole, truth, loop, loop_id="whole", seed=1)
    record, _ = assess_loop(whole, "whole", robot_id="r", history=history, now=1e9 + 1)
    assert record["change"]["vs_baseline"] is None
    (note,) = record["change"]["notes"]
    assert "not compared: this loop reaches joint" in note and "rad beyond" in note, note
    assert "robot-phm baseline set ID --db HISTORY" in note
    history.close()
