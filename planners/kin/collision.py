"""Distances between the shapes of a kinematic state (``KinState``) and their Jacobians: cheap
lower bounds for broad phases, closed forms (``geom.narrowphase``), coal for the rest."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from planners import backend
from planners.geom import distance, narrowphase
from planners.kin import kernels

if TYPE_CHECKING:  # annotations only: the model imports this module
    from planners.kin.model import KinState


def capsule_distances(ks: KinState, s: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Signed distances [N] between capsule frames a and b at slices s, in closed form."""
    M = ks.model
    return distance.capsule_distances(ks.R[s, a], ks.p[s, a], M.capsule[a, 0], M.capsule[a, 1],
                                      ks.R[s, b], ks.p[s, b], M.capsule[b, 0], M.capsule[b, 1])


def pair_distances(ks: KinState, s: np.ndarray, a: np.ndarray, b: np.ndarray,
                   with_jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Signed distances [N] between shapes of frames a and b at slice indices s, and their
    Jacobians [N, D] (from the witness points: d(dist) = n . (dp_b - dp_a))."""
    M = ks.model
    N = len(s)
    if not with_jacobian and backend.compiled():  # distances only (validity checks): closed forms, coal for the rest
        below = np.full(N, -np.inf)  # no witness points
        d, pa, pb, nrm, done = narrowphase.narrow_phase(ks.p, ks.R, s, a, b, *M.narrow_phase_arrays(), below)
        answer_open_pairs(ks, s, a, b, below, d, pa, pb, nrm, done)
        return d, None
    if not with_jacobian:  # distances only (validity checks): no witness points
        dist = np.zeros(N)
        caps = M.shape_is_capsule[a] & M.shape_is_capsule[b]
        if caps.sum() >= 24:  # many capsule pairs in closed form (below ~24 the coal loop is quicker)
            dist[caps] = capsule_distances(ks, s[caps], a[caps], b[caps])
            rest = np.flatnonzero(~caps)
            dist[rest] = pair_distances(ks, s[rest], a[rest], b[rest], with_jacobian=False)[0]
            return dist, None
        return distance.coal_distances([M.shapes[i] for i in a], ks.R[s, a], ks.p[s, a],
                                       [M.shapes[i] for i in b], ks.R[s, b], ks.p[s, b]), None
    dist, pa, pb, nrm = pair_witnesses(ks, s, a, b)
    if N == 0:
        return dist, None
    if backend.compiled():
        return dist, kernels.pair_jacobians(s, a, b, pa, pb, nrm, M.slice_mode if len(M.mode_parents) > 1 else
                                            np.zeros(len(ks.p), dtype=np.int64), M.anc_stack, ks.dof_a, ks.dof_o,
                                            M.dof_rot)
    Ja = ks.jac_pos(s, a, pa)
    Jb = ks.jac_pos(s, b, pb)
    return dist, np.einsum("ni,nid->nd", nrm, Jb - Ja)


def pair_witnesses(ks: KinState, s: np.ndarray, a: np.ndarray, b: np.ndarray,
                   below: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """Signed distances [N] of shape pairs and, for the pairs closer than ``below`` (all where
    None), their witness points on a and b and the unit normal from a to b [N, 3] (zeros else)."""
    M = ks.model
    return distance.coal_witnesses([M.shapes[i] for i in a], ks.R[s, a], ks.p[s, a],
                                   [M.shapes[i] for i in b], ks.R[s, b], ks.p[s, b], below)


def answer_open_pairs(ks: KinState, s: np.ndarray, a: np.ndarray, b: np.ndarray, below: np.ndarray, d: np.ndarray,
                      pa: np.ndarray, pb: np.ndarray, nrm: np.ndarray, done: np.ndarray) -> None:
    """Coal's answers (``pair_witnesses``) into d, pa, pb, nrm for the pair queries that the
    closed forms of ``narrowphase.narrow_phase`` left open (``done`` False)."""
    q = np.flatnonzero(~done)
    if len(q):
        d[q], pa[q], pb[q], nrm[q] = pair_witnesses(ks, s[q], a[q], b[q], below[q])


def lower_bound_gaps(ks: KinState, s: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Cheap lower bounds [len(s), P] of the distances of shape pairs: bounding spheres, refined
    for a sphere against an oriented box where one shape is a box (tables are large and flat)."""
    M = ks.model
    a, b = pairs[:, 0], pairs[:, 1]
    if backend.compiled():
        cols, box, sign, half, rad = box_columns(M, pairs)
        return narrowphase.sphere_box_gaps(ks.p, ks.R, s, a, b, M.shape_radius, cols, box, sign, half, rad)
    P = ks.p[s]
    diff = P[:, b] - P[:, a]  # b's centre seen from a
    gap = np.sqrt(np.einsum("spi,spi->sp", diff, diff)) - M.shape_radius[a] - M.shape_radius[b]
    cols, box, sign, half, rad = box_columns(M, pairs)
    if not len(cols):
        return gap
    if len(s) < 64:  # few slices: all box pairs in one pass (fewer numpy calls)
        local = ((sign[:, None] * diff[:, cols])[..., None, :] @ ks.R[s[:, None], box[None]])[..., 0, :]
    else:  # many slices: one batched rotation per box frame (no [slices x pairs] gather of rotations)
        local = np.empty((len(s), len(cols), 3))
        for u in np.unique(box):
            k = np.flatnonzero(box == u)
            local[:, k] = (sign[k, None] * diff[:, cols[k]]) @ ks.R[s, u]
    out = np.maximum(np.abs(local) - half, 0.0)
    gap[:, cols] = np.maximum(gap[:, cols], np.sqrt(np.einsum("spi,spi->sp", out, out)) - rad)
    return gap


def box_columns(M, pairs: np.ndarray) -> tuple:
    """Pair columns that involve a box, with the box, the sign of the centre difference, the box's
    half extents and the other shape's radius (cached per model and pair list)."""
    cache = M._box_column_cache
    key = pairs.tobytes()
    if key not in cache:
        parts = []
        a_box = M.shape_is_box[pairs[:, 0]]
        b_box = M.shape_is_box[pairs[:, 1]]
        # one side per pair (each column once); two boxes: the one whose partner's sphere is smaller
        use_a = a_box & (~b_box | (M.shape_radius[pairs[:, 1]] <= M.shape_radius[pairs[:, 0]]))
        for side, sign, use in ((0, 1.0, use_a), (1, -1.0, b_box & ~use_a)):
            box, other = pairs[:, side], pairs[:, 1 - side]
            cols = np.flatnonzero(use)
            parts.append((cols, box[cols], np.full(len(cols), sign), M.shape_half[box[cols]],
                          M.shape_radius[other[cols]]))
        cache[key] = tuple(np.concatenate(x) for x in zip(*parts))
    return cache[key]
