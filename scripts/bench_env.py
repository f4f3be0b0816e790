#!/usr/bin/env python
"""Env stepping speed: every id and control mode, against the physics limit measured in the same run.

    python scripts/bench_env.py [--steps 2000] [--fetch-python /path/to/venv/bin/python]
    python scripts/bench_env.py --vector [--vector-mode joint_pos] [--sizes 1 2 4 8 16]
    python scripts/bench_env.py --images [--steps 300]
    python scripts/bench_env.py --objects [--counts 1 2 3 5]

Columns: single-process env steps/s (random actions, through gym.make's wrappers), the physics
limit (raw ``mj_step`` x substeps replaying the same controls from the same state), their ratio, and 2-worker
AsyncVectorEnv steps/s. Reference envs (Gymnasium-Robotics Fetch, panda-gym) are timed in the
same run when importable here, or via ``--fetch-python`` (Fetch needs mujoco < 3.17: a separate venv).

``--vector``: env steps/s of N envs for each N, side by side in one run: the batched vector env
(``gym.make_vec(..., vectorization_mode="vector_entry_point")``, threads), Gymnasium's
``SyncVectorEnv`` and ``AsyncVectorEnv`` (N processes), SB3's ``SubprocVecEnv`` (N processes), one
env in one process, and two physics limits of N x substeps x ``mj_step`` on all cores: Python
threads each stepping their share of the MjData, and ``mujoco.rollout`` (its C++ thread pool),
replaying the batched env's own controls from its start states.

``--images``: ee_delta env steps/s with camera observations (rgb, rgbd; 1 and 2 cameras; 84x84 and
128x128; rgb also with ``robot_look="mesh"``, the Franka's visual meshes) against the bare cost of
the same work in the same run: ``mj_step`` x substeps plus ``mujoco.Renderer`` calls (update_scene, render; depth a second render) for each camera, made with
the observations' settings (no shadow map, no multisampling, no reflections) on the same model;
and one frame of ``mujoco.Renderer`` at MuJoCo's default quality for reference.

``--objects``: how the cost grows with the number of objects: PandaStack-v0 with 1, 2, 3 and 5
boxes, env steps/s in ee_delta and joint_pos against the physics limit of the same scene.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"  # before mujoco is imported: headless rendering (--images)

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import manip_env  # noqa: E402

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


def _step_and_record(env: gym.Env, steps: int, warmup: int) -> tuple[float, tuple, np.ndarray]:
    """Step ``env`` with seeded random actions: (steps/s after ``warmup`` steps, the (qpos, qvel) it
    started the timed steps from, their controls [steps x nu]) for a replay of the same physics."""
    u = env.unwrapped
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(steps)]
    for a in actions[:warmup]:
        env.step(a)
    start = u.data.qpos.copy(), u.data.qvel.copy()
    ctrls = np.zeros((steps, u.model.nu))
    t = time.perf_counter()
    for i, a in enumerate(actions):
        env.step(a)
        ctrls[i] = u.data.ctrl
    return steps / (time.perf_counter() - t), start, ctrls


def _replay(u, start: tuple, ctrls: np.ndarray, renderers: list = ()) -> float:
    """Steps/s of raw mj_step x substeps replaying ``ctrls`` from ``start`` (qpos, qvel), each step
    also rendering with every (mujoco.Renderer, camera) of ``renderers``."""
    m, d = u.model, u.data
    d.qpos[:], d.qvel[:] = start
    mujoco.mj_forward(m, d)
    t = time.perf_counter()
    for c in ctrls:
        d.ctrl[:] = c
        mujoco.mj_step(m, d, nstep=u.n_substeps)
        for r, cam in renderers:
            r.update_scene(d, camera=cam)
            r.render()
    return len(ctrls) / (time.perf_counter() - t)


def time_env(env: gym.Env, steps: int) -> tuple[float, float]:
    """(env steps/s, physics-limit steps/s): the limit replays the env's own controls with raw mj_step."""
    rate, start, ctrls = _step_and_record(env, steps, warmup=50)
    return rate, _replay(env.unwrapped, start, ctrls)


ENV_ID = "manip_env/PandaPickAndPlace-v0"


