"""Joint types (rai's JT), their DOFs and transforms."""

from __future__ import annotations

import math
from enum import Enum

import numpy as np

from planners.geom.rotations import axis_angle_mat, rotvec_mat


class JT(Enum):
    """Joint types (rai's spellings)."""

    none = 0
    rigid = 1
    hingeX = 2
    hingeY = 3
    hingeZ = 4
    transX = 5
    transY = 6
    transZ = 7
    transXY = 8
    transXYPhi = 9
    free = 10
    quatBall = 11

    __hash__ = object.__hash__


# Each joint type as a list of DOFs: (kind, local axis), kind 't' translation or 'r' rotation.
_X, _Y, _Z = np.eye(3)


JOINT_DOFS: dict[JT, list[tuple[str, np.ndarray]]] = {
    JT.none: [], JT.rigid: [],
    JT.hingeX: [("r", _X)], JT.hingeY: [("r", _Y)], JT.hingeZ: [("r", _Z)],
    JT.transX: [("t", _X)], JT.transY: [("t", _Y)], JT.transZ: [("t", _Z)],
    JT.transXY: [("t", _X), ("t", _Y)],
    JT.transXYPhi: [("t", _X), ("t", _Y), ("r", _Z)],
    JT.free: [("t", _X), ("t", _Y), ("t", _Z), ("v", _X), ("v", _Y), ("v", _Z)],  # v: rotation vector
    JT.quatBall: [("v", _X), ("v", _Y), ("v", _Z)],
}


_HINGE_AXIS = {JT.hingeX: (1, 2), JT.hingeY: (2, 0), JT.hingeZ: (0, 1)}  # the rotated plane (i, j)


def joint_transform(joint: JT, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local (R, p) of a joint at values q (unbatched)."""
    dofs = JOINT_DOFS[joint]
    if len(dofs) == 1 and dofs[0][0] == "t":  # a slider (gripper fingers): no rotation
        return np.eye(3), float(np.asarray(q).reshape(-1)[0]) * dofs[0][1]
    if joint in _HINGE_AXIS:  # a hinge about a coordinate axis: its rotation in closed form
        a = float(np.asarray(q).reshape(-1)[0])
        c, s = math.cos(a), math.sin(a)
        i, j = _HINGE_AXIS[joint]
        R = np.eye(3)
        R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
        return R, np.zeros(3)
    R, p = joint_transform_batch(joint, np.asarray(q, dtype=float)[None])
    return R[0], p[0]


def joint_transform_batch(joint: JT, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R [B,3,3], p [B,3]) of a joint for values q [B, dofs]: translations first, then the rotation."""
    B = q.shape[0]
    R = np.broadcast_to(np.eye(3), (B, 3, 3)).copy()
    p = np.zeros((B, 3))
    dofs = JOINT_DOFS[joint]
    rotvec_cols = [i for i, (k, _) in enumerate(dofs) if k == "v"]
    for i, (kind, axis) in enumerate(dofs):
        if kind == "t":
            p += q[:, i:i + 1] * axis
        elif kind == "r":
            R = axis_angle_mat(np.broadcast_to(axis, (B, 3)), q[:, i])
    if rotvec_cols:
        R = rotvec_mat(q[:, rotvec_cols])
    return R, p


def _joint_group_transform(jt: JT, vals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R [S, G, 3, 3], p [S, G, 3]) of G joints of one type, values [S, G, dofs]."""
    S, G = vals.shape[:2]
    if jt in (JT.hingeX, JT.hingeY, JT.hingeZ):
        c, s = np.cos(vals[..., 0]), np.sin(vals[..., 0])
        R = np.zeros((S, G, 3, 3))
        a = {JT.hingeX: 0, JT.hingeY: 1, JT.hingeZ: 2}[jt]
        i, j = [(1, 2), (2, 0), (0, 1)][a]
        R[..., a, a] = 1.0
        R[..., i, i], R[..., j, j], R[..., i, j], R[..., j, i] = c, c, -s, s
        return R, np.zeros((S, G, 3))
    R, p = joint_transform_batch(jt, vals.reshape(S * G, -1))
    return R.reshape(S, G, 3, 3), p.reshape(S, G, 3)
