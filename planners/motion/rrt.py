"""PathFinder: a sampling-based planner on OMPL (lazy bi-directional KPIECE by default, or
RRTConnect) in the space of the Config's active joints, plus smoothing.

Validity: joint limits and no collision in the planning model (held objects included: a frame
attached to the gripper moves with it). Edges (a custom OMPL motion validator) are checked by
conservative advancement in batches: per shape and joint, a configuration-independent bound on how
far a point of the shape moves per radian (``joint_reach``) bounds how much a pair's distance can
shrink between two checked configurations; an interval whose two ends are far enough from every
collision is certified free in continuum, the others are bisected until certified (or found in
collision): no accepted edge comes closer than ``margin - tolerance`` anywhere along it (to within
CERTIFY_TRAVEL / 2, 5 um, where an edge grazes the threshold). The whole certificate is one compiled call
(``motion.kernels``); a numpy loop mirrors it (and takes over where a pair needs coal).
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np

from planners import backend
from planners.errors import InvalidArgumentError, PlanningFailed, UnknownNameError
from planners.kin.collision import box_columns, lower_bound_gaps, pair_distances
from planners.kin.config import Config
from planners.kin.joints import JT
from planners.kin.model import KinematicModel
from planners.motion import kernels

REACH = 1.2  # [m]: fallback bound on the distance of any robot point from a joint axis
CERTIFY_TRAVEL = 1e-5  # [m]: relative travel below which an edge interval is not bisected further
# OMPL planners PathFinder runs, with the longest motion [rad] each tries in one step (OMPL's
# range; None: OMPL's default, a fifth of the joint space's extent). LBKPIECE1 grows two trees
# without checking their motions and certifies only those on a path that connects them: out of
# narrow regions (under a shelf) it needs far fewer edge checks than RRTConnect (bench_rrt.py).
PLANNERS = {"LBKPIECE1": 0.75, "RRTConnect": None}


class PathFinder:
    """A path from q0 to q1 for a Config by a bi-directional sampling-based planner on OMPL
    (rai's RRT_PathFinder), simplified and smoothed.

    Args:
        C: the planning model (its attachments are respected).
        q0: start [rad], one value per active joint.
        q1: goal [rad], one value per active joint.
        explicit_collision_pairs: frame names [a1, b1, a2, b2, ...] to check instead of all pairs.
        max_time: planning time limit [s].
        step: travel [m] of any robot point per check that sets the first checks along an edge
            (``coarse`` steps apart; the rest is bisection until the edge is certified).
        margin: required clearance [m]; tolerance: penetration [m] still accepted (the contact of a
            placed object with the table at a waypoint, solved to DESIGN.md's feasibility tolerance).
        seed: OMPL's random seed (set once per process: OMPL seeds its generator only before first use).
        planner: "LBKPIECE1" (lazy bi-directional KPIECE) or "RRTConnect" (rai's algorithm); either
            accepts only certified edges.
        extension: the longest motion [rad] the planner tries in one step; None: the planner's
            default in ``PLANNERS``.
    """

    def __init__(self, C: Config, q0: Sequence[float], q1: Sequence[float], *,
                 explicit_collision_pairs: Sequence[str] | None = None, max_time: float = 1.0,
                 step: float = 0.01, margin: float = 0.0, tolerance: float = 1e-3, seed: int = 0,
                 planner: str = "LBKPIECE1", extension: float | None = None) -> None:
        self.C = C.copy()
        self.names = self.C.get_joint_names()
        self.lo, self.hi = self.C.get_joint_limits()
        self.q0 = self._check_q(q0, "start")
        self.q1 = self._check_q(q1, "goal")
        for name, value, low in (("max_time", max_time, 0.0), ("step", step, 0.0), ("tolerance", tolerance, -1.0)):
            if not (np.isfinite(value) and value > low):
                raise InvalidArgumentError(f"PathFinder {name} {value!r}: expected a finite number > {low:g}")
        if not (np.isfinite(margin) and margin >= 0):
            raise InvalidArgumentError(f"PathFinder margin {margin!r}: expected a finite distance >= 0 [m]")
        if planner not in PLANNERS:
            raise InvalidArgumentError(f"PathFinder planner {planner!r}: expected one of {sorted(PLANNERS)}")
        extension = PLANNERS[planner] if extension is None else extension
        if extension is not None and not (np.isfinite(extension) and extension > 0):
            raise InvalidArgumentError(f"PathFinder extension {extension!r}: expected a finite step > 0 [rad] or None")
        self.planner, self.extension = planner, extension
        self.max_time, self.step, self.seed = float(max_time), float(step), seed
        self.margin = float(margin) - float(tolerance)  # the distance below which a pair collides
        self.model = KinematicModel(self.C, 1024)
        M = self.model
        if explicit_collision_pairs:
            names = list(explicit_collision_pairs)
            if len(names) % 2:
                raise InvalidArgumentError(f"explicit_collision_pairs {names}: expected pairs of frame names")
            shaped = [M.names[i] for i in M.shapes]
            for n in names:
                if n not in M.index or M.index[n] not in M.shapes:
                    raise UnknownNameError("frame with a shape", n, shaped)
            self.pairs = np.array([[M.index[a], M.index[b]] for a, b in zip(names[::2], names[1::2])], dtype=int)
        else:
            self.pairs = M.modes[0].pairs
        shape_reach = joint_reach(M)  # [F, n]
        self.reach = shape_reach.max(axis=0)
        moves = M.modes[0].anc[:, :M.n]
        a, b = self.pairs[:, 0], self.pairs[:, 1]
        self.pair_reach = (np.where(moves[a] & ~moves[b], shape_reach[a], 0.0)
                           + np.where(moves[b] & ~moves[a], shape_reach[b], 0.0))  # [P, n]
        self.checks = 0
        self._certified: set[tuple] = set()  # (coarse, compiled, qa bytes, qb bytes) of edges certified free
        self.plan_time = self.simplify_time = 0.0
        self.raw_path: np.ndarray | None = None
        self._scene = kernels.Scene(  # the compiled checks' model (its values are the active joints': no stable DOFs)
            self.lo.astype(float), self.hi.astype(float), M._kernel_arrays(),
            np.ascontiguousarray(self.pairs[:, 0], dtype=np.int64), np.ascontiguousarray(self.pairs[:, 1], dtype=np.int64),
            M.shape_radius, box_columns(M, self.pairs), M.narrow_phase_arrays())

    def _check_q(self, q: Sequence[float], what: str) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(-1)
        n = len(self.names)
        if q.shape != (n,):
            raise InvalidArgumentError(f"{what} has {q.size} values; the joints {self.names} are {n}")
        for i, v in enumerate(q):
            if not np.isfinite(v):
                raise InvalidArgumentError(f"{what} value of joint {self.names[i]!r} is {v}")
            if v < self.lo[i] - 1e-9 or v > self.hi[i] + 1e-9:
                raise InvalidArgumentError(f"{what} value {v:.4f} of joint {self.names[i]!r} is outside its limits "
                                           f"[{self.lo[i]:.4f}, {self.hi[i]:.4f}]")
        return q

    # --- validity ------------------------------------------------------------------------
    def collisions(self, Q: np.ndarray) -> list[list[tuple[str, str, float]]]:
        """Per configuration, the colliding pairs (names and penetration [m])."""
        Q = np.atleast_2d(Q)
        L = self._clearances(Q, exact=True)
        r, p = np.nonzero(L < self.margin)
        out = [[] for _ in range(len(Q))]
        for ri, pi in zip(r, p):
            a, b = self.pairs[pi]
            out[ri].append((self.model.names[a], self.model.names[b], float(-L[ri, pi])))
        return out

    def _clearances(self, Q: np.ndarray, exact: bool = False) -> np.ndarray:
        """Lower bounds [B, P] of every pair's distance: bounding-volume gaps, exact (closed forms,
        coal) where a gap is below the collision margin; unless ``exact``, a colliding pair may
        get any value below the margin instead of its depth (``kernels.clearances``)."""
        if backend.compiled() and not exact:
            _, L, opened = kernels.clearances(np.ascontiguousarray(Q, dtype=float), self.margin, self._scene)
            return self._with_coal(Q, L, opened)  # the pairs it left to coal
        ks = self.model.forward(Q, poses_only=True)
        L = lower_bound_gaps(ks, np.arange(len(Q)), self.pairs)
        return self._with_coal(Q, L, L < self.margin, ks)

    def _with_coal(self, Q: np.ndarray, L: np.ndarray, mask: np.ndarray, ks=None) -> np.ndarray:
        """L with the pairs in ``mask`` [B, P] answered by their exact distances (coal); ks: Q's
        poses where the caller has them."""
        r, p = np.nonzero(mask)
        if len(r):
            ks = ks if ks is not None else self.model.forward(Q, poses_only=True)
            L[r, p], _ = pair_distances(ks, r, self.pairs[p, 0], self.pairs[p, 1], with_jacobian=False)
        return L

    def _check(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(validity [B], clearances [B, P]) of configurations Q [B, n]."""
        self.checks += len(Q)
        if not backend.compiled():
            L = self._clearances(Q)
        else:
            ok, L, opened = kernels.clearances(np.ascontiguousarray(Q, dtype=float), self.margin, self._scene)
            if not opened.any():  # the kernel's verdict stands (limits included)
                return ok, L
            L = self._with_coal(Q, L, opened)
        ok = np.all((Q >= self.lo) & (Q <= self.hi), axis=1) & np.all(L >= self.margin, axis=1)
        return ok, L

    def valid(self, Q: np.ndarray) -> np.ndarray:
        """Validity [B] of configurations Q [B, n]: inside the limits and collision-free."""
        return self._check(np.atleast_2d(np.asarray(Q, dtype=float)))[0]

    def n_checks(self, qa: np.ndarray, qb: np.ndarray) -> int:
        """Checks along the edge qa-qb so that no robot point travels more than ``step`` between two."""
        return max(1, int(np.ceil(self.reach @ np.abs(qb - qa) / self.step)))

    def edge_valid(self, qa: np.ndarray, qb: np.ndarray, coarse: int = 32) -> bool:
        """Whether the straight joint-space motion qa -> qb is free in continuum (qa is assumed
        valid); ``edges_valid`` for one edge (OMPL asks about one at a time: the short way)."""
        qa, qb = np.ascontiguousarray(qa, dtype=float).reshape(-1), np.ascontiguousarray(qb, dtype=float).reshape(-1)
        compiled = backend.compiled()
        key = (coarse, compiled, qa.tobytes(), qb.tobytes())
        if key in self._certified:
            return True
        if self._certify(qa[None], qb[None], coarse, compiled):
            self._certified.add(key)
            return True
        return False

    def path_valid(self, path: np.ndarray) -> bool:
        """Whether every edge of a piecewise-linear path is free in continuum (its first waypoint is
        assumed valid); all edges are certified together, one batch of checks per round."""
        path = np.asarray(path, dtype=float)
        return len(path) < 2 or self.edges_valid(path[:-1], path[1:])

    def edges_valid(self, QA: np.ndarray, QB: np.ndarray, coarse: int = 32) -> bool:
        """Whether every straight motion QA[i] -> QB[i] is free in continuum (each QA[i] assumed
        valid; see ``_certify``). Certified edges are remembered (the same edge, the same verdict):
        the final check of a smoothed path re-certifies only the edges OMPL's simplifier did not ask about."""
        QA, QB = np.atleast_2d(np.asarray(QA, dtype=float)), np.atleast_2d(np.asarray(QB, dtype=float))
        keys = [(coarse, backend.compiled(), a.tobytes(), b.tobytes()) for a, b in zip(QA, QB)]
        todo = [i for i, k in enumerate(keys) if k not in self._certified]
        if not todo:
            return True
        if self._certify(np.ascontiguousarray(QA[todo]), np.ascontiguousarray(QB[todo]), coarse):
            self._certified.update(keys)
            return True
        return False

    def _certify(self, QA: np.ndarray, QB: np.ndarray, coarse: int, compiled: bool | None = None) -> bool:
        """Whether every straight motion QA[i] -> QB[i] is free in continuum (each QA[i] assumed valid).

        Starts from checks about ``coarse`` x ``step`` of travel apart along each edge (its start's
        clearances included). An interval is certified when, for every pair, the mean clearance of
        its ends exceeds half the pair's relative travel bound over it plus the collision threshold:
        then no configuration inside it comes closer than ``margin - tolerance``. Other intervals
        are bisected (the midpoints of all edges checked in one batch per round) until certified or
        found in collision; below ``CERTIFY_TRAVEL`` of travel (where the ends themselves sit at the
        threshold) an interval is accepted, which bounds any penetration by ``tolerance`` plus half of it.
        Compiled: one call (``kernels.certify_edges``), the same certificate and verdict with fewer
        configurations (an edge's first checks end at the first collision; a midpoint queries only
        the pairs its interval has not certified, by their distances); this numpy loop where a check
        needs coal. ``compiled``: the backend, where the caller knows it."""
        if backend.compiled() if compiled is None else compiled:
            verdict, checks = kernels.certify_edges(QA, QB,
                                                    self.reach, self.pair_reach, self.step, coarse, CERTIFY_TRAVEL,
                                                    self.margin, self._scene)
            if verdict >= 0:
                self.checks += checks
                return bool(verdict)
        D = QB - QA
        k = np.maximum(1, np.ceil(np.abs(D) @ self.reach / self.step)).astype(int)
        m = np.maximum(1, np.ceil(k / coarse)).astype(int)
        e = np.repeat(np.arange(len(QA)), m + 1)  # edge of each first check
        t = np.concatenate([np.linspace(0.0, 1.0, mi + 1) for mi in m])
        ok, L = self._check(QA[e] + t[:, None] * D[e])
        if not ok[t > 0].all():
            return False
        rel = np.abs(D) @ self.pair_reach.T  # [E, P] relative travel of each pair over each whole edge
        floor = CERTIFY_TRAVEL / np.maximum(rel.max(axis=1, initial=0.0), 1e-12)  # [E] smallest interval bisected
        i = np.nonzero(e[1:] == e[:-1])[0]  # intervals between consecutive checks of one edge
        ie, lo_t, hi_t, lo_L, hi_L = e[i], t[i], t[i + 1], L[i], L[i + 1]
        while len(ie):
            w = hi_t - lo_t
            free = np.all(0.5 * (lo_L + hi_L) - 0.5 * w[:, None] * rel[ie] >= self.margin, axis=1)
            keep = ~free & (w > floor[ie])
            if not keep.any():
                return True
            ie, lo_t, hi_t, lo_L, hi_L = ie[keep], lo_t[keep], hi_t[keep], lo_L[keep], hi_L[keep]
            mid = 0.5 * (lo_t + hi_t)
            ok, Lm = self._check(QA[ie] + mid[:, None] * D[ie])
            if not ok.all():
                return False
            ie = np.concatenate([ie, ie])
            lo_t, hi_t = np.concatenate([lo_t, mid]), np.concatenate([mid, hi_t])
            lo_L, hi_L = np.concatenate([lo_L, Lm]), np.concatenate([Lm, hi_L])
        return True

    # --- planning --------------------------------------------------------------------------
    def solve(self) -> np.ndarray:
        """A collision-free path [waypoints x DOFs] from q0 to q1, simplified and smoothed.

        Raises:
            PlanningFailed: start or goal in collision (naming the pair), or no path in max_time.
        """
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou

        query = {"q0": self.q0.tolist(), "q1": self.q1.tolist(), "max_time": self.max_time}
        for what, q in (("start", self.q0), ("goal", self.q1)):
            hits = [] if self.valid(q[None])[0] else self.collisions(q[None])[0]  # names and depths: only on failure
            if hits:
                a, b, depth = max(hits, key=lambda h: h[2])
                raise PlanningFailed(f"{what} configuration in collision: {a!r} and {b!r} at distance {-depth * 1e3:.1f} mm",
                                     query)
        t0 = time.perf_counter()
        if self.edge_valid(self.q0, self.q1):  # the straight line is free: no search needed
            self.raw_path = np.stack([self.q0, self.q1])
            self.plan_time = time.perf_counter() - t0
            return self.raw_path.copy()
        ou.setLogLevel(ou.LogLevel.LOG_WARN)
        _seed_ompl(self.seed)
        n = len(self.names)
        space = ob.RealVectorStateSpace(n)
        bounds = ob.RealVectorBounds(n)
        for i in range(n):
            bounds.setLow(i, float(self.lo[i]))
            bounds.setHigh(i, float(self.hi[i]))
        space.setBounds(bounds)
        ss = og.SimpleSetup(space)
        si = ss.getSpaceInformation()
        finder = self

        def state_valid(s) -> bool:
            return bool(finder.valid(np.array([s[i] for i in range(n)])[None])[0])

        class BatchMotionValidator(ob.MotionValidator):
            def checkMotion(self, s1, s2, *args) -> bool:
                return finder.edge_valid(np.array([s1[i] for i in range(n)]), np.array([s2[i] for i in range(n)]))

        ss.setStateValidityChecker(state_valid)
        mv = BatchMotionValidator(si)
        si.setMotionValidator(mv)
        start, goal = si.allocState(), si.allocState()
        for i in range(n):
            start[i], goal[i] = float(self.q0[i]), float(self.q1[i])
        ss.setStartAndGoalStates(start, goal)
        planner = getattr(og, self.planner)(si)
        if self.extension is not None:
            planner.setRange(self.extension)
        ss.setPlanner(planner)
        solved = ss.solve(self.max_time)
        self.plan_time = time.perf_counter() - t0
        if not solved or not ss.haveExactSolutionPath():
            raise PlanningFailed(f"{self.planner} found no path in {self.max_time} s", query)
        path = ss.getSolutionPath()
        self.raw_path = np.array([[path.getState(k)[i] for i in range(n)] for k in range(path.getStateCount())])
        t1 = time.perf_counter()
        ps = ss.getPathSimplifier()  # OMPL's vertex reduction and rope shortcutting
        ps.reduceVertices(path, 10, 3)
        ps.ropeShortcutPath(path)
        simplified = np.array([[path.getState(k)[i] for i in range(n)] for k in range(path.getStateCount())])
        smoothed = self.shortcut(simplified)
        if not self.path_valid(smoothed):  # never hand out an unchecked path
            smoothed = simplified if self.path_valid(simplified) else self.raw_path
        self.simplify_time = time.perf_counter() - t1
        return smoothed

    def shortcut(self, path: np.ndarray, rounds: int = 12) -> np.ndarray:
        """Our smoothing: deterministic pairwise shortcuts, each edge validated in one batch."""
        path = path.copy()
        rng = np.random.default_rng(self.seed)
        for _ in range(rounds):
            if len(path) <= 2:
                break
            i, j = sorted(rng.choice(len(path), 2, replace=False))
            if j - i < 2:
                continue
            if self.edge_valid(path[i], path[j]):
                path = np.concatenate([path[:i + 1], path[j:]])
        return path


def joint_reach(M: KinematicModel) -> np.ndarray:
    """Per frame and active DOF, a configuration-independent bound [m per rad, or m per m] on how
    far any point of the frame's collision shape travels per unit of that DOF [F, n]: for a hinge,
    the distance from its axis of the first offset below it (fixed in the joint's frame), plus the
    lengths of the offsets from there to the shape's centre, plus the shape's radius (triangle
    inequality); 0 for DOFs that do not move the frame. Models with other joint
    types get the global bound REACH for every DOF that moves the frame.
    A pair's distance then changes by at most the weights of the DOFs that move exactly one of its
    shapes (DOFs moving both move them rigidly together) times |dq|."""
    mode = M.modes[0]
    hinge = {JT.hingeX, JT.hingeY, JT.hingeZ}
    if any(jt not in hinge for _, jt, _ in M.joint_frames):  # slides lengthen the chains below them,
        return np.where(mode.anc[:, :M.n], REACH, 0.0)  # multi-DOF joints have no axis: the global bound
    reach = np.zeros((M.F, M.n))
    for f in M.shapes:
        link, first, rest = mode.frame_link[f], mode.frame_fix_p[f], M.shape_radius[f]
        while link != len(M.joint_frames):  # up the joints above the shape
            c = int(M.joint_frames[link][2][0])
            if c < M.n:  # the first offset below the joint is fixed in its frame: only its part off the axis counts
                axis = M._dof_axis[c]
                reach[f, c] = np.linalg.norm(first - (first @ axis) * axis) + rest
            rest += np.linalg.norm(first)
            first = mode.joint_pre_p[link]
            link = mode.joint_link[link]
    return reach


_SEEDED = False


def _seed_ompl(seed: int) -> None:
    """OMPL takes a seed only before its generator is first used: the first PathFinder's seed
    holds for the whole process, so the same queries in the same order give the same paths."""
    global _SEEDED
    if not _SEEDED:
        from ompl import util as ou

        ou.RNG.setSeed(int(seed) + 1)
        _SEEDED = True


def path_length(path: np.ndarray) -> float:
    """Joint-space length [rad] of a piecewise-linear path."""
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
