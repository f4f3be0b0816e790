"""MuJoCo Franka Panda manipulation environments (Gymnasium).

``import manip_env`` registers the ids ``manip_env/PandaReach-v0``, ``PandaPick-v0``,
``PandaPickAndPlace-v0``, ``PandaPush-v0`` and ``PandaPickAndPlaceObstacle-v0``.
"""

import os

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"  # headless rendering

import gymnasium as gym  # noqa: E402

from manip_env.scene import ObjectSpec, SceneSpec, build_scene, scene_path  # noqa: E402

ENV_IDS: dict[str, tuple[str, int]] = {
    "manip_env/PandaReach-v0": ("reach", 50),
    "manip_env/PandaPick-v0": ("pick", 100),
    "manip_env/PandaPickAndPlace-v0": ("pick_and_place", 100),
    "manip_env/PandaPush-v0": ("push", 100),
    "manip_env/PandaPickAndPlaceObstacle-v0": ("pick_and_place_obstacle", 150),
}

for _env_id, (_task, _steps) in ENV_IDS.items():
    if _env_id not in gym.registry:
        gym.register(id=_env_id, entry_point="manip_env.env:PandaEnv", kwargs={"task": _task},
                     max_episode_steps=_steps, vector_entry_point="manip_env.vector:PandaVectorEnv")

__all__ = ["ENV_IDS", "ObjectSpec", "SceneSpec", "build_scene", "scene_path"]
