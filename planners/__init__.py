"""Planning toolkit: planning model (Config), KOMO-like optimizer, manipulation vocabulary.

Independent of the simulator: imports nothing from manip_env. Layers, each importing only those
above it: ``geom`` (rotations, shapes, distances) -> ``kin`` (Config, joints, MJCF, batched
kinematics, collision queries) -> ``optim`` (the NLP solver) -> ``komo`` (features, KOMO,
ManipulationModelling) -> ``motion`` (IK, RRT, time parameterization). docs/architecture.md
describes them.
"""

import os

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"  # headless Config.view

from planners import kernel_cache  # noqa: E402

kernel_cache.check()  # before any kernel loads from numba's cache

from planners.geom.shapes import ST  # noqa: E402
from planners.kin.config import Config, Frame  # noqa: E402
from planners.kin.joints import JT  # noqa: E402
from planners.komo.features import FS  # noqa: E402
from planners.komo.komo import KOMO, OT  # noqa: E402
from planners.komo.manipulation import ManipulationModelling  # noqa: E402
from planners.optim.nlp import SolverOptions, SolverReturn  # noqa: E402

__all__ = ["FS", "JT", "KOMO", "OT", "ST", "Config", "Frame", "ManipulationModelling", "SolverOptions",
           "SolverReturn"]
