#!/usr/bin/env python
"""The seed tutorial (komo3_manipulation_tutorial), cell by cell, headless.

For every cell: how many of its problems were feasible and the median solve time; a picture of
one solution per cell goes to --out. Kinematic "execution" as in the seed (``play`` sets the
Config's joint state); ``--physics N`` also executes the integrated cells in MuJoCo through
SimBot: pick-and-place over the obstacle, N iterations of the endless pick-and-place, random
pushes (their lines count placements within 2 cm, pushes within 3 cm, and time the execution).
Physics asks two things of the seed's pick-and-place problems that kinematics does not: the
carried box keeps 3 cm from the table and the obstacle mid-carry (brushing them turns it between
the fingers), and it is set down from its re-perceived pose in the hand (an IK to the planned
placement, replacing the carry's last slices).

    python scripts/tutorial.py [--out tutorial_out] [--seed 0] [--no-images] [--physics 20]
"""

from __future__ import annotations

import argparse
import random
import re
import time
from pathlib import Path

import numpy as np

from manip_env import scene_path
from planners import JT, ST, Config
from planners.komo.features import FS
from planners.komo.komo import OT
from planners.komo.manipulation import ManipulationModelling

GRIPPER, PALM, BOX, TABLE = "l_gripper", "l_palm", "box", "table"
# The seed keeps the carried box 1 mm (no_collisions' default margin) off the table over the whole
# placing motion, whose last slices put it down in contact (distance 0) with zero velocity: under
# our feasibility (every scaled residual within 1e-3) that is a contradiction, which rai's looser
# test lets pass. The equivalent here: no penetration (margin 0) for the pair that ends in contact.
PLACED_MARGIN = 0.0
SET_DOWN_SLICES = 4  # physics cells: the carry's last slices replaced by a set-down from the re-perceived grasp
CARRY_CLEARANCE = 0.03  # [m] physics cells: the carried box this far above the table mid-carry


def seed_bias(limits: tuple[np.ndarray, np.ndarray], q_home: np.ndarray) -> np.ndarray:
    """The seed's random bias, literally: lo + uniform(q_home.shape) % (hi - lo)."""
    return limits[0] + np.random.uniform(q_home.shape) % (limits[1] - limits[0])


class Cell:
    def __init__(self, name: str, out: Path | None) -> None:
        self.name, self.out = name, out
        self.total = self.feasible = 0
        self.times: list[float] = []
        self.saved = False
        self.tries: int | None = None  # physics cells: iterations attempted

    def solve(self, man: ManipulationModelling) -> np.ndarray:
        t = time.perf_counter()
        path = man.solve()
        self.times.append(time.perf_counter() - t)
        self.total += 1
        self.feasible += man.feasible
        return path

    def picture(self, C: Config) -> None:
        if self.out is not None and not self.saved:
            C.view(path=self.out / f"{re.sub(r'[^a-z0-9]+', '_', self.name.lower()).strip('_')}.png")
            self.saved = True

    def line(self) -> str:
        med = np.median(self.times) * 1e3 if self.times else float("nan")
        if self.tries is not None:  # a physics cell: total = executed plans, feasible = on target
            return (f"{self.name:34s} {self.feasible:3d}/{self.total:<3d} on target ({self.total}/{self.tries} "
                    f"planned feasible), median execution {med:7.1f} ms")
        return f"{self.name:34s} {self.feasible:3d}/{self.total:<3d} feasible, median {med:7.1f} ms"


def base_config() -> Config:
    C = Config()
    C.add_file(scene_path("panda_single"))
    C.add_frame("box").set_position([-0.25, 0.1, 1.0]).set_shape(ST.ssBox, size=[0.06, 0.06, 0.06, 0.005]) \
        .set_color([1, 0.5, 0]).set_contact(1)
    C.add_frame("capsule").set_shape(ST.capsule, [0.2, 0.02]).set_position([0.25, 0.1, 1.0]) \
        .set_color([1, 0.5, 0]).set_contact(1)
    return C


