#!/usr/bin/env python
"""Env stepping speed: every id and control mode, against the physics limit measured in the same run.

    python scripts/bench_env.py [--steps 2000] [--fetch-python /path/to/venv/bin/python]

Columns: single-process env steps/s (random actions, through gym.make's wrappers), the physics
limit (raw ``mj_step`` x substeps replaying the same controls from the same state), their ratio, and 2-worker
AsyncVectorEnv steps/s. Reference envs (Gymnasium-Robotics Fetch, panda-gym) are timed in the
same run when importable here, or via ``--fetch-python`` (Fetch needs mujoco < 3.17: a separate venv).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import gymnasium as gym
import mujoco
import numpy as np

import manip_env

REFERENCE_SNIPPET = """
import time, gymnasium as gym
try:
    import gymnasium_robotics
    gym.register_envs(gymnasium_robotics)
except Exception:
    pass
try:
    import panda_gym  # noqa
except Exception:
    pass
env = gym.make("{env_id}")
env.reset(seed=0); env.action_space.seed(0)
for _ in range(50): env.step(env.action_space.sample())
n = {steps}; t = time.perf_counter()
for i in range(n):
    _, _, te, tr, _ = env.step(env.action_space.sample())
    if te or tr: env.reset()
print(n / (time.perf_counter() - t))
"""
REFERENCES = ("FetchPickAndPlace-v4", "PandaPickAndPlace-v3")


def time_env(env: gym.Env, steps: int) -> tuple[float, float]:
    """(env steps/s, physics-limit steps/s): the limit replays the env's own controls with raw mj_step."""
    u = env.unwrapped
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(steps)]
    for a in actions[:50]:
        env.step(a)
    start = u.data.qpos.copy(), u.data.qvel.copy()
    ctrls = np.zeros((steps, u.model.nu))
    t = time.perf_counter()
    for i, a in enumerate(actions):
        env.step(a)
        ctrls[i] = u.data.ctrl
    rate = steps / (time.perf_counter() - t)
    m, d = u.model, u.data
    d.qpos[:], d.qvel[:] = start
    mujoco.mj_forward(m, d)
    t = time.perf_counter()
    for c in ctrls:
        d.ctrl[:] = c
        mujoco.mj_step(m, d, nstep=u.n_substeps)
    return rate, steps / (time.perf_counter() - t)


def time_vector(env_id: str, mode: str, steps: int) -> float:
    envs = gym.vector.AsyncVectorEnv([lambda: gym.make(env_id, control_mode=mode) for _ in range(2)])
    envs.reset(seed=0)
    envs.action_space.seed(0)
    for _ in range(20):
        envs.step(envs.action_space.sample())
    n = steps // 2
    t = time.perf_counter()
    for _ in range(n):
        envs.step(envs.action_space.sample())
    rate = 2 * n / (time.perf_counter() - t)
    envs.close()
    return rate


def time_reference(env_id: str, steps: int, python: str) -> float | None:
    code = REFERENCE_SNIPPET.format(env_id=env_id, steps=steps)
    try:
        out = subprocess.run([python, "-c", code], capture_output=True, text=True, timeout=600)
        return float(out.stdout.strip().splitlines()[-1])
    except Exception:
        return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--fetch-python", default=sys.executable, help="interpreter with gymnasium-robotics / panda-gym")
    ap.add_argument("--no-vector", action="store_true")
    args = ap.parse_args()

    print(f"mujoco {mujoco.__version__}, {args.steps} steps per cell, 25 Hz control, 2 ms physics\n")
    header = f"{'env id':40s} {'mode':12s} {'steps/s':>9s} {'physics/s':>10s} {'step/physics':>13s} {'async x2':>9s}"
    print(header)
    print("-" * len(header))
    ours = {}
    for env_id in manip_env.ENV_IDS:
        for mode in ("joint_pos", "joint_delta", "ee_delta"):
            env = gym.make(env_id, control_mode=mode)
            rate, limit = time_env(env, args.steps)
            vec = float("nan") if args.no_vector else time_vector(env_id, mode, args.steps)
            ours[(env_id, mode)] = rate
            print(f"{env_id:40s} {mode:12s} {rate:9.0f} {limit:10.0f} {limit / rate:12.2f}x {vec:9.0f}", flush=True)
            env.close()

    print("\nreferences (same machine, same run, random actions at 25 Hz):")
    ref_rows = [("manip_env/PandaPickAndPlace-v0", "ee_delta"), ("manip_env/PandaPickAndPlace-v0", "joint_pos")]
    for ref in REFERENCES:
        rate = time_reference(ref, args.steps, args.fetch_python)
        if rate is None:
            print(f"  {ref:24s} not importable with {args.fetch_python}")
            continue
        ratios = ", ".join(f"{mode} {ours[(eid, mode)] / rate:.1f}x" for eid, mode in ref_rows)
        print(f"  {ref:24s} {rate:8.0f} steps/s; PandaPickAndPlace-v0 is faster by: {ratios}")


if __name__ == "__main__":
    main()
