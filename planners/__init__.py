"""Planning toolkit: planning model (Config), KOMO-like optimizer, manipulation vocabulary.

Independent of the simulator: imports nothing from manip_env.
"""

import os

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"  # headless Config.view

from planners.config import JT, ST, Config, Frame  # noqa: E402
from planners.features import FS  # noqa: E402
from planners.komo import KOMO, OT  # noqa: E402
from planners.manipulation import ManipulationModelling  # noqa: E402
from planners.nlp import SolverOptions, SolverReturn  # noqa: E402

__all__ = ["FS", "JT", "KOMO", "OT", "ST", "Config", "Frame", "ManipulationModelling", "SolverOptions",
           "SolverReturn"]
