"""Reach: bring the TCP (``l_gripper``) to a goal position."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manip_env.tasks.base import Task, TaskConfig, check_range


@dataclass(frozen=True)
class ReachConfig(TaskConfig):
    """Goal box [m] in world coordinates."""

    goal_low: tuple[float, float, float] = (-0.3, 0.05, 0.72)
    goal_high: tuple[float, float, float] = (0.3, 0.45, 1.05)

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("goal range", self.goal_low, self.goal_high)


class Reach(Task):
    name = "reach"
    has_object = False

    def sample(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        return {"goal": rng.uniform(self.config.goal_low, self.config.goal_high)}

    def achieved_goal(self, tcp_pos: np.ndarray, object_pos: np.ndarray | None) -> np.ndarray:
        return tcp_pos.copy()
