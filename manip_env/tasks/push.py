"""Push: slide the object over the table to a goal on the table."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manip_env.tasks.pick_and_place import PickAndPlace, PickAndPlaceConfig


@dataclass(frozen=True)
class PushConfig(PickAndPlaceConfig):
    """As pick and place, with every goal on the table and at most ``max_goal_distance`` away."""

    goal_in_air_prob: float = 0.0
    max_goal_distance: float = 0.2


class Push(PickAndPlace):
    name = "push"

    def sample_goal_xy(self, rng: np.random.Generator, object_xy: np.ndarray) -> np.ndarray:
        c = self.config
        for _ in range(100):
            xy = rng.uniform(c.goal_low, c.goal_high)
            if c.min_goal_distance <= np.linalg.norm(xy - object_xy) <= c.max_goal_distance:
                return xy
        return xy
