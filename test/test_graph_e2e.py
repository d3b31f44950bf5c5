"""The whole graph end to end on the simulated cell (what `make demo` runs, on a shorter loop)."""

import json

import pytest
from mcap.reader import make_reader

from robot_phm.io.config_file import config_path
from robot_phm.kinematics import load_robot
from robot_phm.monitoring.replay import replay_bag


def _estimator_drops(bag, reason: str) -> int:
    """Return the estimator's last count of camera poses dropped for `reason` in a recording."""
    from robot_phm.io.bag import read_messages

    count = 0
    for _, _, _, msg in read_messages(bag, ["/diagnostics"]):
        for status in msg.status:
            if status.name == "health_estimator: measurement":
                count = sum(int(kv.value) for kv in status.values
                            if kv.key.startswith("bad input") and reason in kv.key)
    return count


def test_simulated_cell_end_to_end(tmp_path):
    from robot_phm.demos import cell as graph_demo

    result = graph_demo.run(out_dir=tmp_path, loop_file=config_path(
        "ur3_loop_short.yaml"), timeout=400)
    record = result["record"]
    # Windows wait for the camera (min_frames 6), so a busy machine loses no pose.
    assert record["poses"] == 30
    # Per static window the estimator holds the frames the executor counted in it. Under load
    # DDS delivers the joint stream with gaps (up to 0.66 s; cause not found): a frame in a gap
    # while the arm still crept (> 1e-4 rad, e.g. settling at a window's start) cannot be
    # paired and is dropped with that reason. Every frame a window lacks must be such a counted
    # drop, and they stay rare; none goes missing silently.
    measurement = record["measurement"]
    published = result["camera_frames_published"]
    assert 0.9 * published <= measurement["frames_journaled"] <= published
    assert len(measurement["window_frames"]) == 30
    missing = 0
    for index, counted, journaled in measurement["window_frames"]:
        assert counted - 1 <= journaled <= counted, (index, counted, journaled)
        missing += counted - journaled
    moved = _estimator_drops(result["bag"], "while the arm moved")
    assert missing <= min(moved, 2), (missing, moved)
    assert record["fit"]["status"] == "converged"
    # The dashboards came up with the graph, and Grafana's source serves this assessment.
    assert set(result["endpoints"]) == {"opcua_server", "metrics_exporter", "foxglove_bridge"}
    assert result["served_mean_m"] == pytest.approx(record["accuracy"]["position_3d"]["mean"],
                                                    rel=1e-5)
    assert record["root_cause"][0]["joint"] == result["truth"]["root_cause_joint"] == 2
    mean = record["accuracy"]["position_3d"]["mean"]
    assert 0.5 * result["truth"]["mean_m"] < mean < 2.0 * result["truth"]["mean_m"]
    report = tmp_path / "report"
    for name in ("assessment.json", "error_distribution.png", "joint_errors.png", "index.html"):
        assert (report / name).stat().st_size > 500, name
    assert "ISO 9283" in (report / "index.html").read_text()
    assert json.loads((report / "assessment.json").read_text())["truth"]["root_cause_joint"] == 2
    with open(result["bag"], "rb") as handle:
        recorded = {c.topic for c in make_reader(handle).get_summary().channels.values()}
    assert {"/joint_states", "/stereo/target_pose", "/phm/static_window"} <= recorded
    assert "/clock" not in recorded                       # the demo's recorder leaves it out
    # The recording replays to the same assessment.
    records, _ = replay_bag(result["bag"], load_robot("ur3"), robot_id="ur3-sim")
    assert records[0]["root_cause"][0]["joint"] == 2
    replayed = records[0]["accuracy"]["position_3d"]["mean"]
    assert abs(replayed - mean) < 0.15 * mean
