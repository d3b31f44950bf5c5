import numpy as np
import pinocchio as pin
import pytest

from robot_phm.kinematics import (ROBOT_NAMES, forward, forward_tool, jacobian, joint_frames,
                                  load_robot)
from robot_phm.kinematics.urdf import FLANGE_LINK, robot_to_urdf


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_forward_and_jacobian_match_pinocchio_on_exported_urdf(name, rng):
    robot = load_robot(name)
    model = pin.buildModelFromXML(robot_to_urdf(robot))
    data = model.createData()
    frame = model.getFrameId(FLANGE_LINK)
    q = rng.uniform(robot.lower, robot.upper, (300, 6))
    ours = forward(robot, q)
    ours_j = jacobian(robot, q)
    for i, qi in enumerate(q):
        pin.framesForwardKinematics(model, data, qi)
        np.testing.assert_allclose(data.oMf[frame].homogeneous, ours[i], atol=1e-9)
        j = pin.computeFrameJacobian(model, data, qi, frame, pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(j, ours_j[i], atol=1e-9)


def test_forward_keeps_batch_shape_and_agrees_with_the_frame_chain(ur3, rng):
    q = rng.uniform(-6, 6, (4, 5, 6))
    poses = forward(ur3, q)
    assert poses.shape == (4, 5, 4, 4)
    np.testing.assert_allclose(poses, joint_frames(ur3, q)[..., -1, :, :], atol=1e-14)
    assert forward(ur3, q[0, 0]).shape == (4, 4)
    np.testing.assert_allclose(forward_tool(ur3, q), poses)


def test_jacobian_matches_finite_differences_of_forward(ur3, rng):
    q = rng.uniform(-3, 3, 6)
    eps = 1e-7
    j = jacobian(ur3, q)
    t0 = forward(ur3, q)
    for k in range(6):
        dq = np.zeros(6)
        dq[k] = eps
        t1 = forward(ur3, q + dq)
        np.testing.assert_allclose((t1[:3, 3] - t0[:3, 3]) / eps, j[:3, k], atol=1e-6)
        omega = (t1[:3, :3] - t0[:3, :3]) @ t0[:3, :3].T / eps
        np.testing.assert_allclose([omega[2, 1], omega[0, 2], omega[1, 0]], j[3:, k], atol=1e-6)


def test_home_pose_of_ur3_is_the_published_one(ur3):
    # All joints at zero: the arm lies stretched along -x of UR's base frame.
    t = forward(ur3, np.zeros(6))
    np.testing.assert_allclose(t[:3, 3], [-0.24365 - 0.21325, -0.11235 - 0.0819,
                                          0.1519 - 0.08535], atol=1e-12)


def test_load_robot_names_the_known_models_on_a_typo():
    with pytest.raises(ValueError, match="ur3, ur3e, ur5, ur10"):
        load_robot("ur4")


def test_prefix_and_limits(rng):
    robot = load_robot("UR5", prefix="left_")
    assert robot.joint_names[0] == "left_shoulder_pan_joint"
    limited = robot.with_limits(-np.pi, np.pi)
    assert not limited.within_limits(np.full(6, 4.0))
    with pytest.raises(ValueError, match="lower < upper"):
        robot.with_limits(1.0, -1.0)


def test_wrong_joint_shape_is_a_clear_error(ur3):
    with pytest.raises(ValueError, match=r"\(\.\.\., 6\)"):
        forward(ur3, np.zeros(5))
