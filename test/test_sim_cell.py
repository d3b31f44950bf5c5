"""The simulated cell's pure parts: trajectories, protective stops, hidden truth, and the loop
executor's state machine driven by hand."""

from dataclasses import replace

import numpy as np
import pytest

from robot_phm.io.config_file import ConfigError, config_path
from robot_phm.planning import load_cell, load_loop
from robot_phm.planning.executor import ExecutionLimits, LoopExecutor
from robot_phm.planning.segments import Motion, trapezoid_time
from robot_phm.sim.cell import SimCell
from robot_phm.sim.trajectory import JointMotion
from robot_phm.sim.truth import load_sim_truth

HOME = np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])


@pytest.fixture(scope="module")
def cell():
    return load_cell(config_path("ur3_cell.yaml"))


@pytest.fixture(scope="module")
def truth(cell):
    return load_sim_truth(config_path("sim_truth.yaml"), cell)


def test_joint_motion_respects_speed_and_acceleration(cell):
    speed, acc = cell.robot.max_speed, 3.0
    target = HOME + np.array([2.0, -0.5, 0.3, 1.0, 0.0, -3.0])
    motion = JointMotion(HOME, target[None], [0.1], speed, acc)
    assert motion.duration >= np.max(trapezoid_time(target - HOME, speed, np.full(6, acc))) - 1e-9
    t = np.linspace(0, motion.duration, 2001)
    q = np.array([motion.sample(x)[0] for x in t])
    qd = np.array([motion.sample(x)[1] for x in t])
    assert np.allclose(q[0], HOME) and np.allclose(q[-1], target)
    assert np.all(np.abs(qd) <= speed + 1e-9)
    assert np.all(np.abs(np.diff(qd, axis=0)) / np.diff(t)[:, None] <= acc * 1.01)
    slow = JointMotion(HOME, target[None], [30.0], speed, acc)
    assert slow.duration == pytest.approx(30.0)
    path = HOME + np.outer(np.linspace(0.1, 1.0, 10), [1.0, 0, 0, 0, 0, 0])
    dense = JointMotion(HOME, path, np.linspace(0.01, 0.1, 10), speed, acc)
    assert dense.duration >= 1.0 / speed[0] - 1e-9      # stretched to the speed limit


def test_collision_gives_a_protective_stop(cell, truth):
    sim = SimCell(cell, truth)
    try:
        into_table = HOME.copy()
        into_table[1] = 0.6
        assert sim.command(into_table[None], [0.0]) is None
        while sim.moving:
            sim.step()
        assert "table" in sim.protective_stop
        assert sim.q_cmd[1] < 0.6
        assert "protective stop" in sim.command(HOME[None], [0.0])
        sim.reset_protective_stop()
        assert sim.command(HOME[None], [0.0]) is None
        assert "outside the joint limits" in sim.command((HOME + [7, 0, 0, 0, 0, 0])[None], [0])
    finally:
        sim.close()


def test_hidden_truth_wears_and_the_encoders_are_noisy(cell, truth):
    robot = cell.robot
    early, late = truth.model(robot, 0.0), truth.model(robot, 3600.0)
    drift = late.joint_error_coefficients - early.joint_error_coefficients
    assert np.allclose(drift, truth.wear_per_1000h * 0.5 * 3600 / 1000)
    assert np.abs(drift[1]).max() > 0 and np.abs(drift[[0, 2, 3, 4, 5]]).max() == 0
    assert not np.allclose(truth.camera_from_base, cell.camera_from_base)
    sim = SimCell(cell, replace(truth, backlash=np.full(6, 1e-3)), seed=4)
    try:
        readings = np.array([sim.step().q for _ in range(400)])
        assert np.std(readings - HOME, axis=0) == pytest.approx(np.full(6, 2e-5), rel=0.2)
        sim.command((HOME + 0.01)[None], [0.0])
        while sim.moving:
            sim.step()
        assert np.allclose(sim.q_link, sim.q_cmd - 5e-4)    # the link lags by half the backlash
    finally:
        sim.close()


