"""SAC whose actor also imitates demonstrations unless its critic prefers its own actions (Nair et al. 2018:
"Overcoming exploration in reinforcement learning with demonstrations").

Each gradient step draws a batch from the replay buffer (demonstrations included) and a batch of
demonstration transitions. The critic and the entropy coefficient learn as in SAC. The actor's
loss is SAC's plus ``bc_weight`` times the behaviour-cloning loss on the demonstration batch,
counted unless the critic values the actor's own action above the demonstrated one (the
Q-filter), so the actor leaves a demonstration where it has learned better. The filter is
pessimistic about the actor: a demonstration is left only where both twin critics value the
actor's action above it (the lower of their values of the actor's action above the higher of
theirs of the demonstration's). Nair et al.'s filter compares single values; an actor cloned from
the demonstrations and the demonstrations then differ by less than the young critic's error, and
on pick-and-place that filter kept 0-6 % of the demonstrations after 1,000-2,000 actor updates
while the training episodes' success fell from 100 % to 68 %. SAC's term is divided
by the batch's mean |Q| (as TD3+BC balances the two: Fujimoto and Gu 2021), so that the
behaviour-cloning term keeps its weight whatever the scale of the returns; and for its first
``actor_warmup`` gradient steps the actor waits while the critic learns the values of the
behaviour-cloned policy it starts from (a random critic's gradient would undo it first); after it
the actor may learn more slowly than the critic (``actor_lr``: a step small enough that it does
not climb the young critic's errors away from the demonstrations). Without
the filter (``q_filter = False``) every demonstration keeps its loss: SAC's term then only refines
the behaviour-cloned actor where the two agree (TD3+BC's form).
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.utils import polyak_update


class DemoSAC(SAC):
    """SAC + a Q-filtered behaviour-cloning loss on ``set_demonstrations``' transitions.

    Logged per training call: ``train/bc_loss`` (on the kept demonstrations) and
    ``train/q_filter_kept`` (the share of demonstrations the Q-filter keeps)."""

    bc_weight: float = 1.0
    demo_batch_size: int = 128
    actor_warmup: int = 0  # gradient steps during which only the critic (and entropy) learn
    q_filter: bool = True  # False: the behaviour-cloning loss on every demonstration (TD3+BC's form)
    actor_lr: float | None = None  # the actor's learning rate after the warm-up (None: the critic's)

    def set_demonstrations(self, obs: dict[str, np.ndarray], actions: np.ndarray, bc_weight: float = 1.0,
                           batch_size: int = 128) -> None:
        """The demonstrations the actor imitates: observations (a Dict of arrays) and the
        expert's actions in the env's action space."""
        self.demo_obs = {k: th.as_tensor(np.asarray(v), dtype=th.float32, device=self.device) for k, v in obs.items()}
        scaled = self.policy.scale_action(np.clip(actions, self.action_space.low, self.action_space.high))
        self.demo_actions = th.as_tensor(scaled, dtype=th.float32, device=self.device)
        self.bc_weight, self.demo_batch_size = float(bc_weight), int(batch_size)
        self._demo_rng = np.random.default_rng(self.seed)

    def _excluded_save_params(self) -> list[str]:
        return super()._excluded_save_params() + ["demo_obs", "demo_actions", "_demo_rng"]

    def _demo_batch(self) -> tuple[dict, th.Tensor]:
        idx = th.as_tensor(self._demo_rng.integers(0, len(self.demo_actions), self.demo_batch_size), device=self.device)
        return {k: v[idx] for k, v in self.demo_obs.items()}, self.demo_actions[idx]

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        if not hasattr(self, "demo_actions"):
            return super().train(gradient_steps, batch_size)
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers.append(self.ent_coef_optimizer)
        self._update_learning_rate(optimizers)
        if self.actor_lr is not None:
            for group in self.actor.optimizer.param_groups:
                group["lr"] = self.actor_lr
        bc_losses, kept = [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            if self.use_sde:
                self.actor.reset_noise()
            pi, log_prob = self.actor.action_log_prob(data.observations)
            log_prob = log_prob.reshape(-1, 1)
            if self.ent_coef_optimizer is not None:  # the entropy coefficient towards the target entropy
                ent_coef = th.exp(self.log_ent_coef.detach())
                ent_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
                self.ent_coef_optimizer.zero_grad()
                ent_loss.backward()
                self.ent_coef_optimizer.step()
            else:
                ent_coef = self.ent_coef_tensor

            with th.no_grad():  # soft Bellman target from the target critics
                next_pi, next_log_prob = self.actor.action_log_prob(data.next_observations)
                next_q = th.cat(self.critic_target(data.next_observations, next_pi), dim=1).min(dim=1, keepdim=True)[0]
                next_q = next_q - ent_coef * next_log_prob.reshape(-1, 1)
                target = data.rewards + (1 - data.dones) * self.gamma * next_q
            critic_loss = 0.5 * sum(th.nn.functional.mse_loss(q, target) for q in self.critic(data.observations, data.actions))
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            if self._n_updates <= self.actor_warmup:
                if self._n_updates % self.target_update_interval == 0:
                    polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                    polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
                continue
            q_pi = th.cat(self.critic(data.observations, pi), dim=1).min(dim=1, keepdim=True)[0]
            actor_loss = (ent_coef * log_prob - q_pi).mean() / q_pi.abs().mean().detach().clamp(min=1.0)
            demo_obs, demo_act = self._demo_batch()
            demo_pi = self.actor(demo_obs, deterministic=True)
            with th.no_grad():  # the Q-filter: leave a demonstration only where both critics prefer the actor
                q_demo = th.cat(self.critic(demo_obs, demo_act), dim=1).max(dim=1)[0]
                q_own = th.cat(self.critic(demo_obs, demo_pi), dim=1).min(dim=1)[0]
                keep = (q_demo >= q_own).float() if self.q_filter else th.ones_like(q_demo)
            bc = (keep * ((demo_pi - demo_act) ** 2).sum(dim=1)).sum() / keep.sum().clamp(min=1.0)
            actor_loss = actor_loss + self.bc_weight * bc
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
            self.actor.optimizer.step()
            bc_losses.append(float(bc.detach()))
            kept.append(float(keep.mean()))

            if self._n_updates % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/ent_coef", float(ent_coef.mean()))
        self.logger.record("train/critic_loss", float(critic_loss.detach()))
        if bc_losses:
            self.logger.record("train/actor_loss", float(actor_loss.detach()))
            self.logger.record("train/bc_loss", float(np.mean(bc_losses)))
            self.logger.record("train/q_filter_kept", float(np.mean(kept)))
