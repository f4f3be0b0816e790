"""A Cartesian scripted pick-and-place policy for ``ee_delta`` mode (no planner).

A baseline and smoke-test policy: above the object, down, close, lift, over the goal,
to the goal, and open where the goal lies on the table (hold it in the air otherwise). It grasps top-down along world x,
so it works for objects that fit the gripper that way; the planner policy handles the rest.
"""

from __future__ import annotations

import numpy as np

from manip_env import observation as L
from manip_env.errors import ManipEnvError


class ScriptedPickPlace:
    """``action = policy(obs)`` for envs with an object, in ``ee_delta`` mode."""

    def __init__(self, env, hover: float = 0.1, tol: float = 0.008) -> None:
        u = env.unwrapped
        if u.control_mode != "ee_delta" or not u.task.has_object:
            raise ManipEnvError(f"ScriptedPickPlace needs an object task in ee_delta mode; got task "
                                f"{u.task.name!r}, control_mode {u.control_mode!r}")
        self.max_delta = u.controller.max_ee_delta
        self.hover, self.tol = hover, tol
        self.reset()

    def reset(self) -> None:
        self.stage, self.wait, self.lift_target, self.rest_z = 0, 0, None, None

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        o = obs["observation"]
        tcp, obj, goal = o[L.TCP], o[L.OBJECT], obs["desired_goal"]
        up = np.array([0.0, 0.0, self.hover])
        if self.rest_z is None:
            self.rest_z = obj[2]
        # stages: 0 above object, 1 down, 2 close, 3 lift, 4 above goal, 5 to goal, 6 open
        if self.stage == 2 and self.lift_target is None:
            self.lift_target = tcp + up
        targets = [obj + up, obj, tcp, self.lift_target, goal + up, goal, tcp]
        grip = [1.0, 1.0, -1.0, -1.0, -1.0, -1.0, 1.0][self.stage]
        err = targets[self.stage] - tcp
        if self.stage == 2:
            self.wait += 1
            if self.wait >= 8:
                self.stage = 3
        elif self.stage < 6 and np.linalg.norm(err) < self.tol:
            in_air = goal[2] > self.rest_z + 0.01
            self.stage += int(self.stage < 5 or not in_air)  # hold a goal in the air
        return np.append(np.clip(err / self.max_delta, -1.0, 1.0), grip).astype(np.float32)