def test_the_demos_truth_ages_between_loops_not_during_them(tmp_path, cell):
    from robot_phm.assessment.accuracy import align_deviation
    from robot_phm.demos.cell import demo_truth
    from robot_phm.model import layout_from_data
    from robot_phm.monitoring.workflow import evaluation_joints

    loop = load_loop(config_path("ur3_loop_short.yaml"))
    sim = load_sim_truth(demo_truth(loop, tmp_path / "sim_truth.yaml", 20e-6), cell)
    q = evaluation_joints(sim.model(cell.robot).in_layout(layout_from_data(loop.joints, 2)))

    def change(a, b):               # mean TCP change over the volume, base and tool aligned
        moved = align_deviation(a.base_from_flange(q), b.base_from_flange(q))
        return float(np.linalg.norm(moved.position, axis=1).mean())

    # A run of the 30-pose loop takes about 250 s of simulated time.
    start, end = sim.model(cell.robot, 0.0), sim.model(cell.robot, 250.0)
    assert change(start, end) < 1e-6              # the cell's own wear during a loop
    assert change(end, sim.model(cell.robot, 250.0, loops_ended=1)) == pytest.approx(20e-6,
                                                                                     rel=0.05)


def test_a_demo_of_several_loops_keeps_an_earlier_history_aside(tmp_path):
    from robot_phm.demos.cell import keep_aside

    history = tmp_path / "history.sqlite"
    history.write_bytes(b"first")
    assert keep_aside(history) == tmp_path / "history.1.sqlite"
    history.write_bytes(b"second")
    (tmp_path / "history.sqlite-wal").write_bytes(b"wal")
    assert keep_aside(history) == tmp_path / "history.2.sqlite"
    assert (tmp_path / "history.1.sqlite").read_bytes() == b"first"
    assert (tmp_path / "history.2.sqlite-wal").read_bytes() == b"wal"
    assert not history.exists() and not (tmp_path / "history.sqlite-wal").exists()


def test_bad_truth_file_names_the_key(tmp_path, cell):
    text = config_path("sim_truth.yaml").read_text().replace("  joint2:\n", "  joint7:\n", 1)
    (tmp_path / "truth.yaml").write_text(text)
    with pytest.raises(ConfigError, match="'joint7' is not joint1..joint6"):
        load_sim_truth(tmp_path / "truth.yaml", cell)


class Driver:
    """Feed the executor a perfect robot: it jumps to each commanded pose and rests."""

    def __init__(self, executor):
        self.ex, self.t = executor, 0.0

    def run(self, actions, steps=2000, dt=0.05, fault=None):
        out = list(actions)
        for i in range(steps):
            for a in actions:
                if a.kind == "command":
                    self.q = a.points[-1]
            self.t += dt
            if fault and fault(self, i):
                pass
            self.ex.on_joints(self.t, self.q, np.zeros(6), self.t)
            actions = self.ex.tick(self.t, self.t)
            out += actions
            if self.ex.state in ("done", "aborted"):
                break
        return out


@pytest.fixture
def executor(cell):
    loop = load_loop(config_path("ur3_loop.yaml"))
    loop.poses = loop.poses[:3]
    ex = LoopExecutor(loop, cell.robot, Motion(cell.robot.max_speed * 0.5), ExecutionLimits())
    ex.on_joints(0.0, loop.poses[0].joints, np.zeros(6), 0.0)
    return ex


def test_executor_windows_and_completion(executor):
    driver = Driver(executor)
    driver.q = executor.loop.poses[0].joints
    actions = driver.run(executor.start(0.0, "L1"))
    windows = [a.info for a in actions if a.kind == "window"]
    assert [w["pose_index"] for w in windows] == [0, 1, 2]
    assert all(w["end"] - w["start"] >= 2.0 - 1e-9 for w in windows)
    assert actions[-1].info["event"] == "complete" and executor.state == "done"


