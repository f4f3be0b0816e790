"""KOMO: k-order motion optimization over time slices (rai's KOMO semantics, DESIGN.md).

Timing: K phases of S slices each (``set_timing``), slices t = 0..K*S-1, the Config's state as the
fixed prefix. Objectives select slices by times in phase units ([] all; [t] slice round(t*S)-1;
[t0, t1] the slices in between) and have order k: finite differences over k+1 consecutive slices,
divided by tau^k (tau = duration / S). Decision variables: each slice's active joint DOFs, plus
the DOFs of stable frames (``add_frame_dof``), shared by all slices.
"""

from __future__ import annotations

import operator
import os
import sys
from dataclasses import dataclass, field
from enum import Enum
from typing import Sequence

import numpy as np
import scipy.sparse

from planners import backend
from planners.errors import InvalidArgumentError, NoDecisionVariablesError, UnknownNameError
from planners.geom.narrowphase import PairQueries
from planners.geom.rotations import mat_to_quat, quat_to_mat
from planners.geom.shapes import ST
from planners.kin.collision import answer_open_pairs
from planners.kin.config import Config
from planners.kin.joints import JOINT_DOFS, JT, joint_transform
from planners.kin.model import KinematicModel, KinState
from planners.komo import compiled_solver, kernels
from planners.komo.features import FEATURES, FS, Ctx
from planners.optim.kernels import triplets_to_csr
from planners.optim.nlp import EQ, FEASIBILITY_TOLERANCE, INEQ, SOS, SolverOptions, SolverReturn, solve, solve_starts

DENSE_MAX_VARS = 160  # above this many variables the Jacobian is assembled sparse
_NO_COLS = np.zeros(0, dtype=np.int64)  # read-only default: an objective without joint columns
_NO_COLS.flags.writeable = False


class OT(Enum):
    """Objective types: eq (= 0), ineq (<= 0), sos (squared cost)."""

    eq = EQ
    ineq = INEQ
    sos = SOS

    __hash__ = object.__hash__  # members are singletons; Enum's name hash is slow in hot lookups


@dataclass(frozen=True)
class Objective:
    """One objective as added (immutable, its arrays read-only: the compiled problem is cached
    on the identity of the objectives)."""

    feature: FS
    frames: tuple[str, ...]
    type: OT
    scale: np.ndarray  # [] scalar, [d] vector or [rows, d] matrix
    target: np.ndarray | None
    order: int
    times: tuple[float, ...]
    slices: np.ndarray
    name: str
    dim: int = 0  # feature dimension
    rows: int = 0  # rows after scaling
    data: dict = field(default_factory=dict)
    source: tuple = ()  # (ManipulationModelling method or None, file, line) of the call that added it

    def __post_init__(self) -> None:
        """What the program reads of it, gathered once: its part of the layout key (besides its
        frames' indices) and its values (scale row by row or its diagonal, joint limits or None)."""
        c, sc = self.data.get("cols"), self.scale
        object.__setattr__(self, "layout_part", (
            self.feature, FEATURES[self.feature].kernel, self.type, self.order, self.dim, self.rows,
            self.slices.tobytes(), sc.shape, self.target is None, None if c is None else c.tobytes()))
        row = sc.ravel() if sc.ndim == 2 or sc.size == self.dim else np.full(self.dim, sc[0])
        limits = None if c is None else tuple(self.data.get(k, np.zeros(len(c))) for k in ("lo", "hi"))
        object.__setattr__(self, "value_parts", (row, limits))


_KOMO_FILE = os.path.normcase(__file__)
_MANIPULATION_FILE = os.path.join(os.path.dirname(_KOMO_FILE), "manipulation.py")
_UNITS = {FS.qItself: "rad", FS.jointLimits: "rad", FS.distance: "m", FS.negDistance: "m",
          FS.accumulatedCollisions: "m", FS.position: "m", FS.positionDiff: "m", FS.positionRel: "m"}


def _call_site() -> tuple:
    """(the outermost ManipulationModelling method in the call, or None; the caller's file and
    line): where an objective came from, for the infeasibility report."""
    f, method = sys._getframe(2), None
    while f is not None and os.path.normcase(f.f_code.co_filename) == _KOMO_FILE:
        f = f.f_back
    while f is not None and os.path.normcase(f.f_code.co_filename) == _MANIPULATION_FILE:
        method, f = f.f_code.co_name, f.f_back
    return (method, f.f_code.co_filename, f.f_lineno) if f is not None else (method, "?", 0)


def objective_unit(obj: Objective) -> str:
    """The unit of an objective's unscaled feature values: m, rad (joints), 1 (unit vectors,
    scalar products, quaternions), per s or s^2 at order 1 or 2."""
    unit = _UNITS.get(obj.feature, "1")
    return unit + {0: "", 1: "/s", 2: "/s^2"}[obj.order]


def _worst(phi: np.ndarray, type: OT) -> float:
    """The worst value: the largest |phi| (eq, sos) or phi (ineq)."""
    return float(phi.max() if type == OT.ineq else np.abs(phi).max()) if phi.size else 0.0


def _row_scales(obj: Objective) -> np.ndarray | None:
    """Each scaled row's factor (its magnitude) where every row scales one feature entry (a number,
    a vector, or a matrix with one nonzero per row: an xy selection), else None: then the
    feature's own values are not recoverable row by row."""
    s = obj.scale
    if s.ndim == 1:
        d = np.broadcast_to(s, (obj.rows,)) if s.size == 1 else s
    else:
        if np.any(np.count_nonzero(s, axis=1) != 1):
            return None
        d = s[np.arange(len(s)), np.argmax(s != 0, axis=1)]
    return None if np.any(d == 0) else np.abs(np.asarray(d, dtype=float))


def describe_source(source: tuple) -> str:
    """'grasp_box() at tutorial.py:120' (the call that added an objective)."""
    if not source:
        return ""
    method, path, line = source
    where = f"{os.path.basename(path)}:{line}"
    return f"{method}() at {where}" if method else where


