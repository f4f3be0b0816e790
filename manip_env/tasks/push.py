"""Push: slide the object over the table to a goal on the table."""

from __future__ import annotations

from dataclasses import dataclass

from manip_env.tasks.base import register_task
from manip_env.tasks.pick_and_place import PickAndPlace, PickAndPlaceConfig


@dataclass(frozen=True)
class PushConfig(PickAndPlaceConfig):
    """As pick and place, with every goal on the table and at most ``max_goal_distance`` away."""

    goal_in_air_prob: float = 0.0
    max_goal_distance: float = 0.2


class Push(PickAndPlace):
    name = "push"


register_task(Push, PushConfig, env_id="manip_env/PandaPush-v0", max_episode_steps=100)
