import os

os.environ.setdefault("MUJOCO_GL", "egl")

import manip_env  # noqa: E402,F401  (registers the env ids)