@dataclass
class FramePose:
    """A frame's world pose at some slice (what ``KOMO.get_frame`` returns)."""

    name: str
    position: np.ndarray
    rotation: np.ndarray

    def get_position(self) -> np.ndarray:
        return self.position.copy()

    def get_rotation_matrix(self) -> np.ndarray:
        return self.rotation.copy()

    def get_quaternion(self) -> np.ndarray:
        return mat_to_quat(self.rotation)


def _coeffs(order: int) -> list[float]:
    return {0: [1.0], 1: [1.0, -1.0], 2: [1.0, -2.0, 1.0]}[order]


class KOMO:
    """The optimizer. Typical use: ``set_config``, ``set_timing``, objectives, ``solve``."""

    def __init__(self) -> None:
        self.C = Config()
        self.K, self.S, self.duration, self.k_order = 1.0, 1, 1.0, 1
        self.T = 1  # slices: round(K * S), set with them (read many times a solve)
        self.objectives: list[Objective] = []
        self.stable: list[str] = []
        self.switches: list[tuple[int, str, str]] = []
        self._model: KinematicModel | None = None
        self._x: np.ndarray | None = None
        self.ret: SolverReturn | None = None
        self.fixed_end: np.ndarray | None = None  # a configuration the last slice is held at

    # --- setup -------------------------------------------------------------------------
    def set_config(self, C: Config, enable_collisions: bool = True) -> "KOMO":
        """Take a copy of ``C``: its state is the prefix, its active joints the slice DOFs."""
        self.C = C.copy()
        self.enable_collisions = enable_collisions
        self._invalidate(keep_path=False)
        return self

    def set_timing(self, phases: float, slices_per_phase: int, duration_per_phase: float, k_order: int) -> "KOMO":
        if not (np.isfinite(phases) and phases > 0):
            raise InvalidArgumentError(f"phases {phases}: expected a positive number")
        if int(slices_per_phase) != slices_per_phase or slices_per_phase < 1:
            raise InvalidArgumentError(f"slices_per_phase {slices_per_phase}: expected a positive integer")
        if not (np.isfinite(duration_per_phase) and duration_per_phase > 0):
            raise InvalidArgumentError(f"duration_per_phase {duration_per_phase}: expected a positive duration [s]")
        if k_order not in (0, 1, 2):
            raise InvalidArgumentError(f"k_order {k_order}: expected 0, 1 or 2")
        self.K, self.S, self.duration, self.k_order = float(phases), int(slices_per_phase), float(duration_per_phase), k_order
        self.T = int(round(self.K * self.S))
        self._invalidate(keep_path=False)
        return self

    @property
    def tau(self) -> float:
        return self.duration / self.S

    def _invalidate(self, keep_path: bool = True) -> None:
        """Recompile before the next use; the current path (initialization) is kept where its layout allows."""
        self._model = None
        if not keep_path:
            self._x = None

    def time_to_slices(self, times: Sequence[float] | None) -> np.ndarray:
        """Slices an objective's times select (DESIGN.md's semantics)."""
        T = self.T
        if times is None or len(times) == 0:
            return np.arange(T)
        times = [float(t) for t in times]
        if len(times) > 2 or not all(np.isfinite(times)):
            raise InvalidArgumentError(f"times {times}: expected [], [t] or [t0, t1] in phase units")

        def slice_of(t: float) -> int:
            if t < -1e-9 or t > self.K + 1e-9:
                raise InvalidArgumentError(f"time {t} outside the problem's phases [0, {self.K:g}]")
            return int(np.floor(t * self.S + 0.5)) - 1

        if len(times) == 1:
            return np.array([max(slice_of(times[0]), 0)])
        a = max(slice_of(times[0]), 0)
        b = T - 1 if times[1] < 0 else slice_of(times[1])
        if b < a:
            raise InvalidArgumentError(f"times {times} select no slice")
        return np.arange(a, b + 1)

    def add_objective(self, times: Sequence[float] | None, feature: FS, frames: Sequence[str], type: OT,
                      scale: Sequence[float] | float | np.ndarray = (1.0,), target: Sequence[float] | None = None,
                      order: int = 0) -> Objective:
        """Add ``scale @ (phi(frames) - target)`` over the selected slices as eq, ineq or sos."""
        if not isinstance(feature, FS):
            raise UnknownNameError("feature", feature, [f.name for f in FS])
        if not isinstance(type, OT):
            raise UnknownNameError("objective type", type, [t.name for t in OT])
        spec = FEATURES[feature]
        frames = tuple(frames or ())
        if len(frames) not in spec.n_frames:
            raise InvalidArgumentError(f"{feature.name} takes {' or '.join(map(str, spec.n_frames))} frames, "
                                       f"got {list(frames)}")
        for f in frames:
            self.C._frame_data(f)
        if spec.needs_shapes:
            for f in frames:
                if self.C._frame_data(f).shape in (None, ST.mesh):
                    shaped = [d.name for d in self.C.frames() if d.shape not in (None, ST.mesh)]
                    raise UnknownNameError(f"shape frame for {feature.name}", f, shaped)
        if order not in (0, 1, 2):
            raise InvalidArgumentError(f"order {order}: expected 0, 1 or 2")
        data = self._feature_data(feature, frames)
        dim = spec.dim if spec.dim is not None else data["dim"]
        scale = np.array(scale, dtype=float)  # copies: the objective's arrays become read-only
        if scale.ndim == 0:
            scale = scale.reshape(1)
        if not np.all(np.isfinite(scale)):
            raise InvalidArgumentError(f"scale of {feature.name} {frames} is not finite: {scale.tolist()}")
        if scale.ndim == 1 and scale.size not in (1, dim):
            raise InvalidArgumentError(f"scale {scale.tolist()} does not match {feature.name}'s dimension {dim}")
        if scale.ndim == 2 and scale.shape[1] != dim:
            raise InvalidArgumentError(f"scale matrix {scale.shape} does not match {feature.name}'s dimension {dim}")
        if scale.ndim > 2:
            raise InvalidArgumentError(f"scale with shape {scale.shape}: expected a scalar, vector or matrix")
        tgt = None
        if target is not None and np.size(target) > 0:
            tgt = np.array(target, dtype=float).reshape(-1)
            if tgt.size != dim:
                raise InvalidArgumentError(f"target {tgt.tolist()} has {tgt.size} entries; {feature.name} has {dim}")
            if not np.all(np.isfinite(tgt)):
                raise InvalidArgumentError(f"target of {feature.name} {frames} is not finite: {tgt.tolist()}")
        slices = self.time_to_slices(times)
        rows = scale.shape[0] if scale.ndim == 2 else dim
        name = f"{feature.name}{list(frames)}@{list(times or [])}" + (f"/order{order}" if order else "")
        for a in (scale, tgt, slices, *data.values()):
            if isinstance(a, np.ndarray):
                a.flags.writeable = False
        obj = Objective(feature, frames, type, scale, tgt, order, tuple(times or ()), slices, name, dim, rows, data,
                        _call_site())
        self.objectives.append(obj)
        return obj

    def _feature_data(self, feature: FS, frames: tuple[str, ...]) -> dict:
        if feature in (FS.qItself, FS.jointLimits):
            joint_frames = self.C.active_joint_frames()
            cols, c = {}, 0
            for d in joint_frames:
                cols[d.name] = list(range(c, c + len(d.q)))
                c += len(d.q)
            if frames:
                sel = []
                for f in frames:
                    name = self.C._joint_aliases.get(f, f)
                    if name not in cols:
                        raise UnknownNameError("active joint", f, list(cols))
                    sel += cols[name]
            else:
                sel = list(range(c))
            if feature == FS.jointLimits:
                lo, hi = self.C.get_joint_limits()
                sel = [i for i in sel if np.isfinite(lo[i]) and np.isfinite(hi[i])]
                return {"cols": np.array(sel, dtype=int), "lo": lo[sel], "hi": hi[sel], "dim": 2 * len(sel)}
            return {"cols": np.array(sel, dtype=int), "dim": len(sel)}
        return {}

    def add_control_objective(self, times: Sequence[float] | None, order: int, scale: float = 1.0,
                              target: Sequence[float] | None = None) -> Objective | None:
        """Squared cost on joint positions (order 0, homing to the prefix), velocities (1) or accelerations (2).

        The residual is scaled by sqrt(tau), so that the summed cost approximates a time integral
        and does not grow with the number of slices."""
        if scale == 0:
            return None
        if order == 0 and target is None:
            target = self.C.get_joint_state()
        return self.add_objective(times, FS.qItself, [], OT.sos, [scale * np.sqrt(self.tau)], target, order)

    def add_quaternion_norms(self) -> None:
        """No-op: free and ball joints are parameterized by rotation vectors, which need no norm constraint."""

    def add_frame_dof(self, name: str, parent: str | None, joint_type: JT, stable: bool = True,
                      init_name: str | None = None, init_frame: FramePose | None = None):
        """A new frame with a joint whose DOFs are decision variables; ``stable``: one value shared
        by all slices. Initialized at the world pose of frame ``init_name`` or ``init_frame``."""
        f = self.C.add_frame(name, parent or None)
        if init_name is not None or init_frame is not None:
            if init_name is not None:
                R, p = self.C.eval_frame(init_name)
            else:
                R, p = init_frame.rotation, init_frame.position
            Rp, pp = self.C._world_of(parent or None)
            f._d.pos, f._d.quat = Rp.T @ (p - pp), mat_to_quat(Rp.T @ R)
        f._d.joint = joint_type
        f._d.q = np.zeros(len(JOINT_DOFS[joint_type]))
        f._d.active = not stable
        if stable and JOINT_DOFS[joint_type]:
            self.stable.append(name)
        self._invalidate()
        return f

    def add_rigid_switch(self, time: float, frames: Sequence[str]) -> None:
        """From ``time`` on, ``frames[1]`` is attached to ``frames[0]`` with zero relative transform;
        at ``time`` it does not move (its pose equals the previous slice's: the grasp happens in place)."""
        if len(frames) != 2:
            raise InvalidArgumentError(f"a rigid switch takes [parent, child], got {list(frames)}")
        for f in frames:
            self.C._frame_data(f)
        self.switches.append((int(self.time_to_slices([time])[0]), frames[0], frames[1]))
        self._invalidate()
        # no jump at the switch: the child's world pose at the switch slice equals the slice before
        for feature in (FS.position, FS.vectorX, FS.vectorZ):
            self.add_objective([time], feature, [frames[1]], OT.eq, [1e1], None, 1)

    # --- decision variables --------------------------------------------------------------
    def _compile(self) -> KinematicModel:
        if self._model is None:
            M = self._model = KinematicModel(self.C, self.T, self.stable, self.switches)
            nq = self.T * M.n
            if self._x is not None and len(self._x) >= nq:  # keep the path, take new stable DOFs' values
                self._x = np.concatenate([self._x[:nq], self._x[nq:nq + M.m], M.z0[len(self._x) - nq:]])
            if self._x is None or len(self._x) != nq + M.m:
                x = _per_slice(M.q0, self.T)
                self._x = np.concatenate([x, M.z0]) if M.m else x
        return self._model

    @property
    def n_vars(self) -> int:
        M = self._compile()
        return self.T * M.n + M.m

    def init_with_constant(self, q: Sequence[float]) -> None:
        M = self._compile()
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (M.n,):
            raise InvalidArgumentError(f"init configuration has {q.size} values; the problem has {M.n} DOFs")
        self._x[:self.T * M.n] = np.tile(q, self.T)

    def init_with_path(self, path: np.ndarray) -> None:
        M = self._compile()
        path = np.asarray(path, dtype=float)
        if path.shape != (self.T, M.n):
            raise InvalidArgumentError(f"path has shape {path.shape}; expected ({self.T}, {M.n})")
        self._x[:self.T * M.n] = path.ravel()

    def init_with_waypoints(self, waypoints: Sequence[Sequence[float]], waypoint_slices: int = 1,
                            interpolate: bool = True, q_home_interpolate: float = 0.0) -> None:
        """Waypoint i at phase i+1's last slice; slices between are interpolated (or held)."""
        M = self._compile()
        q_prev = M.q0.copy()
        path = self.get_path()
        t_prev = -1
        for i, w in enumerate(waypoints):
            w = np.asarray(w, dtype=float).reshape(-1)
            if w.shape != (M.n,):
                raise InvalidArgumentError(f"waypoint {i} has {w.size} values; the problem has {M.n} DOFs")
            t = min(int(round((i + 1) * waypoint_slices * self.S / waypoint_slices)) - 1, self.T - 1)
            for s in range(t_prev + 1, t + 1):
                a = (s - t_prev) / (t - t_prev) if interpolate else 1.0
                q = (1 - a) * q_prev + a * w
                if q_home_interpolate > 0:
                    q = q + q_home_interpolate * np.sin(np.pi * a) * (M.q0 - q)
                path[s] = q
            q_prev, t_prev = w, t
        path[t_prev + 1:] = q_prev
        self._x[:self.T * M.n] = path.ravel()

    def get_path(self, joints: Sequence[str] | None = None) -> np.ndarray:
        """The path [slices x DOFs] (the solution after ``solve``), optionally only some joints."""
        M = self._compile()
        path = self._x[:self.T * M.n].reshape(self.T, M.n).copy()
        if joints is None:
            return path
        names = M.active_names
        cols = []
        for j in joints:
            j = self.C._joint_aliases.get(j, j)
            if j not in names:
                raise UnknownNameError("active joint", j, names)
            cols.append(names.index(j))
        return path[:, cols]

    def _state(self, x: np.ndarray):
        M = self._compile()
        n, T = M.n, self.T
        vals = np.empty((T + 1, M.D))  # the prefix, then the slices; stable DOFs in every row
        vals[0, :n] = M.q0
        vals[1:, :n] = x[:T * n].reshape(T, n)
        vals[:, n:] = x[T * n:]
        return M.forward_values(vals)

    def get_frame(self, name: str, time: float) -> FramePose:
        """World pose of a frame at a time (0: the prefix) under the current solution or initialization."""
        M = self._compile()
        if name not in M.index:
            raise UnknownNameError("frame", name, M.names)
        s = 0 if time <= 0 else int(self.time_to_slices([time])[0]) + 1
        ks = self._state(self._x)
        i = M.index[name]
        return FramePose(name, ks.p[s, i].copy(), ks.R[s, i].copy())

    # --- evaluation --------------------------------------------------------------------
    def _evaluate_objectives(self, x: np.ndarray, ks=None, only: Sequence[int] | None = None):
        """Per objective (or per objective in ``only``): (values [N, rows], [(slice indices, J [N, rows, D])])."""
        ks = self._state(x) if ks is None else ks
        out = []
        memo: dict = {}  # the same feature on the same frames and slices is evaluated once
        plan = self._objective_plan()
        for obj, fn, fr, terms, sc in (plan if only is None else [plan[i] for i in only]):
            if not terms:
                out.append((np.zeros((0, obj.rows)), []))
                continue
            phi = 0.0
            blocks = []
            for j, c, sj, key in terms:
                if key not in memo:
                    memo[key] = fn(Ctx(ks, sj, fr, obj.data))
                val, bl = memo[key]
                if obj.target is not None and j == 0 and obj.order == 0:
                    val = val - obj.target
                phi = phi + c * val
                for off, J in bl:
                    blocks.append((sj + off, c * J if c != 1.0 else J))
            if obj.order:
                phi = phi / self.tau**obj.order
                blocks = [(sl, J / self.tau**obj.order) for sl, J in blocks]
                if obj.target is not None:
                    phi = phi - obj.target
            if sc.ndim == 2:
                phi = phi @ sc.T
                blocks = [(sl, sc @ J) for sl, J in blocks]
            else:
                phi = phi * sc
                blocks = [(sl, J * sc[None, :, None]) for sl, J in blocks]
            out.append((phi, blocks))
        return out

    def _frame_indices(self, M: KinematicModel) -> list[tuple[int, ...]]:
        """The model's indices of each objective's frames (qItself names joints: zeros), read in
        C-level maps (no call per objective)."""
        index, aliases = M.index.__getitem__, self.C._joint_aliases.get
        return [(0,) * len(o.frames) if o.feature is FS.qItself else tuple(map(index, map(aliases, o.frames, o.frames)))
                for o in self.objectives]

    def _objectives_key(self) -> tuple:
        """What the cached problem depends on besides the model: the objectives themselves (held,
        so their identities stay unique) and whether the end is fixed."""
        return tuple(self.objectives), self.fixed_end is None

    @staticmethod
    def _same_key(a: tuple, b: tuple) -> bool:
        return a[1] == b[1] and len(a[0]) == len(b[0]) and all(x is y for x, y in zip(a[0], b[0]))

    def _objective_plan(self) -> list:
        """Per objective, what its evaluation needs that does not depend on x (feature function,
        frame indices, the shifted slices of each finite-difference term and their memo keys,
        the scale); cached on the compiled model until objectives or the fixed end change."""
        M = self._compile()
        key = self._objectives_key()
        cached = M.__dict__.get("_objective_plan")
        if cached is not None and self._same_key(cached[0], key):
            return cached[1]
        plan = []
        for obj, fr in zip(self.objectives, self._frame_indices(M)):
            s = self._eval_slices(obj) + 1
            terms = []
            if len(s):
                for j, c in enumerate(_coeffs(obj.order)):
                    sj = np.maximum(s - j, 0)
                    terms.append((j, c, sj, (obj.feature, fr, sj.tobytes(), id(obj.data) if obj.data else 0)))
            plan.append((obj, FEATURES[obj.feature].fn, fr, terms, obj.scale))
        M._objective_plan = (key, plan)
        return plan

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Variable bounds: the active joints' limits in every slice; stable DOFs are unbounded."""
        M = self._compile()
        lim = M.joint_limits
        lo, hi = _per_slice(lim[:, 0], self.T), _per_slice(lim[:, 1], self.T)
        if self.fixed_end is not None:
            lo[-M.n:] = hi[-M.n:] = self.fixed_end
        if M.m:
            lo, hi = np.concatenate([lo, np.full(M.m, -np.inf)]), np.concatenate([hi, np.full(M.m, np.inf)])
        return lo, hi

    def _solver_bounds(self, M: KinematicModel) -> tuple[np.ndarray, np.ndarray]:
        """``bounds()`` as the solver takes them (not to be written): without a fixed end, those of
        the last model of this structure while its joint limits are the same array (as the models of
        one scene's Configs share them)."""
        if self.fixed_end is not None:
            return self.bounds()
        last = M._bounds_memo[0]
        if last is not None and last[0] is M.joint_limits:
            return last[1]
        bounds = self.bounds()
        M._bounds_memo[0] = (M.joint_limits, bounds)
        return bounds

    def fix_end(self, q: Sequence[float]) -> None:
        """Hold the last slice at q: a boundary condition like the prefix. Order-0 objectives are
        not evaluated there (it is constant); finite differences reaching into it are."""
        M = self._compile()
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (M.n,):
            raise InvalidArgumentError(f"end configuration has {q.size} values; the problem has {M.n} DOFs")
        self.fixed_end = q.copy()
        self._x[(self.T - 1) * M.n:self.T * M.n] = q
        M.__dict__.pop("_program", None)  # its bounds hold the end (its key says only whether there is one)

    def _eval_slices(self, obj: Objective) -> np.ndarray:
        if self.fixed_end is not None and obj.order == 0:
            return obj.slices[obj.slices < self.T - 1]
        return obj.slices

    def kinds(self) -> np.ndarray:
        return np.concatenate([np.full(len(self._eval_slices(o)) * o.rows, o.type.value) for o in self.objectives]) \
            if self.objectives else np.zeros(0, dtype=int)

    def evaluate(self, x: np.ndarray):
        """Stacked residuals [rows] and Jacobian [rows, vars] (dense or sparse) at x."""
        M = self._compile()
        n, T = M.n, self.T
        nv = T * n + M.m
        dense = nv <= DENSE_MAX_VARS
        trip: tuple[list, list, list] = ([], [], [])
        if backend.compiled():  # the kernels evaluate all objectives (coal answers the pairs they leave)
            prog = self._program()
            r = np.empty(prog.rows)
            Jd = np.zeros((prog.rows, nv) if dense else (0, nv))
            tr, tc, tv = np.empty(prog.n_triplets, np.int64), np.empty(prog.n_triplets, np.int64), np.empty(prog.n_triplets)
            model, queries = self._kernel_inputs(M, prog)
            out = kernels.Out(r, Jd, tr, tc, tv)
            nt, st, w = kernels.evaluate_at(np.ascontiguousarray(x, dtype=float), T, n, model, prog.arrays,
                                            prog.n_groups, queries, out)
            ks = KinState(M, st.R, st.p, st.dof_a, st.dof_o, st.vals)
            if nt < 0:
                answer_open_pairs(ks, w.s, w.a, w.b, w.below, w.dist, w.pa, w.pb, w.normal, w.done)
                nt = kernels.evaluate(st, model, prog.arrays, n, T, prog.n_groups, w, out)
            for lst, a in zip(trip, (tr, tc, tv)):
                lst.append(a[:nt])
            rest = zip(prog.row0, self._evaluate_objectives(x, ks, prog.numpy)) if prog.numpy else ()
        else:
            res = self._evaluate_objectives(x)
            row0 = np.cumsum([0] + [phi.size for phi, _ in res])
            r = np.concatenate([phi.ravel() for phi, _ in res]) if res else np.zeros(0)
            Jd = np.zeros((len(r), nv)) if dense else None
            rest = zip(row0, res)
        for row0, (phi, blocks) in rest:
            r[row0:row0 + phi.size] = phi.ravel()
            _add_blocks(Jd if dense else None, trip, row0, phi.shape, blocks, n, T, M.m)
        if dense:
            return r, Jd
        R = len(r)
        if not trip[0]:
            return r, scipy.sparse.csr_matrix((R, nv))
        rows, cols, vals = (np.concatenate(t) if len(t) > 1 else t[0] for t in trip)
        indptr, indices, data = triplets_to_csr(R, rows.astype(np.int64), cols.astype(np.int64), vals)
        return r, scipy.sparse.csr_matrix((data, indices, indptr), shape=(R, nv))

    @staticmethod
    def _kernel_inputs(M: KinematicModel, prog: "_Program") -> tuple[tuple, tuple]:
        """The model (prefix state, slice modes, kinematics, DOF masks) and the pair-query inputs
        as ``kernels.evaluate_at`` takes them (``compiled_solver.solve`` takes them packed)."""
        model = kernels.Model(M.q0, M.slice_mode, *M._kernel_arrays(), M.anc_stack, M.dof_rot)
        queries = PairQueries(*prog.distance_queries, *prog.collisions, M.shape_radius, *prog.pair_arrays,
                                           *M.narrow_phase_arrays())
        return model, queries

    def _program(self) -> "_Program":
        """The objectives as ``kernels.evaluate`` takes them, cached like ``_objective_plan``. Its
        layout (everything but scales, targets, limits, margins and bounds) is shared by models of
        the same structure whose objectives have the same features, frames, slices and shapes."""
        M = self._compile()
        key = self._objectives_key()
        cached = M.__dict__.get("_program")
        if cached is not None and self._same_key(cached[0], key):
            return cached[1]
        frames = self._frame_indices(M)
        layout_key = (self.fixed_end is None, tuple(zip(map(_LAYOUT_PART, self.objectives), frames)))
        layout = M._layouts.get(layout_key)
        if layout is None:
            layout = M._layouts[layout_key] = self._layout(M, frames)
            if len(M._layouts) > 64:
                del M._layouts[next(iter(M._layouts))]
        prog = self._with_values(layout, M)
        M._program = (key, prog)
        return prog

    def _layout(self, M: KinematicModel, frames: list[tuple[int, ...]]) -> "_Program":
        """The program without values (scales, targets, limits, margins, bounds and the model's pair
        arrays are empty); frames: each objective's frame indices (``_frame_indices``). Its key in
        ``_program`` is whether the end is fixed and each objective's layout part with those indices."""
        ints, sl, cols = [], [], []
        numpy, numpy_row0, collisions, queries = [], [], [], []
        row0 = n_triplets = n_groups = 0
        off_sl = off_sc = off_tg = off_cols = 0
        kind_counts = []
        K = kernels
        for i, (obj, fr) in enumerate(zip(self.objectives, frames)):
            scale = obj.scale
            s = self._eval_slices(obj) + 1
            ns = len(s)
            kind_counts.append((obj.type.value, ns * obj.rows))
            spec = FEATURES[obj.feature]
            on_shapes = spec.needs_shapes or obj.feature == FS.accumulatedCollisions
            if spec.kernel is None and not (on_shapes and obj.order == 0):
                numpy.append(i)
                numpy_row0.append(row0)
                row0 += ns * obj.rows
                continue
            fid, ia, ib = spec.kernel if not on_shapes else (kernels.SHAPES, 0, 0)
            if on_shapes and obj.feature == FS.accumulatedCollisions:
                collisions.append((s, n_groups, i))
            elif on_shapes:
                queries.append((s, np.full(ns, fr[0]), np.full(ns, fr[1]), n_groups + np.arange(ns),
                                np.zeros(ns), np.full(ns, np.inf)))
            c = obj.data.get("cols", _NO_COLS)
            fr = tuple(fr) + (0, 0)
            row = [0] * K.O_COLUMNS
            row[K.O_FEATURE], row[K.O_FRAME0], row[K.O_FRAME1], row[K.O_AXIS_A], row[K.O_AXIS_B] = fid, fr[0], fr[1], ia, ib
            row[K.O_ORDER], row[K.O_DIM], row[K.O_ROWS], row[K.O_ROW0] = obj.order, obj.dim, obj.rows, row0
            row[K.O_HAS_TARGET], row[K.O_SLICE0], row[K.O_SLICES] = obj.target is not None, off_sl, ns
            row[K.O_SCALE0], row[K.O_TARGET0], row[K.O_COLS0], row[K.O_COLS] = off_sc, off_tg, off_cols, len(c)
            row[K.O_GROUP0], row[K.O_DIAGONAL] = n_groups, scale.ndim < 2
            ints.append(row)
            n_groups += ns if on_shapes else 0
            sl.append(s)
            cols.append(c)
            off_sl += ns
            off_sc += scale.size if scale.ndim == 2 else obj.dim
            off_tg += 0 if obj.target is None else obj.target.size
            off_cols += len(c)
            row0 += ns * obj.rows
            n_triplets += ns * obj.rows * M.D * (obj.order + 1) * (2 if obj.feature == FS.AlignYWithDiff else 1)

        skipped = set(numpy)
        compiled = [i for i in range(len(self.objectives)) if i not in skipped]
        arrays = kernels.Objectives(np.array(ints, dtype=np.int64).reshape(-1, kernels.O_COLUMNS),
                                    np.zeros(0), _cat(sl, np.int64), np.zeros(0), np.zeros(0), _cat(cols, np.int64),
                                    np.zeros(0), np.zeros(0))
        collisions = (_cat([c[0] for c in collisions], np.int64), np.cumsum([0] + [len(c[0]) for c in collisions]),
                      np.array([c[1] for c in collisions], dtype=np.int64), [c[2] for c in collisions])
        queries = [(np.zeros(0, dtype=np.int64),) * 4 + (np.zeros(0),) * 2] + queries
        distance_queries = tuple(np.concatenate(x).astype(t) for x, t in zip(zip(*queries), [np.int64] * 4 + [float] * 2))
        kinds = np.repeat(*np.array(kind_counts, dtype=np.int64).reshape(-1, 2).T)  # as KOMO.kinds
        sizes = (off_sc, off_tg, off_cols)
        value_order = ([i for i in compiled if self.objectives[i].target is not None],
                       [k for k, i in enumerate(compiled) if self.objectives[i].value_parts[1] is not None])
        return _Program(arrays, n_triplets, numpy, numpy_row0, row0, collisions, distance_queries, n_groups,
                        None, (kinds, None), compiled, sizes, value_order, {},
                        compiled_solver.pack_layout(arrays, distance_queries, collisions, sizes), [None])

    def _with_values(self, layout: "_Program", M: KinematicModel) -> "_Program":
        """The layout with these objectives' scales, targets, joint limits and margins, the bounds
        and the model's collision pairs (the layout is shared by models whose shapes differ in size)."""
        tau = self.tau
        o_float = layout.inverse_taus.get(tau)
        if o_float is None:
            o_float = layout.inverse_taus[tau] = np.array([1.0 / tau**self.objectives[i].order for i in layout.compiled])
        # the scales of every compiled objective, the targets, lower and upper joint limits (aligned
        # with the joint columns) of those that have them: gathered in C-level maps, not a loop
        objectives = self.objectives.__getitem__
        with_target, with_limits = layout.value_order
        parts = list(map(_VALUE_PARTS, map(objectives, layout.compiled)))
        limits = list(map(_SECOND, map(parts.__getitem__, with_limits)))
        sc, tg = list(map(_FIRST, parts)), list(map(_TARGET, map(objectives, with_target)))
        lo, hi = list(map(_FIRST, limits)), list(map(_SECOND, limits))
        prog = object.__new__(_Program)  # a shallow copy (copy.copy of a dataclass costs ~10 us)
        prog.__dict__ = layout.__dict__.copy()
        # the scales, targets, lower and upper limits in one buffer (one concatenation, not four;
        # ``arrays`` holds views of it, made where they are read: the compiled solve reads the buffer)
        prog.values = np.concatenate(sc + tg + lo + hi) if sc else np.zeros(0)  # (every compiled objective has scales)
        prog.o_float = o_float
        c = layout.collisions
        margins = [self.objectives[i].data.get("margin", 0.0) for i in c[3]]
        last = layout.margins[0]  # (the margins, their array) of the last program of this layout
        if last is None or last[0] != margins:  # (each numpy call costs ~10 us after a MuJoCo check)
            last = layout.margins[0] = (margins, np.array(margins, dtype=float))
        prog.collisions = c[:3] + (last[1],)
        prog.kinds_bounds = (layout.kinds_bounds[0], self._solver_bounds(M))
        prog.pair_arrays = M.pair_arrays  # their box columns depend on the shapes' sizes
        return prog

    # --- solving -----------------------------------------------------------------------
    def solve(self, options: SolverOptions = SolverOptions(),
              shifts: tuple[np.ndarray, np.ndarray] | None = None, clearance: float = 0.0) -> np.ndarray:
        """Optimize; returns the path [slices x DOFs] and sets ``ret`` (never raises on infeasibility).
        ``shifts``: (variables, offsets), other starts tried where the start is stuck on an
        equality; ``clearance``: the start is first moved that far inside the joint limits (see
        ``nlp.solve``)."""
        self.ret = solve(self._problem(), self._x, options, shifts=shifts, clearance=clearance)
        self._x = self.ret.x.copy()
        return self.get_path()

    def _problem(self) -> "_Problem":
        """The problem the solver takes; raises where it has no decision variables."""
        M = self._compile()
        if self.T * M.n + M.m == 0:
            raise NoDecisionVariablesError("the problem has no decision variables: the Config has no active "
                                           "joints and no stable frame DOFs were added")
        return _Problem(self)

    def solve_from(self, starts: Sequence[np.ndarray], options: SolverOptions = SolverOptions()) -> bool:
        """Solve from each start (decision vectors; each as ``solve``, restarts included), in
        parallel threads where the whole solve is compiled (``nlp.solve_starts``); the first
        feasible solution in their order becomes this problem's (``ret``, the path) and True is
        returned; if none is feasible nothing changes."""
        rets = solve_starts(self._problem(), [np.asarray(x, dtype=float) for x in starts], options, with_restarts=True)
        if not rets or not rets[-1].feasible:
            return False
        self.ret = rets[-1]
        self._x = self.ret.x.copy()
        return True

    def report(self) -> list[dict]:
        """Each objective with its violation (eq: sum |h|, ineq: sum max(0, g), sos: sum of squares,
        of the scaled values), worst first; ``max`` is the worst scaled value, ``max_unscaled`` the
        same in the feature's ``unit`` (where each row scales one feature entry), ``source`` the call that
        added the objective."""
        if self._x is None:
            self._compile()
        out = []
        for obj, (phi, _) in zip(self.objectives, self._evaluate_objectives(self._x)):
            if obj.type == OT.eq:
                v = float(np.abs(phi).sum())
            elif obj.type == OT.ineq:
                v = float(np.maximum(phi, 0).sum())
            else:
                v = float((phi**2).sum())
            worst = _worst(phi, obj.type)
            divisor = _row_scales(obj)
            raw = None if divisor is None or not phi.size else _worst(phi.reshape(-1, len(divisor)) / divisor, obj.type)
            out.append({"name": obj.name, "type": obj.type.name, "violation": v, "max": worst,
                        "max_unscaled": raw, "unit": objective_unit(obj),
                        "source": describe_source(obj.source),
                        "feasible": obj.type == OT.sos or worst <= FEASIBILITY_TOLERANCE})
        out.sort(key=lambda d: (d["type"] == "sos", -d["violation"]))
        return out

    def get_sub_problem(self, phase: int) -> tuple[Config, np.ndarray, np.ndarray]:
        """(Config at the start of the phase with that phase's attachments and stable frames fixed, q0, q1)."""
        M = self._compile()
        if int(phase) != phase or not 0 <= phase < self.K:
            raise InvalidArgumentError(f"phase {phase}: the problem has phases 0..{int(np.ceil(self.K)) - 1}")
        t0 = int(phase) * self.S - 1
        t1 = min((int(phase) + 1) * self.S - 1, self.T - 1)
        path = self.get_path()
        q0 = M.q0.copy() if t0 < 0 else path[t0]
        q1 = path[t1]
        C = self.C.copy()
        z = self._x[self.T * M.n:]
        zi = 0
        for name in self.stable:  # bake the solved stable DOFs into fixed relative poses
            d = C._frame_data(name)
            k = len(JOINT_DOFS[d.joint])
            Rj, pj = joint_transform(d.joint, z[zi:zi + k])
            R = quat_to_mat(d.quat)
            d.pos, d.quat = d.pos + R @ pj, mat_to_quat(R @ Rj)
            d.joint, d.q, d.active = JT.none, np.zeros(0), True
            zi += k
        for t_sw, par, child in sorted(self.switches):
            if t_sw <= t0:
                d = C._frame_data(child)
                d.parent, d.pos, d.quat = par, np.zeros(3), np.array([1.0, 0, 0, 0])
                d.joint, d.q = JT.none, np.zeros(0)
        C.set_joint_state(q0, M.active_names)
        return C, q0, q1


