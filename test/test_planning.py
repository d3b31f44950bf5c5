"""Fixed-loop design: cell files, checks, selection, loop files, and the default UR3 loop."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from robot_phm.io.config_file import ConfigError, load_yaml
from robot_phm.kinematics import forward
from robot_phm.planning import (PlanSettings, default_cell_path, load_cell, load_loop, plan_loop,
                                save_loop, settings_from_section)
from robot_phm.planning.cell import Box
from robot_phm.planning.collision import CollisionWorld
from robot_phm.planning.design import facing_rotations, nearest_representation, visible
from robot_phm.planning.loop_file import loop_to_dict
from robot_phm.planning.report import TARGETS
from robot_phm.planning.segments import Singularity, check_joint_move, check_linear, verify_loop

CONFIG = Path(__file__).resolve().parents[1] / "config"


@pytest.fixture(scope="module")
def cell():
    return load_cell(default_cell_path("ur3"))


@pytest.fixture(scope="module")
def world(cell):
    with CollisionWorld(cell) as w:
        yield w


@pytest.fixture(scope="module")
def planned(cell):
    return plan_loop(cell)


def test_default_loop_is_regenerated_exactly(planned):
    shipped = load_yaml(CONFIG / "ur3_loop.yaml").data
    assert loop_to_dict(planned.loop, CONFIG) == shipped


def test_default_loop_meets_the_method_targets(planned, cell):
    scores = planned.loop.scores
    assert scores["poses"] >= TARGETS["poses"]
    for joint in scores["joints"]:
        assert joint["span_deg"] >= TARGETS["span_deg"], joint
        assert joint["bins"] >= TARGETS["bins"], joint
    assert scores["observability"]["condition"] <= TARGETS["condition"]
    assert scores["run_time_s"] <= TARGETS["run_time_s"]
    # The planning time is a figure (robot-phm plan prints it), not asserted: under the
    # parallel suite it took 4x its idle time.
    q = planned.loop.joints
    assert np.all(cell.robot.within_limits(q, 1e-9))


def test_every_segment_of_the_shipped_loop_verifies(cell, world):
    loop = load_loop(CONFIG / "ur3_loop.yaml")
    assert loop.verified and loop.cell_path().resolve() == default_cell_path("ur3").resolve()
    settings = PlanSettings()
    problems, times = verify_loop(world, Singularity(), settings.motion(cell), loop.poses)
    assert problems == []
    assert np.allclose(times, [p.move_time for p in loop.poses], atol=2e-3)
    for pose in loop.poses:
        assert np.allclose(forward(cell.robot, pose.joints), pose.base_from_flange, atol=1e-6)


def test_the_shipped_poses_face_the_rig(cell):
    loop = load_loop(CONFIG / "ur3_loop.yaml")
    targets = forward(cell.robot, loop.joints) @ cell.target.flange_from_target
    assert visible(cell, targets).all()
    turned = targets.copy()
    turned[:, :3, :3] = targets[:, :3, :3] @ np.diag([1.0, -1.0, -1.0])   # face turned away
    assert not visible(cell, turned).any()


def test_facing_rotation_points_the_printed_face_at_the_rig(cell):
    p = np.array([[0.3, 0.1, 0.3]])
    rot = facing_rotations(cell, p, PlanSettings(orientations=((0, 0, 0),)))[0, 0]
    face_normal = rot @ cell.target.flange_from_target[:3, :3] @ np.array([0, 0, -1.0])
    to_rig = cell.camera_centres().mean(axis=0) - p[0]
    assert np.allclose(face_normal, to_rig / np.linalg.norm(to_rig))


def test_collision_world_sees_table_self_and_obstacles(cell):
    free = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])
    with CollisionWorld(cell) as w:
        assert w.collision(free) is None
        down = free.copy()
        down[1] = 0.9                           # upper arm pointing into the table
        assert "table" in w.collision(down) or "base" in w.collision(down)
    tcp = forward(cell.robot, free)[:3, 3]
    blocked = replace(cell, obstacles=(Box("fixture", tcp, np.array([0.05, 0.05, 0.05])),))
    with CollisionWorld(blocked) as w:
        assert "fixture" in w.collision(free)


def test_straight_line_through_the_wrist_singularity_is_refused(cell, world):
    q0 = np.array([0.3, -1.6, 1.4, -1.4, -0.6, 0.2])
    q1 = q0.copy()
    q1[4] = 0.6                                 # q5 crosses zero on the way
    path, why = check_linear(world, Singularity(), q0, forward(cell.robot, q1))
    assert path is None and ("singularity" in why or "continuous" in why)
    ok, reason = check_joint_move(world, q0, q1)
    assert ok is not None and reason is None


def test_nearest_representation_shortens_the_move(cell):
    q = np.array([3.0, -1.0, 1.0, -1.0, 1.0, -3.0])
    ref = np.array([-3.0, -1.0, 1.0, -1.0, 1.0, 3.0])
    out = nearest_representation(q, ref, cell.robot)
    turns = (out - q) / (2 * np.pi)
    assert np.allclose(turns, np.round(turns), atol=1e-12)
    assert np.max(np.abs(out - ref)) < np.pi
    assert np.allclose(np.cos(out), np.cos(q)) and np.allclose(np.sin(out), np.sin(q))


@pytest.mark.parametrize("text, message", [
    ("orientations: []\n", "orientations is empty"),
    ("shell_inner: 0.9\nshell_outer: 1.2\n", "beyond the ur3's reach"),
    ("shell_inner: 0.4\nshell_outer: 0.3\n", "shell_inner < shell_outer"),
    ("shel_inner: 0.2\n", "unknown plan setting(s) shel_inner"),
    ("grid_spacing: fine\n", "grid_spacing: expected a finite number"),
])
def test_bad_plan_settings_are_named(cell, tmp_path, text, message):
    path = tmp_path / "plan.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        plan_loop(cell, settings_from_section(load_yaml(path)))


def test_table_above_the_shoulder_is_refused(cell, tmp_path):
    with pytest.raises(ConfigError, match="must be below the shoulder axis"):
        replace(cell, table_height=0.2)
    text = (CONFIG / "ur3_cell.yaml").read_text().replace("height: 0.0 ", "height: 0.3 ")
    for name in ("stereo_rig.yaml", "charuco_target.yaml"):
        (tmp_path / name).write_text((CONFIG / name).read_text())
    (tmp_path / "cell.yaml").write_text(text)
    with pytest.raises(ConfigError, match=r"cell.yaml: table.height"):
        load_cell(tmp_path / "cell.yaml")


def test_loop_file_round_trip_and_errors(planned, tmp_path):
    path = save_loop(planned.loop, tmp_path / "loop.yaml")
    again = load_loop(path)
    assert len(again.poses) == len(planned.loop.poses)
    assert np.allclose(again.joints, planned.loop.joints, atol=1e-9)
    assert [p.motion for p in again.poses] == [p.motion for p in planned.loop.poses]
    text = path.read_text()
    bad = text.replace("motion: joint", "motion: jump", 1)
    (tmp_path / "bad.yaml").write_text(bad)
    with pytest.raises(ConfigError, match=r"poses\[\d+\].motion: 'jump' is not one of"):
        load_loop(tmp_path / "bad.yaml")
    first = planned.loop.poses[0].joints
    bad = text.replace(f"joints: [{first[0]:.9f}".rstrip("0"), "joints: [9.0", 1)
    (tmp_path / "far.yaml").write_text(bad)
    with pytest.raises(ConfigError, match=r"poses\[0\].joints: outside"):
        load_loop(tmp_path / "far.yaml")


def test_cli_show_scores_verifies_and_plots(tmp_path, capsys):
    from robot_phm.cli import main

    png = tmp_path / "loop.png"
    assert main(["plan", "--show", str(CONFIG / "ur3_loop.yaml"), "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "segments verified: all" in out and "condition" in out
    assert png.stat().st_size > 10_000
    assert main(["plan", "--robot", "ur5", "--out", str(tmp_path / "x.yaml")]) == 2
    assert "no default cell for ur5" in capsys.readouterr().err
