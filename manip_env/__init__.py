"""MuJoCo Franka Panda manipulation environments (Gymnasium).

``import manip_env`` registers the ids ``manip_env/PandaReach-v0``, ``PandaPick-v0``,
``PandaPickAndPlace-v0``, ``PandaPush-v0``, ``PandaPickAndPlaceObstacle-v0`` and ``PandaStack-v0``
(each task's file registers its own: ``manip_env.tasks.register_task``).
"""

import os

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"  # headless rendering

from manip_env.scene import ObjectSpec, SceneSpec, build_scene, scene_path  # noqa: E402
from manip_env.tasks import ENV_IDS, register_task  # noqa: E402  (importing the tasks registers their ids)

__all__ = ["ENV_IDS", "ObjectSpec", "SceneSpec", "build_scene", "register_task", "scene_path"]