@dataclass
class _Program:
    # ``arrays`` (made on first read): objective table, 1/tau^order, slices, scales, targets, joint
    # columns, lower and upper limits; the layout's have no values
    layout_arrays: tuple
    n_triplets: int  # Jacobian entries the kernel may emit (sparse problems)
    numpy: list[int]  # objectives the kernels leave to features.py (shapes at order > 0)
    row0: list[int]  # their first rows
    rows: int
    collisions: tuple  # accumulated collisions: their slices (concatenated), offsets, first groups, margins
    distance_queries: tuple  # every (slice, a, b, group, constant, below) of the distance objectives
    n_groups: int  # their (objective, slice) rows
    pair_arrays: tuple  # collision pairs and their box columns per mode, as narrowphase.shape_queries takes them
    kinds_bounds: tuple  # the solver's row kinds and variable bounds
    compiled: list[int]  # the objectives the kernels evaluate, in their order
    value_sizes: tuple  # the lengths of the scales, targets and limits (each of lower and upper) concatenated
    value_order: tuple  # the objectives with targets, and the positions in ``compiled`` of those with limits
    inverse_taus: dict  # 1 / tau^order of each objective in ``compiled`` by tau (read-only)
    packed: tuple  # the layout as compiled_solver.solve takes it (``compiled_solver.pack_layout``)
    margins: list  # [(margins, their array)]: the last program's collision margins (the layout's; never written)
    values: np.ndarray | None = None  # the scales, targets and limits concatenated (arrays' are views of it)
    o_float: np.ndarray | None = None  # 1 / tau^order of each compiled objective

    def __getattr__(self, name: str):
        """``arrays`` of a program with values (``KOMO._with_values``), made on first read."""
        if name != "arrays" or self.values is None:
            raise AttributeError(name)
        a, b = self.__dict__["layout_arrays"], self.values
        n_sc, n_tg, n_lim = self.value_sizes
        arrays = self.__dict__["arrays"] = kernels.Objectives(
            a.o_int, self.o_float, a.sl_flat, b[:n_sc], b[n_sc:n_sc + n_tg], a.cols_flat,
            b[n_sc + n_tg:n_sc + n_tg + n_lim], b[n_sc + n_tg + n_lim:])
        return arrays