def test_a_compensated_loop_commands_and_reports_its_commands(executor):
    loop = executor.loop
    commands = loop.joints + 1e-4 * np.arange(1, 7)           # what a model asked for
    driver = Driver(executor)
    driver.q = loop.poses[0].joints
    actions = driver.run(executor.start(0.0, "L1", commands=commands,
                                        compensation={"applied": True, "model": "m1"}))
    started = actions[0].info
    assert started["event"] == "started" and started["compensation"]["model"] == "m1"
    sent = [a.points[-1] for a in actions if a.kind == "command"]
    np.testing.assert_array_equal(np.array(sent), commands)
    windows = [a.info for a in actions if a.kind == "window"]
    np.testing.assert_array_equal([w["joints"] for w in windows], commands)
    np.testing.assert_array_equal([w["nominal_joints"] for w in windows], loop.joints)
    assert actions[-1].info["event"] == "complete"
    with pytest.raises(ValueError, match="compensated commands must be finite"):
        executor.start(0.0, "L2", commands=commands[:2])


def _waiting_for_frames(cell, poses: int):
    """An executor on the first poses of the default loop, waiting for 6 frames per window."""
    loop = load_loop(config_path("ur3_loop.yaml"))
    loop.poses = loop.poses[:poses]
    ex = LoopExecutor(loop, cell.robot, Motion(cell.robot.max_speed * 0.5),
                      ExecutionLimits(min_frames=6, max_dwell_factor=3.0))
    ex.on_joints(0.0, loop.poses[0].joints, np.zeros(6), 0.0)
    driver = Driver(ex)
    driver.q = loop.poses[0].joints
    return ex, driver, loop


def test_executor_dwells_longer_until_the_camera_delivers_frames(cell):
    ex, driver, _ = _waiting_for_frames(cell, 3)

    def camera(d, i):
        """A slow camera: one frame a second at poses 0 and 1, none at all at pose 2."""
        if ex.index < 2 and i % 20 == 0:
            ex.on_frame(d.t - 0.2)
    actions = driver.run(ex.start(0.0, "L1"), fault=camera)
    windows = [a.info for a in actions if a.kind == "window"]
    lengths = [w["end"] - w["start"] for w in windows]
    assert [w["frames"] for w in windows[:2]] == [6, 6]
    assert 5.0 < lengths[0] < 6.0 and 5.0 < lengths[1] < 6.0      # waited for the sixth frame
    assert windows[2]["frames"] == 0 and abs(lengths[2] - 6.0) < 0.06    # gave up at 3 x dwell
    assert ex.state == "done"


def test_a_lagging_camera_is_waited_for_as_long_as_its_frames_come(cell):
    ex, driver, loop = _waiting_for_frames(cell, 2)
    dwell = loop.poses[0].dwell

    def camera(d, i):
        """A camera on a busy machine: one frame every 1.5 s, all the time."""
        if i % 30 == 0:
            ex.on_frame(d.t - 0.1)

    actions = driver.run(ex.start(0.0, "L1"), fault=camera)
    windows = [a.info for a in actions if a.kind == "window"]
    assert [w["frames"] for w in windows] == [6, 6]          # no window closed short
    assert all(w["end"] - w["start"] > 3.0 * dwell for w in windows)    # past the silent cap
    assert ex.state == "done"


