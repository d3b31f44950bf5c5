"""One loop of the simulated cell with the 7-joint arm, end to end: the planned loop
(config/kuka_iiwa14_loop.yaml), the bridge simulating the iiwa from its URDF in PyBullet with the
hidden errors of config/sim_truth_iiwa14.yaml, the executor, the simulated camera and the
estimator as processes, with the parameters `robot-phm demo --loop ... --sim-truth ...` gives
them (the demo's dashboards and recorder left out: on two cores with one kept busy they are what
the test could not afford); the root cause named is the joint the truth wore."""

import time

import numpy as np

from robot_phm.demos.cell import (DASHBOARDS, SimGraph, arm_overrides, loop_middle, sim_specs,
                                  truth_figures)
from robot_phm.io.config_file import config_path
from robot_phm.planning import load_cell, load_loop, save_loop
from robot_phm.storage.history import History
from robot_phm.storage.model_file import model_from_dict


def test_one_loop_of_the_7_joint_cell_names_the_worn_joint(tmp_path):
    loop = load_loop(config_path("kuka_iiwa14_loop.yaml"))
    loop.cell = str(loop.cell_path().resolve())
    loop_file = save_loop(loop, tmp_path / "loop.yaml")
    robot = load_cell(loop.cell).robot
    truth_file = config_path("sim_truth_iiwa14.yaml")
    specs, env = sim_specs(data=tmp_path, loop_file=loop_file, time_scale=2.0, start_time=0.0,
                           home=loop.poses[0].joints, min_poses=20,
                           overrides=arm_overrides(loop, robot, truth_file))
    specs = [s for s in specs if s.executable not in DASHBOARDS]
    with open(tmp_path / "nodes.log", "w") as log, SimGraph(specs, env, log) as sim:
        sim.wait_ready(listeners=2)
        sim.start_loop()
        # Until the assessment, an aborted loop, or 9 minutes (the loop takes ~80 s of wall
        # time on an idle machine, about twice that with a core busy).
        deadline = time.monotonic() + 540
        while (not sim.records and not any(e["event"] == "aborted" for e in sim.ended())
               and time.monotonic() < deadline):
            sim.spin_until(lambda: False, 1.0)
        assert sim.records, (sim.ended(), (tmp_path / "nodes.log").read_text()[-3000:])
        record = sim.records[-1]
    assert "error" not in record, record["error"]
    assert record["robot_id"] == "kuka_iiwa14-sim"
    assert record["poses"] == 30 and record["fit"]["status"] == "converged"
    assert len(record["root_cause"]) == 7
    history = History(tmp_path / "history.sqlite", create=False)
    try:
        _, model_doc = history.record(record["assessment_id"])
    finally:
        history.close()
    stored = model_from_dict(model_doc)
    assert stored.model.robot.n_joints == 7 and model_doc["robot"]["name"] == "kuka_iiwa14"
    truth = truth_figures(stored, loop_middle(record), truth_file, 0, loop.cell)
    # The truth wears joint 4 on top of small errors everywhere: named as the root cause.
    assert truth["root_cause_joint"] == 4
    assert record["root_cause"][0]["joint"] == 4, record["root_cause"][:2]
    mean = record["accuracy"]["position_3d"]["mean"]
    assert np.isclose(mean, truth["mean_m"], rtol=0.25), (mean, truth["mean_m"])
