"""Our augmented-Lagrangian NLP solver with Gauss-Newton / Levenberg-Marquardt inner steps.

Problem: minimize sum of squares ||r(x)||^2 subject to h(x) = 0, g(x) <= 0 and variable bounds
(joint limits; steps are projected onto them, as rai's solver does), where a problem
object returns all rows stacked with their kinds (``SOS``, ``EQ``, ``INEQ``) and the Jacobian
(dense, or scipy sparse for long trajectories). Inner steps solve
``(J^T W J + damping I) dx = -grad`` of the augmented Lagrangian; the normal matrix is banded
for trajectories (solved with ``scipy.linalg.solveh_banded``), or sparse with stable DOFs
(``scipy.sparse.linalg.spsolve``), dense only for small problems. A problem with a
``solve_compiled`` method (KOMO's) may run this whole loop in one compiled call instead
(``komo/compiled_solver.py``: the same steps, to rounding); this loop is its reference and fallback.
"""

from __future__ import annotations

import functools
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from planners import backend
from planners.optim import kernels

# the solver's constants live in optim/kernels.py, whose changes drop the cached compiled solver
from planners.optim.kernels import (
    DAMPING_DOWN,
    DAMPING_UP,
    DEAD_RESIDUAL,
    DEAD_SLOPE,
    ESCAPE_SHARE,
    FEASIBILITY_TOLERANCE,
    FIRST_PROGRESS,
    STALL_DECREASE,
    STALL_EVALS,
    STEP_TRIES,
)

SOS, EQ, INEQ = 0, 1, 2
TRACE = False  # print one line per outer iteration


@dataclass(frozen=True)
class SolverOptions:
    """Options with rai's meaning.

    Attributes:
        damping: initial Levenberg-Marquardt damping.
        stop_tolerance: inner loop ends when the step's largest entry is below this.
        lambda_max: cap on the magnitude of Lagrange multipliers (rai has none; at 100 the
            multipliers of accumulated collisions saturated before a motion cleared an obstacle:
            8 of bench_planning's 50 random-obstacle motions ended a few mm inside it, 0 at 1000).
        stop_inners: most inner (Newton) steps per outer iteration.
        stop_evals: most evaluations overall; stop_outers: most outer (multiplier) iterations.
        mu_init, mu_inc, mu_max: penalty weight, its growth per outer iteration, and cap.
        max_step: trust-region cap on a step's largest entry.
        inner_rel_decrease: an inner loop also ends when a step lowers the merit by less than this fraction.
        stop_stall: a solve also ends (infeasible) after this many outer iterations in a row at
            ``mu_max`` whose inner loop took at most STALL_EVALS (4) evaluations and lowered the
            largest violation by less than STALL_DECREASE (1 %): stuck at the penalty cap, an
            infeasible local minimum stays one (0: never). Slow progress (many evaluations an
            outer iteration, violation wavering) is not a stall: such motions still converge.
        restarts: after an infeasible solve, this many more from the start perturbed by Gaussian
            noise of std ``restart_noise`` (seeded: the same problem gives the same result), in
            parallel threads (``solve_starts``); the first feasible one in their order, else the
            least violating, is returned.
    """

    damping: float = 1e-1
    stop_tolerance: float = 1e-3
    lambda_max: float = 1000.0
    stop_inners: int = 20
    stop_evals: int = 200
    mu_init: float = 10.0
    mu_inc: float = 5.0
    mu_max: float = 1e4
    max_step: float = 0.5
    inner_rel_decrease: float = 1e-2
    stop_outers: int = 50
    stop_stall: int = 8
    restarts: int = 0
    restart_noise: float = 0.1

    def __post_init__(self) -> None:
        from planners.errors import InvalidArgumentError

        positive = ("stop_tolerance", "lambda_max", "mu_init", "max_step")
        counts = ("stop_inners", "stop_evals", "stop_outers")
        for name, value in ((f, getattr(self, f)) for f in (*positive, "damping", "mu_max", "mu_inc",
                                                             "inner_rel_decrease", "restart_noise")):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
                raise InvalidArgumentError(f"SolverOptions.{name} = {value!r}: must be a finite number")
        for name in positive:
            if getattr(self, name) <= 0:
                raise InvalidArgumentError(f"SolverOptions.{name} = {getattr(self, name)}: must be > 0")
        for name in ("damping", "restart_noise", "inner_rel_decrease"):
            if getattr(self, name) < 0:
                raise InvalidArgumentError(f"SolverOptions.{name} = {getattr(self, name)}: must be >= 0")
        if self.mu_inc < 1:
            raise InvalidArgumentError(f"SolverOptions.mu_inc = {self.mu_inc}: must be >= 1 (the penalty grows)")
        if self.mu_max < self.mu_init:
            raise InvalidArgumentError(f"SolverOptions.mu_max = {self.mu_max} is below mu_init = {self.mu_init}")
        for name in (*counts, "restarts", "stop_stall"):
            value, least = getattr(self, name), 1 if name in counts else 0
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
                raise InvalidArgumentError(f"SolverOptions.{name} = {value!r}: must be an integer >= {least}")
        # the options as compiled_solver.solve takes them (not a field: not compared, not in the repr;
        # writable, as the kernel's type wants it, and never written)
        object.__setattr__(self, "_compiled", np.array([
            self.damping, self.stop_tolerance, self.lambda_max, self.stop_inners, self.stop_evals, self.mu_init,
            self.mu_inc, self.mu_max, self.max_step, self.inner_rel_decrease, self.stop_outers, self.stop_stall],
            dtype=float))


