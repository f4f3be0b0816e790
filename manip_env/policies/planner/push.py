"""Push: closed fingers, tilted back, behind the object (a KOMO motion, the RRT as fallback), then a
straight Cartesian push through mink IK, repeated from where the object ended up while it is not at
the goal; in ee_delta the feedback law :class:`~.feedback.PushLaw` instead."""

from __future__ import annotations

import time

import numpy as np

from manip_env import observation as L
from manip_env.policies.planner.feedback import PushLaw, push_start
from manip_env.policies.planner.perception import FINGER_JOINT
from manip_env.policies.planner.strategy import GRIPPER, Strategy, point_to_point, register_strategy, timed
from planners import Config


def push_orientation(d: np.ndarray, tilt: float, flip: bool = False) -> np.ndarray:
    """TCP rotation for pushing along the horizontal unit vector d with closed fingers: the closing
    axis (and the palm's long axis) across the push, the fingers down, tilted by ``tilt`` [rad] so
    that the fingertips lead and the palm stays behind and above the object. ``flip`` turns the
    hand half a turn about the vertical (the same contact, the wrist at the other end of its range)."""
    x = np.array([-d[1], d[0], 0.0]) * (-1.0 if flip else 1.0)
    z = np.cos(tilt) * np.array([0.0, 0.0, 1.0]) - np.sin(tilt) * d  # from the fingertips back into the hand
    return np.column_stack([x, np.cross(z, x), z])


@register_strategy
class Push(Strategy):
    """Plans a push to the goal from behind the object; when a push leaves the object farther than
    ``push_retry_distance`` from the goal it pushes again (up to ``max_replans``)."""

    tasks = ("push",)

    def __init__(self, policy) -> None:
        super().__init__(policy)
        u = policy.env.unwrapped
        spec = u.scene_spec.objects[0]
        self.obj, self.shape = u.layout.objects[spec.name], spec.shape
        self.law = PushLaw(policy.config, self.obj, self.shape, policy.max_ee_delta,
                           policy.max_yaw_delta if policy.yaw_control else None) if policy.cartesian else None

    @property
    def feedback(self) -> bool:
        return self.law is not None

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.law(self.policy.perception.sense(obs), self.policy.diag)

    def plan_again(self, obs: dict[str, np.ndarray]) -> bool:
        p = self.policy
        off = np.linalg.norm(obs["observation"][self.obj.xy] - obs["desired_goal"][:2])
        again = bool(off > p.config.push_retry_distance and p.diag.replans < p.config.max_replans)
        p.diag.replans += again  # every push after the first counts as a replan
        return again

    def plan(self, obs: dict[str, np.ndarray]) -> None:
        """Closed fingers behind the object, then a straight Cartesian push through IK (mink) along
        the line to the goal; the move to the pre-push pose is a KOMO motion with an approach."""
        from planners.motion.ik import solve_ik

        p, c = self.policy, self.policy.config
        o = obs["observation"]
        p.planned_object = o[self.obj.pos].copy()
        t = time.perf_counter()
        C = p.perception.perceive(obs)
        C.get_frame(FINGER_JOINT).set_joint_state([0.0])
        obj, goal = o[self.obj.pos].copy(), np.asarray(obs["desired_goal"], dtype=float)
        d = (goal - obj)[:2]
        d = np.append(d / max(np.linalg.norm(d), 1e-9), 0.0)
        lead, height, behind = push_start(o, self.obj, self.shape, d)
        end = np.array([*(goal - d * (lead - c.push_overshoot))[:2], height])
        line = None
        tilts = ((c.push_tilt, False), (c.push_tilt, True), (0.0, False), (0.0, True))
        for tilt, flip in tilts:
            R = np.eye(3) if p.cartesian else push_orientation(d, tilt, flip)  # held by the IK
            line = self.push_line(C, o[L.JOINTS], behind, end, R)
            if line is not None:  # else the hand turned, then upright fingers, where the wrist cannot
                break
        p.diag.planning_time["waypoints"] = time.perf_counter() - t
        if line is None:
            p.diag.failure = "no IK solution for the push line"
            p.done = True
            return
        q_above, line = line[0], line[1:]
        q_behind = line[0]
        t = time.perf_counter()
        q_now = p.perception.joints(o)
        lift_path = np.zeros((0, 7))
        if p.diag.replans:  # after a push the fingers touch the object: lift off it first
            tcp = C.get_frame(GRIPPER)
            q_now, _ = solve_ik(C, GRIPPER, tcp.get_position() + [0, 0, 0.08], tcp.get_rotation_matrix(),
                                q_init=q_now, posture=q_now)
            lift_path = q_now[None]
            C.set_joint_state(q_now)
        path = point_to_point(p, C, q_now, q_above, "the pre-push pose")
        if path is None:
            return
        to_above = np.vstack([lift_path, path])
        p.diag.planning_time["motions"] = time.perf_counter() - t
        parts = [timed(p, C, np.vstack([o[L.JOINTS], to_above]), c.speed),
                 timed(p, C, np.stack([q_above, q_behind]), c.speed),
                 timed(p, C, np.array(line), c.push_speed)]
        p.queue = [np.append(q, 0.0) for part in parts for q in part]
        p.queue += [np.append(parts[-1][-1], 0.0)] * c.settle_steps
        p.diag.phase = "executing"

    def push_line(self, C: Config, q0: np.ndarray, behind: np.ndarray, end: np.ndarray,
                  R: np.ndarray) -> list[np.ndarray] | None:
        """Joint states above the pre-push point, at it, and along the straight push (IK, each
        from the previous one); None where any point has no IK solution."""
        from planners.motion.ik import solve_ik

        lift = self.policy.config.lift
        q_behind, ok = solve_ik(C, GRIPPER, behind, R, q_init=q0)
        q_above, ok_above = solve_ik(C, GRIPPER, behind + [0, 0, lift], R, q_init=q_behind, posture=q_behind)
        line = [q_behind]
        for p in np.linspace(behind, end, 12)[1:]:
            q, ok_p = solve_ik(C, GRIPPER, p, R, q_init=line[-1], posture=line[-1])
            ok &= ok_p
            line.append(q)
        return [q_above] + line if ok and ok_above else None
