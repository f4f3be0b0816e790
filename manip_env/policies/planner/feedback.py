"""The ee_delta feedback laws: actions that are functions of the observation (and, for pick and
place, of the planned TCP paths), so that a learner can imitate them and they label any state.

- :class:`PathTracking`: pick and place; follows the planned reach and carry paths from wherever
  the TCP is, the phase read from the fingers and the object.
- :class:`PushLaw`: pushes on the line from the goal through the object, no plan at all.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from manip_env import observation as L
from manip_env import robot
from manip_env.observation import ObjectSlices
from manip_env.policies.planner.config import EpisodeDiagnostics, PlannerPolicyConfig
from planners.geom.rotations import quat_to_mat

UP = np.array([0.0, 0.0, 1.0])


def ee_action(tcp: np.ndarray, aim: np.ndarray, width: float, max_ee_delta: float) -> np.ndarray:
    """The normalized ee_delta action moving the TCP towards ``aim`` [m], the fingers to ``width`` [m]."""
    action = np.clip((aim - tcp) / max_ee_delta, -1.0, 1.0)
    return np.append(action, 2.0 * width / robot.GRIPPER_WIDTH_MAX - 1.0).astype(np.float32)


def ahead(path: np.ndarray, tcp: np.ndarray, distance: float) -> np.ndarray:
    """The aim on ``path``: the first point after the one nearest the TCP that is at least
    ``distance`` [m] from it (else the path's end)."""
    d = np.linalg.norm(path - tcp, axis=1)
    nearest = int(np.argmin(d))
    far = np.nonzero(d[nearest:] >= distance)[0]
    return path[nearest + far[0]] if len(far) else path[-1]


def half_extent(o: np.ndarray, obj: ObjectSlices, shape: str, d: np.ndarray) -> float:
    """[m] how far an object reaches from its centre along the unit vector d (its support)."""
    R, e = quat_to_mat(o[obj.quat]), o[obj.extents]
    if shape == "box":
        return float(0.5 * np.abs(R.T @ d) @ e)
    c, r = abs(float(R[:, 2] @ d)), 0.5 * e[0]  # round objects: the axis is the local z
    if shape == "cylinder":
        return r * np.sqrt(max(0.0, 1.0 - c * c)) + c * 0.5 * e[2]
    return r + c * (0.5 * e[2] - r)  # capsule: e[2] is its full length, caps included


def push_start(o: np.ndarray, obj: ObjectSlices, shape: str, d: np.ndarray) -> tuple[float, float, np.ndarray]:
    """For a push along the horizontal unit vector d: the lead [m] from the object's centre to
    the TCP at contact (the finger face is 1 cm ahead of the TCP), the pushing height (the
    fingertips clear the table) and the TCP's start 2 cm behind the contact."""
    p = o[obj.pos]
    lead = half_extent(o, obj, shape, d) + 0.01
    height = max(p[2], 0.672)
    return lead, height, np.array([*(p - d * (lead + 0.02))[:2], height])


class PushLaw:
    """The ee_delta push action, a function of the observation alone (no plan, no counters),
    continuous except at the edge of the pushing region. Behind the object on the line from
    the goal through its centre and low: push, aiming ``push_step`` past the contact point
    (slower near the goal). Elsewhere: a funnel onto the spot behind the object: the height
    allowed falls with the distance to the spot (the travel height above the object, the
    pushing height at the spot), and the TCP moves across only once it is up at that height
    (so it lifts before going around the object). The line follows the object at every step,
    so a turned or deflected object is pushed from its new side."""

    def __init__(self, config: PlannerPolicyConfig, obj: ObjectSlices, shape: str, max_ee_delta: float) -> None:
        self.config, self.obj, self.shape, self.max_ee_delta = config, obj, shape, max_ee_delta

    def __call__(self, obs: dict[str, np.ndarray], diag: EpisodeDiagnostics, goal: np.ndarray | None = None
                 ) -> np.ndarray:
        """The action at ``obs``, pushing the object to ``goal`` (by default the desired goal)."""
        o, c = obs["observation"], self.config
        tcp, obj = o[L.TCP], o[self.obj.pos]
        diag.phase = "executing"
        goal = obs["desired_goal"] if goal is None else goal
        to_goal = np.append((goal - obj)[:2], 0.0)
        dist = float(np.linalg.norm(to_goal))
        if dist <= c.push_retry_distance:
            diag.phase = "done"
            return ee_action(tcp, tcp, 0.0, self.max_ee_delta)
        d = to_goal / dist
        lead, height, behind = push_start(o, self.obj, self.shape, d)
        travel = obj[2] + half_extent(o, self.obj, self.shape, UP) + c.lift  # clear of the object's top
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
        return ee_action(tcp, aim, 0.0, self.max_ee_delta)


class PathTracking:
    """The ee_delta action for picking and placing: a function of the observation and the plan
    alone (no step counters), so a learner can imitate it and DAgger's labels agree with it.
    The phase is read from the state: not holding and away from the grasp: follow the reach
    path; at the grasp: close the fingers step by step; holding (fingers stopped on the object):
    follow the carry path, then release at its end (goals on the table). It replans (``plan``)
    when the object, not in hand, is off where the plan expects it (a missed grasp, a drop, a push).

    State: ``paths``, the reach and carry TCP paths [N x 3] and whether to release at the end, set
    by the strategy's plan; the policy's ``planned_object`` is where the object was at planning."""

    def __init__(self, config: PlannerPolicyConfig, obj: ObjectSlices, shape: str, max_ee_delta: float,
                 plan: Callable[[dict], None]) -> None:
        self.config, self.obj, self.shape, self.max_ee_delta, self.plan = config, obj, shape, max_ee_delta, plan
        self.reset()

    def reset(self) -> None:
        self.paths: tuple[np.ndarray, np.ndarray, bool] | None = None

    def grip_extent(self, o: np.ndarray) -> float:
        """[m] the object's extent along world x, the axis the fingers close along in ee_delta."""
        return 2.0 * half_extent(o, self.obj, self.shape, np.array([1.0, 0.0, 0.0]))

    def holding(self, o: np.ndarray) -> bool:
        """Fingers stopped on the object (closed past empty, no wider than it) with it at the TCP."""
        c, width = self.config, o[L.FINGER_WIDTH]
        return bool(c.min_grasp_width < width <= self.grip_extent(o) + 0.003
                    and np.linalg.norm(o[self.obj.pos] - o[L.TCP]) < c.slip_distance)

    def off_plan(self, o: np.ndarray, planned: np.ndarray | None) -> bool:
        """Whether the object is farther than ``replan_distance`` from where it was at planning."""
        return planned is None or bool(np.linalg.norm(o[self.obj.pos] - planned) > self.config.replan_distance)

    def __call__(self, obs: dict[str, np.ndarray], policy, goal: np.ndarray | None = None) -> np.ndarray:
        """The action at ``obs``; ``policy`` holds the episode's diagnostics and ``done``; ``goal``
        [m] is where the object goes (by default the desired goal)."""
        o, c, diag, m = obs["observation"], self.config, policy.diag, self.max_ee_delta
        tcp, width, obj = o[L.TCP], o[L.FINGER_WIDTH], o[self.obj.pos]
        goal = obs["desired_goal"] if goal is None else goal
        holding = self.holding(o)
        if not holding and np.linalg.norm(obj - goal) <= c.replan_distance:
            return ee_action(tcp, tcp, robot.GRIPPER_WIDTH_MAX, m)  # at the goal, released: stay
        off_plan = self.paths is not None and not holding and self.off_plan(o, policy.planned_object)
        moving = np.linalg.norm(o[self.obj.velocity]) > 0.05 or np.linalg.norm(o[self.obj.angular_velocity]) > 0.5
        if off_plan and moving:
            # back off upwards, fingers open, until a knocked object rests: a plan from the fingers
            # around a tumbling object starts in collision (the object's velocity is observed, so
            # this stays a function of the state)
            up = tcp + [0.0, 0.0, c.ee_aim_distance] if tcp[2] < obj[2] + 0.1 else tcp
            return ee_action(tcp, up, robot.GRIPPER_WIDTH_MAX, m)
        if not policy.done and (self.paths is None or off_plan):
            if self.paths is not None:
                diag.replans += 1
                diag.expert_replans += 1
                if diag.replans > c.max_replans + c.max_tracking_replans:
                    diag.failure, policy.done = "the object left the plan too often", True
            if not policy.done:
                self.paths = None
                self.plan(obs)
        if self.paths is None:  # planning failed: hold still, fingers open
            return ee_action(tcp, tcp, robot.GRIPPER_WIDTH_MAX, m)
        reach, carry, release = self.paths
        step = robot.GRIPPER_WIDTH_MAX / c.close_steps  # the closing ramp, as a function of the width
        if holding:
            if np.linalg.norm(carry[-1] - tcp) <= c.arrive_tolerance:
                diag.phase = "placed"
                return ee_action(tcp, carry[-1], robot.GRIPPER_WIDTH_MAX if release else 0.0, m)
            return ee_action(tcp, ahead(carry, tcp, c.ee_aim_distance), 0.0, m)
        if np.linalg.norm(obj - policy.planned_object) <= c.replan_distance and \
                np.linalg.norm(reach[-1] - tcp) <= c.arrive_tolerance and width > c.min_grasp_width:
            return ee_action(tcp, reach[-1], max(width - step, 0.0), m)
        return ee_action(tcp, ahead(reach, tcp, c.ee_aim_distance), robot.GRIPPER_WIDTH_MAX, m)
