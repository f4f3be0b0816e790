#!/usr/bin/env python
"""The seed's planning problems solved by us and, when `robotic` is installed, by rai in the same run.

    python scripts/bench_planning.py [--seed 0] [--variants 50] [--repeats 3] [--endless-seeds 3] [--no-rai]
    python scripts/bench_planning.py --stack [--counts 1 2 3 5] [--episodes 10]

Per category: feasible count, median and 95th-percentile solve time, the median set-up time
(building the problem: the helper, its Config copy and objectives; not in the solve time), and the
ratio of the solve times to rai's; a problem's times are the quickest of --repeats builds and solves
from scratch (the same for rai).
Every solution called feasible, ours and rai's, is checked independently in MuJoCo (the scene's own
MJCF): no robot penetration beyond 1 mm, joint limits held, and the grasp geometry right ("checked":
how many pass; rai plans with its own collision model of the Panda, so some of its solutions touch here).
One untimed warm-up solve of each kind first (our numba kernels load from their cache, or
compile, on first use). Random variants (``--variants`` each, seeded): box grasps with random box
sizes, positions and yaw; the same with the seed's random joint-space bias and 2 cm margin; capsules lying at random yaw near the edge of the workspace (0.5-0.7 m
from the base); pick-and-place of boxes from there to random table targets with a random post as
obstacle; point-to-point motions to the seed's box grasps with a random box obstacle over the table;
and the box grasps once more with two seeded restarts of our solver after an infeasible solve
(rai's helper has none: its row repeats the plain solve). Last, two of the tutorial's
sequences, each problem solved once: its top-box cell (each orientation from the last grasp) and
its endless pick-and-place cell: ``--endless-seeds`` seeded sequences of 20 random (grasp, placement) draws,
each planner going on from the states its own solutions reach (each problem solved once).

``--stack``: how planning grows with the number of objects: the planner policy (joint_pos)
stacking 1, 2, 3 and 5 boxes in PandaStack-v0, ``--episodes`` seeded episodes each: planning time
per episode (waypoint problems, motions), per box, and the share of the motions.
"""

from __future__ import annotations

import argparse
import dataclasses
import random
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from manip_env import ObjectSpec, scene_path
from manip_env.scene import ContactCheck
from planners import ST, Config, ManipulationModelling
from planners.optim.nlp import SolverOptions

sys.path.insert(0, str(Path(__file__).parent))

GRIPPER, PALM, BOX, CAPSULE, TABLE, OBSTACLE = "l_gripper", "l_palm", "box", "capsule", "table", "obstacle"


@dataclass
class Problem:
    category: str
    box_size: tuple = (0.06, 0.06, 0.06)
    box_pos: tuple = (-0.25, 0.1, 1.0)
    box_yaw: float = 0.0
    build: object = None  # (man, C) -> None
    kind: str = "ik"  # ik, pnp or motion (motion: build returns the grasp problem, then a p2p motion)
    restarts: int = 0  # our solver's seeded restarts after an infeasible solve (rai: none)
    capsule_pos: tuple = (0.25, 0.1, 1.0)
    capsule_yaw: float = 0.0  # the capsule lies along x rotated by this about z (0: the seed's, upright)
    capsule_lying: bool = False
    obstacle: tuple | None = None  # (position, size) of a box obstacle


@dataclass
class Stats:
    feasible: int = 0
    total: int = 0
    times: list = field(default_factory=list)
    check_failures: list = field(default_factory=list)
    setup_times: list = field(default_factory=list)  # building the problem (Config copy, objectives), not timed above

    def row(self) -> str:
        t = np.array(self.times) * 1e3
        med = np.median(t) if len(t) else float("nan")
        p95 = np.percentile(t, 95) if len(t) else float("nan")
        setup = np.median(self.setup_times) * 1e3 if self.setup_times else float("nan")
        return f"{self.feasible:3d}/{self.total:<3d} {med:8.1f} {p95:8.1f} {setup:6.1f}"


