"""Compiled (numba) distance queries between the shapes of a configuration: lower bounds of
collision pairs (bounding spheres and boxes), and signed distances with witness points in closed
form where the shapes allow (capsules and spheres as segments, capsules against boxes, GJK for
two boxes). What they do not cover (cylinders, meshes, penetrating boxes) is left to coal by
the callers. Tests compare them to coal.
Kernels that neither allocate nor return arrays are compiled without numba's reference counts
(``_nrt=False``, docs/architecture.md): they take views, write into their callers' buffers and return numbers.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from planners.buffers import take


class PairQueries(NamedTuple):
    """What a problem asks of the pair queries: distance objectives (q_*: slice, shapes, group,
    constant, bound), accumulated-collision objectives (c_*: slices, their offsets, first groups,
    margins), the candidate pairs per slice mode with their box columns, and the shapes'
    closed-form parameters (``KOMO._kernel_inputs`` builds it)."""

    q_s: np.ndarray
    q_a: np.ndarray
    q_b: np.ndarray
    q_g: np.ndarray
    q_c: np.ndarray
    q_below: np.ndarray
    c_slices: np.ndarray
    c_ptr: np.ndarray
    c_g0: np.ndarray
    c_margin: np.ndarray
    radius: np.ndarray
    pair_ptr: np.ndarray
    pairs: np.ndarray
    box_ptr: np.ndarray
    box_col: np.ndarray
    box_frame: np.ndarray
    box_sign: np.ndarray
    box_half: np.ndarray
    box_rad: np.ndarray
    is_capsule: np.ndarray
    is_box: np.ndarray
    capsule: np.ndarray
    half: np.ndarray
    inflate: np.ndarray


class PairAnswers(NamedTuple):
    """Every pair query of one evaluation and its answer: slice, shapes, group, constant, bound
    (a pair apart by more than it contributes nothing), distance, witness points, normal, and
    whether a closed form answered it (coal answers the rest in place)."""

    s: np.ndarray
    a: np.ndarray
    b: np.ndarray
    group: np.ndarray
    const: np.ndarray
    below: np.ndarray
    dist: np.ndarray
    pa: np.ndarray
    pb: np.ndarray
    normal: np.ndarray
    done: np.ndarray


# --- lower bounds -------------------------------------------------------------------------
@njit(cache=True, inline="always")
def sphere_gap(p, si, ia, ib, radius):
    """The gap between the bounding spheres of shapes ia and ib at slice si."""
    d0, d1, d2 = p[si, ib, 0] - p[si, ia, 0], p[si, ib, 1] - p[si, ia, 1], p[si, ib, 2] - p[si, ia, 2]
    return np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) - radius[ia] - radius[ib]


@njit(cache=True, inline="always")
def sphere_box_gap(p, R, si, ia, ib, f, sign, half, u, rad):
    """The gap between box f (half extents ``half[u]``; f is ia or ib, ``sign`` +1 for ia) and the
    other shape's bounding sphere (radius ``rad``) at slice si. (half and u, not the row half[u]:
    a view costs two atomic reference counts.)"""
    d0 = sign * (p[si, ib, 0] - p[si, ia, 0])
    d1 = sign * (p[si, ib, 1] - p[si, ia, 1])
    d2 = sign * (p[si, ib, 2] - p[si, ia, 2])
    out2 = 0.0
    for j in range(3):
        e = max(abs(d0 * R[si, f, 0, j] + d1 * R[si, f, 1, j] + d2 * R[si, f, 2, j]) - half[u, j], 0.0)
        out2 += e * e
    return np.sqrt(out2) - rad


@njit(cache=True, _nrt=False)
def _slice_gaps(p, R, si, a, b, radius, box_col, box_frame, box_sign, box_half, box_rad, gap, cutoff):
    """gap [P]: lower bounds of the pair distances at slice si (see ``sphere_box_gaps``); a pair
    whose bounding spheres are already ``cutoff`` apart keeps that bound (the box refinement could
    only raise it: the queries compare it with their margin, ``cutoff``)."""
    for k in range(a.shape[0]):
        gap[k] = sphere_gap(p, si, a[k], b[k], radius)
    for u in range(box_col.shape[0]):
        k = box_col[u]
        if gap[k] < cutoff:
            gap[k] = max(gap[k], sphere_box_gap(p, R, si, a[k], b[k], box_frame[u], box_sign[u], box_half, u,
                                                box_rad[u]))


@njit(cache=True)
def sphere_box_gaps(p, R, s, a, b, radius, box_col, box_frame, box_sign, box_half, box_rad):
    """Lower bounds [len(s), P] of pair distances (as ``features.lower_bound_gaps``): bounding
    spheres, refined for a sphere against an oriented box in the pair columns that have a box."""
    gap = np.empty((s.shape[0], a.shape[0]))
    for i in range(s.shape[0]):
        _slice_gaps(p, R, s[i], a, b, radius, box_col, box_frame, box_sign, box_half, box_rad, gap[i], np.inf)
    return gap


@njit(cache=True)
def box_separation(Ra, ca, ha, Rb, cb, hb):
    """The largest gap between the two boxes' projections onto the 15 separating axes (each
    box's faces, their edges' cross products): a lower bound of their distance, exact where a
    face separates them; <= 0 where they overlap on every axis."""
    return _box_separation(Ra, ca, ha, Rb, cb, hb, np.empty((3, 3)), np.empty(3))


@njit(cache=True, _nrt=False)
def _box_separation(Ra, ca, ha, Rb, cb, hb, C, t):
    """``box_separation`` with b's axes and the centres' offset in a's frame into C [3, 3], t [3]."""
    for i in range(3):
        t[i] = Ra[0, i] * (cb[0] - ca[0]) + Ra[1, i] * (cb[1] - ca[1]) + Ra[2, i] * (cb[2] - ca[2])
        for j in range(3):
            C[i, j] = Ra[0, i] * Rb[0, j] + Ra[1, i] * Rb[1, j] + Ra[2, i] * Rb[2, j]
    best = -np.inf
    for i in range(3):  # a's faces
        rb = hb[0] * abs(C[i, 0]) + hb[1] * abs(C[i, 1]) + hb[2] * abs(C[i, 2])
        best = max(best, abs(t[i]) - ha[i] - rb)
    for j in range(3):  # b's faces
        ra = ha[0] * abs(C[0, j]) + ha[1] * abs(C[1, j]) + ha[2] * abs(C[2, j])
        best = max(best, abs(t[0] * C[0, j] + t[1] * C[1, j] + t[2] * C[2, j]) - ra - hb[j])
    for i in range(3):  # a's edge i crossed with b's edge j
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            norm = np.sqrt(max(1.0 - C[i, j] * C[i, j], 0.0))
            if norm < 1e-6:  # parallel edges: the face axes cover them
                continue
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            ra = ha[i1] * abs(C[i2, j]) + ha[i2] * abs(C[i1, j])
            rb = hb[j1] * abs(C[i, j2]) + hb[j2] * abs(C[i, j1])
            best = max(best, (abs(t[i2] * C[i1, j] - t[i1] * C[i2, j]) - ra - rb) / norm)
    return best


