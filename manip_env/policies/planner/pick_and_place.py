"""Pick and place (pick, pick_and_place, pick_and_place_obstacle): KOMO waypoints (the grasp at
phase 1, the object at the goal at phase 2), then the motions between them."""

from __future__ import annotations

import time

import numpy as np

from manip_env import observation as L
from manip_env import robot
from manip_env.policies.planner.feedback import PathTracking
from manip_env.policies.planner.perception import FINGER_JOINT
from manip_env.policies.planner.strategy import (
    GRIPPER,
    PALM,
    TABLE,
    Strategy,
    hold_orientation,
    register_strategy,
    timed,
)
from planners import FS, OT, Config, ManipulationModelling
from planners.errors import PlanningFailed
from planners.geom.rotations import quat_to_mat
from planners.motion.rrt import PathFinder

HAND_PARTS = (PALM, "l_hand_coll", "l_finger1_coll", "l_finger2_coll")


def tilt_lift(o: np.ndarray, obj: L.ObjectSlices) -> float:
    """[m] how much higher a tilted object's centre sits than upright: the plan keeps the
    object's orientation in hand and releases it this much (plus 3 mm) above the goal."""
    R, size = quat_to_mat(o[obj.quat]), o[obj.extents]
    up = int(np.argmax(np.abs(R[2])))
    extra = 0.5 * (np.abs(R[2]) @ size - size[up])
    return float(extra + 0.003) if extra > 1e-3 else 0.0


