"""Planner demonstrations as Minari datasets: record, load as transitions, replay.

    python scripts/collect_demos.py --env manip_env/PandaPickAndPlace-v0 --episodes 100 --seed 0 \\
        --control-mode ee_delta --workers 2 --out manip_env/PandaPickAndPlace/planner-v0

Each episode i runs from ``env.reset(seed=S + i)``; the dataset stores its seed and, per episode,
metadata: success, final goal distance, planning time [s], replans and the failure reason. Physics
is deterministic, so replaying an episode's actions from its seed reproduces its outcome.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import time
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import manip_env  # noqa: F401  (registers the ids)
from manip_env import cli
from manip_env.errors import ManipEnvError, check_choice

_WORKER: dict[str, Any] = {}


def _setup(env_id: str, control_mode: str, env_kwargs: dict, action_noise: float = 0.0) -> None:
    from manip_env.policies import PlannerPolicy

    env = gym.make(env_id, control_mode=control_mode, **env_kwargs)
    policy = PlannerPolicy(env)
    policy.warm_up(0)  # numba's kernels load (or compile) here, not in the first episode's planning time
    _WORKER.update(env=env, policy=policy, noise=action_noise)


def record_episode(seed: int) -> dict[str, Any]:
    """One planner episode in this process's env: stacked arrays for Minari and its metadata.
    With action noise (DART, Laskey et al. 2017), the env executes the expert's action plus
    Gaussian noise on the arm entries (seeded by the episode's seed); ``infos["expert_action"]``
    holds the expert's own action at every observation (what a learner imitates)."""
    from manip_env.episodes import run_episode

    env, policy, noise = _WORKER["env"], _WORKER["policy"], _WORKER.get("noise", 0.0)
    rng = np.random.default_rng(seed)
    labels, success = [], []
    expert = policy.expert_action if noise > 0 else policy  # off its plan, the expert replans
    arm = {"ee_delta": slice(0, 3), "ee_delta_yaw": slice(0, 4)}.get(env.unwrapped.control_mode, slice(0, 7))

    def act(obs):
        label = np.asarray(expert(obs), dtype=env.action_space.dtype)
        labels.append(label)
        action = label.copy()
        if noise > 0:
            action[arm] += noise * rng.standard_normal(action[arm].shape)
            action = np.clip(action, env.action_space.low, env.action_space.high).astype(env.action_space.dtype)
        return action

    ep = run_episode(env, act, seed, reset=lambda s: policy.reset(seed=s), record=True,
                     after_step=lambda e: success.append(bool(e.info["is_success"])))
    observations, actions = ep.observations, ep.actions
    rewards, terms, truncs, info = ep.rewards, ep.terminations, ep.truncations, ep.info
    success = [bool(ep.reset_info["is_success"])] + success
    obs = observations[-1]
    labels.append(np.asarray(expert(obs), dtype=env.action_space.dtype))  # Minari: one per observation
    d = policy.diag
    meta = {"seed": seed, "success": bool(info["is_success"]), "final_distance": float(info["goal_distance"]),
            "planning_time_s": float(sum(d.planning_time.values())), "replans": int(d.replans),
            "failure": (d.failure or "") if not info["is_success"] else "", "steps": len(actions)}
    return {"observations": {k: np.stack([o[k] for o in observations]) for k in observations[0]},
            "actions": np.stack(actions), "rewards": rewards, "terminations": terms, "truncations": truncs,
            "infos": {"is_success": np.array(success), "expert_action": np.stack(labels)}, "seed": seed, "meta": meta}


def collect(env_id: str, episodes: int, seed: int = 0, control_mode: str = "ee_delta", workers: int = 1,
            out: str | None = None, progress: bool = True, action_noise: float = 0.0, backend: str = "local",
            address: str | None = None, journal: str | Path | None = None, **env_kwargs: Any):
    """Record ``episodes`` planner episodes (seeds seed .. seed + episodes - 1) as a Minari dataset
    ``out`` (default ``<env id>/planner-<mode>-v0``) under Minari's data path (MINARI_DATASETS_PATH).
    ``action_noise``: standard deviation of the noise added to the executed arm actions (normalized
    units; the expert's labels are stored apart, see ``record_episode``). ``backend``, ``address``:
    where the workers run (``manip_env.parallel``: local processes or a Ray cluster); episode i
    keeps seed seed + i on every backend, and an episode whose worker failed is left out and named.
    ``journal``: a folder where each episode lands as soon as it is recorded (``seed_<S>.pkl``); the
    same call again records only the seeds not in it (after a crash, a killed worker or Ctrl-C)."""
    import minari
    from minari.data_collector import EpisodeBuffer

    from manip_env.parallel import failed, run_tasks

    check_choice("env id", env_id, tuple(manip_env.ENV_IDS))
    env_kwargs = {"observation": "full", **env_kwargs}  # what the planner reads (Reach's default is 'tcp')
    if episodes < 1 or workers < 1:
        raise ManipEnvError(f"episodes ({episodes}) and workers ({workers}) must be at least 1")
    if not (np.isfinite(action_noise) and 0.0 <= action_noise <= 1.0):
        raise ManipEnvError(f"action_noise {action_noise} must be in [0, 1] (normalized action units)")
    out = out or f"{env_id}/planner-{control_mode.replace('_', '')}-v0"
    seeds = [seed + i for i in range(episodes)]
    t0 = time.perf_counter()
    settings = {"env_id": env_id, "control_mode": control_mode, "action_noise": action_noise, "env_kwargs": env_kwargs}
    cached = _open_journal(Path(journal), settings, seeds) if journal is not None else {}
    if cached:
        print(f"{len(cached)} of {episodes} episodes already recorded in {journal}")

    def save(i: int, result: Any) -> None:
        if journal is not None and not failed(result):
            path = Path(journal) / f"seed_{result['seed']}.pkl"
            path.with_suffix(".tmp").write_bytes(pickle.dumps(result))
            os.replace(path.with_suffix(".tmp"), path)  # whole episodes only, even if killed mid-write

    todo = [s for s in seeds if s not in cached]
    outcomes = run_tasks(record_episode, todo, setup=_setup,
                         setup_args=(env_id, control_mode, env_kwargs, action_noise), backend=backend,
                         workers=workers, address=address, progress=progress, desc=f"planner demos {env_id}",
                         on_result=save) if todo else []
    recorded = {**cached, **{r["seed"]: r for r in outcomes if not failed(r)}}
    results = [recorded[s] for s in seeds if s in recorded]
    for r in outcomes:
        if failed(r):
            print(f"seed {r['item']} not recorded: {r['error']}")
    if not results:
        raise ManipEnvError(f"no episode of {env_id} was recorded: every worker failed (see above)")
    buffers = [EpisodeBuffer(id=i, seed=r["seed"], observations=r["observations"], actions=r["actions"],
                             rewards=r["rewards"], terminations=r["terminations"], truncations=r["truncations"],
                             infos=r["infos"]) for i, r in enumerate(results)]
    env = gym.make(env_id, control_mode=control_mode, **env_kwargs)
    n_ok = sum(r["meta"]["success"] for r in results)
    missing = f" ({episodes - len(results)} seeds failed to record)" if len(results) < episodes else ""
    with warnings.catch_warnings():  # Minari's advice on fields a local dataset has no use for
        warnings.filterwarnings("ignore", message=r".*(code_permalink|author_email|eval_env)", category=UserWarning)
        ds = minari.create_dataset_from_buffers(
            out, buffers, env=env, algorithm_name="manip_env PlannerPolicy", author="panda-manip",
            description=f"PlannerPolicy episodes on {env_id} ({control_mode}), seeds {seed}..{seed + episodes - 1}, "
                        f"action noise {action_noise}: {n_ok}/{len(results)} successful{missing}; "
                        f"infos['expert_action'] holds the expert's labels.", requirements=["panda-manip"])
    ds.storage.update_episode_metadata([r["meta"] for r in results])
    print(f"{out}: {len(results)} episodes{missing}, {n_ok} successful, "
          f"{sum(len(b.rewards) for b in buffers)} steps, {time.perf_counter() - t0:.1f} s")
    return minari.load_dataset(out)


def _open_journal(folder: Path, settings: dict, seeds: list[int]) -> dict[int, dict]:
    """The episodes already in a journal folder (created with the settings if new); a folder
    recorded with other settings is refused rather than mixed in."""
    folder.mkdir(parents=True, exist_ok=True)
    stamp = folder / "settings.json"
    settings = json.loads(json.dumps(settings))  # as the stamp holds them (tuples as lists)
    if stamp.exists():
        before = json.loads(stamp.read_text())
        if before != settings:
            diff = {k: (before.get(k), v) for k, v in settings.items() if before.get(k) != v}
            raise ManipEnvError(f"journal {folder} was recorded with other settings {diff} (was, now): "
                                f"use another folder")
    else:
        stamp.write_text(json.dumps(settings, indent=1))
    return {s: pickle.loads((folder / f"seed_{s}.pkl").read_bytes()) for s in seeds
            if (folder / f"seed_{s}.pkl").exists()}


def episode_metadata(dataset) -> list[dict]:
    """The per-episode metadata (seed, success, planning diagnostics) of a dataset."""
    return list(dataset.storage.get_episode_metadata(range(dataset.total_episodes)))




def transitions(dataset, successful_only: bool = True) -> dict[str, Any]:
    """All steps as arrays: obs / next_obs (dicts), actions (executed), labels (the expert's actions;
    the executed ones in datasets without them), rewards, dones, success, from the successful
    episodes only by default."""
    meta = episode_metadata(dataset)
    parts: dict[str, list] = {"actions": [], "labels": [], "rewards": [], "dones": [], "obs": [], "next_obs": [],
                              "success": []}
    for ep, m in zip(dataset.iterate_episodes(), meta):
        if successful_only and not m["success"]:
            continue
        o = ep.observations
        parts["obs"].append({k: v[:-1] for k, v in o.items()})
        parts["next_obs"].append({k: v[1:] for k, v in o.items()})
        parts["actions"].append(ep.actions)
        parts["labels"].append(np.asarray(ep.infos["expert_action"])[:-1] if "expert_action" in ep.infos else ep.actions)
        parts["rewards"].append(ep.rewards)
        parts["dones"].append(np.logical_or(ep.terminations, ep.truncations))
        parts["success"].append(np.asarray(ep.infos["is_success"])[1:])
    if not parts["actions"]:
        raise ManipEnvError("the dataset has no successful episodes to learn from")
    cat = lambda ds: {k: np.concatenate([d[k] for d in ds]) for k in ds[0]}  # noqa: E731
    return {"obs": cat(parts["obs"]), "next_obs": cat(parts["next_obs"]), "actions": np.concatenate(parts["actions"]),
            "labels": np.concatenate(parts["labels"]),
            "rewards": np.concatenate(parts["rewards"]), "dones": np.concatenate(parts["dones"]),
            "success": np.concatenate(parts["success"]), "episodes": len(parts["actions"])}


def replay(dataset, index: int) -> bool:
    """Replay episode ``index``'s actions from its seed in the dataset's env; its final success."""
    ep = next(iter(dataset.iterate_episodes([index])))
    seed = int(episode_metadata(dataset)[index]["seed"])
    env = dataset.recover_environment()
    env.reset(seed=seed)
    info: dict = {}
    for a in ep.actions:
        _, _, terminated, truncated, info = env.step(a)
        if terminated or truncated:
            break
    env.close()
    return bool(info.get("is_success", False))


def check_dataset_id(name: str) -> None:
    """A Minari dataset id: (namespace/)name-vN."""
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        parse_dataset_id(name)
    except ValueError:
        raise ManipEnvError(f"--out {name!r} is not a Minari dataset id: (namespace/)name-vN, e.g. "
                            f"manip_env/PandaPick-v0/planner-eedelta-v0") from None


@cli.command
def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    ap.add_argument("--env", required=True, choices=sorted(manip_env.ENV_IDS))
    ap.add_argument("--episodes", type=cli.positive_int, default=100)
    ap.add_argument("--seed", type=cli.seed, default=0, help="episode i uses seed S + i")
    ap.add_argument("--control-mode", default="ee_delta", choices=["joint_pos", "joint_delta", "ee_delta", "ee_delta_yaw"])
    ap.add_argument("--object-shape", default=None, choices=["box", "cylinder", "capsule"])
    ap.add_argument("--workers", type=cli.positive_int, default=1)
    ap.add_argument("--backend", default="local", choices=["local", "ray"], help="local processes or a Ray cluster")
    ap.add_argument("--address", default=None, help="ray: an existing cluster (default: RAY_ADDRESS, else a local one)")
    ap.add_argument("--action-noise", type=cli.nonnegative_float, default=0.0,
                    help="std of the noise on executed arm actions (DART); the expert's labels are kept apart")
    ap.add_argument("--out", default=None, help="Minari dataset id (default: <env id>/planner-<mode>-v0)")
    ap.add_argument("--journal", default=None,
                    help="folder keeping each recorded episode; the same command again records only the rest")
    args = ap.parse_args(argv)
    if args.out is not None:
        check_dataset_id(args.out)
    cli.check_output("--journal", args.journal, folder=True)
    kwargs = {"object_shape": args.object_shape} if args.object_shape else {}
    collect(args.env, args.episodes, args.seed, args.control_mode, args.workers, args.out,
            action_noise=args.action_noise, backend=args.backend, address=args.address, journal=args.journal,
            **kwargs)