# --- GJK on box cores (box against box) -----------------------------------------------------
@njit(cache=True, inline="always")
def _box_support(R, c, half, d, out):
    """The vertex of the box (rotation R, centre c, half extents) furthest along d."""
    for i in range(3):
        out[i] = c[i]
    for j in range(3):
        sj = half[j] if R[0, j] * d[0] + R[1, j] * d[1] + R[2, j] * d[2] >= 0 else -half[j]
        for i in range(3):
            out[i] += sj * R[i, j]


@njit(cache=True, inline="always")
def _vertex(W, i, lam, keep, v):
    """The closest point is vertex i of the simplex."""
    lam[0], keep[0] = 1.0, i
    for k in range(3):
        v[k] = W[i, k]
    return 1


@njit(cache=True, inline="always")
def _edge(W, i, j, t, lam, keep, v):
    """The closest point is (1 - t) W[i] + t W[j] (i < j)."""
    lam[0], lam[1], keep[0], keep[1] = 1 - t, t, i, j
    for k in range(3):
        v[k] = (1 - t) * W[i, k] + t * W[j, k]
    return 2


@njit(cache=True, inline="always")
def _dot_to_origin(W, i, j, k):
    """(W[j] - W[i]) . (origin - W[k])."""
    return -((W[j, 0] - W[i, 0]) * W[k, 0] + (W[j, 1] - W[i, 1]) * W[k, 1] + (W[j, 2] - W[i, 2]) * W[k, 2])


@njit(cache=True, error_model="numpy", _nrt=False)
def _closest_on_simplex(W, k, lam, keep, v):
    """Closest point v to the origin of the simplex W[:k] (k = 1..3 points): its barycentric
    coordinates into lam and the indices of the points it needs into keep; returns their count."""
    if k == 1:
        return _vertex(W, 0, lam, keep, v)
    if k == 2:
        ab2 = (W[1, 0] - W[0, 0]) ** 2 + (W[1, 1] - W[0, 1]) ** 2 + (W[1, 2] - W[0, 2]) ** 2
        t = _dot_to_origin(W, 0, 1, 0) / max(ab2, 1e-300)
        if t <= 0:
            return _vertex(W, 0, lam, keep, v)
        if t >= 1:
            return _vertex(W, 1, lam, keep, v)
        return _edge(W, 0, 1, t, lam, keep, v)
    # a triangle: Ericson's closest point on a triangle, its Voronoi regions in this order
    d1, d2 = _dot_to_origin(W, 0, 1, 0), _dot_to_origin(W, 0, 2, 0)
    if d1 <= 0 and d2 <= 0:
        return _vertex(W, 0, lam, keep, v)
    d3, d4 = _dot_to_origin(W, 0, 1, 1), _dot_to_origin(W, 0, 2, 1)
    if d3 >= 0 and d4 <= d3:
        return _vertex(W, 1, lam, keep, v)
    vc = d1 * d4 - d3 * d2
    if vc <= 0 and d1 >= 0 and d3 <= 0:
        return _edge(W, 0, 1, d1 / (d1 - d3), lam, keep, v)
    d5, d6 = _dot_to_origin(W, 0, 1, 2), _dot_to_origin(W, 0, 2, 2)
    if d6 >= 0 and d5 <= d6:
        return _vertex(W, 2, lam, keep, v)
    vb = d5 * d2 - d1 * d6
    if vb <= 0 and d2 >= 0 and d6 <= 0:
        return _edge(W, 0, 2, d2 / (d2 - d6), lam, keep, v)
    va = d3 * d6 - d5 * d4
    if va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:
        return _edge(W, 1, 2, (d4 - d3) / ((d4 - d3) + (d5 - d6)), lam, keep, v)
    den = 1.0 / (va + vb + vc)
    t, u = vb * den, vc * den
    lam[0], lam[1], lam[2], keep[0], keep[1], keep[2] = 1 - t - u, t, u, 0, 1, 2
    for i in range(3):
        v[i] = (1 - t - u) * W[0, i] + t * W[1, i] + u * W[2, i]
    return 3


@njit(cache=True, inline="always")
def _face_side(A, B, C, P):
    """Sign of P's side of the plane through A, B, C: ((B - A) x (C - A)) . (P - A)."""
    u0, u1, u2 = B[0] - A[0], B[1] - A[1], B[2] - A[2]
    w0, w1, w2 = C[0] - A[0], C[1] - A[1], C[2] - A[2]
    n0, n1, n2 = u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0
    return n0 * (P[0] - A[0]) + n1 * (P[1] - A[1]) + n2 * (P[2] - A[2])


