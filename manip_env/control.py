"""Action modes: how an action becomes actuator targets.

- ``joint_pos``: absolute joint targets [rad] and gripper width [m] (what planners use).
- ``joint_delta``: normalized [-1, 1]; joint targets move by up to ``max_joint_delta`` [rad]
  from the current joint positions per control step; the last entry maps to width 0 .. .08 m.
- ``ee_delta``: normalized [-1, 1]; the TCP moves by up to ``max_ee_delta`` [m] per step,
  solved by mink differential IK with the gripper held pointing down; last entry: width.
- ``ee_delta_yaw``: ee_delta plus a 4th entry turning the hand about the vertical by up to
  ``max_yaw_delta`` [rad] per step (fingers still pointing down); then the width.

With ``block_gripper`` the gripper entry is left out of the action (the fingers stay closed, as
panda-gym's Reach), so every mode's action has one entry less.

Actions outside the space are clipped to it; NaN or inf raise ``ValueError``.
"""

from __future__ import annotations

import daqp
import mink
import mujoco
import numpy as np
from gymnasium import spaces

from manip_env import robot
from manip_env.errors import check_choice

CONTROL_MODES = ("joint_pos", "joint_delta", "ee_delta", "ee_delta_yaw")

# TCP orientation held by ee_delta: l_gripper z up (fingers point down), fingers close along world x.
TOP_DOWN = np.eye(3)


def _width_from_unit(a: float) -> float:
    return (a + 1.0) / 2.0 * robot.GRIPPER_WIDTH_MAX