def integrated_config() -> Config:
    C = Config()
    C.add_file(scene_path("panda_single"))
    C.add_frame("box", "table").set_joint(JT.rigid).set_shape(ST.ssBox, [0.15, 0.06, 0.06, 0.005]) \
        .set_relative_position([-0.0, 0.3 - 0.055, 0.095]).set_contact(1).set_mass(0.1)
    C.add_frame("obstacle", "table").set_shape(ST.ssBox, [0.06, 0.15, 0.06, 0.005]).set_color([0.1]) \
        .set_relative_position([-0.15, 0.3 - 0.055, 0.095]).set_contact(1)
    if C.has_frame("panda_collCameraWrist"):  # rai's wrist-camera collision body; ours has none
        C.del_frame("panda_collCameraWrist")
    return C


ENDLESS_GRASPS = ("y", "z")  # 'x' is impossible: the box is too large
ENDLESS_PLACEMENTS = ("x", "y", "z", "xNeg", "yNeg", "zNeg")


def endless_waypoints(C: Config, obj: str) -> ManipulationModelling:
    """The endless cell's waypoint problem: a random box grasp and a random placement on one of its
    faces, at (0.2, 0.3) on the table."""
    grasp_direction, place_direction = random.choice(ENDLESS_GRASPS), random.choice(ENDLESS_PLACEMENTS)
    M = ManipulationModelling(f"grasp {grasp_direction} place {place_direction}")
    endless_problem(M, C, obj, grasp_direction, place_direction)
    return M


def endless_problem(M, C, obj: str, grasp_direction: str, place_direction: str) -> None:
    """Build the endless cell's waypoint problem into M: our ManipulationModelling, or rai's
    helper (bench_planning compares the two), which share the seed's vocabulary."""
    M.setup_pick_and_place_waypoints(C, GRIPPER, obj, homing_scale=1e-1)
    M.grasp_box(1.0, GRIPPER, obj, PALM, grasp_direction)
    M.place_box(2.0, obj, TABLE, PALM, place_direction)
    M.no_collisions([], [PALM, TABLE])
    M.target_relative_xy_position(2.0, obj, TABLE, [0.2, 0.3])


def endless_motions(M: ManipulationModelling, obj: str, clearance: float = 0.0) -> tuple[ManipulationModelling,
                                                                                         ManipulationModelling]:
    """The endless cell's two motions (unsolved): to the grasp, and carrying to the placement.
    ``clearance`` [m] (physics): the carried box keeps that far from the table between lifting off
    and setting down (dragged along the table, the box turns between the fingers)."""
    M2 = M.sub_motion(0)
    M2.no_collisions([0.3, 0.7], [PALM, obj], margin=0.05)
    M2.retract([0.0, 0.2], GRIPPER)
    M2.approach([0.8, 1.0], GRIPPER)
    M3 = M.sub_motion(1)
    M3.no_collisions([], [TABLE, obj], PLACED_MARGIN)
    if clearance:
        M3.no_collisions([0.2, 0.8], [TABLE, obj], clearance)
    return M2, M3


def obstacle_waypoints(C: Config, obj: str, i: int) -> ManipulationModelling:
    """The obstacle cell's i-th waypoint problem: top grasp 'yz', placed upright at one of three
    table positions, alternately along x and y."""
    M = ManipulationModelling(f"placement {i}")
    M.setup_pick_and_place_waypoints(C, GRIPPER, obj, homing_scale=1e-1, joint_limits=False)
    M.grasp_top_box(1.0, GRIPPER, obj, "yz")
    M.place_box(2.0, obj, TABLE, PALM, "z")
    M.target_relative_xy_position(2.0, obj, TABLE, [(i % 3) * 0.3 - 0.3, 0.2])
    M.target_x_orientation(2.0, obj, [-(i % 2), ((i + 1) % 2), 0.0])
    return M


def obstacle_motions(M: ManipulationModelling, obj: str, q_home: np.ndarray, clearance: float = 0.0
                     ) -> tuple[ManipulationModelling, ManipulationModelling]:
    """The obstacle cell's motions (unsolved): to the grasp; carrying over the obstacle.
    ``clearance`` [m] (physics): the carried box keeps that far from the obstacle, and from the
    table between lifting off and setting down (the slices alone let it brush both)."""
    M2 = M.sub_motion(0)
    M2.retract([0.0, 0.2], GRIPPER)
    M2.approach([0.8, 1.0], GRIPPER)
    M3 = M.sub_motion(1)
    M3.no_collisions([], [TABLE, obj], PLACED_MARGIN)
    M3.no_collisions([], [obj, "obstacle"], max(clearance, 0.001))
    if clearance:
        M3.no_collisions([0.2, 0.8], [TABLE, obj], clearance)
    M3.bias(0.5, q_home, 1e0)
    return M2, M3


