#!/usr/bin/env python
"""PathFinder (OMPL's LBKPIECE1 and RRTConnect) on a fixed, seeded set of tabletop queries.

    python scripts/bench_rrt.py [--queries 15] [--families ...] [--planners ...] [--seed 0] [--no-rai]

Query families (``--queries`` each): home to pre-grasp (free space), over a tall wall, over the wall
holding a box, through a narrow gap between two walls; and from grasp to grasp: top grasps (IK, random
yaw) of boxes on the table left and right of the wall (``wall-grasp``), the same holding a sharp
box (``wall-grasp+box``), from under a shelf to the open table (``shelf``). Every path is re-checked
in MuJoCo every 1 mm of travel against the same (sharp) boxes ("dense hits": paths with a contact
deeper than the 1 mm tolerance). Each query is planned by each of ``--planners`` (PathFinder's
``planner``: LBKPIECE1, the default, and RRTConnect, rai's algorithm). Prints per family and planner: success, median / 95th-percentile
planning and simplification times, configuration checks per second during planning (edges are
certified by conservative advancement, so few and small batches; the batch throughput of the
validity check is printed separately), path length before and after
smoothing (and against the straight joint-space line where that is free), and the time
parameterization (TOPPRA vs stop-and-go trapezoids). Where `robotic` is installed and a display
exists, rai's RRT_PathFinder on the same queries (its own model of the robot, the same obstacles)
in the same run; its solve() opens a window, so headless run ``xvfb-run -a python scripts/bench_rrt.py``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from manip_env import ObjectSpec, scene_path
from manip_env.scene import ContactCheck
from planners import ST, Config
from planners.errors import PlanningFailed
from planners.motion.dynamics import PAYLOAD_MAX, Dynamics
from planners.motion.ik import solve_ik
from planners.motion.rrt import PLANNERS, PathFinder, path_length
from planners.motion.trajectory import stop_and_go_duration, time_parameterize

HOME = np.array([0.0, -0.5, 0.0, -2.0, 0.0, 2.0, -0.5])
WALL = ([0.0, 0.4, 0.85], [0.04, 0.35, 0.4])
GAP = (([0.0, 0.25, 0.85], [0.04, 0.14, 0.4]), ([0.0, 0.62, 0.85], [0.04, 0.14, 0.4]))
TABLE_TOP = 0.65
BOX = 0.05  # [m]: the grasped boxes' edge
# A shelf board on two legs, 32 cm of clearance over the table (a top grasp's wrist just fits).
SHELF = (([0.0, 0.5, 0.98], [0.5, 0.3, 0.02]), ([-0.24, 0.5, 0.81], [0.02, 0.3, 0.32]),
         ([0.24, 0.5, 0.81], [0.02, 0.3, 0.32]))
GRASP_FAMILIES = ("wall-grasp", "wall-grasp+box", "shelf")
FAMILIES = ("free", "wall", "wall+box", "gap") + GRASP_FAMILIES


def obstacles(kind: str) -> list[tuple[str, list[float], list[float]]]:
    """(name, position, size) of the sharp boxes of a family's scene."""
    if kind in ("wall", "wall+box", "wall-grasp", "wall-grasp+box"):
        return [("wall", *WALL)]
    if kind == "gap":
        return [(f"wall{i}", p, sz) for i, (p, sz) in enumerate(GAP)]
    if kind == "shelf":
        return [(f"shelf{i}", p, sz) for i, (p, sz) in enumerate(SHELF)]
    return []


def scene(kind: str) -> Config:
    C = Config()
    C.add_file(scene_path("panda_single"))
    for name, p, sz in obstacles(kind):
        C.add_frame(name).set_position(p).set_shape(ST.box, sz).set_contact(1)
    if kind == "wall+box":
        C.add_frame("held").set_shape(ST.ssBox, [0.06, 0.06, 0.06, 0.005]).set_contact(1)
        C.attach("l_gripper", "held")  # at the gripper, moving with it
        C.get_frame("held").set_relative_position([0, 0, 0.0]).set_relative_quaternion([1, 0, 0, 0])
    if kind == "wall-grasp+box":  # the grasped box (sharp), held at its centre
        C.add_frame("held").set_shape(ST.box, [BOX] * 3).set_contact(1)
        C.attach("l_gripper", "held")
        C.get_frame("held").set_relative_position([0, 0, 0.0]).set_relative_quaternion([1, 0, 0, 0])
    return C


