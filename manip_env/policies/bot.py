"""SimBot: a BotOp-style execution facade over PandaEnv (joint_pos mode), for scripts.

Moves are time-parameterized under the Panda's limits and streamed as joint targets at the env's
control rate; ``sync(C)`` is perception: it writes the observed robot and object state into a
planning Config (objects by their names in the scene).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from manip_env import robot
from manip_env.errors import ManipEnvError
from planners import Config
from planners.motion.trajectory import Trajectory, time_parameterize


class SimBot:
    """Execute paths in physics: ``move``, ``move_to``, ``gripper_*``, ``wait``, ``home``, ``sync``."""

    def __init__(self, env, speed: float = 0.8) -> None:
        u = env.unwrapped
        if u.control_mode != "joint_pos":
            raise ManipEnvError(f"SimBot drives joint targets: make the env with control_mode='joint_pos', "
                                f"not {u.control_mode!r}")
        self.env, self.u, self.speed = env, u, speed
        self.width = robot.GRIPPER_WIDTH_MAX
        self.obs = None
        self.steps = 0
        self.trajectories: list[Trajectory] = []

    def _step(self, q: np.ndarray) -> None:
        self.obs, *_ = self.env.step(np.append(q, self.width))
        self.steps += 1

    @property
    def q(self) -> np.ndarray:
        return self.u.data.qpos[:7].copy()

    def move(self, path: np.ndarray, times: Sequence[float] | None = None) -> Trajectory:
        """Follow a joint path [waypoints x 7]: time-optimally under the limits, or at ``times`` [s]
        (linear interpolation between waypoints), starting from the current joint state."""
        path = np.vstack([self.q[None], np.asarray(path, dtype=float)])
        if times is None:
            traj = time_parameterize(path, self.u.dt, self.speed)
        else:
            t = np.concatenate([[0.0], np.asarray(times, dtype=float)])
            if len(t) != len(path) or np.any(np.diff(t) <= 0):
                raise ManipEnvError(f"times {list(times)}: expected {len(path) - 1} increasing values [s]")
            ts = np.arange(0.0, t[-1] + 1e-9, self.u.dt)
            q = np.stack([np.interp(ts, t, path[:, j]) for j in range(7)], 1)
            traj = Trajectory(ts, q, np.gradient(q, self.u.dt, axis=0), np.zeros_like(q))
        for q in traj.q:
            self._step(q)
        self.trajectories.append(traj)
        return traj

    def move_to(self, q: Sequence[float]) -> Trajectory:
        return self.move(np.asarray(q, dtype=float)[None])

    def gripper_move(self, width: float, steps: int = 8) -> None:
        """Command the finger width [m] (0 .. 0.08) and wait for it; closing presses with the actuator's force."""
        if not 0.0 <= width <= robot.GRIPPER_WIDTH_MAX:
            raise ManipEnvError(f"gripper width {width}: expected 0 .. {robot.GRIPPER_WIDTH_MAX} m")
        target = self.u.data.ctrl[:7].copy() if self.steps else self.q
        for w in np.linspace(self.width, float(width), steps):  # a ramp: fast fingers tunnel into thin objects
            self.width = float(w)
            self._step(target)
        self.wait(3)

    def gripper_open(self) -> None:
        self.gripper_move(robot.GRIPPER_WIDTH_MAX)

    def gripper_close(self) -> None:
        self.gripper_move(0.0)

    def gripper_width(self) -> float:
        return float(self.u.data.qpos[7] + self.u.data.qpos[8])

    def wait(self, steps: int = 5) -> None:
        target = self.u.data.ctrl[:7].copy() if self.steps else self.q
        for _ in range(steps):
            self._step(target)

    def home(self) -> Trajectory:
        return self.move_to(robot.HOME_Q)

    def sync(self, C: Config) -> Config:
        """Perception: set C's joint state and the poses of the scene's objects from the simulation."""
        C.set_joint_state(self.q)
        m, d = self.u.model, self.u.data
        for obj in self.u.scene_spec.objects + self.u.scene_spec.obstacles:
            if C.has_frame(obj.name):
                b = m.body(obj.name).id
                C.get_frame(obj.name).set_position(d.xpos[b]).set_quaternion(d.xquat[b])
        return C
