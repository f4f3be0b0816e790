"""Pick and place: bring the object to a goal on the table or in the air; optionally over an obstacle."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manip_env.errors import InvalidOptionError, check_lengths
from manip_env.scene import SIZE_RANGE, ObjectSpec
from manip_env.tasks.base import TABLE_TOP, Task, TaskConfig, TaskSample, check_range, register_task

TABLE_HALF = 1.25  # [m]: the table spans +-1.25 m in x and y


def check_object_and_goal_boxes(config) -> None:
    """A config's object and goal boxes (``object_low/high``, ``goal_low/high``: (x, y) on the
    table [m], low <= high) and its ``object_yaw_range`` [rad]."""
    check_range("object_low/object_high", config.object_low, config.object_high)
    check_range("goal_low/goal_high", config.goal_low, config.goal_high)
    check_range("object_yaw_range", config.object_yaw_range[:1], config.object_yaw_range[1:])
    for name in ("object_low", "object_high", "goal_low", "goal_high"):
        check_lengths(name, getattr(config, name), 2, -TABLE_HALF, TABLE_HALF, "(x, y) on the table [m]")


@dataclass(frozen=True)
class PickAndPlaceConfig(TaskConfig):
    """Object and goal boxes (x, y) [m]; goals in the air with probability ``goal_in_air_prob``,
    between ``min_goal_distance`` and ``max_goal_distance`` [m] from the object (xy)."""

    object_low: tuple[float, float] = (-0.25, 0.1)
    object_high: tuple[float, float] = (0.25, 0.4)
    object_yaw_range: tuple[float, float] = (-np.pi / 4, np.pi / 4)
    goal_low: tuple[float, float] = (-0.25, 0.1)
    goal_high: tuple[float, float] = (0.25, 0.4)
    goal_in_air_prob: float = 0.5
    goal_air_range: tuple[float, float] = (0.05, 0.2)
    min_goal_distance: float = 0.1
    max_goal_distance: float = float("inf")

    def __post_init__(self) -> None:
        super().__post_init__()
        check_object_and_goal_boxes(self)
        check_range("goal_air_range", self.goal_air_range[:1], self.goal_air_range[1:])
        check_range("goal_in_air_prob", (0.0,), (self.goal_in_air_prob,))
        check_range("goal_in_air_prob", (self.goal_in_air_prob,), (1.0,))
        gl, gh, ol, oh = (np.asarray(v, float) for v in (self.goal_low, self.goal_high, self.object_low,
                                                          self.object_high))
        reach = float(np.hypot(*np.maximum(gh - ol, oh - gl)))  # the farthest goal from any object start
        if not (np.isfinite(self.min_goal_distance) and 0 <= self.min_goal_distance <= reach) or \
                not (self.max_goal_distance >= self.min_goal_distance):
            raise InvalidOptionError("min_goal_distance/max_goal_distance", (self.min_goal_distance,
                                     self.max_goal_distance), f"0 <= min <= max, min at most {reach:.3f} m "
                                     "(what the object and goal ranges allow)")


class PickAndPlace(Task):
    name = "pick_and_place"

    def sample_goal_xy(self, rng: np.random.Generator, object_xy: np.ndarray) -> np.ndarray:
        c = self.config
        for _ in range(100):
            xy = rng.uniform(c.goal_low, c.goal_high)
            if c.min_goal_distance <= np.linalg.norm(xy - object_xy) <= c.max_goal_distance:
                return xy
        return xy

    def sample(self, rng: np.random.Generator) -> TaskSample:
        c = self.config
        pos, quat = self.sample_object_xy_quat(rng, c.object_low, c.object_high, c.object_yaw_range)
        goal = np.append(self.sample_goal_xy(rng, pos[:2]), pos[2])
        if rng.uniform() < c.goal_in_air_prob:
            goal[2] += rng.uniform(*c.goal_air_range)
        return TaskSample(goal, objects={"object": (pos, quat)})


@dataclass(frozen=True)
class PickAndPlaceObstacleConfig(PickAndPlaceConfig):
    """The object on the left (x < 0), the goal on the right, a wall at x = 0 between them
    (or at ``obstacle_xy``)."""

    object_low: tuple[float, float] = (-0.3, 0.15)
    object_high: tuple[float, float] = (-0.15, 0.35)
    goal_low: tuple[float, float] = (0.15, 0.15)
    goal_high: tuple[float, float] = (0.3, 0.35)
    goal_in_air_prob: float = 0.0
    obstacle_size: tuple[float, float, float] = (0.04, 0.2, 0.15)
    obstacle_xy: tuple[float, float] | None = None  # fixed obstacle position; None: x = 0, between object and goal

    def __post_init__(self) -> None:
        super().__post_init__()
        check_lengths("obstacle_size", self.obstacle_size, 3, *SIZE_RANGE, "full lengths [m]")
        if self.obstacle_xy is not None:
            check_lengths("obstacle_xy", self.obstacle_xy, 2, -TABLE_HALF, TABLE_HALF, "(x, y) on the table [m]")


class PickAndPlaceObstacle(PickAndPlace):
    name = "pick_and_place_obstacle"

    def obstacles(self) -> tuple[ObjectSpec, ...]:
        size = self.config.obstacle_size
        return (ObjectSpec("obstacle", "box", size, pos=(0.0, 0.25, TABLE_TOP + size[2] / 2),
                           rgba=(0.3, 0.3, 0.35, 1.0)),)

    def sample(self, rng: np.random.Generator) -> TaskSample:
        out = super().sample(rng)
        c = self.config
        x, y = c.obstacle_xy if c.obstacle_xy is not None else (0.0, (out.objects["object"][0][1] + out.goal[1]) / 2)
        out.obstacles["obstacle"] = np.array([x, y, TABLE_TOP + c.obstacle_size[2] / 2])
        return out


register_task(PickAndPlace, PickAndPlaceConfig, env_id="manip_env/PandaPickAndPlace-v0", max_episode_steps=100)
register_task(PickAndPlaceObstacle, PickAndPlaceObstacleConfig, env_id="manip_env/PandaPickAndPlaceObstacle-v0",
              max_episode_steps=150)
