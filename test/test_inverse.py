import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from robot_phm.kinematics import forward, inverse, inverse_many, load_robot, wrap_to_pi
from robot_phm.kinematics.inverse import LIMIT_SLACK, WRIST_SINGULAR

ROBOTS = {name: load_robot(name) for name in ("ur3", "ur3e", "ur5", "ur10")}
angle = st.floats(min_value=-2 * np.pi, max_value=2 * np.pi, allow_nan=False)
joints = st.lists(angle, min_size=6, max_size=6).map(np.array)


def _reaches(robot, solutions, pose, tol=1e-9):
    reached = forward(robot, solutions)
    return np.abs(reached - pose).max(initial=0.0) <= tol


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow],
          derandomize=True)
@given(q=joints, name=st.sampled_from(sorted(ROBOTS)))
@example(q=np.array([1.0, 1.0, 0.0, 0.0, 1.53257234520819e-10, 0.0]), name="ur3")
def test_round_trip_every_solution_reaches_and_the_source_is_found(q, name):
    robot = ROBOTS[name]
    pose = forward(robot, q)
    sol = inverse(robot, pose, q6_reference=q[5])
    assert len(sol) > 0
    assert _reaches(robot, sol.joints, pose)
    assert robot.within_limits(sol.joints, tolerance=LIMIT_SLACK).all()
    # Every +-2 pi representation within the limits is listed, so the source appears as it is.
    # Near an elbow or shoulder singularity the joints are fixed by the pose only to about
    # sqrt(eps) (the pose moves with them to second order): 1e-10 m of rounding in the wrist
    # centre is 4e-5 rad of elbow angle; at a wrist singularity q4 - q6 is fixed to eps / sin q5.
    # So the match is looser there.
    p5 = pose[:3, 3] - robot.d[5] * pose[:3, 2]
    shoulder_gap = np.hypot(p5[0], p5[1]) - robot.d[3]
    margins = np.array([abs(np.sin(q[2])), abs(np.sin(q[4])), shoulder_gap])
    near = np.count_nonzero(margins < 1e-3)
    # Two singularities at once (a straight elbow with an aligned wrist) compound the loss:
    # hypothesis found q = (1, 1, 0, 0, 1.5e-10, 0) matched to 1.6e-3 rad while reaching the pose.
    tolerance = {0: 1e-8, 1: 1e-3}.get(near, 1e-2)
    assert np.abs(sol.joints - q).max(axis=1).min() < tolerance


def test_generic_pose_has_eight_branches_and_all_representations(rng):
    robot = ROBOTS["ur3"]
    q = np.array([0.4, -1.2, 1.1, -0.7, 1.3, 0.2])
    sol = inverse(robot, forward(robot, q))
    assert sorted(set(sol.branch.tolist())) == list(range(8))
    # With +-2 pi limits each nonzero angle has exactly two representations.
    assert len(sol) == 8 * 2 ** 6
    assert set(np.unique(sol.shoulder)) == {-1.0, 1.0}


def test_wrist_singularity_keeps_the_reference_q6_and_still_reaches():
    robot = ROBOTS["ur3"]
    q = np.array([0.3, -1.0, 1.2, 0.4, 0.0, 0.9])
    pose = forward(robot, q)
    for ref in (0.0, 0.9, -2.0):
        sol = inverse(robot, pose, q6_reference=ref)
        assert len(sol) > 0
        assert _reaches(robot, sol.joints, pose)
        on_rule = np.isclose(np.abs(np.sin(sol.joints[:, 4])), 0.0, atol=WRIST_SINGULAR)
        assert np.allclose(wrap_to_pi(sol.joints[on_rule, 5] - ref), 0.0)
    assert np.abs(inverse(robot, pose, q6_reference=0.9).joints - q).max(axis=1).min() < 1e-9


def test_straight_elbow_returns_one_elbow_root():
    robot = ROBOTS["ur3"]
    q = np.array([0.3, -1.0, 0.0, 0.4, 1.0, 0.9])
    pose = forward(robot, q)
    joints, valid = inverse_many(robot, pose[None])
    sol = inverse(robot, pose)
    assert _reaches(robot, sol.joints, pose, tol=1e-8)
    # Branches that differ only in the elbow sign coincide and are listed once.
    assert len(np.unique(sol.branch)) < valid.sum()
    assert np.abs(sol.joints - q).max(axis=1).min() < 1e-6


def test_shoulder_singularity_wrist_centre_on_the_d4_cylinder():
    robot = ROBOTS["ur3"]
    d4, d6 = robot.d[3], robot.d[5]
    q1 = 0.7
    p5 = np.array([d4 * np.sin(q1), -d4 * np.cos(q1), 0.25])   # r = d4 exactly
    rot = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])
    pose = np.eye(4)
    pose[:3, :3] = rot
    pose[:3, 3] = p5 + d6 * rot[:, 2]
    sol = inverse(robot, pose)
    assert len(sol) > 0
    assert not np.isnan(sol.joints).any()
    assert _reaches(robot, sol.joints, pose, tol=1e-8)
    wrapped = wrap_to_pi(sol.joints[:, 0])
    assert np.allclose(wrapped, wrapped[0], atol=1e-9)       # one shoulder root


@pytest.mark.parametrize("where", [[2.0, 0.0, 0.3], [0.0, 0.0, 0.3], [0.01, 0.02, 0.2]])
def test_unreachable_poses_return_no_solution(where):
    robot = ROBOTS["ur3"]
    pose = np.eye(4)
    pose[:3, 3] = where
    sol = inverse(robot, pose)
    assert len(sol) == 0
    assert sol.joints.shape == (0, 6)


def test_limits_drop_representations():
    robot = ROBOTS["ur3"].with_limits(-np.pi, np.pi)
    q = np.array([0.4, -1.2, 1.1, -0.7, 1.3, 0.2])
    sol = inverse(robot, forward(robot, q))
    assert len(sol) == 8
    assert robot.within_limits(sol.joints).all()


def test_inverse_many_is_the_batch_of_inverse(rng):
    robot = ROBOTS["ur5"]
    q = rng.uniform(-np.pi, np.pi, (500, 6))
    poses = forward(robot, q)
    joints, valid = inverse_many(robot, poses)
    assert joints.shape == (500, 8, 6)
    assert valid[:, :].any(axis=1).all()
    reached = forward(robot, np.where(valid[..., None], joints, 0.0))
    assert np.abs(reached - poses[:, None])[valid].max() < 1e-9
    assert np.isnan(joints[~valid]).all()


def test_bad_pose_shape_is_a_clear_error():
    with pytest.raises(ValueError, match="4x4"):
        inverse(ROBOTS["ur3"], np.eye(3))
