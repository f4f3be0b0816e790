"""Signed distances between shapes at given poses: closed forms for capsule pairs, coal (GJK/EPA)
for everything else, with witness points and normals. Poses are plain arrays (R [N, 3, 3],
p [N, 3]); ``kin.collision`` feeds them from a kinematic state."""

from __future__ import annotations

import threading

import numpy as np

from planners.geom.shapes import CollisionShape

_QUERY = threading.local()  # one coal request/result/transforms per thread (coal objects are not thread-safe)


def _coal_query() -> tuple:
    """This thread's coal distance request, result and two transforms, reused by every query."""
    q = getattr(_QUERY, "q", None)
    if q is None:
        import coal

        req = coal.DistanceRequest()
        req.enable_signed_distance = True
        req.gjk_tolerance = 1e-9  # coal's 1e-6 default: distances of curved shapes too noisy for gradients
        q = _QUERY.q = req, coal.DistanceResult(), coal.Transform3s(), coal.Transform3s()
    return q


def capsule_distances(Ra: np.ndarray, pa: np.ndarray, ha: np.ndarray, ra: np.ndarray,
                      Rb: np.ndarray, pb: np.ndarray, hb: np.ndarray, rb: np.ndarray) -> np.ndarray:
    """Signed distances [N] between capsules (axes along their z, half-lengths h, radii r) at poses
    (R, p): the closest points of the two axis segments (Ericson, Real-Time Collision Detection
    5.1.9, all pairs at once) minus both radii."""
    ha, hb = ha[:, None], hb[:, None]
    d1, d2 = 2 * ha * Ra[..., 2], 2 * hb * Rb[..., 2]  # segment vectors
    p1, p2 = pa - 0.5 * d1, pb - 0.5 * d2  # segment starts
    r = p1 - p2
    aa, ee = np.sum(d1 * d1, -1), np.sum(d2 * d2, -1)
    bb, cc, ff = np.sum(d1 * d2, -1), np.sum(d1 * r, -1), np.sum(d2 * r, -1)
    aa_, ee_ = np.maximum(aa, 1e-18), np.maximum(ee, 1e-18)
    denom = aa * ee - bb * bb
    with np.errstate(divide="ignore", invalid="ignore"):
        sc = np.where(denom > 1e-12 * aa_ * ee_, np.clip((bb * ff - cc * ee) / denom, 0.0, 1.0), 0.0)
    tc = (bb * sc + ff) / ee_
    lo, hi = tc < 0, tc > 1
    sc = np.where(lo, np.clip(-cc / aa_, 0.0, 1.0), np.where(hi, np.clip((bb - cc) / aa_, 0.0, 1.0), sc))
    tc = np.clip(tc, 0.0, 1.0)
    gap = p1 + d1 * sc[:, None] - p2 - d2 * tc[:, None]
    return np.sqrt(np.sum(gap * gap, -1)) - ra - rb


def _coal_distance(sa: CollisionShape, Ra: np.ndarray, pa: np.ndarray, sb: CollisionShape, Rb: np.ndarray,
                   pb: np.ndarray) -> tuple[float, object]:
    """The signed distance of one pair and coal's result (witness points, normal) for it."""
    import coal

    req, res, T1, T2 = _coal_query()
    T1.setRotation(Ra)
    T1.setTranslation(pa)
    T2.setRotation(Rb)
    T2.setTranslation(pb)
    res.clear()
    return coal.distance(sa.geom, T1, sb.geom, T2, req, res) - sa.inflate - sb.inflate, res


def coal_distances(shapes_a: list[CollisionShape], Ra: np.ndarray, pa: np.ndarray, shapes_b: list[CollisionShape],
                   Rb: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """Signed distances [N] between shapes_a[i] at (Ra[i], pa[i]) and shapes_b[i] at (Rb[i], pb[i])."""
    return np.array([_coal_distance(sa, Ra[i], pa[i], sb, Rb[i], pb[i])[0]
                     for i, (sa, sb) in enumerate(zip(shapes_a, shapes_b))], dtype=float).reshape(-1)


def coal_witnesses(shapes_a: list[CollisionShape], Ra: np.ndarray, pa: np.ndarray, shapes_b: list[CollisionShape],
                   Rb: np.ndarray, pb: np.ndarray, below: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """Signed distances [N] and, for the pairs closer than ``below`` (all where None), the witness
    points on a and b and the unit normal from a to b [N, 3] (zeros else)."""
    N = len(shapes_a)
    dist = np.zeros(N)
    wa, wb, nrm = np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3))
    for i, (sa, sb) in enumerate(zip(shapes_a, shapes_b)):
        d, res = _coal_distance(sa, Ra[i], pa[i], sb, Rb[i], pb[i])
        dist[i] = d
        if below is not None and not d < below[i]:
            continue
        n = np.asarray(res.normal, dtype=float)
        if not float(n @ n) > 0.25:  # no usable normal (NaN or degenerate): the centre line
            n = pb[i] - pa[i]
            n = n / max(np.linalg.norm(n), 1e-12)
        wa[i] = np.asarray(res.getNearestPoint1()) + sa.inflate * n
        wb[i] = np.asarray(res.getNearestPoint2()) - sb.inflate * n
        nrm[i] = n
    return dist, wa, wb, nrm