@dataclass
class SolverReturn:
    """Result of a solve: ``feasible`` (every scaled |h| and g within 1e-3), the summed
    violations ``eq`` (sum |h|) and ``ineq`` (sum max(0, g)), ``sos`` (sum of squares),
    ``f`` (the final augmented objective), ``evals``, ``time`` [s], and ``x``."""

    feasible: bool = False
    eq: float = 0.0
    ineq: float = 0.0
    sos: float = 0.0
    f: float = 0.0
    evals: int = 0
    time: float = 0.0
    x: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    max_eq: float = 0.0
    max_ineq: float = 0.0
    start: int = 0  # the start the solve went on from: 0 the one given, i its shift i - 1 (see ``solve``)

    def __str__(self) -> str:
        return (f"{{feasible: {self.feasible}, eq: {self.eq:.4g}, ineq: {self.ineq:.4g}, sos: {self.sos:.4g}, "
                f"f: {self.f:.4g}, evals: {self.evals}, time: {self.time * 1e3:.2f} ms}}")


class Problem(Protocol):
    kinds: np.ndarray  # [rows] SOS / EQ / INEQ
    bounds: tuple[np.ndarray, np.ndarray] | None  # variable bounds (steps are projected onto them)

    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray | scipy.sparse.spmatrix]: ...