def test_executor_aborts_on_protective_stop_and_refuses_bad_loops(executor, cell):
    driver = Driver(executor)
    driver.q = executor.loop.poses[0].joints

    def stop_at_second_pose(d, i):
        if d.ex.index == 1:
            d.ex.on_robot_state({"connected": True, "protective_stop": True,
                                 "protective_stop_reason": "elbow hits the table"})

    actions = driver.run(executor.start(0.0, "L2"), fault=stop_at_second_pose)
    assert actions[-2].kind == "stop"
    assert "protective stop (elbow hits the table) at pose 1" in actions[-1].info["reason"]
    assert actions[-1].info["resume_from"] == 1
    with pytest.raises(ValueError, match="robot not ready: protective stop"):
        executor.start(driver.t, "L3", 1)
    unverified = load_loop(config_path("ur3_loop.yaml"))
    unverified.verified = False
    with pytest.raises(ValueError, match="not verified"):
        LoopExecutor(unverified, cell.robot, Motion(cell.robot.max_speed))
    narrow = cell.robot.with_limits(cell.robot.lower / 4, cell.robot.upper / 4)
    with pytest.raises(ValueError, match="outside the ur3's joint limits"):
        LoopExecutor(load_loop(config_path("ur3_loop.yaml")), narrow, Motion(narrow.max_speed))


def test_executor_times_out_when_the_robot_does_not_move(executor):
    actions = executor.start(0.0, "L4")
    t = 0.0
    while executor.state == "moving" and t < 200:
        t += 0.1
        executor.on_joints(t, executor.loop.poses[0].joints + 0.1, np.zeros(6), t)
        actions = executor.tick(t, t)
    assert executor.state == "aborted" and "not reached in" in executor.last_error


def test_executor_resends_a_command_the_robot_did_not_start(executor):
    first = executor.start(0.0, "L5")
    q0 = executor.loop.poses[0].joints + 0.05      # not at the pose, and at rest
    executor.on_joints(0.5, q0, np.zeros(6), 0.5)
    assert executor.tick(0.5, 0.5) == []
    executor.on_joints(1.2, q0, np.zeros(6), 1.2)
    again = executor.tick(1.2, 1.2)
    assert len(again) == 1 and again[0].kind == "command"
    assert np.allclose(again[0].points, first[-1].points)
    executor.on_joints(1.3, q0 + 0.01, np.full(6, 0.1), 1.3)   # it moves now: no more resends
    executor.tick(1.3, 1.3)
    executor.on_joints(3.0, q0 + 0.02, np.zeros(6), 3.0)
    assert executor.tick(3.0, 3.0) == []


def test_true_pose_belongs_to_its_sample_while_moving(cell, truth):
    """A batch of samples simulated at once: each true pose is the one at its own stamp."""
    import time

    from robot_phm.sim.backend import SimBackend

    sim, reference = SimCell(cell, truth), SimCell(cell, truth)
    backend = SimBackend(sim, time_scale=20.0, truth_every=5)
    try:
        target = HOME + np.array([0.8, 0.3, -0.4, 0.5, 0.6, -0.7])
        assert sim.command(target[None], [0.0]) is None
        assert reference.command(target[None], [0.0]) is None
        time.sleep(0.25)                                  # ~ 600 samples fall due at once
        samples = backend.poll()
        assert len(samples) == SimBackend.max_steps_per_poll
        with_truth = [s for s in samples if s.true_camera_from_target is not None]
        assert len(with_truth) == len(samples) // 5
        for sample in samples:
            reference.step()
            if sample.true_camera_from_target is not None:
                assert np.allclose(sample.true_camera_from_target,
                                   reference.true_camera_from_target(), atol=1e-12)
        moved = [np.linalg.norm(a.true_camera_from_target[:3, 3] - b.true_camera_from_target[:3, 3])
                 for a, b in zip(with_truth, with_truth[1:])]
        assert min(moved) > 0                             # no pose repeats its predecessor
    finally:
        sim.close()
        reference.close()


