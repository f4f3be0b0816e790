"""Compiled (numba) kernels of the solver's inner step: the augmented-Lagrangian merit, the Gauss-Newton step (dense, or banded with a banded Cholesky), the banded normal matrix, sparse assembly and residual summaries.

They compute exactly what the numpy code in ``optim.nlp`` computes (the tests compare them to
rounding), one slice at a time in loops instead of batched numpy calls: for the small problems
of planning (one to a few hundred slices) numpy's per-call overhead, not arithmetic, was the cost.
Kernels are compiled on first use and cached on disk (``planners.kernel_cache``).
Kernels that neither allocate nor return arrays are compiled without numba's reference counts
(``_nrt=False``, docs/architecture.md): they take views, write into their callers' buffers and return numbers.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# The solver's constants (``nlp`` and ``komo.compiled_solver`` read them; here, in a kernel file,
# a change drops the cached compiled solver, see ``planners.kernel_cache``).
FEASIBILITY_TOLERANCE = 1e-3  # scaled |h| and g, as DESIGN.md defines feasibility
# Levenberg-Marquardt damping: down after an accepted step; up after a rejected one, whose step
# is then solved again (not backtracked along: where the Gauss-Newton model misleads, a line
# along its direction stays bad; 13-28 % fewer evaluations on bench_planning, the same feasible)
DAMPING_DOWN, DAMPING_UP, STEP_TRIES = 0.5, 10.0, 6
# see SolverOptions.stop_stall (4 evaluations, not 2: 5-7 % fewer in the endless cell's
# infeasible draws, no bench_planning solve that ends feasible cut short)
STALL_DECREASE, STALL_EVALS = 0.01, 4
# From a start stuck on an equality (see DEAD_RESIDUAL) the first multipliers are set only after an
# outer iteration that brought the largest violation below FIRST_PROGRESS of what it started from;
# until then the penalty grows instead. Their estimate 2 mu h assumes the inner loop got near its
# minimum: after one that left a scalar product at ~1 it is as large as the penalty and drives the
# product past its target to the opposite side (the top-box cell's grasps from the last grasp:
# 87 -> 63 evaluations).
FIRST_PROGRESS = 0.9
# A start is stuck on an equality whose scaled residual is above DEAD_RESIDUAL while no entry of its
# Jacobian row reaches DEAD_SLOPE times it: a stationary point of that constraint (a scalar product
# of two unit vectors at +-1, whose gradient vanishes), which a Gauss-Newton step cannot leave.
# Another start counts as an escape where its merit is below the stuck one's by at least ESCAPE_SHARE
# of the stuck rows' penalty (a start a little better for other reasons keeps the solve where it was:
# in the tutorial's obstacle cell such a turn led 2 of 7 later placements into infeasible starts).
DEAD_RESIDUAL, DEAD_SLOPE, ESCAPE_SHARE = 0.5, 1e-2, 0.25


@njit(cache=True, _nrt=False)
def stuck_penalty(r, J, indptr, indices, data, kinds, mu, dense):
    """The penalty mu r^2 of the equality rows that are stuck (see DEAD_RESIDUAL), 0 where none is,
    for the dense Jacobian J or, where ``dense`` is False, the CSR one (indptr, indices, data)."""
    penalty = 0.0
    for i in range(r.shape[0]):
        if kinds[i] != 1 or not abs(r[i]) > DEAD_RESIDUAL:
            continue
        slope = 0.0
        if dense:
            for j in range(J.shape[1]):
                slope = max(slope, abs(J[i, j]))
        else:
            for k in range(indptr[i], indptr[i + 1]):
                slope = max(slope, abs(data[k]))
        if slope < DEAD_SLOPE * abs(r[i]):
            penalty += mu * r[i] * r[i]
    return penalty


@njit(cache=True, _nrt=False)
def _row_weight(kind, r, lam, mu):
    """(w, b) of one row in the augmented Lagrangian sum w r^2 + b r (kinds: 0 sos, 1 eq, 2 ineq)."""
    if kind == 0:
        return 1.0, 0.0
    if kind == 1 or r > 0 or lam > 0:
        return mu, lam
    return 0.0, 0.0


@njit(cache=True, _nrt=False)
def merit(r, kinds, lam, mu):
    """The augmented Lagrangian: sum of squares, plus mu h^2 + lambda h over equalities and active
    inequalities (positive, or with a positive multiplier)."""
    F = 0.0
    for i in range(r.shape[0]):
        w, b = _row_weight(kinds[i], r[i], lam[i], mu)
        F += w * r[i] * r[i] + b * r[i]
    return F


@njit(cache=True, _nrt=False)
def _row_terms(r, kinds, lam, mu, g, w2):
    """Per row the gradient factor 2 w r + b (into g) and the normal-matrix weight 2 w (into w2)."""
    for i in range(r.shape[0]):
        w, b = _row_weight(kinds[i], r[i], lam[i], mu)
        g[i] = 2 * w * r[i] + b
        w2[i] = 2 * w


@njit(cache=True, _nrt=False)
def _projected_rhs(grad, x, lo, hi, damping, rhs, diag):
    """Projected Newton: variables at a bound that the gradient pushes outward stay fixed (no
    right-hand side, a huge diagonal). Into rhs and diag (the diagonal added to the normal matrix)."""
    for j in range(grad.shape[0]):
        fixed = (x[j] <= lo[j] + 1e-9 and grad[j] > 0) or (x[j] >= hi[j] - 1e-9 and grad[j] < 0)
        rhs[j] = 0.0 if fixed else -grad[j]
        diag[j] = damping + (1e12 if fixed else 0.0)


@njit(cache=True, _nrt=False)
def largest_abs(a):
    """np.max(np.abs(a)) without the temporary array (NaN where a has one), 0 where a is empty."""
    big = 0.0
    for j in range(a.shape[0]):
        v = abs(a[j])
        if v > big or v != v:
            big = v
            if v != v:
                break
    return big


@njit(cache=True)
def _capped_and_projected(step, x, lo, hi, max_step):
    big = largest_abs(step)
    if big > max_step:
        step *= max_step / big
    for j in range(step.shape[0]):
        step[j] = min(max(x[j] + step[j], lo[j]), hi[j]) - x[j]
    return step


SMALL_DENSE = 10  # up to this many variables (single configurations) loops beat BLAS and LAPACK calls
SPARSE_DENSITY = 0.25  # above SMALL_DENSE, loops over the nonzeros beat BLAS below this share of nonzero entries
CHOLESKY_MAX = 48  # up to this many variables our Cholesky beats LAPACK's LU (np.linalg.solve; even at ~60)


@njit(cache=True)
def new_step_work(rows, nv):
    """``gauss_newton_step``'s buffers for rows residuals and nv variables: a solve's steps reuse
    them (each array allocated costs ~0.1 us, and its first lines are written when allocated)."""
    return (np.empty(rows), np.empty(rows), np.empty(nv), np.empty((nv, nv)), np.empty(nv, np.int64), np.empty(nv),
            np.empty(nv))


@njit(cache=True)
def gauss_newton_step(J, r, kinds, lam, mu, x, lo, hi, damping, max_step, work):
    """The damped Gauss-Newton step on the augmented Lagrangian, as ``nlp._solve_once`` takes it
    for dense Jacobians: variables at a bound that the gradient pushes outward stay fixed, the step
    is capped at max_step and projected onto the bounds. Returns (step, gradient), arrays of work
    (``new_step_work``) up to CHOLESKY_MAX variables: the next step overwrites them.

    The normal matrix is built in loops over each weighted row's nonzero entries (a waypoint
    problem's rows touch one slice's joints: 4 of 20 columns in the endless cell's) up to
    SMALL_DENSE variables or below SPARSE_DENSITY nonzeros, by BLAS otherwise; it is solved by a
    Cholesky up to CHOLESKY_MAX variables, by LAPACK above."""
    g, w2, grad, H, cols, rhs, diag = work
    _row_terms(r, kinds, lam, mu, g, w2)
    R, nv = J.shape
    sparse = nv <= SMALL_DENSE
    if not sparse:
        nnz = 0
        for i in range(R):
            if g[i] != 0.0 or w2[i] != 0.0:
                for a in range(nv):
                    nnz += J[i, a] != 0.0
        sparse = nnz < SPARSE_DENSITY * R * nv
    if sparse:  # rows without weight (inactive inequalities) and zero entries skipped
        for a in range(nv):
            grad[a] = 0.0
            for b in range(nv):
                H[a, b] = 0.0
        for i in range(R):
            if g[i] == 0.0 and w2[i] == 0.0:
                continue
            k = 0
            for a in range(nv):
                if J[i, a] != 0.0:
                    cols[k] = a
                    k += 1
            for u in range(k):
                a = cols[u]
                v = J[i, a]
                grad[a] += v * g[i]
                wv = w2[i] * v
                for t in range(u, k):
                    H[a, cols[t]] += wv * J[i, cols[t]]
        for a in range(nv):
            for b in range(a):
                H[a, b] = H[b, a]
    else:
        grad = J.T @ g
        H = (J.T * w2) @ J
    _projected_rhs(grad, x, lo, hi, damping, rhs, diag)
    for j in range(nv):
        H[j, j] += diag[j]
    if nv <= CHOLESKY_MAX:
        _cholesky_solve(H, rhs)
        step = rhs
    else:
        step = np.linalg.solve(H, rhs)
    return _capped_and_projected(step, x, lo, hi, max_step), grad


@njit(cache=True)
def _cholesky_solve(H, y):
    """Solve H x = y in place (y becomes x) for a symmetric positive definite H (overwritten by its Cholesky factor);
    raises LinAlgError where H is not positive definite, as np.linalg.solve does where singular.
    (``banded_cholesky_solve`` on the full band took 2.5 us at 7 variables, this 1.5 us.)"""
    n = H.shape[0]
    for j in range(n):
        s = H[j, j]
        for k in range(j):
            s -= H[j, k] * H[j, k]
        if not s > 0.0:
            raise np.linalg.LinAlgError("the normal matrix is not positive definite")
        d = np.sqrt(s)
        H[j, j] = d
        for i in range(j + 1, n):
            t = H[i, j]
            for k in range(j):
                t -= H[i, k] * H[j, k]
            H[i, j] = t / d
    for i in range(n):  # L y = b
        for k in range(i):
            y[i] -= H[i, k] * y[k]
        y[i] /= H[i, i]
    for i in range(n - 1, -1, -1):  # L^T x = y
        for k in range(i + 1, n):
            y[i] -= H[k, i] * y[k]
        y[i] /= H[i, i]


@njit(cache=True)
def banded_gauss_newton_step(indptr, indices, data, r, kinds, lam, mu, x, lo, hi, damping, max_step):
    """``gauss_newton_step`` for a CSR Jacobian whose normal matrix is banded (trajectories), as
    ``nlp._normal_solve`` takes it: the band (``banded_normal_matrix``) factored by a banded
    Cholesky. Raises LinAlgError where the band is too wide or the matrix not positive definite
    (the caller falls back to nlp's loop)."""
    n = x.shape[0]
    g, w2 = np.empty(r.shape[0]), np.empty(r.shape[0])
    _row_terms(r, kinds, lam, mu, g, w2)
    grad = np.zeros(n)
    for i in range(indptr.shape[0] - 1):
        for k in range(indptr[i], indptr[i + 1]):
            grad[indices[k]] += data[k] * g[i]
    rhs, diag = np.empty(n), np.empty(n)
    _projected_rhs(grad, x, lo, hi, damping, rhs, diag)
    ab = banded_normal_matrix(indptr, indices, data, w2, n, diag)
    if ab.shape[0] == 0:
        raise np.linalg.LinAlgError("the normal matrix is not banded")
    return _capped_and_projected(banded_cholesky_solve(ab, rhs), x, lo, hi, max_step), grad


@njit(cache=True)
def banded_cholesky_solve(ab, b):
    """Solve H x = b for a symmetric positive definite H in LAPACK's upper banded form ab
    [u + 1, n] (ab[u + i - j, j] = H[i, j], i <= j), as ``scipy.linalg.solveh_banded``: H = U^T U
    with U upper banded (stored in place of a copy of ab), then two triangular solves. Raises
    LinAlgError where H is not positive definite."""
    u, n = ab.shape[0] - 1, ab.shape[1]
    U = ab.copy()
    for j in range(n):
        for i in range(max(0, j - u), j + 1):
            s = U[u + i - j, j]
            for k in range(max(0, j - u), i):
                s -= U[u + k - i, i] * U[u + k - j, j]
            if i < j:
                U[u + i - j, j] = s / U[u, i]
            elif s > 0.0:
                U[u, j] = np.sqrt(s)
            else:
                raise np.linalg.LinAlgError("the normal matrix is not positive definite")
    y = np.empty(n)
    for j in range(n):  # U^T y = b
        s = b[j]
        for k in range(max(0, j - u), j):
            s -= U[u + k - j, j] * y[k]
        y[j] = s / U[u, j]
    for j in range(n - 1, -1, -1):  # U x = y
        s = y[j]
        for k in range(j + 1, min(n, j + u + 1)):
            s -= U[u + j - k, k] * y[k]
        y[j] = s / U[u, j]
    return y


@njit(cache=True)
def banded_normal_matrix(indptr, indices, data, w, n, damping):
    """J^T diag(w) J + diag(damping) of a CSR Jacobian in LAPACK's upper banded form ab
    [u + 1, n] (ab[u + i - j, j] = H[i, j], i <= j), or an empty array when the bandwidth u is
    not below n / 4 (then a sparse factorization is quicker)."""
    R = indptr.shape[0] - 1
    u = 0
    for r in range(R):
        if indptr[r + 1] > indptr[r]:
            lo, hi = n, -1
            for k in range(indptr[r], indptr[r + 1]):
                lo, hi = min(lo, indices[k]), max(hi, indices[k])
            u = max(u, hi - lo)
    if u >= n // 4:
        return np.zeros((0, n))
    ab = np.zeros((u + 1, n))
    for r in range(R):
        if w[r] == 0.0:
            continue
        for k in range(indptr[r], indptr[r + 1]):
            ck, vk = indices[k], w[r] * data[k]
            for q in range(indptr[r], indptr[r + 1]):
                cq = indices[q]
                if ck < cq or (ck == cq and k == q):
                    ab[u + ck - cq, cq] += vk * data[q]
                elif ck == cq and k < q:  # duplicate entries of one column: both cross terms
                    ab[u, cq] += 2 * vk * data[q]
    for j in range(n):
        ab[u, j] += damping[j]
    return ab


@njit(cache=True)
def triplets_to_csr(n_rows, rows, cols, vals):
    """CSR arrays (indptr, indices, data) of (row, column, value) triplets, by a counting sort on
    rows (duplicates are kept; CSR products sum them)."""
    indptr = np.zeros(n_rows + 1, np.int64)
    for r in rows:
        indptr[r + 1] += 1
    for i in range(n_rows):
        indptr[i + 1] += indptr[i]
    fill = indptr[:-1].copy()
    indices, data = np.empty(rows.shape[0], np.int64), np.empty(rows.shape[0])
    for k in range(rows.shape[0]):
        j = fill[rows[k]]
        indices[j], data[j] = cols[k], vals[k]
        fill[rows[k]] += 1
    return indptr, indices, data


@njit(cache=True)
def inside_bounds(x, lo, hi, clearance):
    """x moved at least ``clearance`` inside [lo, hi], or to their middle where they are closer (a
    new array): ``nlp.inside``, element by element as its numpy lines compute it."""
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        m = min(clearance, (hi[i] - lo[i]) / 2)
        out[i] = min(max(x[i], lo[i] + m), hi[i] - m)
    return out


@njit(cache=True, _nrt=False)
def residual_summary(r, kinds, lam, mu):
    """(largest |h|, largest g (at least 0), sum |h|, sum max(0, g), sum of squares, the merit
    with multipliers lam and penalty mu) of the residuals r by kind (0 sos, 1 eq, 2 ineq): what a
    solver's result reports. A NaN residual counts as an infinite violation (numba's max(a, nan)
    would drop it)."""
    max_eq = max_ineq = eq = ineq = sos = 0.0
    for i in range(r.shape[0]):
        v = r[i] if r[i] == r[i] else np.inf
        if kinds[i] == 0:
            sos += v * v
        elif kinds[i] == 1:
            max_eq, eq = max(max_eq, abs(v)), eq + abs(v)
        else:
            max_ineq, ineq = max(max_ineq, v), ineq + max(v, 0.0)
    return max_eq, max_ineq, eq, ineq, sos, merit(r, kinds, lam, mu)