def seed_problems(rng: np.random.Generator, variants: int) -> list[Problem]:
    out = []
    lo = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
    hi = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
    for o in ["xy", "xz", "yx", "yz", "zx", "zy"]:
        out.append(Problem("top-box grasps", build=lambda m, C, o=o: (m.setup_inverse_kinematics(C),
                                                                      m.grasp_top_box(1.0, GRIPPER, BOX, o))))
    for o in ["x", "y", "z"]:
        for _ in range(10):
            qb = lo + rng.uniform(1, 7) % (hi - lo)  # the seed's bias: one scalar modulo each range
            out.append(Problem("box grasps", build=lambda m, C, o=o, qb=qb: (
                m.setup_inverse_kinematics(C), m.bias(1.0, qb, 1e0), m.grasp_box(1.0, GRIPPER, BOX, PALM, o, margin=0.02))))
    for _ in range(10):
        qb = lo + rng.uniform(1, 7) % (hi - lo)
        out.append(Problem("cylinder grasps", build=lambda m, C, qb=qb: (
            m.setup_inverse_kinematics(C), m.bias(1.0, qb, 1e0), m.grasp_cylinder(1.0, GRIPPER, CAPSULE, PALM))))
    for i in range(10):
        g = ["x", "y", "z"][rng.integers(3)]
        out.append(Problem("pick-and-place waypoints", kind="pnp", build=lambda m, C, g=g, i=i: (
            m.setup_pick_and_place_waypoints(C, GRIPPER, BOX), m.grasp_box(1.0, GRIPPER, BOX, PALM, g),
            m.place_box(2.0, BOX, TABLE, PALM, "z"), m.target_relative_xy_position(2.0, BOX, TABLE, [(i % 5) * 0.1 - 0.2, 0.2]))))
    for _ in range(20):
        g = ["x", "y", "z"][rng.integers(3)]
        out.append(Problem("point-to-point motions", kind="motion", build=lambda m, C, g=g: (
            m.setup_inverse_kinematics(C, accumulated_collisions=True), m.grasp_box(1.0, GRIPPER, BOX, PALM, g))))
    for _ in range(variants):
        size = tuple(rng.uniform(0.03, 0.07, 3))
        pos = (rng.uniform(-0.35, 0.35), rng.uniform(0.0, 0.45), rng.uniform(0.7, 1.1))
        g = ["x", "y", "z"][rng.integers(3)]
        out.append(Problem("box grasps, random variants", box_size=size, box_pos=pos, box_yaw=rng.uniform(-np.pi, np.pi),
                           build=lambda m, C, g=g: (m.setup_inverse_kinematics(C), m.grasp_box(1.0, GRIPPER, BOX, PALM, g, margin=0.01))))
    base = np.array([0.0, -0.2])

    def edge_xy() -> tuple[float, float]:  # near the edge of the workspace: 0.5-0.7 m from the base
        r, a = rng.uniform(0.5, 0.7), rng.uniform(np.pi / 2 - 1.0, np.pi / 2 + 1.0)
        return float(base[0] + r * np.cos(a)), float(base[1] + r * np.sin(a))

    for _ in range(variants):
        x, y = edge_xy()
        out.append(Problem("cylinder grasps, random", capsule_pos=(x, y, 0.67), capsule_lying=True,
                           capsule_yaw=rng.uniform(-np.pi, np.pi), box_pos=(-0.25, -0.1, 0.68),
                           build=lambda m, C: (m.setup_inverse_kinematics(C), m.grasp_cylinder(1.0, GRIPPER, CAPSULE, PALM))))
    for _ in range(variants):
        x, y = edge_xy()
        size = tuple(rng.uniform(0.04, 0.07, 3))
        g = ["x", "y"][rng.integers(2)]
        target = [float(rng.uniform(-0.4, 0.4)), float(rng.uniform(-0.1, 0.3))]
        obstacle = ((float(rng.uniform(-0.3, 0.3)), float(rng.uniform(0.2, 0.45)), 0.75), (0.06, 0.06, 0.2))
        out.append(Problem("pnp, random target + obstacle", kind="pnp", box_size=size,
                           box_pos=(x, y, 0.65 + size[2] / 2 + 0.001), box_yaw=rng.uniform(-np.pi, np.pi), obstacle=obstacle,
                           build=lambda m, C, g=g, target=target: (
                               m.setup_pick_and_place_waypoints(C, GRIPPER, BOX), m.grasp_box(1.0, GRIPPER, BOX, PALM, g),
                               m.place_box(2.0, BOX, TABLE, PALM, "z"), m.target_relative_xy_position(2.0, BOX, TABLE, target))))
    for _ in range(variants):
        g = ["x", "y", "z"][rng.integers(3)]
        obstacle = ((float(rng.uniform(-0.2, 0.2)), float(rng.uniform(0.15, 0.35)), float(rng.uniform(1.1, 1.3))),
                    tuple(rng.uniform(0.05, 0.15, 3)))
        out.append(Problem("motions, random obstacle", kind="motion", obstacle=obstacle,
                           build=lambda m, C, g=g: (m.setup_inverse_kinematics(C, accumulated_collisions=True),
                                                    m.grasp_box(1.0, GRIPPER, BOX, PALM, g))))
    for _ in range(variants):  # as above with the seed's random bias, its 2 cm margin and boxes of 3-7 cm
        size, g = tuple(rng.uniform(0.03, 0.07, 3)), ["x", "y", "z"][rng.integers(3)]
        pos = (rng.uniform(-0.3, 0.3), rng.uniform(0.0, 0.4), rng.uniform(0.8, 1.1))
        qb = lo + rng.uniform(1, 7) % (hi - lo)
        out.append(Problem("box grasps, random + bias", box_size=size, box_pos=pos, box_yaw=rng.uniform(-np.pi, np.pi),
                           build=lambda m, C, g=g, qb=qb: (m.setup_inverse_kinematics(C), m.bias(1.0, qb, 1e0),
                                                           m.grasp_box(1.0, GRIPPER, BOX, PALM, g, margin=0.02))))
    return out