def push_waypoints(C: Config, obj: str, target: np.ndarray, info: str) -> tuple[ManipulationModelling, str]:
    """The push cell's waypoint problem, a straight push of obj to target's x, y, and the name of
    the push-start helper frame."""
    M = ManipulationModelling(info)
    M.setup_pick_and_place_waypoints(C, GRIPPER, obj, 1e-1, accumulated_collisions=False)
    push_start = M.straight_push([1.0, 2.0], obj, GRIPPER, TABLE)
    M.komo.add_objective([2.0], FS.position, [obj], OT.eq, 1e1 * np.array([[1, 0, 0], [0, 1, 0]]), target)
    return M, push_start


def push_approach_motion(M: ManipulationModelling, obj: str, retract: bool = True) -> ManipulationModelling:
    """The push cell's motion to the push start (unsolved), fingers clear of the object and table;
    ``retract``: it first leaves the start pose backwards and up, as in the seed."""
    M1 = M.sub_motion(0, accumulated_collisions=False)
    if retract:
        M1.retract_push([0.0, 0.15], GRIPPER, 0.03)
    M1.approach_push([0.85, 1.0], GRIPPER, 0.03)
    for part in ("l_finger1_coll", "l_finger2_coll", "l_palm"):
        M1.no_collisions([0.15, 0.85], [obj, part], 0.02)
    M1.no_collisions([], [TABLE, "l_finger1_coll"], 0.0)
    M1.no_collisions([], [TABLE, "l_finger2_coll"], 0.0)
    return M1


