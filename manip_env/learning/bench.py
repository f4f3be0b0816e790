"""The learning benchmark: each row trains one method on one env and seed within a budget, then
evaluates it on 100 held-out seeds; rows run in parallel processes. Results are a table
(markdown, JSON) and learning curves (success against env steps and wall time, PNG).

    python scripts/bench_learning.py --suite reach --seeds 0 1 2 --workers 2 --out bench_results/learning
    python scripts/bench_learning.py --suite pick_and_place --seeds 0 --minutes 6 --workers 2
    python scripts/bench_learning.py --suite stack --seeds 0 --minutes 60 --workers 2 --demos 100
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from manip_env import cli
from manip_env.errors import ManipEnvError


@dataclass
class Row:
    env: str
    method: str  # sac_her, tqc_her (pure RL); bc, dagger, sac_demos, residual; planner
    seed: int = 0
    steps: int = 20_000  # env-step budget of RL methods
    minutes: float | None = None  # wall-time budget (stops earlier than steps where set)
    settings: str = "sb3"  # 'sb3' (SB3's defaults + HER), 'zoo' (configs/rl), or 'fast' (throughput)
    control_mode: str = "ee_delta"
    demos: int = 300  # planner episodes recorded for bc, dagger, sac_demos
    result: dict = field(default_factory=dict)


FAST = {"train_freq": 4, "gradient_steps": 2}  # see the README: most env steps/s that still learn Reach


def _make_env(env_id: str, control_mode: str):
    import gymnasium as gym

    if env_id.startswith("Panda") and env_id.endswith("-v3"):  # panda-gym's (pybullet) reference
        import panda_gym  # noqa: F401

        return gym.make(env_id)
    import manip_env  # noqa: F401

    return gym.make(env_id, control_mode=control_mode)


def run_rl(row: Row, eval_episodes: int, curve_every: int, curve_episodes: int) -> dict:
    import torch

    from manip_env.learning.evaluation import evaluate, sb3_callback
    from manip_env.learning.rl import make_model, sb3_defaults, wall_clock_budget, zoo_hyperparams

    torch.set_num_threads(1)
    algo = row.method.split("_")[0]
    env, eval_env = _make_env(row.env, row.control_mode), _make_env(row.env, row.control_mode)
    if row.settings == "zoo":
        hp = zoo_hyperparams(algo, row.env)
    else:
        hp = sb3_defaults(algo)
        if row.settings == "fast":
            hp.update(FAST)
    horizon = env.spec.max_episode_steps if env.spec is not None else None
    if horizon and hp.get("learning_starts", 100) <= horizon:  # HER samples only after a whole episode
        hp["learning_starts"] = horizon + 1  # (SB3's 100 < Stack's 200 steps: SB3 raises otherwise)
    model = make_model(algo, env, hp, row.seed)
    curve: list = []
    callbacks = [sb3_callback(eval_env, curve_every, curve_episodes, curve)]
    if row.minutes:
        callbacks.append(wall_clock_budget(row.minutes * 60))
    t = time.perf_counter()
    model.learn(row.steps, callback=callbacks)
    train_s = time.perf_counter() - t - callbacks[0].eval_time
    rate = evaluate(eval_env, lambda o: model.predict(o, deterministic=True)[0], eval_episodes)
    return {"success": rate, "env_steps": int(model.num_timesteps), "train_s": train_s,
            "steps_per_s": model.num_timesteps / train_s, "curve": curve}


def run_row(args: tuple) -> Row:
    """One row; a row that raises is returned with ``result["error"]`` (its traceback) so the
    other rows still finish and land in the table."""
    import traceback

    row, eval_episodes, curve_every, curve_episodes = args
    try:
        if row.method in ("sac_her", "tqc_her"):
            row.result = run_rl(row, eval_episodes, curve_every, curve_episodes)
        else:
            from manip_env.learning.train import train_and_evaluate

            row.result = train_and_evaluate(row, eval_episodes)
    except Exception:
        row.result = {"error": traceback.format_exc()}
        print(f"row {row.env} {row.method} {row.settings} seed {row.seed} failed:\n{row.result['error']}", flush=True)
    return row


_PNP, _PUSH = "manip_env/PandaPickAndPlace-v0", "manip_env/PandaPush-v0"
_STACK = "manip_env/PandaStack-v0"
SUITES = {  # (env, method, settings); run pick-and-place and push with --minutes
    "reach": [("manip_env/PandaReach-v0", "sac_her", "sb3"), ("manip_env/PandaReach-v0", "sac_her", "zoo"),
              ("manip_env/PandaReach-v0", "sac_her", "fast"), ("PandaReach-v3", "sac_her", "sb3")],
    "pick_and_place": [(_PNP, "planner", "-"), (_PNP, "bc", "-"), (_PNP, "dagger", "-"), (_PNP, "sac_demos", "sb3"),
                       (_PNP, "residual", "sb3"), (_PNP, "sac_her", "sb3"), (_PNP, "tqc_her", "sb3"),
                       ("PandaPickAndPlace-v3", "sac_her", "sb3")],
    "push": [(_PUSH, "planner", "-"), (_PUSH, "bc", "-"), (_PUSH, "dagger", "-"), (_PUSH, "sac_demos", "sb3"),
             (_PUSH, "sac_her", "sb3"), (_PUSH, "tqc_her", "sb3"), ("PandaPush-v3", "sac_her", "sb3")],
    "stack": [(_STACK, "planner", "-"), (_STACK, "bc", "-"), (_STACK, "dagger", "-"), (_STACK, "sac_demos", "sb3"),
              (_STACK, "sac_her", "sb3"), ("PandaStack-v3", "sac_her", "sb3")],
}


def plot_curves(rows: list[Row], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[tuple, list[Row]] = {}
    for r in rows:
        if r.result.get("curve"):
            groups.setdefault((r.env, r.method, r.settings), []).append(r)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for g, ((env, method, settings), rs) in enumerate(groups.items()):
        label = f"{env.split('/')[-1]} {method} ({settings})"
        for i, r in enumerate(rs):  # one line per seed, one colour per group
            c = np.array(r.result["curve"])
            color = colors[g % len(colors)]
            a1.plot(c[:, 0], c[:, 2] * 100, color=color, alpha=0.8, label=label if i == 0 else None)
            a2.plot(c[:, 1] / 60, c[:, 2] * 100, color=color, alpha=0.8)
    for r in rows:  # methods without a curve (the planner, bc, dagger): their final success
        if not r.result.get("curve") and "success" in r.result:
            a2.scatter(r.result.get("train_s", 0.0) / 60, 100 * r.result["success"], marker="*", s=90,
                       label=f"{r.env.split('/')[-1]} {r.method}", zorder=3)
    a1.set_xlabel("env steps")
    a2.set_xlabel("training wall time [min]")
    for a in (a1, a2):
        a.set_ylabel("success [%]")
        a.set_ylim(-3, 103)
        a.grid(alpha=0.3)
    if a2.get_legend_handles_labels()[0]:
        a2.legend(fontsize=7)
    a1.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def table(rows: list[Row]) -> str:
    groups: dict[tuple, list[Row]] = {}
    for r in rows:
        groups.setdefault((r.env, r.method, r.settings, r.control_mode), []).append(r)
    out = ["| env | method | settings | seeds | success (mean, per seed) | env steps | train min | steps/s |",
           "|---|---|---|---|---|---|---|---|"]
    for (env, method, settings, _), rs in groups.items():
        failed = [r for r in rs if "error" in r.result]
        if failed:
            last = failed[0].result["error"].strip().splitlines()[-1]
            out.append(f"| {env} | {method} | {settings} | {len(rs)} | failed in {len(failed)} seed(s): {last} | | | |")
            rs = [r for r in rs if "error" not in r.result]
            if not rs:
                continue
        s = [r.result["success"] for r in rs]
        out.append(f"| {env} | {method} | {settings} | {len(rs)} | {100 * np.mean(s):.0f} % "
                   f"({', '.join(f'{100 * x:.0f}' for x in s)}) | {np.mean([r.result['env_steps'] for r in rs]):.0f} | "
                   f"{np.mean([r.result['train_s'] for r in rs]) / 60:.1f} | "
                   f"{np.mean([r.result['steps_per_s'] for r in rs]):.0f} |")
    return "\n".join(out)


@cli.command
def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    ap.add_argument("--suite", choices=sorted(SUITES), default="reach")
    ap.add_argument("--seeds", type=cli.seed, nargs="+", default=[0, 1, 2])
    ap.add_argument("--steps", type=cli.positive_int, default=20_000)
    ap.add_argument("--minutes", type=cli.positive_float, default=None, help="wall-time budget per row")
    ap.add_argument("--eval-episodes", type=cli.positive_int, default=100)
    ap.add_argument("--curve-every", type=cli.positive_int, default=2000, help="env steps between curve points")
    ap.add_argument("--curve-episodes", type=cli.positive_int, default=20)
    ap.add_argument("--workers", type=cli.positive_int, default=2)
    ap.add_argument("--backend", default="local", choices=["local", "ray"], help="rows on local processes or Ray")
    ap.add_argument("--address", default=None, help="ray: an existing cluster (default: RAY_ADDRESS, else a local one)")
    ap.add_argument("--demos", type=cli.positive_int, default=300, help="planner demonstrations of bc, dagger, sac_demos")
    ap.add_argument("--methods", nargs="+", default=None, help="only these methods of the suite")
    ap.add_argument("--settings", nargs="+", default=None, help="only these settings of the suite")
    ap.add_argument("--envs", nargs="+", default=None, help="only these env ids of the suite")
    ap.add_argument("--out", type=Path, default=Path("bench_results/learning"))
    args = ap.parse_args(argv)
    steps = args.steps if args.minutes is None else 10**9  # a wall-time budget: as many steps as fit
    rows = [Row(env, method, seed, steps, args.minutes, settings, demos=args.demos)
            for env, method, settings in SUITES[args.suite] for seed in args.seeds
            if (args.methods is None or method in args.methods) and (args.settings is None or settings in args.settings)
            and (args.envs is None or env in args.envs)
            if method != "planner" or seed == args.seeds[0]]  # the planner learns nothing: one row
    if not rows:
        suite = SUITES[args.suite]
        raise ManipEnvError(f"no row of suite {args.suite!r} matches --methods {args.methods} --settings "
                            f"{args.settings} --envs {args.envs}; its methods: {sorted({m for _, m, _ in suite})}, "
                            f"settings: {sorted({s for _, _, s in suite})}, envs: {sorted({e for e, _, _ in suite})}")
    jobs = [(r, args.eval_episodes, args.curve_every, args.curve_episodes) for r in rows]
    args.out.mkdir(parents=True, exist_ok=True)
    partial = args.out / f"{args.suite}.partial.jsonl"
    from manip_env.parallel import failed, run_tasks

    def save(i: int, row) -> None:  # each finished row lands in the partial file at once
        if not failed(row):
            with partial.open("a") as fh:
                fh.write(json.dumps(asdict(row), default=str) + "\n")

    outcomes = run_tasks(run_row, jobs, backend=args.backend, workers=args.workers, address=args.address,
                         desc="rows", on_result=save, fresh_workers=True)  # a new process per training run
    done: list[Row] = []
    for (row, *_), r in zip(jobs, outcomes):
        if failed(r):  # its worker died: the row is reported with the reason
            row.result = {"error": r["error"]}
            r = row
        done.append(r)
    order = {(r.env, r.method, r.settings, r.seed): i for i, r in enumerate(rows)}
    done.sort(key=lambda r: order[r.env, r.method, r.settings, r.seed])  # the suite's order
    (args.out / f"{args.suite}.json").write_text(json.dumps([asdict(r) for r in done], indent=1, default=str))
    md = table(done)
    (args.out / f"{args.suite}.md").write_text(md + "\n")
    plot_curves(done, args.out / f"{args.suite}_curves.png")
    print(md)
    print(f"curves: {args.out / f'{args.suite}_curves.png'}")
