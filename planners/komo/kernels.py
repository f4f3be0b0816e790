"""Compiled (numba) kernels of KOMO's evaluation: every feature (those on shapes from the pair queries of ``geom.narrowphase``) and the assembly of residuals and Jacobians of a problem.

They compute exactly what the numpy code in ``komo.features`` and ``komo.komo`` computes (the tests compare them to
rounding), one slice at a time in loops instead of batched numpy calls: for the small problems
of planning (one to a few hundred slices) numpy's per-call overhead, not arithmetic, was the cost.
Kernels are compiled on first use and cached on disk (``planners.kernel_cache``).
Kernels that neither allocate nor return arrays are compiled without numba's reference counts
(``_nrt=False``, docs/architecture.md): they take views, write into their callers' buffers and return numbers.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from planners.buffers import take
from planners.geom.narrowphase import pair_answers, pair_work_sizes, queries_into, take_pair_work
from planners.kin.kernels import (
    _jac_point,
    _jac_rot,
    _mat_to_quat,
    _quat_jac,
    _skew_mul,
    add_pair_jacobian,
    forward_into,
    forward_scratch_size,
    take_forward_scratch,
)


class Model(NamedTuple):
    """The kinematic model as the kernels take it (``KOMO._kernel_inputs``; ``kin.kernels.forward``'s inputs)."""

    q0: np.ndarray  # the prefix state
    slice_mode: np.ndarray
    dof_kind: np.ndarray
    dof_axis: np.ndarray
    dof_joint: np.ndarray
    joint_dof0: np.ndarray
    joint_ndof: np.ndarray
    joint_order: np.ndarray
    joint_link: np.ndarray
    pre: np.ndarray
    frame_link: np.ndarray
    fix: np.ndarray
    anc: np.ndarray  # which DOFs move each frame, per mode
    dof_rot: np.ndarray


class Objectives(NamedTuple):
    """The compiled objectives (``KOMO._program``): per objective a row of ``o_int`` (columns
    ``O_*``) and its 1 / tau^order; slices, scales, targets and joint columns concatenated."""

    o_int: np.ndarray
    o_float: np.ndarray
    sl_flat: np.ndarray
    sc_flat: np.ndarray
    tg_flat: np.ndarray
    cols_flat: np.ndarray
    lo_flat: np.ndarray
    hi_flat: np.ndarray


# the columns of Objectives.o_int
(O_FEATURE, O_FRAME0, O_FRAME1, O_AXIS_A, O_AXIS_B, O_ORDER, O_DIM, O_ROWS, O_ROW0, O_HAS_TARGET, O_SLICE0,
 O_SLICES, O_SCALE0, O_TARGET0, O_COLS0, O_COLS, O_GROUP0, O_DIAGONAL) = range(18)
O_COLUMNS = 18


class State(NamedTuple):
    """The kinematic state of an evaluation: joint values per slice, frame rotations and
    positions, and the DOFs' axes and origins (``kin.kernels.forward``); and the buffers the
    evaluation works in (forward kinematics, pair queries, objectives: ``new_state``)."""

    vals: np.ndarray
    R: np.ndarray
    p: np.ndarray
    dof_a: np.ndarray
    dof_o: np.ndarray
    fk: tuple  # kin.kernels.new_forward_scratch
    pairs: tuple  # narrowphase.PairWork
    work: tuple  # evaluate's (see new_state)


class Out(NamedTuple):
    """Where an evaluation writes: residuals, the dense Jacobian (no rows: triplets instead)."""

    r: np.ndarray
    Jd: np.ndarray
    t_rows: np.ndarray
    t_cols: np.ndarray
    t_vals: np.ndarray


# feature ids of the compiled evaluation (komo.features.FEATURES[fs].kernel names them)
POSITION, POSITION_DIFF, POSITION_REL, QUATERNION, QUATERNION_DIFF, QUATERNION_REL, POSE_REL = range(7)


VECTOR, VECTOR_DIFF, SCALAR_PRODUCT, Q_ITSELF, JOINT_LIMITS, ALIGN_Y_WITH_DIFF, PLANAR_MOTION = range(7, 14)


CAMERA_LOOK_AT, SHAPES = 14, 15


@njit(cache=True, _nrt=False)
def _position_rel(s, a, b, R, p, mode, anc, dof_a, dof_o, dof_rot, v_out, J_out, S):
    """Position of frame a in frame b's coordinates, and its Jacobian [3, D]; S: scratch
    (``new_state``'s feature scratch; slots 0-3)."""
    D = J_out.shape[1]
    Ja, Jb, Wb, vW = S[0, :3, :D], S[1, :3, :D], S[2, :3, :D], S[3, :3, :D]
    _jac_point(s, a, p[s, a], mode, anc, dof_a, dof_o, dof_rot, Ja)
    _jac_point(s, b, p[s, b], mode, anc, dof_a, dof_o, dof_rot, Jb)
    _jac_rot(s, b, mode, anc, dof_a, dof_rot, Wb)
    v = S[3, 3, :3]  # (the last row of slot 3: vW takes its first three)
    for i in range(3):
        v[i] = p[s, a, i] - p[s, b, i]
    _skew_mul(v, Wb, vW)
    r00, r01, r02 = R[s, b, 0, 0], R[s, b, 0, 1], R[s, b, 0, 2]  # (held in registers: J_out may alias the inputs)
    r10, r11, r12 = R[s, b, 1, 0], R[s, b, 1, 1], R[s, b, 1, 2]
    r20, r21, r22 = R[s, b, 2, 0], R[s, b, 2, 1], R[s, b, 2, 2]
    v_out[0] = r00 * v[0] + r10 * v[1] + r20 * v[2]
    v_out[1] = r01 * v[0] + r11 * v[1] + r21 * v[2]
    v_out[2] = r02 * v[0] + r12 * v[1] + r22 * v[2]
    for d in range(D):
        t0, t1, t2 = Ja[0, d] - Jb[0, d] + vW[0, d], Ja[1, d] - Jb[1, d] + vW[1, d], Ja[2, d] - Jb[2, d] + vW[2, d]
        J_out[0, d] = r00 * t0 + r10 * t1 + r20 * t2
        J_out[1, d] = r01 * t0 + r11 * t1 + r21 * t2
        J_out[2, d] = r02 * t0 + r12 * t1 + r22 * t2


@njit(cache=True, _nrt=False)
def _quat_rel(s, a, b, R, mode, anc, dof_a, dof_rot, q_out, J_out, S):
    """Quaternion of frame a in frame b's coordinates and its Jacobian [4, D]; S: scratch (slots 0-3)."""
    D = J_out.shape[1]
    Wa, Wb, Wr, M = S[0, :3, :D], S[1, :3, :D], S[2, :3, :D], S[3, :3, :3]
    _jac_rot(s, a, mode, anc, dof_a, dof_rot, Wa)
    _jac_rot(s, b, mode, anc, dof_a, dof_rot, Wb)
    Rb, Ra = R[s, b], R[s, a]
    for i in range(3):  # M = Rb^T Ra
        for j in range(3):
            M[i, j] = Rb[0, i] * Ra[0, j] + Rb[1, i] * Ra[1, j] + Rb[2, i] * Ra[2, j]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = Rb[0, 0], Rb[0, 1], Rb[0, 2], Rb[1, 0], Rb[1, 1], Rb[1, 2], \
        Rb[2, 0], Rb[2, 1], Rb[2, 2]
    for d in range(D):  # Wr = Rb^T (Wa - Wb)
        t0, t1, t2 = Wa[0, d] - Wb[0, d], Wa[1, d] - Wb[1, d], Wa[2, d] - Wb[2, d]
        Wr[0, d] = r00 * t0 + r10 * t1 + r20 * t2
        Wr[1, d] = r01 * t0 + r11 * t1 + r21 * t2
        Wr[2, d] = r02 * t0 + r12 * t1 + r22 * t2
    _mat_to_quat(M, q_out)
    _quat_jac(q_out, Wr, J_out)


@njit(cache=True, _nrt=False)
def _vector(s, f, axis, R, mode, anc, dof_a, dof_rot, e_out, J_out, S):
    """Axis ``axis`` of frame f in world coordinates and its Jacobian (de = w x e); S: scratch (slot 0)."""
    D = J_out.shape[1]
    W = S[0, :3, :D]
    _jac_rot(s, f, mode, anc, dof_a, dof_rot, W)
    for i in range(3):
        e_out[i] = R[s, f, i, axis]
    _skew_mul(e_out, W, J_out)
    for i in range(3):
        for d in range(D):
            J_out[i, d] = -J_out[i, d]


@njit(cache=True, _nrt=False)
def feature(fid, s, f0, f1, ia, ib, cols, lo, hi, R, p, vals, mode, anc, dof_a, dof_o, dof_rot, phi, J, Jprev, S):
    """One feature at slice s into phi [dim], J [dim, D] and (AlignYWithDiff only) Jprev, the
    block of slice s - 1. ia, ib: axes of vector features; cols, lo, hi: qItself/jointLimits;
    S: scratch (``new_state``'s feature scratch)."""
    D = J.shape[1]
    if fid == POSITION or fid == POSITION_DIFF:
        _jac_point(s, f0, p[s, f0], mode, anc, dof_a, dof_o, dof_rot, J)
        for i in range(3):
            phi[i] = p[s, f0, i]
        if fid == POSITION_DIFF:
            Jb = S[4, :3, :D]
            _jac_point(s, f1, p[s, f1], mode, anc, dof_a, dof_o, dof_rot, Jb)
            for i in range(3):
                phi[i] -= p[s, f1, i]
                for d in range(D):
                    J[i, d] -= Jb[i, d]
    elif fid == POSITION_REL:
        _position_rel(s, f0, f1, R, p, mode, anc, dof_a, dof_o, dof_rot, phi[:3], J[:3], S)
    elif fid == QUATERNION:
        W = S[4, :3, :D]
        _jac_rot(s, f0, mode, anc, dof_a, dof_rot, W)
        _mat_to_quat(R[s, f0], phi[:4])
        _quat_jac(phi[:4], W, J[:4])
    elif fid == QUATERNION_DIFF:
        Wa, Wb, Ja = S[4, :3, :D], S[5, :3, :D], S[6, :4, :D]
        _jac_rot(s, f0, mode, anc, dof_a, dof_rot, Wa)
        _jac_rot(s, f1, mode, anc, dof_a, dof_rot, Wb)
        qa, qb = S[7, 0, :4], S[7, 1, :4]
        _mat_to_quat(R[s, f0], qa)
        _mat_to_quat(R[s, f1], qb)
        if qa[0] * qb[0] + qa[1] * qb[1] + qa[2] * qb[2] + qa[3] * qb[3] < 0:
            for k in range(4):
                qb[k] = -qb[k]
        _quat_jac(qa, Wa, Ja)
        _quat_jac(qb, Wb, J[:4])  # J = Ja - Jb
        for k in range(4):
            phi[k] = qa[k] - qb[k]
            for d in range(D):
                J[k, d] = Ja[k, d] - J[k, d]
    elif fid == QUATERNION_REL:
        _quat_rel(s, f0, f1, R, mode, anc, dof_a, dof_rot, phi[:4], J[:4], S)
    elif fid == POSE_REL:
        _position_rel(s, f0, f1, R, p, mode, anc, dof_a, dof_o, dof_rot, phi[:3], J[:3], S)
        _quat_rel(s, f0, f1, R, mode, anc, dof_a, dof_rot, phi[3:7], J[3:7], S)
    elif fid == VECTOR:
        _vector(s, f0, ia, R, mode, anc, dof_a, dof_rot, phi[:3], J[:3], S)
    elif fid == VECTOR_DIFF:
        eb, Jb = S[5, 3, :3], S[5, :3, :D]
        _vector(s, f0, ia, R, mode, anc, dof_a, dof_rot, phi[:3], J[:3], S)
        _vector(s, f1, ia, R, mode, anc, dof_a, dof_rot, eb, Jb, S)
        for i in range(3):
            phi[i] -= eb[i]
            for d in range(D):
                J[i, d] -= Jb[i, d]
    elif fid == SCALAR_PRODUCT:
        ea, eb, Ja, Jb = S[4, 3, :3], S[5, 3, :3], S[4, :3, :D], S[5, :3, :D]
        _vector(s, f0, ia, R, mode, anc, dof_a, dof_rot, ea, Ja, S)
        _vector(s, f1, ib, R, mode, anc, dof_a, dof_rot, eb, Jb, S)
        phi[0] = ea[0] * eb[0] + ea[1] * eb[1] + ea[2] * eb[2]
        a0, a1, a2, b0, b1, b2 = ea[0], ea[1], ea[2], eb[0], eb[1], eb[2]
        for d in range(D):
            J[0, d] = b0 * Ja[0, d] + b1 * Ja[1, d] + b2 * Ja[2, d] + a0 * Jb[0, d] + a1 * Jb[1, d] + a2 * Jb[2, d]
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
        y, Jy = S[4, 3, :3], S[4, :3, :D]
        _vector(s, f0, 1, R, mode, anc, dof_a, dof_rot, y, Jy, S)
        prev = max(s - 1, 0)
        J1, J0 = S[5, :3, :D], S[6, :3, :D]
        _jac_point(s, f1, p[s, f1], mode, anc, dof_a, dof_o, dof_rot, J1)
        _jac_point(prev, f1, p[prev, f1], mode, anc, dof_a, dof_o, dof_rot, J0)
        v = S[5, 3, :3]
        for i in range(3):
            v[i] = p[s, f1, i] - p[prev, f1, i]
        phi[0] = y[1] * v[2] - y[2] * v[1]
        phi[1] = y[2] * v[0] - y[0] * v[2]
        phi[2] = y[0] * v[1] - y[1] * v[0]
        A, B = S[7, :3, :D], S[1, :3, :D]  # (slot 1: no helper runs past here)
        _skew_mul(v, Jy, A)
        _skew_mul(y, J1, B)
        for i in range(3):
            for d in range(D):
                J[i, d] = B[i, d] - A[i, d]
        _skew_mul(y, J0, Jprev[:3])
        for i in range(3):
            for d in range(D):
                Jprev[i, d] = -Jprev[i, d]
    elif fid == PLANAR_MOTION:
        v, Jv = S[4, 3, :3], S[4, :3, :D]
        _position_rel(s, f0, f1, R, p, mode, anc, dof_a, dof_o, dof_rot, v, Jv, S)
        z1, Jz1 = S[5, 3, :3], S[5, :3, :D]
        _vector(s, f1, 2, R, mode, anc, dof_a, dof_rot, z1, Jz1, S)
        phi[0] = v[2]
        for d in range(D):
            J[0, d] = Jv[2, d]
        e, Je = S[6, 3, :3], S[6, :3, :D]
        for ax in range(2):
            _vector(s, f0, ax, R, mode, anc, dof_a, dof_rot, e, Je, S)
            phi[1 + ax] = e[0] * z1[0] + e[1] * z1[1] + e[2] * z1[2]
            for d in range(D):
                J[1 + ax, d] = (z1[0] * Je[0, d] + z1[1] * Je[1, d] + z1[2] * Je[2, d]
                                + e[0] * Jz1[0, d] + e[1] * Jz1[1, d] + e[2] * Jz1[2, d])
    elif fid == CAMERA_LOOK_AT:
        v, Jv = S[4, 3, :3], S[4, :3, :D]
        _position_rel(s, f1, f0, R, p, mode, anc, dof_a, dof_o, dof_rot, v, Jv, S)
        depth = max(-v[2], 1e-3)
        for i in range(2):
            phi[i] = v[i] / depth
            for d in range(D):
                J[i, d] = Jv[i, d] / depth + v[i] / depth**2 * Jv[2, d]


@njit(cache=True, _nrt=False)
def _joint_rows(fid, order, has_tg, ns, slices, cols, lo, hi, sc, tg, inv, row0, vals, n, T, coef, r, Jd, dense,
                t_rows, t_cols, t_vals, nt):
    """``evaluate`` of a qItself or jointLimits objective with a diagonal scale: each row reads
    one joint, so its Jacobian has one entry per slice difference term (the generic path builds
    dense [rows, D] blocks of zeros). Returns the triplet count."""
    k = cols.shape[0]
    rows = k if fid == Q_ITSELF else 2 * k
    for i in range(ns):
        s = slices[i]
        rbase = row0 + i * rows
        for a in range(rows):
            col = cols[a % k]
            sign = 1.0 if a < k else -1.0  # jointLimits: q - hi, then lo - q
            v = 0.0
            for j in range(order + 1):
                sj = max(s - j, 0)
                v += coef[order, j] * vals[sj, col]
                f = coef[order, j] * inv * sc[a] * sign
                if sj < 1 or f == 0.0:  # the prefix is a constant
                    continue
                c = (sj - 1) * n + col if col < n else T * n + col - n
                if dense:
                    Jd[rbase + a, c] += f
                else:
                    t_rows[nt], t_cols[nt], t_vals[nt] = rbase + a, c, f
                    nt += 1
            if fid == JOINT_LIMITS:  # (order 0)
                v = v - hi[a] if a < k else lo[a - k] - v
            elif order:
                v *= inv
            if has_tg:
                v -= tg[a]
            r[rbase + a] = sc[a] * v
    return nt


# --- the objectives of a problem ------------------------------------------------------------
@njit(cache=True, _nrt=False)
def evaluate(st, m, o, n, T, n_groups, w, out):
    """Residuals of the compiled objectives ``o`` (Objectives) into out.r, their Jacobian into
    out.Jd (dense [rows, vars]) or, where out.Jd has no rows, as triplets; returns the triplet count.

    st: State, m: Model, w: PairAnswers. Scales are [rows, dim] matrices row by row, or their
    diagonal. Features on shapes (SHAPES: distances and accumulated collisions, order 0) read
    their values from the pair answers: a group's value is the sum of (constant - distance) over
    its queries closer than their bound."""
    R, p, vals, dof_a, dof_o = st.R, st.p, st.vals, st.dof_a, st.dof_o
    slice_mode, anc, dof_rot = m.slice_mode, m.anc, m.dof_rot
    r, Jd, t_rows, t_cols, t_vals = out.r, out.Jd, out.t_rows, out.t_cols, out.t_vals
    o_int = o.o_int
    D = dof_a.shape[1]
    g_phi, g_J, S, phi, Jf, Jp, acc, B = st.work
    g_phi[:] = 0.0
    g_J[:] = 0.0
    Ja, Jb = S[0, :3, :D], S[1, :3, :D]
    for k in range(w.group.shape[0]):
        if not w.dist[k] < w.below[k]:  # apart by at least the margin (collisions): no term
            continue
        g = w.group[k]
        g_phi[g] += w.const[k] - w.dist[k]
        add_pair_jacobian(w.s[k], w.a[k], w.b[k], w.pa[k], w.pb[k], w.normal[k], slice_mode[w.s[k]], anc, dof_a, dof_o,
                          dof_rot, -1.0, Ja, Jb, g_J[g])
    mm = D - n
    dense = Jd.shape[0] > 0
    nt = 0
    coef = _COEF
    held, held_s, held_f0, held_f1, held_ia, held_ib = -1, -1, -1, -1, -1, -1  # the feature phi, Jf hold
    for oi in range(o_int.shape[0]):
        row = o_int[oi]
        fid, f0, f1, ia, ib = row[O_FEATURE], row[O_FRAME0], row[O_FRAME1], row[O_AXIS_A], row[O_AXIS_B]
        order, dim, rows, row0, has_tg = row[O_ORDER], row[O_DIM], row[O_ROWS], row[O_ROW0], row[O_HAS_TARGET]
        sl0, ns, sc0, tg0, c0, nc = row[O_SLICE0], row[O_SLICES], row[O_SCALE0], row[O_TARGET0], row[O_COLS0], \
            row[O_COLS]
        diag = row[O_DIAGONAL] != 0
        inv = o.o_float[oi]
        sc = o.sc_flat[sc0:sc0 + (rows if diag else rows * dim)]  # the diagonal, or the matrix row by row
        tg = o.tg_flat[tg0:tg0 + dim]
        cols, lo, hi = o.cols_flat[c0:c0 + nc], o.lo_flat[c0:c0 + nc], o.hi_flat[c0:c0 + nc]
        ph, Jfd, Jpd = phi[:dim], Jf[:dim], Jp[:dim]
        if diag and (fid == Q_ITSELF or (fid == JOINT_LIMITS and order == 0)):  # one Jacobian entry a row
            nt = _joint_rows(fid, order, has_tg, ns, o.sl_flat[sl0:sl0 + ns], cols, lo, hi, sc, tg, inv, row0, vals, n,
                             T, coef, r, Jd, dense, t_rows, t_cols, t_vals, nt)
            continue
        for i in range(ns):
            s = o.sl_flat[sl0 + i]
            acc[:dim] = 0.0
            rbase = row0 + i * rows
            for j in range(order + 1):
                c = coef[order, j]
                sj = max(s - j, 0)
                if fid == SHAPES:
                    ph[0] = g_phi[row[O_GROUP0] + i]
                    for d in range(D):
                        Jfd[0, d] = g_J[row[O_GROUP0] + i, d]
                    held = -1
                elif not (fid == held and sj == held_s and f0 == held_f0 and f1 == held_f1 and ia == held_ia
                          and ib == held_ib):
                    feature(fid, sj, f0, f1, ia, ib, cols, lo, hi, R, p, vals, slice_mode[sj], anc, dof_a, dof_o,
                            dof_rot, ph, Jfd, Jpd, S)
                    # the same feature at the same slice for the next objective (a grasp's or a
                    # placement's equality and inequalities on one relative position) is not
                    # computed again; joint features read the objective's own columns
                    held = -1 if fid == Q_ITSELF or fid == JOINT_LIMITS else fid
                    held_s, held_f0, held_f1, held_ia, held_ib = sj, f0, f1, ia, ib
                for q in range(dim):  # (element by element: no temporaries; phi stays as computed)
                    acc[q] += c * (ph[q] - tg[q] if has_tg and order == 0 else ph[q])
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
                            for d in range(mm):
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
            for q in range(dim):  # the value: differences over tau^order, less the target
                if order:
                    acc[q] = acc[q] * inv - (tg[q] if has_tg else 0.0)
            for a in range(rows):
                if diag:
                    r[rbase + a] = sc[a] * acc[a]
                    continue
                v = 0.0
                for q in range(dim):
                    v += sc[a * dim + q] * acc[q]
                r[rbase + a] = v
    return nt


_COEF = np.array([[1.0, 0.0, 0.0], [1.0, -1.0, 0.0], [1.0, -2.0, 1.0]])  # finite differences of order 0, 1, 2


@njit(cache=True, inline="always")
def new_state(T, m, o, n_groups, q):
    """An evaluation's State buffers for T slices (and the prefix) of the model m (Model), the
    objectives o (Objectives, n_groups shape groups) and their pair queries q (PairQueries): the
    float arrays views of one buffer, the index arrays of another (``buffers.take``; three
    allocations, not 33). ``work`` holds ``evaluate``'s: the shape groups' values [n_groups] and
    Jacobians [n_groups, D], the feature scratch (8 slots of [4, max(D, 4)]: helpers use slots
    0-3, ``feature`` its own temporaries 4-7), one feature's value, its Jacobian and that of the
    slice before, the finite difference and the scaled Jacobian."""
    S, D, F, Jn = T + 1, m.dof_kind.shape[0], m.frame_link.shape[1], m.joint_dof0.shape[0]
    dmax = max(7, np.max(o.o_int[:, O_DIM])) if o.o_int.shape[0] else 7
    rmax = max(dmax, np.max(o.o_int[:, O_ROWS]) if o.o_int.shape[0] else 1)
    n, pair_floats, pair_ints = pair_work_sizes(m.slice_mode, q)
    W = max(D, 4)
    zeros = 2 * S * D * 3 + n_groups * (1 + D)  # the DOF axes and origins, the groups' values and Jacobians
    floats = (zeros + S * D + S * F * 12 + forward_scratch_size(Jn) + pair_floats + 32 * W + dmax * (2 + 2 * D)
              + rmax * D)
    fb, ib = np.empty(floats), np.empty(pair_ints, np.int64)
    for i in range(zeros):
        fb[i] = 0.0
    dof_a, at = take(fb, 0, (S, D, 3))
    dof_o, at = take(fb, at, (S, D, 3))
    g_phi, at = take(fb, at, (n_groups,))
    g_J, at = take(fb, at, (n_groups, D))
    vals, at = take(fb, at, (S, D))
    R, at = take(fb, at, (S, F, 3, 3))
    p, at = take(fb, at, (S, F, 3))
    fk, at = take_forward_scratch(fb, at, Jn)
    pairs, at, k = take_pair_work(fb, at, ib, 0, n, q.pairs.shape[0])
    scratch, at = take(fb, at, (8, 4, W))
    phi, at = take(fb, at, (dmax,))
    Jf, at = take(fb, at, (dmax, D))
    Jp, at = take(fb, at, (dmax, D))
    acc, at = take(fb, at, (dmax,))
    B, at = take(fb, at, (rmax, D))
    if at != floats or k != ib.shape[0]:  # (the sizes above and the views taken disagree)
        raise AssertionError("new_state: its buffers' sizes do not match the views taken")
    K = pairs.K  # (zeroed once the sizes are checked: nothing is written past the buffers)
    for i in range(K.shape[0]):
        for j in range(K.shape[1]):
            K[i, j] = 0
    return State(vals, R, p, dof_a, dof_o, fk, pairs, (g_phi, g_J, scratch, phi, Jf, Jp, acc, B))


@njit(cache=True)
def evaluate_at(x, T, n, m, o, n_groups, q, out):
    """One evaluation at the decision variables x: the values of every slice (the prefix m.q0
    first), forward kinematics, the pair queries ``q`` (PairQueries) and, where every query has a
    closed-form answer, all objectives (``evaluate``). Returns (triplet count, State, PairAnswers);
    the count is -1 where some pair queries are left to coal: the caller answers them in place
    (``kin.collision.answer_open_pairs``) and calls ``evaluate``."""
    st = new_state(T, m, o, n_groups, q)
    nt, k = evaluate_into(x, T, n, m, o, n_groups, q, out, st, 0)
    return nt, st, pair_answers(st.pairs, k)


@njit(cache=True, _nrt=False)
def evaluate_into(x, T, n, m, o, n_groups, q, out, st, s0):
    """``evaluate_at`` into the State buffers st (``new_state``), with the values and kinematics of
    the slices before s0 taken as they are there (s0 = 1: the prefix, constant without stable
    DOFs, from an earlier evaluation). Returns (triplet count, the count of pair answers in
    st.pairs: ``pair_answers``)."""
    vals = st.vals
    D = vals.shape[1]
    if s0 == 0:  # (element by element: a slice assignment may copy)
        for d in range(n):
            vals[0, d] = m.q0[d]
    for t in range(T):
        for d in range(n):
            vals[t + 1, d] = x[t * n + d]
    for t in range(s0, T + 1):
        for d in range(D - n):
            vals[t, n + d] = x[T * n + d]
    forward_into(vals, s0, m.slice_mode, m.dof_kind, m.dof_axis, m.dof_joint, m.joint_dof0, m.joint_ndof,
                 m.joint_order, m.joint_link, m.pre, m.frame_link, m.fix, st.R, st.p, st.dof_a, st.dof_o, st.fk)
    k = queries_into(st.p, st.R, m.slice_mode, q, st.pairs)
    w = pair_answers(st.pairs, k)
    nt = -1
    if np.all(w.done):
        nt = evaluate(st, m, o, n, T, n_groups, w, out)
    return nt, k