def _capsule_quat(p: Problem) -> list[float]:
    """Upright (the seed's capsule), or lying along the yaw direction."""
    if not p.capsule_lying:
        return [1.0, 0.0, 0.0, 0.0]
    yaw = np.array([np.cos(p.capsule_yaw / 2), 0, 0, np.sin(p.capsule_yaw / 2)])
    tilt = np.array([np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0])  # z onto x
    w1, v1, w2, v2 = yaw[0], yaw[1:], tilt[0], tilt[1:]
    return [float(w1 * w2 - v1 @ v2), *(w1 * v2 + w2 * v1 + np.cross(v1, v2)).tolist()]


def our_config(p: Problem) -> Config:
    C = Config()
    C.add_file(scene_path("panda_single"))
    q = [np.cos(p.box_yaw / 2), 0, 0, np.sin(p.box_yaw / 2)]
    C.add_frame(BOX).set_position(list(p.box_pos)).set_quaternion(q).set_shape(ST.ssBox, size=list(p.box_size) + [0.005]) \
        .set_color([1, 0.5, 0]).set_contact(1)
    C.add_frame(CAPSULE).set_shape(ST.capsule, [0.2, 0.02]).set_position(list(p.capsule_pos)) \
        .set_quaternion(_capsule_quat(p)).set_contact(1)
    if p.obstacle is not None:
        C.add_frame(OBSTACLE).set_position(list(p.obstacle[0])).set_shape(ST.box, list(p.obstacle[1])).set_contact(1)
    return C


def rai_config(ry, p: Problem):
    C = ry.Config()
    C.addFile(ry.raiPath("scenarios/pandaSingle.g"))
    q = [np.cos(p.box_yaw / 2), 0, 0, np.sin(p.box_yaw / 2)]
    C.addFrame(BOX).setPosition(list(p.box_pos)).setQuaternion(q).setShape(ry.ST.ssBox, size=list(p.box_size) + [0.005]) \
        .setColor([1, 0.5, 0]).setContact(1)
    C.addFrame(CAPSULE).setShape(ry.ST.capsule, [0.2, 0.02]).setPosition(list(p.capsule_pos)) \
        .setQuaternion(_capsule_quat(p)).setContact(1)
    if p.obstacle is not None:
        C.addFrame(OBSTACLE).setPosition(list(p.obstacle[0])).setShape(ry.ST.box, list(p.obstacle[1])).setContact(1)
    return C


