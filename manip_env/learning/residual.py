"""Residual RL on the planner (Silver et al. 2018): the env's action is the planner's action plus a
learned residual. The Dict observation and ``compute_reward`` are kept, so HER works unchanged."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from manip_env.errors import InvalidOptionError


class ResidualPlannerWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """``step(residual)`` applies ``clip(planner(obs) + scale * residual)`` to the wrapped env.

    Args:
        env: a PandaEnv (any wrapper of one) in a normalized mode ('ee_delta' or 'joint_delta').
        scale: the residual's share of the action range (0 < scale <= 1; the default 0.1, as
            ``manip-train``'s, was the best of 0.05-0.5 in the README's residual runs).
        policy_config: PlannerPolicy settings (the package's defaults when None).
        observe_planner_action: append the planner's action for this observation to
            ``observation["observation"]`` (the residual then sees what it corrects).
    """

    def __init__(self, env: gym.Env, scale: float = 0.1, policy_config: Any = None,
                 observe_planner_action: bool = False) -> None:
        from manip_env.policies import PlannerPolicy

        gym.utils.RecordConstructorArgs.__init__(self, scale=scale, policy_config=policy_config,
                                                 observe_planner_action=observe_planner_action)
        gym.Wrapper.__init__(self, env)
        if env.unwrapped.control_mode not in ("ee_delta", "ee_delta_yaw", "joint_delta"):
            raise InvalidOptionError("control_mode", env.unwrapped.control_mode, "ee_delta, ee_delta_yaw or joint_delta "
                                     "(normalized actions a residual can add to)")
        if not (np.isfinite(scale) and 0 < scale <= 1):
            raise InvalidOptionError("scale", scale, "a number in (0, 1]")
        self.scale = float(scale)
        self.planner = PlannerPolicy(env, policy_config)
        self.observe_planner_action = bool(observe_planner_action)
        self._base: np.ndarray | None = None  # the planner's action for the last observation
        self.action_space = env.action_space
        if self.observe_planner_action:
            inner = env.observation_space["observation"]
            n = self.action_space.shape[0]
            self.observation_space = gym.spaces.Dict({
                **env.observation_space.spaces,
                "observation": gym.spaces.Box(np.concatenate([inner.low, -np.ones(n)]),
                                              np.concatenate([inner.high, np.ones(n)]), dtype=inner.dtype)})

    def _observe(self, obs: dict) -> dict:
        self._base = np.asarray(self.planner(obs), dtype=np.float64)
        if not self.observe_planner_action:
            return obs
        shown = np.concatenate([obs["observation"], self._base]).astype(obs["observation"].dtype)
        return {**obs, "observation": shown}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.planner.reset(seed=seed)
        return self._observe(obs), info

    def planner_action(self) -> np.ndarray:
        """The planner's action for the last observation (what ``step`` adds the residual to)."""
        return self._base

    def step(self, action):
        base = self._base
        a = np.clip(base + self.scale * np.asarray(action, dtype=np.float64), self.action_space.low,
                    self.action_space.high)
        obs, reward, terminated, truncated, info = self.env.step(a.astype(self.action_space.dtype))
        info = {**info, "planner_action": base}
        return self._observe(obs), reward, terminated, truncated, info

    def compute_reward(self, achieved_goal, desired_goal, info):
        return self.env.unwrapped.compute_reward(achieved_goal, desired_goal, info)