class DenseCheck(ContactCheck):
    """MuJoCo's own check of a path: robot (and held box) against the family's sharp obstacles and
    the table, every 1 mm of travel; penetration beyond the planner's 1 mm tolerance counts."""

    def __init__(self, kind: str, C: Config) -> None:
        obs = tuple(ObjectSpec(n, "box", tuple(sz), tuple(p)) for n, p, sz in obstacles(kind))
        held = None
        if "held" in C.get_frame_names():
            size = C.get_frame("held").get_size()
            rounding = float(size[3]) if len(size) > 3 else 0.0  # an ssBox: MuJoCo's rounded-box mesh
            held = ObjectSpec("held", "box", tuple(size[:3]), rounding=rounding)
        super().__init__(obs, held)

    def path_collides(self, pf: PathFinder, path: np.ndarray) -> bool:
        for a, b in zip(path[:-1], path[1:]):
            n = int(np.ceil(pf.reach @ np.abs(b - a) / 1e-3))
            if any(self.collides(a + t * (b - a)) for t in np.linspace(0, 1, n + 1)):
                return True
        return False


def rai_scene(ry, kind: str):
    C = ry.Config()
    C.addFile(ry.raiPath("scenarios/pandaSingle.g"))
    for name, p, sz in obstacles(kind):
        C.addFrame(name).setPosition(p).setShape(ry.ST.box, sz).setContact(1)
    if kind == "wall+box":
        C.addFrame("held", "l_gripper").setShape(ry.ST.ssBox, [0.06, 0.06, 0.06, 0.005]).setContact(1)
    if kind == "wall-grasp+box":
        C.addFrame("held", "l_gripper").setShape(ry.ST.box, [BOX] * 3).setContact(1)
    return C


def load_rai():
    import os

    if not os.environ.get("DISPLAY"):
        print("rai's RRT_PathFinder skipped: it needs a display (run under xvfb-run -a)\n")
        return None
    try:
        import robotic as ry
    except Exception as exc:
        print(f"robotic not available ({exc.__class__.__name__}: {exc}); ours only\n")
        return None
    ry.params_add({"rai/verbose": 0})
    return ry


def sample(rng, C: Config, kind: str, side: float) -> np.ndarray | None:
    pf = PathFinder(C, HOME, HOME) if kind != "free" else None
    for _ in range(200):
        if kind == "free":
            q = HOME + rng.uniform(-0.6, 0.6, 7)
        else:
            q = np.array([side * rng.uniform(0.5, 1.1), rng.uniform(0.2, 0.7), rng.uniform(-0.3, 0.3),
                          rng.uniform(-2.2, -1.4), rng.uniform(-0.3, 0.3), rng.uniform(1.8, 2.6), rng.uniform(-0.5, 1.0)])
        lo, hi = C.get_joint_limits()
        q = np.clip(q, lo, hi)
        if pf is None or not pf.collisions(q[None])[0]:
            return q
    return None


def grasp(rng, C: Config, kind: str, where: str) -> np.ndarray | None:
    """A collision-free top grasp of a box on the table (IK on the Panda, random yaw): left or
    right of the wall, under the shelf, or on the open table in front of it."""
    pf = PathFinder(C, HOME, HOME)
    lo, hi = C.get_joint_limits()
    lift = 0.003 if kind == "wall-grasp+box" else 0.0  # a held box just clear of the table
    for _ in range(100):
        if where in ("left", "right"):
            x, y = (-1 if where == "left" else 1) * rng.uniform(0.12, 0.32), rng.uniform(0.15, 0.55)
        elif where == "under":
            x, y = rng.uniform(-0.12, 0.12), rng.uniform(0.42, 0.55)
        else:  # the open table beside the shelf
            x, y = rng.choice([-1, 1]) * rng.uniform(0.32, 0.5), rng.uniform(0.05, 0.3)
        yaw = rng.uniform(-np.pi / 2, np.pi / 2)
        R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        q, ok = solve_ik(C, "l_gripper", [x, y, TABLE_TOP + BOX / 2 + lift], R, q_init=HOME, posture=HOME)
        q = np.clip(q, lo, hi)
        if ok and not pf.collisions(q[None])[0]:
            return q
    return None