def objects_of(C: Config) -> tuple[ObjectSpec, ...]:
    b = C.get_frame(BOX)
    out = (ObjectSpec(BOX, "box", tuple(b.get_size()[:3]), tuple(b.get_position()), tuple(b.get_quaternion()),
                      rounding=float(b.get_size()[3])),)  # the ssBox's rounded edges, as the planner models them
    if C.has_frame(CAPSULE):
        c = C.get_frame(CAPSULE)
        out += (ObjectSpec(CAPSULE, "capsule", tuple(c.get_size()), tuple(c.get_position()), tuple(c.get_quaternion())),)
    if C.has_frame(OBSTACLE):
        o = C.get_frame(OBSTACLE)
        out += (ObjectSpec(OBSTACLE, "box", tuple(o.get_size()[:3]), tuple(o.get_position())),)
    return out


def check(C: Config, q: np.ndarray, grasp: bool, contacts: ContactCheck | None = None) -> str | None:
    """Independent check of one configuration in MuJoCo; None when it passes, else the reason.
    ``contacts``: the MuJoCo model of C's objects, when several configurations are checked in it."""
    lo, hi = C.get_joint_limits()
    if np.any(q < lo - 1e-6) or np.any(q > hi + 1e-6):
        return f"joint limits violated: {q.round(3).tolist()}"
    C = C.copy()
    C.set_joint_state(q)
    bad = (contacts or ContactCheck(objects=objects_of(C))).contacts(q)
    if bad:
        return f"penetration {bad[0]}"
    if grasp:  # TCP between the box faces along the squeeze axis (the gripper's x)
        Rb, pb = C.eval_frame(BOX)
        Rg, pg = C.eval_frame(GRIPPER)
        rel = Rb.T @ (pg - pb)
        axis = int(np.argmax(np.abs(Rb.T @ Rg[:, 0])))
        if abs(abs(Rb[:, axis] @ Rg[:, 0]) - 1) > 2e-3 or abs(rel[axis]) > 2e-3 or \
                np.any(np.abs(rel) > np.asarray(C.get_frame(BOX).get_size()[:3]) / 2 + 1e-3):
            return f"grasp geometry off: TCP in box frame {rel.round(4).tolist()}, squeeze axis {axis}"
    return None


def check_solution(p: Problem, q: np.ndarray, traj: np.ndarray | None = None) -> str | None:
    """The MuJoCo check of a solution, ours or rai's: the grasp configuration (with its geometry,
    except for cylinders), or every 5th slice of the motion that follows it."""
    C = our_config(p)
    if traj is None:
        return check(C, q, grasp="cylinder" not in p.category)
    contacts = ContactCheck(objects=objects_of(C))  # one MuJoCo model for all the motion's slices
    for qt in np.asarray(traj)[::5]:
        reason = check(C, qt, grasp=False, contacts=contacts)
        if reason:
            return reason
    return None


def solve_ours(p: Problem) -> tuple[bool, float, str | None, float]:
    """(feasible, solve time, the MuJoCo check's complaint, set-up time) of the problem's last stage."""
    C = our_config(p)
    t = time.perf_counter()
    man = ManipulationModelling(options=SolverOptions(restarts=p.restarts))
    p.build(man, C)
    setup = time.perf_counter() - t
    t = time.perf_counter()
    path = man.solve()
    dt = time.perf_counter() - t
    if not man.feasible:
        return False, dt, None, setup
    if p.kind != "motion":
        return True, dt, check_solution(p, path[0]), setup
    t = time.perf_counter()
    motion = ManipulationModelling()
    motion.setup_point_to_point_motion(C, path[0])
    motion.retract([0.0, 0.2], GRIPPER)
    setup = time.perf_counter() - t
    t = time.perf_counter()
    traj = motion.solve()
    dt = time.perf_counter() - t
    if not motion.feasible:
        return False, dt, None, setup
    return True, dt, check_solution(p, path[0], traj), setup


