"""``nlp``'s augmented-Lagrangian solver compiled whole for small dense KOMO problems: the same
outer and inner iterations, line search and multiplier updates as ``nlp._solve_once``, with the
evaluation (``kernels.evaluate_at``) inside the loop, so a single-configuration problem is one
call. Pairs without a closed-form distance (cylinders, penetrating boxes) are answered by coal
from inside the loop (numba's object mode, for the model in ``SOLVING.model``).
"""

from __future__ import annotations

import threading
from typing import NamedTuple

import numpy as np
from numba import njit, objmode

from planners.kin.collision import answer_open_pairs
from planners.kin.model import KinState
from planners.komo.kernels import evaluate, evaluate_at
from planners.optim.kernels import gauss_newton_step, merit
from planners.optim.nlp import FEASIBILITY_TOLERANCE

SOLVING = threading.local()  # .model: the KinematicModel this thread solves (coal answers its open pairs)


class Model(NamedTuple):
    """The kinematic model as the kernels take it (``KOMO._kernel_inputs``)."""

    q0: np.ndarray  # the prefix state
    slice_mode: np.ndarray
    dof_kind: np.ndarray
    dof_axis: np.ndarray
    dof_joint: np.ndarray
    joint_dof0: np.ndarray
    joint_ndof: np.ndarray
    joint_order: np.ndarray
    joint_link: np.ndarray
    pre: np.ndarray
    frame_link: np.ndarray
    fix: np.ndarray
    anc: np.ndarray  # which DOFs move each frame, per mode
    dof_rot: np.ndarray


class Objectives(NamedTuple):
    """The compiled objectives (``KOMO._program().arrays``)."""

    o_int: np.ndarray
    o_float: np.ndarray
    sl_flat: np.ndarray
    sc_flat: np.ndarray
    tg_flat: np.ndarray
    cols_flat: np.ndarray
    lo_flat: np.ndarray
    hi_flat: np.ndarray


class PairQueries(NamedTuple):
    """Distance objectives, collision terms, collision pairs with box columns, and the shapes'
    closed-form parameters (``KOMO._kernel_inputs``)."""

    q_s: np.ndarray
    q_a: np.ndarray
    q_b: np.ndarray
    q_g: np.ndarray
    q_c: np.ndarray
    q_below: np.ndarray
    c_slices: np.ndarray
    c_ptr: np.ndarray
    c_g0: np.ndarray
    c_margin: np.ndarray
    radius: np.ndarray
    pair_ptr: np.ndarray
    pairs: np.ndarray
    box_ptr: np.ndarray
    box_col: np.ndarray
    box_frame: np.ndarray
    box_sign: np.ndarray
    box_half: np.ndarray
    box_rad: np.ndarray
    is_capsule: np.ndarray
    is_box: np.ndarray
    capsule: np.ndarray
    half: np.ndarray
    inflate: np.ndarray


def _answer_with_coal(R, p, dof_a, dof_o, vals, s, a, b, below, d, pa, pb, nrm, done) -> None:
    answer_open_pairs(KinState(SOLVING.model, R, p, dof_a, dof_o, vals), s, a, b, below, d, pa, pb, nrm, done)


@njit(cache=True)
def _evaluate(x, T, n, m, n_groups, o, q, rows, nv):
    r, Jd = np.empty(rows), np.zeros((rows, nv))
    e = np.empty(0, np.int64)
    out = evaluate_at(x, m.q0, T, n, m.slice_mode, m.dof_kind, m.dof_axis, m.dof_joint, m.joint_dof0, m.joint_ndof,
                      m.joint_order, m.joint_link, m.pre, m.frame_link, m.fix, m.anc, m.dof_rot,
                      o.o_int, o.o_float, o.sl_flat, o.sc_flat, o.tg_flat, o.cols_flat, o.lo_flat, o.hi_flat,
                      n_groups, q.q_s, q.q_a, q.q_b, q.q_g, q.q_c, q.q_below, q.c_slices, q.c_ptr, q.c_g0,
                      q.c_margin, q.radius, q.pair_ptr, q.pairs, q.box_ptr, q.box_col, q.box_frame, q.box_sign,
                      q.box_half, q.box_rad, q.is_capsule, q.is_box, q.capsule, q.half, q.inflate,
                      r, Jd, e, e, np.empty(0))
    if out[0] < 0:  # some pairs need coal
        vals, R, p, dof_a, dof_o, s, a, b, g, const, below, d, pa, pb, nrm, done = out[1:]
        with objmode():
            _answer_with_coal(R, p, dof_a, dof_o, vals, s, a, b, below, d, pa, pb, nrm, done)
        evaluate(R, p, vals, m.slice_mode, m.anc, dof_a, dof_o, m.dof_rot, n, T, o.o_int, o.o_float, o.sl_flat,
                 o.sc_flat, o.tg_flat, o.cols_flat, o.lo_flat, o.hi_flat, n_groups, s, a, b, g, const, below, d,
                 pa, pb, nrm, r, Jd, e, e, np.empty(0))
    return r, Jd


@njit(cache=True)
def solve(x, lo, hi, kinds, opt, T, n, model, n_groups, objectives, queries):
    """Run the solver from x (within its bounds). opt: damping, stop_tolerance, lambda_max,
    stop_inners, stop_evals, mu_init, mu_inc, mu_max, max_step, inner_rel_decrease, stop_outers.
    Returns (x, r, lam, mu, evals)."""
    damping0, stop_tol, lam_max, stop_inners, stop_evals = opt[0], opt[1], opt[2], int(opt[3]), int(opt[4])
    mu, mu_inc, mu_max, max_step, rel_dec, stop_outers = opt[5], opt[6], opt[7], opt[8], opt[9], int(opt[10])
    rows, nv = kinds.shape[0], x.shape[0]
    lam = np.zeros(rows)
    r, J = _evaluate(x, T, n, model, n_groups, objectives, queries, rows, nv)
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
                r_new, J_new = _evaluate(x + alpha * step, T, n, model, n_groups, objectives, queries, rows, nv)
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
