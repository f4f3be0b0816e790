"""Behaviour cloning and DAgger from the planner."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

from manip_env.errors import check_choice
from manip_env.learning.methods import register_method
from manip_env.learning.methods.demonstrations import demonstrations
from manip_env.learning.rl import make_model
from manip_env.learning.settings import BC_SCHEDULES


def record_labelled(env: gym.Env, act, expert, seeds: list[int], beta: float = 0.0,
                    rng: np.random.Generator | None = None) -> tuple[dict, np.ndarray, int]:
    """Roll out ``act`` from each seed, labelling every state with ``expert.expert_action(obs)``
    (and executing the expert's action instead at a step with probability ``beta``: DAgger's
    mixture, drawn from ``rng``); (obs, labels, successes). Where the expert finds no plan
    (``expert.done`` with a failure: an object knocked out of reach) its action only holds still,
    which is no label: the episode stops there, that state unlabelled."""
    from manip_env.episodes import run_episode

    obs_l: list[dict] = []
    labels, wins = [], 0

    def labelled(obs):
        label = expert.expert_action(obs)
        if not gave_up():
            obs_l.append(obs)
            labels.append(label)
        if beta and rng.random() < beta:
            return label
        return act(obs)

    def gave_up() -> bool:
        return bool(expert.done and expert.diag.failure)

    for s in seeds:
        wins += run_episode(env, labelled, s, reset=lambda seed: expert.reset(seed=seed), stop=gave_up).success
    if not obs_l:  # the expert found no plan at any visited state
        return {}, np.zeros((0,) + env.action_space.shape, np.float32), wins
    return {k: np.stack([o[k] for o in obs_l]) for k in obs_l[0]}, np.stack(labels), wins


def labelling_expert(env: gym.Env):
    """The planner as DAgger's labeller: it replans as often as the learner's states need (an
    episode's replan budget would leave the rest of a clumsy episode with stale labels)."""
    import dataclasses

    from manip_env.policies import PlannerPolicy
    from manip_env.policies.planner.config import DEFAULT_CONFIG, PlannerPolicyConfig

    config = PlannerPolicyConfig.from_yaml(DEFAULT_CONFIG, env.unwrapped.task.name)
    return PlannerPolicy(env, dataclasses.replace(config, max_replans=10**6, max_tracking_replans=10**6))


def behaviour_clone(model, obs: dict, actions: np.ndarray, seconds: float, batch_size: int = 256,
                    lr: float = 1e-3, seed: int = 0, schedule: str = "constant") -> float:
    """Regress the SAC/TQC actor's deterministic action onto ``actions`` for ``seconds``; the last
    loss. Batches go through the policy's own preprocessing (camera images stay uint8 until then;
    the actor trains in training mode: a camera policy's image augmentation is on). ``schedule``
    'cosine' lowers the learning rate from ``lr`` to lr / 100 over the ``seconds`` (by wall time)."""
    import torch

    check_choice("schedule", schedule, BC_SCHEDULES)

    actor = model.actor
    opt = torch.optim.Adam(actor.parameters(), lr=lr)
    rng = np.random.default_rng(seed)
    n = len(actions)
    target = torch.as_tensor(np.clip(actions, -0.999, 0.999), dtype=torch.float32)
    deadline, loss = time.perf_counter() + seconds, torch.tensor(0.0)
    actor.set_training_mode(True)
    start = time.perf_counter()
    while (now := time.perf_counter()) < deadline:
        if schedule == "cosine":
            for group in opt.param_groups:
                group["lr"] = lr * (0.01 + 0.99 * 0.5 * (1.0 + np.cos(np.pi * (now - start) / seconds)))
        idx = rng.integers(0, n, min(batch_size, n))
        batch = model.policy.obs_to_tensor({k: v[idx] for k, v in obs.items()})[0]
        pred = actor(batch, deterministic=True)
        loss = torch.nn.functional.mse_loss(pred, target[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    actor.set_training_mode(False)
    return float(loss.detach())


def batch_size(env: gym.Env) -> int:
    """Behaviour cloning's batch: 256 states, or 64 camera observations (a CNN step costs ~40x more)."""
    from manip_env.learning.vision import is_camera_space

    return 64 if is_camera_space(env.observation_space) else 256


def _demos_and_model(s, env, log: dict):
    from manip_env.learning.normalize import standardizer_kwargs
    from manip_env.learning.vision import camera_policy_kwargs, is_camera_space

    camera = is_camera_space(env.observation_space)
    data = demonstrations(s.env, s.control_mode, s.demos, s.seed, s.dataset, s.workers, s.action_noise,
                          s.env_kwargs)
    check_observation_keys(data["obs"], env, s.dataset)
    log_demos(s, data, log)
    kwargs = camera_policy_kwargs(data["obs"]) if camera else standardizer_kwargs(data["obs"])
    if s.net_arch is not None:
        kwargs["net_arch"] = list(s.net_arch)
    model = make_model(s.algo, env, {"policy": "MultiInputPolicy", "buffer_size": 1, "learning_starts": 0,
                                     "policy_kwargs": kwargs}, s.seed)
    return data, model


def check_observation_keys(obs: dict, env: gym.Env, dataset: str | None) -> None:
    """The demonstrations observe what the env observes (a state dataset cannot teach a camera policy)."""
    from manip_env.errors import ManipEnvError

    have, want = sorted(obs), sorted(env.observation_space.spaces)
    if have != want:
        raise ManipEnvError(f"dataset {dataset!r} observes {have}; the env (--obs-mode {env.unwrapped.obs_mode}) "
                            f"observes {want}: record demonstrations with the same --obs-mode and --cameras")


def log_demos(s, data: dict, log: dict) -> None:
    log["demo_episodes"], log["demo_steps"] = data["episodes"], len(data["actions"])
    log["action_noise"] = s.action_noise if not s.dataset else None
    log["demo_s"] = time.perf_counter() - log["t0"]
    if s.verbose:
        print(f"demonstrations: {data['episodes']} successful episodes, {len(data['actions'])} steps, "
              f"{log['demo_s']:.0f} s", flush=True)


@register_method("bc")
def bc(s, env: gym.Env, deadline: float, log: dict):
    """The actor regressed onto the demonstrations' expert labels (inputs standardized by their
    statistics, plus the object's and the goal's offsets, inside the saved policy)."""
    data, model = _demos_and_model(s, env, log)
    log["bc_loss"] = behaviour_clone(model, data["obs"], data["labels"], deadline - time.perf_counter(),
                                     batch_size(env), seed=s.seed, schedule=s.bc_schedule)
    if s.verbose:
        print(f"bc: {len(data['labels'])} labelled steps, final loss {log['bc_loss']:.4f}", flush=True)
    log["env_steps"] = 0
    return model


@register_method("dagger")
def dagger(s, env: gym.Env, deadline: float, log: dict):
    """bc, then rounds of: the learner acts, the planner labels every visited state
    (``PlannerPolicy.expert_action``), retrain on all labels; a fifth of the remaining time per
    round of behaviour cloning, the rest labelling the learner's rollouts. With ``dagger_beta``,
    round i executes the planner's action at a step with probability dagger_beta / 2^i (DAgger's
    mixture: early rounds reach the later phases of a task the learner cannot reach alone yet);
    the learner's success is counted on those mixed rollouts."""
    data, model = _demos_and_model(s, env, log)
    obs, acts = data["obs"], data["labels"]
    expert = labelling_expert(env)
    rounds, next_seed = 0, s.seed * 100_000 + 50_000
    rng = np.random.default_rng([s.seed, 7])
    while True:
        left = deadline - time.perf_counter()
        log["bc_loss"] = behaviour_clone(model, obs, acts, min(left, max(20.0, left / 5)), batch_size(env),
                                         seed=s.seed, schedule=s.bc_schedule)
        if deadline - time.perf_counter() < 30:
            break
        seeds = list(range(next_seed, next_seed + s.dagger_episodes))
        next_seed += s.dagger_episodes
        beta = s.dagger_beta * 0.5 ** rounds
        new_obs, labels, wins = record_labelled(env, lambda o: model.predict(o, deterministic=True)[0], expert, seeds,
                                                beta, rng)
        if len(labels):
            obs = {k: np.concatenate([obs[k], new_obs[k]]) for k in obs}
            acts = np.concatenate([acts, labels])
        rounds += 1
        log.setdefault("dagger_learner_success", []).append(wins / len(seeds))
        if s.verbose:
            print(f"dagger round {rounds}: learner {wins}/{len(seeds)} successful, BC loss "
                  f"{log['bc_loss']:.4f}, {len(acts)} labelled steps, "
                  f"{(deadline - time.perf_counter()) / 60:.1f} min left", flush=True)
    log["dagger_rounds"], log["labelled_steps"] = rounds, len(acts)
    log["env_steps"] = len(acts) - len(data["labels"])  # the learner's own steps
    return model
