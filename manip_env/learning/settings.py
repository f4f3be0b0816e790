"""What ``manip-train`` trains with: one settings object that every method reads."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from manip_env.errors import ManipEnvError, check_choice

METHOD_NAMES = ("bc", "dagger", "sac_demos", "residual")  # learning.methods registers one module each
BC_SCHEDULES = ("constant", "cosine")  # behaviour cloning's learning rate over a cloning phase


@dataclass(frozen=True)
class TrainSettings:
    """A training run.

    Attributes:
        method, env, control_mode, seed: what learns, where, in which action mode, its seed.
        minutes: wall-time budget, demonstrations included.
        out: the folder model.zip and policy.json go to.
        demos: planner episodes recorded for bc, dagger, sac_demos (or ``dataset``, a Minari id).
        algo: 'sac' or 'tqc'.
        workers: processes recording demonstrations.
        action_noise: DART noise on the demonstrations' executed arm actions (normalized units).
        dagger_episodes: learner episodes labelled per DAgger round.
        dagger_beta: the probability that a step of DAgger's first round executes the planner's
            action instead of the learner's, halved each round (0: the learner alone).
        residual_scale, pose_noise, pose_bias, planner_action_input, critic_warmup: the residual
            method's share of the action range, its planner's perception noise [m] and bias [m],
            whether the learner sees the planner's action, and the gradient steps its actor waits
            (sac_demos' actor waits as long).
        bc_weight: sac_demos (SAC): the weight of the Q-filtered behaviour-cloning loss.
        q_filter: sac_demos (SAC): the behaviour-cloning loss left out where both critics prefer
            the actor's own action to the demonstrated one (Nair et al.); False: on every demonstration.
        actor_lr: sac_demos (SAC): the actor's learning rate once it learns (None: the critic's, 3e-4).
        bc_minutes: sac_demos: minutes of behaviour cloning before RL.
        select_every, select_episodes: sac_demos: every ``select_every`` env steps (and before the
            first and after the last) the policy's success over ``select_episodes`` episodes on
            seeds of their own; the best policy is the one saved (0: the last one, no evaluations).
        bc_schedule: behaviour cloning's learning rate: 'constant' (1e-3) or 'cosine' (from 1e-3 to
            1e-5 over each cloning phase).
        net_arch: the hidden layers' sizes of the learned actor and critic (None: SB3's, 256 x 2).
        env_kwargs: options of ``gym.make``.
        verbose: print progress.
    """

    method: str
    env: str
    control_mode: str = "ee_delta"
    seed: int = 0
    minutes: float = 10.0
    out: Path = Path("runs/model")
    demos: int = 300
    dataset: str | None = None
    algo: str = "sac"
    workers: int = 1
    residual_scale: float = 0.1
    dagger_episodes: int = 25
    dagger_beta: float = 0.0
    env_kwargs: dict = field(default_factory=dict)
    pose_noise: float = 0.0
    pose_bias: tuple[float, float] = (0.0, 0.0)
    planner_action_input: bool = False
    action_noise: float = 0.15
    critic_warmup: int = 2000
    bc_weight: float = 20.0
    q_filter: bool = True
    actor_lr: float | None = 1e-5
    bc_minutes: float = 5.0
    select_every: int = 5000
    select_episodes: int = 50
    bc_schedule: str = "constant"
    net_arch: tuple[int, ...] | None = None
    verbose: int = 0

    def __post_init__(self) -> None:
        check_choice("method", self.method, METHOD_NAMES)
        check_choice("bc_schedule", self.bc_schedule, BC_SCHEDULES)
        if not (np.isfinite(self.minutes) and self.minutes > 0):
            raise ManipEnvError(f"minutes {self.minutes!r} must be a positive number (the wall-time budget)")
        if not 0.0 <= self.dagger_beta <= 1.0:
            raise ManipEnvError(f"dagger_beta {self.dagger_beta!r} must be a probability in [0, 1]")
        if self.actor_lr is not None and not (np.isfinite(self.actor_lr) and self.actor_lr > 0):
            raise ManipEnvError(f"actor_lr {self.actor_lr!r} must be a positive learning rate (or None: the critic's)")
        if not (np.isfinite(self.bc_minutes) and self.bc_minutes >= 0):
            raise ManipEnvError(f"bc_minutes {self.bc_minutes!r} must be a number of minutes >= 0")
        if self.select_every < 0 or self.select_episodes < 1:
            raise ManipEnvError(f"select_every {self.select_every!r} must be >= 0 env steps (0: no model selection) "
                                f"and select_episodes {self.select_episodes!r} >= 1")
        if self.net_arch is not None and not (len(self.net_arch) and all(
                isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n > 0 for n in self.net_arch)):
            raise ManipEnvError(f"net_arch {self.net_arch!r} must be positive layer sizes, e.g. (512, 512, 512)")
        if Path(self.out).exists() and not Path(self.out).is_dir():
            raise ManipEnvError(f"--out {self.out} is a file; it names the folder model.zip and policy.json go to")
