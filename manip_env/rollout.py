"""Roll out a policy in a manip_env environment; print and save a summary, optionally a video.

    manip-rollout --env manip_env/PandaPickAndPlace-v0 --episodes 20 --seed 1000 \\
        --policy planner --workers 2 --video out.mp4 --summary out.json

Episode i uses seed S + i, whichever worker runs it (plans that use the RRT are the exception: OMPL
seeds once per process, so their paths depend on the episodes a worker ran before).
Policies: 'planner' (PlannerPolicy: KOMO waypoints and motions; any control mode), 'scripted' (Cartesian
pick-and-place, ee_delta), 'random', or a model trained by scripts/train.py or the zoo (SAC or TQC .zip).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import manip_env
from manip_env import cli
from manip_env.episodes import run_episode as run_episode_loop
from manip_env.errors import ManipEnvError
from manip_env.parallel import failed, run_tasks
from manip_env.policies import PlannerPolicy, ScriptedPickPlace
from manip_env.policies.planner import DEFAULT_CONFIG, PlannerPolicyConfig


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def make_policy(name: str, env: gym.Env, perception: dict | None = None):
    """(policy, reset(seed)) for a policy name or an SB3 model path; ``perception``: PlannerPolicy
    settings of the planner's perception (perception, pose_noise_position, pose_noise_rotation, pose_bias)."""
    if name == "random":
        return lambda obs: env.action_space.sample(), lambda seed: env.action_space.seed(seed)
    if name == "scripted":
        p = ScriptedPickPlace(env)
        return p, lambda seed: p.reset()
    if name == "planner":
        config = PlannerPolicyConfig.from_yaml(DEFAULT_CONFIG, env.unwrapped.task.name)
        config = dataclasses.replace(config, **(perception or {}))
        p = PlannerPolicy(env, config)
        return p, lambda seed: p.reset(seed=seed)
    path = Path(name)
    if not path.exists():
        raise ManipEnvError(f"--policy {name!r}: no such file; use 'planner', 'scripted', 'random' or the path of "
                            "an SB3 model (DIR/model.zip of manip-train)")
    from manip_env.learning.train import load_policy

    wrapped, act = load_policy(path, env)  # SAC or TQC; residual models step the planner wrapper
    if wrapped is not env:
        return act, lambda seed: None, wrapped
    return act, lambda seed: None


_WORKER: dict = {}


def _setup(args: argparse.Namespace, render: str | None = None) -> None:
    """Build this process's env and policy (once per worker)."""
    extra = {"observation": "full"} if args.policy == "planner" else {}  # the planner reads the joints
    options = {"width": 480, "height": 360, **getattr(args, "env_options", {})}  # the video's size, unless given
    env = gym.make(args.env, control_mode=args.control_mode, object_shape=args.object_shape, render_mode=render,
                   max_joint_delta=args.max_joint_delta, **extra, **cli.camera_options(args), **options)
    env.action_space.seed(args.seed)
    perception = {"pose_noise_position": args.pose_noise, "pose_noise_rotation": args.pose_noise_rotation,
                  "pose_bias": tuple(args.pose_bias), "perception": args.perception}
    policy, reset_policy, *wrapped = make_policy(args.policy, env, perception)
    _WORKER.update(env=wrapped[0] if wrapped else env, policy=policy, reset=reset_policy,
                   warmup_s=policy.warm_up(args.seed) if isinstance(policy, PlannerPolicy) else 0.0)


def run_episode(seed: int, frames: list | None = None) -> dict:
    """One episode in this process's env; frames (a list) collects renders."""
    env, policy = _WORKER["env"], _WORKER["policy"]
    ep = run_episode_loop(env, policy, seed, reset=_WORKER["reset"],
                          after_step=(lambda e: frames.append(env.render())) if frames is not None else None)
    info, diag = ep.info, getattr(policy, "diag", None)
    return {"seed": seed, "success": ep.success, "return": ep.ret,
            "steps": ep.steps, "final_distance": info["goal_distance"],
            "physics_error": info.get("physics_error"),
            "planning_time_s": dict(diag.planning_time) if diag else {},
            "replans": diag.replans if diag else 0,
            "uncertified_motions": diag.uncertified_motions if diag else 0,
            "failure": None if info["is_success"] else failure_reason(info, diag)}


