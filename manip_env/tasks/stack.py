"""Stack: build a tower of boxes at a goal on the table, the first box at the bottom.

The goal holds one point per box (``goal_size`` = 3 x boxes): the tower's xy, each box's centre one
box height above the one below. Success when every box is within ``success_threshold`` of its
point (the goal distance is the farthest box's), as panda-gym's PandaStack.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manip_env.errors import InvalidOptionError, ManipEnvError, check_lengths
from manip_env.scene import GOAL_COLOURS, ObjectSpec
from manip_env.tasks.base import TABLE_TOP, Task, TaskConfig, TaskSample, register_task
from manip_env.tasks.pick_and_place import check_object_and_goal_boxes

MAX_OBJECTS = 5
# the goal markers' colours, solid: box i goes to the marker of its colour
OBJECT_COLOURS = tuple((*rgba[:3], 1.0) for rgba in GOAL_COLOURS)


@dataclass(frozen=True)
class StackConfig(TaskConfig):
    """``n_objects`` boxes (1 to 5) placed at random in the object box (x, y) [m] with yaws in
    ``object_yaw_range``; the tower's xy in the goal box; every box centre and the tower at least
    ``min_separation`` [m] apart (xy)."""

    n_objects: int = 2
    object_low: tuple[float, float] = (-0.25, 0.1)
    object_high: tuple[float, float] = (0.25, 0.4)
    object_yaw_range: tuple[float, float] = (-np.pi / 4, np.pi / 4)
    goal_low: tuple[float, float] = (-0.2, 0.15)
    goal_high: tuple[float, float] = (0.2, 0.35)
    min_separation: float = 0.1

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.object_shape != "box":
            raise InvalidOptionError("object_shape", self.object_shape, "'box' (Stack stacks boxes)")
        if not isinstance(self.n_objects, (int, np.integer)) or isinstance(self.n_objects, bool) or \
                not 1 <= self.n_objects <= MAX_OBJECTS:
            raise InvalidOptionError("n_objects", self.n_objects, f"an integer from 1 to {MAX_OBJECTS}")
        check_object_and_goal_boxes(self)
        check_lengths("min_separation", [self.min_separation], 1, 0.0, 0.5, "distance [m]")


class Stack(Task):
    name = "stack"

    def __init__(self, config: StackConfig) -> None:
        super().__init__(config)
        self.goal_size = 3 * config.n_objects
        self._objects = tuple(self.object_spec(f"object{i + 1}", rgba=OBJECT_COLOURS[i])
                              for i in range(config.n_objects))
        self.names = tuple(o.name for o in self._objects)

    def objects(self) -> tuple[ObjectSpec, ...]:
        return self._objects

    @property
    def box_height(self) -> float:
        return 2.0 * self._objects[0].half_height()

    def sample(self, rng: np.random.Generator) -> TaskSample:
        c = self.config
        spots: list[np.ndarray] = []

        def free_spot(low, high, what: str) -> np.ndarray:
            for _ in range(1000):
                xy = rng.uniform(low, high)
                if all(np.linalg.norm(xy - s) >= c.min_separation for s in spots):
                    spots.append(xy)
                    return xy
            raise ManipEnvError(f"Stack found no place for {what} {c.min_separation} m from the others in "
                                f"{low}..{high}: widen object_low/object_high or lower min_separation")

        tower = free_spot(c.goal_low, c.goal_high, "the tower")
        objects = {}
        for spec in self._objects:
            pos, quat = self.sample_object_xy_quat(rng, c.object_low, c.object_high, c.object_yaw_range, spec)
            pos[:2] = free_spot(c.object_low, c.object_high, spec.name)
            objects[spec.name] = (pos, quat)
        h = self.box_height
        goal = np.concatenate([[tower[0], tower[1], TABLE_TOP + h * (i + 0.5)] for i in range(c.n_objects)])
        return TaskSample(goal, objects=objects)

    def achieved_goal(self, tcp_pos: np.ndarray, object_pos: dict[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([object_pos[name] for name in self.names])

    def object_distances(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        """[m] each box's distance to its goal point, vectorized over leading axes (last axis: boxes)."""
        diff = np.asarray(achieved) - np.asarray(desired)
        return np.linalg.norm(diff.reshape(diff.shape[:-1] + (self.config.n_objects, 3)), axis=-1)

    def goal_distance(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        return self.object_distances(achieved, desired).max(axis=-1)


register_task(Stack, StackConfig, env_id="manip_env/PandaStack-v0", max_episode_steps=200)
