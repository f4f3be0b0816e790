"""Depth perception's pose error: the planner's estimate of the object against the simulator's.

    python scripts/bench_perception.py [--seeds 20] [--seed 900]

Per task and shape, on held-out seeds: the error at reset (the object alone on the table: position
median / max [mm], a box's yaw modulo its quarter turn [deg], a capsule's axis [deg]), then through
whole planner episodes (every step: the hand hiding part of the object, carrying it, pushing it):
median, 95th percentile and max [mm]; and the time per estimate (renders of the policy's depth
cameras, clustering, fit) [ms]. The planner's success with depth perception is manip-rollout's
(``--perception depth``).
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

import manip_env  # noqa: E402,F401
from manip_env.policies import PlannerPolicy, PlannerPolicyConfig  # noqa: E402
from manip_env.rollout import DEFAULT_CONFIG  # noqa: E402

ROWS = [("manip_env/PandaPickAndPlace-v0", "joint_pos", "box"), ("manip_env/PandaPickAndPlace-v0", "joint_pos", "cylinder"),
        ("manip_env/PandaPickAndPlace-v0", "joint_pos", "capsule"), ("manip_env/PandaPush-v0", "ee_delta", "box")]


def angle_error(shape: str, true_q: np.ndarray, seen_q: np.ndarray) -> float:
    """[deg] a box's turn modulo its quarter turn; a capsule's axis direction (either end); 0 for a
    cylinder (symmetric about its axis)."""
    Rt, Rs = Rotation.from_quat(true_q, scalar_first=True), Rotation.from_quat(seen_q, scalar_first=True)
    if shape == "box":
        turn = np.rad2deg((Rt.inv() * Rs).magnitude())
        return float(min(turn % 90, 90 - turn % 90))
    if shape == "capsule":
        a, b = Rt.apply([0, 0, 1.0]), Rs.apply([0, 0, 1.0])
        return float(np.rad2deg(np.arccos(min(1.0, abs(a @ b)))))
    return 0.0


def row(env_id: str, mode: str, shape: str, seeds: list[int]) -> dict:
    env = gym.make(env_id, control_mode=mode, object_shape=shape)
    config = PlannerPolicyConfig.from_yaml(DEFAULT_CONFIG, env.unwrapped.task.name)
    policy = PlannerPolicy(env, PlannerPolicyConfig(**{**config.__dict__, "perception": "depth"}))
    at_reset, angles, tracked, times = [], [], [], []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        policy.reset(seed=seed)
        t = time.perf_counter()
        seen = policy.perception.observe(obs)["observation"]
        times.append(time.perf_counter() - t)
        true = obs["observation"]
        at_reset.append(np.linalg.norm(seen[22:25] - true[22:25]) * 1e3)
        angles.append(angle_error(shape, true[25:29], seen[25:29]))
        done = False
        while not done:
            seen = policy.perception.observe(obs)["observation"]
            tracked.append(np.linalg.norm(seen[22:25] - obs["observation"][22:25]) * 1e3)
            obs, _, terminated, truncated, _ = env.step(policy(obs))
            done = terminated or truncated
    env.close()
    return {"reset_median": np.median(at_reset), "reset_max": np.max(at_reset), "angle_max": np.max(angles),
            "track_median": np.median(tracked), "track_p95": np.percentile(tracked, 95), "track_max": np.max(tracked),
            "ms": 1e3 * np.median(times), "cameras": "+".join(config.depth_cameras)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20, help="held-out seeds per row")
    ap.add_argument("--seed", type=int, default=900, help="the first seed")
    args = ap.parse_args()
    seeds = list(range(args.seed, args.seed + args.seeds))
    header = (f"{'env':32s} {'mode':9s} {'shape':8s} {'reset med/max mm':>17s} {'angle max':>9s} "
              f"{'episode med/p95/max mm':>23s} {'ms':>5s}")
    print(f"{args.seeds} seeds from {args.seed}\n{header}\n{'-' * len(header)}")
    for env_id, mode, shape in ROWS:
        r = row(env_id, mode, shape, seeds)
        print(f"{env_id:32s} {mode:9s} {shape:8s} {r['reset_median']:8.1f} /{r['reset_max']:6.1f} {r['angle_max']:8.1f}d "
              f"{r['track_median']:9.1f} /{r['track_p95']:5.1f} /{r['track_max']:5.1f} {r['ms']:5.1f}", flush=True)
    print(f"depth cameras: {r['cameras']}")


if __name__ == "__main__":
    main()
