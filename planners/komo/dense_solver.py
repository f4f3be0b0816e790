"""``nlp``'s augmented-Lagrangian solver compiled whole for small dense KOMO problems: the same
outer and inner iterations, line search and multiplier updates as ``nlp._solve_once``, with the
evaluation (``kernels.evaluate_at``) inside the loop, so a single-configuration problem is one
call. Pairs without a closed-form distance (cylinders, penetrating boxes) are answered by coal
from inside the loop (numba's object mode, for the model in ``SOLVING.model``).
"""

from __future__ import annotations

import threading

import numpy as np
from numba import njit, objmode

from planners.kin.collision import answer_open_pairs
from planners.kin.model import KinState
from planners.komo.kernels import evaluate, evaluate_at
from planners.optim.kernels import gauss_newton_step, merit
from planners.optim.nlp import FEASIBILITY_TOLERANCE

SOLVING = threading.local()  # .model: the KinematicModel this thread solves (coal answers its open pairs)


def _answer_with_coal(R, p, dof_a, dof_o, vals, s, a, b, below, d, pa, pb, nrm, done) -> None:
    answer_open_pairs(KinState(SOLVING.model, R, p, dof_a, dof_o, vals), s, a, b, below, d, pa, pb, nrm, done)


@njit(cache=True)
def _evaluate(x, T, n, m_args, k_args, o_args, q_args, rows, nv):
    r, Jd = np.empty(rows), np.zeros((rows, nv))
    e = np.empty(0, np.int64)
    out = evaluate_at(x, m_args[0], T, n, m_args[1], m_args[2], m_args[3], m_args[4], m_args[5], m_args[6],
                      m_args[7], m_args[8], m_args[9], m_args[10], m_args[11], m_args[12], m_args[13],
                      o_args[0], o_args[1], o_args[2], o_args[3], o_args[4], o_args[5], o_args[6], o_args[7],
                      k_args[0], q_args[0], q_args[1], q_args[2], q_args[3], q_args[4], q_args[5], q_args[6],
                      q_args[7], q_args[8], q_args[9], q_args[10], q_args[11], q_args[12], q_args[13],
                      q_args[14], q_args[15], q_args[16], q_args[17], q_args[18], q_args[19], q_args[20],
                      q_args[21], q_args[22], q_args[23], r, Jd, e, e, np.empty(0))
    if out[0] < 0:  # some pairs need coal
        vals, R, p, dof_a, dof_o, s, a, b, g, const, below, d, pa, pb, nrm, done = out[1:]
        with objmode():
            _answer_with_coal(R, p, dof_a, dof_o, vals, s, a, b, below, d, pa, pb, nrm, done)
        evaluate(R, p, vals, m_args[1], m_args[12], dof_a, dof_o, m_args[13], n, T, o_args[0], o_args[1], o_args[2],
                 o_args[3], o_args[4], o_args[5], o_args[6], o_args[7], k_args[0], s, a, b, g, const, below, d, pa,
                 pb, nrm, r, Jd, e, e, np.empty(0))
    return r, Jd


@njit(cache=True)
def solve(x, lo, hi, kinds, opt, T, n, m_args, k_args, o_args, q_args):
    """Run the solver from x (within its bounds). opt: damping, stop_tolerance, lambda_max,
    stop_inners, stop_evals, mu_init, mu_inc, mu_max, max_step, inner_rel_decrease, stop_outers.
    Returns (x, r, lam, mu, evals)."""
    damping0, stop_tol, lam_max, stop_inners, stop_evals = opt[0], opt[1], opt[2], int(opt[3]), int(opt[4])
    mu, mu_inc, mu_max, max_step, rel_dec, stop_outers = opt[5], opt[6], opt[7], opt[8], opt[9], int(opt[10])
    rows, nv = kinds.shape[0], x.shape[0]
    lam = np.zeros(rows)
    r, J = _evaluate(x, T, n, m_args, k_args, o_args, q_args, rows, nv)
    evals, damping, prev_violation = 1, damping0, np.inf
    for _ in range(stop_outers):
        evals_before = evals
        F = merit(r, kinds, lam, mu)
        for _ in range(stop_inners):
            F_prev = F
            step, grad = gauss_newton_step(J, r, kinds, lam, mu, x, lo, hi, damping, max_step)
            big = np.max(np.abs(step)) if nv else 0.0
            accepted = False
            alpha = 1.0
            while evals < stop_evals and big > 0:
                r_new, J_new = _evaluate(x + alpha * step, T, n, m_args, k_args, o_args, q_args, rows, nv)
                evals += 1
                F_new = merit(r_new, kinds, lam, mu)
                if F_new <= F - 1e-4 * alpha * abs(grad @ step) or F_new < F - 1e-12:
                    x, r, J, F = x + alpha * step, r_new, J_new, F_new
                    accepted = True
                    damping = max(damping * 0.5, 1e-4)
                    break
                damping *= 4.0
                alpha *= 0.5
                if alpha < 1e-3:
                    break
            if not accepted or alpha * big < stop_tol or evals >= stop_evals:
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
        if violation <= FEASIBILITY_TOLERANCE or evals >= stop_evals:
            break
        if evals == evals_before and mu >= mu_max:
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
    return x, r, lam, mu, evals
