"""SAC + HER seeded with planner demonstrations: in the replay buffer, a behaviour-cloned actor to
start from, and (SAC) the Q-filtered behaviour-cloning loss of ``learning.qfilter.DemoSAC``."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

from manip_env.learning.evaluation import SELECT_SEED, BestOfEvaluations
from manip_env.learning.methods import register_method
from manip_env.learning.methods.demonstrations import demonstrations
from manip_env.learning.methods.imitation import behaviour_clone, log_demos
from manip_env.learning.rl import make_model, sb3_defaults, wall_clock_budget


def _fill_replay(model, demos: dict) -> None:
    """Put demonstration transitions into an SB3 (HER) replay buffer, episode by episode."""
    buf = model.replay_buffer
    o, no = demos["obs"], demos["next_obs"]
    for i in range(len(demos["actions"])):
        done = bool(demos["dones"][i])
        info = [{"is_success": bool(demos["success"][i]), "TimeLimit.truncated": done}]
        buf.add({k: v[i:i + 1] for k, v in o.items()}, {k: v[i:i + 1] for k, v in no.items()},
                demos["actions"][i:i + 1], np.array([demos["rewards"][i]]), np.array([done]), info)


EXPLORATION_STD = 0.1  # the behaviour-cloned actor's initial exploration (before the tanh)
ENTROPY_WEIGHT = 0.01  # SAC's entropy coefficient, fixed


def explore_near(model, std: float) -> None:
    """Make the actor's exploration a constant ``std`` around its mean, kept while it learns: SAC's
    (and TQC's) log-std layer starts near 0 (std ~1), noise that buries the behaviour-cloned
    actions (the first rollouts then fail every time)."""
    import torch

    with torch.no_grad():
        model.actor.log_std.weight.zero_()
        model.actor.log_std.bias.fill_(float(np.log(std)))
    model.actor.log_std.requires_grad_(False)


@register_method("sac_demos")
def sac_demos(s, env: gym.Env, deadline: float, log: dict):
    from stable_baselines3.common.callbacks import CallbackList

    from manip_env.learning.normalize import standardizer_kwargs

    data = demonstrations(s.env, s.control_mode, s.demos, s.seed, s.dataset, s.workers, s.action_noise,
                          s.env_kwargs)
    log_demos(s, data, log)
    hp = {**sb3_defaults(s.algo), "learning_starts": 0, "policy_kwargs": standardizer_kwargs(data["obs"])}
    if s.net_arch is not None:
        hp["policy_kwargs"]["net_arch"] = list(s.net_arch)
    if s.algo == "sac":  # with the Q-filtered behaviour-cloning loss
        from manip_env.learning.qfilter import DemoSAC

        # a small fixed entropy weight: the behaviour-cloned actor explores near the demonstrations. (Tuned
        # towards SAC's target entropy it grew 150-fold during the critic warm-up: the planner's actions
        # often sit at the action bounds, where the tanh makes every std look too small.)
        model = DemoSAC(hp.pop("policy"), env, seed=s.seed, verbose=s.verbose, ent_coef=ENTROPY_WEIGHT, **hp)
        model.actor_warmup, model.q_filter, model.actor_lr = s.critic_warmup, s.q_filter, s.actor_lr
    else:
        model = make_model(s.algo, env, hp, s.seed, s.verbose)
    _fill_replay(model, data)  # the replay buffer exists once the model does
    left = deadline - time.perf_counter()
    log["bc_loss"] = behaviour_clone(model, data["obs"], data["labels"], min(60.0 * s.bc_minutes, left), seed=s.seed,
                                     schedule=s.bc_schedule)
    explore_near(model, EXPLORATION_STD)
    log["q_filter_bc_weight"] = s.bc_weight if s.algo == "sac" else None
    log["q_filter"] = s.q_filter if s.algo == "sac" else None
    log["actor_lr"] = s.actor_lr if s.algo == "sac" else None
    if s.algo == "sac":
        model.set_demonstrations(data["obs"], data["labels"], s.bc_weight)
    callbacks, select, eval_s = [], None, 0.0
    if s.select_every:
        select = BestOfEvaluations(gym.make(s.env, control_mode=s.control_mode, **s.env_kwargs), s.select_every,
                                   s.select_episodes, s.verbose)
        t = time.perf_counter()
        select.evaluate_now(model)  # the behaviour-cloned start
        eval_s = time.perf_counter() - t
        callbacks.append(select.callback())
    callbacks.append(wall_clock_budget(deadline - time.perf_counter() - eval_s))  # time left for the last evaluation
    model.learn(10**9, callback=CallbackList(callbacks), reset_num_timesteps=False)
    log["env_steps"] = int(model.num_timesteps)
    if select is not None:
        select.evaluate_now(model)
        select.restore(model)
        select.env.close()
        log["selection"] = {"seed": SELECT_SEED, "episodes": s.select_episodes, "curve": select.curve,
                            "best_success": select.best_rate, "best_at_env_steps": select.best_steps}
    return model
