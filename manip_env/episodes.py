"""The episode loop that evaluation, rollouts, demonstration recording and DAgger share."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np


@dataclass
class Episode:
    """What one episode gave: its last ``info``, its return and its step count; with ``record``,
    every observation (the last one included), action, reward, termination and truncation."""

    info: dict
    ret: float = 0.0
    steps: int = 0
    observations: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    rewards: list = field(default_factory=list)
    terminations: list = field(default_factory=list)
    truncations: list = field(default_factory=list)
    reset_info: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        """The success at the last step, as Gymnasium-Robotics and panda-gym report it."""
        return bool(self.info.get("is_success", False))


def run_episode(env, act: Callable[[Any], np.ndarray], seed: int | None = None, *,
                reset: Callable[[int | None], Any] | None = None, record: bool = False,
                after_step: Callable[["Episode"], None] | None = None, max_steps: int | None = None,
                stop: Callable[[], bool] | None = None) -> Episode:
    """Reset ``env`` with ``seed`` (and the policy with ``reset(seed)``), then step ``act(obs)``
    until the episode terminates or is truncated (or after ``max_steps``, or once ``stop()`` says
    so after a step); ``after_step(episode)`` runs after every step (a video's render;
    ``episode.info`` is the step's)."""
    obs, info = env.reset(seed=seed)
    if reset is not None:
        reset(seed)
    ep = Episode(info, reset_info=info)
    if record:
        ep.observations.append(obs)
    done = False
    while not done and (max_steps is None or ep.steps < max_steps):
        action = act(obs)
        obs, reward, terminated, truncated, ep.info = env.step(action)
        ep.ret += float(reward)
        ep.steps += 1
        done = bool(terminated or truncated)
        if record:
            ep.observations.append(obs)
            ep.actions.append(action)
            ep.rewards.append(float(reward))
            ep.terminations.append(bool(terminated))
            ep.truncations.append(bool(truncated))
        if after_step is not None:
            after_step(ep)
        if stop is not None and stop():
            break
    return ep
