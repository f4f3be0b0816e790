"""Residual RL on the planner: SAC (or TQC) + HER on ``ResidualPlannerWrapper``, the planner's
action plus a learned residual that starts at zero and stays there while the critic warms up."""

from __future__ import annotations

import time

import gymnasium as gym

import manip_env
from manip_env.learning.methods import register_method
from manip_env.learning.rl import algo_class, sb3_defaults, wall_clock_budget, with_actor_warmup


def _start_near_zero(model, log_std: float = -3.0) -> None:
    """Zero the actor's mean layer and make its exploration std small (e^-3 = 0.05)."""
    import torch

    with torch.no_grad():
        model.actor.mu.weight.zero_()
        model.actor.mu.bias.zero_()
        model.actor.log_std.weight.zero_()
        model.actor.log_std.bias.fill_(log_std)


def perceiving_config(env_id: str, pose_noise: float, pose_bias=(0.0, 0.0)):
    import dataclasses

    from manip_env.policies.planner import DEFAULT_CONFIG, PlannerPolicyConfig

    config = PlannerPolicyConfig.from_yaml(DEFAULT_CONFIG, manip_env.ENV_IDS[env_id][0])
    return dataclasses.replace(config, pose_noise_position=pose_noise, pose_bias=tuple(pose_bias))


@register_method("residual")
def residual(s, env: gym.Env, deadline: float, log: dict):
    from manip_env.learning.residual import ResidualPlannerWrapper

    env = ResidualPlannerWrapper(env, s.residual_scale, perceiving_config(s.env, s.pose_noise, s.pose_bias),
                                 s.planner_action_input)
    log["residual_scale"], log["pose_noise"], log["pose_bias"] = s.residual_scale, s.pose_noise, list(s.pose_bias)
    log["planner_action_input"] = s.planner_action_input
    # the residual starts as (almost) nothing and explores little; HER samples only after one
    # whole episode, which SB3 fills with random residuals
    hp = {**sb3_defaults(s.algo), "learning_starts": env.spec.max_episode_steps if env.spec else 100,
          "ent_coef": "auto_0.01"}
    model = with_actor_warmup(algo_class(s.algo))(hp.pop("policy"), env, seed=s.seed, verbose=s.verbose, **hp)
    model.actor_warmup = s.critic_warmup
    _start_near_zero(model)
    log["critic_warmup"] = s.critic_warmup
    model.learn(10**9, callback=wall_clock_budget(deadline - time.perf_counter()))
    log["env_steps"] = int(model.num_timesteps)
    return model
