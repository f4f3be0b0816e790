"""numba kernels of ``rrt.PathFinder``'s validity checks: the clearances of a batch of
configurations and the whole edge certificate of ``PathFinder.edges_valid`` in one call.

Clearances are the bounding-volume gaps of every pair, exact (``narrow_phase``'s closed forms)
where a gap is below the collision threshold. A colliding pair needs no exact depth, only a value
below the threshold: two capsules, or a capsule and a box, whose cores intersect get minus their
radii (an upper bound of the signed distance) where that is below it. Pairs with none of these
(cylinders, meshes, thin capsules) are reported open: the caller answers them with coal
(``PathFinder._clearances``) or runs its numpy path (``PathFinder._certify``).
Kernels are compiled on first use and cached on disk (``planners.kernel_cache``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from planners.geom.narrowphase import narrow_phase, sphere_box_gaps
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
def clearances(Q, margin, sc):
    """(ok [B], L [B, P], open [B, P]) for configurations Q [B, n]: inside the limits and every
    clearance at least ``margin``; L as the module says; ``open`` marks the pairs left to coal
    (their L is the gap, a lower bound)."""
    B, n = Q.shape
    P = sc.a.shape[0]
    R, p, _, _ = forward(Q, np.zeros(B, np.int64), *sc.kinematics, False)
    L = sphere_box_gaps(p, R, np.arange(B), sc.a, sc.b, sc.radius, *sc.boxes)
    is_capsule, is_box, capsule, _, inflate = sc.shapes
    opened = np.zeros((B, P), dtype=np.bool_)
    close = 0
    for r in range(B):
        for k in range(P):
            if L[r, k] < margin:
                close += 1
    if close:
        qs, qk = np.empty(close, np.int64), np.empty(close, np.int64)
        c = 0
        for r in range(B):
            for k in range(P):
                if L[r, k] < margin:
                    qs[c], qk[c] = r, k
                    c += 1
        fa, fb = sc.a[qk], sc.b[qk]
        dist, _, _, _, done = narrow_phase(p, R, qs, fa, fb, *sc.shapes, np.full(close, -np.inf))
        for i in range(close):
            r, k, ia, ib = qs[i], qk[i], fa[i], fb[i]
            if done[i]:
                L[r, k] = dist[i]
                continue
            # not answered in closed form: the cores touch or intersect, or no closed form
            bound = np.inf
            cap_a, cap_b = is_capsule[ia], is_capsule[ib]
            if cap_a and cap_b:
                bound = -(capsule[ia, 1] + capsule[ib, 1])
            elif cap_a and is_box[ib]:
                bound = -(capsule[ia, 1] + inflate[ib])
            elif is_box[ia] and cap_b:
                bound = -(inflate[ia] + capsule[ib, 1])
            if bound < margin:
                L[r, k] = bound
            else:
                opened[r, k] = True
    ok = np.ones(B, dtype=np.bool_)
    for r in range(B):
        for j in range(n):
            if Q[r, j] < sc.lo[j] or Q[r, j] > sc.hi[j]:
                ok[r] = False
        for k in range(P):
            if L[r, k] < margin:
                ok[r] = False
    return ok, L, opened


@njit(cache=True)
def certify_edges(QA, QB, reach, pair_reach, step, coarse, certify_travel, margin, sc):
    """``PathFinder._certify`` compiled: 1 when every edge QA[i] -> QB[i] is certified free,
    0 when one is found in collision, -1 when a check met an open pair (the caller decides with
    coal); (the result, configurations checked)."""
    E, n = QA.shape
    P = pair_reach.shape[0]
    D = QB - QA
    m = np.empty(E, np.int64)
    total = 0
    for e in range(E):
        travel = 0.0
        for j in range(n):
            travel += abs(D[e, j]) * reach[j]
        k = max(1, int(np.ceil(travel / step)))
        m[e] = max(1, int(np.ceil(k / coarse)))
        total += m[e] + 1
    ce, ct = np.empty(total, np.int64), np.empty(total)
    c = 0
    for e in range(E):  # as np.linspace(0, 1, m + 1)
        for i in range(m[e] + 1):
            ce[c], ct[c] = e, 1.0 if i == m[e] else i * (1.0 / m[e])
            c += 1
    Q = np.empty((total, n))
    for i in range(total):
        Q[i] = QA[ce[i]] + ct[i] * D[ce[i]]
    ok, L, opened = clearances(Q, margin, sc)
    checks = total
    if opened.any():
        return -1, checks
    for i in range(total):
        if ct[i] > 0 and not ok[i]:
            return 0, checks
    rel = np.zeros((E, P))  # relative travel of each pair over each whole edge
    floor = np.empty(E)
    for e in range(E):
        big = 0.0
        for k in range(P):
            for j in range(n):
                rel[e, k] += abs(D[e, j]) * pair_reach[k, j]
            big = max(big, rel[e, k])
        floor[e] = certify_travel / max(big, 1e-12)
    K = total - E  # intervals between consecutive checks of one edge
    ie, lo_t, hi_t = np.empty(K, np.int64), np.empty(K), np.empty(K)
    lo_L, hi_L = np.empty((K, P)), np.empty((K, P))
    c = 0
    for i in range(total - 1):
        if ce[i] == ce[i + 1]:
            ie[c], lo_t[c], hi_t[c], lo_L[c], hi_L[c] = ce[i], ct[i], ct[i + 1], L[i], L[i + 1]
            c += 1
    while K:
        keep = np.zeros(K, dtype=np.bool_)
        n_keep = 0
        for i in range(K):
            w = hi_t[i] - lo_t[i]
            free = True
            for k in range(P):
                if 0.5 * (lo_L[i, k] + hi_L[i, k]) - 0.5 * w * rel[ie[i], k] < margin:
                    free = False
                    break
            if not free and w > floor[ie[i]]:
                keep[i] = True
                n_keep += 1
        if n_keep == 0:
            return 1, checks
        Q = np.empty((n_keep, n))
        ke, kl, kh = np.empty(n_keep, np.int64), np.empty(n_keep), np.empty(n_keep)
        kL, kH = np.empty((n_keep, P)), np.empty((n_keep, P))
        c = 0
        for i in range(K):
            if keep[i]:
                ke[c], kl[c], kh[c], kL[c], kH[c] = ie[i], lo_t[i], hi_t[i], lo_L[i], hi_L[i]
                Q[c] = QA[ie[i]] + 0.5 * (lo_t[i] + hi_t[i]) * D[ie[i]]
                c += 1
        ok, Lm, opened = clearances(Q, margin, sc)
        checks += n_keep
        if opened.any():
            return -1, checks
        for i in range(n_keep):
            if not ok[i]:
                return 0, checks
        K = 2 * n_keep  # each kept interval split at its midpoint: the lower halves, then the upper
        ie, lo_t, hi_t = np.empty(K, np.int64), np.empty(K), np.empty(K)
        lo_L, hi_L = np.empty((K, P)), np.empty((K, P))
        for i in range(n_keep):
            mid = 0.5 * (kl[i] + kh[i])
            ie[i], lo_t[i], hi_t[i], lo_L[i], hi_L[i] = ke[i], kl[i], mid, kL[i], Lm[i]
            j = n_keep + i
            ie[j], lo_t[j], hi_t[j], lo_L[j], hi_L[j] = ke[i], mid, kh[i], Lm[i], kH[i]
    return 1, checks
