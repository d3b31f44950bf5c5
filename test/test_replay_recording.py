"""What the live graph would have published, from a recording: `robot-phm replay --record`, and
the shipped Foxglove layout filled from the sample bag."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from robot_phm.io import topics

ROOT = Path(__file__).resolve().parents[1]
BAGS = ROOT / "bags"


def _layout_topics() -> dict[str, set[str]]:
    """Return {panel: topics it names} of the shipped Foxglove layout."""
    layout = json.loads((ROOT / "config" / "foxglove_layout.json").read_text())
    names = set(re.findall(r'"(/[a-z_/]+)', json.dumps(layout["configById"])))
    # Every panel sits in the mosaic.
    assert set(layout["configById"]) == set(re.findall(r'"([A-Za-z]+![a-z]+)"',
                                                       json.dumps(layout["layout"])))
    return {panel: {n for n in names if f'"{n}' in json.dumps(config)}
            for panel, config in layout["configById"].items()}


def _channels(bag) -> dict[str, int]:
    from mcap.reader import make_reader

    with open(bag, "rb") as handle:
        summary = make_reader(handle).get_summary()
    return {c.topic: summary.statistics.channel_message_counts[i]
            for i, c in summary.channels.items()}


def test_the_foxglove_layout_fills_every_panel_from_the_sample_bag():
    panels = _layout_topics()
    recorded = _channels(BAGS / "sample_run.mcap")
    for panel, named in panels.items():
        assert named, f"{panel} shows no topic"
        assert all(recorded.get(t, 0) > 0 for t in named), (panel, named - set(recorded))
    assert {topics.DIAGNOSTICS, topics.JOINT_HEALTH, topics.ASSESSMENT} <= set().union(
        *panels.values())


def test_replay_records_what_the_live_estimator_publishes(tmp_path):
    from robot_phm.io.bag import read_messages

    out = tmp_path / "replayed.mcap"
    inputs_only = tmp_path / "inputs.mcap"
    # A bag of the inputs alone, as `demo --record-inputs-only` writes it.
    from robot_phm.io.bag import McapRecorder
    from robot_phm.monitoring.replay import INPUTS

    writer = McapRecorder(inputs_only)
    for topic, typename, log_time, _, data in read_messages(BAGS / "sample_run.mcap", INPUTS,
                                                            raw=True):
        writer.write(topic, typename, data, log_time)
    writer.close()
    result = subprocess.run([str(Path(sys.executable).parent / "robot-phm"), "replay",
                             str(inputs_only), "--json", "--record", str(out)],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    record = json.loads(result.stdout)["assessments"][0]
    counts = _channels(out)
    for panel, named in _layout_topics().items():
        assert all(counts.get(t, 0) > 0 for t in named), (panel, named - set(counts))
    # The inputs are copied as recorded, byte for byte, at their log times.
    def raw(bag, wanted):
        return [(t, lt, data) for t, _, lt, _, data in read_messages(bag, wanted, raw=True)]
    assert raw(out, INPUTS) == raw(inputs_only, INPUTS)
    # Diagnostics once a second of the recording, STALE before the assessment, then its figures.
    diagnostics = [(lt, m) for _, _, lt, m in read_messages(out, {topics.DIAGNOSTICS})]
    span = (diagnostics[-1][0] - diagnostics[0][0]) * 1e-9
    assert len(diagnostics) == pytest.approx(span + 1, abs=2)
    first = {s.name: s for s in diagnostics[0][1].status}
    assert first["health_estimator: positional accuracy"].level == 3
    last = {s.name: s for s in diagnostics[-1][1].status}
    accuracy = last["health_estimator: positional accuracy"]
    assert accuracy.hardware_id == record["robot_id"] == "ur3-sim"
    values = {kv.key: kv.value for kv in accuracy.values}
    assert float(values["mean_error_m"]) == pytest.approx(
        record["accuracy"]["position_3d"]["mean"], rel=1e-5)
    assessed = [(lt, json.loads(m.data)) for _, _, lt, m in read_messages(
        out, {topics.ASSESSMENT})]
    assert [r["loop_id"] for _, r in assessed] == [record["loop_id"]]
    figures = [m for _, _, _, m in read_messages(out, {topics.JOINT_HEALTH})]
    labels = figures[0].layout.dim[0].label.split(";")
    assert labels[0] == "joint1.mean_m" and len(figures[0].data) == len(labels)
    # The same file cannot be both the bag replayed and the one written.
    again = subprocess.run([str(Path(sys.executable).parent / "robot-phm"), "replay", str(out),
                            "--record", str(out)], capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "the bag being replayed" in again.stderr