@njit(cache=True, inline="always")
def _face_side_origin(A, B, C):
    """``_face_side`` of the origin."""
    u0, u1, u2 = B[0] - A[0], B[1] - A[1], B[2] - A[2]
    w0, w1, w2 = C[0] - A[0], C[1] - A[1], C[2] - A[2]
    return -((u1 * w2 - u2 * w1) * A[0] + (u2 * w0 - u0 * w2) * A[1] + (u0 * w1 - u1 * w0) * A[2])


@njit(cache=True, error_model="numpy", _nrt=False)
def _closest_on_tetrahedron(W, lam, keep, v, F, lf, kf, vf):
    """Closest point to the origin of the tetrahedron W [4, 3]: -1 when it contains the origin,
    else as ``_closest_on_simplex`` (scratch F [3, 3], lf, kf, vf). A flat tetrahedron (a large
    box, the table, beside a small one: the side tests lose their sign) is its four faces."""
    inside = True
    best, k_best = np.inf, 0
    scale = 0.0
    for m in range(1, 4):
        scale = max(scale, (W[m, 0] - W[0, 0]) ** 2 + (W[m, 1] - W[0, 1]) ** 2 + (W[m, 2] - W[0, 2]) ** 2)
    flat = abs(_face_side(W[1], W[2], W[3], W[0])) <= 1e-9 * scale ** 1.5
    for m in range(4):  # the face opposite vertex m
        i, j, h = (m + 1) % 4, (m + 2) % 4, (m + 3) % 4
        if not flat and _face_side_origin(W[i], W[j], W[h]) * _face_side(W[i], W[j], W[h], W[m]) >= 0:
            continue  # the origin is on the tetrahedron's side of this face
        inside = False
        for c in range(3):  # (element by element: a row assignment copies through a temporary)
            F[0, c], F[1, c], F[2, c] = W[i, c], W[j, c], W[h, c]
        k = _closest_on_simplex(F, 3, lf, kf, vf)
        d2 = vf[0] ** 2 + vf[1] ** 2 + vf[2] ** 2
        if d2 < best:
            best, k_best = d2, k
            v[0], v[1], v[2] = vf[0], vf[1], vf[2]
            for t in range(k):
                lam[t] = lf[t]
                keep[t] = (i, j, h)[kf[t]]
    if inside:
        return -1
    for t in range(1, k_best):  # indices ascending (the compaction below relies on it)
        u = t
        while u > 0 and keep[u - 1] > keep[u]:
            keep[u - 1], keep[u], lam[u - 1], lam[u] = keep[u], keep[u - 1], lam[u], lam[u - 1]
            u -= 1
    return k_best


@njit(cache=True, error_model="numpy")
def box_box_distance(Ra, ca, ha, Rb, cb, hb):
    """Distance between two disjoint boxes by GJK on their Minkowski difference, with the closest
    points on a and b; ``ok`` False when they touch or overlap (or GJK degenerates): the caller
    then needs a penetration depth (coal)."""
    S, K = new_pair_scratch()
    pa, pb = np.zeros(3), np.zeros(3)
    d, ok = _box_box_distance(Ra, ca, ha, Rb, cb, hb, S, K, pa, pb)
    return d, pa, pb, ok


# the rows of the pair scratch (``new_pair_scratch``) each query uses: GJK's simplex, its points on
# a and b and a face (0-14) and its vectors (15-22); the separating-axis depths (23-30); a
# segment's breaks against a box (31); pair_distance's own (32-43); pair_gap's answer (45-47). The
# broad phase's box test (queries_into) borrows rows 0-3 before the queries run.
PAIR_SCRATCH_ROWS = 48


@njit(cache=True, inline="always")
def take_pair_scratch(fb, at, ib, k):
    """The scratch of the pair queries as views of fb (floats [PAIR_SCRATCH_ROWS, 8], from element
    ``at``) and ib (indices [2, 4], from element ``k``: the caller zeroes them once it has checked
    its buffers' sizes); and the elements after them."""
    S, at = take(fb, at, (PAIR_SCRATCH_ROWS, 8))
    K, k = take(ib, k, (2, 4))
    return S, K, at, k


@njit(cache=True)
def new_pair_scratch():
    """The scratch of the pair queries (``take_pair_scratch``; a query allocates no arrays), in
    buffers of its own."""
    S, K, _, _ = take_pair_scratch(np.empty(PAIR_SCRATCH_ROWS * 8), 0, np.empty(8, np.int64), 0)
    K[:] = 0
    return S, K


