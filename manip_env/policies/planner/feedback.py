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


def ee_action(tcp: np.ndarray, aim: np.ndarray, width: float, max_ee_delta: float,
              turn: float | None = None) -> np.ndarray:
    """The normalized ee_delta action moving the TCP towards ``aim`` [m], the fingers to ``width``
    [m]; with ``turn`` (ee_delta_yaw) the normalized turn of the hand before the width."""
    action = np.clip((aim - tcp) / max_ee_delta, -1.0, 1.0)
    if turn is not None:
        action = np.append(action, turn)
    return np.append(action, 2.0 * width / robot.GRIPPER_WIDTH_MAX - 1.0).astype(np.float32)


def hand_yaw(o: np.ndarray) -> float:
    """[rad] the hand's yaw in an observation: its x axis (the fingers' closing axis) about the vertical."""
    w, x, y, z = o[L.TCP_QUAT]
    return float(np.arctan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z)))


def turn(yaw: float, o: np.ndarray, max_yaw_delta: float) -> float:
    """The normalized ee_delta_yaw turn from the observed hand towards ``yaw`` [rad], the short way."""
    diff = (yaw - hand_yaw(o) + np.pi) % (2.0 * np.pi) - np.pi
    return float(np.clip(diff / max_yaw_delta, -1.0, 1.0))


def ahead_index(path: np.ndarray, tcp: np.ndarray, distance: float) -> int:
    """The index of the aim on ``path``: the first point after the one nearest the TCP that is at
    least ``distance`` [m] from it (else the path's end)."""
    d = np.linalg.norm(path - tcp, axis=1)
    nearest = int(np.argmin(d))
    far = np.nonzero(d[nearest:] >= distance)[0]
    return nearest + int(far[0]) if len(far) else len(path) - 1


def ahead(path: np.ndarray, tcp: np.ndarray, distance: float) -> np.ndarray:
    """The aim on ``path`` (``ahead_index``)."""
    return path[ahead_index(path, tcp, distance)]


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

    def __init__(self, config: PlannerPolicyConfig, obj: ObjectSlices, shape: str, max_ee_delta: float,
                 max_yaw_delta: float | None = None) -> None:
        self.config, self.obj, self.shape, self.max_ee_delta = config, obj, shape, max_ee_delta
        self.max_yaw_delta = max_yaw_delta  # ee_delta_yaw: the hand turned back to ee_delta's yaw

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
            return ee_action(tcp, tcp, 0.0, self.max_ee_delta, self._turn(o))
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
        return ee_action(tcp, aim, 0.0, self.max_ee_delta, self._turn(o))

    def _turn(self, o: np.ndarray) -> float | None:
        return None if self.max_yaw_delta is None else turn(0.0, o, self.max_yaw_delta)


class PathTracking:
    """The ee_delta action for picking and placing: a function of the observation and the plan
    alone (no step counters), so a learner can imitate it and DAgger's labels agree with it.
    The phase is read from the state: not holding and away from the grasp: follow the reach
    path; at the grasp: close the fingers step by step; holding (fingers stopped on the object):
    follow the carry path, then release at its end (goals on the table). It replans (``plan``)
    when the object, not in hand, is off where the plan expects it (a missed grasp, a drop, a push).

    State: ``paths``, the reach and carry TCP paths [N x 3] and whether to release at the end, set
    by the strategy's plan; the policy's ``planned_object`` is where the object was at planning.
    With ``max_yaw_delta`` (ee_delta_yaw) ``yaws`` holds the hand's yaw [rad] at each point of both
    paths, and the action turns the hand towards the yaw of the point it aims at."""

    def __init__(self, config: PlannerPolicyConfig, obj: ObjectSlices, shape: str, max_ee_delta: float,
                 plan: Callable[[dict], None], max_yaw_delta: float | None = None) -> None:
        self.config, self.obj, self.shape, self.max_ee_delta, self.plan = config, obj, shape, max_ee_delta, plan
        self.max_yaw_delta = max_yaw_delta
        self.reset()

    def reset(self) -> None:
        self.paths: tuple[np.ndarray, np.ndarray, bool] | None = None
        self.yaws: tuple[np.ndarray, np.ndarray] | None = None

    def grip_extent(self, o: np.ndarray) -> float:
        """[m] the object's extent along the fingers' closing axis (world x in ee_delta, the hand's x
        in ee_delta_yaw)."""
        yaw = hand_yaw(o) if self.max_yaw_delta is not None else 0.0
        return 2.0 * half_extent(o, self.obj, self.shape, np.array([np.cos(yaw), np.sin(yaw), 0.0]))

    def _act(self, o: np.ndarray, aim: np.ndarray, width: float, phase: int | None = None,
             index: int = -1) -> np.ndarray:
        """ee_action towards ``aim``; in ee_delta_yaw turning towards the yaw at ``index`` of path
        ``phase`` (0 reach, 1 carry; None: keep the yaw)."""
        if self.max_yaw_delta is None:
            return ee_action(o[L.TCP], aim, width, self.max_ee_delta)
        t = 0.0 if phase is None or self.yaws is None else turn(self.yaws[phase][index], o, self.max_yaw_delta)
        return ee_action(o[L.TCP], aim, width, self.max_ee_delta, t)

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
        o, c, diag = obs["observation"], self.config, policy.diag
        tcp, width, obj = o[L.TCP], o[L.FINGER_WIDTH], o[self.obj.pos]
        goal = obs["desired_goal"] if goal is None else goal
        holding = self.holding(o)
        if not holding and np.linalg.norm(obj - goal) <= c.replan_distance:
            return self._act(o, tcp, robot.GRIPPER_WIDTH_MAX)  # at the goal, released: stay
        off_plan = self.paths is not None and not holding and self.off_plan(o, policy.planned_object)
        moving = np.linalg.norm(o[self.obj.velocity]) > 0.05 or np.linalg.norm(o[self.obj.angular_velocity]) > 0.5
        if off_plan and moving:
            # back off upwards, fingers open, until a knocked object rests: a plan from the fingers
            # around a tumbling object starts in collision (the object's velocity is observed, so
            # this stays a function of the state)
            up = tcp + [0.0, 0.0, c.ee_aim_distance] if tcp[2] < obj[2] + 0.1 else tcp
            return self._act(o, up, robot.GRIPPER_WIDTH_MAX)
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
            return self._act(o, tcp, robot.GRIPPER_WIDTH_MAX)
        reach, carry, release = self.paths
        step = robot.GRIPPER_WIDTH_MAX / c.close_steps  # the closing ramp, as a function of the width
        if holding:
            if np.linalg.norm(carry[-1] - tcp) <= c.arrive_tolerance:
                diag.phase = "placed"
                return self._act(o, carry[-1], robot.GRIPPER_WIDTH_MAX if release else 0.0, 1)
            k = ahead_index(carry, tcp, c.ee_aim_distance)
            return self._act(o, carry[k], 0.0, 1, k)
        if np.linalg.norm(obj - policy.planned_object) <= c.replan_distance and \
                np.linalg.norm(reach[-1] - tcp) <= c.arrive_tolerance and width > c.min_grasp_width:
            return self._act(o, reach[-1], max(width - step, 0.0), 0)
        k = ahead_index(reach, tcp, c.ee_aim_distance)
        return self._act(o, reach[k], robot.GRIPPER_WIDTH_MAX, 0, k)