def run(out: Path | None) -> list[Cell]:
    cells = []
    # --- manipulation modelling ---------------------------------------------------------
    C = base_config()
    q_home = C.get_joint_state()
    cell = Cell("grasp_top_box", out)
    for orientation in ["xy", "xz", "yx", "yz", "zx", "zy"]:
        man = ManipulationModelling()
        man.setup_inverse_kinematics(C)
        man.grasp_top_box(1.0, GRIPPER, BOX, orientation)
        pose = cell.solve(man)
        if man.feasible:
            C.set_joint_state(pose[0])
            cell.picture(C)
    cells.append(cell)

    C.set_joint_state(q_home)
    limits = C.get_joint_limits()
    cell = Cell("grasp_box", out)
    for orientation in ["x", "y", "z"]:
        for _ in range(10):
            man = ManipulationModelling()
            man.setup_inverse_kinematics(C)
            man.bias(1.0, seed_bias(limits, q_home), 1e0)
            man.grasp_box(1.0, GRIPPER, BOX, PALM, orientation, margin=0.02)
            pose = cell.solve(man)
            if man.feasible:
                C.set_joint_state(pose[0])
                cell.picture(C)
                C.set_joint_state(q_home)
    cells.append(cell)

    cell = Cell("grasp_cylinder", out)
    for _ in range(10):
        man = ManipulationModelling()
        man.setup_inverse_kinematics(C)
        man.bias(1.0, seed_bias(limits, q_home), 1e0)
        man.grasp_cylinder(1.0, GRIPPER, "capsule", PALM)
        pose = cell.solve(man)
        if man.feasible:
            C.set_joint_state(pose[0])
            cell.picture(C)
            C.set_joint_state(q_home)
    cells.append(cell)

    cell = Cell("pick_and_place_waypoints", out)
    for i in range(10):
        grasp_ori = random.choice(["x", "y", "z"])
        man = ManipulationModelling(f"pnp {i}")
        man.setup_pick_and_place_waypoints(C, GRIPPER, BOX)
        man.grasp_box(1.0, GRIPPER, BOX, PALM, grasp_ori)
        man.place_box(2.0, BOX, TABLE, PALM, "z")
        man.target_relative_xy_position(2.0, BOX, TABLE, [(i % 5) * 0.1 - 0.2, 0.2])
        q = cell.solve(man)
        if man.feasible:
            C.set_joint_state(q[0])
            C.attach(GRIPPER, BOX)
            C.set_joint_state(q[1])
            cell.picture(C)
            C.attach(TABLE, BOX)
            C.set_joint_state(q_home)
    C.get_frame(BOX).set_position([-0.25, 0.1, 1.0])
    cells.append(cell)

    # --- path generation --------------------------------------------------------------------
    C.set_joint_state(q_home)
    ik_cell, cell = Cell("p2p: grasp IK", out), Cell("point_to_point_motion", out)
    for _ in range(20):
        orientation = random.choice(["x", "y", "z"])
        man = ManipulationModelling()
        man.setup_inverse_kinematics(C, accumulated_collisions=True)
        man.grasp_box(1.0, GRIPPER, BOX, PALM, orientation)
        pose = ik_cell.solve(man)
        if not man.feasible:
            continue
        man = ManipulationModelling()
        man.setup_point_to_point_motion(C, pose[0])
        man.retract([0.0, 0.2], GRIPPER)
        path = cell.solve(man)
        if man.feasible:
            C.set_joint_state(path[-1])
            cell.picture(C)
            C.set_joint_state(q_home)
    cells += [ik_cell, cell]

    # --- integrated examples ------------------------------------------------------------------
    C = integrated_config()
    q_home = C.get_joint_state()
    wp, m2, m3 = Cell("obstacle pnp: waypoints", out), Cell("obstacle pnp: motion to grasp", out), \
        Cell("obstacle pnp: motion to place", out)
    C.get_frame(BOX).set_relative_position([-0.0, 0.3 - 0.055, 0.095]).set_relative_quaternion([1.0, 0, 0, 0])
    for i in range(7):
        M = obstacle_waypoints(C, BOX, i)
        wp.solve(M)
        if not M.feasible:
            continue
        M2, M3 = obstacle_motions(M, BOX, q_home)
        m2.solve(M2)
        if not M2.feasible:
            continue
        m3.solve(M3)
        if not M3.feasible:
            continue
        M2.play(C)
        C.attach(GRIPPER, BOX)
        M3.play(C)
        C.attach(TABLE, BOX)
        m3.picture(C)
    cells += [wp, m2, m3]

    C.del_frame("obstacle")
    C.set_joint_state(q_home)
    wp, m2, m3 = Cell("endless pnp: waypoints", out), Cell("endless pnp: motion to grasp", out), \
        Cell("endless pnp: motion to place", out)
    for _ in range(20):
        M = endless_waypoints(C, BOX)
        wp.solve(M)
        if not M.feasible:
            continue
        M2, M3 = endless_motions(M, BOX)
        m2.solve(M2)
        if not M2.feasible:
            continue
        m3.solve(M3)
        if not M3.feasible:
            continue
        M2.play(C)
        C.attach(GRIPPER, BOX)
        M3.play(C)
        C.attach(TABLE, BOX)
        m3.picture(C)
    cells += [wp, m2, m3]

    C.get_frame("l_panda_finger_joint1").set_joint_state(np.array([0.0]))
    C.get_frame(BOX).set_relative_position([-0.0, 0.3 - 0.055, 0.095]).set_relative_quaternion([1.0, 0, 0, 0])
    wp, m1, m2 = Cell("push: waypoints", out), Cell("push: motion to push start", out), \
        Cell("push: pushing motion", out)
    m1b = Cell("push: ... without the retract", out)  # the fallback where the seed's retract fails
    for i in range(30):
        M, push_start = push_waypoints(C, BOX, 0.4 * np.random.rand(3) - 0.2 + np.array([0.0, 0.3, 0.0]), f"push {i}")
        wp.solve(M)
        if not M.feasible:
            continue
        M1 = push_approach_motion(M, BOX)
        m1.solve(M1)
        if not M1.feasible:  # the start pose's backwards and up may lead into the box: go without it
            M1 = push_approach_motion(M, BOX, retract=False)
            m1b.solve(M1)
            if not M1.feasible:
                continue
        M2 = M.sub_motion(1, accumulated_collisions=False)
        M2.komo.add_objective([], FS.positionRel, [GRIPPER, push_start], OT.eq, 1e1 * np.array([[1, 0, 0], [0, 0, 1]]))
        m2.solve(M2)
        if not M2.feasible:
            continue
        M1.play(C, 1.0)
        C.attach(GRIPPER, BOX)
        M2.play(C, 1.0)
        C.attach(TABLE, BOX)
        m2.picture(C)
    cells += [wp, m1, m1b, m2]
    return cells


