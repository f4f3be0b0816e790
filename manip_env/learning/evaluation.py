"""Evaluation of policies on held-out seeds, and a training callback that records learning curves."""

from __future__ import annotations

import time
from typing import Callable

import gymnasium as gym
import numpy as np

from manip_env.errors import ManipEnvError

EVAL_SEED = 1_000_000  # evaluation episodes use seeds EVAL_SEED + i: no training run resets with these


def evaluate(env: gym.Env, act: Callable[[dict], np.ndarray], episodes: int, seed: int = EVAL_SEED,
             reset: Callable[[int], None] | None = None, returns: list | None = None) -> float:
    """Success rate of ``act`` over ``episodes`` episodes with seeds seed, seed + 1, ... (the
    success at the episode's last step, as Gymnasium-Robotics and panda-gym report it); each
    episode's return is appended to ``returns`` when given."""
    from manip_env.episodes import run_episode

    if episodes < 1:
        raise ManipEnvError(f"episodes {episodes}: evaluate at least one episode")
    wins = 0
    for i in range(episodes):
        ep = run_episode(env, act, seed + i, reset=reset)
        wins += ep.success
        if returns is not None:
            returns.append(ep.ret)
    return wins / episodes


def sb3_callback(eval_env: gym.Env, every: int, episodes: int, curve: list, t0: float | None = None):
    """An SB3 callback appending (env steps, wall seconds, success rate) to ``curve`` every
    ``every`` env steps (deterministic actions, seeds EVAL_SEED + i; the eval time not counted)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class _Curve(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next_at, self.t0, self.eval_time = every, t0, 0.0

        def _on_training_start(self) -> None:
            if self.t0 is None:
                self.t0 = time.perf_counter()

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_at:
                self.next_at += every
                t = time.perf_counter()
                rate = evaluate(eval_env, lambda o: self.model.predict(o, deterministic=True)[0], episodes)
                self.eval_time += time.perf_counter() - t
                curve.append((self.num_timesteps, time.perf_counter() - self.t0 - self.eval_time, rate))
            return True

    return _Curve()


SELECT_SEED = 2_000_000  # model-selection episodes: seeds no training reset and no held-out evaluation uses


class BestOfEvaluations:
    """Model selection during RL, as SB3's EvalCallback keeps ``best_model``: the policy's success
    over ``episodes`` deterministic episodes on seeds SELECT_SEED + i (the same set each time, not
    the held-out ones), measured by ``evaluate_now`` and every ``every`` env steps by ``callback()``
    (printed with ``verbose``); ``restore`` puts the best policy seen (the earliest of equals) back
    into the model."""

    def __init__(self, env: gym.Env, every: int, episodes: int, verbose: int = 0) -> None:
        if every < 1 or episodes < 1:
            raise ManipEnvError(f"model selection every {every} steps over {episodes} episodes: both must be >= 1")
        self.env, self.every, self.episodes, self.verbose = env, every, episodes, verbose
        self.curve: list[tuple[int, float]] = []  # (env steps, success rate)
        self.best_rate, self.best_state, self.best_steps = -1.0, None, 0

    def evaluate_now(self, model) -> float:
        import copy

        rate = evaluate(self.env, lambda o: model.predict(o, deterministic=True)[0], self.episodes, SELECT_SEED)
        self.curve.append((int(model.num_timesteps), rate))
        if self.verbose:
            print(f"model selection: {rate:.0%} of {self.episodes} episodes after {model.num_timesteps} env steps", flush=True)
        if rate > self.best_rate:
            self.best_rate, self.best_steps = rate, int(model.num_timesteps)
            self.best_state = copy.deepcopy(model.policy.state_dict())
        return rate

    def restore(self, model) -> None:
        if self.best_state is not None:
            model.policy.load_state_dict(self.best_state)

    def callback(self):
        from stable_baselines3.common.callbacks import BaseCallback

        outer = self

        class _Select(BaseCallback):
            def _on_training_start(self) -> None:
                self.next_at = self.num_timesteps + outer.every

            def _on_step(self) -> bool:
                if self.num_timesteps >= self.next_at:
                    self.next_at += outer.every
                    self.logger.record("eval/selection_success", outer.evaluate_now(self.model))
                return True

        return _Select()