def solve_rai(ry, helper, p: Problem) -> tuple[bool, float, str | None, float]:
    """rai's solve, as ``solve_ours``; its solutions go through the same MuJoCo check as ours (rai
    plans with its own collision model of the Panda, pandaSingle.g, so a solution feasible for rai
    may touch here)."""
    C = rai_config(ry, p)
    t = time.perf_counter()
    man = helper()
    p.build(man, C)
    setup = time.perf_counter() - t
    t = time.perf_counter()
    man.solve(verbose=0)
    dt = time.perf_counter() - t
    if not man.ret.feasible:
        return False, dt, None, setup
    if p.kind != "motion":
        return True, dt, check_solution(p, np.asarray(man.path[0])), setup
    t = time.perf_counter()
    motion = helper()
    motion.setup_point_to_point_motion(C, man.path[0])
    motion.retract([0.0, 0.2], GRIPPER)
    setup = time.perf_counter() - t
    t = time.perf_counter()
    motion.solve(verbose=0)
    dt = time.perf_counter() - t
    if not motion.ret.feasible:
        return False, dt, None, setup
    return True, dt, check_solution(p, np.asarray(man.path[0]), motion.path), setup


def top_box_cell(ry=None, helper=None) -> Stats:
    """The tutorial's grasp_top_box cell: the six orientations in turn, each from the last feasible
    grasp (ours, or rai's with ``ry``); grasps MuJoCo-checked."""
    p = Problem("top-box grasps, each from the last")
    C = our_config(p) if ry is None else rai_config(ry, p)
    stats = Stats()
    for orientation in ("xy", "xz", "yx", "yz", "zx", "zy"):
        t = time.perf_counter()
        man = ManipulationModelling() if ry is None else helper()
        man.setup_inverse_kinematics(C)
        man.grasp_top_box(1.0, GRIPPER, BOX, orientation)
        stats.setup_times.append(time.perf_counter() - t)
        t = time.perf_counter()
        if ry is None:
            q = man.solve()[0]
        else:
            man.solve(verbose=0)
            q = None if man.path is None else np.asarray(man.path[0])  # (rai has returned no path at all)
        stats.times.append(time.perf_counter() - t)
        stats.total += 1
        if man.feasible if ry is None else man.ret.feasible and q is not None:
            stats.feasible += 1
            reason = check_solution(p, q)
            if reason:
                stats.check_failures.append(reason)
            if ry is None:
                C.set_joint_state(q)
            else:
                C.setJointState(q)
    return stats


def endless_draws(seed: int, iterations: int) -> list[tuple[str, str]]:
    """The tutorial's endless cell's random (grasp, placement) directions, seeded."""
    from tutorial import ENDLESS_GRASPS, ENDLESS_PLACEMENTS

    rng = random.Random(seed)
    return [(rng.choice(ENDLESS_GRASPS), rng.choice(ENDLESS_PLACEMENTS)) for _ in range(iterations)]