@njit(cache=True, error_model="numpy", _nrt=False)
def _box_box_distance(Ra, ca, ha, Rb, cb, hb, S, K, pa, pb):
    """``box_box_distance`` into pa, pb [3] in the scratch S, K: (distance, ok)."""
    W, Pa, Pb, F = S[0:4, :3], S[4:8, :3], S[8:12, :3], S[12:15, :3]
    v, sa, sb, w, minus_v, vf, lam, lf = S[15, :3], S[16, :3], S[17, :3], S[18, :3], S[19, :3], S[20, :3], \
        S[21, :4], S[22, :3]
    keep, kf = K[0], K[1, :3]
    lam[:], keep[:], lf[:], kf[:] = 0.0, 0, 0.0, 0
    for i in range(3):
        v[i] = ca[i] - cb[i]
    k = 0
    best = np.inf
    for _ in range(64):
        for i in range(3):
            minus_v[i] = -v[i]
        _box_support(Ra, ca, ha, minus_v, sa)
        _box_support(Rb, cb, hb, v, sb)
        vv, vw = 0.0, 0.0
        for i in range(3):
            w[i] = sa[i] - sb[i]
            vv += v[i] * v[i]
            vw += v[i] * w[i]
        if k > 0 and vv - vw <= 1e-12 * vv:  # no progress along v: v is the closest point
            break
        for i in range(3):  # (element by element: numba copies an array on the right of a slice assignment)
            W[k, i], Pa[k, i], Pb[k, i] = w[i], sa[i], sb[i]
        k += 1
        k = _closest_on_tetrahedron(W, lam, keep, v, F, lf, kf, vf) if k == 4 else \
            _closest_on_simplex(W, k, lam, keep, v)
        if k < 0:
            break
        for t in range(k):  # keep the points the closest point needs (keep is ascending)
            for i in range(3):
                W[t, i], Pa[t, i], Pb[t, i] = W[keep[t], i], Pa[keep[t], i], Pb[keep[t], i]
        d2 = v[0] ** 2 + v[1] ** 2 + v[2] ** 2
        if d2 < 1e-20:
            k = -1
            break
        if d2 >= best:  # no further decrease
            break
        best = d2
    if k < 0:  # touching or overlapping
        for i in range(3):
            pa[i], pb[i] = sa[i], sb[i]
        return 0.0, False
    for i in range(3):
        pa[i] = pb[i] = 0.0
    for t in range(k):
        for i in range(3):
            pa[i] += lam[t] * Pa[t, i]
            pb[i] += lam[t] * Pb[t, i]
    d = np.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    ok = np.isfinite(d)
    for i in range(3):
        ok = ok and np.isfinite(pa[i]) and np.isfinite(pb[i])
    return d, ok


@njit(cache=True)
def box_penetration(Ra, ca, ha, Rb, cb, hb):
    """Overlapping boxes by the separating-axis test: (depth, point on a, point on b, unit normal
    from a to b) with b's point = a's - depth * normal. The depth is the smallest overlap over the
    15 axes (the faces of each, cross products of their edges), exact for boxes (the Minkowski
    difference's faces lie on these axes). Along a face of a: b's deepest feature (its centre
    where a face or edge of b is parallel) and its projection onto that face; along a face of b the
    same the other way; along two edges: their closest points. A negative depth: the axis of
    least overlap separates the boxes (points undefined)."""
    S = new_pair_scratch()[0]
    pa, pb, n = np.zeros(3), np.zeros(3), np.zeros(3)
    depth = _box_penetration(Ra, ca, ha, Rb, cb, hb, S, pa, pb, n)
    return depth, pa, pb, n


@njit(cache=True, _nrt=False)
def _box_penetration(Ra, ca, ha, Rb, cb, hb, S, pa, pb, n):
    """``box_penetration`` into pa, pb, n [3] (pa, pb zeros where the depth is negative) in the
    scratch S (rows 23-30): the depth."""
    d, axis, ea, eb, da, db, p1, p2 = S[23, :3], S[24, :3], S[25, :3], S[26, :3], S[27, :3], S[28, :3], \
        S[29, :3], S[30, :3]
    for i in range(3):
        d[i] = cb[i] - ca[i]
        n[i] = pa[i] = pb[i] = 0.0
    best, best_k = np.inf, -1
    for k in range(15):
        for i in range(3):
            if k < 3:
                axis[i] = Ra[i, k]
            elif k < 6:
                axis[i] = Rb[i, k - 3]
            else:
                u, v = (k - 6) // 3, (k - 6) % 3
                i1, i2 = (i + 1) % 3, (i + 2) % 3
                axis[i] = Ra[i1, u] * Rb[i2, v] - Ra[i2, u] * Rb[i1, v]
        norm = np.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2)
        if norm < 1e-9:  # parallel edges: their faces' axes cover this direction
            continue
        reach, gap = 0.0, 0.0
        for i in range(3):
            ua, ub = 0.0, 0.0
            for j in range(3):
                ua += Ra[j, i] * axis[j]
                ub += Rb[j, i] * axis[j]
            reach += abs(ua) * ha[i] + abs(ub) * hb[i]
            gap += d[i] * axis[i]
        overlap = (reach - abs(gap)) / norm
        if overlap < best:
            sign = 1.0 if gap >= 0 else -1.0
            best, best_k = overlap, k
            for i in range(3):
                n[i] = sign * axis[i] / norm
    if best < 0 or best_k < 0:
        return best
    if best_k < 3:  # b's deepest feature into a's face
        _feature_centre(Rb, cb, hb, -n[0], -n[1], -n[2], pb)
        for i in range(3):
            pa[i] = pb[i] + best * n[i]
    elif best_k < 6:
        _feature_centre(Ra, ca, ha, n[0], n[1], n[2], pa)
        for i in range(3):
            pb[i] = pa[i] - best * n[i]
    else:  # the edge of a furthest along n against the edge of b furthest against it
        i, j = (best_k - 6) // 3, (best_k - 6) % 3
        _edge_centre(Ra, ca, ha, i, n[0], n[1], n[2], ea)
        _edge_centre(Rb, cb, hb, j, -n[0], -n[1], -n[2], eb)
        fa, fb = 2 * ha[i], 2 * hb[j]
        for k in range(3):
            da[k], db[k] = fa * Ra[k, i], fb * Rb[k, j]
            p1[k], p2[k] = ea[k] - 0.5 * da[k], eb[k] - 0.5 * db[k]
        u, v = _closest_on_segments(p1, da, p2, db)
        for k in range(3):
            pa[k] = ea[k] + (u - 0.5) * da[k]
            pb[k] = eb[k] + (v - 0.5) * db[k]
    return best


@njit(cache=True, inline="always")
def _feature_centre(R, c, half, d0, d1, d2, out):
    """The centre of the box's face, edge or vertex furthest along d (axes within 1e-9 of
    perpendicular to d count as parallel: their extent is kept)."""
    for i in range(3):
        out[i] = c[i]
    for j in range(3):
        dj = R[0, j] * d0 + R[1, j] * d1 + R[2, j] * d2
        if abs(dj) > 1e-9:
            sj = half[j] if dj > 0 else -half[j]
            for i in range(3):
                out[i] += sj * R[i, j]