_VALUE_PARTS, _TARGET, _LAYOUT_PART = (operator.attrgetter(a) for a in ("value_parts", "target", "layout_part"))
_FIRST, _SECOND = operator.itemgetter(0), operator.itemgetter(1)


def _per_slice(row: np.ndarray, T: int) -> np.ndarray:
    """row repeated for T slices, flat (a new array; np.tile takes ~7 us, more than a small
    problem's own work)."""
    if T == 1:
        return row.copy()
    out = np.empty((T, len(row)))
    out[:] = row
    return out.reshape(-1)


def _cat(parts: list, dtype) -> np.ndarray:
    return np.ascontiguousarray(np.concatenate(parts) if parts else np.zeros(0), dtype=dtype)


def _add_blocks(Jd: np.ndarray | None, trip: tuple[list, list, list], row0: int, shape: tuple[int, int],
                blocks: list, n: int, T: int, m: int) -> None:
    """Add an objective's Jacobian blocks [(slice indices, J [N, rows, D])] at its rows: into the
    dense Jd, or as (row, column, value) triplets where Jd is None."""
    N, rows = shape
    zcols = T * n + np.arange(m)
    for sl, J in blocks:
        valid = sl >= 1
        if not valid.any():
            continue
        if Jd is not None:
            for i in np.flatnonzero(valid):
                a = row0 + i * rows
                c = (sl[i] - 1) * n
                Jd[a:a + rows, c:c + n] += J[i, :, :n]
                if m:
                    Jd[a:a + rows, T * n:] += J[i, :, n:]
            continue
        rid = row0 + np.arange(N * rows).reshape(N, rows)
        Jv, rv, sv = J[valid], rid[valid], sl[valid] - 1
        qcols = sv[:, None] * n + np.arange(n)[None]
        trip[0].append(np.broadcast_to(rv[:, :, None], Jv[:, :, :n].shape).ravel())
        trip[1].append(np.broadcast_to(qcols[:, None, :], Jv[:, :, :n].shape).ravel())
        trip[2].append(Jv[:, :, :n].ravel())
        if m:
            trip[0].append(np.broadcast_to(rv[:, :, None], Jv[:, :, n:].shape).ravel())
            trip[1].append(np.broadcast_to(zcols[None, None, :], Jv[:, :, n:].shape).ravel())
            trip[2].append(Jv[:, :, n:].ravel())


