#!/usr/bin/env python
"""Roll out a policy in a manip_env environment; print and save a summary, optionally a video.

    python scripts/rollout.py --env manip_env/PandaPickAndPlace-v0 --episodes 20 --seed 1000 \\
        --policy scripted --video out.mp4 --summary out.json

Policies: 'planner' (PlannerPolicy: KOMO waypoints and motions, joint_pos), 'scripted' (Cartesian
pick-and-place, ee_delta), 'random', or a path to an SB3 SAC model (.zip).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import manip_env
from manip_env.policies import PlannerPolicy, ScriptedPickPlace


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def make_policy(name: str, env: gym.Env):
    if name == "random":
        return lambda obs: env.action_space.sample(), lambda: None
    if name == "scripted":
        p = ScriptedPickPlace(env)
        return p, p.reset
    if name == "planner":
        p = PlannerPolicy(env)
        return p, p.reset
    path = Path(name)
    if not path.exists():
        raise SystemExit(f"unknown policy {name!r}: use 'random', 'scripted' or the path of an SB3 model")
    from stable_baselines3 import SAC, HerReplayBuffer  # noqa: F401  (HER models need the class importable)
    from stable_baselines3.common.base_class import BaseAlgorithm

    model = BaseAlgorithm.load.__func__(SAC, str(path), env=env)  # SAC is the default trainer
    return (lambda obs: model.predict(obs, deterministic=True)[0]), lambda: None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="manip_env/PandaPickAndPlace-v0", choices=sorted(manip_env.ENV_IDS))
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--policy", default="planner")
    ap.add_argument("--object-shape", default="box", choices=["box", "cylinder", "capsule"])
    ap.add_argument("--control-mode", default=None, choices=["joint_pos", "joint_delta", "ee_delta"],
                    help="default: joint_pos for the planner, ee_delta otherwise")
    ap.add_argument("--video", type=Path, default=None, help="write an mp4 of the first episodes")
    ap.add_argument("--video-episodes", type=int, default=2)
    ap.add_argument("--summary", type=Path, default=None, help="write the summary as JSON")
    args = ap.parse_args()

    render = "rgb_array" if args.video else None
    mode = args.control_mode or ("joint_pos" if args.policy == "planner" else "ee_delta")
    env = gym.make(args.env, control_mode=mode, object_shape=args.object_shape,
                   render_mode=render, width=480, height=360)
    env.action_space.seed(args.seed)
    policy, reset_policy = make_policy(args.policy, env)
    frames: list[np.ndarray] = []
    results = []
    t0 = time.perf_counter()
    for ep in tqdm(range(args.episodes), desc=f"{args.policy} on {args.env}", unit="ep"):
        obs, info = env.reset(seed=args.seed + ep)
        reset_policy()
        done, steps, ret = False, 0, 0.0
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            ret += reward
            steps += 1
            done = terminated or truncated
            if args.video and ep < args.video_episodes:
                frames.append(env.render())
        diag = getattr(policy, "diag", None)
        results.append({"seed": args.seed + ep, "success": bool(info["is_success"]), "return": ret,
                        "steps": steps, "final_distance": info["goal_distance"],
                        "physics_error": info.get("physics_error"),
                        "planning_time_s": dict(diag.planning_time) if diag else {},
                        "failure": (diag.failure if diag and diag.failure else None) if not info["is_success"] else None})
    wall = time.perf_counter() - t0
    n_ok = sum(r["success"] for r in results)
    lo, hi = wilson_interval(n_ok, len(results))
    dist = np.array([r["final_distance"] for r in results])
    summary = {"env": args.env, "policy": args.policy, "object_shape": args.object_shape,
               "episodes": len(results), "success_rate": n_ok / max(1, len(results)), "success_ci95": [lo, hi],
               "within_2cm": float(np.mean(dist < 0.02)) if len(dist) else 0.0,
               "median_final_distance_m": float(np.median(dist)) if len(dist) else None,
               "wall_time_s": wall, "episodes_detail": results}
    plan_times = [sum(r["planning_time_s"].values()) for r in results if r["planning_time_s"]]
    if plan_times:
        stages = sorted({k for r in results for k in r["planning_time_s"]})
        summary["planning_time_median_s"] = {k: float(np.median([r["planning_time_s"].get(k, 0.0) for r in results]))
                                             for k in stages}
        summary["planning_time_median_s"]["total"] = float(np.median(plan_times))
    failures: dict[str, int] = {}
    for r in results:
        if not r["success"]:
            reason = r["failure"] or r["physics_error"] or "plan executed, object not at the goal"
            failures[reason] = failures.get(reason, 0) + 1
    summary["failure_reasons"] = failures
    print(f"\n{args.env} / {args.policy} / {args.object_shape}: success {n_ok}/{len(results)} "
          f"= {summary['success_rate']:.1%} (95% CI {lo:.1%}..{hi:.1%}), within 2 cm {summary['within_2cm']:.1%}, "
          f"median final distance {summary['median_final_distance_m']:.4f} m, {wall:.1f} s")
    if "planning_time_median_s" in summary:
        print("median planning time per episode [s]: " + ", ".join(f"{k} {v:.3f}" for k, v in
                                                                  summary["planning_time_median_s"].items()))
    for reason, count in summary["failure_reasons"].items():
        print(f"  {count:3d} x {reason}")
    if args.summary:
        args.summary.parent.mkdir(parents=True, exist_ok=True)
        args.summary.write_text(json.dumps(summary, indent=2))
        print(f"summary: {args.summary}")
    if args.video and frames:
        import imageio.v2 as imageio

        args.video.parent.mkdir(parents=True, exist_ok=True)
        imageio.mimsave(args.video, frames, fps=env.metadata["render_fps"], macro_block_size=8)
        print(f"video: {args.video} ({len(frames)} frames)")
    env.close()


if __name__ == "__main__":
    main()
