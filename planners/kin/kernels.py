"""Compiled (numba) kernels of the kinematics: forward kinematics of all slices, point and rotation Jacobians.

They compute exactly what the numpy code in ``kin.model`` computes (the tests compare them to
rounding), one slice at a time in loops instead of batched numpy calls: for the small problems
of planning (one to a few hundred slices) numpy's per-call overhead, not arithmetic, was the cost.
Kernels are compiled on first use and cached on disk (``planners.kernel_cache``).
Kernels that neither allocate nor return arrays are compiled without numba's reference counts
(``_nrt=False``, docs/architecture.md): they take views, write into their callers' buffers and return numbers.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from planners.buffers import take

DOF_T, DOF_R, DOF_V = 0, 1, 2  # translation, hinge rotation, rotation-vector component


# --- small linear algebra -------------------------------------------------------------------
@njit(cache=True, inline="always")
def _skew_mul(v, J, out):
    """out = skew(v) @ J for J [3, D] (that is, v x each column)."""
    v0, v1, v2 = v[0], v[1], v[2]  # (held in registers: out may alias v)
    for d in range(J.shape[1]):
        out[0, d] = v1 * J[2, d] - v2 * J[1, d]
        out[1, d] = v2 * J[0, d] - v0 * J[2, d]
        out[2, d] = v0 * J[1, d] - v1 * J[0, d]


@njit(cache=True, inline="always")
def _rodrigues(axis, angle, R):
    """R = rotation by angle about the unit axis: c I + s [axis]x + (1 - c) axis axis^T."""
    s, c = np.sin(angle), np.cos(angle)
    x, y, z = axis[0], axis[1], axis[2]
    C = 1.0 - c
    R[0, 0], R[0, 1], R[0, 2] = c + C * x * x, C * x * y - s * z, C * x * z + s * y
    R[1, 0], R[1, 1], R[1, 2] = C * x * y + s * z, c + C * y * y, C * y * z - s * x
    R[2, 0], R[2, 1], R[2, 2] = C * x * z - s * y, C * y * z + s * x, c + C * z * z


@njit(cache=True, _nrt=False)
def _rotvec_left_jacobian(v, out):
    th = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if th < 1e-6:
        a, b = 0.5, 1.0 / 6.0
    else:
        a, b = (1 - np.cos(th)) / th**2, (th - np.sin(th)) / th**3
    # I + a K + b K^2 with K = [v]x, K^2 = v v^T - |v|^2 I (no temporaries: this runs per DOF and slice)
    x, y, z = v[0], v[1], v[2]
    n2 = x * x + y * y + z * z
    out[0, 0], out[0, 1], out[0, 2] = 1.0 + b * (x * x - n2), -a * z + b * x * y, a * y + b * x * z
    out[1, 0], out[1, 1], out[1, 2] = a * z + b * x * y, 1.0 + b * (y * y - n2), -a * x + b * y * z
    out[2, 0], out[2, 1], out[2, 2] = -a * y + b * x * z, a * x + b * y * z, 1.0 + b * (z * z - n2)


@njit(cache=True)
def quats_to_mats(Q):
    """Rotation matrices [N, 3, 3] of quaternions (w, x, y, z) [N, 4], normalized first."""
    out = np.empty((Q.shape[0], 3, 3))
    for k in range(Q.shape[0]):
        _quat_to_mat_into(Q[k], out, k)
    return out


@njit(cache=True, _nrt=False)
def _quat_to_mat_into(q, out, k):
    """out[k] = the rotation of the quaternion q[:4] (w, x, y, z), normalized first
    (``geom.rotations.quat_to_mat``'s arithmetic, term by term: the same bits)."""
    n = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    w, x, y, z = q[0] / n, q[1] / n, q[2] / n, q[3] / n
    out[k, 0, 0], out[k, 0, 1], out[k, 0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    out[k, 1, 0], out[k, 1, 1], out[k, 1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    out[k, 2, 0], out[k, 2, 1], out[k, 2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)


@njit(cache=True, _nrt=False)
def _mat_to_quat(R, q):
    m00, m11, m22 = R[0, 0], R[1, 1], R[2, 2]
    c0, c1, c2, c3 = 1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22
    i, ci = 0, c0  # the first largest, as np.argmax (no array: this runs per feature and slice)
    if c1 > ci:
        i, ci = 1, c1
    if c2 > ci:
        i, ci = 2, c2
    if c3 > ci:
        i, ci = 3, c3
    s = np.sqrt(max(ci, 1e-12)) * 2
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


@njit(cache=True, _nrt=False)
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
@njit(cache=True, _nrt=False)
def _transforms_into(order, parent, rel_R, rel_p, jpos, pre4, fix4):
    """Every frame's fixed transform from its link into fix4 [F, 4, 4] (identity for joint frames,
    whose own pose is post-joint) and each joint frame's from its link to its pre-joint pose into
    pre4 [Jn, 4, 4] (the link: the nearest joint-frame ancestor-or-self, see ``link_form``); frames
    in ``order``, parents first, a frame's transform read back from fix4 for its children."""
    F = parent.shape[0]
    for k in range(order.shape[0]):
        i = order[k]
        par, ji = parent[i], jpos[i]
        out = pre4[ji] if ji >= 0 else fix4[i]  # where the pose relative to the link goes
        if par == F:  # below the world: the relative pose itself
            for a in range(3):
                out[a, 3] = rel_p[i, a]
                for b in range(3):
                    out[a, b] = rel_R[i, a, b]
        else:  # the parent's fixed transform, then the relative pose
            for a in range(3):
                v = fix4[par, a, 3]
                for b in range(3):
                    v += fix4[par, a, b] * rel_p[i, b]
                    acc = 0.0
                    for c in range(3):
                        acc += fix4[par, a, c] * rel_R[i, c, b]
                    out[a, b] = acc
                out[a, 3] = v
        out[3, 0], out[3, 1], out[3, 2], out[3, 3] = 0.0, 0.0, 0.0, 1.0
        if ji >= 0:  # a joint frame's own pose is post-joint: its fixed transform is identity
            for a in range(4):
                for b in range(4):
                    fix4[i, a, b] = 1.0 if a == b else 0.0


@njit(cache=True)
def link_form(order, parent, rel_R, rel_p, jpos, dof0, ndof, D):
    """Every frame as (link, fixed transform): the link is its nearest joint-frame ancestor-or-self
    (``jpos[f]`` >= 0: its position among the joints; Jn: the world). Frames in ``order`` (parents
    first). Returns frame_link [F], fix_R [F, 3, 3], fix_p [F, 3], per joint its link and the fixed
    transform from there to its pre-joint pose, anc [F, D]: which DOFs move each frame, and the
    fixed transforms as 4x4 matrices (joints [Jn, 4, 4], frames [F, 4, 4]; ``_transforms_into``'s)."""
    F, Jn = parent.shape[0], dof0.shape[0]
    pre4, fix4 = np.empty((Jn, 4, 4)), np.empty((F, 4, 4))
    _transforms_into(order, parent, rel_R, rel_p, jpos, pre4, fix4)
    frame_link, joint_link = np.full(F, Jn), np.full(Jn, Jn)
    anc = np.zeros((F, D), dtype=np.bool_)
    for i in order:
        par, ji = parent[i], jpos[i]
        link = Jn
        if par != F:
            link = frame_link[par]
            anc[i] = anc[par]
        if ji >= 0:  # a joint frame is its own link; its DOFs move it
            joint_link[ji], frame_link[i] = link, ji
            anc[i, dof0[ji]:dof0[ji] + ndof[ji]] = True
        else:
            frame_link[i] = link
    return (frame_link, np.ascontiguousarray(fix4[:, :3, :3]), np.ascontiguousarray(fix4[:, :3, 3]),
            np.ascontiguousarray(pre4[:, :3, :3]), np.ascontiguousarray(pre4[:, :3, 3]), joint_link, anc, pre4, fix4)


@njit(cache=True)
def slide(rel_R, rel_p, idx, axes, q):
    """Fold slider joints into their frames' relative poses (in place): frame idx[k] shifts by
    q[k] along its axis axes[k] (in the frame's pre-joint coordinates)."""
    for k in range(idx.shape[0]):
        i = idx[k]
        for a in range(3):
            rel_p[i, a] += q[k] * (rel_R[i, a, 0] * axes[k, 0] + rel_R[i, a, 1] * axes[k, 1] + rel_R[i, a, 2] * axes[k, 2])


@njit(cache=True)
def mode_transforms(orders, parents, rel_R, rel_p, switched, jpos, dof0, ndof, D, moved, moved_poses):
    """Every mode's fixed transforms as ``forward`` takes them (``_transforms_into``'s pre4 [modes,
    Jn, 4, 4] and fix4 [modes, F, 4, 4]); mode mi > 0 re-parents switched[mi - 1] with
    zero relative transform, on top of the modes before it. The frames ``moved`` [k] have the
    relative poses ``moved_poses`` [k, 7] (quaternion, position) in place of rel_R's and rel_p's
    rows. Only the transforms (``_transforms_into``, no link form): it runs in every compiled solve."""
    M, F, Jn = orders.shape[0], parents.shape[1], dof0.shape[0]
    pre4, fix4 = np.empty((M, Jn, 4, 4)), np.empty((M, F, 4, 4))
    R, p = rel_R.copy(), rel_p.copy()
    for k in range(moved.shape[0]):
        i, q = moved[k], moved_poses[k]
        _quat_to_mat_into(q, R, i)
        p[i, 0], p[i, 1], p[i, 2] = q[4], q[5], q[6]
    for mi in range(M):
        if mi:
            c = switched[mi - 1]
            for a in range(3):
                p[c, a] = 0.0
                for b in range(3):
                    R[c, a, b] = 1.0 if a == b else 0.0
        _transforms_into(orders[mi], parents[mi], R, p, jpos, pre4[mi], fix4[mi])
    return pre4, fix4


@njit(cache=True)
def forward(vals, slice_mode, dof_kind, dof_axis, dof_joint, joint_dof0, joint_ndof,
            joint_order, joint_link, pre, frame_link, fix, with_axes):
    """World poses R [S, F, 3, 3], p [S, F, 3] of all frames, and the world axes and origins of
    every DOF [S, D, 3] (when ``with_axes``), for values [S, D]; per mode (``slice_mode``) the
    joint order, links and fixed transforms (4x4) as ``KinematicModel`` compiles them."""
    S, D = vals.shape
    F = frame_link.shape[1]
    R = np.empty((S, F, 3, 3))
    p = np.empty((S, F, 3))
    dof_a = np.zeros((S, D if with_axes else 0, 3))
    dof_o = np.zeros((S, D if with_axes else 0, 3))
    forward_into(vals, 0, slice_mode, dof_kind, dof_axis, dof_joint, joint_dof0, joint_ndof, joint_order, joint_link,
                 pre, frame_link, fix, R, p, dof_a, dof_o, new_forward_scratch(joint_dof0.shape[0]))
    return R, p, dof_a, dof_o


@njit(cache=True, inline="always")
def forward_scratch_size(Jn):
    """How many floats ``take_forward_scratch`` takes for Jn joints."""
    return (2 * Jn + 1) * 16 + 28


@njit(cache=True, inline="always")
def take_forward_scratch(fb, at, Jn):
    """``forward_into``'s scratch for Jn joints as views of fb from element ``at``: their transforms
    (and the world's) [Jn + 1, 4, 4], those before their joint [Jn, 4, 4], one joint's own [4, 4],
    a rotation-vector Jacobian [3, 3] and a vector [3]; and the element after them."""
    T, at = take(fb, at, (Jn + 1, 4, 4))
    Tpre, at = take(fb, at, (Jn, 4, 4))
    Jt, at = take(fb, at, (4, 4))
    Jl, at = take(fb, at, (3, 3))
    Jv, at = take(fb, at, (3,))
    return (T, Tpre, Jt, Jl, Jv), at


@njit(cache=True)
def new_forward_scratch(Jn):
    """``forward_into``'s scratch for Jn joints (``take_forward_scratch``), in a buffer of its own."""
    return take_forward_scratch(np.empty(forward_scratch_size(Jn)), 0, Jn)[0]


@njit(cache=True, _nrt=False)
def forward_into(vals, s0, slice_mode, dof_kind, dof_axis, dof_joint, joint_dof0, joint_ndof,
                 joint_order, joint_link, pre, frame_link, fix, R, p, dof_a, dof_o, scratch):
    """``forward`` into R, p, dof_a, dof_o (no DOF axes where dof_a has no columns) for slices s0
    and after: the rows before are left as they are. scratch: ``new_forward_scratch``. (Indexed
    element by element, no views: each view costs two atomic reference counts.)"""
    S, D = vals.shape
    Jn = joint_dof0.shape[0]
    F = frame_link.shape[1]
    with_axes = dof_a.shape[1] > 0
    T, Tpre, Jt, Jl, Jv = scratch
    for i in range(4):
        for j in range(4):
            T[Jn, i, j] = Jt[i, j] = 1.0 if i == j else 0.0
    for s in range(s0, S):
        mo = slice_mode[s]
        for k in range(Jn):
            ji = joint_order[mo, k]
            lk = joint_link[mo, ji]
            for i in range(4):  # Tpre[ji] = T[lk] @ pre[mo, ji]
                for j in range(4):
                    Tpre[ji, i, j] = (T[lk, i, 0] * pre[mo, ji, 0, j] + T[lk, i, 1] * pre[mo, ji, 1, j]
                                      + T[lk, i, 2] * pre[mo, ji, 2, j] + T[lk, i, 3] * pre[mo, ji, 3, j])
            for i in range(3):  # the joint's own transform: translations, then the rotation
                for j in range(4):
                    Jt[i, j] = 1.0 if i == j else 0.0
            d0, nd = joint_dof0[ji], joint_ndof[ji]
            for d in range(d0, d0 + nd):
                if dof_kind[d] == DOF_T:
                    for i in range(3):
                        Jt[i, 3] += vals[s, d] * dof_axis[d, i]
                elif dof_kind[d] == DOF_R:
                    Jv[0], Jv[1], Jv[2] = dof_axis[d, 0], dof_axis[d, 1], dof_axis[d, 2]
                    _rodrigues(Jv, vals[s, d], Jt)
                elif dof_kind[d] == DOF_V and (d == d0 or dof_kind[d - 1] != DOF_V):
                    th = np.sqrt(vals[s, d] ** 2 + vals[s, d + 1] ** 2 + vals[s, d + 2] ** 2)
                    u = 1.0 if th < 1e-12 else th
                    for i in range(3):
                        Jv[i] = vals[s, d + i] / u
                    _rodrigues(Jv, th, Jt)
            for i in range(4):  # T[ji] = Tpre[ji] @ Jt
                for j in range(4):
                    T[ji, i, j] = (Tpre[ji, i, 0] * Jt[0, j] + Tpre[ji, i, 1] * Jt[1, j] + Tpre[ji, i, 2] * Jt[2, j]
                                   + Tpre[ji, i, 3] * Jt[3, j])
        for f in range(F):
            a = frame_link[mo, f]
            for i in range(3):
                a0, a1, a2 = T[a, i, 0], T[a, i, 1], T[a, i, 2]
                for j in range(3):
                    R[s, f, i, j] = a0 * fix[mo, f, 0, j] + a1 * fix[mo, f, 1, j] + a2 * fix[mo, f, 2, j]
                p[s, f, i] = a0 * fix[mo, f, 0, 3] + a1 * fix[mo, f, 1, 3] + a2 * fix[mo, f, 2, 3] + T[a, i, 3]
        if with_axes:
            for d in range(D):
                ji = dof_joint[d]
                for i in range(3):
                    dof_o[s, d, i] = T[ji, i, 3]
                if dof_kind[d] == DOF_V:
                    d0 = d
                    while d0 > joint_dof0[ji] and dof_kind[d0 - 1] == DOF_V:
                        d0 -= 1
                    for i in range(3):
                        Jv[i] = vals[s, d0 + i]
                    _rotvec_left_jacobian(Jv, Jl)
                    v0, v1, v2 = Jl[0, d - d0], Jl[1, d - d0], Jl[2, d - d0]
                else:
                    v0, v1, v2 = dof_axis[d, 0], dof_axis[d, 1], dof_axis[d, 2]
                for i in range(3):
                    dof_a[s, d, i] = Tpre[ji, i, 0] * v0 + Tpre[ji, i, 1] * v1 + Tpre[ji, i, 2] * v2


# --- Jacobians of one slice -----------------------------------------------------------------
@njit(cache=True, _nrt=False)
def _jac_point(s, f, x, mode, anc, dof_a, dof_o, dof_rot, out):
    """out [3, D]: Jacobian of the world point x fixed on frame f at slice s."""
    for d in range(out.shape[1]):
        if not anc[mode, f, d]:
            out[0, d] = out[1, d] = out[2, d] = 0.0
        elif dof_rot[d]:
            a0, a1, a2 = dof_a[s, d, 0], dof_a[s, d, 1], dof_a[s, d, 2]
            r0, r1, r2 = x[0] - dof_o[s, d, 0], x[1] - dof_o[s, d, 1], x[2] - dof_o[s, d, 2]
            out[0, d] = a1 * r2 - a2 * r1
            out[1, d] = a2 * r0 - a0 * r2
            out[2, d] = a0 * r1 - a1 * r0
        else:
            out[0, d], out[1, d], out[2, d] = dof_a[s, d, 0], dof_a[s, d, 1], dof_a[s, d, 2]


@njit(cache=True, _nrt=False)
def _jac_rot(s, f, mode, anc, dof_a, dof_rot, out):
    """out [3, D]: angular-velocity Jacobian of frame f at slice s."""
    for d in range(out.shape[1]):
        if anc[mode, f, d] and dof_rot[d]:
            out[0, d], out[1, d], out[2, d] = dof_a[s, d, 0], dof_a[s, d, 1], dof_a[s, d, 2]
        else:
            out[0, d] = out[1, d] = out[2, d] = 0.0


@njit(cache=True)
def pair_jacobians(s, a, b, pa, pb, nrm, slice_mode, anc, dof_a, dof_o, dof_rot):
    """Jacobians [N, D] of pair distances from their witness points pa, pb and normals (a to b):
    d(dist) = n . (dpb - dpa)."""
    N, D = s.shape[0], dof_a.shape[1]
    out = np.zeros((N, D))
    Ja, Jb = np.empty((3, D)), np.empty((3, D))
    for i in range(N):
        add_pair_jacobian(s[i], a[i], b[i], pa[i], pb[i], nrm[i], slice_mode[s[i]], anc, dof_a, dof_o, dof_rot, 1.0,
                          Ja, Jb, out[i])
    return out


@njit(cache=True, _nrt=False)
def add_pair_jacobian(s, a, b, pa, pb, nrm, mode, anc, dof_a, dof_o, dof_rot, scale, Ja, Jb, out):
    """out [D] += scale * the Jacobian of one pair distance at slice s (``pair_jacobians``); Ja,
    Jb: scratch [3, D]."""
    _jac_point(s, a, pa, mode, anc, dof_a, dof_o, dof_rot, Ja)
    _jac_point(s, b, pb, mode, anc, dof_a, dof_o, dof_rot, Jb)
    for d in range(out.shape[0]):
        out[d] += scale * (nrm[0] * (Jb[0, d] - Ja[0, d]) + nrm[1] * (Jb[1, d] - Ja[1, d]) + nrm[2] * (Jb[2, d] - Ja[2, d]))
