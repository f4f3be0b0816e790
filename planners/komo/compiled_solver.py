"""``nlp``'s augmented-Lagrangian solver compiled whole for KOMO problems: the same outer and
inner iterations, damping and multiplier updates as ``nlp._solve_once``, with the evaluation
(``kernels.evaluate_into``, compiled without reference counts) inside the loop, so a solve is
one call: small problems with a dense Jacobian (single configurations, waypoints), and
trajectories whose normal matrix is banded (a CSR Jacobian, a banded Cholesky). Pairs without a closed-form distance (cylinders, crossing
capsules) are answered by coal from inside the loop (numba's object mode, for the model in
``SOLVING.model``).
"""

from __future__ import annotations

import threading

import numpy as np
from numba import njit, objmode

from planners.geom.narrowphase import PairQueries, pair_answers
from planners.kin.collision import answer_open_pairs
from planners.kin.model import KinState
from planners.komo.kernels import Model, Objectives, Out, State, evaluate, evaluate_into, new_state
from planners.optim.kernels import (
    DAMPING_DOWN,
    DAMPING_UP,
    ESCAPE_SHARE,
    FEASIBILITY_TOLERANCE,
    STALL_DECREASE,
    STALL_EVALS,
    STEP_TRIES,
    banded_gauss_newton_step,
    gauss_newton_step,
    merit,
    residual_summary,
    stuck_penalty,
    triplets_to_csr,
)

SOLVING = threading.local()  # .model: the KinematicModel this thread solves (coal answers its open pairs)


def _answer_with_coal(st: State, w, done) -> None:
    answer_open_pairs(KinState(SOLVING.model, st.R, st.p, st.dof_a, st.dof_o, st.vals), w.s, w.a, w.b, w.below,
                      w.dist, w.pa, w.pb, w.normal, done)


@njit(cache=True, _nrt=False)
def _evaluate_into(x, T, n, m, n_groups, o, q, st, s0, out, dense):
    """``kernels.evaluate_into`` into out (its dense Jacobian zeroed first where dense): (the
    triplets' count, negative where pairs need coal; the pair queries' count). Without reference
    counts: the evaluation of the solver's loop costs no count per array it touches."""
    if dense:
        Jd = out.Jd
        for i in range(Jd.shape[0]):
            for j in range(Jd.shape[1]):
                Jd[i, j] = 0.0
    return evaluate_into(x, T, n, m, o, n_groups, q, out, st, s0)


@njit(cache=True)
def _finish(T, n, m, n_groups, o, st, out, n_triplets, nt, k, no_csr):
    """The rest of an evaluation after ``_evaluate_into``: the pairs coal answers (nt < 0; then
    the residuals and Jacobian again), and the CSR arrays of a banded problem (n_triplets >= 0):
    (indptr, indices, data; no_csr's for a dense one)."""
    if nt < 0:  # some pairs need coal
        w = pair_answers(st.pairs, k)
        done = w.done
        with objmode():
            _answer_with_coal(st, w, done)
        nt = evaluate(st, m, o, n, T, n_groups, w, out)
    if n_triplets < 0:
        return no_csr[0], no_csr[1], no_csr[2]
    return triplets_to_csr(out.r.shape[0], out.t_rows[:nt], out.t_cols[:nt], out.t_vals[:nt])


@njit(cache=True)
def _new_out(rows, nv, n_triplets):
    """An evaluation's output buffers: the dense Jacobian (n_triplets < 0) or room for n_triplets entries."""
    dense = n_triplets < 0
    nt = max(n_triplets, 0)
    return Out(np.empty(rows), np.zeros((rows if dense else 0, nv)), np.empty(nt, np.int64), np.empty(nt, np.int64),
               np.empty(nt))


@njit(cache=True, inline="always")
def _step(J, indptr, indices, data, r, kinds, lam, mu, x, lo, hi, damping, max_step, n_triplets):
    """The damped Gauss-Newton step and gradient: dense (n_triplets < 0) or banded (CSR)."""
    if n_triplets < 0:
        return gauss_newton_step(J, r, kinds, lam, mu, x, lo, hi, damping, max_step)
    return banded_gauss_newton_step(indptr, indices, data, r, kinds, lam, mu, x, lo, hi, damping, max_step)