def captioned(frames: list[np.ndarray], result: dict, index: int, count: int, fps: int) -> list[np.ndarray]:
    """An episode's frames with a caption band (episode, seed; at the end its outcome, held for a
    second in green or red), so that episodes back to back in one video are told apart."""
    from PIL import Image, ImageDraw

    def band(frame: np.ndarray, text: str, colour: tuple) -> np.ndarray:
        img = Image.fromarray(frame)
        draw = ImageDraw.Draw(img)
        draw.rectangle([0, 0, img.width, 22], fill=colour)
        draw.text((6, 5), text, fill=(255, 255, 255))
        return np.asarray(img)

    head = f"episode {index + 1}/{count}, seed {result['seed']}"
    out = [band(f, head, (40, 40, 40)) for f in frames]
    if frames:
        end = "success" if result["success"] else f"failed: {result['failure']}"
        out += [band(frames[-1], f"{head}: {end}", (30, 130, 60) if result["success"] else (170, 40, 40))] * fps
    return out


def failure_reason(info: dict, diag) -> str:
    """Why an episode failed: the physics error, the planner's own reason, or where its plan stood."""
    if info.get("physics_error"):
        return f"physics error: {info['physics_error']}"
    if diag is None:
        return "episode ended, goal not reached"
    if diag.failure:
        return diag.failure
    if diag.phase == "done":
        return "plan executed, object not at the goal"
    return f"time limit reached with the plan in phase '{diag.phase}'"


