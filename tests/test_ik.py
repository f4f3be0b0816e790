import numpy as np
import pytest

from manip_env import scene_path
from planners import Config
from planners.errors import InvalidArgumentError, UnknownNameError
from planners.motion.ik import solve_ik


@pytest.fixture(scope="module")
def C():
    C = Config()
    C.add_file(scene_path("panda_single"))
    return C


def test_ik_reaches_pose_within_limits(C):
    q, ok = solve_ik(C, "l_gripper", [0.2, 0.3, 0.9], np.eye(3))
    assert ok
    lo, hi = C.get_joint_limits()
    assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)
    C2 = C.copy().set_joint_state(q)
    np.testing.assert_allclose(C2.get_frame("l_gripper").get_position(), [0.2, 0.3, 0.9], atol=1e-3)
    np.testing.assert_allclose(C2.get_frame("l_gripper").get_rotation_matrix(), np.eye(3), atol=1e-2)


def test_ik_unreachable_reports_not_converged(C):
    _, ok = solve_ik(C, "l_gripper", [2.0, 0.0, 1.0], iterations=50)
    assert not ok


def test_ik_unknown_frame(C):
    with pytest.raises(UnknownNameError, match="l_gripper"):
        solve_ik(C, "gripper", [0, 0, 1])


@pytest.mark.parametrize("R", [np.diag([1.0, 1.0, -1.0]), np.eye(3) * 2, np.eye(2)])
def test_ik_rejects_improper_rotation(C, R):
    with pytest.raises(InvalidArgumentError, match="rotation"):
        solve_ik(C, "l_gripper", [0.2, 0.3, 0.9], R)


def test_push_orientation_is_a_rotation_with_fingers_down_and_tilted_back():
    from manip_env.policies.planner import push_orientation

    d = np.array([0.6, 0.8, 0.0])
    for tilt, flip in ((0.0, False), (0.5, True)):
        R = push_orientation(d, tilt, flip)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) > 0
        assert abs(R[:, 0] @ d) < 1e-12  # closing axis across the push
        np.testing.assert_allclose(R[:, 2] @ d, -np.sin(tilt))  # the hand leans back from the push