class _Problem:
    def __init__(self, komo: KOMO) -> None:
        self.komo = komo
        self.whole = False
        if backend.compiled():  # the model and program of one solve (they do not change during it)
            M, prog = self.model, self.program = komo._compile(), komo._program()
            self.kinds, self.bounds = prog.kinds_bounds
            dense = komo.T * M.n + M.m <= DENSE_MAX_VARS
            self.whole = not prog.numpy and (dense or M.m == 0)
            if self.whole:  # compiled_solver.solve's arguments after the start, bounds, kinds, options: every start's
                packed = M._solver_pack  # the structure's, shared by its models (made on first use)
                if not packed:
                    modes = (M._link_orders, M._parents, M._switched, M.joint_layout[0])
                    packed.append(compiled_solver.pack_structure(*komo._kernel_inputs(M, prog), modes))
                self.kernel_args = (komo.T, M.n, prog.n_groups, -1 if dense else prog.n_triplets, *packed[0],
                                    *prog.packed, M.q0, *M._base_rel, *M._moved, prog.o_float, prog.values,
                                    prog.collisions[3])
        else:
            self.kinds, self.bounds = komo.kinds(), komo.bounds()

    def evaluate(self, x: np.ndarray):
        return self.komo.evaluate(x)

    def runs_compiled(self) -> bool:
        """Whether ``solve_compiled`` applies: the whole solve is one compiled call (without the
        GIL). It does where the kernels evaluate every objective and the Jacobian is dense or
        banded (no stable DOFs, whose columns every slice shares)."""
        return self.whole and backend.compiled()

    def solve_compiled(self, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, kinds: np.ndarray, opt: np.ndarray,
                       stop: np.ndarray, shift_vars: np.ndarray, shifts: np.ndarray, clearance: float = 0.0):
        """``compiled_solver.solve`` on this problem where it applies (``runs_compiled``):
        (x, evals, summary, start), else None (also where a step cannot be factored: nlp's loop then
        solves, with its fallbacks)."""
        if not self.runs_compiled():
            return None
        compiled_solver.SOLVING.model = self.model
        nv = len(x)
        result = np.empty(nv + 8)
        try:
            compiled_solver.solve(x, lo, hi, kinds, opt, *self.kernel_args, stop, shift_vars, shifts, float(clearance),
                                  result)
        except np.linalg.LinAlgError:  # a singular step (NaNs) or one the banded Cholesky cannot factor
            return None
        finally:
            compiled_solver.SOLVING.model = None
        evals, start, *summary = result.tolist()[nv:]  # (one numpy call: each costs ~10 us after a MuJoCo check)
        return result[:nv], int(evals), tuple(summary), int(start)