def queries(n: int, seed: int, kinds: list[str]) -> list[tuple[str, Config, np.ndarray, np.ndarray]]:
    """n queries per family, seeded."""
    rng = np.random.default_rng(seed)
    out = []
    for kind in kinds:
        C = scene(kind)
        for _ in range(n):
            if kind in GRASP_FAMILIES:
                q0 = grasp(rng, C, kind, "left" if kind != "shelf" else "under")
                q1 = grasp(rng, C, kind, "right" if kind != "shelf" else "open")
            else:
                q0 = HOME if kind == "free" else sample(rng, C, kind, -1.0)
                q1 = sample(rng, C, kind, 1.0)
            if q0 is not None and q1 is not None:
                out.append((kind, C, q0, q1))
    return out


ROW_KEYS = ("ok", "plan", "simp", "cps", "raw", "smooth", "ratio", "topp", "stopgo", "topp_ms", "dense_bad",
            "tau_plain", "tau_timed", "tau_cost", "tau_ms")


def plan_one(r: dict, kind: str, planner: str, C: Config, q0: np.ndarray, q1: np.ndarray, seed: int,
             checker: "DenseCheck", payload: float) -> None:
    """One query by one planner, its measurements appended to the row r."""
    pf = PathFinder(C, q0, q1, max_time=1.0, seed=seed, planner=planner)
    t = time.perf_counter()
    try:
        path = pf.solve()
    except PlanningFailed as e:
        r["ok"].append(False)
        print(f"  failed ({kind}, {planner}): {e}")
        return
    wall = time.perf_counter() - t
    r["ok"].append(wall <= 1.0 + 1e-3)
    r["plan"].append(pf.plan_time)
    r["simp"].append(pf.simplify_time)
    r["cps"].append(pf.checks / max(wall, 1e-9))
    r["raw"].append(path_length(pf.raw_path))
    r["smooth"].append(path_length(path))
    if pf.edge_valid(q0, q1):
        r["ratio"].append(path_length(path) / path_length(np.stack([q0, q1])))
    t = time.perf_counter()
    traj = time_parameterize(path)
    r["topp_ms"].append((time.perf_counter() - t) * 1e3)
    r["topp"].append(traj.duration)
    r["stopgo"].append(stop_and_go_duration(path))
    r["dense_bad"].append(checker.path_collides(pf, path))
    dyn = Dynamics(C)  # torques at 1 kHz with the payload held at the TCP, plain and torque-limited timing
    plain = time_parameterize(path, dt=0.001, dynamics=dyn, payload=payload)
    r["tau_plain"].append(dyn.peak_ratio(plain.torques))
    t = time.perf_counter()
    timed = time_parameterize(path, dt=0.001, dynamics=dyn, torque_limits=True, payload=payload)
    r["tau_ms"].append((time.perf_counter() - t) * 1e3)
    r["tau_timed"].append(dyn.peak_ratio(timed.torques))
    r["tau_cost"].append(timed.duration / plain.duration)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--queries", type=int, default=15, help="queries per family")
    ap.add_argument("--families", nargs="+", default=list(FAMILIES), choices=list(FAMILIES))
    ap.add_argument("--planners", nargs="+", default=list(PLANNERS), choices=list(PLANNERS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-rai", action="store_true")
    ap.add_argument("--payload", type=float, default=PAYLOAD_MAX, help="[kg] held at the TCP for the torque table")
    args = ap.parse_args()
    ry = None if args.no_rai else load_rai()
    rai_scenes: dict = {}
    rai_rows: dict[str, dict[str, list]] = {}
    rows: dict[str, dict[str, list]] = {}
    checkers: dict[str, DenseCheck] = {}
    todo = queries(args.queries, args.seed, args.families)
    warm = PathFinder(*todo[0][1:])  # compile or load the check kernels before timing (no OMPL: its seed stays)
    warm.valid(warm.q0[None])
    warm.edge_valid(warm.q0, warm.q1)
    for kind, C, q0, q1 in todo:
        if ry is not None:
            rr = rai_rows.setdefault(kind, {"ok": [], "time": []})
            if kind not in rai_scenes:
                rai_scenes[kind] = rai_scene(ry, kind)
            finder = ry.RRT_PathFinder()
            finder.setOptions(verbose=0)
            finder.setProblem(rai_scenes[kind])
            finder.setStartGoal(q0, q1)
            t = time.perf_counter()
            ret = finder.solve()
            rr["time"].append(time.perf_counter() - t)
            rr["ok"].append(bool(ret.feasible) and rr["time"][-1] <= 1.0)
        if kind not in checkers:
            checkers[kind] = DenseCheck(kind, C)
        for planner in args.planners:
            plan_one(rows.setdefault((kind, planner), {k: [] for k in ROW_KEYS}), kind, planner, C, q0, q1,
                     args.seed, checkers[kind], args.payload)

    def med(v, scale=1.0):
        return f"{np.median(v) * scale:8.1f}" if v else f"{'-':>8s}"

    def p95(v, scale=1.0):
        return f"{np.percentile(v, 95) * scale:8.1f}" if v else f"{'-':>8s}"

    head = (f"{'family':14s} {'planner':10s} {'solved':>7s} {'plan ms':>8s} {'p95':>8s} {'simp ms':>8s} {'p95':>8s} "
            f"{'both ms':>8s} {'checks/s':>9s} {'len raw':>8s} {'len':>6s} {'/line':>6s} {'TOPPRA s':>9s} {'stop-go s':>9s} "
            f"{'topp ms':>8s} {'dense hits':>10s}")
    print(head)
    print("-" * len(head))

    def both(r):
        return [p + s for p, s in zip(r["plan"], r["simp"])]

    for (kind, planner), r in rows.items():
        ratio = f"{np.max(r['ratio']):6.2f}" if r["ratio"] else f"{'-':>6s}"
        print(f"{kind:14s} {planner:10s} {sum(r['ok']):3d}/{len(r['ok']):<3d} {med(r['plan'], 1e3)} {p95(r['plan'], 1e3)} "
              f"{med(r['simp'], 1e3)} {p95(r['simp'], 1e3)} {med(both(r), 1e3)} "
              f"{np.median(r['cps']):9.0f} {np.median(r['raw']):8.2f} "
              f"{np.median(r['smooth']):6.2f} {ratio} {np.median(r['topp']):9.2f} {np.median(r['stopgo']):9.2f} "
              f"{med(r['topp_ms'])} {sum(r['dense_bad']):10d}")
    if rai_rows:
        print(f"\n{'family':14s} {'rai solved <=1 s':>16s} {'rai median ms':>14s} "
              + " ".join(f"{p + ' ms':>14s} {'speed-up':>9s}" for p in args.planners))
        for kind, rr in rai_rows.items():
            rai = np.median(rr["time"])
            cells = [np.median(both(rows[kind, p])) for p in args.planners]
            print(f"{kind:14s} {sum(rr['ok']):9d}/{len(rr['ok']):<6d} {rai * 1e3:14.1f} "
                  + " ".join(f"{c * 1e3:14.1f} {rai / c:8.2f}x" for c in cells))
    print(f"\ntorques of the smoothed paths with {args.payload:g} kg at the TCP (inverse dynamics at 1 kHz samples; "
          f"peak: the largest |torque| / limit, Panda limits 87 / 12 N m):")
    print(f"{'family':14s} {'planner':10s} {'plain peak':>10s} {'max':>6s} {'over':>5s} {'timed peak':>10s} "
          f"{'max':>6s} {'duration':>9s} {'max':>6s} {'timing ms':>9s}")
    for (kind, planner), r in rows.items():
        if r["tau_plain"]:
            print(f"{kind:14s} {planner:10s} {np.median(r['tau_plain']):10.2f} {np.max(r['tau_plain']):6.2f} "
                  f"{sum(x > 1 for x in r['tau_plain']):5d} {np.median(r['tau_timed']):10.2f} {np.max(r['tau_timed']):6.2f} "
                  f"{np.median(r['tau_cost']):8.2f}x {np.max(r['tau_cost']):5.2f}x {np.median(r['tau_ms']):9.0f}")
    print("('over': paths whose plain timing exceeds a limit; 'duration': torque-limited over plain duration)")
    print("\nbatch validation throughput (1,000 random configurations per call, one core):")
    rng = np.random.default_rng(args.seed)
    for kind in dict.fromkeys(k for k, _ in rows):
        C = scene(kind)
        pf = PathFinder(C, HOME, HOME)
        lo, hi = C.get_joint_limits()
        Q = rng.uniform(lo, hi, (1000, len(lo)))
        pf.valid(Q)
        t = time.perf_counter()
        for _ in range(5):
            pf.valid(Q)
        print(f"  {kind:14s} {5000 / (time.perf_counter() - t):9.0f} checks/s")
    print()
    for planner in args.planners:
        mine = [r for (_, p), r in rows.items() if p == planner]
        print(f"all, {planner}: {sum(sum(r['ok']) for r in mine)}/{sum(len(r['ok']) for r in mine)} solved within 1 s; "
              f"median planning + simplification {np.median([t for r in mine for t in both(r)]) * 1e3:.1f} ms")
    print("('/line': worst smoothed length over the straight line where it is free)")


if __name__ == "__main__":
    main()