@njit(cache=True, inline="always")
def _edge_centre(R, c, half, e, d0, d1, d2, out):
    """The centre of the box's edge along axis e furthest along d."""
    for i in range(3):
        out[i] = c[i]
    for j in range(3):
        if j != e:
            dj = R[0, j] * d0 + R[1, j] * d1 + R[2, j] * d2
            sj = half[j] if dj >= 0 else -half[j]
            for i in range(3):
                out[i] += sj * R[i, j]


# --- narrow phase: capsules (spheres) and boxes in closed form ------------------------------
@njit(cache=True, inline="always")
def _dot3(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


@njit(cache=True, inline="always")
def _rotate(R, v, out, transpose):
    """out = R v (R^T v where ``transpose``) for a 3x3 R."""
    for i in range(3):
        out[i] = R[0, i] * v[0] + R[1, i] * v[1] + R[2, i] * v[2] if transpose else \
            R[i, 0] * v[0] + R[i, 1] * v[1] + R[i, 2] * v[2]


@njit(cache=True, _nrt=False)
def _closest_on_segments(p1, d1, p2, d2):
    """Parameters (s, t) in [0, 1] of the closest points of segments p1 + s d1 and p2 + t d2
    (Ericson, Real-Time Collision Detection 5.1.9)."""
    r0, r1, r2 = p1[0] - p2[0], p1[1] - p2[1], p1[2] - p2[2]
    a, e, f = _dot3(d1, d1), _dot3(d2, d2), d2[0] * r0 + d2[1] * r1 + d2[2] * r2
    if a <= 1e-18 and e <= 1e-18:
        return 0.0, 0.0
    if a <= 1e-18:
        return 0.0, min(max(f / e, 0.0), 1.0)
    c = d1[0] * r0 + d1[1] * r1 + d1[2] * r2
    if e <= 1e-18:
        return min(max(-c / a, 0.0), 1.0), 0.0
    b = _dot3(d1, d2)
    den = a * e - b * b
    s = min(max((b * f - c * e) / den, 0.0), 1.0) if den > 1e-12 * a * e else 0.0
    t = (b * s + f) / e
    if t < 0.0:
        return min(max(-c / a, 0.0), 1.0), 0.0
    if t > 1.0:
        return min(max((b - c) / a, 0.0), 1.0), 1.0
    return s, t


@njit(cache=True, inline="always")
def _point_box(x, half, q):
    """Closest point q of the box [-half, half] to x (local coordinates); returns its distance."""
    d2 = 0.0
    for j in range(3):
        q[j] = min(max(x[j], -half[j]), half[j])
        d2 += (x[j] - q[j]) ** 2
    return np.sqrt(d2)


@njit(cache=True, inline="always")
def _box_gap(A, B, t, half):
    """Distance of the point A + t (B - A) to the box [-half, half]."""
    d2 = 0.0
    for j in range(3):
        x = A[j] + t * (B[j] - A[j])
        e = max(abs(x) - half[j], 0.0)
        d2 += e * e
    return np.sqrt(d2)


@njit(cache=True)
def _segment_box(A, B, half):
    """min over the segment A-B (box coordinates) of the distance to the box [-half, half],
    exactly: the squared distance is a convex piecewise quadratic in the segment's parameter,
    with breaks where a coordinate crosses a face plane; each piece's minimum in closed form (a
    flat stretch: its lowest parameter). Returns (t, d)."""
    return _segment_box_into(A, B, half, np.empty(8))


@njit(cache=True, _nrt=False)
def _segment_box_into(A, B, half, ts):
    """``_segment_box`` with its breaks in ts [8]."""
    ts[0], ts[1] = 0.0, 1.0
    k = 2
    for j in range(3):
        u = B[j] - A[j]
        if u != 0.0:
            for h in (-half[j], half[j]):
                t = (h - A[j]) / u
                if 0.0 < t < 1.0:
                    ts[k] = t
                    k += 1
    for i in range(1, k):  # insertion sort of the breaks
        t, j = ts[i], i - 1
        while j >= 0 and ts[j] > t:
            ts[j + 1] = ts[j]
            j -= 1
        ts[j + 1] = t
    best_t, best = 0.0, np.inf
    for i in range(k - 1):
        t0, t1 = ts[i], ts[i + 1]
        if t1 <= t0:  # a repeated break
            continue
        tm = 0.5 * (t0 + t1)
        qa = qb = 0.0  # the piece's squared distance: qa t^2 + qb t + const
        for j in range(3):
            u = B[j] - A[j]
            x = A[j] + tm * u
            if x > half[j]:
                off = A[j] - half[j]
            elif x < -half[j]:
                off = A[j] + half[j]
            else:
                continue
            qa += u * u
            qb += 2.0 * off * u
        t = t0 if qb >= 0.0 else t1
        if qa > 0.0:
            t = min(max(-qb / (2.0 * qa), t0), t1)
        d = _box_gap(A, B, t, half)
        if d < best:
            best_t, best = t, d
    return best_t, best


@njit(cache=True)
def segment_box_penetration(A, B, half):
    """A segment A-B inside the box [-half, half] (box coordinates) by the separating-axis test:
    (depth, the segment's deepest point, its projection onto the box surface, unit normal from
    the box towards the segment); the depth is exact over the 6 axes (the box's faces, its edges
    crossed with the segment). A negative depth: that axis separates them (points undefined)."""
    S = new_pair_scratch()[0]
    x, q, n = np.zeros(3), np.zeros(3), np.zeros(3)
    depth = _segment_box_penetration(A, B, half, S, x, q, n)
    return depth, x, q, n


@njit(cache=True, _nrt=False)
def _segment_box_penetration(A, B, half, S, x, q, n):
    """``segment_box_penetration`` into x, q, n [3] (x, q zeros where the depth is negative) in
    the scratch S (rows 23-26): the depth."""
    u, axis, e, d = S[23, :3], S[24, :3], S[25, :3], S[26, :3]
    for i in range(3):
        u[i] = B[i] - A[i]
        n[i] = x[i] = q[i] = 0.0
    best, best_k = np.inf, -1
    for k in range(6):
        if k < 3:
            axis[:] = 0.0
            axis[k] = 1.0
        else:  # e_j x u
            j = k - 3
            axis[j] = 0.0
            axis[(j + 1) % 3] = -u[(j + 2) % 3]
            axis[(j + 2) % 3] = u[(j + 1) % 3]
        norm = np.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2)
        if norm < 1e-9:
            continue
        reach = abs(axis[0]) * half[0] + abs(axis[1]) * half[1] + abs(axis[2]) * half[2]
        a, b = _dot3(axis, A), _dot3(axis, B)
        up, down = reach - min(a, b), max(a, b) + reach  # push the segment along +axis or -axis
        overlap, sign = (up, 1.0) if up <= down else (down, -1.0)
        if overlap / norm < best:
            best, best_k = overlap / norm, k
            for i in range(3):
                n[i] = sign * axis[i] / norm
    if best < 0 or best_k < 0:
        return best
    if best_k < 3:  # the segment's deepest point into that face (its middle where it lies parallel)
        da, db = _dot3(n, A), _dot3(n, B)
        for i in range(3):
            x[i] = A[i] if da < db - 1e-12 else (B[i] if db < da - 1e-12 else 0.5 * (A[i] + B[i]))
            q[i] = x[i] + best * n[i]
    else:  # the box edge along e_j furthest along n against the segment
        j = best_k - 3
        for i in range(3):
            e[i] = 0.0 if i == j else (half[i] if n[i] >= 0 else -half[i])
            d[i] = 0.0
        e[j] = -half[j]
        d[j] = 2 * half[j]
        s, t = _closest_on_segments(A, u, e, d)
        for i in range(3):
            x[i] = A[i] + s * u[i]
            q[i] = e[i] + t * d[i]
    return best