class _Merit:
    def __init__(self, kinds: np.ndarray, opt: SolverOptions) -> None:
        self.kinds = np.ascontiguousarray(kinds, dtype=np.int64)
        self.lam = np.zeros(len(kinds))
        self.mu = opt.mu_init

    @functools.cached_property
    def sos(self) -> np.ndarray:
        return self.kinds == SOS

    @functools.cached_property
    def eq(self) -> np.ndarray:
        return self.kinds == EQ

    @functools.cached_property
    def ineq(self) -> np.ndarray:
        return self.kinds == INEQ

    def active(self, r: np.ndarray) -> np.ndarray:
        return self.ineq & ((r > 0) | (self.lam > 0))

    def value(self, r: np.ndarray) -> float:
        if backend.compiled():
            return kernels.merit(r, self.kinds, self.lam, self.mu)
        act = self.active(r)
        c = self.eq | act
        return float(r[self.sos] @ r[self.sos] + self.mu * (r[c] @ r[c]) + self.lam[c] @ r[c])

    def weights(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(w, b): merit = sum w r^2 + b r, restricted to the rows that count."""
        act = self.active(r)
        w = np.where(self.sos, 1.0, np.where(self.eq | act, self.mu, 0.0))
        b = np.where(self.eq | act, self.lam, 0.0)
        return w, b


def _normal_solve(J, w: np.ndarray, grad: np.ndarray, damping: float | np.ndarray) -> np.ndarray:
    n = grad.shape[0]
    if not scipy.sparse.issparse(J):
        H = (J.T * w) @ J
        H[np.diag_indices(n)] += damping
        try:  # numpy's LU: for these small systems quicker than scipy's Cholesky with its checks
            return np.linalg.solve(H, -grad)
        except (np.linalg.LinAlgError, ValueError):
            return np.linalg.lstsq(H, -grad, rcond=None)[0]
    if backend.compiled() and scipy.sparse.isspmatrix_csr(J):  # banded trajectories: the band straight from J
        ab = kernels.banded_normal_matrix(J.indptr.astype(np.int64), J.indices.astype(np.int64), J.data,
                                          np.asarray(w, dtype=float), n,
                                          np.broadcast_to(damping, (n,)).astype(float))
        if ab.shape[0]:
            try:
                return scipy.linalg.solveh_banded(ab, -grad, check_finite=False)
            except np.linalg.LinAlgError:
                pass
    H = (J.T.multiply(w) @ J).tocsr() if hasattr(J.T, "multiply") else (J.T @ scipy.sparse.diags(w) @ J)
    H = (H + scipy.sparse.diags(np.broadcast_to(damping, (n,)).astype(float), format="csr")).tocoo()
    upper = H.col >= H.row
    u = int(np.max(H.col[upper] - H.row[upper])) if upper.any() else 0
    if u < n // 4:  # banded: trajectories without stable DOFs
        ab = np.zeros((u + 1, n))
        ab[u + H.row[upper] - H.col[upper], H.col[upper]] = H.data[upper]
        try:
            return scipy.linalg.solveh_banded(ab, -grad, check_finite=False)
        except np.linalg.LinAlgError:
            pass
    return scipy.sparse.linalg.spsolve(H.tocsc(), -grad)


def solve(problem: Problem, x0: np.ndarray, options: SolverOptions = SolverOptions(),
          stop: np.ndarray | None = None, shifts: tuple[np.ndarray, np.ndarray] | None = None,
          clearance: float = 0.0) -> SolverReturn:
    """Minimize the problem from x0 (and restarts, see ``SolverOptions``, in parallel threads as
    ``solve_starts`` runs them); never raises on infeasibility (``feasible`` says it). x0 is
    first moved at least ``clearance`` inside the variable bounds, or to their middle where they
    are closer (``inside``; 0: clipped to them), and the restarts are drawn around that start. ``stop``:
    a flag [1] another thread may set to end the solve early (its result is then not wanted).
    ``shifts``: (variables, offsets), other starts: x0 with those variables all shifted by each
    offset (those within the bounds), tried only where x0 is stuck on an equality (a row with a
    residual above DEAD_RESIDUAL and a vanishing Jacobian row, ``kernels.stuck_penalty``): the
    solve then goes on from the one of lowest merit where that is below x0's by ESCAPE_SHARE of
    the stuck rows' penalty (their evaluations count; ``SolverReturn.start`` says which)."""
    t0 = time.perf_counter()
    best = _solve_once(problem, x0, options, stop, shifts, clearance)
    evals = best.evals
    if options.restarts and not best.feasible and not (stop is not None and stop[0]):
        if clearance:
            x0 = inside(x0, *_bounds(problem, len(x0)), clearance)
        rng = np.random.default_rng(0)
        starts = [x0 + rng.normal(0.0, options.restart_noise, len(x0)) for _ in range(options.restarts)]
        for ret in solve_starts(problem, starts, options):
            evals += ret.evals
            if ret.feasible or ret.max_eq + ret.max_ineq < best.max_eq + best.max_ineq:
                best = ret
    best.evals, best.time = evals, time.perf_counter() - t0
    return best


_NO_STOP = np.zeros(1, dtype=np.int64)  # the stop flag of solves no one stops (never set)
_NO_SHIFTS = (np.zeros(0, dtype=np.int64), np.zeros(0))  # solve_compiled's shifts where there are none
_POOL: dict = {}  # the threads of solve_starts by process id (a forked child makes its own), made on first use


def solve_starts(problem: Problem, starts: list[np.ndarray], options: SolverOptions,
                 with_restarts: bool = False) -> list[SolverReturn]:
    """Solves from each start (``solve``'s, restarts included, with ``with_restarts``), in order,
    up to and including the first feasible one: the same returns as solving them one after the
    other. Where the whole solve is compiled (``problem.runs_compiled()``: it releases the GIL)
    they run in parallel threads, one per core (sequentially inside those threads); once one is
    feasible the later ones are stopped (a running one ends at its next evaluation) and not
    waited for."""
    fn = solve if with_restarts else _solve_once
    out: list[SolverReturn] = []
    parallel = (len(starts) > 1 and (os.cpu_count() or 1) > 1 and getattr(problem, "runs_compiled", lambda: False)()
                and not threading.current_thread().name.startswith("nlp-starts"))
    if not parallel:
        for x in starts:
            out.append(fn(problem, x, options))
            if out[-1].feasible:
                break
        return out
    pool = _POOL.get(os.getpid())
    if pool is None:  # a forked process inherits the parent's pool object but none of its threads
        _POOL.clear()
        pool = _POOL[os.getpid()] = ThreadPoolExecutor(os.cpu_count(), thread_name_prefix="nlp-starts")
    stops = [np.zeros(1, dtype=np.int64) for _ in starts]
    futures = [pool.submit(fn, problem, x, options, stop) for x, stop in zip(starts, stops)]
    for i, f in enumerate(futures):
        out.append(f.result())
        if out[-1].feasible:
            for later, stop in zip(futures[i + 1:], stops[i + 1:]):
                stop[0] = 1
                later.cancel()
            break
    return out


def _bounds(problem: Problem, n: int) -> tuple[np.ndarray, np.ndarray]:
    bounds = getattr(problem, "bounds", None)
    return bounds if bounds is not None else (np.full(n, -np.inf), np.full(n, np.inf))


def inside(x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, clearance: float) -> np.ndarray:
    """x0 moved at least ``clearance`` inside the bounds [lo, hi], or to their middle where they
    are closer (a fixed variable, lo = hi, stays); 0: clipped to them. A copy."""
    x0 = np.asarray(x0, dtype=float)
    if backend.compiled():  # one call where the numpy lines are four (each costs in a cold cache)
        return kernels.inside_bounds(x0, lo, hi, float(clearance))
    if not clearance:
        return np.minimum(np.maximum(x0, lo), hi)
    m = np.minimum(clearance, (hi - lo) / 2)
    return np.minimum(np.maximum(x0, lo + m), hi - m)


def _solve_once(problem: Problem, x0: np.ndarray, options: SolverOptions, stop: np.ndarray | None = None,
                shifts: tuple[np.ndarray, np.ndarray] | None = None, clearance: float = 0.0) -> SolverReturn:
    t0 = time.perf_counter()
    x0 = np.asarray(x0, dtype=float)
    lo, hi = _bounds(problem, len(x0))
    shift_vars, offsets = _NO_SHIFTS if shifts is None else (np.asarray(shifts[0], dtype=np.int64),
                                                             np.asarray(shifts[1], dtype=float))
    compiled = backend.compiled()
    stop = _NO_STOP if stop is None else stop
    if compiled and hasattr(problem, "solve_compiled"):  # the whole solve compiled, where the problem allows
        # (the problem's kinds are int64 already; the kernel moves x0 inside the bounds)
        out = problem.solve_compiled(x0, lo, hi, problem.kinds, options._compiled, stop, shift_vars, offsets,
                                     clearance)
        if out is not None:
            x, evals, summary, start = out
            return _result(None, None, x, evals, t0, summary, start)
    x = inside(x0, lo, hi, clearance)
    merit = _Merit(problem.kinds, options)
    kinds = merit.kinds
    r, J = problem.evaluate(x)
    evals, start = 1, 0
    stuck = _stuck_penalty(r, J, kinds, merit.mu) if len(offsets) else 0.0
    if stuck > 0.0:  # go on from the shifted start of lowest merit, if it escapes (as compiled_solver)
        F, given = merit.value(r) - ESCAPE_SHARE * stuck, x
        for a, offset in enumerate(offsets):
            xa = given.copy()
            xa[shift_vars] += offset
            if np.any(xa[shift_vars] < lo[shift_vars]) or np.any(xa[shift_vars] > hi[shift_vars]) or stop[0]:
                continue
            r_a, J_a = problem.evaluate(xa)
            evals += 1
            F_a = merit.value(r_a)
            if F_a <= F:
                x, r, J, F, start = xa, r_a, J_a, F_a, a + 1
    damping = options.damping
    prev_violation = stall_ref = np.inf
    stall = 0
    wait = stuck > 0.0  # a stuck start: no multipliers before progress (kernels.FIRST_PROGRESS)
    for _outer in range(options.stop_outers):
        # --- inner: damped Gauss-Newton on the augmented Lagrangian ---------------------
        evals_before = evals
        start_violation = _violation(r, merit) if wait else 0.0
        F = merit.value(r)
        for _ in range(options.stop_inners):
            F_prev = F
            step, grad = _step(J, r, merit, x, lo, hi, damping, options, compiled, kinds)
            big = np.max(np.abs(step)) if step.size else 0.0
            accepted = False
            for _try in range(STEP_TRIES):
                if evals >= options.stop_evals or big == 0 or stop[0]:
                    break
                r_new, J_new = problem.evaluate(x + step)
                evals += 1
                F_new = merit.value(r_new)
                if F_new <= F - 1e-4 * abs(grad @ step) or F_new < F - 1e-12:
                    x, r, J, F = x + step, r_new, J_new, F_new
                    accepted = True
                    damping = max(damping * DAMPING_DOWN, 1e-4)
                    break
                damping *= DAMPING_UP  # rejected: a shorter step, turned toward the gradient
                step, grad = _step(J, r, merit, x, lo, hi, damping, options, compiled, kinds)
                big = np.max(np.abs(step)) if step.size else 0.0
            if not accepted or big < options.stop_tolerance or evals >= options.stop_evals:
                break
            if F_prev - F < options.inner_rel_decrease * abs(F_prev):  # inexact inner solve: move on
                break
        # --- outer: multipliers and penalty ------------------------------------------------
        violation = _violation(r, merit)
        if TRACE:
            print(f"outer {_outer}: evals {evals} mu {merit.mu:g} violation {violation:.3g} F {F:.5g} damping {damping:.2g}")
        if violation <= FEASIBILITY_TOLERANCE or evals >= options.stop_evals or stop[0]:
            break
        if evals == evals_before and merit.mu >= options.mu_max:
            break  # no step is possible any more
        stalled = (merit.mu >= options.mu_max and evals - evals_before <= STALL_EVALS
                   and violation > (1 - STALL_DECREASE) * stall_ref)
        stall = stall + 1 if stalled else 0
        if stall == 0:
            stall_ref = violation
        if options.stop_stall and stall >= options.stop_stall:
            break  # stuck at the penalty cap: an infeasible local minimum
        if not wait or violation <= FIRST_PROGRESS * start_violation:
            wait = False
            c = merit.eq | merit.ineq
            merit.lam[c] += 2 * merit.mu * r[c]
            merit.lam[merit.ineq] = np.maximum(merit.lam[merit.ineq], 0.0)
            np.clip(merit.lam, -options.lambda_max, options.lambda_max, out=merit.lam)
            if violation > 0.25 * prev_violation:
                merit.mu = min(merit.mu * options.mu_inc, options.mu_max)
        else:  # the inner loop hardly moved toward feasibility: the penalty grows, no multipliers yet
            merit.mu = min(merit.mu * options.mu_inc, options.mu_max)
        prev_violation = violation
        damping = max(damping, options.damping * 0.1)
    return _result(merit, r, x, evals, t0, start=start)


def _violation(r: np.ndarray, merit: _Merit) -> float:
    """The largest violation of the equalities and inequalities."""
    return max(np.max(np.abs(r[merit.eq]), initial=0.0), np.max(r[merit.ineq], initial=0.0))


def _stuck_penalty(r: np.ndarray, J, kinds: np.ndarray, mu: float) -> float:
    """``kernels.stuck_penalty``, here in numpy."""
    rows = np.flatnonzero((kinds == EQ) & (np.abs(r) > DEAD_RESIDUAL))
    if not rows.size:
        return 0.0
    Jr = abs(J.tocsr()[rows] if scipy.sparse.issparse(J) else J[rows])
    slope = np.asarray(Jr.max(axis=1).todense()).ravel() if scipy.sparse.issparse(Jr) else Jr.max(axis=1, initial=0.0)
    rs = r[rows][slope < DEAD_SLOPE * np.abs(r[rows])]
    return float(mu * (rs @ rs))


def _step(J, r, merit: _Merit, x, lo, hi, damping: float, options: SolverOptions, compiled: bool, kinds):
    """The damped Gauss-Newton step and the gradient of the augmented Lagrangian at x."""
    step = None
    if compiled and isinstance(J, np.ndarray):
        try:
            step, grad = kernels.gauss_newton_step(J, r, kinds, merit.lam, float(merit.mu), x, lo, hi,
                                                   float(damping), options.max_step,
                                                   kernels.new_step_work(len(r), len(x)))
        except np.linalg.LinAlgError:  # singular: the numpy path below falls back to least squares
            step = None
    if step is None:
        w, b = merit.weights(r)
        grad = J.T @ (2 * w * r + b)
        # projected Newton: variables at a bound that the gradient pushes outward stay fixed
        fixed = ((x <= lo + 1e-9) & (grad > 0)) | ((x >= hi - 1e-9) & (grad < 0))
        step = _normal_solve(J, 2 * w, np.where(fixed, 0.0, grad), damping + 1e12 * fixed)
        big = np.max(np.abs(step)) if step.size else 0.0
        if big > options.max_step:
            step *= options.max_step / big
        step = np.clip(x + step, lo, hi) - x  # projected onto the bounds
    return step, grad


def _result(merit: _Merit | None, r: np.ndarray | None, x: np.ndarray, evals: int, t0: float,
            summary: tuple | None = None, start: int = 0) -> SolverReturn:
    """The solver's return at x (residuals r); ``summary``: ``kernels.residual_summary``'s, where the
    compiled solve computed it (no merit and residuals then); ``start``: the start it went on from
    (``SolverReturn.start``)."""
    if summary is not None:
        max_eq, max_ineq, eq, ineq, sos, f = summary
    elif backend.compiled():
        max_eq, max_ineq, eq, ineq, sos, f = kernels.residual_summary(r, merit.kinds, merit.lam, merit.mu)
    else:
        h, g, s = r[merit.eq], r[merit.ineq], r[merit.sos]
        max_eq, max_ineq = float(np.max(np.abs(h), initial=0.0)), float(np.max(g, initial=0.0))
        eq, ineq, sos, f = float(np.abs(h).sum()), float(np.maximum(g, 0).sum()), float(s @ s), float(merit.value(r))
    return SolverReturn(feasible=bool(max_eq <= FEASIBILITY_TOLERANCE and max_ineq <= FEASIBILITY_TOLERANCE),
                        eq=eq, ineq=ineq, sos=sos, f=f, evals=evals,
                        time=time.perf_counter() - t0, x=x, max_eq=max_eq, max_ineq=max_ineq, start=start)
