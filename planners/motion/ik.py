"""Inverse kinematics on mink (differential IK on the MuJoCo model of the Config's MJCF).

Used standalone for a frame's target pose and to seed the optimizer
(``KOMO.init_with_constant(ik(...))``). Tasks: the frame pose, a posture regularizer; limits:
joint limits and, optionally, collision avoidance between geom pairs.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from planners.errors import InvalidArgumentError, UnknownNameError
from planners.kin.config import Config


def solve_ik(C: Config, frame: str, position: Sequence[float], rotation: np.ndarray | None = None, *,
             q_init: Sequence[float] | None = None, posture: Sequence[float] | None = None,
             posture_cost: float = 1e-3, orientation_cost: float = 1.0,
             collision_pairs: Sequence[tuple[Sequence[str], Sequence[str]]] = (), iterations: int = 200,
             tolerance: float = 1e-3) -> tuple[np.ndarray, bool]:
    """Joint state [rad] putting site or body ``frame`` at ``position`` [m] (and ``rotation``).

    Returns (q, converged): converged when the position error is below ``tolerance`` [m] (and the
    orientation error below 10 x tolerance [rad]).
    """
    import mink
    import mujoco

    if not C.mjcf_models:
        raise InvalidArgumentError("solve_ik needs a Config built with add_mjcf or add_file (mink works on the MuJoCo model)")
    m = C.mjcf_models[0]
    if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, frame) >= 0:
        ftype = "site"
    elif mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, frame) >= 0:
        ftype = "body"
    else:
        names = [m.site(i).name for i in range(m.nsite)] + [m.body(i).name for i in range(m.nbody)]
        raise UnknownNameError("site or body of the MJCF", frame, [n for n in names if n])
    joints = C.get_joint_names()
    n = len(joints)
    cfg = mink.Configuration(m)
    q = cfg.q.copy()
    q[:n] = C.get_joint_state() if q_init is None else np.asarray(q_init, dtype=float)
    cfg.update(q)
    task = mink.FrameTask(frame, ftype, position_cost=1.0, orientation_cost=orientation_cost if rotation is not None else 0.0)
    goal = np.asarray(position, dtype=float)
    if goal.shape != (3,) or not np.all(np.isfinite(goal)):
        raise InvalidArgumentError(f"solve_ik position {np.asarray(position).tolist()}: expected 3 finite numbers [m]")
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)) or not np.allclose(R.T @ R, np.eye(3), atol=1e-6) \
            or np.linalg.det(R) < 0:
        raise InvalidArgumentError(f"rotation must be a proper 3x3 rotation matrix (orthonormal, det +1); got {R.tolist()}")
    task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(R), goal))
    post = mink.PostureTask(m, cost=posture_cost)
    target = q.copy()
    if posture is not None:
        target[:n] = posture
    post.set_target(target)
    limits = [mink.ConfigurationLimit(m)]
    if collision_pairs:
        limits.append(mink.CollisionAvoidanceLimit(m, geom_pairs=[(list(a), list(b)) for a, b in collision_pairs]))
    dt = 0.05
    converged = False
    for _ in range(iterations):
        try:
            vel = mink.solve_ik(cfg, [task, post], dt, "daqp", damping=1e-3, limits=limits)
        except mink.exceptions.NoSolutionFound:  # the QP gave up (a target far out of reach): not converged
            break
        cfg.integrate_inplace(vel, dt)
        err = task.compute_error(cfg)
        if np.linalg.norm(err[:3]) < tolerance and (rotation is None or np.linalg.norm(err[3:]) < 10 * tolerance):
            converged = True
            break
    return cfg.q[:n].copy(), converged
