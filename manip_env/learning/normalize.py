"""Observation standardization inside an SB3 policy: a features extractor with fixed per-entry
means and scales (from demonstrations), saved and loaded with the model."""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor


class StandardizedDictExtractor(BaseFeaturesExtractor):
    """Concatenates the Dict observation's entries (in ``keys`` order) as (x - mean) / std."""

    def __init__(self, observation_space: spaces.Dict, mean: dict, std: dict) -> None:
        keys = sorted(observation_space.spaces)
        dim = sum(int(np.prod(observation_space[k].shape)) for k in keys)
        super().__init__(observation_space, features_dim=dim)
        self.keys = keys
        self.register_buffer("mean", torch.as_tensor(np.concatenate([np.ravel(mean[k]) for k in keys]),
                                                     dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(np.concatenate([np.ravel(std[k]) for k in keys]),
                                                    dtype=torch.float32))

    def forward(self, obs: dict) -> torch.Tensor:
        x = torch.cat([obs[k].flatten(1) for k in self.keys], dim=1)
        return (x - self.mean) / self.std


def standardizer_kwargs(obs: dict[str, np.ndarray]) -> dict:
    """policy_kwargs that standardize observations by the statistics of ``obs`` (arrays by key)."""
    mean = {k: v.mean(axis=0).tolist() for k, v in obs.items()}
    std = {k: np.maximum(v.std(axis=0), 1e-3).tolist() for k, v in obs.items()}  # constant entries stay finite
    return {"features_extractor_class": StandardizedDictExtractor,
            "features_extractor_kwargs": {"mean": mean, "std": std}, "share_features_extractor": False}