class Controller:
    """Base: maps an action to the 8 actuator targets (7 joints, gripper width)."""

    action_space: spaces.Box

    def __init__(self, model: mujoco.MjModel, block_gripper: bool = False) -> None:
        self.model = model
        self.block_gripper = block_gripper

    def _box(self, low: np.ndarray, high: np.ndarray, dtype: type) -> spaces.Box:
        """The action space, without its last (gripper) entry when the gripper is blocked."""
        n = len(low) - int(self.block_gripper)
        return spaces.Box(np.asarray(low[:n], dtype), np.asarray(high[:n], dtype), dtype=dtype)

    def width(self, action: np.ndarray, unit: bool = True) -> float:
        """Gripper width target [m] of an action: its last entry (in [-1, 1] when ``unit``), 0 when blocked."""
        if self.block_gripper:
            return 0.0
        return _width_from_unit(action[-1]) if unit else float(action[-1])

    def reset(self) -> None:
        """Forget any internal state at episode start."""

    def ctrl(self, action: np.ndarray, q: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError


class JointPos(Controller):
    def __init__(self, model: mujoco.MjModel, block_gripper: bool = False) -> None:
        super().__init__(model, block_gripper)
        self.action_space = self._box(np.append(robot.Q_MIN, 0.0), np.append(robot.Q_MAX, robot.GRIPPER_WIDTH_MAX),
                                      np.float32)

    def ctrl(self, action: np.ndarray, q: np.ndarray) -> np.ndarray:
        return np.append(action[:7], self.width(action, unit=False))


class JointDelta(Controller):
    def __init__(self, model: mujoco.MjModel, max_joint_delta: float = 0.1, block_gripper: bool = False) -> None:
        super().__init__(model, block_gripper)
        self.max_joint_delta = max_joint_delta
        self.action_space = self._box(-np.ones(8), np.ones(8), np.float32)

    def ctrl(self, action: np.ndarray, q: np.ndarray) -> np.ndarray:
        target = np.clip(q + action[:7] * self.max_joint_delta, robot.Q_MIN, robot.Q_MAX)
        return np.append(target, self.width(action))


class EEDelta(Controller):
    """Cartesian TCP deltas through mink differential IK on a robot-only model.

    mink's configuration, frame task and configuration limit define the QP of each IK step; it is
    assembled here and handed to DAQP as ``mink.solve_ik(..., "daqp")`` does, without that call's
    per-step plumbing: the same velocities bit for bit (a test compares them) in a third of the time.
    """

    DT = 0.1
    DAMPING = 1e-3

    def __init__(self, model: mujoco.MjModel, robot_model: mujoco.MjModel, max_ee_delta: float = 0.05,
                 iterations: int = 3, block_gripper: bool = False, max_yaw_delta: float | None = None) -> None:
        super().__init__(model, block_gripper)
        self.max_ee_delta = max_ee_delta
        self.max_yaw_delta = max_yaw_delta  # None: the orientation is held (ee_delta)
        self.iterations = iterations
        n = 4 if max_yaw_delta is None else 5
        self.action_space = self._box(-np.ones(n), np.ones(n), np.float32)
        self.configuration = mink.Configuration(robot_model)
        self.frame_task = mink.FrameTask(robot.TCP_SITE, "site", position_cost=1.0, orientation_cost=0.5)
        self.posture_task = mink.PostureTask(robot_model, cost=1e-3)
        posture = np.zeros(robot_model.nq)
        posture[:7] = robot.READY_Q
        self.posture_task.set_target(posture)
        self.limit = mink.ConfigurationLimit(robot_model)
        self._site = robot_model.site(robot.TCP_SITE).id
        self._q = np.zeros(robot_model.nq)
        nv = robot_model.nv
        if robot_model.nq != nv or not np.isin(robot_model.jnt_type, (mujoco.mjtJoint.mjJNT_HINGE,
                                                                     mujoco.mjtJoint.mjJNT_SLIDE)).all():
            raise ValueError("ee_delta's IK expects a robot model of hinge and slide joints only")
        # Stacked weighted residual rows: 6 of the frame task, then the posture task's, whose
        # Jacobian is constant (its cost on the diagonal; both tasks have mink's lm_damping 0).
        self._posture_cost = self.posture_task.cost
        self._w = np.zeros((6 + nv, nv))
        self._w[6:] = self._posture_cost[:, None] * np.eye(nv)
        self._e = np.zeros(6 + nv)
        self._hess = np.empty((nv, nv))
        self._hess_diag = self._hess.reshape(-1)[:: nv + 1]  # a view
        self._grad = np.empty(nv)
        # The limit's rows G dq <= h, G = [P; -P] constant; h from q (plain differences for hinges).
        lim = self.limit
        if not np.array_equal(lim.indices, np.arange(nv)):
            raise ValueError("ee_delta's IK expects every joint of the robot model to be limited")
        self._G = np.vstack((lim.projection_matrix, -lim.projection_matrix))
        self._lower = lim.lower[lim.indices]
        self._upper = lim.upper[lim.indices]
        self._blower = np.full(len(self._G), -1e30)
        self._sense = np.zeros(len(self._G), dtype=np.intc)
        self._h = np.empty(len(self._G))
        # The target pose: TOP_DOWN's quaternion, then the position set per step.
        self._target = np.concatenate((mink.SO3.from_matrix(TOP_DOWN).wxyz, np.zeros(3)))

    def _velocity(self) -> np.ndarray:
        """One differential IK step: the tangent velocity ``mink.solve_ik`` returns for the same inputs."""
        cfg = self.configuration
        q = cfg.data.qpos
        wf, ef, mu = self.frame_task.compute_qp_residual(cfg)
        w, e, hess, grad = self._w, self._e, self._hess, self._grad
        w[:6] = wf
        e[:6] = ef
        np.subtract(self.posture_task.target_q, q, out=e[6:])  # = -(q - target), exactly
        e[6:] *= self._posture_cost
        np.matmul(w.T, w, out=hess)
        np.matmul(e, w, out=grad)
        np.negative(grad, out=grad)
        self._hess_diag += self.DAMPING + mu
        h = self._h
        np.subtract(self._upper, q, out=h[: len(q)])
        np.subtract(q, self._lower, out=h[len(q):])
        h *= self.limit.gain
        x, _, exitflag, _ = daqp.solve(hess, grad, self._G, h, self._blower, self._sense, primal_start=None)
        if exitflag <= 0:
            raise mink.NoSolutionFound("daqp")
        return x / self.DT

    def ctrl(self, action: np.ndarray, q: np.ndarray) -> np.ndarray:
        cfg = self.configuration
        self._q[:7] = q
        cfg.update(self._q)
        self._target[4:] = cfg.data.site_xpos[self._site] + action[:3] * self.max_ee_delta
        if self.max_yaw_delta is not None:  # the hand's yaw now (its x axis in the table plane) plus the turn
            R = cfg.data.site_xmat[self._site]
            yaw = np.arctan2(R[3], R[0]) + float(action[3]) * self.max_yaw_delta
            self._target[:4] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))  # about world z (TOP_DOWN is I)
        self.frame_task.set_target(mink.SE3(wxyz_xyz=self._target))
        for i in range(self.iterations):
            if i:
                cfg.update()
            mujoco.mj_integratePos(cfg.model, cfg.data.qpos, self._velocity(), self.DT)
        out = np.empty(8)
        np.minimum(np.maximum(cfg.data.qpos[:7], robot.Q_MIN), robot.Q_MAX, out=out[:7])
        out[7] = self.width(action)
        return out


def make_controller(mode: str, model: mujoco.MjModel, robot_model: mujoco.MjModel, *,
                    max_joint_delta: float = 0.1, max_ee_delta: float = 0.05, max_yaw_delta: float = 0.15,
                    block_gripper: bool = False) -> Controller:
    """The controller of a control mode (one of ``CONTROL_MODES``)."""
    check_choice("control_mode", mode, CONTROL_MODES)
    if mode == "joint_pos":
        return JointPos(model, block_gripper)
    if mode == "joint_delta":
        return JointDelta(model, max_joint_delta, block_gripper)
    return EEDelta(model, robot_model, max_ee_delta, block_gripper=block_gripper,
                   max_yaw_delta=max_yaw_delta if mode == "ee_delta_yaw" else None)
