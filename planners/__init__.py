"""Planning toolkit: planning model (Config), KOMO-like optimizer, manipulation vocabulary.

Independent of the simulator: imports nothing from manip_env.
"""

import os

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"  # headless Config.view

from planners.config import JT, ST, Config, Frame  # noqa: E402

__all__ = ["JT", "ST", "Config", "Frame"]
