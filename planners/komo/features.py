"""Features (rai's FS) with Jacobians, evaluated for many slices at once.

A feature maps the kinematic state of a slice (``KinState``) and a tuple of frames to a
value ``phi`` [N, d] with Jacobian blocks: ``[(offset, J)]`` where ``J`` [N, d, D] is the
derivative with respect to the DOFs of slice ``s + offset`` (offset 0, or -1 for features
that read the previous slice). Every feature reads the kinematics computed once per
evaluation; none loops over slices in Python except the distance queries to coal.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Callable

import numpy as np

from planners.geom.rotations import cross, mat_to_quat, skew
from planners.kin.collision import lower_bound_gaps, pair_distances
from planners.kin.model import KinState
from planners.komo import kernels as K


class FS(Enum):
    """Feature symbols (rai's spellings)."""

    position = "position"
    positionDiff = "positionDiff"
    positionRel = "positionRel"
    quaternion = "quaternion"
    quaternionDiff = "quaternionDiff"
    quaternionRel = "quaternionRel"
    poseRel = "poseRel"
    vectorX = "vectorX"
    vectorY = "vectorY"
    vectorZ = "vectorZ"
    vectorXDiff = "vectorXDiff"
    vectorYDiff = "vectorYDiff"
    vectorZDiff = "vectorZDiff"
    scalarProductXX = "scalarProductXX"
    scalarProductXY = "scalarProductXY"
    scalarProductXZ = "scalarProductXZ"
    scalarProductYX = "scalarProductYX"
    scalarProductYY = "scalarProductYY"
    scalarProductYZ = "scalarProductYZ"
    scalarProductZX = "scalarProductZX"
    scalarProductZY = "scalarProductZY"
    scalarProductZZ = "scalarProductZZ"
    qItself = "qItself"
    jointLimits = "jointLimits"
    distance = "distance"
    negDistance = "negDistance"
    accumulatedCollisions = "accumulatedCollisions"
    AlignYWithDiff = "AlignYWithDiff"
    planarMotion = "planarMotion"
    cameraLookAt = "cameraLookAt"

    __hash__ = object.__hash__  # members are singletons; Enum's name hash is slow in hot lookups


AXES = {"X": 0, "Y": 1, "Z": 2}
Blocks = list[tuple[int, np.ndarray]]


@dataclass
class Ctx:
    """What a feature evaluation gets: state, slice indices, frame indices, per-feature data."""

    ks: KinState
    s: np.ndarray  # [N] slice indices into the state (0 = prefix)
    frames: tuple[int, ...]
    data: dict

    def full(self, k: int) -> np.ndarray:
        return np.full(len(self.s), self.frames[k])


def _pos(c: Ctx, k: int) -> tuple[np.ndarray, np.ndarray]:
    return c.ks.p[c.s, c.frames[k]], c.ks.jac_origin(c.s, c.full(k))


def _rot(c: Ctx, k: int) -> tuple[np.ndarray, np.ndarray]:
    return c.ks.R[c.s, c.frames[k]], c.ks.jac_rot(c.s, c.full(k))


def f_position(c: Ctx) -> tuple[np.ndarray, Blocks]:
    x, J = _pos(c, 0)
    return x, [(0, J)]


def f_position_diff(c: Ctx) -> tuple[np.ndarray, Blocks]:
    xa, Ja = _pos(c, 0)
    xb, Jb = _pos(c, 1)
    return xa - xb, [(0, Ja - Jb)]


def _position_rel(c: Ctx, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    """Position of frame a in frame b's coordinates, and its Jacobian."""
    xa, Ja = _pos(c, a)
    xb, Jb = _pos(c, b)
    Rb, Wb = _rot(c, b)
    v = xa - xb
    RbT = np.swapaxes(Rb, 1, 2)
    # d(Rb^T v) = Rb^T (dv + v x w_b)
    J = RbT @ (Ja - Jb + skew(v) @ Wb)
    return (RbT @ v[..., None])[..., 0], J


def f_position_rel(c: Ctx) -> tuple[np.ndarray, Blocks]:
    v, J = _position_rel(c, 0, 1)
    return v, [(0, J)]


def _quat_jac(q: np.ndarray, W: np.ndarray) -> np.ndarray:
    """d q / d x for a world angular velocity Jacobian W [N, 3, D]: dq = 1/2 [0, w] * q."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    # left multiplication by the pure quaternion (0, w): rows for (w, x, y, z) in terms of w_vec
    G = 0.5 * np.stack([np.stack([-x, -y, -z], -1), np.stack([w, z, -y], -1),
                        np.stack([-z, w, x], -1), np.stack([y, -x, w], -1)], -2)
    return G @ W


def f_quaternion(c: Ctx) -> tuple[np.ndarray, Blocks]:
    R, W = _rot(c, 0)
    q = mat_to_quat(R)
    return q, [(0, _quat_jac(q, W))]


def _quat_rel(c: Ctx, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    """Quaternion of frame a relative to frame b (w >= 0) and its Jacobian."""
    Ra, Wa = _rot(c, a)
    Rb, Wb = _rot(c, b)
    RbT = np.swapaxes(Rb, 1, 2)
    q = mat_to_quat(RbT @ Ra)
    # d(Rb^T Ra) = skew(Rb^T (wa - wb)) Rb^T Ra: a left-multiplied angular velocity in b's coordinates
    return q, _quat_jac(q, RbT @ (Wa - Wb))


def f_quaternion_rel(c: Ctx) -> tuple[np.ndarray, Blocks]:
    q, J = _quat_rel(c, 0, 1)
    return q, [(0, J)]


def f_quaternion_diff(c: Ctx) -> tuple[np.ndarray, Blocks]:
    Ra, Wa = _rot(c, 0)
    Rb, Wb = _rot(c, 1)
    qa, qb = mat_to_quat(Ra), mat_to_quat(Rb)
    flip = np.where(np.sum(qa * qb, -1) < 0, -1.0, 1.0)[:, None]
    qb = qb * flip
    Jb = _quat_jac(qb, Wb)
    return qa - qb, [(0, _quat_jac(qa, Wa) - Jb)]


def f_pose_rel(c: Ctx) -> tuple[np.ndarray, Blocks]:
    v, Jv = _position_rel(c, 0, 1)
    q, Jq = _quat_rel(c, 0, 1)
    return np.concatenate([v, q], -1), [(0, np.concatenate([Jv, Jq], 1))]


def _vector(c: Ctx, k: int, axis: int) -> tuple[np.ndarray, np.ndarray]:
    R, W = _rot(c, k)
    e = R[:, :, axis]
    return e, -skew(e) @ W  # de = w x e


def make_vector(axis: int) -> Callable:
    def f(c: Ctx) -> tuple[np.ndarray, Blocks]:
        e, J = _vector(c, 0, axis)
        return e, [(0, J)]

    return f


def make_vector_diff(axis: int) -> Callable:
    def f(c: Ctx) -> tuple[np.ndarray, Blocks]:
        ea, Ja = _vector(c, 0, axis)
        eb, Jb = _vector(c, 1, axis)
        return ea - eb, [(0, Ja - Jb)]

    return f


def make_scalar_product(ia: int, ib: int) -> Callable:
    def f(c: Ctx) -> tuple[np.ndarray, Blocks]:
        ea, Ja = _vector(c, 0, ia)
        eb, Jb = _vector(c, 1, ib)
        val = np.sum(ea * eb, -1, keepdims=True)
        J = np.einsum("ni,nid->nd", eb, Ja) + np.einsum("ni,nid->nd", ea, Jb)
        return val, [(0, J[:, None, :])]

    return f


def f_q_itself(c: Ctx) -> tuple[np.ndarray, Blocks]:
    cols = c.data["cols"]
    N, D = len(c.s), c.ks.model.D
    J = np.zeros((N, len(cols), D))
    J[:, np.arange(len(cols)), cols] = 1.0
    return c.ks.vals[c.s][:, cols], [(0, J)]


def f_joint_limits(c: Ctx) -> tuple[np.ndarray, Blocks]:
    cols, lo, hi = c.data["cols"], c.data["lo"], c.data["hi"]
    q = c.ks.vals[c.s][:, cols]
    N, D, k = len(c.s), c.ks.model.D, len(cols)
    J = np.zeros((N, 2 * k, D))
    J[:, np.arange(k), cols] = 1.0
    J[:, k + np.arange(k), cols] = -1.0
    return np.concatenate([q - hi, lo - q], -1), [(0, J)]


def f_neg_distance(c: Ctx) -> tuple[np.ndarray, Blocks]:
    """Minus the signed distance between the two shapes [m] (positive when penetrating)."""
    N = len(c.s)
    d, J = pair_distances(c.ks, c.s, c.full(0), c.full(1))
    return -d[:, None], [(0, -J.reshape(N, 1, -1))]


def f_accumulated_collisions(c: Ctx) -> tuple[np.ndarray, Blocks]:
    """Sum of penetration depths [m] over all collision pairs that a bounding-sphere test keeps."""
    M, ks = c.ks.model, c.ks
    N, D = len(c.s), M.D
    val = np.zeros((N, 1))
    J = np.zeros((N, 1, D))
    margin = c.data.get("margin", 0.0)
    ss, aa, bb = [], [], []
    modes = M.slice_mode[c.s]
    for mode_id in (np.unique(modes) if len(M.modes) > 1 else (0,)):
        rows = np.flatnonzero(modes == mode_id) if len(M.modes) > 1 else np.arange(N)
        pairs = M.modes[mode_id].pairs
        if len(pairs) == 0:
            continue
        gap = lower_bound_gaps(ks, c.s[rows], pairs)
        r_i, p_i = np.nonzero(gap < margin)
        ss.append(rows[r_i])
        aa.append(pairs[p_i, 0])
        bb.append(pairs[p_i, 1])
    if ss:
        rows, a, b = np.concatenate(ss), np.concatenate(aa), np.concatenate(bb)
        if len(rows):  # distances first; witness points and Jacobians only where pairs penetrate
            d, _ = pair_distances(ks, c.s[rows], a, b, with_jacobian=False)
            pen = d < margin
            if pen.any():
                rows, a, b = rows[pen], a[pen], b[pen]
                d, Jd = pair_distances(ks, c.s[rows], a, b)
                pen = d < margin
                np.add.at(val[:, 0], rows[pen], margin - d[pen])
                np.add.at(J[:, 0], rows[pen], -Jd[pen])
    return val, [(0, J)]






def f_align_y_with_diff(c: Ctx) -> tuple[np.ndarray, Blocks]:
    """y axis of frame 0 (at slice s) cross the displacement of frame 1 from slice s-1 to s: zero
    when frame 1 moves along frame 0's y axis (rai's AlignYWithDiff)."""
    ks = c.ks
    y, Jy = _vector(c, 0, 1)
    f1 = c.frames[1]
    prev = np.maximum(c.s - 1, 0)
    x1, x0 = ks.p[c.s, f1], ks.p[prev, f1]
    J1 = ks.jac_origin(c.s, c.full(1))
    J0 = ks.jac_origin(prev, c.full(1))
    v = x1 - x0
    val = cross(y, v)
    # d(y x v) = -[v]x dy + [y]x dv
    return val, [(0, -skew(v) @ Jy + skew(y) @ J1), (-1, -skew(y) @ J0)]


def f_planar_motion(c: Ctx) -> tuple[np.ndarray, Blocks]:
    """In-plane manipulation: frame 0 stays in the xy-plane of frame 1 and turns only about its z:
    [height of frame 0 above frame 1's xy-plane, x0 . z1, y0 . z1] (target sets the height)."""
    v, Jv = _position_rel(c, 0, 1)
    z1, Jz1 = _vector(c, 1, 2)
    out, Js = [v[:, 2:3]], [Jv[:, 2:3]]
    for ax in (0, 1):
        e, Je = _vector(c, 0, ax)
        out.append(np.sum(e * z1, -1, keepdims=True))
        Js.append((np.einsum("ni,nid->nd", z1, Je) + np.einsum("ni,nid->nd", e, Jz1))[:, None])
    return np.concatenate(out, -1), [(0, np.concatenate(Js, 1))]


def f_camera_look_at(c: Ctx) -> tuple[np.ndarray, Blocks]:
    """Camera frame 0 looks at frame 1: frame 1's lateral offsets in the camera's image plane,
    divided by its depth (cameras look along their -z, as in MuJoCo and OpenGL)."""
    v, J = _position_rel(c, 1, 0)
    depth = np.maximum(-v[:, 2:3], 1e-3)
    lateral = v[:, :2] / depth
    # d(l / depth) = dl / depth + l / depth^2 * dv_z  (depth = -v_z)
    Jl = J[:, :2] / depth[..., None] + (v[:, :2] / depth**2)[..., None] * J[:, 2:3]
    return lateral, [(0, Jl)]


@dataclass(frozen=True)
class FeatureSpec:
    """One feature: its numpy value and Jacobian (``fn``), the frame counts it takes, its
    dimension, whether it reads shapes, and its compiled form (``kernel``: the feature id of
    ``komo.kernels.feature`` and two axis arguments; None where only numpy evaluates it)."""

    fn: Callable
    n_frames: tuple[int, ...]  # accepted frame counts
    dim: int | None  # None: depends on the problem (qItself, jointLimits)
    needs_shapes: bool = False
    kernel: tuple[int, int, int] | None = None


FEATURES: dict[FS, FeatureSpec] = {
    FS.position: FeatureSpec(f_position, (1,), 3, kernel=(K.POSITION, 0, 0)),
    FS.positionDiff: FeatureSpec(f_position_diff, (2,), 3, kernel=(K.POSITION_DIFF, 0, 0)),
    FS.positionRel: FeatureSpec(f_position_rel, (2,), 3, kernel=(K.POSITION_REL, 0, 0)),
    FS.quaternion: FeatureSpec(f_quaternion, (1,), 4, kernel=(K.QUATERNION, 0, 0)),
    FS.quaternionDiff: FeatureSpec(f_quaternion_diff, (2,), 4, kernel=(K.QUATERNION_DIFF, 0, 0)),
    FS.quaternionRel: FeatureSpec(f_quaternion_rel, (2,), 4, kernel=(K.QUATERNION_REL, 0, 0)),
    FS.poseRel: FeatureSpec(f_pose_rel, (2,), 7, kernel=(K.POSE_REL, 0, 0)),
    FS.qItself: FeatureSpec(f_q_itself, (0, 1, 2, 3, 4, 5, 6, 7, 8, 9), None, kernel=(K.Q_ITSELF, 0, 0)),
    FS.jointLimits: FeatureSpec(f_joint_limits, (0,), None, kernel=(K.JOINT_LIMITS, 0, 0)),
    # on shapes: the kernels evaluate them from komo.kernels' pair queries (feature id SHAPES)
    FS.distance: FeatureSpec(f_neg_distance, (2,), 1, True),
    FS.negDistance: FeatureSpec(f_neg_distance, (2,), 1, True),
    FS.accumulatedCollisions: FeatureSpec(f_accumulated_collisions, (0,), 1),
    FS.AlignYWithDiff: FeatureSpec(f_align_y_with_diff, (2,), 3, kernel=(K.ALIGN_Y_WITH_DIFF, 0, 0)),
    FS.planarMotion: FeatureSpec(f_planar_motion, (2,), 3, kernel=(K.PLANAR_MOTION, 0, 0)),
    FS.cameraLookAt: FeatureSpec(f_camera_look_at, (2,), 2, kernel=(K.CAMERA_LOOK_AT, 0, 0)),
}
for _a in "XYZ":
    FEATURES[FS[f"vector{_a}"]] = FeatureSpec(make_vector(AXES[_a]), (1,), 3, kernel=(K.VECTOR, AXES[_a], 0))
    FEATURES[FS[f"vector{_a}Diff"]] = FeatureSpec(make_vector_diff(AXES[_a]), (2,), 3,
                                                 kernel=(K.VECTOR_DIFF, AXES[_a], 0))
    for _b in "XYZ":
        FEATURES[FS[f"scalarProduct{_a}{_b}"]] = FeatureSpec(make_scalar_product(AXES[_a], AXES[_b]), (2,), 1,
                                                            kernel=(K.SCALAR_PRODUCT, AXES[_a], AXES[_b]))