def _rate(venv, n_envs: int, steps: int, sample, warmup: int = 10) -> float:
    """Env steps/s of a reset vector env (N sub-steps per step) over ``steps`` env steps, after a warm-up."""
    for _ in range(warmup):
        venv.step(sample())
    n = max(1, steps // n_envs)
    t = time.perf_counter()
    for _ in range(n):
        venv.step(sample())
    return n * n_envs / (time.perf_counter() - t)


def time_vector(env_id: str, mode: str, steps: int) -> float:
    """AsyncVectorEnv with 2 workers (the per-id table's last column)."""
    envs = gym.vector.AsyncVectorEnv([lambda: gym.make(env_id, control_mode=mode) for _ in range(2)])
    envs.reset(seed=0)
    envs.action_space.seed(0)
    rate = _rate(envs, 2, steps, envs.action_space.sample, warmup=20)
    envs.close()
    return rate


def time_batched(mode: str, n_envs: int, steps: int) -> dict[str, float]:
    """The batched env, then its physics replayed from the same start states with the controls it
    sent: on all cores by the env's own thread pool (``_physics``: no Python between the steps),
    and by ``mujoco.rollout``'s C++ threads."""
    venv = gym.make_vec(ENV_ID, num_envs=n_envs, vectorization_mode="vector_entry_point", control_mode=mode)
    u = venv.unwrapped
    rng = np.random.default_rng(0)
    space = venv.action_space
    actions = [rng.uniform(space.low, space.high).astype(space.dtype) for _ in range(max(1, steps // n_envs))]
    venv.reset(seed=0)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    size = mujoco.mj_stateSize(u.envs[0].model, spec)
    start = np.zeros((n_envs, size))
    for i, e in enumerate(u.envs):
        mujoco.mj_getState(e.model, e.data, start[i], spec)
    ctrls = np.zeros((len(actions), n_envs, u.envs[0].model.nu))
    t = time.perf_counter()
    for k, a in enumerate(actions):
        venv.step(a)
        ctrls[k] = [e.data.ctrl for e in u.envs]  # (NextStep resets leave the last controls: same cost)
    out = {"batched": len(actions) * n_envs / (time.perf_counter() - t)}

    def restore() -> None:
        for i, e in enumerate(u.envs):
            mujoco.mj_setState(e.model, e.data, start[i], spec)
            mujoco.mj_forward(e.model, e.data)

    restore()
    live = list(range(n_envs))
    t = time.perf_counter()
    for c in ctrls:
        for e, ci in zip(u.envs, c):
            e.data.ctrl[:] = ci
        u._physics(live)
    out["physics"] = len(actions) * n_envs / (time.perf_counter() - t)
    try:
        from mujoco import rollout

        restore()
        full = mujoco.mjtState.mjSTATE_FULLPHYSICS
        state = np.stack([np.zeros(mujoco.mj_stateSize(e.model, full)) for e in u.envs])
        for i, e in enumerate(u.envs):
            mujoco.mj_getState(e.model, e.data, state[i], full)
        substeps = u.envs[0].n_substeps
        models = [e.model for e in u.envs]
        datas = [mujoco.MjData(models[0]) for _ in range(u.num_threads)]
        with rollout.Rollout(nthread=u.num_threads) as r:
            t = time.perf_counter()
            for c in ctrls:
                states, _ = r.rollout(models, datas, state, np.repeat(c[:, None], substeps, axis=1), nstep=substeps)
                state = states[:, -1]
            out["rollout"] = len(actions) * n_envs / (time.perf_counter() - t)
    except (ImportError, AttributeError, TypeError) as e:  # a mujoco without the rollout module
        print(f"  mujoco.rollout not timed: {e}")
    venv.close()
    return out


def time_peers(mode: str, n_envs: int, steps: int) -> dict[str, float]:
    """Gymnasium's SyncVectorEnv and AsyncVectorEnv, SB3's SubprocVecEnv (N processes each)."""
    from stable_baselines3.common.vec_env import SubprocVecEnv

    out: dict[str, float] = {}
    for name, cls in (("sync", gym.vector.SyncVectorEnv), ("async", gym.vector.AsyncVectorEnv)):
        v = cls([lambda: gym.make(ENV_ID, control_mode=mode) for _ in range(n_envs)])
        v.reset(seed=0)
        out[name] = _rate(v, n_envs, steps, v.action_space.sample)
        v.close()
    v = SubprocVecEnv([lambda: gym.make(ENV_ID, control_mode=mode) for _ in range(n_envs)])
    v.seed(0)
    v.reset()
    space = v.action_space
    out["subproc"] = _rate(v, n_envs, steps, lambda: np.stack([space.sample() for _ in range(n_envs)]))
    v.close()
    return out


def vector_table(mode: str, sizes: list[int], steps: int, repeats: int) -> None:
    """Best of ``repeats`` runs per cell, interleaved (this machine's speed drifts by tens of %)."""
    print(f"{ENV_ID}, {mode}, {os.cpu_count()} cores, {steps} env steps per cell, best of {repeats}; env steps/s\n")
    cols = ("one", "batched", "sync", "async", "subproc", "physics", "rollout")
    header = f"{'N':>3s} " + " ".join(f"{c:>8s}" for c in cols) + \
        f" {'batched/one':>12s} {'batched/async':>14s} {'physics/batched':>16s}"
    print(header)
    print("-" * len(header))
    for n in sizes:
        best: dict[str, float] = {}
        for _ in range(repeats):
            env = gym.make(ENV_ID, control_mode=mode)
            r = {"one": time_env(env, steps)[0], **time_batched(mode, n, steps), **time_peers(mode, n, steps)}
            env.close()
            best = {k: max(v, best.get(k, 0.0)) for k, v in r.items()}
        cells = " ".join(f"{best.get(c, float('nan')):8.0f}" for c in cols)
        print(f"{n:3d} {cells} {best['batched'] / best['one']:11.2f}x {best['batched'] / best['async']:13.2f}x "
              f"{best['physics'] / best['batched']:15.2f}x", flush=True)


def _bare_renderers(model: mujoco.MjModel, size: int, n: int, quality: str) -> list:
    from manip_env.sensors import QUALITIES

    q, vq = QUALITIES[quality], model.vis.quality
    saved = vq.shadowsize, vq.offsamples
    vq.shadowsize, vq.offsamples = q.shadowsize, q.offsamples
    try:
        renderers = [mujoco.Renderer(model, size, size) for _ in range(n)]
    finally:
        vq.shadowsize, vq.offsamples = saved
    for r in renderers:
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = q.shadowsize > 0
        r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = q.reflections
    return renderers


def time_images(env_id: str, obs_mode: str, cameras: tuple[str, ...], size: int, steps: int,
                look: str = "primitive") -> tuple[float, float]:
    """(env steps/s, bare steps/s): the bare loop replays the env's controls with mj_step and renders
    each camera with mujoco.Renderer at the same settings (rgbd: an rgb and a depth render)."""
    env = gym.make(env_id, control_mode="ee_delta", obs_mode=obs_mode, cameras=cameras, image_size=size,
                   robot_look=look)
    u = env.unwrapped
    rate, start, ctrls = _step_and_record(env, steps, warmup=20)
    m = u.model
    kinds = [False] * (obs_mode != "depth") + [True] * (obs_mode != "rgb")  # depth rendering off / on
    renderers = [(r, cam, depth) for cam in cameras for r, depth in zip(_bare_renderers(m, size, len(kinds), "fast"),
                                                                         kinds)]
    for r, _, depth in renderers:
        if depth:
            r.enable_depth_rendering()
    bare = _replay(u, start, ctrls, [(r, cam) for r, cam, _ in renderers])
    for r, *_ in renderers:
        r.close()
    env.close()
    return rate, bare


def image_table(steps: int) -> None:
    env_id = "manip_env/PandaPickAndPlace-v0"
    env = gym.make(env_id)
    env.reset(seed=0)
    u = env.unwrapped
    default = _bare_renderers(u.model, 84, 1, "high")[0]
    default.update_scene(u.data, camera="front")
    default.render()
    t = time.perf_counter()
    for _ in range(10):
        default.update_scene(u.data, camera="front")
        default.render()
    frame_ms = (time.perf_counter() - t) / 10 * 1e3
    default.close()
    print(f"{env_id}, ee_delta, {steps} steps per row; one 84x84 frame of mujoco.Renderer at MuJoCo's default "
          f"quality (4096 shadow map, 4x multisampling): {frame_ms:.1f} ms\n")
    header = f"{'obs_mode':9s} {'look':9s} {'cameras':15s} {'size':>5s} {'steps/s':>8s} {'ms/step':>8s} {'bare/s':>8s} {'env/bare':>9s}"
    print(header)
    print("-" * len(header))
    for obs_mode, look in (("rgb", "primitive"), ("rgbd", "primitive"), ("rgb", "mesh")):
        for cameras in (("front",), ("front", "wrist")):
            for size in (84, 128):
                rate, bare = time_images(env_id, obs_mode, cameras, size, steps, look)
                print(f"{obs_mode:9s} {look:9s} {'+'.join(cameras):15s} {size:5d} {rate:8.0f} {1e3 / rate:8.2f} {bare:8.0f} "
                      f"{bare / rate:8.2f}x", flush=True)


def objects_table(counts: list[int], steps: int) -> None:
    """Env steps/s and the physics limit of the same scene for Stack scenes of each box count."""
    print(f"PandaStack-v0, random actions, {steps} steps per cell\n")
    header = f"{'boxes':>5s} {'mode':10s} {'steps/s':>9s} {'physics/s':>10s} {'step/physics':>13s} {'obs entries':>12s}"
    print(header)
    print("-" * len(header))
    for n in counts:
        for mode in ("ee_delta", "joint_pos"):
            env = gym.make("manip_env/PandaStack-v0", control_mode=mode, n_objects=n)
            rate, limit = time_env(env, steps)
            size = env.observation_space["observation"].shape[0]
            print(f"{n:5d} {mode:10s} {rate:9.0f} {limit:10.0f} {limit / rate:12.2f}x {size:12d}", flush=True)
            env.close()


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
    ap.add_argument("--vector", action="store_true", help="only the vector env table (see above)")
    ap.add_argument("--vector-mode", default="joint_pos", choices=["joint_pos", "joint_delta", "ee_delta"])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    ap.add_argument("--repeats", type=int, default=3, help="--vector: best of this many runs per cell")
    ap.add_argument("--images", action="store_true", help="only the camera observation table (see above)")
    ap.add_argument("--objects", action="store_true", help="only the table of Stack scenes by box count (see above)")
    ap.add_argument("--counts", type=int, nargs="+", default=[1, 2, 3, 5], help="--objects: box counts")
    args = ap.parse_args()
    if args.objects:
        objects_table(args.counts, args.steps)
        return
    if args.images:
        image_table(args.steps)
        return
    if args.vector:
        vector_table(args.vector_mode, args.sizes, args.steps, args.repeats)
        return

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
