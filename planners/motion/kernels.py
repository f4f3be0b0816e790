"""numba kernels of ``rrt.PathFinder``'s validity checks: the clearances of a batch of
configurations and the whole edge certificate of ``PathFinder.edges_valid`` in one call.

Clearances are the bounding-volume gaps of every pair, exact (``narrow_phase``'s closed forms;
for two boxes the separating axes' bound first) where a gap is below the collision threshold,
and at an edge's bisection midpoints for every pair queried there. A colliding pair needs no
exact depth, only a value below the threshold: two capsules, or a capsule and a box, whose cores
intersect get minus their radii (an upper bound of the signed distance) where that is below it. Pairs with none of these
(cylinders, meshes, thin capsules) are reported open: the caller answers them with coal
(``PathFinder._clearances``) or runs its numpy path (``PathFinder._certify``).
Kernels are compiled on first use and cached on disk (``planners.kernel_cache``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from planners.geom.narrowphase import box_separation, new_pair_scratch, pair_gap, sphere_box_gap, sphere_gap
from planners.kin.kernels import forward


class Scene(NamedTuple):
    """What the checks need of the model: joint limits, the kinematics (``kernels.forward``'s
    model after the slice modes, ``KinematicModel._kernel_arrays``), the pairs and their bounding
    volumes (``sphere_box_gaps``' inputs), and the shapes (``KinematicModel.narrow_phase_arrays``)."""
    lo: np.ndarray
    hi: np.ndarray
    kinematics: tuple
    a: np.ndarray
    b: np.ndarray
    radius: np.ndarray
    boxes: tuple  # box_col, box_frame, box_sign, box_half, box_rad
    shapes: tuple  # is_capsule, is_box, capsule, half, inflate


@njit(cache=True)
def _box_column_of(P, box_col):
    """Each pair's box column (the sphere-against-box refinement of its gap), -1 where none."""
    out = np.full(P, -1, np.int64)
    for u in range(box_col.shape[0]):
        out[box_col[u]] = u
    return out


@njit(cache=True)
def _pair_clearances(R, p, r, pairs, n_pairs, margin, sc, box_of, L, opened, scratch, exact_below):
    """L[k] (and opened[k]) for the pair indices pairs[:n_pairs] at configuration r's poses, as
    the module says: a pair's gap (as ``narrowphase.sphere_box_gaps`` bounds it) where that is at
    least ``exact_below``, else its distance (two boxes: their separating axes' bound, GJK where
    that is below ``margin``); the other entries are left as they are. Returns whether all of
    them are at least ``margin``."""
    is_capsule, is_box, capsule, half, inflate = sc.shapes
    _, box_frame, box_sign, box_half, box_rad = sc.boxes
    ok = True
    for i in range(n_pairs):
        k = pairs[i]
        ia, ib = sc.a[k], sc.b[k]
        gap = sphere_gap(p, r, ia, ib, sc.radius)
        u = box_of[k]
        if u >= 0:  # a sphere against an oriented box
            gap = max(gap, sphere_box_gap(p, R, r, ia, ib, box_frame[u], box_sign[u], box_half, u, box_rad[u]))
        L[k] = gap
        if gap >= exact_below:
            continue
        if is_box[ia] and is_box[ib]:  # two boxes (rounded ones lie inside theirs): separating axes, GJK near contact
            gap = L[k] = max(gap, box_separation(R[r, ia], p[r, ia], half[ia], R[r, ib], p[r, ib], half[ib]))
            if gap >= margin:
                continue
        dist, done = pair_gap(p, R, r, ia, ib, *sc.shapes, scratch[0], scratch[1])
        if done:
            L[k] = dist
        else:  # not answered in closed form: the cores touch or intersect, or no closed form
            bound = np.inf
            if is_capsule[ia] and is_capsule[ib]:
                bound = -(capsule[ia, 1] + capsule[ib, 1])
            elif is_capsule[ia] and is_box[ib]:
                bound = -(capsule[ia, 1] + inflate[ib])
            elif is_box[ia] and is_capsule[ib]:
                bound = -(inflate[ia] + capsule[ib, 1])
            if bound < margin:
                L[k] = bound
            elif gap < margin:  # (a gap at least the margin stands as the pair's clearance)
                opened[k] = True
        if L[k] < margin:
            ok = False
    return ok


@njit(cache=True)
def _within_limits(q, lo, hi):
    for j in range(q.shape[0]):
        if q[j] < lo[j] or q[j] > hi[j]:
            return False
    return True


@njit(cache=True)
def clearances(Q, margin, sc):
    """(ok [B], L [B, P], open [B, P]) for configurations Q [B, n]: inside the limits and every
    clearance at least ``margin``; L as the module says; ``open`` marks the pairs left to coal
    (their L is the gap, a lower bound)."""
    B = Q.shape[0]
    P = sc.a.shape[0]
    R, p, _, _ = forward(Q, np.zeros(B, np.int64), *sc.kinematics, False)
    box_of, every, scratch = _box_column_of(P, sc.boxes[0]), np.arange(P), new_pair_scratch()
    L, opened, ok = np.empty((B, P)), np.zeros((B, P), dtype=np.bool_), np.empty(B, dtype=np.bool_)
    for r in range(B):
        free = _pair_clearances(R, p, r, every, P, margin, sc, box_of, L[r], opened[r], scratch, margin)
        ok[r] = free and _within_limits(Q[r], sc.lo, sc.hi)
    return ok, L, opened


@njit(cache=True)
def _check_order(m):
    """The order of an edge's first checks at i / m, i = 0..m: its end, then the grid's midpoints
    breadth first (a collision anywhere along the edge is met early), its start (assumed valid:
    only its clearances are needed) last."""
    order = np.empty(m + 1, np.int64)
    order[0], c = m, 1
    lo, hi = np.empty(2 * m + 1, np.int64), np.empty(2 * m + 1, np.int64)  # every interval ever queued
    lo[0], hi[0], head, tail = 0, m, 0, 1
    while head < tail:
        a, b = lo[head], hi[head]
        head += 1
        if b - a < 2:
            continue
        mid = (a + b) // 2
        order[c] = mid
        c += 1
        lo[tail], hi[tail] = a, mid
        tail += 1
        lo[tail], hi[tail] = mid, b
        tail += 1
    order[c] = 0
    return order


@njit(cache=True)
def certify_edges(QA, QB, reach, pair_reach, step, coarse, certify_travel, margin, sc):
    """``PathFinder._certify`` compiled: 1 when every edge QA[i] -> QB[i] is certified free,
    0 when one is found in collision, -1 when a check met an open pair (the caller decides with
    coal); (the result, configurations checked). The same certificate as the numpy loop, checked
    one configuration at a time: an edge's first checks in ``_check_order`` (the first one in
    collision ends the call), and at a bisection midpoint only the pairs its interval has not
    yet certified (a pair certified over an interval is certified over its halves)."""
    E, n = QA.shape
    P = pair_reach.shape[0]
    D = QB - QA
    box_of, every, scratch = _box_column_of(P, sc.boxes[0]), np.arange(P), new_pair_scratch()
    opened = np.zeros(P, dtype=np.bool_)
    q = np.empty((1, n))
    zero = np.zeros(1, np.int64)
    m = np.empty(E, np.int64)
    total = 0
    for e in range(E):
        travel = 0.0
        for j in range(n):
            travel += abs(D[e, j]) * reach[j]
        m[e] = max(1, int(np.ceil(max(1, int(np.ceil(travel / step))) / coarse)))
        total += m[e] + 1
    ce, ct = np.empty(total, np.int64), np.empty(total)
    L = np.empty((total, P))
    checks, c = 0, 0
    for e in range(E):  # the first checks at np.linspace(0, 1, m + 1), edge by edge
        for i in range(m[e] + 1):
            ce[c + i], ct[c + i] = e, 1.0 if i == m[e] else i * (1.0 / m[e])
        for i in _check_order(m[e]):
            for j in range(n):
                q[0, j] = QA[e, j] + ct[c + i] * D[e, j]
            R, p, _, _ = forward(q, zero, *sc.kinematics, False)
            free = _pair_clearances(R, p, 0, every, P, margin, sc, box_of, L[c + i], opened, scratch, margin)
            checks += 1
            if opened.any():
                return -1, checks
            if i > 0 and not (free and _within_limits(q[0], sc.lo, sc.hi)):
                return 0, checks
        c += m[e] + 1
    rel = np.zeros((E, P))  # relative travel of each pair over each whole edge
    floor = np.empty(E)
    for e in range(E):
        big = 0.0
        for k in range(P):
            for j in range(n):
                rel[e, k] += abs(D[e, j]) * pair_reach[k, j]
            big = max(big, rel[e, k])
        floor[e] = certify_travel / max(big, 1e-12)
    # the intervals between consecutive checks of one edge, each with the pairs it does not certify
    # (their clearances at its ends): pair lists [first, first + count) of the flat arrays below
    cap = (total - E) * P
    it_e, it_lo, it_hi = np.empty(total, np.int64), np.empty(total), np.empty(total)
    it_first, it_count = np.empty(total, np.int64), np.empty(total, np.int64)
    pk, pl, ph = np.empty(cap, np.int64), np.empty(cap), np.empty(cap)
    K = N = 0
    for i in range(total - 1):
        if ce[i] != ce[i + 1]:
            continue
        e, w, cnt = ce[i], ct[i + 1] - ct[i], 0
        for k in range(P):
            if 0.5 * (L[i, k] + L[i + 1, k]) - 0.5 * w * rel[e, k] < margin:
                pk[N + cnt], pl[N + cnt], ph[N + cnt] = k, L[i, k], L[i + 1, k]
                cnt += 1
        if cnt and w > floor[e]:  # below the floor an interval is accepted (see the docstring)
            it_e[K], it_lo[K], it_hi[K], it_first[K], it_count[K] = e, ct[i], ct[i + 1], N, cnt
            K += 1
            N += cnt
    todo, Lrow = np.empty(P, np.int64), np.empty(P)
    while K:  # one round: every interval's midpoint, then its halves with the pairs they do not certify
        n_e, n_lo, n_hi = np.empty(2 * K, np.int64), np.empty(2 * K), np.empty(2 * K)
        n_first, n_count = np.empty(2 * K, np.int64), np.empty(2 * K, np.int64)
        n_pk, n_pl, n_ph = np.empty(2 * N, np.int64), np.empty(2 * N), np.empty(2 * N)
        K2 = N2 = 0
        for i in range(K):
            e, a, b, f, cnt = it_e[i], it_lo[i], it_hi[i], it_first[i], it_count[i]
            mid = 0.5 * (a + b)
            for u in range(cnt):
                todo[u] = pk[f + u]
            for j in range(n):
                q[0, j] = QA[e, j] + mid * D[e, j]
            R, p, _, _ = forward(q, zero, *sc.kinematics, False)
            free = _pair_clearances(R, p, 0, todo, cnt, margin, sc, box_of, Lrow, opened, scratch, np.inf)
            checks += 1
            if opened.any():
                return -1, checks
            if not (free and _within_limits(q[0], sc.lo, sc.hi)):
                return 0, checks
            w = 0.5 * (b - a)
            for half in range(2):  # the lower half, then the upper
                c2 = 0
                for u in range(cnt):
                    k = pk[f + u]
                    l0, l1 = (pl[f + u], Lrow[k]) if half == 0 else (Lrow[k], ph[f + u])
                    if 0.5 * (l0 + l1) - 0.5 * w * rel[e, k] < margin:
                        n_pk[N2 + c2], n_pl[N2 + c2], n_ph[N2 + c2] = k, l0, l1
                        c2 += 1
                if c2 and w > floor[e]:
                    n_e[K2], n_first[K2], n_count[K2] = e, N2, c2
                    n_lo[K2], n_hi[K2] = (a, mid) if half == 0 else (mid, b)
                    K2 += 1
                    N2 += c2
        it_e, it_lo, it_hi, it_first, it_count, pk, pl, ph = n_e, n_lo, n_hi, n_first, n_count, n_pk, n_pl, n_ph
        K, N = K2, N2
    return 1, checks
