"""stable-baselines3 on the batched vector env: ``make_sb3_vec_env(id, n)`` is an SB3 ``VecEnv``
whose envs step in threads (``manip_env.vector.PandaVectorEnv``); SAC, TQC and HER train on it."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import VecEnv

from manip_env.errors import InvalidOptionError, check_choice
from manip_env.vector import PandaVectorEnv, is_seed


class SB3VecEnv(VecEnv):
    """SB3's VecEnv API on a ``PandaVectorEnv`` made with ``autoreset_mode='SameStep'``: finished
    envs reset at once, their last observation in ``infos[i]["terminal_observation"]`` and
    ``infos[i]["TimeLimit.truncated"]`` set as SB3's ``DummyVecEnv`` does."""

    def __init__(self, venv: PandaVectorEnv) -> None:
        if venv.autoreset_mode != AutoresetMode.SAME_STEP:
            raise ValueError(f"SB3VecEnv needs a PandaVectorEnv with autoreset_mode 'SameStep', not "
                             f"{venv.autoreset_mode.value!r}")
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: np.ndarray | None = None

    def reset(self):
        seeds = [s if s is None else int(s) for s in self._seeds]
        options = self._options[0] if all(o == self._options[0] for o in self._options) else None
        obs, _ = self.venv.reset(seed=seeds, options=options or None)
        self.reset_infos = [dict(info) for info in self.venv.env_infos]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        obs, rewards, terminated, truncated, _ = self.venv.step(self._actions)
        infos = []
        for i in range(self.num_envs):
            final = self.venv.final[i]
            info = dict(final[1] if final is not None else self.venv.env_infos[i])
            info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            if final is not None:
                info["terminal_observation"] = final[0]
                self.reset_infos[i] = dict(self.venv.env_infos[i])
            infos.append(info)
        return obs, rewards.astype(np.float32), terminated | truncated, infos

    def close(self) -> None:
        self.venv.close()

    def _envs(self, indices) -> list:
        return [self.venv.envs[i] for i in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(env, attr_name) for env in self._envs(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for env in self._envs(indices):
            setattr(env, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return [getattr(env, method_name)(*method_args, **method_kwargs) for env in self._envs(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        return [False for _ in self._envs(indices)]  # the sub-envs are bare PandaEnvs

    def get_images(self):
        return [env.render() for env in self.venv.envs]


def make_sb3_vec_env(env_id: str, n_envs: int, seed: int | None = None, num_threads: int | None = None,
                     **env_kwargs: Any) -> SB3VecEnv:
    """``n_envs`` envs of ``env_id`` as one SB3 VecEnv (threads, one process); env i is seeded with
    ``seed + i`` at the first reset; ``env_kwargs`` as ``gym.make`` takes them."""
    import manip_env

    check_choice("env_id", env_id, tuple(manip_env.ENV_IDS))
    if seed is not None and not is_seed(seed):
        raise InvalidOptionError("seed", seed, "None or an int >= 0 (env i is seeded with seed + i)")
    spec = gym.spec(env_id)
    steps = env_kwargs.pop("max_episode_steps", spec.max_episode_steps)  # the id's, unless given
    venv = PandaVectorEnv(n_envs, max_episode_steps=steps, num_threads=num_threads,
                          autoreset_mode=AutoresetMode.SAME_STEP, **{**spec.kwargs, **env_kwargs})
    env = SB3VecEnv(venv)
    if seed is not None:
        env.seed(seed)
    return env