@njit(cache=True, nogil=True)
def solve(x, lo, hi, kinds, opt, T, n, model, n_groups, objectives, queries, n_triplets, stop, shift_vars, shifts):
    """Run the solver from x (within its bounds); model, objectives, queries: the fields of a
    ``kernels.Model``, ``kernels.Objectives`` and ``narrowphase.PairQueries`` as plain tuples
    (numba's dispatcher types those in C, named tuples in Python: ~35 us a call); n_triplets:
    the most Jacobian entries of a banded problem, or -1 for a dense Jacobian. A banded step that
    cannot be factored raises LinAlgError, as a singular dense one does. stop [1]: set by another
    thread, the solve ends at its next evaluation (its result is not wanted). opt: damping,
    stop_tolerance, lambda_max, stop_inners, stop_evals, mu_init, mu_inc, mu_max, max_step,
    inner_rel_decrease, stop_outers, stop_stall. shift_vars, shifts [k]: other starts, x with the
    variables shift_vars all shifted by each of shifts (those that stay within the bounds),
    evaluated where x is stuck on an equality (``optim.kernels.stuck_penalty``): the solve goes on
    from the one of lowest merit if that is below x's by ESCAPE_SHARE of the stuck rows' penalty.
    Returns (x, r, lam, mu, evals, the residuals' summary as ``optim.kernels.residual_summary``
    gives it, the start it went on from: 0 for x, i for the shift shifts[i - 1])."""
    model, objectives, queries = Model(*model), Objectives(*objectives), PairQueries(*queries)
    damping0, stop_tol, lam_max, stop_inners, stop_evals = opt[0], opt[1], opt[2], int(opt[3]), int(opt[4])
    mu, mu_inc, mu_max, max_step, rel_dec, stop_outers = opt[5], opt[6], opt[7], opt[8], opt[9], int(opt[10])
    stop_stall = int(opt[11])
    rows, nv = kinds.shape[0], x.shape[0]
    lam = np.zeros(rows)
    # buffers: the evaluation's state (its prefix slice, constant without stable DOFs, computed
    # once), and two outputs, the accepted point's and the trial's (swapped on acceptance)
    st = new_state(T, model, objectives, n_groups, queries)
    s0 = 1 if nv == T * n else 0
    out, trial = _new_out(rows, nv, n_triplets), _new_out(rows, nv, n_triplets)
    no_csr = (np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros(0))
    # each evaluation: _evaluate_into (no reference counts), then _finish only for coal or CSR; written
    # out at each call, as a helper (inlined or not) would count every array of its ~90 arguments.
    # The first from slice 0 (the prefix too); np.int64: a literal 0 would compile a second copy of it
    dense = n_triplets < 0
    nt, k = _evaluate_into(x, T, n, model, n_groups, objectives, queries, st, np.int64(0), out, dense)
    indptr, indices, data = no_csr if nt >= 0 and dense else _finish(T, n, model, n_groups, objectives, st, out,
                                                                     n_triplets, nt, k, no_csr)
    r, J = out.r, out.Jd
    evals, damping, prev_violation, stall_ref, stall, start = 1, damping0, np.inf, np.inf, 0, 0
    stuck = stuck_penalty(r, J, indptr, indices, data, kinds, mu, n_triplets < 0) if shifts.shape[0] else 0.0
    if stuck > 0.0:
        F, given = merit(r, kinds, lam, mu), x
        F = F - ESCAPE_SHARE * stuck  # what a shifted start must reach
        for a in range(shifts.shape[0]):
            xa, inside = given.copy(), True
            for v in shift_vars:
                xa[v] += shifts[a]
                inside = inside and lo[v] <= xa[v] <= hi[v]
            if not inside or stop[0] != 0:
                continue
            nt, k = _evaluate_into(xa, T, n, model, n_groups, objectives, queries, st, s0, trial, dense)
            ip_a, ix_a, d_a = no_csr if nt >= 0 and dense else _finish(T, n, model, n_groups, objectives, st, trial,
                                                                       n_triplets, nt, k, no_csr)
            r_a, J_a = trial.r, trial.Jd
            evals += 1
            F_a = merit(r_a, kinds, lam, mu)
            if F_a <= F:
                x, r, J, F, indptr, indices, data = xa, r_a, J_a, F_a, ip_a, ix_a, d_a
                out, trial, start = trial, out, a + 1
    for _ in range(stop_outers):
        evals_before = evals
        F = merit(r, kinds, lam, mu)
        for _ in range(stop_inners):
            F_prev = F
            step, grad = _step(J, indptr, indices, data, r, kinds, lam, mu, x, lo, hi, damping, max_step, n_triplets)
            big = np.max(np.abs(step)) if nv else 0.0
            accepted = False
            for _try in range(STEP_TRIES):
                if evals >= stop_evals or big == 0 or stop[0] != 0:
                    break
                x_new = x + step
                nt, k = _evaluate_into(x_new, T, n, model, n_groups, objectives, queries, st, s0, trial, dense)
                ip_new, ix_new, d_new = no_csr if nt >= 0 and dense else _finish(
                    T, n, model, n_groups, objectives, st, trial, n_triplets, nt, k, no_csr)
                r_new, J_new = trial.r, trial.Jd
                evals += 1
                F_new = merit(r_new, kinds, lam, mu)
                if F_new <= F - 1e-4 * abs(grad @ step) or F_new < F - 1e-12:
                    x, r, J, F = x_new, r_new, J_new, F_new
                    indptr, indices, data = ip_new, ix_new, d_new
                    out, trial = trial, out
                    accepted = True
                    damping = max(damping * DAMPING_DOWN, 1e-4)
                    break
                damping *= DAMPING_UP
                step, grad = _step(J, indptr, indices, data, r, kinds, lam, mu, x, lo, hi, damping, max_step,
                                   n_triplets)
                big = np.max(np.abs(step)) if nv else 0.0
            if not accepted or big < stop_tol or evals >= stop_evals:
                break
            if F_prev - F < rel_dec * abs(F_prev):
                break
        violation = 0.0
        for i in range(rows):
            if r[i] != r[i]:  # NaN: never feasible (numba's max would drop it)
                violation = np.inf
            elif kinds[i] == 1:
                violation = max(violation, abs(r[i]))
            elif kinds[i] == 2:
                violation = max(violation, r[i])
        if violation <= FEASIBILITY_TOLERANCE or evals >= stop_evals or stop[0] != 0:
            break
        if evals == evals_before and mu >= mu_max:
            break
        if mu >= mu_max and evals - evals_before <= STALL_EVALS and violation > (1 - STALL_DECREASE) * stall_ref:
            stall += 1
        else:
            stall, stall_ref = 0, violation
        if stop_stall > 0 and stall >= stop_stall:
            break
        for i in range(rows):
            if kinds[i] != 0:
                lam[i] += 2 * mu * r[i]
                if kinds[i] == 2:
                    lam[i] = max(lam[i], 0.0)
                lam[i] = min(max(lam[i], -lam_max), lam_max)
        if violation > 0.25 * prev_violation:
            mu = min(mu * mu_inc, mu_max)
        prev_violation = violation
        damping = max(damping, damping0 * 0.1)
    return x, r, lam, mu, evals, residual_summary(r, kinds, lam, mu), start
