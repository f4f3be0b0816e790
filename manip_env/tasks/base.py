"""Task base: what a task samples at reset, its goal, reward and success."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manip_env.errors import InvalidOptionError, check_choice, check_lengths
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


class Task:
    """A task: scene content, reset sampling, goals, reward terms and success."""

    name = "task"
    has_object = True
    config: TaskConfig

    def __init__(self, config: TaskConfig) -> None:
        self.config = config

    # --- scene -------------------------------------------------------------------------
    def object_spec(self) -> ObjectSpec:
        size, quat = DEFAULT_OBJECTS[self.config.object_shape]
        size = tuple(self.config.object_size) if self.config.object_size is not None else size
        return ObjectSpec("object", self.config.object_shape, size, pos=(0.0, 0.3, 0.7), quat=quat,
                          mass=self.config.object_mass)

    def scene_spec(self) -> SceneSpec:
        return SceneSpec(objects=(self.object_spec(),) if self.has_object else ())

    def object_rest_height(self) -> float:
        spec = self.object_spec()
        if spec.shape == "capsule":  # lying on its side
            return TABLE_TOP + spec.size[1]
        return TABLE_TOP + spec.half_height()

    # --- episode -----------------------------------------------------------------------
    def sample(self, rng: np.random.Generator) -> dict[str, np.ndarray]:  # pragma: no cover
        """Initial object pose ('object_pos', 'object_quat'), 'goal', optional 'obstacle_pos'."""
        raise NotImplementedError

    def achieved_goal(self, tcp_pos: np.ndarray, object_pos: np.ndarray | None) -> np.ndarray:
        return object_pos.copy()

    # --- reward ------------------------------------------------------------------------
    def goal_distance(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        return np.linalg.norm(np.asarray(achieved) - np.asarray(desired), axis=-1)

    def is_success(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        return self.goal_distance(achieved, desired) < self.config.success_threshold

    def compute_reward(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        d = self.goal_distance(achieved, desired)
        if self.config.reward_type == "sparse":
            return -(d >= self.config.success_threshold).astype(np.float64)
        return -d

    @property
    def reward_term_names(self) -> tuple[str, ...]:
        """The info keys whose values add up to the reward."""
        return ("success",) if self.config.reward_type == "sparse" else ("goal_distance_penalty",)

    def reward_terms(self, distance: float) -> dict[str, float]:
        """Named reward terms at a goal distance [m]; their sum is the reward."""
        if self.config.reward_type == "sparse":
            return {"success": -float(distance >= self.config.success_threshold)}
        return {"goal_distance_penalty": -distance}

    def sample_object_xy_quat(self, rng: np.random.Generator, low: tuple, high: tuple,
                              yaw_range: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        xy = rng.uniform(low, high)
        base_quat = np.asarray(self.object_spec().quat)
        quat = quat_mul(yaw_quat(rng.uniform(*yaw_range)), base_quat)
        return np.array([xy[0], xy[1], self.object_rest_height()]), quat