def run_physics(iterations: int = 20) -> Cell:
    """The endless pick-and-place cell executed in physics through SimBot: perception by
    ``bot.sync(C)``, KOMO waypoints and motions as in the seed, TOPPRA-timed joint targets,
    force-closed gripper. A placement counts when the box rests within 2 cm of the planned pose."""
    env, C, bot = physics_env("manip_env/PandaPickAndPlace-v0")
    return _pick_and_place_in_physics("physics: endless pnp placements", env, C, bot, iterations,
                                      lambda C, i: endless_waypoints(C, "object"),
                                      lambda M: endless_motions(M, "object", clearance=CARRY_CLEARANCE))


def physics_env(env_id: str, **options):
    """An env with the tutorial's 15 x 6 x 6 cm box at (0, 0.245), its planning Config, a SimBot."""
    import tempfile

    import gymnasium as gym

    from manip_env.policies import SimBot

    env = gym.make(env_id, control_mode="joint_pos", object_size=(0.15, 0.06, 0.06), object_low=(0.0, 0.245),
                   object_high=(0.0, 0.245), object_yaw_range=(0.0, 0.0), max_episode_steps=10**6, **options)
    env.reset(seed=0)
    scene = Path(tempfile.mkdtemp()) / "tutorial_scene.xml"
    scene.write_text(env.unwrapped.scene_xml)
    C = Config()
    C.add_file(scene)
    return env, C, SimBot(env)


def run_physics_obstacle(iterations: int = 7) -> Cell:
    """The obstacle cell in physics through SimBot (the seed's 6 x 15 x 6 cm obstacle beside the
    box): sync, waypoints, the two motions, grasp with force, carry over the obstacle, release. A
    placement counts when the box rests within 2 cm of the planned pose."""
    env, C, bot = physics_env("manip_env/PandaPickAndPlaceObstacle-v0", obstacle_size=(0.06, 0.15, 0.06),
                              obstacle_xy=(-0.15, 0.245))
    q_home = bot.q
    return _pick_and_place_in_physics("physics: obstacle pnp placements", env, C, bot, iterations,
                                      lambda C, i: obstacle_waypoints(C, "object", i),
                                      lambda M: obstacle_motions(M, "object", q_home, CARRY_CLEARANCE))


def _pick_and_place_in_physics(name: str, env, C: Config, bot, iterations: int, waypoints, motions) -> Cell:
    """Iterations of a pick-and-place cell in physics: sync, ``waypoints(C, i)``, ``motions(M)``
    (to the grasp, carrying), then move, grasp with force, carry, release; a placement counts when
    the box rests within 2 cm of the planned pose."""
    u, obj = env.unwrapped, "object"
    cell = Cell(name, None)
    cell.tries = iterations
    for i in range(iterations):
        bot.sync(C)
        M = waypoints(C, i)
        M.solve()
        if not M.feasible:
            continue
        M2, M3 = motions(M)
        M2.solve()
        M3.solve()
        if not (M2.feasible and M3.feasible):
            continue
        C_end, _, _ = M.komo.get_sub_problem(1)
        C_end.set_joint_state(M3.path[-1])
        planned = C_end.get_frame(obj).get_position()
        t = time.perf_counter()
        bot.move(M2.path)
        bot.gripper_close()
        bot.move(M3.path[:-SET_DOWN_SLICES])  # to just above the placement
        q_down = set_down(C, bot, obj, C_end.get_frame(obj))
        bot.move(q_down[None] if q_down is not None else M3.path[-SET_DOWN_SLICES:])
        bot.gripper_open()
        bot.wait(10)
        cell.times.append(time.perf_counter() - t)
        cell.total += 1
        error = float(np.linalg.norm(u.data.body(obj).xpos - planned))
        cell.feasible += error < 0.02
        print(f"  {name} ({M.info}): error {error * 1e3:.1f} mm")
    return cell


def set_down(C: Config, bot, obj: str, planned) -> np.ndarray | None:
    """The joint state that sets the held box down at its planned pose as it now sits between the
    fingers (it may have turned there while carried: re-perceived, the hand makes up for it); None
    where that IK is infeasible (the caller then follows the carry's own last slices)."""
    bot.sync(C)
    C.attach(GRIPPER, obj)  # the box's actual pose in the hand
    try:
        P = ManipulationModelling("set down")
        P.setup_inverse_kinematics(C, accumulated_collisions=False)
        P.komo.add_objective([], FS.position, [obj], OT.eq, [1e1], planned.get_position() + [0.0, 0.0, 0.001])
        R = planned.get_rotation_matrix()
        P.komo.add_objective([], FS.vectorX, [obj], OT.eq, [1e0], R[:, 0])
        P.komo.add_objective([], FS.vectorZ, [obj], OT.eq, [1e0], R[:, 2])
        P.komo.add_objective([], FS.distance, [PALM, TABLE], OT.ineq, [1e1], [-0.005])
        q = P.solve()[-1]
    finally:
        C.attach(TABLE, obj)
    return q if P.feasible else None


