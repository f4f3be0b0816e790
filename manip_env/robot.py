"""Franka Panda constants (Franka datasheet; rai's pandaSingle conventions)."""

from __future__ import annotations

import numpy as np

ARM_JOINTS: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS: tuple[str, ...] = ("l_panda_finger_joint1", "l_panda_finger_joint2")
ARM_ACTUATORS: tuple[str, ...] = tuple(f"act_joint{i}" for i in range(1, 8))
GRIPPER_ACTUATOR = "act_gripper"
TCP_SITE = "l_gripper"
PALM_GEOM = "l_palm"
FINGER_BODIES: tuple[str, ...] = ("l_finger1", "l_finger2")

Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
# velocity and acceleration limits: planners.motion.trajectory (DQ_MAX, DDQ_MAX), which times the plans
TORQUE_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])  # [Nm]
HOME_Q = np.array([0.0, -0.5, 0.0, -2.0, 0.0, 2.0, -0.5])  # [rad], rai's home (the planning scene's)
# The envs' start: the TCP 0.2 m above the table at (0, 0.2), fingers pointing down and closing along
# world x, which is the orientation ee_delta holds (so its first steps translate, not turn the hand).
READY_Q = np.array([0.0, -0.2299, 0.0, -2.6993, 0.0, 2.4694, 0.7854])  # [rad]
START_POSES = ("ready", "home")

GRIPPER_WIDTH_MAX = 0.08  # [m], both fingers together
GRIPPER_FORCE_MAX = 70.0  # [N]

BASE_POS = np.array([0.0, -0.2, 0.65])  # [m], on the table top
BASE_YAW = np.pi / 2  # [rad]
