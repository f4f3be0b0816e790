"""Compiled (numba) kernels of the evaluation: forward kinematics, every feature (those on
shapes from the pair queries of ``narrowphase``), the assembly of residuals and Jacobians, and
the solver's dense Gauss-Newton step and banded normal matrix.

They compute exactly what the numpy code in ``config.py`` and ``features.py`` computes (the
tests compare them to rounding), one slice at a time in loops instead of batched numpy calls:
for the small problems of planning (one to a few hundred slices) numpy's per-call overhead, not
arithmetic, was the cost. Kernels are compiled on first use and cached on disk.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
from numba import njit

from planners.narrowphase import shape_queries


def kernel_cache_dir() -> Path:
    """Where numba caches these kernels: NUMBA_CACHE_DIR, else planners/__pycache__ where it is
    writable, else the user-wide cache (~/.cache/numba/...); numba's own choice, in its order."""
    from numba.core.caching import CacheImpl

    for locator in CacheImpl._locator_classes:
        found = locator.from_function(_locator_probe, __file__)
        if found is not None:
            return Path(found.get_cache_path())
    return Path(__file__).parent / "__pycache__"


def _locator_probe():  # a function of this file, for numba's cache locators
    pass


try:
    _CACHE = kernel_cache_dir()
except Exception:  # numba's locators are internal: never fail an import on them
    _CACHE = Path(os.environ.get("NUMBA_CACHE_DIR") or Path(__file__).parent / "__pycache__")
if not any(_CACHE.glob("kernels.*.nbi")):
    warnings.warn(f"planners: numba compiles the planning kernels on first use (one to two minutes on 2 cores); "
                  f"they are cached in {_CACHE} for later runs", stacklevel=2)

# feature ids of the compiled evaluation (planners.features.KERNEL_FEATURES maps FS to these)
POSITION, POSITION_DIFF, POSITION_REL, QUATERNION, QUATERNION_DIFF, QUATERNION_REL, POSE_REL = range(7)
VECTOR, VECTOR_DIFF, SCALAR_PRODUCT, Q_ITSELF, JOINT_LIMITS, ALIGN_Y_WITH_DIFF, PLANAR_MOTION = range(7, 14)
CAMERA_LOOK_AT, SHAPES = 14, 15
DOF_T, DOF_R, DOF_V = 0, 1, 2  # translation, hinge rotation, rotation-vector component


# --- small linear algebra -------------------------------------------------------------------
@njit(cache=True, inline="always")
def _skew_mul(v, J, out):
    """out = skew(v) @ J for J [3, D] (that is, v x each column)."""
    for d in range(J.shape[1]):
        out[0, d] = v[1] * J[2, d] - v[2] * J[1, d]
        out[1, d] = v[2] * J[0, d] - v[0] * J[2, d]
        out[2, d] = v[0] * J[1, d] - v[1] * J[0, d]


@njit(cache=True, inline="always")
def _mul44(A, B, out):
    for i in range(4):
        for j in range(4):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j] + A[i, 3] * B[3, j]


@njit(cache=True, inline="always")
def _rot_vec(T, v, out):
    """out = T[:3, :3] @ v."""
    for i in range(3):
        out[i] = T[i, 0] * v[0] + T[i, 1] * v[1] + T[i, 2] * v[2]


@njit(cache=True, inline="always")
def _rodrigues(axis, angle, R):
    """R = rotation by angle about the unit axis: c I + s [axis]x + (1 - c) axis axis^T."""
    s, c = np.sin(angle), np.cos(angle)
    x, y, z = axis[0], axis[1], axis[2]
    C = 1.0 - c
    R[0, 0], R[0, 1], R[0, 2] = c + C * x * x, C * x * y - s * z, C * x * z + s * y
    R[1, 0], R[1, 1], R[1, 2] = C * x * y + s * z, c + C * y * y, C * y * z - s * x
    R[2, 0], R[2, 1], R[2, 2] = C * x * z - s * y, C * y * z + s * x, c + C * z * z


@njit(cache=True)
def _rotvec_left_jacobian(v, out):
    th = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if th < 1e-6:
        a, b = 0.5, 1.0 / 6.0
    else:
        a, b = (1 - np.cos(th)) / th**2, (th - np.sin(th)) / th**3
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    KK = K @ K
    for i in range(3):
        for j in range(3):
            out[i, j] = (1.0 if i == j else 0.0) + a * K[i, j] + b * KK[i, j]


