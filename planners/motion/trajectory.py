"""Time parameterization of joint paths under the Panda's velocity and acceleration limits.

We use TOPPRA (``toppra`` on PyPI, time-optimal path parameterization by reachability analysis)
on a cubic spline through the path, densified along its segments so that the spline stays within
a few millimetres of the (collision-checked) polyline. scripts/bench_rrt.py measures it against
the hand-written alternative (synchronized trapezoidal profiles that stop at every waypoint): the
durations and computation times are in its table. ruckig, the other candidate, generates
state-to-state motions; following a path through waypoints needs its commercial extension, so it
does not serve here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planners.errors import InvalidArgumentError

DQ_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])  # [rad/s]
DDQ_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])  # [rad/s^2]


@dataclass
class Trajectory:
    """Samples at the control rate: times [s], positions [rad], velocities [rad/s], accelerations."""

    times: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.times[-1])


def densify(path: np.ndarray, max_step: float = 0.05) -> np.ndarray:
    """Insert points along each segment so that no two consecutive points differ by more than max_step [rad]."""
    out = [path[0]]
    for a, b in zip(path[:-1], path[1:]):
        k = max(1, int(np.ceil(np.abs(b - a).max() / max_step)))
        out += [a + (b - a) * t / k for t in range(1, k + 1)]
    return np.array(out)


def time_parameterize(path: np.ndarray, dt: float = 0.04, speed: float = 1.0, *, dq_max: np.ndarray = DQ_MAX,
                      ddq_max: np.ndarray = DDQ_MAX) -> Trajectory:
    """A time-optimal trajectory along ``path`` [waypoints x DOFs], sampled every ``dt`` [s].

    Args:
        speed: in (0, 1]: scales the velocity limits by ``speed`` and accelerations by ``speed``^2.
    """
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    path = np.asarray(path, dtype=float)
    if path.ndim != 2 or path.shape[1] != len(dq_max) or len(path) < 1:
        raise InvalidArgumentError(f"path of shape {path.shape}: expected [waypoints, {len(dq_max)}]")
    if not np.all(np.isfinite(path)):
        raise InvalidArgumentError("path has non-finite entries")
    if not (0 < speed <= 1):
        raise InvalidArgumentError(f"speed {speed}: expected a value in (0, 1]")
    if not dt > 0:
        raise InvalidArgumentError(f"dt {dt}: expected a positive period [s]")
    keep = [0]  # drop points within 0.1 mrad of the previous kept one (TOPPRA fails on them)
    for i in range(1, len(path)):
        if np.abs(path[i] - path[keep[-1]]).max() > 1e-4:
            keep.append(i)
    if keep[-1] != len(path) - 1:
        keep[-1] = len(path) - 1
    path = path[keep]
    if len(path) == 1:
        z = np.zeros((1, path.shape[1]))
        return Trajectory(np.zeros(1), path.copy(), z, z.copy())
    ta.setup_logging("WARNING")
    dense = densify(path)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    spline = ta.SplineInterpolator(s / s[-1], dense, bc_type="clamped")
    vlim = dq_max * speed * 0.999
    alim = ddq_max * speed**2 * 0.999
    inst = algo.TOPPRA([constraint.JointVelocityConstraint(np.stack([-vlim, vlim], 1)),
                        constraint.JointAccelerationConstraint(np.stack([-alim, alim], 1))], spline,
                       parametrizer="ParametrizeConstAccel", gridpt_min_nb_points=max(100, 4 * len(dense)))
    traj = inst.compute_trajectory()
    if traj is None:  # TOPPRA can fail on degenerate splines: the stop-and-go profiles always exist
        return stop_and_go(path, dt, speed, dq_max=dq_max, ddq_max=ddq_max)
    # TOPPRA holds the limits at its grid points; between them the spline's curvature can exceed
    # them slightly: slow the whole trajectory down until every output sample is within limits
    c = 1.0
    for _ in range(8):
        T = traj.duration * c
        times = np.append(np.arange(0.0, T, dt), T)
        s_t = np.minimum(times / c, traj.duration)
        dq, ddq = traj(s_t, 1) / c, traj(s_t, 2) / c**2
        ratio = max(np.max(np.abs(dq) / (dq_max * speed)), np.sqrt(np.max(np.abs(ddq) / (ddq_max * speed**2))))
        if ratio <= 1.0:
            break
        c *= ratio * 1.001
    return Trajectory(times, traj(s_t), dq, ddq)


def stop_and_go_duration(path: np.ndarray, speed: float = 1.0) -> float:
    """Duration [s] of synchronized trapezoidal profiles that stop at every waypoint (the baseline)."""
    total = 0.0
    for a, b in zip(path[:-1], path[1:]):
        d = np.abs(b - a)
        v, acc = DQ_MAX * speed, DDQ_MAX * speed**2
        t_tri = 2 * np.sqrt(d / acc)
        t_trap = d / v + v / acc
        total += float(np.max(np.where(d < v * v / acc, t_tri, t_trap)))
    return total


def stop_and_go(path: np.ndarray, dt: float = 0.04, speed: float = 1.0, *, dq_max: np.ndarray = DQ_MAX,
                ddq_max: np.ndarray = DDQ_MAX) -> Trajectory:
    """Synchronized trapezoidal velocity profiles along each straight segment, stopping at every
    waypoint: slower than TOPPRA, but within the limits for any path."""
    v, a = dq_max * speed, ddq_max * speed**2
    segs = []
    for p0, p1 in zip(path[:-1], path[1:]):
        d = np.abs(p1 - p0)
        # the slowest joint sets the profile; time-scale the others into it (a common s(t) in [0, 1])
        t_acc = np.where(d < v * v / a, np.sqrt(d / a), v / a)
        t_total = np.where(d < v * v / a, 2 * t_acc, d / v + v / a)
        k = int(np.argmax(t_total))
        segs.append((p0, p1, float(t_total[k]), float(t_acc[k])))
    T = sum(s[2] for s in segs)
    times = np.append(np.arange(0.0, T, dt), T)
    q, dq, ddq = (np.zeros((len(times), path.shape[1])) for _ in range(3))
    t0 = 0.0
    for p0, p1, tt, ta in segs:
        sel = (times >= t0 - 1e-12) & (times <= t0 + tt + 1e-12)
        t = np.clip(times[sel] - t0, 0, tt)
        peak = 1.0 / (tt - ta) if tt > ta else 0.0  # s'(t) at cruise, s in [0, 1]
        acc = peak / ta if ta > 0 else 0.0
        s = np.where(t < ta, 0.5 * acc * t**2, np.where(t > tt - ta, 1 - 0.5 * acc * (tt - t) ** 2,
                                                         0.5 * acc * ta**2 + peak * (t - ta)))
        sd = np.where(t < ta, acc * t, np.where(t > tt - ta, acc * (tt - t), peak))
        sdd = np.where(t < ta, acc, np.where(t > tt - ta, -acc, 0.0))
        q[sel] = p0 + s[:, None] * (p1 - p0)
        dq[sel] = sd[:, None] * (p1 - p0)
        ddq[sel] = sdd[:, None] * (p1 - p0)
        t0 += tt
    return Trajectory(times, q, dq, ddq)