def run_physics_push(iterations: int = 10) -> Cell:
    """The push cell in physics through SimBot: KOMO waypoints (straight_push to a random target)
    and the motion to the push start as in the seed. Two changes for physics: the hand starts
    behind the box on its line to the target (straight_push's AlignYWithDiff, as in rai, is also
    satisfied by pulls and side-on starts once the hand may turn the attached box), and the push
    itself moves the TCP from the push-start waypoint in a straight line by the box's planned
    displacement, through IK. A push counts when the box ends within 3 cm (x, y) of its target."""
    from planners.motion.ik import solve_ik

    env, C, bot = physics_env("manip_env/PandaPush-v0")
    u, obj = env.unwrapped, "object"
    C.get_frame("l_panda_finger_joint1").set_joint_state(np.array([0.0]))
    bot.gripper_close()
    cell = Cell("physics: pushes to target", None)
    cell.tries = iterations
    for i in range(iterations):
        bot.sync(C)
        target = 0.4 * np.random.rand(3) - 0.2 + np.array([0.0, 0.3, 0.0])
        M, _ = push_waypoints(C, obj, target, f"push {i}")
        box = C.get_frame(obj).get_position()
        d = np.append(target[:2] - box[:2], 0.0)
        d /= np.linalg.norm(d)
        # physics cannot pull: the hand starts behind the box, on its line to the target
        M.komo.add_objective([1.0], FS.positionDiff, [GRIPPER, obj], OT.eq, 1e1 * np.array([[-d[1], d[0], 0.0]]))
        M.komo.add_objective([1.0], FS.positionDiff, [GRIPPER, obj], OT.ineq, 1e1 * d[None], -0.03 * d)
        M.solve()
        if not M.feasible:
            print(f"  physics push {i}: waypoints infeasible")
            continue
        M1 = push_approach_motion(M, obj)
        M1.solve()
        if not M1.feasible:
            print(f"  physics push {i}: motion to the push start infeasible")
            continue
        K = C.copy()
        K.set_joint_state(M.path[0])
        start, R = K.get_frame(GRIPPER).get_position(), K.get_frame(GRIPPER).get_rotation_matrix()
        end = start + np.append(target[:2] - box[:2], 0.0)
        line, ok = [M1.path[-1]], True
        for p in np.linspace(start, end, 12)[1:]:
            q, ok_p = solve_ik(C, GRIPPER, p, R, q_init=line[-1], posture=line[-1])
            ok &= ok_p
            line.append(q)
        if not ok:
            print(f"  physics push {i}: no IK along the push line")
            continue
        t = time.perf_counter()
        bot.move(M1.path)
        bot.speed, speed = 0.4, bot.speed
        bot.move(np.array(line[1:]))
        bot.speed = speed
        bot.wait(10)
        cell.times.append(time.perf_counter() - t)
        cell.total += 1
        error = float(np.linalg.norm(u.data.body(obj).xpos[:2] - target[:2]))
        cell.feasible += error < 0.03
        print(f"  physics push {i}: box {error * 1e3:.1f} mm from its target")
    return cell


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("tutorial_out"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-images", action="store_true")
    ap.add_argument("--physics", type=int, default=0, metavar="N",
                    help="also execute the integrated cells in MuJoCo, with N iterations of the endless "
                         "pick-and-place (default 0: no physics cells)")
    args = ap.parse_args()
    random.seed(args.seed)
    np.random.seed(args.seed)
    out = None if args.no_images else args.out
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    cells = run(out)
    if args.physics:
        cells += [run_physics_obstacle(), run_physics(args.physics), run_physics_push()]
    print(f"\nseed tutorial, seed {args.seed} ({time.perf_counter() - t:.1f} s):")
    for cell in cells:
        print("  " + cell.line())
    if out is not None:
        print(f"pictures: {out}/")


if __name__ == "__main__":
    main()
