"""Any serial arm from its URDF: the chain, its kinematics against pinocchio's, the numerical
inverse and its redundancy rule, the gauge found for it, model.json's chain, the CSV columns,
the planner and the clear errors for URDFs that cannot be an arm."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from robot_phm.estimation import estimate
from robot_phm.io.csv_io import CsvError, measurements_to_csv, read_measurement_csv
from robot_phm.io.messages import joint_order
from robot_phm.kinematics import (forward, inverse, inverse_many, inverse_numeric, jacobian,
                                  load_robot, wrap_to_pi)
from robot_phm.kinematics.from_urdf import URDFError, robot_from_urdf
from robot_phm.kinematics.urdf import robot_to_urdf
from robot_phm.model import layout_from_data
from robot_phm.sim.synthetic import make_measurements, realistic_truth, spread_joints
from robot_phm.storage.model_file import (StoredModel, load_model, model_of_robot, save_model)


ROBOTS = Path(__file__).resolve().parents[1] / "config" / "robots"


def _joints(robot, n, seed=0, fraction=0.9):
    return fraction * np.random.default_rng(seed).uniform(robot.lower, robot.upper,
                                                          (n, robot.n_joints))


def test_ur3_through_its_urdf_is_the_table_to_1e_12_in_kinematics_and_fits(ur3):
    urdf = robot_from_urdf(robot_to_urdf(ur3), tip_link="tool0")
    assert urdf.joint_names == ur3.joint_names and urdf.n_joints == 6
    q = np.random.default_rng(1).uniform(-np.pi, np.pi, (200, 6))
    assert np.abs(forward(urdf, q) - forward(ur3, q)).max() < 1e-12
    assert np.abs(jacobian(urdf, q) - jacobian(ur3, q)).max() < 1e-12
    q_fit = spread_joints(ur3, 60, seed=2)
    layout = layout_from_data(q_fit, 2)
    truth = realistic_truth(ur3, layout, seed=3)
    meas = make_measurements(truth, q_fit, sigma_joint=2e-5, sigma_position=2e-5,
                             sigma_rotation=5e-5, seed=4).measurements
    table_fit = estimate(meas, robot=ur3, layout=layout)
    urdf_fit = estimate(meas, robot=urdf, layout=layout)
    assert table_fit.success and urdf_fit.success
    np.testing.assert_array_equal(table_fit.free, urdf_fit.free)
    assert np.abs(table_fit.model.joint_error_coefficients
                  - urdf_fit.model.joint_error_coefficients).max() < 1e-12
    assert np.abs(table_fit.model.camera_from_base - urdf_fit.model.camera_from_base).max() < 1e-12


@pytest.mark.parametrize("name", ["kuka_iiwa14.urdf", "kuka_kr6_r900.urdf"])
def test_forward_kinematics_and_jacobian_are_pinocchios_at_the_tip(name):
    robot = load_robot(name)
    model = pin.buildModelFromXML(robot.urdf)
    data = model.createData()
    tip = model.getFrameId(robot.tip_link)
    q = _joints(robot, 40, seed=5, fraction=1.0)
    ours, jac = forward(robot, q), jacobian(robot, q)
    for i, qi in enumerate(q):
        pin.framesForwardKinematics(model, data, qi)
        assert np.abs(data.oMf[tip].homogeneous - ours[i]).max() < 1e-12
        theirs = pin.computeFrameJacobian(model, data, qi, tip, pin.LOCAL_WORLD_ALIGNED)
        assert np.abs(theirs - jac[i]).max() < 1e-12


def test_the_shipped_arms_are_what_their_files_say(iiwa, kr6):
    assert iiwa.n_joints == 7 and not iiwa.is_ur and iiwa.tip_link == "iiwa_link_ee"
    # KUKA's published lengths: 0.360 / 0.420 / 0.400 / 0.126 m between the axes, arm upright.
    zero = forward(iiwa, np.zeros(7))
    np.testing.assert_allclose(zero[:3, 3], [0, 0, 0.36 + 0.42 + 0.40 + 0.126], atol=1e-12)
    assert kr6.n_joints == 6 and kr6.joint_names[0] == "joint_a1"
    np.testing.assert_allclose(forward(kr6, np.zeros(6))[:3, 3],
                               [0.025 + 0.455 + 0.420 + 0.080, 0, 0.400 + 0.035], atol=1e-12)
    np.testing.assert_allclose(np.degrees(kr6.lower[1:3]), [-190, -120], atol=1e-3)


@pytest.mark.parametrize("name", ["kuka_iiwa14.urdf", "kuka_kr6_r900.urdf"])
def test_the_numerical_inverse_reaches_every_pose_to_the_same_tolerance(name):
    robot = load_robot(name)
    q = _joints(robot, 30, seed=6)
    poses = forward(robot, q)
    joints, valid = inverse_many(robot, poses)
    assert valid.any(axis=1).all()                     # every pose of a reachable q is reached
    reached = forward(robot, np.nan_to_num(joints))
    assert np.abs(reached - poses[:, None])[valid].max() < 1e-9
    assert robot.within_limits(joints[valid], 1e-8).all()
    one = inverse(robot, poses[0])
    assert len(one) >= 1 and np.abs(forward(robot, one.joints) - poses[0]).max() < 1e-9


def test_a_redundant_arms_solution_follows_the_stated_rule(iiwa):
    # Of each root's self-motion: the configuration nearest the reference posture (projected
    # gradient of |q - reference|^2 zero), and the same answer each time.
    q = _joints(iiwa, 10, seed=7, fraction=0.6)
    poses = forward(iiwa, q)
    reference = np.radians([10, 20, -10, -60, 5, 30, 0])
    joints, valid = inverse_numeric(iiwa, poses, reference=reference)
    again, _ = inverse_numeric(iiwa, poses, reference=reference)
    np.testing.assert_array_equal(np.nan_to_num(joints), np.nan_to_num(again))
    roots = joints[valid]
    jac = jacobian(iiwa, roots)
    pull = wrap_to_pi(reference - roots)[..., None]
    null = pull - np.linalg.pinv(jac) @ (jac @ pull)
    inside = iiwa.within_limits(roots, -1e-3)           # a root on a limit stops there
    assert np.abs(null[inside]).max() < 1e-5
    assert valid[:, 0].all()                           # the reference's own root: always found


def test_a_model_json_keeps_its_chain_and_is_refused_for_another(tmp_path, iiwa, kr6):
    q = _joints(iiwa, 80, seed=8)
    layout = layout_from_data(q, 1)
    truth = realistic_truth(iiwa, layout, seed=3)
    stored = StoredModel(truth, "pose", np.eye(layout.n_parameters) * 1e-12)
    path = save_model(tmp_path / "model.json", stored)
    doc = json.loads(path.read_text())
    assert doc["robot"]["chain"]["digest"] == iiwa.chain_digest
    assert len(doc["robot"]["chain"]["origins"]) == 8 and "dh" not in doc["robot"]
    back = load_model(path)
    assert back.model.robot.chain_digest == iiwa.chain_digest
    q_test = _joints(iiwa, 20, seed=9)
    assert np.abs(back.model.camera_from_target(q_test)
                  - truth.camera_from_target(q_test)).max() < 1e-12
    with pytest.raises(ValueError, match="this arm is a kuka_kr6_r900"):
        model_of_robot(path.read_text(), kr6, "/phm/model")
    # The same name on another chain (an edited URDF: joint 4 moved by 1 mm) is refused too.
    edited = robot_from_urdf(iiwa.urdf.replace('xyz="0 0 0.2155"', 'xyz="0 0 0.2165"', 1))
    with pytest.raises(ValueError, match="another kuka_iiwa14 chain"):
        model_of_robot(path.read_text(), edited, "/phm/model")
    # A model fitted on a URDF stays readable after the file changed, as the chain it was fitted
    # on, and is refused for the new one.
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(iiwa.urdf)
    arm = load_robot(str(urdf))
    on_file = save_model(tmp_path / "on_file.json", StoredModel(
        truth.__class__(arm, layout, truth.joint_error_coefficients), "pose",
        np.eye(layout.n_parameters) * 1e-12))
    urdf.write_text(iiwa.urdf.replace('xyz="0 0 0.2155"', 'xyz="0 0 0.2165"', 1))
    kept = load_model(on_file).model.robot
    assert kept.chain_digest == arm.chain_digest != load_robot(str(urdf)).chain_digest
    with pytest.raises(ValueError, match="another kuka_iiwa14 chain"):
        model_of_robot(on_file.read_text(), load_robot(str(urdf)), "/phm/model")
    doc["robot"]["chain"]["origins"][3][2][3] += 1e-3        # a stored chain edited by hand
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="digest"):
        load_model(bad)


def test_the_exported_urdf_of_a_7_joint_model_is_its_constant_part(tmp_path, iiwa):
    from robot_phm.assessment.export import model_urdf

    q = _joints(iiwa, 80, seed=11)
    truth = realistic_truth(iiwa, layout_from_data(q, 2), seed=4)
    exported = robot_from_urdf(model_urdf(truth))
    constant = truth.joint_error_coefficients.copy()
    constant[..., 1:] = 0.0
    q_test = _joints(iiwa, 30, seed=12)
    assert np.abs(forward(exported, q_test)
                  - truth.with_coefficients(constant).base_from_flange(q_test)).max() < 1e-12
    assert np.abs(forward(exported, q_test) - truth.base_from_flange(q_test)).max() > 1e-5


def test_measurement_csvs_take_one_column_per_joint(tmp_path, iiwa, ur3):
    q = _joints(iiwa, 5, seed=10)
    points = np.random.default_rng(0).normal(size=(5, 3))
    path = measurements_to_csv(tmp_path / "m.csv", np.arange(5.0), q, points)
    assert path.read_text().splitlines()[0] == "stamp,q1,q2,q3,q4,q5,q6,q7,x,y,z"
    _, joints, _ = read_measurement_csv(path, robot=iiwa)
    np.testing.assert_array_equal(joints, q)
    with pytest.raises(CsvError, match="column q7: the ur3 has 6 joints"):
        read_measurement_csv(path, robot=ur3)
    six = measurements_to_csv(tmp_path / "six.csv", np.arange(5.0), q[:, :6], points)
    with pytest.raises(CsvError, match="missing column q7: the kuka_iiwa14 has 7 joints"):
        read_measurement_csv(six, robot=iiwa)


def test_the_planned_7_joint_loop_verifies_in_its_cell():
    from robot_phm.io.config_file import config_path
    from robot_phm.planning import load_cell, load_loop
    from robot_phm.planning.collision import CollisionWorld
    from robot_phm.planning.design import PlanSettings
    from robot_phm.planning.segments import Singularity, verify_loop

    loop = load_loop(config_path("kuka_iiwa14_loop.yaml"))
    cell = load_cell(loop.cell_path())
    assert cell.robot.n_joints == 7 and loop.joints.shape == (30, 7)
    with CollisionWorld(cell) as world:
        problems, _ = verify_loop(world, Singularity(), PlanSettings().motion(cell), loop.poses)
        assert problems == []
        # The arm's own URDF is in the world: a configuration folded onto itself is caught.
        folded = np.radians([0, 100, 0, -119, 0, 119, 0])
        assert world.collision(folded) is not None


BAD = {
    "not XML": ("<robot name='x'><link name='a'>", "not valid XML"),
    "prismatic": ("""<robot name="slide"><link name="a"/><link name="b"/><link name="c"/>
        <joint name="rail" type="prismatic"><parent link="a"/><child link="b"/>
        <axis xyz="1 0 0"/><limit lower="0" upper="1" effort="1" velocity="1"/></joint>
        <joint name="turn" type="revolute"><parent link="b"/><child link="c"/>
        <limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>""",
                  "joint 'rail' between 'a' and 'c' is prismatic"),
    "fixed only": ("""<robot name="stiff"><link name="a"/><link name="b"/>
        <joint name="weld" type="fixed"><parent link="a"/><child link="b"/></joint></robot>""",
                   "only fixed joints"),
    "no speed": ("""<robot name="slow"><link name="a"/><link name="b"/>
        <joint name="j" type="revolute"><parent link="a"/><child link="b"/>
        <limit lower="-1" upper="1" effort="1" velocity="0"/></joint></robot>""",
                 "no velocity limit"),
    "two leaves": ("""<robot name="fork"><link name="a"/><link name="b"/><link name="c"/>
        <joint name="j1" type="revolute"><parent link="a"/><child link="b"/>
        <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
        <joint name="j2" type="revolute"><parent link="a"/><child link="c"/>
        <limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>""",
                   r"2 leaf links \(b, c\); name the tip"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_urdfs_that_cannot_be_an_arm_are_refused_with_a_reason(tmp_path, case):
    text, message = BAD[case]
    path = tmp_path / f"{case.replace(' ', '_')}.urdf"
    path.write_text(text)
    with pytest.raises(URDFError, match=message) as info:
        load_robot(str(path))
    assert str(path) in str(info.value)


def test_bad_robot_specs_name_what_is_wrong(tmp_path, iiwa):
    with pytest.raises(URDFError, match="tip link 'gripper' is not a link of this URDF"):
        load_robot("kuka_iiwa14.urdf:gripper")
    with pytest.raises(URDFError, match="does not hang below base link"):
        load_robot("kuka_iiwa14.urdf:iiwa_link_3:iiwa_link_1")
    with pytest.raises(URDFError, match="no such file"):
        load_robot(str(tmp_path / "missing.urdf"))
    with pytest.raises(ValueError, match="or a URDF file"):
        load_robot("ur7")
    part = load_robot("kuka_iiwa14.urdf:iiwa_link_0:iiwa_link_4")       # a sub-chain is an arm
    assert part.n_joints == 4


def test_the_launch_check_knows_the_robot_parameter():
    from robot_phm.launch.check import check_parameters, declared_parameters
    from robot_phm.launch.graph import NodeSpec

    for node in ("joint_state_bridge", "health_estimator", "compensator"):
        assert declared_parameters(node)["robot"] is str
    errors, unknown = check_parameters([NodeSpec("estimator", "health_estimator",
                                                 {"robot": "kuka_iiwa14.urdf"})])
    assert errors == [] and unknown == []


def test_joint_states_of_another_arm_are_named(iiwa, ur3):
    with pytest.raises(ValueError, match="joints missing: iiwa_joint_1"):
        joint_order(list(ur3.joint_names), iiwa.joint_names)
    order = joint_order(list(reversed(iiwa.joint_names)), iiwa.joint_names)
    np.testing.assert_array_equal(order, np.arange(7)[::-1])


def test_a_recording_of_another_chain_is_not_assessed_with_this_one(iiwa):
    from robot_phm.monitoring.monitor import HealthMonitor

    edited = robot_from_urdf(iiwa.urdf.replace('xyz="0 0 0.2155"', 'xyz="0 0 0.2165"', 1))
    monitor = HealthMonitor(edited)
    monitor.on_loop_status({"event": "started", "loop_id": "L1", "stamp": 1.0,
                            "robot": "kuka_iiwa14", "robot_chain": iiwa.chain_digest})
    assert "L1" not in monitor.loops
    assert any("another kuka_iiwa14 chain" in reason for reason in monitor.counts)


def test_the_figures_do_not_depend_on_where_the_urdf_puts_the_base(tmp_path, kr6):
    """The same arm read from a URDF whose base link sits offset and tilted from joint 1 (a
    `world` link with a mounting transform): the same errors give the same accuracy figures,
    root cause and compensation figures (the alignment turned about the base z axis, which is
    joint 1's only when the base sits on it)."""
    from robot_phm.assessment.compensation import compensation_errors
    from robot_phm.assessment.health import root_cause, volume_figures
    from robot_phm.model import layout_from_data
    from robot_phm.sim.synthetic import realistic_truth
    from robot_phm.storage.model_file import StoredModel

    text = (ROBOTS / "kuka_kr6_r900.urdf").read_text()
    mount = ('<link name="world"/><joint name="mount" type="fixed"><parent link="world"/>'
             '<child link="base_link"/><origin xyz="0.3 -0.2 0.1" rpy="0.2 -0.15 0.7"/>'
             '</joint>')
    (tmp_path / "mounted.urdf").write_text(text.replace('<link name="base_link">',
                                                        mount + '<link name="base_link">', 1))
    mounted = load_robot(f"{tmp_path / 'mounted.urdf'}:world:tool0")
    assert np.abs(mounted.origins[0] - kr6.origins[0]).max() > 0.1
    rng = np.random.default_rng(5)
    mid, half = 0.5 * (kr6.lower + kr6.upper), 0.25 * (kr6.upper - kr6.lower)
    q = mid + rng.uniform(-1, 1, (60, 6)) * half
    model = realistic_truth(kr6, layout_from_data(q, 2), seed=6)
    other = replace(model, robot=mounted)
    figures = [volume_figures(m, q)[0]["position_3d"] for m in (model, other)]
    for stat in ("mean", "std", "max"):
        assert figures[1][stat] == pytest.approx(figures[0][stat], rel=1e-6), stat
    causes = [[(r["joint"], round(r["mean_m"], 9)) for r in root_cause(m, q)]
              for m in (model, other)]
    assert causes[0] == causes[1]
    n = model.layout.n_parameters
    errors = [compensation_errors(StoredModel(m, "pose", np.eye(n) * 1e-12), q[:20], samples=5)
              for m in (model, other)]
    for key in ("before", "constant", "full"):
        np.testing.assert_allclose(errors[1][key], errors[0][key], rtol=1e-5, atol=1e-9)
