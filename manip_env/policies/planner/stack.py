"""Stack: one pick-and-place phase per box, bottom box first; each box above the first is placed
on the box below it as that box lies (``place_box`` on the box: resting on its top face, inside
it), so the tower follows where the lower boxes really ended up.

Which box is next is read from the state: the box in hand, else the first box (bottom up) not at
its place. So the ee_delta law (:class:`~.feedback.PathTracking` of that box) is a function of
the state and the plan, and labels any state; in joint_pos and joint_delta each phase is planned
when the previous one has run out.
"""

from __future__ import annotations

import numpy as np

from manip_env import observation as L
from manip_env import robot
from manip_env.policies.planner.feedback import PathTracking, ee_action
from manip_env.policies.planner.pick_and_place import PickAndPlace
from manip_env.policies.planner.strategy import PALM, register_strategy
from planners import FS, OT, Config, ManipulationModelling


@register_strategy
class Stack(PickAndPlace):
    tasks = ("stack",)
    lowers_onto_goal = True  # a box carried in sideways low over the tower knocks it over

    def __init__(self, policy) -> None:
        super().__init__(policy)
        u = policy.env.unwrapped
        self.specs = u.scene_spec.objects
        self.blocks = [u.layout.objects[o.name] for o in self.specs]
        self.trackers = [PathTracking(policy.config, sl, o.shape, policy.max_ee_delta, policy.plan,
                                      self.tracking.max_yaw_delta)
                         for sl, o in zip(self.blocks, self.specs)] if self.tracking is not None else []
        self.index = 0  # the box being stacked
        self.select(0)

    def reset(self) -> None:
        for tracker in self.trackers:
            tracker.reset()
        self.select(0)
        self.planned_index: int | None = None

    def select(self, i: int) -> None:
        """Make box ``i`` the one the pick-and-place machinery moves (and the policy's grasp checks watch)."""
        self.index = i
        self.obj_name, self.obj, self.shape = self.specs[i].name, self.blocks[i], self.specs[i].shape
        self.policy.carried = self.obj
        if self.trackers:
            self.tracking = self.trackers[i]

    # --- which box, and where ---------------------------------------------------------------
    def place_of(self, o: np.ndarray, desired: np.ndarray, i: int) -> np.ndarray:
        """[m] where box i's centre goes: its goal point for the bottom box; on top of the box below
        as that box lies for the others."""
        if i == 0:
            return np.asarray(desired[:3], dtype=float)
        below = o[self.blocks[i - 1].pos]
        return below + [0.0, 0.0, self.specs[i - 1].half_height() + self.specs[i].half_height()]

    def next_box(self, obs: dict[str, np.ndarray]) -> int | None:
        """The box in hand, else the first box not within ``replan_distance`` of its goal point
        (bottom up); None when every box is at its point."""
        o, desired, tol = obs["observation"], obs["desired_goal"], self.policy.config.replan_distance
        for i, tracker in enumerate(self.trackers):
            if tracker.holding(o):
                return i
        for i, sl in enumerate(self.blocks):
            if np.linalg.norm(o[sl.pos] - desired[3 * i:3 * i + 3]) > tol:
                return i
        return None

    # --- the pick-and-place hooks ----------------------------------------------------------------
    def goal(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.place_of(obs["observation"], obs["desired_goal"], self.index)

    def releases(self, goal: np.ndarray) -> bool:
        return True  # every box rests on the table or on the box below

    def place(self, M: ManipulationModelling, C: Config, goal: np.ndarray) -> None:
        """The bottom box at its goal point; the others on the box below: ``place_box`` on it
        (resting on its top face, upright against it), or in ee_delta(_yaw), whose IK holds the
        hand's (and so the held box's) tilt, at the point above its centre."""
        if self.index == 0:
            return super().place(M, C, goal)
        below = self.specs[self.index - 1]
        if self.policy.cartesian:
            super().place(M, C, goal)
            M.komo.add_objective([1.7, 2.0], FS.distance, [PALM, below.name], OT.ineq, [1e1], [-0.001])
            return
        inside = max(0.0, 0.5 * min(below.size[:2]) - 0.005)  # the centre within 5 mm of the lower box's
        M.place_box(2.0, self.obj_name, below.name, PALM, "z", margin=inside)

    def plan(self, obs: dict[str, np.ndarray]) -> None:
        i = self.next_box(obs)
        if i is None:  # nothing left to stack
            self.policy.diag.phase = "done"
            return
        self.select(i)
        self.planned_index = i
        super().plan(obs)

    def plan_again(self, obs: dict[str, np.ndarray]) -> bool:
        """Plan the next box; the same box again (its phase did not bring it to its place) counts
        as a replan, up to ``max_replans``."""
        p, i = self.policy, self.next_box(obs)
        if i is None:
            return False
        if i == self.planned_index:
            p.diag.replans += 1
            return p.diag.replans <= p.config.max_replans
        return True

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        i = self.next_box(obs)
        if i is None:  # the tower stands: fingers open, hold still
            self.policy.diag.phase = "done"
            tcp = obs["observation"][L.TCP]
            return ee_action(tcp, tcp, robot.GRIPPER_WIDTH_MAX, self.policy.max_ee_delta,
                             0.0 if self.policy.yaw_control else None)
        self.select(i)
        return self.tracking(obs, self.policy, goal=self.goal(obs))
