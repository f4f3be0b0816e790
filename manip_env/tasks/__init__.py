"""Tasks of PandaEnv, by name: each file holds a task and its registration (``register_task``)."""

from manip_env.tasks.base import (
    ENV_IDS,
    OBJECT_SHAPES,
    REWARD_TYPES,
    TASKS,
    Task,
    TaskConfig,
    TaskSample,
    register_task,
)
from manip_env.tasks.pick import Pick, PickConfig
from manip_env.tasks.pick_and_place import (
    PickAndPlace,
    PickAndPlaceConfig,
    PickAndPlaceObstacle,
    PickAndPlaceObstacleConfig,
)
from manip_env.tasks.push import Push, PushConfig
from manip_env.tasks.reach import Reach, ReachConfig
from manip_env.tasks.stack import Stack, StackConfig

__all__ = ["ENV_IDS", "OBJECT_SHAPES", "REWARD_TYPES", "TASKS", "Task", "TaskConfig", "TaskSample", "register_task",
           "Pick", "PickConfig", "PickAndPlace", "PickAndPlaceConfig", "PickAndPlaceObstacle",
           "PickAndPlaceObstacleConfig", "Push", "PushConfig", "Reach", "ReachConfig", "Stack",
           "StackConfig"]
