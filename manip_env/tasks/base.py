"""Task base: what a task adds to the scene (its objects and obstacles), what it samples at reset,
its part of the observation, its goal, reward and success; and the registry of tasks and env ids.

A task is one unit: a file with its config dataclass, its :class:`Task` subclass and a
:func:`register_task` call (the env id, its step limit). ``PandaEnv`` composes the robot and a
task: it writes the robot's entries of the observation and each of the task's objects' blocks
(``Task.layout``), places what ``Task.sample`` returns and asks the task for goals, reward and success.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from manip_env.errors import InvalidOptionError, ManipEnvError, check_choice, check_lengths
from manip_env.observation import Layout
from manip_env.scene import MASS_RANGE, SIZE_RANGE, ObjectSpec, SceneSpec

OBJECT_SHAPES = ("box", "cylinder", "capsule")
REWARD_TYPES = ("sparse", "dense")
TABLE_TOP = 0.65  # [m]

# Default object of each shape: full sizes as ObjectSpec takes them, and a resting orientation.
DEFAULT_OBJECTS: dict[str, tuple[tuple[float, ...], tuple[float, float, float, float]]] = {
    "box": ((0.05, 0.05, 0.05), (1.0, 0.0, 0.0, 0.0)),
    "cylinder": ((0.06, 0.025), (1.0, 0.0, 0.0, 0.0)),  # standing upright
    "capsule": ((0.06, 0.02), (np.sqrt(0.5), 0.0, np.sqrt(0.5), 0.0)),  # lying, axis along world x
}


def check_range(name: str, low: tuple[float, ...], high: tuple[float, ...]) -> None:
    try:
        lo, hi = np.asarray(low, float), np.asarray(high, float)
    except (TypeError, ValueError):
        lo = hi = np.full(2, np.nan)
    if lo.ndim != 1 or lo.shape != hi.shape or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) \
            or np.any(lo > hi):
        raise InvalidOptionError(name, (low, high), "finite (low, high) of equal length with low <= high")


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


@dataclass(frozen=True)
class TaskConfig:
    """Settings shared by all tasks; each task adds its own ranges.

    Attributes:
        reward_type: 'sparse' (-1 until success, then 0) or 'dense' (minus the goal distance [m]).
        success_threshold: goal distance that counts as success [m].
        object_shape: 'box', 'cylinder' or 'capsule'.
        object_mass: [kg].
        object_size: full lengths [m] replacing the shape's default (box: 3, cylinder and capsule:
            length and radius).
    """

    reward_type: str = "sparse"
    success_threshold: float = 0.05
    object_shape: str = "box"
    object_mass: float = 0.1
    object_size: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        check_choice("reward_type", self.reward_type, REWARD_TYPES)
        check_choice("object_shape", self.object_shape, OBJECT_SHAPES)
        check_lengths("success_threshold", [self.success_threshold], 1, 1e-4, 1e3, "distance [m]")
        check_lengths("object_mass", [self.object_mass], 1, *MASS_RANGE, "mass [kg]")
        if self.object_size is not None:
            check_lengths("object_size", self.object_size, 3 if self.object_shape == "box" else 2, *SIZE_RANGE,
                          "full lengths [m] (box: x, y, z; cylinder and capsule: length, radius)")


@dataclass
class TaskSample:
    """What a task draws at reset: each free object's pose (position [m], quaternion (w, x, y, z)),
    each obstacle's position [m] and the goal (``Task.goal_size`` entries)."""

    goal: np.ndarray
    objects: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    obstacles: dict[str, np.ndarray] = field(default_factory=dict)