@njit(cache=True, inline="always")
def _capsule_segment(p, R, si, f, capsule, start, d):
    """Capsule f's core segment at slice si: its start and its direction (full length along z)."""
    for k in range(3):
        d[k] = 2 * capsule[f, 0] * R[si, f, k, 2]
        start[k] = p[si, f, k] - 0.5 * d[k]


@njit(cache=True, inline="always")
def _segment_in_box(p, R, si, c, bx, capsule, A, B, rel):
    """Capsule c's core segment A-B in box bx's coordinates (rel: scratch [3])."""
    for k in range(3):
        rel[k] = p[si, c, k] - capsule[c, 0] * R[si, c, k, 2] - p[si, bx, k]
    _rotate(R[si, bx], rel, A, True)
    for k in range(3):
        rel[k] += 2 * capsule[c, 0] * R[si, c, k, 2]
    _rotate(R[si, bx], rel, B, True)


@njit(cache=True, _nrt=False)
def pair_distance(p, R, si, fa, fb, is_capsule, is_box, capsule, half, inflate, pa, pb, nrm, S, K):
    """One pair of ``narrow_phase``: (signed distance, done); the witness points and the normal
    from a to b into pa, pb, nrm [3] where done. S, K: scratch (``new_pair_scratch``)."""
    if is_capsule[fa] and is_capsule[fb]:
        p1, da, p2, db, ca, cb, n = S[32, :3], S[33, :3], S[34, :3], S[35, :3], S[36, :3], S[37, :3], S[38, :3]
        _capsule_segment(p, R, si, fa, capsule, p1, da)
        _capsule_segment(p, R, si, fb, capsule, p2, db)
        u, v = _closest_on_segments(p1, da, p2, db)
        for i in range(3):
            ca[i], cb[i] = p1[i] + u * da[i], p2[i] + v * db[i]
            n[i] = cb[i] - ca[i]
        L = np.sqrt(_dot3(n, n))
        if L < 1e-9:
            return 0.0, False
        for i in range(3):
            n[i] = n[i] / L
            pa[i], pb[i], nrm[i] = ca[i] + capsule[fa, 1] * n[i], cb[i] - capsule[fb, 1] * n[i], n[i]
        return L - capsule[fa, 1] - capsule[fb, 1], True
    if (is_capsule[fa] and is_box[fb]) or (is_box[fa] and is_capsule[fb]):
        c, bx = (fa, fb) if is_capsule[fa] else (fb, fa)
        Rb, pbx = R[si, bx], p[si, bx]
        A, B, rel, inner, x, q, n_local = S[32, :3], S[33, :3], S[34, :3], S[35, :3], S[36, :3], S[37, :3], S[38, :3]
        n_box, xw, qw = S[39, :3], S[40, :3], S[41, :3]
        _segment_in_box(p, R, si, c, bx, capsule, A, B, rel)
        for i in range(3):
            inner[i] = half[bx, i] - inflate[bx]
        t, L = _segment_box_into(A, B, inner, S[31])
        if L >= 1e-9:
            for i in range(3):
                x[i] = A[i] + t * (B[i] - A[i])
            _point_box(x, inner, q)
            for i in range(3):
                n_local[i] = (x[i] - q[i]) / L
        else:  # the segment enters the core: the separating-axis depth
            depth = _segment_box_penetration(A, B, inner, S, x, q, n_local)
            if depth < 0:  # touching only
                return 0.0, False
            L = -depth
        _rotate(Rb, n_local, n_box, False)  # world normal from the box towards the capsule
        _rotate(Rb, x, xw, False)
        _rotate(Rb, q, qw, False)
        rc, rb = capsule[c, 1], inflate[bx]
        for i in range(3):
            on_c, on_b = (xw[i] + pbx[i]) - rc * n_box[i], (qw[i] + pbx[i]) + rb * n_box[i]
            if c == fa:
                pa[i], pb[i], nrm[i] = on_c, on_b, -n_box[i]
            else:
                pa[i], pb[i], nrm[i] = on_b, on_c, n_box[i]
        return L - rc - rb, True
    if is_box[fa] and is_box[fb]:
        ra, rb = inflate[fa], inflate[fb]
        ha, hb, ca, cb, n = S[42, :3], S[43, :3], S[36, :3], S[37, :3], S[38, :3]
        for i in range(3):
            ha[i], hb[i] = half[fa, i] - ra, half[fb, i] - rb
        L, ok = _box_box_distance(R[si, fa], p[si, fa], ha, R[si, fb], p[si, fb], hb, S, K, ca, cb)
        if ok and L >= 1e-9:
            for i in range(3):
                n[i] = (cb[i] - ca[i]) / L
        else:  # touching or overlapping cores: the separating-axis depth
            depth = _box_penetration(R[si, fa], p[si, fa], ha, R[si, fb], p[si, fb], hb, S, ca, cb, n)
            if depth < 0:  # apart after all (GJK degenerate): coal
                return 0.0, False
            L = -depth
        for i in range(3):
            pa[i], pb[i], nrm[i] = ca[i] + ra * n[i], cb[i] - rb * n[i], n[i]
        return L - ra - rb, True
    return 0.0, False


