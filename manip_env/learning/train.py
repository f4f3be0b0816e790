"""Planner-accelerated learning: behaviour cloning, DAgger, SAC/TQC + HER seeded with planner
demonstrations, and residual RL on the planner; each within a wall-time budget, saved as an SB3
model (``DIR/model.zip``, with ``DIR/policy.json`` saying how to run it).

    python scripts/train.py --method bc --env manip_env/PandaPickAndPlace-v0 --control-mode ee_delta \\
        --seed 0 --minutes 10 --out runs/bc_pnp

Methods (the learned policy needs no planner at test time except ``residual``):
- ``bc``: planner demonstrations (``--demos`` episodes, recorded here with ``--action-noise`` on
  the executed actions, or a Minari ``--dataset``), then the SAC actor regressed onto the expert's
  actions (inputs standardized by the demonstrations' statistics, plus the object's and the goal's
  offsets, inside the saved policy).
- ``dagger``: bc, then rounds of: the learner acts, the planner labels every visited state
  (``PlannerPolicy.expert_action``, which replans from states off its plan), retrain on all labels.
- ``sac_demos``: SAC + HER whose replay buffer starts with the demonstrations, whose actor starts
  from behaviour cloning and keeps a behaviour-cloning loss on them where the critic prefers the
  demonstrated action (the Q-filter; Nair et al. 2018; ``learning.qfilter.DemoSAC``, weight
  ``--bc-weight``); with ``--algo tqc`` without the loss and the filter.
- ``residual``: SAC + HER on ``ResidualPlannerWrapper``: the planner's action plus a learned residual
  that starts at zero (the actor's mean layer zeroed, exploration std 0.05; one warm-up episode)
  and stays there while the critic warms up (``--critic-warmup`` gradient steps).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import manip_env  # noqa: F401
from manip_env import cli
from manip_env.errors import ManipEnvError, check_choice
from manip_env.learning.rl import make_model, sb3_defaults, wall_clock_budget

METHODS = ("bc", "dagger", "sac_demos", "residual")


def _record(env: gym.Env, act, expert, seeds: list[int]) -> tuple[dict, np.ndarray, int]:
    """Roll out ``act`` from each seed, labelling every state with ``expert.expert_action(obs)``;
    (obs, labels, successes)."""
    from manip_env.episodes import run_episode

    obs_l: list[dict] = []
    labels, wins = [], 0

    def labelled(obs):
        obs_l.append(obs)
        labels.append(expert.expert_action(obs))
        return act(obs)

    for s in seeds:
        wins += run_episode(env, labelled, s, reset=lambda seed: expert.reset(seed=seed)).success
    return {k: np.stack([o[k] for o in obs_l]) for k in obs_l[0]}, np.stack(labels), wins


def behaviour_clone(model, obs: dict, actions: np.ndarray, seconds: float, batch_size: int = 256,
                    lr: float = 1e-3, seed: int = 0) -> float:
    """Regress the SAC/TQC actor's deterministic action onto ``actions`` for ``seconds``; the last loss."""
    import torch

    actor = model.actor
    opt = torch.optim.Adam(actor.parameters(), lr=lr)
    rng = np.random.default_rng(seed)
    n = len(actions)
    target = torch.as_tensor(np.clip(actions, -0.999, 0.999), dtype=torch.float32)
    obs_t = {k: torch.as_tensor(v, dtype=torch.float32) for k, v in obs.items()}
    deadline, loss = time.perf_counter() + seconds, torch.tensor(0.0)
    while time.perf_counter() < deadline:
        idx = torch.as_tensor(rng.integers(0, n, min(batch_size, n)))
        batch = {k: v[idx] for k, v in obs_t.items()}
        pred = actor(batch, deterministic=True)
        loss = torch.nn.functional.mse_loss(pred, target[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    return float(loss.detach())


def _fill_replay(model, demos: dict) -> None:
    """Put demonstration transitions into an SB3 (HER) replay buffer, episode by episode."""
    buf = model.replay_buffer
    o, no = demos["obs"], demos["next_obs"]
    for i in range(len(demos["actions"])):
        done = bool(demos["dones"][i])
        info = [{"is_success": bool(demos["success"][i]), "TimeLimit.truncated": done}]
        buf.add({k: v[i:i + 1] for k, v in o.items()}, {k: v[i:i + 1] for k, v in no.items()},
                demos["actions"][i:i + 1], np.array([demos["rewards"][i]]), np.array([done]), info)


def _expert_version() -> str:
    """8 hex digits naming the expert's code and settings (the policy's source and its default
    settings file): a recorded dataset is reused only while they are unchanged."""
    import hashlib

    from manip_env.policies import planner

    files = sorted(Path(planner.__file__).parent.glob("*.py")) + [Path(planner.DEFAULT_CONFIG)]
    src = b"".join(f.read_bytes() for f in files)
    return hashlib.sha256(src).hexdigest()[:8]


def _demos(env_id: str, control_mode: str, episodes: int, seed: int, dataset: str | None, workers: int,
           action_noise: float) -> dict:
    import minari

    from manip_env.learning.demos import collect, transitions

    if dataset:
        ds = minari.load_dataset(dataset)
        ds_env = ds.spec.env_spec.id if ds.spec.env_spec is not None else None
        if ds_env is not None and ds_env != env_id:
            raise ManipEnvError(f"dataset {dataset!r} was recorded on {ds_env}, not on --env {env_id}")
        return transitions(ds)
    # the same seeds and the same expert give the same episodes: a dataset recorded before is reused
    name = (f"{env_id}/train-demos-{control_mode.replace('_', '')}-s{seed}-n{episodes}"
            f"-noise{round(action_noise * 1000)}-e{_expert_version()}-v0")
    if name in minari.list_local_datasets():
        ds = minari.load_dataset(name)
    else:
        try:
            ds = collect(env_id, episodes, seed, control_mode, workers, out=name, progress=False,
                         action_noise=action_noise)
        except ValueError:  # another process wrote the same dataset meanwhile: the same episodes
            if name not in minari.list_local_datasets():
                raise
            ds = minari.load_dataset(name)
    return transitions(ds)


def train(method: str, env_id: str, control_mode: str = "ee_delta", seed: int = 0, minutes: float = 10.0,
          out: str | Path = "runs/model", *, demos: int = 50, dataset: str | None = None, algo: str = "sac",
          workers: int = 1, residual_scale: float = 0.1, dagger_episodes: int = 25, env_kwargs: dict | None = None,
          pose_noise: float = 0.0, pose_bias: tuple[float, float] = (0.0, 0.0),
          planner_action_input: bool = False, action_noise: float = 0.15, critic_warmup: int = 2000,
          bc_weight: float = 1.0, verbose: int = 0) -> dict[str, Any]:
    """Train ``method`` within ``minutes`` of wall time (demonstration recording included); writes
    ``out/model.zip`` and ``out/policy.json``; returns what it did (times, steps, losses).
    ``action_noise``: the demonstrations execute the expert's arm actions plus this much Gaussian
    noise (normalized units; DART), so they show how the expert recovers; the learner imitates
    the expert's labels. ``pose_noise`` [m]: the residual method's planner perceives the object
    with this noise and offset by ``pose_bias`` [m] (x, y); with ``planner_action_input`` the residual
    also observes the planner's action; ``critic_warmup``: its actor stays still for this many gradient steps.
    ``bc_weight``: sac_demos (SAC): the weight of the Q-filtered behaviour-cloning loss in the actor's."""
    import torch

    from manip_env.policies import PlannerPolicy

    check_choice("method", method, METHODS)
    if not (np.isfinite(minutes) and minutes > 0):
        raise ManipEnvError(f"minutes {minutes!r} must be a positive number (the wall-time budget)")
    if Path(out).exists() and not Path(out).is_dir():
        raise ManipEnvError(f"--out {out} is a file; it names the folder model.zip and policy.json go to")
    t0 = time.perf_counter()
    deadline = t0 + minutes * 60
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    torch.set_num_threads(1)  # SB3's small networks: one thread is quicker, and rows run side by side
    env_kwargs = {"observation": "full", **(env_kwargs or {})}  # the planner (expert) reads the joints
    env = gym.make(env_id, control_mode=control_mode, **env_kwargs)
    log: dict[str, Any] = {"method": method, "env": env_id, "control_mode": control_mode, "seed": seed,
                           "algo": algo, "env_kwargs": env_kwargs}
    if method == "residual":
        from manip_env.learning.residual import ResidualPlannerWrapper

        env = ResidualPlannerWrapper(env, residual_scale, _perceiving_config(env_id, pose_noise, pose_bias),
                                     planner_action_input)
        log["residual_scale"], log["pose_noise"], log["pose_bias"] = residual_scale, pose_noise, list(pose_bias)
        log["planner_action_input"] = planner_action_input
        # the residual starts as (almost) nothing and explores little; HER samples only after one
        # whole episode, which SB3 fills with random residuals
        hp = {**sb3_defaults(algo), "learning_starts": env.spec.max_episode_steps if env.spec else 100,
              "ent_coef": "auto_0.01"}
        from manip_env.learning.rl import algo_class, with_actor_warmup

        hp = dict(hp)
        model = with_actor_warmup(algo_class(algo))(hp.pop("policy"), env, seed=seed, verbose=verbose, **hp)
        model.actor_warmup = critic_warmup
        _start_near_zero(model)
        log["critic_warmup"] = critic_warmup
        model.learn(10**9, callback=wall_clock_budget(deadline - time.perf_counter()))
        log["env_steps"] = int(model.num_timesteps)
    else:
        data = _demos(env_id, control_mode, demos, seed, dataset, workers, action_noise)
        log["demo_episodes"], log["demo_steps"] = data["episodes"], len(data["actions"])
        log["action_noise"] = action_noise if not dataset else None
        log["demo_s"] = time.perf_counter() - t0
        if verbose:
            print(f"demonstrations: {data['episodes']} successful episodes, {len(data['actions'])} steps, "
                  f"{log['demo_s']:.0f} s", flush=True)
        from manip_env.learning.normalize import standardizer_kwargs

        standardize = standardizer_kwargs(data["obs"])  # inputs scaled by the demonstrations' statistics
        if method in ("bc", "dagger"):
            model = make_model(algo, env, {"policy": "MultiInputPolicy", "buffer_size": 1, "learning_starts": 0,
                                           "policy_kwargs": standardize}, seed)
            obs, acts = data["obs"], data["labels"]
            if method == "bc":
                log["bc_loss"] = behaviour_clone(model, obs, acts, deadline - time.perf_counter(), seed=seed)
                if verbose:
                    print(f"bc: {len(acts)} labelled steps, final loss {log['bc_loss']:.4f}", flush=True)
            else:  # DAgger: a fifth of the remaining time per round of BC, the rest labelling learner rollouts
                expert = PlannerPolicy(env)
                rounds, next_seed = 0, seed * 100_000 + 50_000
                while True:
                    left = deadline - time.perf_counter()
                    log["bc_loss"] = behaviour_clone(model, obs, acts, min(left, max(20.0, left / 5)), seed=seed)
                    if deadline - time.perf_counter() < 30:
                        break
                    seeds = list(range(next_seed, next_seed + dagger_episodes))
                    next_seed += dagger_episodes
                    new_obs, labels, wins = _record(env, lambda o: model.predict(o, deterministic=True)[0],
                                                    expert, seeds)
                    obs = {k: np.concatenate([obs[k], new_obs[k]]) for k in obs}
                    acts = np.concatenate([acts, labels])
                    rounds += 1
                    log.setdefault("dagger_learner_success", []).append(wins / len(seeds))
                    if verbose:
                        print(f"dagger round {rounds}: learner {wins}/{len(seeds)} successful, BC loss "
                              f"{log['bc_loss']:.4f}, {len(acts)} labelled steps, "
                              f"{(deadline - time.perf_counter()) / 60:.1f} min left", flush=True)
                log["dagger_rounds"], log["labelled_steps"] = rounds, len(acts)
            log["env_steps"] = log.get("labelled_steps", len(acts)) - len(data["labels"])  # the learner's own steps
        else:  # sac_demos
            hp = {**sb3_defaults(algo), "learning_starts": 0, "policy_kwargs": standardize}
            if algo == "sac":  # with the Q-filtered behaviour-cloning loss
                from manip_env.learning.qfilter import DemoSAC

                hp = dict(hp)
                model = DemoSAC(hp.pop("policy"), env, seed=seed, verbose=verbose, **hp)
            else:
                model = make_model(algo, env, hp, seed, verbose)
            _fill_replay(model, data)  # the replay buffer exists once the model does
            left = deadline - time.perf_counter()
            log["bc_loss"] = behaviour_clone(model, data["obs"], data["labels"], min(60.0, left / 4), seed=seed)
            log["q_filter_bc_weight"] = bc_weight if algo == "sac" else None
            if algo == "sac":
                model.set_demonstrations(data["obs"], data["labels"], bc_weight)
            model.learn(10**9, callback=wall_clock_budget(deadline - time.perf_counter()), reset_num_timesteps=False)
            log["env_steps"] = int(model.num_timesteps)
    log["train_s"] = time.perf_counter() - t0
    model.save(out / "model.zip")
    (out / "policy.json").write_text(json.dumps(log, indent=1))
    return log


def _start_near_zero(model, log_std: float = -3.0) -> None:
    """Zero the actor's mean layer and make its exploration std small (e^-3 = 0.05)."""
    import torch

    with torch.no_grad():
        model.actor.mu.weight.zero_()
        model.actor.mu.bias.zero_()
        model.actor.log_std.weight.zero_()
        model.actor.log_std.bias.fill_(log_std)


def _perceiving_config(env_id: str, pose_noise: float, pose_bias=(0.0, 0.0)):
    import dataclasses

    from manip_env.policies.planner import DEFAULT_CONFIG, PlannerPolicyConfig

    config = PlannerPolicyConfig.from_yaml(DEFAULT_CONFIG, manip_env.ENV_IDS[env_id][0])
    return dataclasses.replace(config, pose_noise_position=pose_noise, pose_bias=tuple(pose_bias))


def load_policy(path: str | Path, env: gym.Env | None = None):
    """(env, act) for a trained model: ``path`` is ``DIR/model.zip`` (or DIR); the env is built from
    ``policy.json`` (the residual wrapper included) unless given."""
    import torch

    from manip_env.learning.rl import load_model

    torch.set_num_threads(1)  # one small network per process; evaluation workers run side by side

    path = Path(path)
    if path.is_dir():
        path = path / "model.zip"
    if not path.is_file():
        raise ManipEnvError(f"model {path} does not exist (a DIR/model.zip that manip-train wrote)")
    import zipfile

    if not zipfile.is_zipfile(path):
        raise ManipEnvError(f"{path} is not an SB3 model (a .zip that manip-train or model.save wrote)")
    meta_path = path.parent / "policy.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    if env is not None and meta:  # the model's own settings say which env it needs
        u = env.unwrapped
        trained = (meta["env"], meta["control_mode"])
        given = (u.spec.id if u.spec is not None else None, u.control_mode)
        if given[0] is not None and given != trained:
            raise ManipEnvError(f"model {path} was trained on {trained[0]} in {trained[1]} ({meta_path}); "
                                f"it was given {given[0]} in {given[1]}: run it with --env {trained[0]} "
                                f"--control-mode {trained[1]}")
    if env is None:
        if not meta:
            raise ManipEnvError(f"{meta_path} is missing: pass the env the model was trained on")
        env = gym.make(meta["env"], control_mode=meta["control_mode"], **meta.get("env_kwargs", {}))
    if meta.get("method") == "residual" and not hasattr(env, "planner_action"):
        from manip_env.learning.residual import ResidualPlannerWrapper

        env = ResidualPlannerWrapper(env, meta["residual_scale"],
                                     _perceiving_config(meta["env"], meta.get("pose_noise", 0.0),
                                                        meta.get("pose_bias", (0.0, 0.0))),
                                     meta.get("planner_action_input", False))
    model = load_model(path, env, meta.get("algo"))
    return env, (lambda obs: model.predict(obs, deterministic=True)[0])


def train_and_evaluate(row, eval_episodes: int) -> dict:
    """The learning benchmark's row: train ``row.method`` within ``row.minutes``, evaluate on held-out seeds."""
    import tempfile

    from manip_env.learning.evaluation import evaluate

    if row.method == "planner":
        from manip_env.policies import PlannerPolicy

        env = gym.make(row.env, control_mode=row.control_mode, observation="full")
        p = PlannerPolicy(env)
        t = time.perf_counter()
        rate = evaluate(env, p, eval_episodes, reset=lambda s: p.reset(seed=s))
        return {"success": rate, "env_steps": 0, "train_s": 0.0, "steps_per_s": 0.0,
                "eval_s": time.perf_counter() - t}
    with tempfile.TemporaryDirectory() as d:
        log = train(row.method, row.env, row.control_mode, row.seed, row.minutes or 10.0, d, demos=row.demos)
        env, act = load_policy(d)
    rate = evaluate(env, act, eval_episodes)
    return {"success": rate, "env_steps": log.get("env_steps", 0), "train_s": log["train_s"],
            "steps_per_s": log.get("env_steps", 0) / max(log["train_s"], 1e-9), "log": log}


@cli.command
def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    ap.add_argument("--method", required=True, choices=METHODS)
    ap.add_argument("--env", required=True, choices=sorted(manip_env.ENV_IDS))
    ap.add_argument("--control-mode", default="ee_delta", choices=["joint_pos", "joint_delta", "ee_delta", "ee_delta_yaw"])
    ap.add_argument("--seed", type=cli.seed, default=0)
    ap.add_argument("--minutes", type=cli.positive_float, default=10.0, help="wall-time budget, demonstrations included")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--algo", default="sac", choices=["sac", "tqc"])
    ap.add_argument("--demos", type=cli.positive_int, default=50, help="planner episodes recorded for bc/dagger/sac_demos")
    ap.add_argument("--dataset", default=None, help="a Minari dataset id to learn from instead of recording")
    ap.add_argument("--workers", type=cli.positive_int, default=1, help="processes recording demonstrations")
    ap.add_argument("--action-noise", type=cli.nonnegative_float, default=0.15,
                    help="std of the noise on the demonstrations' executed arm actions (DART; 0: none)")
    ap.add_argument("--residual-scale", type=cli.positive_float, default=0.1,
                    help="residual: its share of the action range (0.1 lifted the planner most under a pose bias)")
    ap.add_argument("--pose-noise", type=cli.nonnegative_float, default=0.0, metavar="M",
                    help="residual: std [m] of the noise on the object position the planner perceives")
    ap.add_argument("--critic-warmup", type=cli.positive_int, default=2000,
                    help="residual: gradient steps during which only the critic learns (the actor stays still)")
    ap.add_argument("--pose-bias", type=cli.finite_float, nargs=2, default=(0.0, 0.0), metavar=("X", "Y"),
                    help="residual: constant offset [m] of the object x, y the planner perceives")
    ap.add_argument("--planner-action-input", action="store_true",
                    help="residual: the learner also observes the planner's action")
    ap.add_argument("--bc-weight", type=cli.nonnegative_float, default=1.0,
                    help="sac_demos (sac): weight of the Q-filtered behaviour-cloning loss on the demonstrations")
    args = ap.parse_args(argv)
    log = train(args.method, args.env, args.control_mode, args.seed, args.minutes, args.out, demos=args.demos,
                dataset=args.dataset, algo=args.algo, workers=args.workers, residual_scale=args.residual_scale,
                pose_noise=args.pose_noise, pose_bias=tuple(args.pose_bias),
                planner_action_input=args.planner_action_input, action_noise=args.action_noise,
                critic_warmup=args.critic_warmup, bc_weight=args.bc_weight, verbose=1)
    print(json.dumps(log, indent=1))
    print(f"model: {args.out / 'model.zip'}; evaluate with: python scripts/rollout.py --policy "
          f"{args.out / 'model.zip'} --env {args.env} --control-mode {args.control_mode}")
