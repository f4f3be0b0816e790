"""PlannerPolicy: the seed's sense-plan-act loop as a Gymnasium policy (observation in, action out).

Perception: the planning Config is built once from the env's own scene MJCF; at each (re)plan the
robot state and the object pose are synced from the observation alone. Decision: grasps tried in
a fixed order (top grasps for boxes, the cylinder grasp for round objects). Waypoints: KOMO
pick-and-place (grasp at 1, object at the goal at 2); motions: ``sub_motion`` with retract and
approach, ``sub_rrt`` where a motion is infeasible. Execution: TOPPRA-timed joint targets streamed
at the control rate (``joint_pos``; in ``joint_delta`` as clipped deltas, in ``ee_delta`` as TCP
deltas towards the planned TCP positions, the plan waiting for the arm); the gripper closes with
force; a missed grasp (fingers closed on nothing) triggers a replan. Pick-and-place in ``ee_delta``
instead follows the planned TCP paths with a feedback law of the observation alone (the phase read
from the fingers and the object), so its actions can be imitated and label any state.
Push tasks: closed fingers, tilted back, behind the object (a KOMO motion, RRT as fallback), then a
straight Cartesian push through mink IK, repeated from where the object ended up while it is not at
the goal; in ``ee_delta`` a feedback law on the line from the goal through the object instead
(travel above the spot behind it, descend, push; lift off and start again when the object leaves
the line). Optional seeded pose noise models perception error.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from manip_env import observation as L
from manip_env import robot
from manip_env.errors import InvalidOptionError, ManipEnvError, check_choice
from planners import FS, OT, Config, ManipulationModelling
from planners.errors import InvalidArgumentError, PlanningFailed
from planners.geom.rotations import quat_to_mat
from planners.motion.rrt import PathFinder
from planners.motion.trajectory import time_parameterize

GRIPPER, PALM, OBJ, TABLE = "l_gripper", "l_palm", "object", "table"


@dataclass(frozen=True)
class PlannerPolicyConfig:
    """Settings of the scripted policy.

    Attributes:
        top_grasps: grasp directions tried for boxes, in order.
        speed: trajectory speed scale in (0, 1].
        settle_steps: control steps holding a target before the gripper acts.
        close_steps: control steps to close (or open) the gripper.
        max_replans: replans allowed per episode (after a failed grasp, or pushes after the first).
        lift: height [m] of the approach / retract moves.
        min_grasp_width: finger width [m] below which a closed gripper holds nothing.
        slip_distance: [m] while carrying, an object centre farther than this from the TCP has
            slipped (so has one whose fingers close below min_grasp_width): the policy replans.
        obstacle_margin: clearance [m] kept between hand, object and obstacles while moving.
        push_overshoot: [m] how far past the goal a push aims; push_speed: its speed scale;
        push_retry_distance: [m] a push that leaves the object farther than this from the goal is redone;
        push_tilt: [rad] the fingers lean back by this from vertical while pushing (the palm trails).
        max_wait_steps: in joint_delta mode, steps the plan waits for a lagging arm before it moves on.
        replan_distance: [m] expert_action replans when the TCP is this much farther from the
            tracked target than one step, or the object moved this far before the grasp.
        ee_aim_distance, arrive_tolerance, max_tracking_replans: ee_delta pick-and-place follows the
            planned TCP paths aiming this far [m] ahead; it closes (releases) the fingers within
            arrive_tolerance [m] of the grasp (place) point; it replans this many more times.
        push_step, push_lateral_tolerance: ee_delta pushes lead the contact point by up to push_step
            [m] a step and lift off to start again behind the object when the TCP is more than
            push_lateral_tolerance [m] off the line from the goal through the object.
        pose_noise_position, pose_noise_rotation: standard deviations [m], [rad] of Gaussian noise on
            the perceived object x, y and yaw (and the obstacle's x, y), drawn at every (re)plan
            (ee_delta pushes, which do not plan: at every step).
        pose_bias: [m] a constant offset of the perceived x, y of the object and the obstacle (a
            miscalibrated camera), added to any noise.
        certify_motions: check every KOMO motion between its slices with PathFinder's clearance
            certificate (no configuration on the straight joint-space segment between two slices
            closer than the 1 mm tolerance to a collision); an uncertified motion is replanned with
            the RRT, whose edges are certified the same way.
    """

    top_grasps: tuple[str, ...] = ("xz", "yz")
    speed: float = 0.8
    settle_steps: int = 3
    close_steps: int = 6
    max_replans: int = 2
    lift: float = 0.05
    min_grasp_width: float = 0.01
    obstacle_margin: float = 0.03
    push_overshoot: float = 0.0
    push_speed: float = 0.4
    push_retry_distance: float = 0.02
    push_tilt: float = 0.5
    max_wait_steps: int = 4
    pose_noise_position: float = 0.0
    pose_noise_rotation: float = 0.0
    pose_bias: tuple[float, float] = (0.0, 0.0)
    slip_distance: float = 0.05
    replan_distance: float = 0.03
    ee_aim_distance: float = 0.02
    arrive_tolerance: float = 0.01
    max_tracking_replans: int = 3
    push_step: float = 0.02
    push_lateral_tolerance: float = 0.015
    certify_motions: bool = True

    @classmethod
    def from_yaml(cls, path: str | Path, task: str | None = None) -> "PlannerPolicyConfig":
        """Settings from a YAML file (``configs/planner_policy.yaml``), with its ``tasks[task]`` overrides."""
        import dataclasses

        import yaml

        if not Path(path).is_file():
            raise ManipEnvError(f"PlannerPolicy settings file {path} does not exist (the packaged defaults: "
                                f"{DEFAULT_CONFIG})")
        data = yaml.safe_load(Path(path).read_text()) or {}
        overrides = (data.pop("tasks", None) or {}).get(task, {}) if task else {}
        data.pop("tasks", None)
        data.update(overrides)
        valid = {f.name for f in dataclasses.fields(cls)}
        for key in data:
            check_choice(f"PlannerPolicy setting in {path}", key, tuple(sorted(valid)))
        for key in ("top_grasps", "pose_bias"):
            if key in data:
                data[key] = tuple(data[key])
        return cls(**data)

    def __post_init__(self) -> None:
        try:
            bias = np.asarray(self.pose_bias, dtype=float)
        except (TypeError, ValueError):
            bias = np.zeros(0)
        if bias.shape != (2,) or not np.all(np.isfinite(bias)):
            raise InvalidOptionError("pose_bias", self.pose_bias, "two finite numbers [m]: the x, y offset")


def push_orientation(d: np.ndarray, tilt: float, flip: bool = False) -> np.ndarray:
    """TCP rotation for pushing along the horizontal unit vector d with closed fingers: the closing
    axis (and the palm's long axis) across the push, the fingers down, tilted by ``tilt`` [rad] so
    that the fingertips lead and the palm stays behind and above the object. ``flip`` turns the
    hand half a turn about the vertical (the same contact, the wrist at the other end of its range)."""
    x = np.array([-d[1], d[0], 0.0]) * (-1.0 if flip else 1.0)
    z = np.cos(tilt) * np.array([0.0, 0.0, 1.0]) - np.sin(tilt) * d  # from the fingertips back into the hand
    return np.column_stack([x, np.cross(z, x), z])


DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "planner_policy.yaml"  # in the package


@dataclass
class EpisodeDiagnostics:
    phase: str = "start"
    planning_time: dict = field(default_factory=dict)
    failure: str | None = None
    replans: int = 0
    expert_replans: int = 0  # expert_action's replans after the state left the plan
    uncertified_motions: int = 0  # KOMO motions feasible at their slices, not between them (RRT instead)


class PlannerPolicy:
    """``action = policy(obs)`` for every PandaEnv task and control mode: ``joint_pos`` streams the
    planned joint targets; ``joint_delta`` sends clipped deltas from the observed joints towards
    them; ``ee_delta`` sends normalized TCP deltas towards the planned TCP positions (the plan keeps
    the orientation ee_delta's IK holds: fingers down, closing along world x).

    ``expert_action(obs)`` answers for arbitrary observations (DAgger's labels): it replans when
    the state has left the plan (in ee_delta pick-and-place: when the object is not where the
    plan expects it; the arm is steered back onto the planned path from anywhere)."""

    def __init__(self, env, config: PlannerPolicyConfig | None = None, seed: int | None = None) -> None:
        u = env.unwrapped
        check_choice("control_mode of the env", u.control_mode, ("joint_pos", "joint_delta", "ee_delta"))
        if u.observation_mode != "full":
            raise ManipEnvError("PlannerPolicy reads the joints from the observation: make the env with "
                                "observation='full' (Reach observes only the TCP by default)")
        self.control_mode = u.control_mode
        self.max_joint_delta = getattr(u.controller, "max_joint_delta", None)
        self.max_ee_delta = getattr(u.controller, "max_ee_delta", None)
        self.block_gripper = u.block_gripper
        self.reach = not u.task.has_object
        self.push = u.task.name == "push"
        if config is None:  # the packaged defaults (configs/planner_policy.yaml links to them)
            config = PlannerPolicyConfig.from_yaml(DEFAULT_CONFIG, u.task.name)
        self.config = config
        self.dt = u.dt
        self.shape = u.scene_spec.objects[0].shape if not self.reach else None
        self.goal_in_air_above = u.task.object_rest_height() + 0.01 if not self.reach else 0.0
        self.tracking = self.control_mode == "ee_delta" and not self.reach and not self.push
        self.push_tracking = self.control_mode == "ee_delta" and self.push
        self.C0 = Config()  # perception's model of the world, built once from the env's scene (one
        self.C0.add_mjcf(u.scene_xml)  # compiled afresh: the env's own model moves goal and obstacle at each reset
        self.has_obstacle = bool(u.scene_spec.obstacles)
        self._joint_limits = self.C0.get_joint_limits()
        self._fk = self.C0.copy()  # forward kinematics of planned joint targets (ee_delta)
        self.rng = np.random.default_rng(seed)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Start an episode; ``seed`` re-seeds the perception noise (same seed, same rollout)."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.queue: list[np.ndarray] = []
        self.diag = EpisodeDiagnostics()
        self.grasp_check_at: int | None = None
        self.carry_left: int | None = None  # steps of the carry still to watch for a slip
        self.carry_steps = 0
        self.done = False
        self.last: np.ndarray | None = None  # the last action, held once the plan has run out
        self.pending: np.ndarray | None = None  # joint_delta, ee_delta: the planned target stepped towards
        self.pending_tcp: np.ndarray | None = None  # ee_delta: its TCP position [m]
        self.waited = 0
        self.planned_object: np.ndarray | None = None  # where the object was when the plan was made
        self.paths: tuple | None = None  # tracking: the reach and carry TCP paths, release at the end

    # --- perception ------------------------------------------------------------------------
    def sense(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The observation as perception reports it: with the configured pose noise on the object
        (x, y and yaw: objects rest on the table, whose height perception knows) and the obstacle's
        x, y; unchanged without noise."""
        c = self.config
        if self.reach or (c.pose_noise_position <= 0 and c.pose_noise_rotation <= 0 and not any(c.pose_bias)):
            return obs
        from scipy.spatial.transform import Rotation

        o = obs["observation"].copy()
        o[L.OBJECT_XY] += self.rng.normal(0.0, c.pose_noise_position, 2) + c.pose_bias
        R = Rotation.from_rotvec([0.0, 0.0, self.rng.normal(0.0, c.pose_noise_rotation)]) \
            * Rotation.from_quat(o[L.OBJECT_QUAT], scalar_first=True)
        o[L.OBJECT_QUAT] = R.as_quat(scalar_first=True)
        if self.has_obstacle:
            o[L.OBSTACLE_XY] += self.rng.normal(0.0, c.pose_noise_position, 2) + c.pose_bias
        return {**obs, "observation": o}

    def joints(self, o: np.ndarray) -> np.ndarray:
        """The arm joints of an observation vector, within their limits: the simulated joints may pass
        them by a few mrad under load, which the planning model (and the RRT's start check) rejects."""
        return np.clip(o[L.JOINTS], *self._joint_limits)

    def perceive(self, obs: dict[str, np.ndarray]) -> Config:
        """The planning Config synced from an observation (robot joints, finger width, object pose)."""
        o = obs["observation"]
        C = self.C0.copy()
        C.set_joint_state(self.joints(o))
        C.get_frame("l_panda_finger_joint1").set_joint_state([o[L.FINGER_WIDTH] / 2])
        if self.reach:
            return C
        f = C.get_frame(OBJ)
        f.set_position(o[L.OBJECT]).set_quaternion(o[L.OBJECT_QUAT])
        if self.has_obstacle:
            C.get_frame("obstacle").set_position(o[L.OBSTACLE])
        return C

    # --- planning ----------------------------------------------------------------------------
    def _waypoints(self, C: Config, goal: np.ndarray) -> ManipulationModelling | None:
        in_air = goal[2] > self.goal_in_air_above
        grasps = self.config.top_grasps if self.shape == "box" else ("cylinder",)
        if self.control_mode == "ee_delta":
            grasps = ("held orientation",)
        for grasp in grasps:
            M = ManipulationModelling(f"pick-and-place {grasp}")
            M.setup_pick_and_place_waypoints(C, GRIPPER, OBJ, homing_scale=1e-1)
            if grasp == "held orientation":  # ee_delta: the TCP at the object's centre, fingers down along x
                M.komo.add_objective([1.0], FS.positionDiff, [GRIPPER, OBJ], OT.eq, [1e1])
                self._hold_orientation(M, [1.0, 2.0])
                M.no_collisions([1.0], [PALM, OBJ], 0.0)
            elif grasp == "cylinder":  # squeeze within 1 cm of the middle, where the finger pads hold
                half = 0.5 * C.get_frame(OBJ).get_size()[0]
                M.grasp_cylinder(1.0, GRIPPER, OBJ, PALM, margin=max(0.005, half - 0.01))
                if self.shape == "capsule":  # lying: squeeze it from above, not on its rounded flank
                    M.komo.add_objective([1.0], FS.vectorZ, [GRIPPER], OT.eq, [1e0], [0.0, 0.0, 1.0])
            else:
                M.grasp_top_box(1.0, GRIPPER, OBJ, grasp)
            M.komo.add_objective([2.0], FS.position, [OBJ], OT.eq, [1e1], goal)
            up = C.get_frame(OBJ).get_rotation_matrix()[:, 2]
            M.komo.add_objective([2.0], FS.vectorZ, [OBJ], OT.eq, [1e0], up)  # keep the resting orientation
            if not in_air:
                M.no_collisions([2.0], [PALM, TABLE], 0.01)
            M.solve()
            if M.feasible:
                return M
        return None

    @staticmethod
    def _tilt_lift(o: np.ndarray) -> float:
        """[m] how much higher a tilted object's centre sits than upright: the plan keeps the
        object's orientation in hand and releases it this much (plus 3 mm) above the goal."""
        R, size = quat_to_mat(o[L.OBJECT_QUAT]), o[L.OBJECT_EXTENTS]
        up = int(np.argmax(np.abs(R[2])))
        extra = 0.5 * (np.abs(R[2]) @ size - size[up])
        return float(extra + 0.003) if extra > 1e-3 else 0.0

    @staticmethod
    def _hold_orientation(M: ManipulationModelling, times: list) -> None:
        """The TCP orientation ee_delta's IK holds (l_gripper's rotation the identity) over ``times``."""
        M.komo.add_objective(times, FS.vectorZ, [GRIPPER], OT.eq, [1e0], [0.0, 0.0, 1.0])
        M.komo.add_objective(times, FS.vectorX, [GRIPPER], OT.eq, [1e0], [1.0, 0.0, 0.0])

    def _motion(self, M: ManipulationModelling, phase: int, attached: bool) -> np.ndarray:
        sub = M.sub_motion(phase)
        if self.control_mode == "ee_delta":
            self._hold_orientation(sub, [])
        if phase == 0:
            sub.retract([0.0, 0.2], GRIPPER, self.config.lift)
            sub.approach([0.7, 1.0], GRIPPER, self.config.lift)
        else:
            sub.retract([0.0, 0.25], GRIPPER, self.config.lift)
            sub.no_collisions([], [TABLE, OBJ], 0.0)
        if self.has_obstacle:  # keep a tracking margin around the obstacle: servos lag the plan a little
            m = self.config.obstacle_margin
            for part in (OBJ, PALM, "l_hand_coll", "l_finger1_coll", "l_finger2_coll"):
                sub.no_collisions([], [part, "obstacle"], m)
        path = sub.solve()
        if sub.feasible and not self.config.certify_motions:
            return path
        rrt = M.sub_rrt(phase)
        q0 = rrt.q0
        if sub.feasible and self._certified(rrt, path):
            return path
        self.diag.uncertified_motions += int(sub.feasible)  # feasible at its slices, not between them
        try:
            return np.vstack([q0[None], rrt.solve()])
        except PlanningFailed as exc:
            raise PlanningFailed(f"phase {phase}: KOMO motion infeasible and {exc}", exc.query) from exc

    def _certified(self, rrt: PathFinder, path: np.ndarray) -> bool:
        """Whether a KOMO motion (its slices after ``rrt.q0``) is free between its slices too."""
        return rrt.path_valid(np.vstack([rrt.q0[None], path]))

    # --- pushing ----------------------------------------------------------------------------
    def _plan_push(self, obs: dict[str, np.ndarray]) -> None:
        """Closed fingers behind the object, then a straight Cartesian push through IK (mink) along
        the line to the goal; the move to the pre-push pose is a KOMO motion with an approach."""
        from planners.motion.ik import solve_ik

        t = time.perf_counter()
        o = obs["observation"]
        C = self.perceive(obs)
        C.get_frame("l_panda_finger_joint1").set_joint_state([0.0])
        obj, goal = o[L.OBJECT].copy(), np.asarray(obs["desired_goal"], dtype=float)
        d = (goal - obj)[:2]
        d = np.append(d / max(np.linalg.norm(d), 1e-9), 0.0)
        lead, height, behind = self._push_start(o, d)
        end = np.array([*(goal - d * (lead - self.config.push_overshoot))[:2], height])
        line = None
        tilts = ((self.config.push_tilt, False), (self.config.push_tilt, True), (0.0, False), (0.0, True))
        for tilt, flip in tilts:
            R = np.eye(3) if self.control_mode == "ee_delta" else push_orientation(d, tilt, flip)  # held by the IK
            line = self._push_line(C, o[L.JOINTS], behind, end, R)
            if line is not None:  # else the hand turned, then upright fingers, where the wrist cannot
                break
        self.diag.planning_time["waypoints"] = time.perf_counter() - t
        if line is None:
            self.diag.failure = "no IK solution for the push line"
            self.done = True
            return
        q_above, line = line[0], line[1:]
        q_behind = line[0]
        t = time.perf_counter()
        q_now = self.joints(o)
        lift_path = np.zeros((0, 7))
        if self.diag.replans:  # after a push the fingers touch the object: lift off it first
            tcp = C.get_frame(GRIPPER)
            q_now, _ = solve_ik(C, GRIPPER, tcp.get_position() + [0, 0, 0.08], tcp.get_rotation_matrix(),
                                q_init=q_now, posture=q_now)
            lift_path = q_now[None]
            C.set_joint_state(q_now)
        path = self._point_to_point(C, q_now, q_above, "the pre-push pose")
        if path is None:
            return
        to_above = np.vstack([lift_path, path])
        self.diag.planning_time["motions"] = time.perf_counter() - t
        c = self.config
        parts = [time_parameterize(np.vstack([o[L.JOINTS], to_above]), self.dt, c.speed).q,
                 time_parameterize(np.stack([q_above, q_behind]), self.dt, c.speed).q,
                 time_parameterize(np.array(line), self.dt, c.push_speed).q]
        self.queue = [np.append(q, 0.0) for part in parts for q in part]
        self.queue += [np.append(parts[-1][-1], 0.0)] * c.settle_steps
        self.diag.phase = "executing"

    def _point_to_point(self, C: Config, q0: np.ndarray, q1: np.ndarray, where: str) -> np.ndarray | None:
        """A KOMO motion from q0 (C's state) to q1, the RRT (PathFinder) where it is infeasible; None (the
        failure recorded, the episode done) where both fail."""
        motion = ManipulationModelling(f"to {where}")
        motion.setup_point_to_point_motion(C, q1)
        path = motion.solve()
        if motion.feasible:
            return path
        try:  # the toolkit's fallback: PathFinder
            return PathFinder(C, q0, q1).solve()
        except (PlanningFailed, InvalidArgumentError) as exc:
            self.diag.failure = f"motion to {where} infeasible, RRT too: {exc}"
            self.done = True
            return None

    def _push_line(self, C: Config, q0: np.ndarray, behind: np.ndarray, end: np.ndarray,
                   R: np.ndarray) -> list[np.ndarray] | None:
        """Joint states above the pre-push point, at it, and along the straight push (IK, each
        from the previous one); None where any point has no IK solution."""
        from planners.motion.ik import solve_ik

        q_behind, ok = solve_ik(C, GRIPPER, behind, R, q_init=q0)
        q_above, ok_above = solve_ik(C, GRIPPER, behind + [0, 0, self.config.lift], R, q_init=q_behind, posture=q_behind)
        line = [q_behind]
        for p in np.linspace(behind, end, 12)[1:]:
            q, ok_p = solve_ik(C, GRIPPER, p, R, q_init=line[-1], posture=line[-1])
            ok &= ok_p
            line.append(q)
        return [q_above] + line if ok and ok_above else None

    def _plan_reach(self, obs: dict[str, np.ndarray]) -> None:
        """A collision-free configuration with the TCP at the goal, and a KOMO motion to it (RRT
        where the motion is infeasible)."""
        t = time.perf_counter()
        C = self.perceive(obs)
        M = ManipulationModelling("reach")
        M.setup_inverse_kinematics(C)
        M.komo.add_objective([], FS.position, [GRIPPER], OT.eq, [1e1], np.asarray(obs["desired_goal"], float))
        if self.control_mode == "ee_delta":
            self._hold_orientation(M, [])
        q1 = M.solve()[-1]
        self.diag.planning_time["waypoints"] = time.perf_counter() - t
        if not M.feasible:
            self.diag.failure = "no feasible configuration at the goal"
            self.done = True
            return
        t = time.perf_counter()
        q0 = self.joints(obs["observation"])
        path = self._point_to_point(C, q0, q1, "the goal")
        if path is None:
            return
        self.diag.planning_time["motions"] = time.perf_counter() - t
        traj = time_parameterize(np.vstack([q0, path]), self.dt, self.config.speed).q
        self.queue = [np.append(q, 0.0) for q in traj] + [np.append(traj[-1], 0.0)] * self.config.settle_steps
        self.diag.phase = "executing"

    def plan(self, obs: dict[str, np.ndarray]) -> None:
        obs = self.sense(obs)
        if self.reach:
            return self._plan_reach(obs)
        self.planned_object = obs["observation"][L.OBJECT].copy()
        if self.push:
            return self._plan_push(obs)
        t = time.perf_counter()
        C = self.perceive(obs)
        # the plan opens the fingers first: a replan from half-closed fingers plans with them open
        C.get_frame("l_panda_finger_joint1").set_joint_state([robot.GRIPPER_WIDTH_MAX / 2])
        goal = np.asarray(obs["desired_goal"], dtype=float) + [0.0, 0.0, self._tilt_lift(obs["observation"])]
        M = self._waypoints(C, goal)
        self.diag.planning_time["waypoints"] = self.diag.planning_time.get("waypoints", 0.0) + time.perf_counter() - t
        if M is None:
            self.diag.failure = "no feasible pick-and-place waypoints"
            self.done = True
            return
        t = time.perf_counter()
        try:
            reach = self._motion(M, 0, False)
            carry = self._motion(M, 1, True)
        except PlanningFailed as exc:
            self.diag.failure = str(exc)
            self.done = True
            return
        self.diag.planning_time["motions"] = self.diag.planning_time.get("motions", 0.0) + time.perf_counter() - t
        c = self.config
        open_w, closed_w = robot.GRIPPER_WIDTH_MAX, 0.0
        q_start = obs["observation"][L.JOINTS]
        traj_reach = time_parameterize(np.vstack([q_start, reach]), self.dt, c.speed).q
        traj_carry = time_parameterize(carry, self.dt, c.speed).q
        queue = [np.append(q, open_w) for q in traj_reach]
        queue += [np.append(traj_reach[-1], open_w)] * c.settle_steps
        # close along a ramp: fast fingers would tunnel into thin objects within one physics step
        queue += [np.append(traj_reach[-1], w) for w in np.linspace(open_w, closed_w, c.close_steps)]
        self.grasp_check_at = len(queue)
        self.carry_steps = len(traj_carry) + c.settle_steps  # the object must stay in hand this long
        queue += [np.append(q, closed_w) for q in traj_carry]
        queue += [np.append(traj_carry[-1], closed_w)] * c.settle_steps
        in_air = goal[2] > self.goal_in_air_above
        queue += [np.append(traj_carry[-1], closed_w if in_air else open_w)] * c.close_steps
        self.queue = queue
        self.diag.phase = "executing"
        if self.tracking:  # ee_delta: the planned TCP paths, followed from wherever the TCP is
            self.paths = (np.array([self._tcp_of(q) for q in traj_reach]),
                          np.array([self._tcp_of(q) for q in traj_carry]), not in_air)

    # --- acting ------------------------------------------------------------------------------
    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        if self.tracking:
            return self._track(obs)
        if self.push_tracking:
            return self._push_track(self.sense(obs))
        if self.control_mode == "joint_pos":
            target = self._next_target(obs)
            return target[:7] if self.block_gripper else target
        # joint_delta / ee_delta: step towards the planned target; the plan advances once the target
        # is within one action's reach (the arm sets the pace), or after a few steps of waiting
        o = obs["observation"]
        if self.pending is None:
            self.pending, self.waited = self._next_target(obs), 0
            if self.control_mode == "ee_delta":
                self.pending_tcp = self._tcp_of(self.pending)
        if self.control_mode == "ee_delta":
            delta = (self.pending_tcp - o[L.TCP]) / self.max_ee_delta
        else:
            delta = (self.pending[:7] - o[L.JOINTS]) / self.max_joint_delta
        width = self.pending[7]
        if np.max(np.abs(delta)) <= 1.0 or self.waited >= self.config.max_wait_steps:
            self.pending = None
        else:
            self.waited += 1
        action = np.clip(delta, -1.0, 1.0)
        if not self.block_gripper:
            action = np.append(action, 2.0 * width / robot.GRIPPER_WIDTH_MAX - 1.0)
        return action.astype(np.float32)

    # --- ee_delta pick-and-place: a feedback law on the planned paths -----------------------
    def _track(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The ee_delta action for picking and placing: a function of the observation and the plan
        alone (no step counters), so a learner can imitate it and DAgger's labels agree with it.
        The phase is read from the state: not holding and away from the grasp: follow the reach
        path; at the grasp: close the fingers step by step; holding (fingers stopped on the object):
        follow the carry path, then release at its end (goals on the table). It replans when the
        object, not in hand, is off where the plan expects it (a missed grasp, a drop, a push)."""
        o, c = obs["observation"], self.config
        tcp, width, obj = o[L.TCP], o[L.FINGER_WIDTH], o[L.OBJECT]
        holding = c.min_grasp_width < width <= self._grip_extent(o) + 0.003 \
            and np.linalg.norm(obj - tcp) < c.slip_distance
        if not holding and np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]) <= c.replan_distance:
            return self._ee_action(tcp, tcp, robot.GRIPPER_WIDTH_MAX)  # at the goal, released: stay
        off_plan = self.paths is not None and not holding and self._object_off_plan(o)
        moving = np.linalg.norm(o[L.OBJECT_VELOCITY]) > 0.05 or np.linalg.norm(o[L.OBJECT_ANGULAR_VELOCITY]) > 0.5
        if off_plan and moving:
            # back off upwards, fingers open, until a knocked object rests: a plan from the fingers
            # around a tumbling object starts in collision (the object's velocity is observed, so
            # this stays a function of the state)
            up = tcp + [0.0, 0.0, c.ee_aim_distance] if tcp[2] < obj[2] + 0.1 else tcp
            return self._ee_action(tcp, up, robot.GRIPPER_WIDTH_MAX)
        if not self.done and (self.paths is None or off_plan):
            if self.paths is not None:
                self.diag.replans += 1
                self.diag.expert_replans += 1
                if self.diag.replans > c.max_replans + c.max_tracking_replans:
                    self.diag.failure, self.done = "the object left the plan too often", True
            if not self.done:
                self.paths = None
                self.plan(obs)
        if self.paths is None:  # planning failed: hold still, fingers open
            return self._ee_action(tcp, tcp, robot.GRIPPER_WIDTH_MAX)
        reach, carry, release = self.paths
        step = robot.GRIPPER_WIDTH_MAX / c.close_steps  # the closing ramp, as a function of the width
        if holding:
            if np.linalg.norm(carry[-1] - tcp) <= c.arrive_tolerance:
                self.diag.phase = "placed"
                return self._ee_action(tcp, carry[-1], robot.GRIPPER_WIDTH_MAX if release else 0.0)
            return self._ee_action(tcp, self._ahead(carry, tcp), 0.0)
        if np.linalg.norm(obj - self.planned_object) <= c.replan_distance and \
                np.linalg.norm(reach[-1] - tcp) <= c.arrive_tolerance and width > c.min_grasp_width:
            return self._ee_action(tcp, reach[-1], max(width - step, 0.0))
        return self._ee_action(tcp, self._ahead(reach, tcp), robot.GRIPPER_WIDTH_MAX)

    # --- ee_delta push: a feedback law on the line from the goal through the object -------------
    def _push_track(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The ee_delta push action, a function of the observation alone (no plan, no counters),
        continuous except at the edge of the pushing region. Behind the object on the line from
        the goal through its centre and low: push, aiming ``push_step`` past the contact point
        (slower near the goal). Elsewhere: a funnel onto the spot behind the object: the height
        allowed falls with the distance to the spot (the travel height above the object, the
        pushing height at the spot), and the TCP moves across only once it is up at that height
        (so it lifts before going around the object). The line follows the object at every step,
        so a turned or deflected object is pushed from its new side."""
        o, c = obs["observation"], self.config
        tcp, obj = o[L.TCP], o[L.OBJECT]
        self.diag.phase = "executing"
        to_goal = np.append((obs["desired_goal"] - obj)[:2], 0.0)
        dist = float(np.linalg.norm(to_goal))
        if dist <= c.push_retry_distance:
            self.diag.phase = "done"
            return self._ee_action(tcp, tcp, 0.0)
        d = to_goal / dist
        lead, height, behind = self._push_start(o, d)
        travel = obj[2] + self._half_extent(o, np.array([0.0, 0.0, 1.0])) + c.lift  # clear of the object's top
        rel = tcp - obj
        along, lateral = rel @ d, rel[0] * -d[1] + rel[1] * d[0]
        if abs(lateral) <= c.push_lateral_tolerance and -(lead + 0.04) <= along <= -(lead - 0.015) \
                and tcp[2] <= height + 0.01:
            # lead the contact point along the line; steer onto it by at most 3 mm a step (the
            # line turns quickly near the goal, and a fast sideways sweep knocks the object away)
            advance = min(-lead + min(c.push_step, 0.25 * dist) - along, c.push_step)  # no faster on contact
            side = np.clip(-lateral, -0.003, 0.003)
            aim = tcp + advance * d + side * np.array([-d[1], d[0], 0.0])
            aim[2] = height
        else:
            allowed = min(travel, height + 3.0 * max(0.0, np.linalg.norm((tcp - behind)[:2]) - 0.01))
            across = np.clip((tcp[2] - allowed + 0.02) / 0.02, 0.0, 1.0)  # 0 well below it: rise first
            aim = np.array([*(tcp[:2] + across * (behind[:2] - tcp[:2])), allowed])
        step = aim - tcp  # at most 3 cm a step: the IK keeps up
        aim = tcp + step * min(1.0, 0.03 / max(np.linalg.norm(step), 1e-9))
        return self._ee_action(tcp, aim, 0.0)

    def _push_start(self, o: np.ndarray, d: np.ndarray) -> tuple[float, float, np.ndarray]:
        """For a push along the horizontal unit vector d: the lead [m] from the object's centre to
        the TCP at contact (the finger face is 1 cm ahead of the TCP), the pushing height (the
        fingertips clear the table) and the TCP's start 2 cm behind the contact."""
        obj = o[L.OBJECT]
        lead = self._half_extent(o, d) + 0.01
        height = max(obj[2], 0.672)
        return lead, height, np.array([*(obj - d * (lead + 0.02))[:2], height])

    def _ahead(self, path: np.ndarray, tcp: np.ndarray) -> np.ndarray:
        """The aim on ``path``: the first point after the one nearest the TCP that is at least
        ``ee_aim_distance`` from it (else the path's end)."""
        d = np.linalg.norm(path - tcp, axis=1)
        nearest = int(np.argmin(d))
        far = np.nonzero(d[nearest:] >= self.config.ee_aim_distance)[0]
        return path[nearest + far[0]] if len(far) else path[-1]

    def _ee_action(self, tcp: np.ndarray, aim: np.ndarray, width: float) -> np.ndarray:
        action = np.clip((aim - tcp) / self.max_ee_delta, -1.0, 1.0)
        return np.append(action, 2.0 * width / robot.GRIPPER_WIDTH_MAX - 1.0).astype(np.float32)

    def _grip_extent(self, o: np.ndarray) -> float:
        """[m] the object's extent along world x, the axis the fingers close along in ee_delta."""
        return 2.0 * self._half_extent(o, np.array([1.0, 0.0, 0.0]))

    def _half_extent(self, o: np.ndarray, d: np.ndarray) -> float:
        """[m] how far the object reaches from its centre along the unit vector d (its support)."""
        R, e = quat_to_mat(o[L.OBJECT_QUAT]), o[L.OBJECT_EXTENTS]
        if self.shape == "box":
            return float(0.5 * np.abs(R.T @ d) @ e)
        c, r = abs(float(R[:, 2] @ d)), 0.5 * e[0]  # round objects: the axis is the local z
        if self.shape == "cylinder":
            return r * np.sqrt(max(0.0, 1.0 - c * c)) + c * 0.5 * e[2]
        return r + c * (0.5 * e[2] - r)  # capsule: e[2] is its full length, caps included

    def _object_off_plan(self, o: np.ndarray) -> bool:
        return self.planned_object is None or \
            bool(np.linalg.norm(o[L.OBJECT] - self.planned_object) > self.config.replan_distance)

    def _tcp_of(self, target: np.ndarray) -> np.ndarray:
        """The TCP position [m] of a planned joint target."""
        self._fk.set_joint_state(target[:7])
        return self._fk.get_frame(GRIPPER).get_position().copy()

    def left_plan(self, obs: dict[str, np.ndarray]) -> bool:
        """Whether the state has left the plan: the TCP farther than ``replan_distance`` from the
        target being tracked, or the object (not yet grasped) moved by more than that since planning."""
        o, d = obs["observation"], self.config.replan_distance
        if self.last is not None and self.diag.phase == "executing":
            if self.control_mode == "ee_delta" and self.pending_tcp is not None:
                if np.linalg.norm(self.pending_tcp - o[L.TCP]) > d + self.max_ee_delta:
                    return True
            elif np.linalg.norm(self.last[:7] - o[L.JOINTS]) > 10 * d:  # [rad]: about d at the TCP per 0.1 m of arm
                return True
        if self.planned_object is not None and self.carry_left is None and self.grasp_check_at is not None:
            return bool(np.linalg.norm(o[L.OBJECT] - self.planned_object) > d)
        return False

    def expert_action(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The expert's action at an arbitrary observation (DAgger's labels): it follows its plan
        while the state stays on it and replans from ``obs`` when the state has left it (a held
        object is put down and grasped again; ee_delta pick-and-place replans by itself)."""
        if not (self.tracking or self.push_tracking) and self.left_plan(obs):
            replans, expert = self.diag.replans, self.diag.expert_replans
            self.reset()
            self.diag.replans, self.diag.expert_replans = replans, expert + 1
        return self(obs)

    def _replan(self, o: np.ndarray, failure: str) -> np.ndarray:
        """Drop the plan after a failed grasp or a slip: plan again from here (open fingers, arm
        held) while replans remain, else stop with ``failure``."""
        self.queue, self.carry_left = [], None
        self.diag.replans += 1
        if self.diag.replans > self.config.max_replans:
            self.diag.failure = failure
            self.done = True
        else:
            self.diag.phase = "replan"
        self.last = np.append(o[L.JOINTS], robot.GRIPPER_WIDTH_MAX)
        return self.last

    def _next_target(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The next joint_pos action of the plan (replanning where needed)."""
        o = obs["observation"]
        if not self.queue and not self.done:
            off = np.linalg.norm(o[L.OBJECT_XY] - obs["desired_goal"][:2]) if self.push else 0.0
            if self.diag.phase == "executing" and self.push and off > self.config.push_retry_distance \
                    and self.diag.replans < self.config.max_replans:
                self.diag.replans += 1  # closed loop: push again from where the object ended up
                self.plan(obs)
            elif self.diag.phase == "executing":  # the plan ran out: hold the last target
                self.done = True
                self.diag.phase = "done"
            else:
                self.plan(obs)
        if self.grasp_check_at is not None and self.grasp_check_at == 0:
            self.grasp_check_at = None
            if o[L.FINGER_WIDTH] < self.config.min_grasp_width:  # fingers closed on (almost) nothing: the grasp failed
                return self._replan(o, "grasp failed after replanning")
            self.carry_left = self.carry_steps
        if self.carry_left:  # carrying: the object must stay between the fingers
            if o[L.FINGER_WIDTH] < self.config.min_grasp_width or np.linalg.norm(o[L.TCP] - o[L.OBJECT]) > self.config.slip_distance:
                return self._replan(o, "object slipped out of the grasp after replanning")
        if self.queue:
            if self.grasp_check_at is not None:
                self.grasp_check_at -= 1
            if self.carry_left:
                self.carry_left -= 1
            self.last = self.queue.pop(0)
            return self.last
        return self.last if self.last is not None else np.append(o[L.JOINTS], robot.GRIPPER_WIDTH_MAX)