@njit(cache=True, _nrt=False)
def pair_gap(p, R, si, fa, fb, is_capsule, is_box, capsule, half, inflate, S, K):
    """``pair_distance``'s signed distance alone, without witness points (validity checks):
    (distance, done); S, K: scratch (``new_pair_scratch``). Capsules and spheres apart from a
    capsule or a box in closed form here; the rest as ``pair_distance`` answers it."""
    if is_capsule[fa] and is_capsule[fb]:
        p1, d1, p2, d2 = S[32, :3], S[33, :3], S[34, :3], S[35, :3]
        _capsule_segment(p, R, si, fa, capsule, p1, d1)
        _capsule_segment(p, R, si, fb, capsule, p2, d2)
        u, v = _closest_on_segments(p1, d1, p2, d2)
        L2 = 0.0
        for k in range(3):
            L2 += (p2[k] + v * d2[k] - p1[k] - u * d1[k]) ** 2
        if L2 >= 1e-18:
            return np.sqrt(L2) - capsule[fa, 1] - capsule[fb, 1], True
    elif (is_capsule[fa] and is_box[fb]) or (is_box[fa] and is_capsule[fb]):
        c, bx = (fa, fb) if is_capsule[fa] else (fb, fa)
        A, B, rel, inner = S[32, :3], S[33, :3], S[34, :3], S[35, :3]
        _segment_in_box(p, R, si, c, bx, capsule, A, B, rel)
        for k in range(3):
            inner[k] = half[bx, k] - inflate[bx]
        L = _segment_box_into(A, B, inner, S[31])[1]
        if L >= 1e-9:
            return L - capsule[c, 1] - inflate[bx], True
    return pair_distance(p, R, si, fa, fb, is_capsule, is_box, capsule, half, inflate, S[45, :3], S[46, :3], S[47, :3],
                         S, K)


@njit(cache=True)
def narrow_phase(p, R, s, a, b, is_capsule, is_box, capsule, half, inflate, below):
    """Signed distances and (where closer than ``below``) witness points and normals from a to b,
    as ``config.pair_witnesses`` returns them, for the pairs that have a closed form: capsule or
    sphere against capsule (segments), against a box or rounded box (apart: the segment's closest
    point; inside the core: the separating-axis depth), and box against box (GJK while apart,
    else the separating-axis depth). ``done[i]`` is False for the pairs left to coal (other
    shapes, capsules whose segments cross: penetration depths)."""
    N = s.shape[0]
    dist, pa, pb, nrm, done = np.zeros(N), np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3)), np.zeros(N, np.bool_)
    narrow_phase_into(p, R, s, a, b, is_capsule, is_box, capsule, half, inflate, below, dist, pa, pb, nrm, done,
                      *new_pair_scratch())
    return dist, pa, pb, nrm, done


@njit(cache=True, _nrt=False)
def narrow_phase_into(p, R, s, a, b, is_capsule, is_box, capsule, half, inflate, below, dist, pa, pb, nrm, done, S, K):
    """``narrow_phase`` into dist, pa, pb, nrm, done (their first len(s) rows), in the scratch S, K."""
    for i in range(s.shape[0]):
        dist[i], done[i] = pair_distance(p, R, s[i], a[i], b[i], is_capsule, is_box, capsule, half, inflate,
                                         pa[i], pb[i], nrm[i], S, K)
        if not done[i]:
            dist[i] = 0.0
            pa[i], pb[i], nrm[i] = 0.0, 0.0, 0.0
        elif not dist[i] < below[i]:  # as pair_witnesses: no witness for pairs not closer than below
            pa[i], pb[i], nrm[i] = 0.0, 0.0, 0.0


class PairWork(NamedTuple):
    """The buffers of one evaluation's pair queries (``new_pair_work``): room for every query and
    its answer (PairAnswers, of which an evaluation's answers are the first rows), the lower
    bounds of one slice's pairs and the pair scratch."""

    room: tuple  # PairAnswers
    gap: np.ndarray
    S: np.ndarray
    K: np.ndarray


@njit(cache=True, inline="always")
def pair_room(slice_mode, q):
    """How many pair queries the queries q (PairQueries) can make on slices of these modes: every
    distance query and every pair of every slice of every collision objective."""
    n = q.q_s.shape[0]
    for s in q.c_slices:
        n += q.pair_ptr[slice_mode[s] + 1] - q.pair_ptr[slice_mode[s]]
    return n


