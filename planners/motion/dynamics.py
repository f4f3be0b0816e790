"""Inverse dynamics of a Config (recursive Newton-Euler, batched over samples), no simulator.

The masses, centres of mass and inertias come from the MJCF (``Config.add_file``) or
``Frame.set_mass``; an object attached to the gripper (``Config.attach``) is carried with its own.
A ``payload`` [kg] adds a point mass at ``payload_frame`` (the TCP): what the Panda's 3 kg rating
means. ``time_parameterize(..., dynamics=Dynamics(C), torque_limits=True)`` keeps a trajectory's
torques within ``TAU_MAX``; ``tests/test_pinocchio.py`` holds the torques against pinocchio's.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from planners.errors import InvalidArgumentError
from planners.geom.rotations import quat_to_mat
from planners.kin.joints import JOINT_DOFS, joint_transform_batch

if TYPE_CHECKING:
    from planners.kin.config import Config

TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])  # [N m] the Panda's joint torque limits
GRAVITY = np.array([0.0, 0.0, -9.81])  # [m/s^2]
PAYLOAD_MAX = 3.0  # [kg] the Panda's rated payload


class Dynamics:
    """Joint torques of ``C``'s active joints for batches of (q, dq, ddq).

    The tree, the fixed joints' values, masses and inertias are read from ``C`` when this is made
    (make another after ``C.attach`` or ``set_mass``). Active joints must have one DOF (hinges and
    sliders: the Panda's)."""

    def __init__(self, C: "Config", payload_frame: str = "l_gripper", tau_max: np.ndarray = TAU_MAX,
                 gravity: np.ndarray = GRAVITY) -> None:
        frames = {d.name: d for d in C.frames()}
        if payload_frame not in frames:
            raise InvalidArgumentError(f"payload frame {payload_frame!r} is not a frame of the Config")
        active = C.get_joint_names()
        order, moved = _parents_first(frames), set()  # frames an active joint moves, and their ancestors
        for name in order:
            if name in active or frames[name].parent in moved:
                moved.add(name)
        for name in list(moved):
            while frames[name].parent is not None:
                name = frames[name].parent
                moved.add(name)
        self.order = [name for name in order if name in moved]  # the rest add no torque
        for name in active:
            if len(JOINT_DOFS[frames[name].joint]) != 1:
                raise InvalidArgumentError(f"joint {name!r} ({frames[name].joint.name}) has "
                                           f"{len(JOINT_DOFS[frames[name].joint])} DOFs; inverse dynamics "
                                           "supports one-DOF hinges and sliders")
        self.dofs = len(active)
        self.tau_max = np.broadcast_to(np.asarray(tau_max, dtype=float), (self.dofs,)).copy()
        self.gravity = np.asarray(gravity, dtype=float)
        self.payload_frame = payload_frame
        col = {name: i for i, name in enumerate(active)}
        self._frames = []  # (name, parent index or -1, R0, p0, joint, column or -1, fixed q, mass, com, inertia)
        index = {}
        for name in self.order:
            d = frames[name]
            index[name] = len(self._frames)
            self._frames.append((name, index[d.parent] if d.parent is not None else -1, quat_to_mat(d.quat),
                                 d.pos.copy(), d.joint, col.get(name, -1), d.q.copy(), d.mass, d.com.copy(),
                                 d.inertia.copy()))
        self._payload_index = index.get(payload_frame, -1)  # a frame no joint moves: its payload adds no torque
        joints = [frames[name] for name in active]
        self.armature = np.array([d.armature for d in joints])  # rotor inertia: armature * ddq
        self.damping = np.array([d.damping for d in joints])  # the joints' viscous friction: damping * dq

    def torques(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, payload: float = 0.0) -> np.ndarray:
        """[N m] torques [samples, dofs] (or [dofs] for one sample) that move the active joints
        along q [rad], dq [rad/s], ddq [rad/s^2] against gravity, with ``payload`` [kg] at the
        payload frame: the rigid bodies' (Newton-Euler), the rotors' (armature) and the joints'
        damping, as MuJoCo simulates them."""
        one = np.ndim(q) == 1
        q, dq, ddq = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, dq, ddq))
        if q.shape[1] != self.dofs or dq.shape != q.shape or ddq.shape != q.shape:
            raise InvalidArgumentError(f"q, dq, ddq of shapes {q.shape}, {dq.shape}, {ddq.shape}: expected "
                                       f"[samples, {self.dofs}] each")
        if not (np.isfinite(payload) and 0 <= payload):
            raise InvalidArgumentError(f"payload {payload} kg: expected a non-negative mass")
        tau = self._rnea(q, dq, ddq, float(payload)) + self.armature * ddq + self.damping * dq
        return tau[0] if one else tau

    def _rnea(self, q, dq, ddq, payload: float) -> np.ndarray:
        N, F = len(q), len(self._frames)
        R, p, w, al, acc = (np.zeros((F, N, 3, 3)), np.zeros((F, N, 3)), np.zeros((F, N, 3)),
                            np.zeros((F, N, 3)), np.zeros((F, N, 3)))
        axes = np.zeros((F, N, 3))
        force, moment = np.zeros((F, N, 3)), np.zeros((F, N, 3))
        for i, (_, par, R0, p0, joint, c, qfix, m, com, inertia) in enumerate(self._frames):
            qi = q[:, c:c + 1] if c >= 0 else np.broadcast_to(qfix, (N, len(qfix)))
            Rj, pj = joint_transform_batch(joint, qi) if JOINT_DOFS[joint] else (np.eye(3), np.zeros(3))
            Rpar, ppar = (R[par], p[par]) if par >= 0 else (np.eye(3), np.zeros(3))
            wpar, alpar = (w[par], al[par]) if par >= 0 else (np.zeros(3), np.zeros(3))
            accpar = acc[par] if par >= 0 else -self.gravity  # the base accelerates up: gravity on every link
            R[i] = Rpar @ R0 @ Rj
            local = np.broadcast_to(p0 + pj @ R0.T, (N, 3))  # the frame's origin in its parent's axes
            p[i] = ppar + np.einsum("nij,nj->ni", np.broadcast_to(Rpar, (N, 3, 3)), local)
            r = p[i] - ppar
            w[i], al[i] = wpar, alpar
            acc[i] = accpar + np.cross(alpar, r) + np.cross(wpar, np.cross(wpar, r))
            if c >= 0:
                kind, e = JOINT_DOFS[joint][0]
                a = np.einsum("nij,j->ni", np.broadcast_to(Rpar, (N, 3, 3)), R0 @ e)  # the joint axis, world
                axes[i] = a
                if kind == "r":
                    w[i] = wpar + a * dq[:, c:c + 1]
                    al[i] = alpar + a * ddq[:, c:c + 1] + np.cross(wpar, a * dq[:, c:c + 1])
                else:
                    acc[i] = acc[i] + a * ddq[:, c:c + 1] + 2 * np.cross(wpar, a * dq[:, c:c + 1])
            mass = m + (payload if i == self._payload_index else 0.0)
            if mass == 0.0:
                continue
            # the payload is a point mass at the frame's origin: the body's com shifts towards it
            rc = np.einsum("nij,j->ni", R[i], com * (m / mass))
            ac = acc[i] + np.cross(al[i], rc) + np.cross(w[i], np.cross(w[i], rc))
            Iw = R[i] @ (inertia + _parallel_axis(m, com - com * (m / mass)) +
                         _parallel_axis(mass - m, com * (m / mass))) @ np.swapaxes(R[i], 1, 2)
            Iw_w = np.einsum("nij,nj->ni", Iw, w[i])
            force[i] = mass * ac
            moment[i] = np.einsum("nij,nj->ni", Iw, al[i]) + np.cross(w[i], Iw_w) + np.cross(rc, force[i])
        tau = np.zeros((N, self.dofs))
        for i in range(F - 1, -1, -1):  # children before parents: sum each subtree's wrench at its origin
            _, par, _, _, joint, c = self._frames[i][:6]
            if c >= 0:
                kind = JOINT_DOFS[joint][0][0]
                tau[:, c] = np.einsum("ni,ni->n", axes[i], moment[i] if kind == "r" else force[i])
            if par >= 0:
                force[par] += force[i]
                moment[par] += moment[i] + np.cross(p[i] - p[par], force[i])
        return tau

    def peak_ratio(self, torques: np.ndarray) -> float:
        """max over samples and joints of |torque| / limit (<= 1: within the limits)."""
        return float(np.max(np.abs(torques) / self.tau_max))


def _parallel_axis(m: float, r: np.ndarray) -> np.ndarray:
    """Inertia of a point mass ``m`` at offset ``r`` about the origin."""
    return m * (float(r @ r) * np.eye(3) - np.outer(r, r))


def _parents_first(frames: dict) -> list[str]:
    order, seen = [], set()

    def visit(name: str) -> None:
        if name in seen:
            return
        parent = frames[name].parent
        if parent is not None:
            visit(parent)
        seen.add(name)
        order.append(name)

    for name in frames:
        visit(name)
    return order
