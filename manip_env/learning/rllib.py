"""RLlib on the manip_env tasks: PPO on the dense reward, the Dict observations flattened by RLlib's
``FlattenObservations`` connector, several env runners on a local or an existing Ray cluster.

    python scripts/train_rllib.py --env manip_env/PandaReach-v0 --iterations 20 --env-runners 2 \\
        --seed 0 --out runs/rllib_reach

Each iteration samples ``--batch`` env steps across the env runners, runs PPO's epochs on them, and
evaluates the greedy policy on ``--eval-episodes`` episodes (success is the env's ``is_success``);
the checkpoint lands in ``OUT/checkpoint``, the per-iteration table in ``OUT/progress.json``, and
the saved policy's success on 100 held-out seeds (1,000,000+, as the SB3 rows of the README) in
``OUT/evaluation.json``.

RLlib needs its own environment: ``ray[rllib]`` 2.61 pins gymnasium 1.2.2, while the rest of this
package (SB3, rl-zoo3, Minari) runs on gymnasium 1.4. ``pip install 'panda-manip[rllib]'`` into a
separate venv (``make test`` builds ``.venv-rllib`` this way); the envs themselves work on both.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import manip_env
from manip_env.errors import check_choice
from manip_env.learning.evaluation import EVAL_SEED
from manip_env.learning.evaluation import evaluate as evaluate_policy

ENV_NAME = "manip_env_rllib"


def make_env(env_config: dict[str, Any]) -> gym.Env:
    """The env an RLlib env runner builds: ``gym.make(env_config["env_id"], **env_kwargs)``."""
    import manip_env  # noqa: F401, PLC0415  (registers the ids in the env runner's process)

    return gym.make(env_config["env_id"], **env_config.get("env_kwargs", {}))


def _dense(env_kwargs: dict[str, Any] | None) -> dict[str, Any]:
    """The env's arguments, with the dense reward unless they say otherwise."""
    return {"reward_type": "dense", **(env_kwargs or {})}


def _flatten_observations(env=None, spaces=None, device=None):
    from ray.rllib.connectors.env_to_module import FlattenObservations  # noqa: PLC0415

    return FlattenObservations()


def _success_callback():
    from ray.rllib.callbacks.callbacks import RLlibCallback  # noqa: PLC0415

    class SuccessRate(RLlibCallback):
        """Logs each finished episode's ``is_success`` (its last info) as ``success``."""

        def on_episode_end(self, *, episode, metrics_logger=None, **kwargs) -> None:
            infos = episode.get_infos()
            success = float(bool(infos[-1].get("is_success", False))) if len(infos) else 0.0
            metrics_logger.log_value("success", success, reduce="mean", window=100)

    return SuccessRate


def ppo_config(env_id: str, env_kwargs: dict[str, Any] | None = None, *, env_runners: int = 2,
               batch: int = 2000, minibatch: int = 250, epochs: int = 10, lr: float = 3e-4,
               eval_episodes: int = 10, seed: int = 0):
    """An RLlib ``PPOConfig`` for one of our ids (the dense reward unless ``env_kwargs`` says
    otherwise), with the Dict observations flattened by RLlib's connector."""
    from ray.rllib.algorithms.ppo import PPOConfig  # noqa: PLC0415
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig  # noqa: PLC0415
    from ray.tune.registry import register_env  # noqa: PLC0415

    check_choice("env", env_id, tuple(manip_env.ENV_IDS))
    if env_runners < 0 or batch < 1 or minibatch < 1 or epochs < 1 or eval_episodes < 0:
        raise ValueError(f"env_runners={env_runners} must be >= 0 and batch={batch}, minibatch={minibatch}, "
                         f"epochs={epochs} >= 1, eval_episodes={eval_episodes} >= 0")
    register_env(ENV_NAME, make_env)
    config = (
        PPOConfig()
        .environment(ENV_NAME, env_config={"env_id": env_id, "env_kwargs": _dense(env_kwargs)})
        .env_runners(num_env_runners=env_runners, num_envs_per_env_runner=1,
                     env_to_module_connector=_flatten_observations)
        .training(lr=lr, gamma=0.98, train_batch_size_per_learner=batch, minibatch_size=minibatch,
                  num_epochs=epochs, entropy_coeff=0.0, vf_loss_coeff=0.5)
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=[256, 256], fcnet_activation="tanh"))
        .callbacks(_success_callback())
        .debugging(seed=seed)
    )
    if eval_episodes:
        config = config.evaluation(evaluation_interval=1, evaluation_duration=eval_episodes,
                                   evaluation_duration_unit="episodes", evaluation_num_env_runners=0,
                                   evaluation_config={"explore": False})
    return config


def _row(result: dict[str, Any], iteration: int, wall: float) -> dict[str, Any]:
    runners = result.get("env_runners", {})
    evaluation = result.get("evaluation", {}).get("env_runners", {})
    return {"iteration": iteration,
            "env_steps": int(result.get("num_env_steps_sampled_lifetime",
                                        runners.get("num_env_steps_sampled_lifetime", 0))),
            "wall_s": round(wall, 2),
            "train_return": runners.get("episode_return_mean"),
            "train_success": runners.get("success"),
            "eval_return": evaluation.get("episode_return_mean"),
            "eval_success": evaluation.get("success")}