@register_strategy
class PickAndPlace(Strategy):
    """Grasps tried in a fixed order (top grasps for boxes, the cylinder grasp for round objects;
    in ee_delta the orientation its IK holds), the object at the goal keeping its resting
    orientation; the motions with retract and approach (``sub_motion``), each certified between
    its slices, the RRT (``sub_rrt``) where one is infeasible or uncertified. The plan streams
    TOPPRA-timed joint targets; the gripper closes along a ramp; a missed grasp or a slip replans.
    In ee_delta the planned TCP paths are followed by :class:`~.feedback.PathTracking` instead."""

    tasks = ("pick", "pick_and_place", "pick_and_place_obstacle")
    lowers_onto_goal = False  # whether the carry ends coming straight down onto the goal (an approach)

    def __init__(self, policy) -> None:
        super().__init__(policy)
        u = policy.env.unwrapped
        self.obj_name = u.scene_spec.objects[0].name
        self.obj = u.layout.objects[self.obj_name]
        self.shape = u.scene_spec.objects[0].shape
        self.goal_in_air_above = u.task.object_rest_height() + 0.01
        self.obstacles = tuple(o.name for o in u.scene_spec.obstacles)
        self.masses = {o.name: o.mass for o in u.scene_spec.objects}
        self.tracking = PathTracking(policy.config, self.obj, self.shape, policy.max_ee_delta, policy.plan,
                                     policy.max_yaw_delta if policy.yaw_control else None) \
            if policy.cartesian else None

    @property
    def feedback(self) -> bool:
        return self.tracking is not None

    def reset(self) -> None:
        if self.tracking is not None:
            self.tracking.reset()

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.tracking(obs, self.policy)

    # --- planning ----------------------------------------------------------------------------
    def waypoints(self, C: Config, goal: np.ndarray) -> ManipulationModelling | None:
        """The first feasible pick-and-place waypoint problem over the grasps tried; None if none is."""
        p, OBJ = self.policy, self.obj_name
        grasps = p.config.top_grasps if self.shape == "box" else ("cylinder",)
        if p.control_mode == "ee_delta":  # its IK holds the orientation; ee_delta_yaw's only the fingers down
            grasps = ("held orientation",)
        for grasp in grasps:
            M = ManipulationModelling(f"pick-and-place {grasp}")
            M.setup_pick_and_place_waypoints(C, GRIPPER, OBJ, homing_scale=1e-1)
            if grasp == "held orientation":  # ee_delta: the TCP at the object's centre, fingers down along x
                M.komo.add_objective([1.0], FS.positionDiff, [GRIPPER, OBJ], OT.eq, [1e1])
                hold_orientation(M, [1.0, 2.0])
                M.no_collisions([1.0], [PALM, OBJ], 0.0)
            elif grasp == "cylinder":  # squeeze within 1 cm of the middle, where the finger pads hold
                half = 0.5 * C.get_frame(OBJ).get_size()[0]
                M.grasp_cylinder(1.0, GRIPPER, OBJ, PALM, margin=max(0.005, half - 0.01))
                if self.shape == "capsule":  # lying: squeeze it from above, not on its rounded flank
                    M.komo.add_objective([1.0], FS.vectorZ, [GRIPPER], OT.eq, [1e0], [0.0, 0.0, 1.0])
            else:
                M.grasp_top_box(1.0, GRIPPER, OBJ, grasp)
            if p.yaw_control:
                hold_orientation(M, [1.0, 2.0], yaw_free=True)
            self.place(M, C, goal)
            M.solve()
            if M.feasible:
                return M
        return None

    def place(self, M: ManipulationModelling, C: Config, goal: np.ndarray) -> None:
        """The object at phase 2: at ``goal`` in its resting orientation (the palm clear of the table
        for goals on it)."""
        OBJ = self.obj_name
        M.komo.add_objective([2.0], FS.position, [OBJ], OT.eq, [1e1], goal)
        up = C.get_frame(OBJ).get_rotation_matrix()[:, 2]
        M.komo.add_objective([2.0], FS.vectorZ, [OBJ], OT.eq, [1e0], up)  # keep the resting orientation
        if self.releases(goal):
            M.no_collisions([2.0], [PALM, TABLE], 0.01)

    def goal(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """[m] where the object's centre goes: the desired goal, raised by a tilted object's ``tilt_lift``."""
        return np.asarray(obs["desired_goal"], dtype=float) + [0.0, 0.0, tilt_lift(obs["observation"], self.obj)]

    def releases(self, goal: np.ndarray) -> bool:
        """Whether the fingers open at the end of the carry: goals on the table, not in the air."""
        return bool(goal[2] <= self.goal_in_air_above)

    def motion(self, M: ManipulationModelling, phase: int) -> np.ndarray:
        """The motion into phase ``phase`` of the waypoints: 0 reaches the grasp, 1 carries the object."""
        p = self.policy
        sub = M.sub_motion(phase)
        retract = [0.0, 0.2] if phase == 0 else [0.0, 0.25]
        if p.cartesian:  # from shortly after the retract, which keeps the start's orientation
            hold_orientation(sub, [retract[1] + 0.1, 1.0], p.yaw_control)  # (off the held one where a contact turned it)
        sub.retract(retract, GRIPPER, p.config.lift)
        if phase == 0 or self.lowers_onto_goal:
            sub.approach([0.7, 1.0], GRIPPER, p.config.lift)
        if phase == 1:
            sub.no_collisions([], [TABLE, self.obj_name], 0.0)
        for obstacle in self.obstacles:  # keep a tracking margin around obstacles: servos lag the plan a little
            for part in (self.obj_name,) + HAND_PARTS:
                sub.no_collisions([], [part, obstacle], p.config.obstacle_margin)
        path = sub.solve()
        if sub.feasible and not p.config.certify_motions:
            return path
        rrt = M.sub_rrt(phase)
        q0 = rrt.q0
        if sub.feasible and self.certified(rrt, path):
            return path
        p.diag.uncertified_motions += int(sub.feasible)  # feasible at its slices, not between them
        try:
            return np.vstack([q0[None], rrt.solve()])
        except PlanningFailed as exc:
            raise PlanningFailed(f"phase {phase}: KOMO motion infeasible and {exc}", exc.query) from exc

    @staticmethod
    def certified(rrt: PathFinder, path: np.ndarray) -> bool:
        """Whether a KOMO motion (its slices after ``rrt.q0``) is free between its slices too."""
        return rrt.path_valid(np.vstack([rrt.q0[None], path]))

    def plan(self, obs: dict[str, np.ndarray]) -> None:
        p, o = self.policy, obs["observation"]
        p.planned_object = o[self.obj.pos].copy()
        t = time.perf_counter()
        C = p.perception.perceive(obs)
        # the plan opens the fingers first: a replan from half-closed fingers plans with them open
        C.get_frame(FINGER_JOINT).set_joint_state([robot.GRIPPER_WIDTH_MAX / 2])
        goal = self.goal(obs)
        M = self.waypoints(C, goal)
        p.diag.planning_time["waypoints"] = p.diag.planning_time.get("waypoints", 0.0) + time.perf_counter() - t
        if M is None:
            p.diag.failure = "no feasible pick-and-place waypoints"
            p.done = True
            return
        t = time.perf_counter()
        try:
            reach = self.motion(M, 0)
            carry = self.motion(M, 1)
        except PlanningFailed as exc:
            p.diag.failure = str(exc)
            p.done = True
            return
        p.diag.planning_time["motions"] = p.diag.planning_time.get("motions", 0.0) + time.perf_counter() - t
        c = p.config
        open_w, closed_w = robot.GRIPPER_WIDTH_MAX, 0.0
        traj_reach = timed(p, C, np.vstack([o[L.JOINTS], reach]), c.speed)
        traj_carry = timed(p, C, carry, c.speed, payload=self.masses[self.obj_name])
        queue = [np.append(q, open_w) for q in traj_reach]
        queue += [np.append(traj_reach[-1], open_w)] * c.settle_steps
        # close along a ramp: fast fingers would tunnel into thin objects within one physics step
        queue += [np.append(traj_reach[-1], w) for w in np.linspace(open_w, closed_w, c.close_steps)]
        p.grasp_check_at = len(queue)
        p.carry_steps = len(traj_carry) + c.settle_steps  # the object must stay in hand this long
        queue += [np.append(q, closed_w) for q in traj_carry]
        queue += [np.append(traj_carry[-1], closed_w)] * c.settle_steps
        release = self.releases(goal)
        queue += [np.append(traj_carry[-1], open_w if release else closed_w)] * c.close_steps
        p.queue = queue
        p.diag.phase = "executing"
        if self.tracking is not None:  # ee_delta: the planned TCP paths, followed from wherever the TCP is
            self.tracking.paths = (np.array([p.tcp_of(q) for q in traj_reach]),
                                   np.array([p.tcp_of(q) for q in traj_carry]), release)
            if p.yaw_control:
                self.tracking.yaws = (np.array([p.yaw_of(q) for q in traj_reach]),
                                      np.array([p.yaw_of(q) for q in traj_carry]))