def endless_cell(draws: list[tuple[str, str]], ry=None, helper=None) -> Stats:
    """The endless pick-and-place cell's waypoint problems in sequence (ours, or rai's with ``ry``):
    after each feasible one the box is moved to its placement (grasp, carry, release in the model),
    so each planner goes on from the states its own solutions reach. Every feasible grasp
    waypoint goes through the MuJoCo check, in our model of the cell with the box where the planner has it."""
    from tutorial import endless_problem, integrated_config

    stats = Stats()
    if ry is None:
        C = integrated_config()
        C.del_frame(OBSTACLE)
    else:
        C = ry.Config()
        C.addFile(ry.raiPath("scenarios/pandaSingle.g"))
        C.addFrame(BOX, TABLE).setJoint(ry.JT.rigid).setShape(ry.ST.ssBox, [0.15, 0.06, 0.06, 0.005]) \
            .setRelativePosition([0.0, 0.3 - 0.055, 0.095]).setContact(1).setMass(0.1)
        C.delFrame(C.getFrame("panda_collCameraWrist"))
    for grasp, place in draws:
        t = time.perf_counter()
        man = ManipulationModelling() if ry is None else helper()
        endless_problem(man, C, BOX, grasp, place)
        stats.setup_times.append(time.perf_counter() - t)
        t = time.perf_counter()
        if ry is None:
            path = man.solve()
        else:
            man.solve(verbose=0)
            path = man.path
        stats.times.append(time.perf_counter() - t)
        stats.total += 1
        if not (man.feasible if ry is None else man.ret.feasible):
            continue
        stats.feasible += 1
        box = C.get_frame(BOX) if ry is None else C.getFrame(BOX)
        checked = integrated_config()
        checked.del_frame(OBSTACLE)
        pose = (box.get_position(), box.get_quaternion()) if ry is None else (box.getPosition(), box.getQuaternion())
        checked.get_frame(BOX).set_position(pose[0]).set_quaternion(pose[1])
        reason = check(checked, np.asarray(path[0]), grasp=True)
        if reason:
            stats.check_failures.append(reason)
        set_joints = C.set_joint_state if ry is None else C.setJointState
        set_joints(path[0])  # grasp, carry, release
        C.attach(GRIPPER, BOX)
        set_joints(path[1])
        C.attach(TABLE, BOX)
    return stats


def load_rai():
    try:
        import robotic as ry
        from robotic import manipulation as manip
    except Exception as exc:  # not installed, or liblapack3 missing
        print(f"robotic not available ({exc.__class__.__name__}: {exc}); ours only\n")
        return None, None
    ry.params_add({"rai/verbose": 0})

    class RaiHelper(manip.KOMO_ManipulationHelper):
        """rai's helper with KOMO.initWithWaypoints (segfaults in robotic 0.4.2) replaced by initWithPath."""

        def setup_point_to_point_motion(self, C, q1, homing_scale=1e-2, acceleration_scale=1e-1,
                                        accumulated_collisions=True, joint_limits=True, quaternion_norms=False):
            q0 = C.getJointState()
            self.setup_motion(C, 1, 50, homing_scale, acceleration_scale, accumulated_collisions, joint_limits,
                              quaternion_norms)
            self.komo.initWithPath(np.array([q0 + (q1 - q0) * (t + 1) / 50 for t in range(50)]))
            self.komo.addObjective([1.0], ry.FS.qItself, [], ry.OT.eq, scale=[1e0], target=q1)

    return ry, RaiHelper


