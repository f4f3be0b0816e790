"""pinocchio as an independent oracle of the planner's kinematics: it loads the same MJCF (its
own parser, its own algorithms) and needs no simulator. Frame poses and Jacobians agree on random
configurations, compared in the arm's base frame (pinocchio's MJCF import drops the root body's
placement in the world)."""

import numpy as np
import pinocchio as pin
import pytest

from manip_env import scene_path
from planners import Config
from planners.kin.model import KinematicModel

FRAMES = [f"panda_link{i}" for i in range(1, 8)] + ["l_panda_hand", "l_gripper"]


@pytest.fixture(scope="module")
def models():
    path = str(scene_path("panda_single"))
    C = Config()
    C.add_file(path)
    pm = pin.buildModelFromMJCF(path)
    return C, pm, pm.createData()


def _pin_q(pm, q7: np.ndarray) -> np.ndarray:
    q = pin.neutral(pm)
    for i, name in enumerate(f"panda_joint{k}" for k in range(1, 8)):
        q[pm.joints[pm.getJointId(name)].idx_q] = q7[i]
    return q


def _configurations(C: Config, n: int) -> np.ndarray:
    lo, hi = C.get_joint_limits()
    return np.random.default_rng(0).uniform(lo, hi, (n, len(lo)))


def test_frame_poses_agree_with_pinocchio(models):
    C, pm, pd = models
    for q7 in _configurations(C, 20):
        C.set_joint_state(q7)
        pin.framesForwardKinematics(pm, pd, _pin_q(pm, q7))
        Rb, pb = C.eval_frame("panda_base")
        base = pd.oMf[pm.getFrameId("panda_base")]
        for name in FRAMES:
            R, p = C.eval_frame(name)
            ref = base.actInv(pd.oMf[pm.getFrameId(name)])
            np.testing.assert_allclose(Rb.T @ (p - pb), ref.translation, atol=1e-9, err_msg=name)
            np.testing.assert_allclose(Rb.T @ R, ref.rotation, atol=1e-9, err_msg=name)


def test_jacobians_agree_with_pinocchio(models):
    """The planner's batched Jacobians (KinState.jac_pos / jac_rot, what every KOMO feature is built
    from) against pinocchio's frame Jacobians, for the TCP and the hand."""
    C, pm, pd = models
    M = KinematicModel(C, 1)
    cols = [pm.joints[pm.getJointId(f"panda_joint{k}")].idx_v for k in range(1, 8)]
    for q7 in _configurations(C, 10):
        C.set_joint_state(q7)
        ks = M.forward(np.stack([q7, q7]))  # row 0 the prefix, row 1 the slice
        qp = _pin_q(pm, q7)
        pin.computeJointJacobians(pm, pd, qp)
        pin.framesForwardKinematics(pm, pd, qp)
        Rb = C.eval_frame("panda_base")[0]
        Rb_pin = pd.oMf[pm.getFrameId("panda_base")].rotation
        for name in ("l_gripper", "l_panda_hand", "panda_link5"):
            f = np.array([M.index[name]])
            s = np.array([1])
            x = ks.p[1, f]
            Jp = ks.jac_pos(s, f, x)[0][:, :7]
            Jr = ks.jac_rot(s, f)[0][:, :7]
            ref = pin.getFrameJacobian(pm, pd, pm.getFrameId(name), pin.LOCAL_WORLD_ALIGNED)[:, cols]
            assert np.abs(Jp).max() > 0.05 and np.abs(Jr).max() > 0.5  # the arm moves the frame
            np.testing.assert_allclose(Rb.T @ Jp, Rb_pin.T @ ref[:3], atol=1e-9, err_msg=name)
            np.testing.assert_allclose(Rb.T @ Jr, Rb_pin.T @ ref[3:], atol=1e-9, err_msg=name)
