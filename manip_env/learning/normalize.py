"""Observation standardization inside an SB3 policy: a features extractor with fixed per-entry
means and scales (from demonstrations), saved and loaded with the model. For tasks with an
object it also feeds the offsets object - TCP, goal - object and goal - TCP, per object and its
goal point for tasks with several (Fetch observes the first as ``object_rel_pos``): a grasp needs
millimetres, which a network finds hard to get from differences of two standardized absolute
positions."""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from manip_env.observation import OBJECT, OBJECT_SIZE, OBJECT_STATIC, ROBOT_SIZE, TCP


def relative_features(observation, desired_goal, objects: int = 1):
    """[object - TCP, goal - object, goal - TCP] for each of the first ``objects`` objects and its
    goal point, along the last axis (numpy arrays or torch tensors)."""
    tcp, parts = observation[..., TCP], []
    for i in range(objects):
        start = OBJECT.start + i * OBJECT_SIZE
        obj, goal = observation[..., start:start + 3], desired_goal[..., 3 * i:3 * i + 3]
        parts += [obj - tcp, goal - obj, goal - tcp]
    return torch.cat(parts, -1) if isinstance(observation, torch.Tensor) else np.concatenate(parts, -1)


def goal_objects(n_observation: int, n_goal: int) -> int:
    """How many objects have a goal point: one per 3 goal entries whose object block the
    observation holds (0 for Reach, whose goal is the TCP's)."""
    return int(min(n_goal // 3, max(0, (n_observation - ROBOT_SIZE) // OBJECT_SIZE)))


class StandardizedDictExtractor(BaseFeaturesExtractor):
    """Concatenates the Dict observation's entries (in ``keys`` order), plus the relative offsets
    when ``relative``, as (x - mean) / std."""

    def __init__(self, observation_space: spaces.Dict, mean: dict, std: dict, relative: bool = False,
                 objects: int = 1) -> None:
        keys = sorted(observation_space.spaces)
        dim = sum(int(np.prod(observation_space[k].shape)) for k in keys) + (9 * objects if relative else 0)
        super().__init__(observation_space, features_dim=dim)
        self.keys, self.relative, self.objects = keys, relative, objects
        names = keys + (["relative"] if relative else [])
        self.register_buffer("mean", torch.as_tensor(np.concatenate([np.ravel(mean[k]) for k in names]),
                                                     dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(np.concatenate([np.ravel(std[k]) for k in names]),
                                                    dtype=torch.float32))

    def forward(self, obs: dict) -> torch.Tensor:
        parts = [obs[k].flatten(1) for k in self.keys]
        if self.relative:
            parts.append(relative_features(obs["observation"], obs["desired_goal"], self.objects))
        return (torch.cat(parts, dim=1) - self.mean) / self.std


def standardizer_kwargs(obs: dict[str, np.ndarray], relative: bool | None = None) -> dict:
    """policy_kwargs that standardize observations by the statistics of ``obs`` (arrays by key);
    ``relative`` (default: whether the observation has an object) adds the relative offsets."""
    if relative is None:
        relative = obs["observation"].shape[-1] >= OBJECT_STATIC.stop
    objects = max(1, goal_objects(obs["observation"].shape[-1], obs["desired_goal"].shape[-1]))
    stats = dict(obs)
    if relative:
        stats["relative"] = relative_features(obs["observation"], obs["desired_goal"], objects)
    mean = {k: v.mean(axis=0).tolist() for k, v in stats.items()}
    std = {k: np.maximum(v.std(axis=0), 1e-3).tolist() for k, v in stats.items()}  # constant entries stay finite
    return {"features_extractor_class": StandardizedDictExtractor,
            "features_extractor_kwargs": {"mean": mean, "std": std, "relative": relative, "objects": objects},
            "share_features_extractor": False}
