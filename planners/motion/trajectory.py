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
from typing import TYPE_CHECKING

import numpy as np

from planners.errors import InvalidArgumentError

if TYPE_CHECKING:
    from planners.motion.dynamics import Dynamics

DQ_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])  # [rad/s]
DDQ_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])  # [rad/s^2]


@dataclass
class Trajectory:
    """Samples at the control rate: times [s], positions [rad], velocities [rad/s], accelerations."""

    times: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    torques: np.ndarray | None = None  # [N m] when timed with dynamics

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
                      ddq_max: np.ndarray = DDQ_MAX, dynamics: "Dynamics | None" = None, torque_limits: bool = False,
                      payload: float = 0.0) -> Trajectory:
    """A time-optimal trajectory along ``path`` [waypoints x DOFs], sampled every ``dt`` [s].

    Args:
        speed: in (0, 1]: scales the velocity limits by ``speed`` and accelerations by ``speed``^2.
        dynamics: a :class:`~planners.motion.dynamics.Dynamics` of the robot: the trajectory's
            ``torques`` are computed (with ``payload`` [kg] held at its payload frame).
        torque_limits: also keep every sample's torques within ``dynamics.tau_max`` (TOPPRA's
            second-order constraint on the path, then checked at the samples).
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
    if torque_limits and dynamics is None:
        raise InvalidArgumentError("torque_limits=True needs dynamics=Dynamics(C) (planners.motion.dynamics)")
    if dynamics is not None and dynamics.dofs != path.shape[1]:
        raise InvalidArgumentError(f"dynamics of {dynamics.dofs} joints for a path of {path.shape[1]}")
    if not (np.isfinite(payload) and payload >= 0):
        raise InvalidArgumentError(f"payload {payload} kg: expected a non-negative mass")
    keep = [0]  # drop points within 0.1 mrad of the previous kept one (TOPPRA fails on them)
    for i in range(1, len(path)):
        if np.abs(path[i] - path[keep[-1]]).max() > 1e-4:
            keep.append(i)
    if keep[-1] != len(path) - 1:
        keep[-1] = len(path) - 1
    path = path[keep]
    if len(path) == 1:
        z = np.zeros((1, path.shape[1]))
        return _with_torques(Trajectory(np.zeros(1), path.copy(), z, z.copy()), dynamics, payload, torque_limits)
    ta.setup_logging("ERROR")  # a failed parameterization falls back to stop-and-go (below): no noise
    dense = densify(path)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    spline = ta.SplineInterpolator(s / s[-1], dense, bc_type="clamped")
    vlim = dq_max * speed * 0.999
    alim = ddq_max * speed**2 * 0.999
    constraints = [constraint.JointVelocityConstraint(np.stack([-vlim, vlim], 1)),
                   constraint.JointAccelerationConstraint(np.stack([-alim, alim], 1))]
    if torque_limits:
        constraints.append(_torque_constraint(dynamics, payload, vlim))
    inst = algo.TOPPRA(constraints, spline, parametrizer="ParametrizeConstAccel",
                       gridpt_min_nb_points=max(100, 4 * len(dense)))
    traj = inst.compute_trajectory()
    if traj is None:  # TOPPRA can fail on degenerate splines: the stop-and-go profiles always exist
        out = stop_and_go(path, dt, speed, dq_max=dq_max, ddq_max=ddq_max)
        return _with_torques(out, dynamics, payload, torque_limits, lambda c: stop_and_go(
            path, dt, speed / c, dq_max=dq_max, ddq_max=ddq_max))
    # TOPPRA holds the limits at its grid points; between them the spline's curvature can exceed
    # them slightly: slow the whole trajectory down until every output sample is within limits
    c = 1.0
    for _ in range(12):
        T = traj.duration * c
        times = np.append(np.arange(0.0, T, dt), T)
        s_t = np.minimum(times / c, traj.duration)
        q, dq, ddq = traj(s_t), traj(s_t, 1) / c, traj(s_t, 2) / c**2
        ratio = max(np.max(np.abs(dq) / (dq_max * speed)), np.sqrt(np.max(np.abs(ddq) / (ddq_max * speed**2))))
        if torque_limits:
            ratio = max(ratio, _torque_slowdown(dynamics, q, dq, ddq, payload))
        if ratio <= 1.0:
            break
        c *= ratio * 1.001
    return _with_torques(Trajectory(times, q, dq, ddq), dynamics, payload, torque_limits)


def _torque_constraint(dynamics, payload: float, vlim: np.ndarray):
    """TOPPRA's torque constraint (a ``SecondOrderConstraint``: tau = a(s) s'' + b(s) s'^2 + c(s)
    within the limits) with the inverse dynamics evaluated over all grid points in one batch."""
    from toppra.constraint import SecondOrderConstraint
    from toppra.constraint.linear_constraint import canlinear_colloc_to_interpolate

    n = dynamics.dofs
    F = np.vstack([np.eye(n), -np.eye(n)])
    g = np.concatenate([dynamics.tau_max, dynamics.tau_max])

    class BatchedTorque(SecondOrderConstraint):
        def compute_constraint_params(self, path, gridpoints):
            q, qs, qss = path(gridpoints), path(gridpoints, 1), path(gridpoints, 2)
            zero = np.zeros_like(q)
            c = dynamics.torques(q, zero, zero, payload)  # gravity
            a = dynamics.torques(q, zero, qs, payload) - c
            b = dynamics.torques(q, qs, qss, payload) - c - dynamics.damping * qs
            # damping * q' s' is linear in s', which TOPPRA's form cannot hold: the limits keep room
            # for it at the fastest s' the velocity limits allow there
            s_dot = np.min(vlim / np.maximum(np.abs(qs), 1e-9), axis=1, keepdims=True)
            room = np.maximum(dynamics.tau_max - dynamics.damping * np.abs(qs) * s_dot, 0.05 * dynamics.tau_max)
            k = len(gridpoints)
            return canlinear_colloc_to_interpolate(a, b, c, np.repeat(F[None], k, 0), np.hstack([room, room]),
                                                   None, None, gridpoints)

    return BatchedTorque(lambda q, v, a: dynamics.torques(q, v, a, payload), lambda _: F, lambda _: g, n,
                         discretization_scheme=1)


def _torque_slowdown(dynamics, q, dq, ddq, payload: float) -> float:
    """The factor (>= 1: slow down) by which stretching time brings every sample's torques within
    the limits: what moves scales as 1 / factor^2 (damping as 1 / factor), gravity stays."""
    static = dynamics.torques(q, np.zeros_like(dq), np.zeros_like(ddq), payload)
    room = dynamics.tau_max - np.abs(static)
    if np.any(room <= 0):
        t, j = np.unravel_index(np.argmin(room), room.shape)
        raise InvalidArgumentError(f"holding a {payload} kg payload needs {abs(static[t, j]):.1f} N m at joint {j + 1} "
                                   f"(limit {dynamics.tau_max[j]:.1f}): no timing keeps the path within the torque limits")
    moving = dynamics.torques(q, dq, ddq, payload) - static
    signed_room = dynamics.tau_max - np.sign(moving) * static  # |static + moving / f^2| <= limit
    return float(np.sqrt(max(1.0, np.max(np.abs(moving) / signed_room))))


def _with_torques(traj: Trajectory, dynamics, payload: float, torque_limits: bool, slower=None) -> Trajectory:
    """``traj`` with its torques when ``dynamics`` is given; with ``torque_limits``, a stop-and-go
    trajectory (``slower(c)``: at speed / c) is slowed until within them."""
    if dynamics is None:
        return traj
    if torque_limits and slower is not None:
        total = 1.0
        for _ in range(12):
            c = _torque_slowdown(dynamics, traj.q, traj.dq, traj.ddq, payload)
            if c <= 1.0:
                break
            total *= c * 1.001  # relative to the last (already slowed) trajectory
            traj = slower(total)
    traj.torques = dynamics.torques(traj.q, traj.dq, traj.ddq, payload)
    return traj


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