class Task:
    """A task: the objects and obstacles it adds, reset sampling, goals, reward terms and success.

    Subclasses set ``name`` and implement ``sample``; a task with other objects than the config's
    one object (named 'object') overrides ``objects``, one with obstacles ``obstacles``; a goal of
    several points (``goal_size`` 3 per point) overrides ``achieved_goal`` and ``goal_distance``.
    """

    name = "task"
    goal_size = 3  # entries of achieved_goal and desired_goal: 3 per goal point [m]
    config: TaskConfig

    def __init__(self, config: TaskConfig) -> None:
        self.config = config

    # --- scene -------------------------------------------------------------------------
    def object_spec(self, name: str = "object", **changes) -> ObjectSpec:
        """The config's object (shape, size, mass) under ``name``."""
        size, quat = DEFAULT_OBJECTS[self.config.object_shape]
        size = tuple(self.config.object_size) if self.config.object_size is not None else size
        spec = dict(pos=(0.0, 0.3, 0.7), quat=quat, mass=self.config.object_mass)
        return ObjectSpec(name, self.config.object_shape, size, **{**spec, **changes})

    def objects(self) -> tuple[ObjectSpec, ...]:
        """The free objects the task adds, in the order of their observation blocks."""
        return (self.object_spec(),)

    def obstacles(self) -> tuple[ObjectSpec, ...]:
        """The fixed obstacles the task adds (placed by ``sample`` at each reset)."""
        return ()

    @property
    def has_object(self) -> bool:
        return bool(self.objects())

    def scene_spec(self) -> SceneSpec:
        return SceneSpec(objects=self.objects(), obstacles=self.obstacles())

    def layout(self) -> Layout:
        """The task's part of the observation: one named block per object and obstacle."""
        return Layout.of(tuple(o.name for o in self.objects()), tuple(o.name for o in self.obstacles()))

    @staticmethod
    def rest_height(spec: ObjectSpec) -> float:
        """[m] the height of an object's centre resting on the table in its default orientation."""
        if spec.shape == "capsule":  # lying on its side
            return TABLE_TOP + spec.size[1]
        return TABLE_TOP + spec.half_height()

    def object_rest_height(self) -> float:
        return self.rest_height(self.object_spec())

    # --- episode -----------------------------------------------------------------------
    def sample(self, rng: np.random.Generator) -> TaskSample:  # pragma: no cover
        """The objects' initial poses, the obstacles' positions and the goal."""
        raise NotImplementedError

    def achieved_goal(self, tcp_pos: np.ndarray, object_pos: dict[str, np.ndarray]) -> np.ndarray:
        """The achieved goal from the TCP and the objects' positions [m] (by name)."""
        return object_pos["object"].copy()

    # --- reward ------------------------------------------------------------------------
    def goal_distance(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        """[m] distance to the goal, vectorized over leading axes."""
        return np.linalg.norm(np.asarray(achieved) - np.asarray(desired), axis=-1)

    def step_distance(self, achieved: np.ndarray, desired: np.ndarray) -> float:
        """``goal_distance`` of one pair of goals as a float (the env's per-step path)."""
        diff = achieved - desired
        return math.sqrt(diff @ diff) if self.goal_size == 3 else float(self.goal_distance(achieved, desired))

    def is_success(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        return self.goal_distance(achieved, desired) < self.config.success_threshold

    def compute_reward(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        d = self.goal_distance(achieved, desired)
        if self.config.reward_type == "sparse":
            return -(~(d < self.config.success_threshold)).astype(np.float64)
        return -d

    @property
    def reward_term_names(self) -> tuple[str, ...]:
        """The info keys whose values add up to the reward."""
        return ("success_penalty",) if self.config.reward_type == "sparse" else ("goal_distance_penalty",)

    def reward_terms(self, distance: float) -> dict[str, float]:
        """Named reward terms at a goal distance [m]; their sum is the reward."""
        if self.config.reward_type == "sparse":
            return {"success_penalty": -float(not distance < self.config.success_threshold)}
        return {"goal_distance_penalty": -distance}

    def sample_object_xy_quat(self, rng: np.random.Generator, low: tuple, high: tuple,
                              yaw_range: tuple[float, float],
                              spec: ObjectSpec | None = None) -> tuple[np.ndarray, np.ndarray]:
        """A resting pose of ``spec`` (the config's object by default): x, y uniform in the box,
        turned about the vertical by a yaw uniform in ``yaw_range``."""
        spec = spec or self.object_spec()
        xy = rng.uniform(low, high)
        quat = quat_mul(yaw_quat(rng.uniform(*yaw_range)), np.asarray(spec.quat))
        return np.array([xy[0], xy[1], self.rest_height(spec)]), quat


# --- registry ------------------------------------------------------------------------------
TASKS: dict[str, tuple[type[Task], type[TaskConfig]]] = {}
ENV_IDS: dict[str, tuple[str, int]] = {}  # env id -> (task name, max_episode_steps)


def register_task(task_cls: type[Task], config_cls: type[TaskConfig], *, env_id: str,
                  max_episode_steps: int) -> None:
    """Make a task known to PandaEnv (``PandaEnv(task=task_cls.name)``) and register its Gymnasium id
    (``gym.make(env_id)``, ``gym.make_vec(env_id, vectorization_mode="vector_entry_point")``)."""
    import gymnasium as gym

    if not (isinstance(task_cls, type) and issubclass(task_cls, Task)) or task_cls.name == Task.name:
        raise ManipEnvError(f"register_task takes a Task subclass with its own name, not {task_cls!r}")
    if not (isinstance(config_cls, type) and issubclass(config_cls, TaskConfig)):
        raise ManipEnvError(f"register_task takes a TaskConfig subclass as the config, not {config_cls!r}")
    known = TASKS.get(task_cls.name)
    if known is not None and known != (task_cls, config_cls):
        raise ManipEnvError(f"a task named {task_cls.name!r} is registered already ({known[0].__module__})")
    TASKS[task_cls.name] = (task_cls, config_cls)
    ENV_IDS[env_id] = (task_cls.name, int(max_episode_steps))
    if env_id not in gym.registry:
        gym.register(id=env_id, entry_point="manip_env.env:PandaEnv", kwargs={"task": task_cls.name},
                     max_episode_steps=int(max_episode_steps), vector_entry_point="manip_env.vector:PandaVectorEnv")
