"""Pick: lift the object to a target height above where it lies."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manip_env.tasks.base import Task, TaskConfig, TaskSample, check_range, register_task


@dataclass(frozen=True)
class PickConfig(TaskConfig):
    """Object placement box (x, y) [m], yaw range [rad], lift height range [m]."""

    object_low: tuple[float, float] = (-0.25, 0.1)
    object_high: tuple[float, float] = (0.25, 0.4)
    object_yaw_range: tuple[float, float] = (-np.pi / 4, np.pi / 4)
    lift_range: tuple[float, float] = (0.1, 0.25)

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("object_low/object_high", self.object_low, self.object_high)
        check_range("object_yaw_range", self.object_yaw_range[:1], self.object_yaw_range[1:])
        check_range("lift_range", self.lift_range[:1], self.lift_range[1:])


class Pick(Task):
    name = "pick"

    def sample(self, rng: np.random.Generator) -> TaskSample:
        c = self.config
        pos, quat = self.sample_object_xy_quat(rng, c.object_low, c.object_high, c.object_yaw_range)
        goal = pos + np.array([0.0, 0.0, rng.uniform(*c.lift_range)])
        return TaskSample(goal, objects={"object": (pos, quat)})


register_task(Pick, PickConfig, env_id="manip_env/PandaPick-v0", max_episode_steps=100)
