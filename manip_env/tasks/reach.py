"""Reach: bring the TCP (``l_gripper``) to a goal position."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manip_env.scene import ObjectSpec
from manip_env.tasks.base import Task, TaskConfig, TaskSample, check_range, register_task


@dataclass(frozen=True)
class ReachConfig(TaskConfig):
    """Goal box [m] in world coordinates: by default a 0.3 m cube around the ready pose's TCP
    (0, 0.2, 0.85), as panda-gym's Reach samples around its start."""

    goal_low: tuple[float, float, float] = (-0.15, 0.05, 0.70)
    goal_high: tuple[float, float, float] = (0.15, 0.35, 1.0)

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("goal_low/goal_high", self.goal_low, self.goal_high)


class Reach(Task):
    name = "reach"

    def objects(self) -> tuple[ObjectSpec, ...]:
        return ()

    def sample(self, rng: np.random.Generator) -> TaskSample:
        return TaskSample(rng.uniform(self.config.goal_low, self.config.goal_high))

    def achieved_goal(self, tcp_pos: np.ndarray, object_pos: dict[str, np.ndarray]) -> np.ndarray:
        return tcp_pos.copy()


register_task(Reach, ReachConfig, env_id="manip_env/PandaReach-v0", max_episode_steps=50)