def test_executor_counts_late_frames_and_completes_when_the_camera_passed(cell):
    """A camera 0.3 s behind: frames of a window's span that arrive after it closed still count,
    and the loop completes, with the final counts, once the camera has passed the last end."""
    loop = load_loop(config_path("ur3_loop.yaml"))
    loop.poses = loop.poses[:3]
    ex = LoopExecutor(loop, cell.robot, Motion(cell.robot.max_speed * 0.5), ExecutionLimits())
    ex.on_joints(0.0, loop.poses[0].joints, np.zeros(6), 0.0)
    driver = Driver(ex)
    driver.q = loop.poses[0].joints
    stamps = []

    def camera(d, i):
        if i % 4 == 0 and d.t > 0.5:          # 5 Hz, each frame heard 0.3 s after its stamp
            stamps.append(d.t - 0.3)
            ex.on_frame(d.t - 0.3)
    actions = driver.run(ex.start(0.0, "L1"), fault=camera)
    windows = [a.info for a in actions if a.kind == "window"]
    complete = actions[-1].info
    assert complete["event"] == "complete" and ex.state == "done"
    for w in windows:
        inside = sum(w["start"] <= t <= w["end"] for t in stamps)
        assert complete["window_frames"][str(w["pose_index"])] == inside
        assert w["frames"] < inside                       # the close itself saw fewer
    assert max(stamps) > windows[-1]["end"]                # it waited for the camera


def test_a_frame_stamped_at_the_window_start_counts(executor):
    """Clocks tick in steps: a frame stamped at the very tick the window opens, heard just
    before it, is the window's (the estimator's window includes its start)."""
    driver = Driver(executor)
    driver.q = executor.loop.poses[0].joints
    heard = []

    def camera(d, i):
        if executor.state == "settling" and d.t - executor._since >= 0.3 - 1e-9 and not heard:
            executor.on_frame(d.t)              # stamped at this tick, when dwelling begins
            heard.append(d.t)
    actions = driver.run(executor.start(0.0, "L1"), fault=camera)
    first = next(a.info for a in actions if a.kind == "window")
    assert first["start"] == pytest.approx(heard[0]) and first["frames"] == 1


def test_a_dead_bridges_queued_samples_do_not_move_the_arm(executor):
    q0 = executor.loop.poses[0].joints
    executor.on_joints(10.0, q0, np.zeros(6), 10.0)
    executor.on_joints(9.8, q0 + 0.01, np.full(6, 0.2), 10.1)    # late, from the dead bridge
    assert executor.sample_time == 10.0 and not executor.qd.any()
    executor.on_joints(0.5, q0, np.zeros(6), 10.2)                # a bridge whose clock restarted
    assert executor.sample_time == 0.5


def test_the_executor_runs_its_check_loop_and_refuses_what_does_not_fit(cell):
    from dataclasses import replace

    full = load_loop(config_path("ur3_loop.yaml"))
    full.poses = full.poses[:4]
    check = replace(full, poses=full.poses[1:3], settings={"kind": "check"})
    ex = LoopExecutor(full, cell.robot, Motion(cell.robot.max_speed * 0.5), ExecutionLimits(),
                      check_loop=check)
    ex.on_joints(0.0, full.poses[0].joints, np.zeros(6), 0.0)
    driver = Driver(ex)
    driver.q = full.poses[0].joints
    actions = driver.run(ex.start(0.0, "C1", kind="check"))
    started = actions[0].info
    assert started["loop_kind"] == "check" and started["poses"] == 2
    windows = [a.info for a in actions if a.kind == "window"]
    assert [w["pose_name"] for w in windows] == [p.name for p in check.poses]
    assert ex.state == "done" and ex.kind == "check"
    with pytest.raises(ValueError, match="the last run was the check loop"):
        ex.start(driver.t, "F1", 2)                  # a full loop is not resumed mid-way here
    actions = driver.run(ex.start(driver.t, "F1"))
    assert actions[0].info["loop_kind"] == "full" and actions[0].info["poses"] == 4
    alone = LoopExecutor(full, cell.robot, Motion(cell.robot.max_speed * 0.5))
    alone.on_joints(0.0, full.poses[0].joints, np.zeros(6), 0.0)
    with pytest.raises(ValueError, match="no check loop to run"):
        alone.start(0.0, "C2", kind="check")
    with pytest.raises(ValueError, match="not a check loop"):
        LoopExecutor(full, cell.robot, Motion(cell.robot.max_speed), check_loop=full)
