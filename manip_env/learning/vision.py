"""Camera policies: a features extractor for image observations (``obs_mode`` 'rgb', 'depth',
'rgbd') plus proprioception and the goal, trained by behaviour cloning and DAgger from the planner.

Each camera has its own small convolutional encoder ending in a spatial softmax (the expected
image position of each of its feature maps, Levine et al. 2016: what a grasp needs is where
things are); in training mode the images are shifted at random by up to ``shift`` pixels (pad and
crop, as DrQ). The vector part (``proprio``, ``desired_goal``) is standardized by the
demonstrations' statistics. ``achieved_goal`` (the object's position, which HER needs) is never
read: a camera policy sees the object only through its cameras.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

VECTOR_KEYS = ("proprio", "desired_goal")  # what a camera policy reads besides its images


def image_entries(observation_space: spaces.Dict) -> list[str]:
    """The image entries of a camera observation (``{camera}_rgb``, ``{camera}_depth``), sorted."""
    return sorted(k for k in observation_space.spaces if k.endswith(("_rgb", "_depth")))


def is_camera_space(observation_space) -> bool:
    """Whether an observation space is a camera env's (it has image entries and ``proprio``)."""
    return isinstance(observation_space, spaces.Dict) and "proprio" in observation_space.spaces \
        and bool(image_entries(observation_space))


class SpatialSoftmax(nn.Module):
    """(B, C, H, W) feature maps -> (B, 2C): each map's softmax-weighted mean pixel position in [-1, 1]."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        p = torch.softmax(x.reshape(b, c, h * w), dim=-1).reshape(b, c, h, w)
        ys = torch.linspace(-1.0, 1.0, h, device=x.device)
        xs = torch.linspace(-1.0, 1.0, w, device=x.device)
        return torch.cat([(p.sum(2) * xs).sum(-1), (p.sum(3) * ys).sum(-1)], dim=1)


def random_shift(x: torch.Tensor, pad: int) -> torch.Tensor:
    """Each image of a (B, C, H, W) batch shifted by an integer offset in [-pad, pad] pixels per
    axis, the border replicated (DrQ's augmentation; torch's global generator)."""
    b, _, h, w = x.shape
    padded = nn.functional.pad(x, (pad, pad, pad, pad), mode="replicate")
    dx, dy = torch.randint(0, 2 * pad + 1, (2, b)).tolist()
    return torch.stack([padded[i, :, dy[i]:dy[i] + h, dx[i]:dx[i] + w] for i in range(b)])


def _encoder(channels: int, maps: int) -> nn.Sequential:
    """84 px -> 16 x 16 feature maps -> their spatial softmax (cheap on a CPU: ~55 ms forward and
    backward for 64 images on one core)."""
    return nn.Sequential(nn.Conv2d(channels, 16, 8, stride=4), nn.ReLU(),
                         nn.Conv2d(16, 32, 3, stride=1), nn.ReLU(),
                         nn.Conv2d(32, maps, 3, stride=1), SpatialSoftmax())


class CameraExtractor(BaseFeaturesExtractor):
    """Features of a camera observation: per image entry a CNN with a spatial softmax (``maps``
    keypoints, 2 numbers each), beside the standardized ``proprio`` and ``desired_goal`` and the
    goal's offset from the TCP. Images come channel-first (SB3 transposes uint8 images) or
    channel-last (depth), uint8 ones already scaled to [0, 1] by SB3."""

    def __init__(self, observation_space: spaces.Dict, mean: list, std: list, maps: int = 32,
                 shift: int = 4) -> None:
        keys = image_entries(observation_space)
        vector = sum(int(np.prod(observation_space[k].shape)) for k in VECTOR_KEYS) + 3
        super().__init__(observation_space, features_dim=2 * maps * len(keys) + vector)
        self.keys, self.shift = keys, shift
        self.channels_last = {k: observation_space[k].shape[-1] in (1, 3, 4) and observation_space[k].shape[0] > 4
                              for k in keys}
        self.encoders = nn.ModuleDict({
            k: _encoder(observation_space[k].shape[-1 if self.channels_last[k] else 0], maps) for k in keys})
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))

    def forward(self, obs: dict) -> torch.Tensor:
        parts = []
        for k in self.keys:
            x = obs[k].float()
            if self.channels_last[k]:
                x = x.permute(0, 3, 1, 2)
            if self.training and self.shift:
                x = random_shift(x, self.shift)
            parts.append(self.encoders[k](x))
        parts.append((vector_features(obs) - self.mean) / self.std)
        return torch.cat(parts, dim=1)


def vector_features(obs: dict):
    """[proprio, desired_goal, desired_goal's first point - TCP] along the last axis (numpy or torch)."""
    from manip_env.observation import TCP

    proprio, goal = obs["proprio"], obs["desired_goal"]
    parts = [proprio, goal, goal[..., :3] - proprio[..., TCP]]
    if isinstance(proprio, torch.Tensor):
        return torch.cat([p.float() for p in parts], -1)
    return np.concatenate(parts, -1)


def camera_policy_kwargs(obs: dict[str, np.ndarray]) -> dict:
    """SB3 policy_kwargs of a camera policy whose vector inputs are standardized by the statistics
    of ``obs`` (demonstrations' observations, arrays by key)."""
    v = vector_features(obs)
    return {"features_extractor_class": CameraExtractor,
            "features_extractor_kwargs": {"mean": v.mean(0).tolist(), "std": np.maximum(v.std(0), 1e-3).tolist()},
            "share_features_extractor": False}
