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


def _pin_with_payload(path: str, payload: float):
    """pinocchio's model of the MJCF, with a point mass ``payload`` [kg] at the TCP."""
    pm = pin.buildModelFromMJCF(path)
    if payload:
        f = pm.frames[pm.getFrameId("l_gripper")]
        inertia = pin.Inertia(payload, np.zeros(3), np.zeros((3, 3)))
        pm.appendBodyToJoint(f.parentJoint, inertia, f.placement)
    return pm


@pytest.mark.parametrize("payload", [0.0, 3.0])
def test_inverse_dynamics_agrees_with_pinocchio(models, payload):
    """The planner's torques (recursive Newton-Euler on the Config's masses and inertias, the
    joints' armature and damping) against pinocchio's RNEA on the same MJCF, at random states, with
    and without a held 3 kg mass."""
    from planners.motion.dynamics import Dynamics

    C, _, _ = models
    pm = _pin_with_payload(str(scene_path("panda_single")), payload)
    pd = pm.createData()
    dyn = Dynamics(C)
    rng = np.random.default_rng(1)
    qs = _configurations(C, 8)
    dqs, ddqs = rng.uniform(-2, 2, qs.shape), rng.uniform(-10, 10, qs.shape)
    fingers = {f"l_panda_finger_joint{k}": C._frame_data(f"l_finger{k}").q[0] for k in (1, 2)}
    cols = [pm.joints[pm.getJointId(f"panda_joint{k}")].idx_v for k in range(1, 8)]
    ours = dyn.torques(qs, dqs, ddqs, payload)
    for q7, dq7, ddq7, tau in zip(qs, dqs, ddqs, ours):
        qp = _pin_q(pm, q7)
        for name, value in fingers.items():
            qp[pm.joints[pm.getJointId(name)].idx_q] = value
        v, a = np.zeros(pm.nv), np.zeros(pm.nv)
        v[cols], a[cols] = dq7, ddq7
        ref = pin.rnea(pm, pd, qp, v, a)[cols] + pm.damping[cols] * dq7  # pinocchio's rnea leaves out damping
        assert np.abs(ref).max() > 1.0
        np.testing.assert_allclose(tau, ref, atol=1e-9)


def test_torque_timed_trajectories_stay_within_the_limits_by_pinocchio(models):
    """time_parameterize(..., torque_limits=True, payload=3 kg) on random joint paths: pinocchio's
    torques at every 1 kHz sample within the Panda's limits, where plain timing exceeds them."""
    from planners.motion.dynamics import TAU_MAX, Dynamics
    from planners.motion.trajectory import time_parameterize

    C, _, _ = models
    pm = _pin_with_payload(str(scene_path("panda_single")), 3.0)
    pd = pm.createData()
    cols = [pm.joints[pm.getJointId(f"panda_joint{k}")].idx_v for k in range(1, 8)]
    fingers = {f"l_panda_finger_joint{k}": C._frame_data(f"l_finger{k}").q[0] for k in (1, 2)}
    dyn = Dynamics(C)
    lo, hi = C.get_joint_limits()
    rng = np.random.default_rng(0)

    def peak(traj) -> float:
        worst = 0.0
        for q7, dq7, ddq7 in zip(traj.q, traj.dq, traj.ddq):
            qp = _pin_q(pm, q7)
            for name, value in fingers.items():
                qp[pm.joints[pm.getJointId(name)].idx_q] = value
            v, a = np.zeros(pm.nv), np.zeros(pm.nv)
            v[cols], a[cols] = dq7, ddq7
            tau = pin.rnea(pm, pd, qp, v, a)[cols] + pm.damping[cols] * dq7
            worst = max(worst, float(np.max(np.abs(tau) / TAU_MAX)))
        return worst

    plain_over = 0
    for _ in range(3):
        path = rng.uniform(lo * 0.8, hi * 0.8, (4, 7))
        plain = time_parameterize(path, dt=0.001)
        timed = time_parameterize(path, dt=0.001, dynamics=dyn, torque_limits=True, payload=3.0)
        plain_over += peak(plain) > 1.0
        assert peak(timed) <= 1.0
        np.testing.assert_allclose(timed.torques, dyn.torques(timed.q, timed.dq, timed.ddq, 3.0))
        assert timed.duration >= plain.duration
    assert plain_over >= 1  # the payload matters: plain timing exceeds a limit somewhere
