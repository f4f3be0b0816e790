"""The interface of a task strategy, the registry that maps task names to strategies, and the
planning steps strategies share."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from manip_env.errors import ManipEnvError
from planners import FS, OT, Config, ManipulationModelling
from planners.errors import InvalidArgumentError, PlanningFailed
from planners.motion.dynamics import Dynamics
from planners.motion.rrt import PathFinder
from planners.motion.trajectory import time_parameterize

if TYPE_CHECKING:
    from manip_env.policies.planner.policy import PlannerPolicy

GRIPPER, PALM, TABLE = "l_gripper", "l_palm", "table"


class Strategy:
    """How the planner solves one kind of task.

    ``plan(obs)`` (obs as perception reports it) fills ``policy.queue`` with joint targets (the
    gripper width last), which the policy streams in any control mode; or it records
    ``policy.diag.failure`` and sets ``policy.done``. A strategy whose ``feedback`` is True for the
    env's control mode answers ``act(obs)`` itself (the ee_delta laws of ``feedback``).
    ``plan_again(obs)`` says whether to plan once more when a plan has run out (closed-loop pushes,
    the next box of a stack), counting it in ``policy.diag.replans`` where it is a replan.
    """

    tasks: tuple[str, ...] = ()  # the task names it solves

    def __init__(self, policy: "PlannerPolicy") -> None:
        self.policy = policy

    @property
    def feedback(self) -> bool:
        return False

    def reset(self) -> None:
        """Start an episode."""

    def plan(self, obs: dict[str, np.ndarray]) -> None:  # pragma: no cover
        raise NotImplementedError

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError(f"{type(self).__name__} has no feedback law")

    def plan_again(self, obs: dict[str, np.ndarray]) -> bool:
        return False


STRATEGIES: dict[str, type[Strategy]] = {}


def register_strategy(cls: type[Strategy]) -> type[Strategy]:
    """Class decorator: the strategy solves the tasks named in ``cls.tasks``."""
    for name in cls.tasks:
        STRATEGIES[name] = cls
    return cls


def strategy_for(task_name: str) -> type[Strategy]:
    if task_name not in STRATEGIES:
        raise ManipEnvError(f"PlannerPolicy has no strategy for task {task_name!r}; it solves "
                            f"{sorted(STRATEGIES)} (add one with manip_env.policies.planner.register_strategy)")
    return STRATEGIES[task_name]


# --- planning steps shared by strategies ---------------------------------------------------
def hold_orientation(M: ManipulationModelling, times: list, yaw_free: bool = False) -> None:
    """The TCP orientation ee_delta's IK holds (l_gripper's rotation the identity) over ``times``;
    ``yaw_free`` (ee_delta_yaw): only the fingers pointing down, the hand's yaw left to the plan."""
    M.komo.add_objective(times, FS.vectorZ, [GRIPPER], OT.eq, [1e0], [0.0, 0.0, 1.0])
    if not yaw_free:
        M.komo.add_objective(times, FS.vectorX, [GRIPPER], OT.eq, [1e0], [1.0, 0.0, 0.0])


def timed(policy: "PlannerPolicy", C: Config, path: np.ndarray, speed: float, payload: float = 0.0) -> np.ndarray:
    """``path``'s time-optimal joint targets at the control rate (within the torque limits, with
    ``payload`` [kg] at the TCP, where ``config.torque_limits``); its peak |torque| / limit from
    the planner's inverse dynamics goes to ``policy.diag.peak_torque`` (the largest this episode)."""
    dynamics = Dynamics(C)
    traj = time_parameterize(path, policy.dt, speed, dynamics=dynamics,
                             torque_limits=policy.config.torque_limits, payload=payload)
    policy.diag.peak_torque = max(policy.diag.peak_torque or 0.0, dynamics.peak_ratio(traj.torques))
    return traj.q


def point_to_point(policy: "PlannerPolicy", C: Config, q0: np.ndarray, q1: np.ndarray,
                   where: str) -> np.ndarray | None:
    """A KOMO motion from q0 (C's state) to q1, the RRT (PathFinder) where it is infeasible; None (the
    failure recorded, the episode done) where both fail."""
    motion = ManipulationModelling(f"to {where}")
    motion.setup_point_to_point_motion(C, q1)
    path = motion.solve()
    if motion.feasible:
        return path
    try:  # the toolkit's fallback: PathFinder
        return PathFinder(C, q0, q1).solve()
    except (PlanningFailed, InvalidArgumentError) as exc:
        policy.diag.failure = f"motion to {where} infeasible, RRT too: {exc}"
        policy.done = True
        return None
