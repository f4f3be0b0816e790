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
  from ``--bc-minutes`` of behaviour cloning and keeps a behaviour-cloning loss on them unless both
  critics prefer the actor's own action (the Q-filter; Nair et al. 2018; ``learning.qfilter.DemoSAC``,
  weight ``--bc-weight``; SAC's term scaled by its mean |Q| as in TD3+BC, the actor still for the
  first ``--critic-warmup`` gradient steps, then at ``--actor-lr``, exploring with a fixed std 0.1,
  a fixed entropy weight 0.01); the saved policy is the best of evaluations every
  ``--select-every`` env steps on seeds of their own (the cloned start included); with
  ``--algo tqc`` without the loss and the filter.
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

import manip_env  # noqa: F401
from manip_env import cli
from manip_env.errors import ManipEnvError
from manip_env.learning.settings import BC_SCHEDULES, TrainSettings
from manip_env.learning.settings import METHOD_NAMES as METHODS


def train(method: str, env_id: str, control_mode: str = "ee_delta", seed: int = 0, minutes: float = 10.0,
          out: str | Path = "runs/model", **options: Any) -> dict[str, Any]:
    """Train ``method`` within ``minutes`` of wall time (demonstration recording included); writes
    ``out/model.zip`` and ``out/policy.json``; returns what it did (times, steps, losses).
    ``options``: any other field of :class:`TrainSettings` (``demos``, ``dataset``, ``algo``,
    ``action_noise``, ``env_kwargs``, ...: its docstring says what each does)."""
    import dataclasses

    fields = {f.name for f in dataclasses.fields(TrainSettings)}
    for key in options:
        if key not in fields:
            raise ManipEnvError(f"train() got an unknown option {key!r}; TrainSettings' fields: {sorted(fields)}")
    return run(TrainSettings(method, env_id, control_mode, seed, minutes, Path(out), **options))


def run(s: TrainSettings) -> dict[str, Any]:
    """Train as ``s`` says (``train``'s body): the model and policy.json in ``s.out``; the log."""
    import dataclasses

    import torch

    from manip_env.learning.methods import METHODS as RUNS

    s = dataclasses.replace(s, out=Path(s.out), pose_bias=tuple(s.pose_bias),
                            env_kwargs={"observation": "full", **s.env_kwargs})  # the expert reads the joints
    t0 = time.perf_counter()
    deadline = t0 + s.minutes * 60
    out = s.out
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(s.seed)
    torch.set_num_threads(1)  # SB3's small networks: one thread is quicker, and rows run side by side
    env = gym.make(s.env, control_mode=s.control_mode, **s.env_kwargs)
    if env.unwrapped.obs_mode != "state" and s.method not in ("bc", "dagger"):
        raise ManipEnvError(f"--method {s.method} learns from the state; camera observations (--obs-mode "
                            f"{env.unwrapped.obs_mode}) train with --method bc or dagger")
    log: dict[str, Any] = {"method": s.method, "env": s.env, "control_mode": s.control_mode, "seed": s.seed,
                           "algo": s.algo, "env_kwargs": s.env_kwargs, "t0": t0}
    if s.net_arch is not None:
        log["net_arch"] = list(s.net_arch)
    if s.method in ("bc", "dagger", "sac_demos"):
        log["bc_schedule"] = s.bc_schedule
    model = RUNS[s.method](s, env, deadline, log)
    del log["t0"]
    log["train_s"] = time.perf_counter() - t0
    model.save(out / "model.zip")
    (out / "policy.json").write_text(json.dumps(log, indent=1))
    return log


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
    meta = trained_settings(path)
    if env is not None and meta:  # the model's own settings say which env it needs
        u = env.unwrapped
        trained = (meta["env"], meta["control_mode"])
        given = (u.spec.id if u.spec is not None else None, u.control_mode)
        if given[0] is not None and given != trained:
            raise ManipEnvError(f"model {path} was trained on {trained[0]} in {trained[1]} ({meta_path}); "
                                f"it was given {given[0]} in {given[1]}: run it with --env {trained[0]} "
                                f"--control-mode {trained[1]}")
        check_camera_settings(path, meta.get("env_kwargs", {}), u)
    if env is None:
        if not meta:
            raise ManipEnvError(f"{meta_path} is missing: pass the env the model was trained on")
        env = gym.make(meta["env"], control_mode=meta["control_mode"], **meta.get("env_kwargs", {}))
    if meta.get("method") == "residual" and not hasattr(env, "planner_action"):
        from manip_env.learning.methods.residual import perceiving_config
        from manip_env.learning.residual import ResidualPlannerWrapper

        env = ResidualPlannerWrapper(env, meta["residual_scale"],
                                     perceiving_config(meta["env"], meta.get("pose_noise", 0.0),
                                                        meta.get("pose_bias", (0.0, 0.0))),
                                     meta.get("planner_action_input", False))
    model = load_model(path, env, meta.get("algo"))
    return env, (lambda obs: model.predict(obs, deterministic=True)[0])


def trained_settings(path: str | Path) -> dict:
    """What the ``policy.json`` beside a model (``DIR/model.zip`` or DIR) says it was trained on
    (env, control_mode, env_kwargs, ...); {} where there is none."""
    path = Path(path)
    meta = (path if path.is_dir() else path.parent) / "policy.json"
    if not meta.is_file():
        return {}
    try:
        return json.loads(meta.read_text())
    except ValueError:
        raise ManipEnvError(f"{meta} is not JSON (manip-train writes it beside model.zip)") from None