def stack_table(counts: list[int], episodes: int, seed: int) -> None:
    """Planning time per episode of the planner policy stacking each number of boxes."""
    import gymnasium as gym

    import manip_env  # noqa: F401  (registers the ids)
    from manip_env.policies import PlannerPolicy

    print(f"PlannerPolicy on PandaStack-v0 (joint_pos), {episodes} episodes per row (seeds {seed}+), "
          "planning time per episode [s], medians\n")
    head = f"{'boxes':>5s} {'success':>8s} {'waypoints':>10s} {'motions':>8s} {'total':>7s} {'per box':>8s} {'motions %':>10s}"
    print(head)
    print("-" * len(head))
    for n in counts:
        env = gym.make("manip_env/PandaStack-v0", control_mode="joint_pos", n_objects=n,
                       max_episode_steps=100 * n + 50)
        policy = PlannerPolicy(env)
        obs, _ = env.reset(seed=seed)
        policy.plan(obs)  # warm-up, untimed: numba's kernels load from their cache (or compile)
        rows, wins = [], 0
        for e in range(episodes):
            obs, _ = env.reset(seed=seed + e)
            policy.reset(seed=seed + e)
            done, info = False, {}
            while not done:
                obs, _, terminated, truncated, info = env.step(policy(obs))
                done = terminated or truncated
            wins += bool(info["is_success"])
            t = policy.diag.planning_time
            rows.append((t.get("waypoints", 0.0), t.get("motions", 0.0)))
        w, m = np.median(np.array(rows), axis=0)
        total = np.median([a + b for a, b in rows])
        print(f"{n:5d} {wins:4d}/{episodes:<3d} {w:10.3f} {m:8.3f} {total:7.3f} {total / n:8.3f} "
              f"{100 * m / max(w + m, 1e-9):9.0f}%", flush=True)
        env.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variants", type=int, default=50)
    ap.add_argument("--no-rai", action="store_true")
    ap.add_argument("--endless-seeds", type=int, default=3, help="sequences of 20 draws of the tutorial's endless "
                    "pick-and-place cell (seeds 0..N-1)")
    ap.add_argument("--repeats", type=int, default=3, help="solve each problem this often (each anew), keep the "
                    "quickest time (this machine's speed swings); feasibility is the first solve's")
    ap.add_argument("--stack", action="store_true", help="only the table of planning time by box count (see above)")
    ap.add_argument("--counts", type=int, nargs="+", default=[1, 2, 3, 5], help="--stack: box counts")
    ap.add_argument("--episodes", type=int, default=10, help="--stack: episodes per box count")
    args = ap.parse_args()
    if args.stack:
        stack_table(args.counts, args.episodes, args.seed)
        return
    problems = seed_problems(np.random.default_rng(args.seed), args.variants)
    problems += [dataclasses.replace(p, category="  the same, 2 restarts", restarts=2)
                 for p in problems if p.category == "box grasps, random variants"]
    ry, helper = (None, None) if args.no_rai else load_rai()
    for p in {p.kind: p for p in problems}.values():  # warm-up, untimed: our kernels load (or compile) on first use
        solve_ours(p)
        if ry is not None:
            solve_rai(ry, helper, p)
    ours: dict[str, Stats] = {}
    rai: dict[str, Stats] = {}
    for p in problems:
        for who, stats, run in (("ours", ours, solve_ours), ("rai", rai, lambda p: solve_rai(ry, helper, p))):
            if who == "rai" and ry is None:
                continue
            s = stats.setdefault(p.category, Stats())
            ok, dt, reason, setup = run(p)
            again = [run(p) for _ in range(args.repeats - 1)]
            s.total += 1
            s.feasible += ok
            s.times.append(min([dt] + [a[1] for a in again]))
            s.setup_times.append(min([setup] + [a[3] for a in again]))
            if reason:
                s.check_failures.append(reason)
    ours["top-box grasps, each from the last"] = top_box_cell()  # sequences: each solved once
    if ry is not None:
        rai["top-box grasps, each from the last"] = top_box_cell(ry, helper)
    for k in range(args.endless_seeds):  # each sequence once: its states depend on its own solutions
        draws = endless_draws(args.seed + k, 20)
        for who, stats, kw in (("ours", ours, {}), ("rai", rai, {"ry": ry, "helper": helper})):
            if who == "rai" and ry is None:
                continue
            s = endless_cell(draws, **kw)
            total = stats.setdefault("endless pnp cell (20 draws)", Stats())
            total.feasible += s.feasible
            total.total += s.total
            total.times += s.times
            total.setup_times += s.setup_times
            total.check_failures += s.check_failures
    head = f"{'category':30s} {'ours: feas':>10s} {'median':>8s} {'p95 ms':>8s} {'setup':>6s} {'checked':>8s}"
    if rai:
        head += f" | {'rai: feas':>9s} {'median':>8s} {'p95 ms':>8s} {'setup':>6s} {'checked':>8s} | {'speed-up':>8s}"
    print(head)
    print("-" * len(head))
    for cat, s in ours.items():
        line = f"{cat:30s} {s.row()} {s.feasible - len(s.check_failures):4d}/{s.feasible:<3d}"
        if cat in rai:
            r = rai[cat]
            line += (f" | {r.row()} {r.feasible - len(r.check_failures):4d}/{r.feasible:<3d} | "
                     f"{np.median(r.times) / np.median(s.times):7.2f}x")
        print(line)
    for who, stats in (("ours", ours), ("rai", rai)):
        for cat, s in stats.items():
            for reason in s.check_failures:
                print(f"  {who}: check failed ({cat}): {reason}")


if __name__ == "__main__":
    main()