def train(env_id: str, iterations: int, *, out: str | Path | None = None, address: str | None = None,
          num_cpus: int | None = None, verbose: bool = True, **config_kwargs) -> list[dict[str, Any]]:
    """Train PPO for ``iterations`` iterations; returns the per-iteration rows (and writes them,
    with a checkpoint, under ``out``)."""
    import ray  # noqa: PLC0415

    if iterations < 1:
        raise ValueError(f"iterations={iterations} must be >= 1")
    if not ray.is_initialized():
        ray.init(address=address, num_cpus=None if address else num_cpus, include_dashboard=False,
                 log_to_driver=False)
    algo = ppo_config(env_id, **config_kwargs).build_algo()
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    try:
        for i in range(1, iterations + 1):
            rows.append(_row(algo.train(), i, time.perf_counter() - t0))
            if verbose:
                r = rows[-1]
                print(f"iter {i:3d}  steps {r['env_steps']:7d}  {r['wall_s']:7.1f} s  "
                      f"train return {_fmt(r['train_return'])}  eval return {_fmt(r['eval_return'])}  "
                      f"eval success {_fmt(r['eval_success'])}", flush=True)
        if out is not None:
            out = Path(out)
            out.mkdir(parents=True, exist_ok=True)
            algo.save_to_path(str((out / "checkpoint").resolve()))
            (out / "progress.json").write_text(json.dumps(rows, indent=1))
    finally:
        algo.stop()
    return rows


def load_module(checkpoint: str | Path):
    """The trained policy (an RLlib ``RLModule``) from ``train``'s ``OUT/checkpoint``."""
    from ray.rllib.core.rl_module.rl_module import RLModule  # noqa: PLC0415

    path = Path(checkpoint) / "learner_group" / "learner" / "rl_module" / "default_policy"
    if not path.is_dir():
        raise FileNotFoundError(f"{checkpoint} is not a checkpoint saved by train (no {path})")
    return RLModule.from_checkpoint(str(path.resolve()))


def greedy_action(module, observation_space: gym.Space, action_space: gym.spaces.Box, obs) -> np.ndarray:
    """The module's deterministic action: its Gaussian's mean, flattened observation in (as RLlib's
    connector flattens it: the Dict's keys in sorted order), unsquashed from [-1, 1] to the env's
    bounds (RLlib's default ``normalize_actions``)."""
    import torch  # noqa: PLC0415

    x = torch.as_tensor(gym.spaces.flatten(observation_space, obs), dtype=torch.float32)[None]
    with torch.no_grad():
        inputs = module.forward_inference({"obs": x})["action_dist_inputs"][0].numpy()
    mean = np.clip(inputs[: action_space.shape[0]], -1.0, 1.0)
    return (action_space.low + (mean + 1.0) * (action_space.high - action_space.low) / 2).astype(action_space.dtype)


def evaluate(module, env_id: str, env_kwargs: dict[str, Any] | None = None, *, episodes: int = 100,
             seed: int = EVAL_SEED) -> dict[str, Any]:
    """Success rate of the greedy policy on ``episodes`` episodes with seeds ``seed + i`` (held out:
    training uses seeds near ``--seed``), like ``manip-rollout``'s summaries."""
    env = make_env({"env_id": env_id, "env_kwargs": _dense(env_kwargs)})
    returns: list[float] = []
    rate = evaluate_policy(env, lambda obs: greedy_action(module, env.observation_space, env.action_space, obs),
                           episodes, seed, returns=returns)
    env.close()
    return {"env": env_id, "episodes": episodes, "seed": seed, "success_rate": float(rate),
            "mean_return": float(np.mean(returns))}


def _fmt(x: Any) -> str:
    return "   -  " if x is None else f"{x:6.2f}"


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="manip_env/PandaReach-v0", choices=list(manip_env.ENV_IDS))
    p.add_argument("--control-mode", default=None, help="the env's control mode (default: the env's own)")
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--env-runners", type=int, default=2)
    p.add_argument("--batch", type=int, default=2000, help="env steps per iteration")
    p.add_argument("--minibatch", type=int, default=250)
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--address", default=None, help="an existing Ray cluster (RAY_ADDRESS works too)")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray started here")
    p.add_argument("--out", default=None)
    p.add_argument("--final-episodes", type=int, default=100,
                   help="with --out: the saved policy's success rate on this many held-out seeds (1,000,000+)")
    a = p.parse_args(argv)
    env_kwargs = {} if a.control_mode is None else {"control_mode": a.control_mode}
    rows = train(a.env, a.iterations, out=a.out, address=a.address, num_cpus=a.num_cpus, env_kwargs=env_kwargs,
                 env_runners=a.env_runners, batch=a.batch, minibatch=a.minibatch, epochs=a.epochs, lr=a.lr,
                 eval_episodes=a.eval_episodes, seed=a.seed)
    if a.out is not None and a.final_episodes > 0:
        result = evaluate(load_module(Path(a.out) / "checkpoint"), a.env, env_kwargs, episodes=a.final_episodes)
        (Path(a.out) / "evaluation.json").write_text(json.dumps(result, indent=1))
        print(f"held-out success {result['success_rate']:.0%} over {result['episodes']} episodes "
              f"(seeds {result['seed']}+); {Path(a.out) / 'evaluation.json'}")
    return rows


if __name__ == "__main__":
    main()
