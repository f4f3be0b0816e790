"""Batched vector envs: N PandaEnvs stepped in one process by a pool of threads.

``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` returns a
``PandaVectorEnv``. A step computes every env's controls in the calling thread, runs their
physics (``mj_step`` x substeps, which releases the GIL) in a pool of threads, then builds the
observations in the calling thread again: Python's parts never contend for the GIL. Every sub-env
is an ordinary ``PandaEnv``: with the same seeds the observations are bit for bit those of N
separate envs. ``manip_env.learning.sb3_vec`` adapts it to stable-baselines3
(HER included).
"""

from __future__ import annotations

import itertools
import os
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array

from manip_env.env import PandaEnv
from manip_env.errors import InvalidOptionError, check_choice

AUTORESET_MODES = {m.value: m for m in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED)}


ENV_MB = 6  # [MB] one PandaEnv's memory (measured: 5.4 MB each for 64 envs)


def max_envs() -> int:
    """How many envs fit into this machine's memory."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # no sysconf: no limit known
        return 2**31
    return max(1, total // (ENV_MB * 2**20))


def is_seed(seed) -> bool:
    """An int >= 0 (numpy's too; not a bool): what Gymnasium seeds with."""
    return isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and seed >= 0


class PandaVectorEnv(VectorEnv):
    """``num_envs`` PandaEnvs with the same arguments, their physics stepped by ``num_threads``
    threads (the calling one and a pool).

    Args:
        num_envs: how many envs (>= 1).
        max_episode_steps: truncate each episode after this many steps (``gym.make_vec`` passes
            the id's limit); None: no limit.
        num_threads: threads stepping the envs; None: one per CPU core, at most ``num_envs``.
        autoreset_mode: Gymnasium's ``AutoresetMode`` (or its value): 'NextStep' (the default, as
            ``SyncVectorEnv``: the step after an episode ends resets that env, ignoring its action),
            'SameStep' (reset at once; the last observation and info in ``infos["final_obs"]``,
            ``infos["final_info"]``) or 'Disabled' (reset finished envs yourself with
            ``reset(options={"reset_mask": mask})``).
        **env_kwargs: PandaEnv's arguments (``task``, ``control_mode``, ...; render_mode
            'rgb_array' or 'depth_array' only).
    """

    def __init__(self, num_envs: int, *, max_episode_steps: int | None = None, num_threads: int | None = None,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP, **env_kwargs: Any) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise InvalidOptionError("num_envs", num_envs, "a positive integer")
        if num_envs > (most := max_envs()):
            raise InvalidOptionError("num_envs", num_envs, f"at most {most}: each env takes about {ENV_MB} MB, and "
                                     f"this machine has {most * ENV_MB // 1024} GB")
        if num_threads is None:
            num_threads = min(int(num_envs), os.cpu_count() or 1)
        if isinstance(num_threads, bool) or not isinstance(num_threads, (int, np.integer)) or num_threads < 1:
            raise InvalidOptionError("num_threads", num_threads, "a positive integer or None (one per core)")
        if max_episode_steps is not None and (not isinstance(max_episode_steps, (int, np.integer))
                                              or max_episode_steps < 1):
            raise InvalidOptionError("max_episode_steps", max_episode_steps, "a positive integer or None")
        mode = autoreset_mode.value if isinstance(autoreset_mode, AutoresetMode) else autoreset_mode
        check_choice("autoreset_mode", mode, tuple(AUTORESET_MODES))
        check_choice("render_mode of a vector env", env_kwargs.get("render_mode"), (None, "rgb_array", "depth_array"))
        self.envs = [PandaEnv(**env_kwargs) for _ in range(int(num_envs))]
        self.num_envs = len(self.envs)
        self.autoreset_mode = AUTORESET_MODES[mode]
        self.max_episode_steps = max_episode_steps
        first = self.envs[0]
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(first.observation_space, self.num_envs)
        self.action_space = batch_space(first.action_space, self.num_envs)
        self.metadata = {**first.metadata, "autoreset_mode": self.autoreset_mode}
        self.render_mode = first.render_mode
        self.num_threads = min(int(num_threads), self.num_envs)
        self._pool = ThreadPoolExecutor(self.num_threads - 1, "panda-vec") if self.num_threads > 1 else None
        n = self.num_envs
        self._elapsed = np.zeros(n, dtype=np.int64)
        self._needs_reset = np.zeros(n, dtype=bool)
        self._was_reset = False  # step() before the first reset() raises, as a single env does
        self._obs: list[dict] = [{} for _ in range(n)]
        self._rewards = np.zeros(n)
        self._terminated = np.zeros(n, dtype=bool)
        self._truncated = np.zeros(n, dtype=bool)
        self.env_infos: list[dict] = [{} for _ in range(n)]  # each env's info of the last step or reset
        self.final: list[tuple[dict, dict] | None] = [None] * n  # SameStep: (last obs, last info) of ended episodes
        self._batch = create_empty_array(self.single_observation_space, n)

    # --- stepping ------------------------------------------------------------------------
    def _physics(self, live: list[int]) -> None:
        """mj_step of the envs in ``live`` on the calling thread and the pool's: each takes the next
        env not yet taken (balancing envs in contact, which step slower); the GIL is released inside."""
        envs = [self.envs[i] for i in live]
        taken = itertools.count()  # next() on it is atomic under the GIL

        def run() -> None:
            for k in iter(taken.__next__, None):
                if k >= len(envs):
                    return
                e = envs[k]
                mujoco.mj_step(e.model, e.data, nstep=e.n_substeps)

        helpers = [self._pool.submit(run) for _ in range(self.num_threads - 1)] \
            if self._pool is not None and len(envs) > 1 else []
        run()
        for f in helpers:
            f.result()

    def _reset_one(self, i: int, seed: int | None = None, options: dict | None = None) -> None:
        self._obs[i], self.env_infos[i] = self.envs[i].reset(seed=seed, options=options)
        self._elapsed[i] = 0

    def _finish_one(self, i: int) -> None:
        """Env i after its physics (as PandaEnv.step's end), with the time limit and SameStep autoreset."""
        obs, reward, terminated, truncated, info = self.envs[i]._finish_step()
        self._elapsed[i] += 1
        if self.max_episode_steps is not None and self._elapsed[i] >= self.max_episode_steps:
            truncated = True
        self._obs[i], self._rewards[i], self._terminated[i], self._truncated[i] = obs, reward, terminated, truncated
        self.env_infos[i] = info
        if (terminated or truncated) and self.autoreset_mode == AutoresetMode.SAME_STEP:
            self.final[i] = (obs, info)
            self._reset_one(i)

    def step(self, actions: Any):
        actions = np.asarray(actions)
        shape = (self.num_envs,) + self.single_action_space.shape
        if actions.shape != shape:
            raise ValueError(f"actions have shape {actions.shape}; {self.num_envs} envs expect {shape}")
        if not self._was_reset:
            raise gym.error.ResetNeeded("call reset() before step() (the envs have no state yet)")
        if self.autoreset_mode == AutoresetMode.DISABLED and self._needs_reset.any():
            raise gym.error.ResetNeeded(f"envs {np.flatnonzero(self._needs_reset).tolist()} ended: reset them with "
                                        "reset(options={'reset_mask': mask}) (autoreset_mode 'Disabled')")
        try:
            finite = np.isfinite(actions).reshape(self.num_envs, -1)
        except TypeError:  # object arrays (e.g. ints too large for a float)
            raise ValueError(f"actions of dtype {actions.dtype}: expected finite numbers, shape {shape}") from None
        if not finite.all():  # refused before any env moves (no half-applied step)
            bad = np.flatnonzero(~finite.all(1))
            raise ValueError(f"actions of env{'s' if len(bad) > 1 else ''} {bad.tolist()} have non-finite entries "
                             f"{np.flatnonzero(~finite[bad[0]]).tolist()} (env {bad[0]}); actions must be finite")
        live = [i for i in range(self.num_envs) if not self._needs_reset[i]]
        for i in live:  # controls in this thread (ee_delta's IK is Python), physics in the pool, then the rest
            self.envs[i]._apply_action(actions[i])
        self._physics(live)
        self.final = [None] * self.num_envs
        for i in range(self.num_envs):
            if self._needs_reset[i]:  # NextStep autoreset: this step only resets
                self._reset_one(i)
                self._rewards[i], self._terminated[i], self._truncated[i] = 0.0, False, False
            else:
                self._finish_one(i)
        self._needs_reset = self._terminated | self._truncated
        if self.autoreset_mode == AutoresetMode.SAME_STEP:
            self._needs_reset[:] = False
        return (self._observations(), self._rewards.copy(), self._terminated.copy(), self._truncated.copy(),
                self._infos())

    def _infos(self) -> dict[str, Any]:
        """Gymnasium's batched infos (``info[key]`` an array over envs, ``info["_key"]`` where set);
        keys every env has with a number are stacked at once, the rest go through ``_add_info``."""
        infos: dict[str, Any] = {}
        common = [k for k, v in self.env_infos[0].items() if isinstance(v, (bool, int, float, np.bool_, np.number))
                  and all(k in info for info in self.env_infos[1:])]
        mask = np.ones(self.num_envs, dtype=bool)
        for k in common:
            infos[k] = np.array([info[k] for info in self.env_infos])
            infos[f"_{k}"] = mask.copy()
        for i in range(self.num_envs):
            extra = {k: v for k, v in self.env_infos[i].items() if k not in infos}
            if self.final[i] is not None:
                extra = {"final_obs": self.final[i][0], "final_info": self.final[i][1], **extra}
            if extra:
                infos = self._add_info(infos, extra, i)
        return infos

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        """Reset every env (or those in ``options["reset_mask"]``); an int seed S seeds env i with S + i."""
        if seed is None or is_seed(seed):
            seeds = [None if seed is None else int(seed) + i for i in range(self.num_envs)]
        elif isinstance(seed, (list, tuple, np.ndarray)) and len(seed) == self.num_envs \
                and all(s is None or is_seed(s) for s in seed):
            seeds = list(seed)
        else:
            raise InvalidOptionError("seed", seed, f"None, an int >= 0 or a list of {self.num_envs} such seeds (or None)")
        if options is not None and not isinstance(options, dict):
            raise InvalidOptionError("options", options, "None or a dict (e.g. {'reset_mask': mask})")
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        mask = np.asarray(mask)
        if mask.dtype != np.bool_ or mask.shape != (self.num_envs,) or not mask.any():
            raise InvalidOptionError("options['reset_mask']", mask, f"a bool array of shape ({self.num_envs},) "
                                     "with at least one True")
        self._was_reset = True
        infos: dict[str, Any] = {}
        for i in np.flatnonzero(mask):
            self._reset_one(i, seeds[i], options or None)
            self._needs_reset[i] = self._terminated[i] = self._truncated[i] = False
            infos = self._add_info(infos, self.env_infos[i], i)
        return self._observations(), infos

    def _observations(self) -> dict[str, np.ndarray]:
        self._batch = concatenate(self.single_observation_space, self._obs, self._batch)
        return {k: v.copy() for k, v in self._batch.items()}

    # --- goals, attributes, rendering -------------------------------------------------------
    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """Rewards from goals alone, vectorized over leading axes (as each env's, for HER)."""
        return self.envs[0].compute_reward(achieved_goal, desired_goal, info)

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """Call (or read) attribute ``name`` of every env."""
        out = []
        for env in self.envs:
            attr = getattr(env, name)
            out.append(attr(*args, **kwargs) if callable(attr) else attr)
        return tuple(out)

    def get_attr(self, name: str) -> tuple[Any, ...]:
        return tuple(getattr(env, name) for env in self.envs)

    def set_attr(self, name: str, values: Any) -> None:
        if not isinstance(values, (list, tuple)):
            values = [values] * self.num_envs
        if len(values) != self.num_envs:
            raise InvalidOptionError("values", values, f"one value or a list of {self.num_envs}")
        for env, v in zip(self.envs, values):
            setattr(env, name, v)

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode to gym.make_vec")
            return None
        return tuple(env.render() for env in self.envs)

    def close_extras(self, **kwargs: Any) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        for env in self.envs:
            env.close()
