"""Reach: a collision-free configuration with the TCP at the goal, and a motion to it."""

from __future__ import annotations

import time

import numpy as np

from manip_env.policies.planner.strategy import (
    GRIPPER,
    Strategy,
    hold_orientation,
    point_to_point,
    register_strategy,
    timed,
)
from planners import FS, OT, ManipulationModelling


@register_strategy
class Reach(Strategy):
    """Inverse kinematics at the goal (in ee_delta the orientation its IK holds, in ee_delta_yaw fingers down), then a KOMO motion to it
    (the RRT where the motion is infeasible)."""

    tasks = ("reach",)

    @property
    def feedback(self) -> bool:
        """Reach's default observation (the TCP alone) in ee_delta: steer the TCP straight to the goal."""
        return self.policy.env.unwrapped.observation_mode == "tcp"

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        p = self.policy
        self.policy.diag.phase = "executing"
        action = np.clip((obs["desired_goal"] - obs["observation"][:3]) / p.max_ee_delta, -1.0, 1.0)
        if p.yaw_control:
            action = np.append(action, 0.0)
        if not p.block_gripper:
            action = np.append(action, -1.0)  # fingers closed, as Reach's blocked gripper
        return action.astype(np.float32)

    def plan(self, obs: dict[str, np.ndarray]) -> None:
        p = self.policy
        t = time.perf_counter()
        C = p.perception.perceive(obs)
        M = ManipulationModelling("reach")
        M.setup_inverse_kinematics(C)
        M.komo.add_objective([], FS.position, [GRIPPER], OT.eq, [1e1], np.asarray(obs["desired_goal"], float))
        if p.cartesian:
            hold_orientation(M, [], p.yaw_control)
        q1 = M.solve()[-1]
        p.diag.planning_time["waypoints"] = time.perf_counter() - t
        if not M.feasible:
            p.diag.failure = "no feasible configuration at the goal"
            p.done = True
            return
        t = time.perf_counter()
        q0 = p.perception.joints(obs["observation"])
        path = point_to_point(p, C, q0, q1, "the goal")
        if path is None:
            return
        p.diag.planning_time["motions"] = time.perf_counter() - t
        traj = timed(p, C, np.vstack([q0, path]), p.config.speed)
        p.queue = [np.append(q, 0.0) for q in traj] + [np.append(traj[-1], 0.0)] * p.config.settle_steps
        p.diag.phase = "executing"
