"""Off-policy RL with HER (SB3's SAC, sb3-contrib's TQC): settings from the zoo files, training
within a step and wall-time budget, saved models that every evaluation path loads."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import yaml

from manip_env.errors import ManipEnvError, check_choice

ALGOS = ("sac", "tqc")
CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"


def algo_class(algo: str):
    check_choice("algo", algo, ALGOS)
    if algo == "sac":
        from stable_baselines3 import SAC

        return SAC
    from sb3_contrib import TQC

    return TQC


def zoo_hyperparams(algo: str, env_id: str, path: str | Path | None = None) -> dict[str, Any]:
    """The zoo-format hyperparameters of ``env_id`` (``configs/rl/<algo>.yml`` in the package),
    as keyword arguments of the SB3 class: the strings the zoo evaluates become objects,
    ``n_timesteps`` and the zoo-only keys are dropped."""
    from stable_baselines3 import HerReplayBuffer

    path = Path(path) if path is not None else CONFIG_DIR / "rl" / f"{algo}.yml"
    if not path.exists():
        raise ManipEnvError(f"hyperparameter file {path} does not exist")
    table = yaml.safe_load(path.read_text())
    check_choice(f"env id in {path}", env_id, tuple(table))
    hp = dict(table[env_id])
    for key in ("n_timesteps", "env_wrapper", "normalize", "n_envs", "frame_stack", "callback"):
        hp.pop(key, None)
    for key in ("replay_buffer_kwargs", "policy_kwargs"):
        if isinstance(hp.get(key), str):
            hp[key] = eval(hp[key], {"dict": dict})  # the zoo's own convention: "dict(...)"
    if hp.get("replay_buffer_class") == "HerReplayBuffer":
        hp["replay_buffer_class"] = HerReplayBuffer
    return hp


def sb3_defaults(algo: str) -> dict[str, Any]:
    """SB3's defaults with HER (future, 4 sampled goals), as a new user writes it."""
    from stable_baselines3 import HerReplayBuffer

    return {"policy": "MultiInputPolicy", "replay_buffer_class": HerReplayBuffer,
            "replay_buffer_kwargs": {"goal_selection_strategy": "future", "n_sampled_goal": 4}}


def wall_clock_budget(seconds: float):
    """An SB3 callback that stops training after ``seconds`` of wall time."""
    from stable_baselines3.common.callbacks import BaseCallback

    class _Stop(BaseCallback):
        def _on_training_start(self) -> None:
            self.deadline = time.perf_counter() + seconds

        def _on_step(self) -> bool:
            return time.perf_counter() < self.deadline

    return _Stop()


def make_model(algo: str, env: gym.Env, hyperparams: dict[str, Any], seed: int, verbose: int = 0):
    """An SB3 model on ``env`` from hyperparameters (``policy`` included)."""
    hp = dict(hyperparams)
    policy = hp.pop("policy", "MultiInputPolicy")
    return algo_class(algo)(policy, env, seed=seed, verbose=verbose, **hp)


def saved_algo(path: str | Path) -> str:
    """'sac' or 'tqc': the algorithm whose policy class a saved model names."""
    import base64
    import json
    import zipfile

    with zipfile.ZipFile(path) as z:
        data = json.loads(z.read("data"))
    pickled = base64.b64decode(data.get("policy_class", {}).get(":serialized:", ""))
    return "tqc" if b"sb3_contrib" in pickled else "sac"


def load_model(path: str | Path, env: gym.Env | None = None, algo: str | None = None):
    """Load an SB3 (SAC) or sb3-contrib (TQC) model (.zip): ``algo`` as its ``policy.json`` names
    it, or (a model saved elsewhere) the algorithm whose policy class the zip names."""
    path = Path(path)
    if not path.exists():
        raise ManipEnvError(f"model {path} does not exist")
    custom = None
    if env is not None and _same_but_dtype(path, env.observation_space):
        custom = {"observation_space": env.observation_space}  # saved before observations were float32
    return algo_class(algo or saved_algo(path)).load(str(path), env=env, custom_objects=custom)


def _same_but_dtype(path: Path, space) -> bool:
    """Whether the model at ``path`` observes ``space`` but for the entries' dtype (a model saved
    when observations were float64 runs on the float32 ones unchanged)."""
    from gymnasium import spaces
    from stable_baselines3.common.save_util import load_from_zip_file

    saved = load_from_zip_file(path, load_data=True)[0].get("observation_space")
    if not (isinstance(saved, spaces.Dict) and isinstance(space, spaces.Dict)) or set(saved.spaces) != set(space.spaces):
        return False
    boxes = [k for k in space.spaces if isinstance(space[k], spaces.Box) and isinstance(saved[k], spaces.Box)]
    return len(boxes) == len(space.spaces) and all(saved[k].shape == space[k].shape for k in boxes) and \
        any(saved[k].dtype != space[k].dtype for k in boxes)


def with_actor_warmup(cls):
    """``cls`` (SAC or TQC) whose actor learns nothing during its first ``actor_warmup`` gradient
    steps (its learning rate 0; the critic learns), so the critic values the starting policy
    before the actor follows its gradient. Set ``model.actor_warmup`` after construction."""

    class ActorWarmup(cls):
        actor_warmup: int = 0

        def _update_learning_rate(self, optimizers) -> None:  # SB3's hook, called before each train()
            super()._update_learning_rate(optimizers)
            if self._n_updates < self.actor_warmup:
                for group in self.actor.optimizer.param_groups:
                    group["lr"] = 0.0

    ActorWarmup.__name__ = ActorWarmup.__qualname__ = f"{cls.__name__}WithActorWarmup"
    return ActorWarmup
