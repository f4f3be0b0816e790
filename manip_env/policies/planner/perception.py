"""Perception: the planner's model of the world (a planning Config built once from the env's scene)
synced from an observation, with optional seeded pose noise and bias modelling a camera's errors."""

from __future__ import annotations

import numpy as np

from manip_env import observation as L
from manip_env.policies.planner.config import PlannerPolicyConfig
from planners import Config

FINGER_JOINT = "l_panda_finger_joint1"


class Perception:
    """What the policy knows of the world: the robot's joints and the task's objects and obstacles
    (by their names in the scene and their blocks of the observation, ``env.layout``)."""

    def __init__(self, env, config: PlannerPolicyConfig, rng: np.random.Generator) -> None:
        u = env.unwrapped
        self.config, self.rng = config, rng
        self.layout = u.layout
        self.C0 = Config()  # built once from the env's scene (compiled afresh: the env's own model
        self.C0.add_mjcf(u.scene_xml)  # moves goal and obstacles at each reset)
        self.joint_limits = self.C0.get_joint_limits()

    def sense(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The observation as perception reports it: with the configured pose noise on each object
        (x, y and yaw: objects rest on the table, whose height perception knows) and each obstacle's
        x, y; unchanged without noise."""
        c = self.config
        if not self.layout.objects or (c.pose_noise_position <= 0 and c.pose_noise_rotation <= 0
                                       and not any(c.pose_bias)):
            return obs
        from scipy.spatial.transform import Rotation

        o = obs["observation"].copy()
        for sl in self.layout.objects.values():
            o[sl.xy] += self.rng.normal(0.0, c.pose_noise_position, 2) + c.pose_bias
            R = Rotation.from_rotvec([0.0, 0.0, self.rng.normal(0.0, c.pose_noise_rotation)]) \
                * Rotation.from_quat(o[sl.quat], scalar_first=True)
            o[sl.quat] = R.as_quat(scalar_first=True)
        for sl in self.layout.obstacles.values():
            o[sl.xy] += self.rng.normal(0.0, c.pose_noise_position, 2) + c.pose_bias
        return {**obs, "observation": o}

    def joints(self, o: np.ndarray) -> np.ndarray:
        """The arm joints of an observation vector, within their limits: the simulated joints may pass
        them by a few mrad under load, which the planning model (and the RRT's start check) rejects."""
        return np.clip(o[L.JOINTS], *self.joint_limits)

    def perceive(self, obs: dict[str, np.ndarray]) -> Config:
        """The planning Config synced from an observation (robot joints, finger width, object and
        obstacle poses)."""
        o = obs["observation"]
        C = self.C0.copy()
        C.set_joint_state(self.joints(o))
        C.get_frame(FINGER_JOINT).set_joint_state([o[L.FINGER_WIDTH] / 2])
        for name, sl in self.layout.objects.items():
            C.get_frame(name).set_position(o[sl.pos]).set_quaternion(o[sl.quat])
        for name, sl in self.layout.obstacles.items():
            C.get_frame(name).set_position(o[sl.pos])
        return C