@njit(cache=True, inline="always")
def pair_work_sizes(slice_mode, q):
    """(the room n, floats, indices) that ``take_pair_work`` takes for the queries q (PairQueries)
    on slices of these modes."""
    n = pair_room(slice_mode, q)
    return n, 12 * n + q.pairs.shape[0] + PAIR_SCRATCH_ROWS * 8, 4 * n + 8


@njit(cache=True, inline="always")
def take_pair_work(fb, at, ib, k, n, P):
    """``queries_into``'s buffers (PairWork: room for n queries, the lower bounds of P pairs, the
    pair scratch, its indices not zeroed: ``take_pair_scratch``) as views of fb (floats, from
    element ``at``) and ib (indices, from ``k``), the answers' done flags an array of their own;
    and the elements after them."""
    const, at = take(fb, at, (n,))
    below, at = take(fb, at, (n,))
    dist, at = take(fb, at, (n,))
    pa, at = take(fb, at, (n, 3))
    pb, at = take(fb, at, (n, 3))
    normal, at = take(fb, at, (n, 3))
    gap, at = take(fb, at, (P,))
    s, k = take(ib, k, (n,))
    a, k = take(ib, k, (n,))
    b, k = take(ib, k, (n,))
    group, k = take(ib, k, (n,))
    S, K, at, k = take_pair_scratch(fb, at, ib, k)
    room = PairAnswers(s, a, b, group, const, below, dist, pa, pb, normal, np.empty(n, np.bool_))
    return PairWork(room, gap, S, K), at, k


@njit(cache=True, inline="always")
def new_pair_work(slice_mode, q):
    """``queries_into``'s buffers for the queries q (PairQueries) on slices of these modes
    (``take_pair_work``: room for ``pair_room`` queries), in buffers of their own."""
    n, floats, ints = pair_work_sizes(slice_mode, q)
    wk = take_pair_work(np.empty(floats), 0, np.empty(ints, np.int64), 0, n, q.pairs.shape[0])[0]
    wk.K[:] = 0
    return wk


@njit(cache=True)
def shape_queries(p, R, slice_mode, q):
    """The pair queries of one evaluation (``q``: PairQueries) and their closed-form answers
    (PairAnswers): the distance queries first, then for each accumulated-collisions objective k
    (slices c_slices[c_ptr[k]:c_ptr[k + 1]], first group c_g0[k]) the candidate pairs closer than
    its margin by their bounds (bounding spheres, a sphere against a box, two boxes' separating
    axes)."""
    wk = new_pair_work(slice_mode, q)
    return pair_answers(wk, queries_into(p, R, slice_mode, q, wk))


@njit(cache=True, inline="always")
def pair_answers(wk, m):
    """The first m answers in the buffers wk (PairWork) as PairAnswers (views). Inlined, so a
    kernel compiled without reference counts may take them too (they are then its own views)."""
    room = wk.room
    return PairAnswers(room.s[:m], room.a[:m], room.b[:m], room.group[:m], room.const[:m], room.below[:m],
                       room.dist[:m], room.pa[:m], room.pb[:m], room.normal[:m], room.done[:m])


@njit(cache=True, _nrt=False)
def queries_into(p, R, slice_mode, q, wk):
    """``shape_queries``'s queries and answers in the first rows of the buffers wk (``new_pair_work``);
    returns their count (``pair_answers`` makes their views, valid until wk's next use). Compiled
    without reference counts, as the kernels that neither allocate nor return arrays."""
    room, gap = wk.room, wk.gap
    s, a, b, g, const, below = room.s, room.a, room.b, room.group, room.const, room.below
    m = q.q_s.shape[0]
    for i in range(m):  # (element by element: no copies)
        s[i], a[i], b[i], g[i], const[i], below[i] = q.q_s[i], q.q_a[i], q.q_b[i], q.q_g[i], q.q_c[i], q.q_below[i]
    pairs = q.pairs
    for k in range(q.c_ptr.shape[0] - 1):
        for i in range(q.c_ptr[k + 1] - q.c_ptr[k]):
            si = q.c_slices[q.c_ptr[k] + i]
            mo = slice_mode[si]
            p0, p1, b0, b1 = q.pair_ptr[mo], q.pair_ptr[mo + 1], q.box_ptr[mo], q.box_ptr[mo + 1]
            _slice_gaps(p, R, si, pairs[p0:p1, 0], pairs[p0:p1, 1], q.radius, q.box_col[b0:b1], q.box_frame[b0:b1],
                        q.box_sign[b0:b1], q.box_half[b0:b1], q.box_rad[b0:b1], gap, q.c_margin[k])
            for j in range(p1 - p0):
                if gap[j] < q.c_margin[k]:
                    fa, fb = pairs[p0 + j, 0], pairs[p0 + j, 1]
                    if q.is_box[fa] and q.is_box[fb] and _box_separation(
                            R[si, fa], p[si, fa], q.half[fa], R[si, fb], p[si, fb], q.half[fb], wk.S[0:3, :3],
                            wk.S[3, :3]) >= q.c_margin[k]:
                        continue  # two boxes a separating axis holds that far apart (~10x cheaper than GJK)
                    s[m], a[m], b[m] = si, fa, fb
                    g[m], const[m], below[m] = q.c_g0[k] + i, q.c_margin[k], q.c_margin[k]
                    m += 1
    narrow_phase_into(p, R, s[:m], a[:m], b[:m], q.is_capsule, q.is_box, q.capsule, q.half, q.inflate, below[:m],
                      room.dist[:m], room.pa[:m], room.pb[:m], room.normal[:m], room.done[:m], wk.S, wk.K)
    return m
