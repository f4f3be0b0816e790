#!/usr/bin/env python
"""A rollout on a Ray cluster that loses a node, against the same rollout run locally.

    python scripts/cluster_fault.py [--episodes 24] [--env manip_env/PandaPickAndPlace-v0] [--seed 1000000]

Starts a cluster on this machine with Ray's own multi-node harness (``ray.cluster_utils.Cluster``: a
head without CPUs and two worker nodes of one CPU each), runs ``manip-rollout --backend ray
--address ... --workers 2 --journal ...`` on it, removes one worker node once a few episodes are in
the journal (a replacement node joins, as on a cloud cluster), and waits for the command to end.
Then the same episodes run with the local backend. Prints how many episodes each reported, whether
each seed came back exactly once, and whether the outcomes (success, steps, final distance) agree
episode by episode. Needs the ``dist`` extra (Ray).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

OUTCOME = ("seed", "success", "steps", "final_distance")


def rollout_command(args, out: Path, *extra: str) -> list[str]:
    exe = Path(sys.executable).parent / "manip-rollout"
    return [str(exe), "--env", args.env, "--episodes", str(args.episodes), "--seed", str(args.seed),
            "--policy", "planner", "--summary", str(out), *extra]


def outcomes(summary: Path) -> list[tuple]:
    return [tuple(e[k] for k in OUTCOME) for e in json.loads(summary.read_text())["episodes_detail"]]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=24)
    ap.add_argument("--env", default="manip_env/PandaPickAndPlace-v0")
    ap.add_argument("--seed", type=int, default=1_000_000)
    ap.add_argument("--remove-after", type=int, default=4, help="remove a node once this many episodes are journaled")
    args = ap.parse_args()
    from ray.cluster_utils import Cluster

    tmp = Path(tempfile.mkdtemp(prefix="cluster_fault_"))
    journal, on_cluster, local = tmp / "journal.jsonl", tmp / "cluster.json", tmp / "local.json"
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    doomed = cluster.add_node(num_cpus=1)
    cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    t0 = time.perf_counter()
    try:
        run = subprocess.Popen(rollout_command(args, on_cluster, "--backend", "ray", "--address", cluster.address,
                                               "--workers", "2", "--journal", str(journal)),
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        while run.poll() is None:
            done = len(journal.read_text().splitlines()) if journal.exists() else 0
            if doomed is not None and done >= args.remove_after:
                print(f"{done} episodes journaled after {time.perf_counter() - t0:.0f} s: removing a worker node",
                      flush=True)
                cluster.remove_node(doomed)
                doomed = None
                cluster.add_node(num_cpus=1)  # the replacement
            time.sleep(0.2)
        log = run.stdout.read()
    finally:
        cluster.shutdown()
    if run.returncode:
        sys.exit(f"the cluster rollout failed (exit {run.returncode}):\n{log}")
    print(f"cluster rollout: {time.perf_counter() - t0:.0f} s; node removed: {doomed is None}")
    print("\n".join(line for line in log.splitlines() if "task/s" not in line))
    print(f"episodes run again after their worker was lost: {json.loads(on_cluster.read_text())['reruns']}")
    subprocess.run(rollout_command(args, local), check=True, stdout=subprocess.DEVNULL)
    a, b = outcomes(on_cluster), outcomes(local)
    seeds = [o[0] for o in a]
    once = sorted(seeds) == list(range(args.seed, args.seed + args.episodes)) and len(set(seeds)) == len(seeds)
    lines = [json.loads(x) for x in journal.read_text().splitlines()]
    print(f"episodes reported: cluster {len(a)}/{args.episodes}, local {len(b)}/{args.episodes}; "
          f"each seed once: {once}; journal lines {len(lines)}; "
          f"equal to local episode by episode: {a == b} ({sum(x == y for x, y in zip(a, b))}/{len(b)})")


if __name__ == "__main__":
    main()