def check_camera_settings(path: Path, env_kwargs: dict, u) -> None:
    """A model trained on camera observations runs on an env with the same obs mode, cameras and
    image size (and a state model on the state)."""
    from manip_env.sensors import check_image_size

    trained = (env_kwargs.get("obs_mode", "state"), tuple(env_kwargs.get("cameras", ("front", "wrist"))),
               check_image_size(env_kwargs.get("image_size", 84)))
    given = (u.obs_mode, tuple(u.cameras), tuple(u.image_size))
    if trained[0] == given[0] == "state":
        return
    if trained != given:
        flags = cli.camera_flags(trained[0], trained[1], trained[2][0])
        raise ManipEnvError(f"model {path} was trained on obs_mode={trained[0]!r}, cameras={trained[1]}, image size "
                            f"{trained[2]}; it was given obs_mode={given[0]!r}, cameras={given[1]}, image size "
                            f"{given[2]}: run it with {flags}")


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
    ap.add_argument("--demos", type=cli.positive_int, default=300, help="planner episodes recorded for bc/dagger/sac_demos (the documented rows: 300)")
    ap.add_argument("--dataset", default=None, help="a Minari dataset id to learn from instead of recording")
    ap.add_argument("--workers", type=cli.positive_int, default=1, help="processes recording demonstrations")
    ap.add_argument("--action-noise", type=cli.nonnegative_float, default=0.15,
                    help="std of the noise on the demonstrations' executed arm actions (DART; 0: none)")
    ap.add_argument("--residual-scale", type=cli.positive_float, default=0.1,
                    help="residual: its share of the action range (0.1 lifted the planner most under a pose bias)")
    ap.add_argument("--pose-noise", type=cli.nonnegative_float, default=0.0, metavar="M",
                    help="residual: std [m] of the noise on the object position the planner perceives")
    ap.add_argument("--critic-warmup", type=cli.positive_int, default=2000,
                    help="residual and sac_demos: gradient steps during which only the critic learns (the actor stays still)")
    ap.add_argument("--pose-bias", type=cli.finite_float, nargs=2, default=(0.0, 0.0), metavar=("X", "Y"),
                    help="residual: constant offset [m] of the object x, y the planner perceives")
    ap.add_argument("--planner-action-input", action="store_true",
                    help="residual: the learner also observes the planner's action")
    ap.add_argument("--dagger-beta", type=cli.probability, default=0.0,
                    help="dagger: probability that a step of the first round executes the planner's action "
                         "(halved each round; 0: the learner alone)")
    ap.add_argument("--bc-weight", type=cli.nonnegative_float, default=20.0,
                    help="sac_demos (sac): weight of the Q-filtered behaviour-cloning loss on the demonstrations")
    cli.add_camera_arguments(ap)
    ap.add_argument("--no-q-filter", action="store_true",
                    help="sac_demos (sac): the behaviour-cloning loss on every demonstration, also where both "
                         "critics prefer the actor's own action")
    ap.add_argument("--actor-lr", type=cli.positive_float, default=1e-5,
                    help="sac_demos (sac): the actor's learning rate once it learns (the critic's: 3e-4)")
    ap.add_argument("--bc-minutes", type=cli.nonnegative_float, default=5.0,
                    help="sac_demos: minutes of behaviour cloning before RL")
    ap.add_argument("--select-every", type=cli.nonnegative_int, default=5000, metavar="STEPS",
                    help="sac_demos: evaluate the policy every STEPS env steps on seeds of its own and save the "
                         "best (0: save the last)")
    ap.add_argument("--select-episodes", type=cli.positive_int, default=50,
                    help="sac_demos: episodes per model-selection evaluation")
    ap.add_argument("--bc-schedule", default="constant", choices=BC_SCHEDULES,
                    help="behaviour cloning's learning rate: constant 1e-3, or cosine from 1e-3 to 1e-5")
    ap.add_argument("--net-arch", type=cli.positive_int, nargs="+", default=None, metavar="N",
                    help="hidden layer sizes of the learned networks (default: SB3's, 256 256)")
    ap.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                    help="an env or task option (repeatable), e.g. 'visual_randomization={colors: 0.3}'")
    args = ap.parse_args(argv)
    own_flags = {k: v for k, v in cli.FLAG_OPTIONS.items() if k in ("control_mode", "obs_mode", "cameras", "image_size")}
    env_kwargs = {**cli.camera_options(args), **cli.parse_options(args.option, own_flags)}
    log = run(TrainSettings(args.method, args.env, args.control_mode, args.seed, args.minutes, args.out,
                            demos=args.demos, dataset=args.dataset, algo=args.algo, workers=args.workers,
                            residual_scale=args.residual_scale, pose_noise=args.pose_noise,
                            pose_bias=tuple(args.pose_bias), planner_action_input=args.planner_action_input,
                            action_noise=args.action_noise, critic_warmup=args.critic_warmup,
                            bc_weight=args.bc_weight, net_arch=tuple(args.net_arch) if args.net_arch else None,
                            bc_schedule=args.bc_schedule, q_filter=not args.no_q_filter,
                            actor_lr=args.actor_lr, bc_minutes=args.bc_minutes, select_every=args.select_every,
                            select_episodes=args.select_episodes,
                            dagger_beta=args.dagger_beta, env_kwargs=env_kwargs,
                            verbose=1))
    print(json.dumps(log, indent=1))
    cams = f" {cli.camera_flags(args.obs_mode, args.cameras, args.image_size)}" if args.obs_mode != "state" else ""
    cams += "".join(f" --option '{o}'" for o in args.option)
    print(f"model: {args.out / 'model.zip'}; evaluate with: manip-rollout --policy "
          f"{args.out / 'model.zip'} --env {args.env} --control-mode {args.control_mode}{cams}")