@njit(cache=True)
def quats_to_mats(Q):
    """Rotation matrices [N, 3, 3] of quaternions (w, x, y, z) [N, 4], normalized first."""
    out = np.empty((Q.shape[0], 3, 3))
    for k in range(Q.shape[0]):
        n = np.sqrt(Q[k, 0] ** 2 + Q[k, 1] ** 2 + Q[k, 2] ** 2 + Q[k, 3] ** 2)
        w, x, y, z = Q[k, 0] / n, Q[k, 1] / n, Q[k, 2] / n, Q[k, 3] / n
        out[k, 0, 0], out[k, 0, 1], out[k, 0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
        out[k, 1, 0], out[k, 1, 1], out[k, 1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
        out[k, 2, 0], out[k, 2, 1], out[k, 2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    return out


@njit(cache=True)
def _mat_to_quat(R, q):
    m00, m11, m22 = R[0, 0], R[1, 1], R[2, 2]
    c = np.array([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22])
    i = np.argmax(c)
    s = np.sqrt(max(c[i], 1e-12)) * 2
    r21, r12, r02, r20, r10, r01 = R[2, 1], R[1, 2], R[0, 2], R[2, 0], R[1, 0], R[0, 1]
    if i == 0:
        q[0], q[1], q[2], q[3] = s / 4, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif i == 1:
        q[0], q[1], q[2], q[3] = (r21 - r12) / s, s / 4, (r01 + r10) / s, (r02 + r20) / s
    elif i == 2:
        q[0], q[1], q[2], q[3] = (r02 - r20) / s, (r01 + r10) / s, s / 4, (r12 + r21) / s
    else:
        q[0], q[1], q[2], q[3] = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, s / 4
    sign = -1.0 if q[0] < 0 else 1.0
    nrm = np.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    for k in range(4):
        q[k] = q[k] * sign / nrm


@njit(cache=True)
def _quat_jac(q, W, out):
    """out [4, D] = d q for angular-velocity Jacobian W [3, D]: dq = 1/2 [0, w] * q."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    for d in range(W.shape[1]):
        a, b, c = W[0, d], W[1, d], W[2, d]
        out[0, d] = 0.5 * (-x * a - y * b - z * c)
        out[1, d] = 0.5 * (w * a + z * b - y * c)
        out[2, d] = 0.5 * (-z * a + w * b + x * c)
        out[3, d] = 0.5 * (y * a - x * b + w * c)


# --- forward kinematics -------------------------------------------------------------------
@njit(cache=True)
def link_form(order, parent, rel_R, rel_p, jpos, dof0, ndof, D):
    """Every frame as (link, fixed transform): the link is its nearest joint-frame ancestor-or-self
    (``jpos[f]`` >= 0: its position among the joints; Jn: the world). Frames in ``order`` (parents
    first). Returns frame_link [F], fix_R [F, 3, 3], fix_p [F, 3], per joint its link and the fixed
    transform from there to its pre-joint pose, anc [F, D]: which DOFs move each frame, and the
    fixed transforms as 4x4 matrices (joints [Jn, 4, 4], frames [F, 4, 4])."""
    F, Jn = parent.shape[0], dof0.shape[0]
    frame_link = np.full(F, Jn)
    fix_R, fix_p = np.empty((F, 3, 3)), np.empty((F, 3))
    pre_R, pre_p, joint_link = np.empty((Jn, 3, 3)), np.empty((Jn, 3)), np.full(Jn, Jn)
    anc = np.zeros((F, D), dtype=np.bool_)
    pre4, fix4 = np.zeros((Jn, 4, 4)), np.zeros((F, 4, 4))
    for i in order:
        par = parent[i]
        if par == F:
            link, R, p = Jn, np.eye(3), np.zeros(3)
        else:
            link, R, p = frame_link[par], fix_R[par], fix_p[par]
            anc[i] = anc[par]
        Rr, pr = R @ rel_R[i], R @ rel_p[i] + p
        ji = jpos[i]
        if ji >= 0:  # a joint frame's own pose is post-joint: its fixed transform is identity
            pre_R[ji], pre_p[ji], joint_link[ji] = Rr, pr, link
            frame_link[i], fix_R[i], fix_p[i] = ji, np.eye(3), np.zeros(3)
            anc[i, dof0[ji]:dof0[ji] + ndof[ji]] = True
        else:
            frame_link[i], fix_R[i], fix_p[i] = link, Rr, pr
    for f in range(F):
        fix4[f, :3, :3], fix4[f, :3, 3], fix4[f, 3, 3] = fix_R[f], fix_p[f], 1.0
    for j in range(Jn):
        pre4[j, :3, :3], pre4[j, :3, 3], pre4[j, 3, 3] = pre_R[j], pre_p[j], 1.0
    return frame_link, fix_R, fix_p, pre_R, pre_p, joint_link, anc, pre4, fix4


@njit(cache=True)
def forward(vals, slice_mode, dof_kind, dof_axis, dof_joint, joint_dof0, joint_ndof,
            joint_order, joint_link, pre, frame_link, fix, with_axes):
    """World poses R [S, F, 3, 3], p [S, F, 3] of all frames, and the world axes and origins of
    every DOF [S, D, 3] (when ``with_axes``), for values [S, D]; per mode (``slice_mode``) the
    joint order, links and fixed transforms (4x4) as ``KinematicModel`` compiles them."""
    S, D = vals.shape
    Jn = joint_dof0.shape[0]
    F = frame_link.shape[1]
    R = np.empty((S, F, 3, 3))
    p = np.empty((S, F, 3))
    dof_a = np.zeros((S, D if with_axes else 0, 3))
    dof_o = np.zeros((S, D if with_axes else 0, 3))
    T = np.empty((Jn + 1, 4, 4))
    Tpre = np.empty((Jn, 4, 4))
    Jt = np.eye(4)
    Jl = np.empty((3, 3))
    T[Jn] = np.eye(4)
    for s in range(S):
        mo = slice_mode[s]
        for k in range(Jn):
            ji = joint_order[mo, k]
            _mul44(T[joint_link[mo, ji]], pre[mo, ji], Tpre[ji])
            for i in range(3):  # the joint's own transform: translations, then the rotation
                for j in range(4):
                    Jt[i, j] = 1.0 if i == j else 0.0
            d0, nd = joint_dof0[ji], joint_ndof[ji]
            for d in range(d0, d0 + nd):
                if dof_kind[d] == DOF_T:
                    for i in range(3):
                        Jt[i, 3] += vals[s, d] * dof_axis[d, i]
                elif dof_kind[d] == DOF_R:
                    _rodrigues(dof_axis[d], vals[s, d], Jt)
                elif dof_kind[d] == DOF_V and (d == d0 or dof_kind[d - 1] != DOF_V):
                    v = vals[s, d:d + 3]
                    th = np.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
                    _rodrigues(v / (1.0 if th < 1e-12 else th), th, Jt)
            _mul44(Tpre[ji], Jt, T[ji])
        for f in range(F):
            A, B = T[frame_link[mo, f]], fix[mo, f]
            for i in range(3):
                for j in range(3):
                    R[s, f, i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]
                p[s, f, i] = A[i, 0] * B[0, 3] + A[i, 1] * B[1, 3] + A[i, 2] * B[2, 3] + A[i, 3]
        if with_axes:
            for d in range(D):
                ji = dof_joint[d]
                dof_o[s, d] = T[ji, :3, 3]
                if dof_kind[d] == DOF_V:
                    d0 = d
                    while d0 > joint_dof0[ji] and dof_kind[d0 - 1] == DOF_V:
                        d0 -= 1
                    _rotvec_left_jacobian(vals[s, d0:d0 + 3], Jl)
                    _rot_vec(Tpre[ji], np.ascontiguousarray(Jl[:, d - d0]), dof_a[s, d])
                else:
                    _rot_vec(Tpre[ji], dof_axis[d], dof_a[s, d])
    return R, p, dof_a, dof_o


# --- Jacobians of one slice -----------------------------------------------------------------
@njit(cache=True)
def _jac_point(s, f, x, mode, anc, dof_a, dof_o, dof_rot, out):
    """out [3, D]: Jacobian of the world point x fixed on frame f at slice s."""
    for d in range(out.shape[1]):
        if not anc[mode, f, d]:
            out[0, d] = out[1, d] = out[2, d] = 0.0
        elif dof_rot[d]:
            a, o = dof_a[s, d], dof_o[s, d]
            r0, r1, r2 = x[0] - o[0], x[1] - o[1], x[2] - o[2]
            out[0, d] = a[1] * r2 - a[2] * r1
            out[1, d] = a[2] * r0 - a[0] * r2
            out[2, d] = a[0] * r1 - a[1] * r0
        else:
            out[0, d], out[1, d], out[2, d] = dof_a[s, d, 0], dof_a[s, d, 1], dof_a[s, d, 2]


@njit(cache=True)
def _jac_rot(s, f, mode, anc, dof_a, dof_rot, out):
    """out [3, D]: angular-velocity Jacobian of frame f at slice s."""
    for d in range(out.shape[1]):
        if anc[mode, f, d] and dof_rot[d]:
            out[0, d], out[1, d], out[2, d] = dof_a[s, d, 0], dof_a[s, d, 1], dof_a[s, d, 2]
        else:
            out[0, d] = out[1, d] = out[2, d] = 0.0


@njit(cache=True)
def _position_rel(s, a, b, R, p, mode, anc, dof_a, dof_o, dof_rot, v_out, J_out):
    """Position of frame a in frame b's coordinates, and its Jacobian [3, D]."""
    D = J_out.shape[1]
    Ja, Jb, Wb = np.empty((3, D)), np.empty((3, D)), np.empty((3, D))
    _jac_point(s, a, p[s, a], mode, anc, dof_a, dof_o, dof_rot, Ja)
    _jac_point(s, b, p[s, b], mode, anc, dof_a, dof_o, dof_rot, Jb)
    _jac_rot(s, b, mode, anc, dof_a, dof_rot, Wb)
    v = p[s, a] - p[s, b]
    vW = np.empty((3, D))
    _skew_mul(v, Wb, vW)
    Rb = R[s, b]
    for i in range(3):
        v_out[i] = Rb[0, i] * v[0] + Rb[1, i] * v[1] + Rb[2, i] * v[2]
        for d in range(D):
            J_out[i, d] = (Rb[0, i] * (Ja[0, d] - Jb[0, d] + vW[0, d]) + Rb[1, i] * (Ja[1, d] - Jb[1, d] + vW[1, d])
                           + Rb[2, i] * (Ja[2, d] - Jb[2, d] + vW[2, d]))


@njit(cache=True)
def _quat_rel(s, a, b, R, mode, anc, dof_a, dof_rot, q_out, J_out):
    D = J_out.shape[1]
    Wa, Wb = np.empty((3, D)), np.empty((3, D))
    _jac_rot(s, a, mode, anc, dof_a, dof_rot, Wa)
    _jac_rot(s, b, mode, anc, dof_a, dof_rot, Wb)
    RbT = np.ascontiguousarray(R[s, b].T)
    _mat_to_quat(RbT @ R[s, a], q_out)
    _quat_jac(q_out, RbT @ (Wa - Wb), J_out)


@njit(cache=True)
def _vector(s, f, axis, R, mode, anc, dof_a, dof_rot, e_out, J_out):
    """Axis ``axis`` of frame f in world coordinates and its Jacobian (de = w x e)."""
    D = J_out.shape[1]
    W = np.empty((3, D))
    _jac_rot(s, f, mode, anc, dof_a, dof_rot, W)
    for i in range(3):
        e_out[i] = R[s, f, i, axis]
    _skew_mul(e_out, W, J_out)
    for i in range(3):
        for d in range(D):
            J_out[i, d] = -J_out[i, d]


@njit(cache=True)
def feature(fid, s, f0, f1, ia, ib, cols, lo, hi, R, p, vals, mode, anc, dof_a, dof_o, dof_rot, phi, J, Jprev):
    """One feature at slice s into phi [dim], J [dim, D] and (AlignYWithDiff only) Jprev, the
    block of slice s - 1. ia, ib: axes of vector features; cols, lo, hi: qItself/jointLimits."""
    D = J.shape[1]
    if fid == POSITION or fid == POSITION_DIFF:
        _jac_point(s, f0, p[s, f0], mode, anc, dof_a, dof_o, dof_rot, J)
        phi[:3] = p[s, f0]
        if fid == POSITION_DIFF:
            Jb = np.empty((3, D))
            _jac_point(s, f1, p[s, f1], mode, anc, dof_a, dof_o, dof_rot, Jb)
            phi[:3] -= p[s, f1]
            J[:3] -= Jb
    elif fid == POSITION_REL:
        _position_rel(s, f0, f1, R, p, mode, anc, dof_a, dof_o, dof_rot, phi[:3], J[:3])
    elif fid == QUATERNION:
        W = np.empty((3, D))
        _jac_rot(s, f0, mode, anc, dof_a, dof_rot, W)
        _mat_to_quat(R[s, f0], phi[:4])
        _quat_jac(phi[:4], W, J[:4])
    elif fid == QUATERNION_DIFF:
        Wa, Wb = np.empty((3, D)), np.empty((3, D))
        _jac_rot(s, f0, mode, anc, dof_a, dof_rot, Wa)
        _jac_rot(s, f1, mode, anc, dof_a, dof_rot, Wb)
        qa, qb = np.empty(4), np.empty(4)
        _mat_to_quat(R[s, f0], qa)
        _mat_to_quat(R[s, f1], qb)
        if qa @ qb < 0:
            qb = -qb
        Ja, Jb = np.empty((4, D)), np.empty((4, D))
        _quat_jac(qa, Wa, Ja)
        _quat_jac(qb, Wb, Jb)
        phi[:4] = qa - qb
        J[:4] = Ja - Jb
    elif fid == QUATERNION_REL:
        _quat_rel(s, f0, f1, R, mode, anc, dof_a, dof_rot, phi[:4], J[:4])
    elif fid == POSE_REL:
        _position_rel(s, f0, f1, R, p, mode, anc, dof_a, dof_o, dof_rot, phi[:3], J[:3])
        _quat_rel(s, f0, f1, R, mode, anc, dof_a, dof_rot, phi[3:7], J[3:7])
    elif fid == VECTOR:
        _vector(s, f0, ia, R, mode, anc, dof_a, dof_rot, phi[:3], J[:3])
    elif fid == VECTOR_DIFF:
        eb, Jb = np.empty(3), np.empty((3, D))
        _vector(s, f0, ia, R, mode, anc, dof_a, dof_rot, phi[:3], J[:3])
        _vector(s, f1, ia, R, mode, anc, dof_a, dof_rot, eb, Jb)
        phi[:3] -= eb
        J[:3] -= Jb
    elif fid == SCALAR_PRODUCT:
        ea, eb, Ja, Jb = np.empty(3), np.empty(3), np.empty((3, D)), np.empty((3, D))
        _vector(s, f0, ia, R, mode, anc, dof_a, dof_rot, ea, Ja)
        _vector(s, f1, ib, R, mode, anc, dof_a, dof_rot, eb, Jb)
        phi[0] = ea[0] * eb[0] + ea[1] * eb[1] + ea[2] * eb[2]
        for d in range(D):
            J[0, d] = (eb[0] * Ja[0, d] + eb[1] * Ja[1, d] + eb[2] * Ja[2, d]
                       + ea[0] * Jb[0, d] + ea[1] * Jb[1, d] + ea[2] * Jb[2, d])
    elif fid == Q_ITSELF or fid == JOINT_LIMITS:
        k = cols.shape[0]
        J[:] = 0.0
        for i in range(k):
            q = vals[s, cols[i]]
            if fid == Q_ITSELF:
                phi[i] = q
                J[i, cols[i]] = 1.0
            else:
                phi[i], phi[k + i] = q - hi[i], lo[i] - q
                J[i, cols[i]], J[k + i, cols[i]] = 1.0, -1.0
    elif fid == ALIGN_Y_WITH_DIFF:
        y, Jy = np.empty(3), np.empty((3, D))
        _vector(s, f0, 1, R, mode, anc, dof_a, dof_rot, y, Jy)
        prev = max(s - 1, 0)
        J1, J0 = np.empty((3, D)), np.empty((3, D))
        _jac_point(s, f1, p[s, f1], mode, anc, dof_a, dof_o, dof_rot, J1)
        _jac_point(prev, f1, p[prev, f1], mode, anc, dof_a, dof_o, dof_rot, J0)
        v = p[s, f1] - p[prev, f1]
        phi[0] = y[1] * v[2] - y[2] * v[1]
        phi[1] = y[2] * v[0] - y[0] * v[2]
        phi[2] = y[0] * v[1] - y[1] * v[0]
        A, B = np.empty((3, D)), np.empty((3, D))
        _skew_mul(v, Jy, A)
        _skew_mul(y, J1, B)
        J[:3] = B - A
        _skew_mul(y, J0, Jprev[:3])
        Jprev[:3] = -Jprev[:3]
    elif fid == PLANAR_MOTION:
        v, Jv = np.empty(3), np.empty((3, D))
        _position_rel(s, f0, f1, R, p, mode, anc, dof_a, dof_o, dof_rot, v, Jv)
        z1, Jz1 = np.empty(3), np.empty((3, D))
        _vector(s, f1, 2, R, mode, anc, dof_a, dof_rot, z1, Jz1)
        phi[0] = v[2]
        J[0] = Jv[2]
        e, Je = np.empty(3), np.empty((3, D))
        for ax in range(2):
            _vector(s, f0, ax, R, mode, anc, dof_a, dof_rot, e, Je)
            phi[1 + ax] = e[0] * z1[0] + e[1] * z1[1] + e[2] * z1[2]
            for d in range(D):
                J[1 + ax, d] = (z1[0] * Je[0, d] + z1[1] * Je[1, d] + z1[2] * Je[2, d]
                                + e[0] * Jz1[0, d] + e[1] * Jz1[1, d] + e[2] * Jz1[2, d])
    elif fid == CAMERA_LOOK_AT:
        v, Jv = np.empty(3), np.empty((3, D))
        _position_rel(s, f1, f0, R, p, mode, anc, dof_a, dof_o, dof_rot, v, Jv)
        depth = max(-v[2], 1e-3)
        for i in range(2):
            phi[i] = v[i] / depth
            for d in range(D):
                J[i, d] = Jv[i, d] / depth + v[i] / depth**2 * Jv[2, d]


@njit(cache=True)
def pair_jacobians(s, a, b, pa, pb, nrm, slice_mode, anc, dof_a, dof_o, dof_rot):
    """Jacobians [N, D] of pair distances from their witness points pa, pb and normals (a to b):
    d(dist) = n . (dpb - dpa)."""
    N, D = s.shape[0], dof_a.shape[1]
    out = np.empty((N, D))
    Ja, Jb = np.empty((3, D)), np.empty((3, D))
    for i in range(N):
        mode = slice_mode[s[i]]
        _jac_point(s[i], a[i], pa[i], mode, anc, dof_a, dof_o, dof_rot, Ja)
        _jac_point(s[i], b[i], pb[i], mode, anc, dof_a, dof_o, dof_rot, Jb)
        for d in range(D):
            out[i, d] = (nrm[i, 0] * (Jb[0, d] - Ja[0, d]) + nrm[i, 1] * (Jb[1, d] - Ja[1, d])
                         + nrm[i, 2] * (Jb[2, d] - Ja[2, d]))
    return out


# --- the objectives of a problem ------------------------------------------------------------
@njit(cache=True)
def evaluate(R, p, vals, slice_mode, anc, dof_a, dof_o, dof_rot, n, T,
             o_int, o_float, sl_flat, sc_flat, tg_flat, cols_flat, lo_flat, hi_flat,
             n_groups, w_s, w_a, w_b, w_group, w_const, w_below, w_dist, w_pa, w_pb, w_n, r, Jd, t_rows, t_cols, t_vals):
    """Residuals of the compiled objectives into r, their Jacobian into Jd (dense [rows, vars])
    or, where Jd has no rows, as triplets; returns the triplet count.

    Per objective o_int holds (feature id, frame 0, frame 1, axis a, axis b, order, dim, rows,
    first row, has target, slice offset, slice count, scale offset, target offset, cols offset,
    cols count, first shape group, diagonal scale), o_float the 1 / tau^order factor; scales are
    [rows, dim] matrices row by row, or their diagonal. Features on shapes (SHAPES: distances and accumulated collisions, order
    0) read their values from the pair queries w_* (``shape_queries``): per query its slice,
    shapes, group (the objective's first group plus the slice's position), a constant, a bound,
    the distance, witness points and normal; a group's value is the sum of (constant - distance)
    over its queries closer than their bound."""
    D = dof_a.shape[1]
    g_phi = np.zeros(n_groups)
    g_J = np.zeros((n_groups, D))
    for k in range(w_group.shape[0]):
        if not w_dist[k] < w_below[k]:  # apart by at least the margin (collisions): no term
            continue
        g = w_group[k]
        g_phi[g] += w_const[k] - w_dist[k]
        pj = pair_jacobians(w_s[k:k + 1], w_a[k:k + 1], w_b[k:k + 1], w_pa[k:k + 1], w_pb[k:k + 1], w_n[k:k + 1],
                            slice_mode, anc, dof_a, dof_o, dof_rot)
        g_J[g] -= pj[0]
    m = D - n
    dense = Jd.shape[0] > 0
    nt = 0
    coef = np.array([[1.0, 0.0, 0.0], [1.0, -1.0, 0.0], [1.0, -2.0, 1.0]])
    dmax = max(7, np.max(o_int[:, 6])) if o_int.shape[0] else 7
    phi = np.empty(dmax)
    Jf = np.empty((dmax, D))
    Jp = np.empty((dmax, D))
    acc = np.empty(dmax)
    B = np.empty((max(dmax, np.max(o_int[:, 7]) if o_int.shape[0] else 1), D))
    for o in range(o_int.shape[0]):
        fid, f0, f1, ia, ib, order, dim, rows = o_int[o, 0], o_int[o, 1], o_int[o, 2], o_int[o, 3], \
            o_int[o, 4], o_int[o, 5], o_int[o, 6], o_int[o, 7]
        row0, has_tg, sl0, ns = o_int[o, 8], o_int[o, 9], o_int[o, 10], o_int[o, 11]
        sc0, tg0, c0, nc = o_int[o, 12], o_int[o, 13], o_int[o, 14], o_int[o, 15]
        diag = o_int[o, 17] != 0
        inv = o_float[o]
        sc = sc_flat[sc0:sc0 + (rows if diag else rows * dim)]  # the diagonal, or the matrix row by row
        tg = tg_flat[tg0:tg0 + dim]
        cols, lo, hi = cols_flat[c0:c0 + nc], lo_flat[c0:c0 + nc], hi_flat[c0:c0 + nc]
        ph, Jfd, Jpd = phi[:dim], Jf[:dim], Jp[:dim]
        for i in range(ns):
            s = sl_flat[sl0 + i]
            acc[:dim] = 0.0
            rbase = row0 + i * rows
            for j in range(order + 1):
                c = coef[order, j]
                sj = max(s - j, 0)
                if fid == SHAPES:
                    ph[0] = g_phi[o_int[o, 16] + i]
                    Jfd[0] = g_J[o_int[o, 16] + i]
                else:
                    feature(fid, sj, f0, f1, ia, ib, cols, lo, hi, R, p, vals, slice_mode[sj], anc, dof_a, dof_o,
                            dof_rot, ph, Jfd, Jpd)
                if has_tg and order == 0:
                    ph -= tg
                acc[:dim] += c * ph
                for blk in range(2 if fid == ALIGN_Y_WITH_DIFF else 1):
                    at = sj - blk
                    if at < 1:
                        continue
                    Jsrc = Jfd if blk == 0 else Jpd
                    for a in range(rows):  # B = c / tau^order * scale @ J
                        if diag:
                            f = c * inv * sc[a]
                            for d in range(D):
                                B[a, d] = f * Jsrc[a, d]
                            continue
                        for d in range(D):
                            v = 0.0
                            for q in range(dim):
                                v += sc[a * dim + q] * Jsrc[q, d]
                            B[a, d] = c * inv * v
                    if dense:
                        for a in range(rows):
                            for d in range(n):
                                Jd[rbase + a, (at - 1) * n + d] += B[a, d]
                            for d in range(m):
                                Jd[rbase + a, T * n + d] += B[a, n + d]
                    else:
                        for a in range(rows):
                            for d in range(D):
                                if B[a, d] == 0.0:  # structural zeros (joint features, static frames)
                                    continue
                                t_rows[nt] = rbase + a
                                t_cols[nt] = (at - 1) * n + d if d < n else T * n + d - n
                                t_vals[nt] = B[a, d]
                                nt += 1
            val = acc[:dim] * inv if order else acc[:dim].copy()
            if has_tg and order:
                val -= tg
            for a in range(rows):
                if diag:
                    r[rbase + a] = sc[a] * val[a]
                    continue
                v = 0.0
                for q in range(dim):
                    v += sc[a * dim + q] * val[q]
                r[rbase + a] = v
    return nt


# --- the solver's inner step (dense problems) -----------------------------------------------
@njit(cache=True)
def _row_weight(kind, r, lam, mu):
    """(w, b) of one row in the augmented Lagrangian sum w r^2 + b r (kinds: 0 sos, 1 eq, 2 ineq)."""
    if kind == 0:
        return 1.0, 0.0
    if kind == 1 or r > 0 or lam > 0:
        return mu, lam
    return 0.0, 0.0


@njit(cache=True)
def merit(r, kinds, lam, mu):
    """The augmented Lagrangian: sum of squares, plus mu h^2 + lambda h over equalities and active
    inequalities (positive, or with a positive multiplier)."""
    F = 0.0
    for i in range(r.shape[0]):
        w, b = _row_weight(kinds[i], r[i], lam[i], mu)
        F += w * r[i] * r[i] + b * r[i]
    return F


@njit(cache=True)
def gauss_newton_step(J, r, kinds, lam, mu, x, lo, hi, damping, max_step):
    """The damped Gauss-Newton step on the augmented Lagrangian, as ``nlp._solve_once`` takes it
    for dense Jacobians: variables at a bound that the gradient pushes outward stay fixed, the step
    is capped at max_step and projected onto the bounds. Returns (step, gradient)."""
    R, n = J.shape
    g, w2 = np.empty(R), np.empty(R)
    for i in range(R):
        w, b = _row_weight(kinds[i], r[i], lam[i], mu)
        g[i] = 2 * w * r[i] + b
        w2[i] = 2 * w
    grad = J.T @ g
    H = (J.T * w2) @ J
    rhs = np.empty(n)
    for j in range(n):
        fixed = (x[j] <= lo[j] + 1e-9 and grad[j] > 0) or (x[j] >= hi[j] - 1e-9 and grad[j] < 0)
        rhs[j] = 0.0 if fixed else -grad[j]
        H[j, j] += damping + (1e12 if fixed else 0.0)
    step = np.linalg.solve(H, rhs)
    big = np.max(np.abs(step)) if n else 0.0
    if big > max_step:
        step *= max_step / big
    for j in range(n):
        step[j] = min(max(x[j] + step[j], lo[j]), hi[j]) - x[j]
    return step, grad


@njit(cache=True)
def banded_normal_matrix(indptr, indices, data, w, n, damping):
    """J^T diag(w) J + diag(damping) of a CSR Jacobian in LAPACK's upper banded form ab
    [u + 1, n] (ab[u + i - j, j] = H[i, j], i <= j), or an empty array when the bandwidth u is
    not below n / 4 (then a sparse factorization is quicker)."""
    R = indptr.shape[0] - 1
    u = 0
    for r in range(R):
        if indptr[r + 1] > indptr[r]:
            lo, hi = n, -1
            for k in range(indptr[r], indptr[r + 1]):
                lo, hi = min(lo, indices[k]), max(hi, indices[k])
            u = max(u, hi - lo)
    if u >= n // 4:
        return np.zeros((0, n))
    ab = np.zeros((u + 1, n))
    for r in range(R):
        if w[r] == 0.0:
            continue
        for k in range(indptr[r], indptr[r + 1]):
            ck, vk = indices[k], w[r] * data[k]
            for q in range(indptr[r], indptr[r + 1]):
                cq = indices[q]
                if ck < cq or (ck == cq and k == q):
                    ab[u + ck - cq, cq] += vk * data[q]
                elif ck == cq and k < q:  # duplicate entries of one column: both cross terms
                    ab[u, cq] += 2 * vk * data[q]
    for j in range(n):
        ab[u, j] += damping[j]
    return ab


@njit(cache=True)
def triplets_to_csr(n_rows, rows, cols, vals):
    """CSR arrays (indptr, indices, data) of (row, column, value) triplets, by a counting sort on
    rows (duplicates are kept; CSR products sum them)."""
    indptr = np.zeros(n_rows + 1, np.int64)
    for r in rows:
        indptr[r + 1] += 1
    for i in range(n_rows):
        indptr[i + 1] += indptr[i]
    fill = indptr[:-1].copy()
    indices, data = np.empty(rows.shape[0], np.int64), np.empty(rows.shape[0])
    for k in range(rows.shape[0]):
        j = fill[rows[k]]
        indices[j], data[j] = cols[k], vals[k]
        fill[rows[k]] += 1
    return indptr, indices, data


@njit(cache=True)
def evaluate_at(x, q0, T, n, slice_mode, dof_kind, dof_axis, dof_joint, joint_dof0, joint_ndof, joint_order,
                joint_link, pre, frame_link, fix, anc, dof_rot,
                o_int, o_float, sl_flat, sc_flat, tg_flat, cols_flat, lo_flat, hi_flat, n_groups,
                q_s, q_a, q_b, q_g, q_c, q_below, c_slices, c_ptr, c_g0, c_margin, radius,
                pair_ptr, pairs, box_ptr, box_col, box_frame, box_sign, box_half, box_rad,
                is_capsule, is_box, capsule, half, inflate, r, Jd, t_rows, t_cols, t_vals):
    """One evaluation at the decision variables x: the values of every slice (the prefix q0
    first), forward kinematics, the pair queries and, where every query has a closed-form
    answer, all objectives (``evaluate``). Returns the triplet count (-1: some pair queries are
    left to coal; the caller answers them and calls ``evaluate``), the values, the kinematic state
    and the pair queries."""
    D = dof_kind.shape[0]
    vals = np.empty((T + 1, D))
    vals[0, :n] = q0
    for t in range(T):
        vals[t + 1, :n] = x[t * n:(t + 1) * n]
    for t in range(T + 1):
        vals[t, n:] = x[T * n:]
    R, p, dof_a, dof_o = forward(vals, slice_mode, dof_kind, dof_axis, dof_joint, joint_dof0, joint_ndof,
                                 joint_order, joint_link, pre, frame_link, fix, True)
    s, a, b, g, const, below, d, pa, pb, nrm, done = shape_queries(
        p, R, slice_mode, q_s, q_a, q_b, q_g, q_c, q_below, c_slices, c_ptr, c_g0, c_margin, radius, pair_ptr,
        pairs, box_ptr, box_col, box_frame, box_sign, box_half, box_rad, is_capsule, is_box, capsule, half, inflate)
    nt = -1
    if np.all(done):
        nt = evaluate(R, p, vals, slice_mode, anc, dof_a, dof_o, dof_rot, n, T, o_int, o_float, sl_flat, sc_flat,
                      tg_flat, cols_flat, lo_flat, hi_flat, n_groups, s, a, b, g, const, below, d, pa, pb, nrm,
                      r, Jd, t_rows, t_cols, t_vals)
    return nt, vals, R, p, dof_a, dof_o, s, a, b, g, const, below, d, pa, pb, nrm, done


@njit(cache=True)
def residual_summary(r, kinds):
    """(largest |h|, largest g (at least 0), sum |h|, sum max(0, g), sum of squares) of the
    residuals r by kind (0 sos, 1 eq, 2 ineq): what a solver's result reports. A NaN residual
    counts as an infinite violation (numba's max(a, nan) would drop it)."""
    max_eq = max_ineq = eq = ineq = sos = 0.0
    for i in range(r.shape[0]):
        v = r[i] if r[i] == r[i] else np.inf
        if kinds[i] == 0:
            sos += v * v
        elif kinds[i] == 1:
            max_eq, eq = max(max_eq, abs(v)), eq + abs(v)
        else:
            max_ineq, ineq = max(max_ineq, v), ineq + max(v, 0.0)
    return max_eq, max_ineq, eq, ineq, sos