def plot_summary(summary: dict, path: Path, threshold: float) -> None:
    """Final goal distances (histogram, the success threshold marked) and planning time per stage."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    eps = summary["episodes_detail"]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    dist = np.array([e["final_distance"] for e in eps]) * 100
    ax1.hist(dist, bins=np.linspace(0, max(dist.max(), 3 * threshold * 100), 40), color="tab:blue")
    ax1.axvline(threshold * 100, color="tab:red", ls="--", label=f"success threshold {threshold * 100:g} cm")
    ax1.set_xlabel("final distance to the goal [cm]")
    ax1.set_ylabel("episodes")
    ax1.yaxis.get_major_locator().set_params(integer=True)  # whole episodes
    ax1.set_title(f"{summary['env'].split('/')[-1]}: {summary['success_rate']:.1%} success")
    ax1.legend()
    stages = sorted({k for e in eps for k in e["planning_time_s"]})
    if stages:
        ax2.boxplot([[e["planning_time_s"].get(k, 0.0) for e in eps] for k in stages], tick_labels=stages)
        ax2.set_ylabel("planning time per episode [s]")
    else:
        ax2.set_axis_off()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


@cli.command
def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    ap.add_argument("--env", default=None, choices=sorted(manip_env.ENV_IDS),
                    help="default: a model's own (its policy.json), else manip_env/PandaPickAndPlace-v0")
    ap.add_argument("--episodes", type=cli.positive_int, default=10)
    ap.add_argument("--seed", type=cli.seed, default=0, help="episode i uses seed S + i")
    ap.add_argument("--policy", default="planner")
    ap.add_argument("--object-shape", default="box", choices=["box", "cylinder", "capsule"])
    ap.add_argument("--control-mode", default=None, choices=["joint_pos", "joint_delta", "ee_delta", "ee_delta_yaw"],
                    help="default: a model's own (its policy.json), else ee_delta (the env's default)")
    ap.add_argument("--max-joint-delta", type=cli.positive_float, default=0.1, metavar="RAD",
                    help="joint_delta mode: largest joint target offset per step")
    ap.add_argument("--pose-noise", type=cli.nonnegative_float, default=0.0, metavar="M",
                    help="planner: std [m] of Gaussian noise on the perceived object position")
    ap.add_argument("--pose-noise-rotation", type=cli.nonnegative_float, default=0.0, metavar="RAD",
                    help="planner: std [rad] of the noise on the perceived object orientation")
    ap.add_argument("--pose-bias", type=cli.finite_float, nargs=2, default=(0.0, 0.0), metavar=("X", "Y"),
                    help="planner: constant offset [m] of the perceived object x, y (a miscalibrated camera)")
    ap.add_argument("--perception", default="state", choices=["state", "depth"],
                    help="planner: the objects' poses from the state, or fitted to depth images of its own cameras")
    cli.add_camera_arguments(ap)
    ap.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                    help="an env or task option (repeatable), e.g. n_objects=3 for PandaStack-v0")
    ap.add_argument("--max-episode-steps", type=cli.positive_int, default=None, help="default: the id's registered limit")
    ap.add_argument("--workers", type=cli.positive_int, default=1, help="processes running episodes in parallel")
    ap.add_argument("--backend", default="local", choices=["local", "ray"],
                    help="where workers run: local processes or a Ray cluster (episode i keeps seed S + i)")
    ap.add_argument("--address", default=None, help="ray: an existing cluster (default: RAY_ADDRESS, "
                    "else a local one with --workers CPUs)")
    ap.add_argument("--journal", type=Path, default=None, help="append each finished episode to this JSONL "
                    "file; a rerun with it runs only the episodes not finished yet")
    ap.add_argument("--video", type=Path, default=None, help="write an mp4 of the first episodes")
    ap.add_argument("--video-episodes", type=cli.positive_int, default=2, help="how many episodes --video shows")
    ap.add_argument("--summary", type=Path, default=None, help="write the summary as JSON")
    ap.add_argument("--plot", type=Path, default=None, help="write a PNG: final distances, planning times")
    args = ap.parse_args(argv)
    for flag, path in (("--summary", args.summary), ("--plot", args.plot), ("--video", args.video),
                       ("--journal", args.journal)):
        cli.check_output(flag, path)
    from manip_env.learning.train import trained_settings

    trained = {} if args.policy in ("planner", "scripted", "random") else trained_settings(args.policy)
    args.env = args.env or trained.get("env", "manip_env/PandaPickAndPlace-v0")
    args.control_mode = args.control_mode or trained.get("control_mode", "ee_delta")
    args.env_options = cli.parse_options(args.option)
    if args.max_episode_steps is not None:
        args.env_options["max_episode_steps"] = args.max_episode_steps

    seeds = [args.seed + ep for ep in range(args.episodes)]
    n_video = min(args.video_episodes, len(seeds)) if args.video else 0
    frames: list[np.ndarray] = []
    results = []
    t0 = time.perf_counter()
    in_process = args.backend == "local" and args.workers == 1
    if n_video or in_process:
        _setup(args, "rgb_array" if n_video else None)
    setup_s = time.perf_counter() - t0
    for i, seed in enumerate(seeds[:n_video]):  # recorded episodes run here, rendered and captioned
        episode_frames: list[np.ndarray] = []
        results.append(run_episode(seed, episode_frames))
        frames += captioned(episode_frames, results[-1], i, n_video, _WORKER["env"].metadata["render_fps"])
    video_s = time.perf_counter() - t0 - setup_s
    timings: dict = {}
    outcomes = run_tasks(run_episode, seeds[n_video:], setup=None if in_process else _setup, setup_args=(args,),
                         backend=args.backend, workers=args.workers, address=args.address, journal=args.journal,
                         desc=f"{args.policy} on {args.env}", timings=timings)
    lost = [r for r in outcomes if failed(r)]
    results += [r for r in outcomes if not failed(r)]
    wall = time.perf_counter() - t0
    n_ok = sum(r["success"] for r in results)
    lo, hi = wilson_interval(n_ok, len(results))
    dist = np.array([r["final_distance"] for r in results])
    summary = {"env": args.env, "policy": args.policy, "object_shape": args.object_shape,
               "episodes": len(results), "success_rate": n_ok / max(1, len(results)), "success_ci95": [lo, hi],
               "within_2cm": float(np.mean(dist < 0.02)) if len(dist) else 0.0,
               "median_final_distance_m": float(np.median(dist)) if len(dist) else None,
               "wall_time_s": wall, "startup_s": setup_s + timings.get("startup_s", 0.0),
               "warmup_s": _WORKER.get("warmup_s", 0.0), "backend": args.backend, "workers": args.workers,
               "failed_seeds": [{"seed": r["item"], "error": r["error"]} for r in lost],
               "reruns": timings.get("reruns", 0), "episodes_detail": results}
    plan_times = [sum(r["planning_time_s"].values()) for r in results if r["planning_time_s"]]
    if plan_times:
        stages = sorted({k for r in results for k in r["planning_time_s"]})
        summary["planning_time_median_s"] = {k: float(np.median([r["planning_time_s"].get(k, 0.0) for r in results]))
                                             for k in stages}
        summary["planning_time_median_s"]["total"] = float(np.median(plan_times))
    summary["uncertified_motions"] = sum(r.get("uncertified_motions", 0) for r in results)
    failures: dict[str, int] = {}
    for r in results:
        if not r["success"]:
            failures[r["failure"]] = failures.get(r["failure"], 0) + 1
    summary["failure_reasons"] = failures
    print(f"\n{args.env} / {args.policy} / {args.object_shape}: success {n_ok}/{len(results)} "
          f"= {summary['success_rate']:.1%} (95% CI {lo:.1%}..{hi:.1%}), within 2 cm {summary['within_2cm']:.1%}, "
          f"median final distance {summary['median_final_distance_m']:.4f} m, {wall:.1f} s")
    if summary["warmup_s"] > 0:
        print(f"planner warm-up (numba kernels compiled, or loaded from their cache; not in the planning "
              f"times): {summary['warmup_s']:.1f} s")
    if "planning_time_median_s" in summary:
        print("median planning time per episode [s]: " + ", ".join(f"{k} {v:.3f}" for k, v in
                                                                  summary["planning_time_median_s"].items()))
    if summary["uncertified_motions"]:
        print(f"{summary['uncertified_motions']} KOMO motions came closer than the tolerance between slices: "
              f"planned with the RRT instead")
    for reason, count in summary["failure_reasons"].items():
        print(f"  {count:3d} x {reason}")
    unrecorded = len(results) - n_video  # the rendered episodes' time is not the policy's rate
    summary["episodes_per_s"] = (unrecorded / max(wall - summary["startup_s"] - video_s, 1e-9)) if unrecorded else None
    if unrecorded:
        print(f"{summary['episodes_per_s']:.2f} episodes/s after {summary['startup_s']:.1f} s of start-up "
              f"({args.backend}, {args.workers} worker{'s' if args.workers > 1 else ''}"
              f"{f'; the {n_video} recorded episodes not counted' if n_video else ''})")
    if lost:
        again = ("the same command again runs only these" if args.journal else
                 "with --journal F, a rerun would skip the finished episodes")
        print(f"{len(lost)} episodes did not run to the end (not counted above; {again}):")
        for r in lost:
            print(f"  seed {r['item']}: {r['error']}")
    if args.summary:
        args.summary.parent.mkdir(parents=True, exist_ok=True)
        args.summary.write_text(json.dumps(summary, indent=2))
        print(f"summary: {args.summary}")
    if args.plot:
        plot_summary(summary, args.plot, gym.make(args.env).unwrapped.task.config.success_threshold)
        print(f"plot: {args.plot}")
    if args.video and frames:
        import imageio.v2 as imageio

        args.video.parent.mkdir(parents=True, exist_ok=True)
        imageio.mimsave(args.video, frames, fps=_WORKER["env"].metadata["render_fps"], macro_block_size=8)
        print(f"video: {args.video} ({len(frames)} frames)")
    if "env" in _WORKER:
        _WORKER["env"].close()


if __name__ == "__main__":
    main()
