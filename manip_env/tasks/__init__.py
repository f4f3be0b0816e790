"""Tasks of PandaEnv, by name."""

from manip_env.tasks.base import OBJECT_SHAPES, REWARD_TYPES, Task, TaskConfig
from manip_env.tasks.pick import Pick, PickConfig
from manip_env.tasks.pick_and_place import (
                                            PickAndPlace,
                                            PickAndPlaceConfig,
                                            PickAndPlaceObstacle,
                                            PickAndPlaceObstacleConfig,
)
from manip_env.tasks.push import Push, PushConfig
from manip_env.tasks.reach import Reach, ReachConfig

TASKS: dict[str, tuple[type[Task], type[TaskConfig]]] = {
    "reach": (Reach, ReachConfig),
    "pick": (Pick, PickConfig),
    "pick_and_place": (PickAndPlace, PickAndPlaceConfig),
    "push": (Push, PushConfig),
    "pick_and_place_obstacle": (PickAndPlaceObstacle, PickAndPlaceObstacleConfig),
}

__all__ = ["OBJECT_SHAPES", "REWARD_TYPES", "TASKS", "Task", "TaskConfig", "Pick", "PickConfig", "PickAndPlace",
           "PickAndPlaceConfig", "PickAndPlaceObstacle", "PickAndPlaceObstacleConfig", "Push", "PushConfig",
           "Reach", "ReachConfig"]
