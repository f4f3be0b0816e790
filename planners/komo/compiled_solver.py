"""``nlp``'s augmented-Lagrangian solver compiled whole for KOMO problems: the same outer and
inner iterations, damping and multiplier updates as ``nlp._solve_once``, with the evaluation
(``kernels.evaluate_into``, compiled without reference counts) inside the loop, so a solve is
one call: small problems with a dense Jacobian (single configurations, waypoints), and
trajectories whose normal matrix is banded (a CSR Jacobian, a banded Cholesky). Pairs without a
closed-form distance (cylinders, crossing capsules) are answered by coal from inside the loop
(numba's object mode, for the model in ``SOLVING.model``).
"""

from __future__ import annotations

import threading

import numpy as np
from numba import njit, objmode

from planners.buffers import carve
from planners.geom.narrowphase import PairQueries, pair_answers
from planners.kin.collision import answer_open_pairs
from planners.kin.kernels import mode_transforms
from planners.kin.model import KinState
from planners.komo.kernels import Model, Objectives, Out, State, evaluate, evaluate_into, new_state
from planners.optim.kernels import (
    DAMPING_DOWN,
    DAMPING_UP,
    ESCAPE_SHARE,
    FEASIBILITY_TOLERANCE,
    FIRST_PROGRESS,
    STALL_DECREASE,
    STALL_EVALS,
    STEP_TRIES,
    banded_gauss_newton_step,
    gauss_newton_step,
    inside_bounds,
    largest_abs,
    merit,
    new_step_work,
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
def _step(J, indptr, indices, data, r, kinds, lam, mu, x, lo, hi, damping, max_step, n_triplets, work):
    """The damped Gauss-Newton step and gradient: dense (n_triplets < 0; in work) or banded (CSR)."""
    if n_triplets < 0:
        return gauss_newton_step(J, r, kinds, lam, mu, x, lo, hi, damping, max_step, work)
    return banded_gauss_newton_step(indptr, indices, data, r, kinds, lam, mu, x, lo, hi, damping, max_step)


def pack(ints: list, floats: list, bools: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """int64, float64 and bool arrays (of at most 4 dimensions) in one buffer of each type, as
    ``_view*`` read them back: the int buffer starts with the count of arrays and, for each in
    the order ints, floats, bools, its offset into its buffer and its shape padded with ones to
    4 dimensions. A call unboxes one array per buffer (each array costs ~0.4 us in a cold cache)."""
    arrays = [*ints, *floats, *bools]
    head = 1 + 5 * len(arrays)
    directory, offsets = [len(arrays)], [head, 0, 0]
    for kind, group in enumerate((ints, floats, bools)):
        for a in group:
            directory += [offsets[kind], *a.shape, *(1,) * (4 - a.ndim)]
            offsets[kind] += a.size
    return (np.concatenate([np.array(directory, dtype=np.int64)] + [a.ravel() for a in ints]).astype(np.int64),
            np.concatenate([np.zeros(0)] + [a.ravel() for a in floats]).astype(float),
            np.concatenate([np.zeros(0, dtype=bool)] + [a.ravel() for a in bools]).astype(bool))


@njit(cache=True, inline="always")
def _view1(buf, d, k):
    """Array k of a ``pack`` (d: its int buffer) in buf, 1-D (a view)."""
    e = 1 + 5 * k
    return carve(buf, d[e], (d[e + 1],))


@njit(cache=True, inline="always")
def _view2(buf, d, k):
    e = 1 + 5 * k
    return carve(buf, d[e], (d[e + 1], d[e + 2]))


@njit(cache=True, inline="always")
def _view3(buf, d, k):
    e = 1 + 5 * k
    return carve(buf, d[e], (d[e + 1], d[e + 2], d[e + 3]))


def pack_structure(model: Model, queries: PairQueries, modes: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What a model's structure and shape sizes fix of ``solve``'s inputs, as ``pack`` (the
    order ``_unpack`` reads); modes: the link orders, parents, switched frames and joint
    positions that ``kin.kernels.mode_transforms`` takes."""
    m, q = model, queries
    return pack([m.slice_mode, m.dof_kind, m.dof_joint, m.joint_dof0, m.joint_ndof, m.joint_order, m.joint_link,
                 m.frame_link, q.pair_ptr, q.pairs, q.box_ptr, q.box_col, q.box_frame, *modes],
                [m.dof_axis, q.radius, q.box_sign, q.box_half, q.box_rad, q.capsule, q.half, q.inflate],
                [m.anc, m.dof_rot, q.is_capsule, q.is_box])


def pack_layout(objectives: Objectives, distance_queries: tuple, collisions: tuple,
                value_sizes: tuple) -> tuple[np.ndarray, np.ndarray]:
    """What a program's layout fixes of ``solve``'s inputs, as ``pack``: the objective table, slices
    and joint columns, the distance queries (``PairQueries``' q_*), the accumulated collisions'
    slices, offsets and first groups, and the lengths of the scales, targets and limits."""
    o, q = objectives, distance_queries
    ints, floats, _ = pack([o.o_int, o.sl_flat, o.cols_flat, *q[:4], *collisions[:3],
                            np.array(value_sizes, dtype=np.int64)], list(q[4:6]), [])
    return ints, floats


@njit(cache=True, inline="always")
def _unpack(si, sf, sb, li, lf, q0, rel_R, rel_p, moved, moved_poses, o_float, values, c_margin):
    """``kernels.Model``, ``kernels.Objectives`` and ``narrowphase.PairQueries`` from the packed
    structure (si, sf, sb: ``pack_structure``), layout (li, lf: ``pack_layout``) and the values
    (the fixed transforms from the relative poses, as ``KinematicModel._transforms``)."""
    dof_kind, joint_dof0, joint_ndof = _view1(si, si, 1), _view1(si, si, 3), _view1(si, si, 4)
    pre, fix = mode_transforms(_view2(si, si, 13), _view2(si, si, 14), rel_R, rel_p, _view1(si, si, 15),
                               _view1(si, si, 16), joint_dof0, joint_ndof, dof_kind.shape[0], moved, moved_poses)
    model = Model(q0, _view1(si, si, 0), dof_kind, _view2(sf, si, 17), _view1(si, si, 2), joint_dof0, joint_ndof,
                  _view2(si, si, 5), _view2(si, si, 6), pre, _view2(si, si, 7), fix, _view3(sb, si, 25),
                  _view1(sb, si, 26))
    sizes = _view1(li, li, 10)
    n_sc, n_tg, n_lim = sizes[0], sizes[1], sizes[2]
    n_hi = values.shape[0] - n_sc - n_tg - n_lim
    objectives = Objectives(_view2(li, li, 0), o_float, _view1(li, li, 1), carve(values, 0, (n_sc,)),
                            carve(values, n_sc, (n_tg,)), _view1(li, li, 2), carve(values, n_sc + n_tg, (n_lim,)),
                            carve(values, n_sc + n_tg + n_lim, (n_hi,)))
    queries = PairQueries(_view1(li, li, 3), _view1(li, li, 4), _view1(li, li, 5), _view1(li, li, 6),
                          _view1(lf, li, 11), _view1(lf, li, 12), _view1(li, li, 7), _view1(li, li, 8),
                          _view1(li, li, 9), c_margin, _view1(sf, si, 18), _view1(si, si, 8), _view2(si, si, 9),
                          _view1(si, si, 10), _view1(si, si, 11), _view1(si, si, 12), _view1(sf, si, 19),
                          _view2(sf, si, 20), _view1(sf, si, 21), _view1(sb, si, 27), _view1(sb, si, 28),
                          _view2(sf, si, 22), _view2(sf, si, 23), _view1(sf, si, 24))
    return model, objectives, queries


@njit(cache=True)
def _violation(r, kinds):
    """The largest violation of the equalities (kinds 1) and inequalities (2); inf where a residual is NaN."""
    violation = 0.0
    for i in range(r.shape[0]):
        if r[i] != r[i]:  # NaN: never feasible (numba's max would drop it)
            violation = np.inf
        elif kinds[i] == 1:
            violation = max(violation, abs(r[i]))
        elif kinds[i] == 2:
            violation = max(violation, r[i])
    return violation


@njit(cache=True, nogil=True)
def solve(x0, lo, hi, kinds, opt, T, n, n_groups, n_triplets, si, sf, sb, li, lf, q0, rel_R, rel_p, moved, moved_poses,
          o_float, values, c_margin, stop, shift_vars, shifts, clearance, result):
    """Run the solver from x0 moved at least ``clearance`` inside its bounds (``nlp.inside``; 0:
    clipped to them); si, sf, sb: the model's structure packed (``pack_structure``), li, lf: the
    program's layout (``pack_layout``), then the values: the prefix state q0, the frames' relative
    poses with the rows of moved frames (``KinematicModel``'s ``_base_rel`` and ``_moved``: the
    fixed transforms are computed here, one call less from Python), the objectives' 1 / tau^order,
    their scales, targets and limits in one buffer, and the collision margins (few arrays: the
    dispatcher types and unboxes each array of a call, and after a MuJoCo check a call of 54
    arrays took ~31 us, one of 16 ~14); n_triplets:
    the most Jacobian entries of a banded problem, or -1 for a dense Jacobian. A banded step that
    cannot be factored raises LinAlgError, as a singular dense one does. stop [1]: set by another
    thread, the solve ends at its next evaluation (its result is not wanted). opt: damping,
    stop_tolerance, lambda_max, stop_inners, stop_evals, mu_init, mu_inc, mu_max, max_step,
    inner_rel_decrease, stop_outers, stop_stall. shift_vars, shifts [k]: other starts, x with the
    variables shift_vars all shifted by each of shifts (those that stay within the bounds),
    evaluated where x is stuck on an equality (``optim.kernels.stuck_penalty``): the solve goes on
    from the one of lowest merit if that is below x's by ESCAPE_SHARE of the stuck rows' penalty.
    Writes into result [nv + 8]: x, evals, the start it went on from (0 for x, i for the shift
    shifts[i - 1]) and the residuals' summary as ``optim.kernels.residual_summary`` gives it (6);
    returns nothing (boxing a returned array and tuple cost ~7 us in a cold cache)."""
    model, objectives, queries = _unpack(si, sf, sb, li, lf, q0, rel_R, rel_p, moved, moved_poses, o_float, values,
                                         c_margin)
    damping0, stop_tol, lam_max, stop_inners, stop_evals = opt[0], opt[1], opt[2], int(opt[3]), int(opt[4])
    mu, mu_inc, mu_max, max_step, rel_dec, stop_outers = opt[5], opt[6], opt[7], opt[8], opt[9], int(opt[10])
    stop_stall = int(opt[11])
    x = inside_bounds(x0, lo, hi, clearance)
    rows, nv = kinds.shape[0], x.shape[0]
    lam = np.zeros(rows)
    # buffers: the evaluation's state (its prefix slice, constant without stable DOFs, computed
    # once), and two outputs, the accepted point's and the trial's (swapped on acceptance)
    st = new_state(T, model, objectives, n_groups, queries)
    s0 = 1 if nv == T * n else 0
    out, trial = _new_out(rows, nv, n_triplets), _new_out(rows, nv, n_triplets)
    work = new_step_work(rows, nv) if n_triplets < 0 else new_step_work(0, 0)  # the dense steps' buffers
    x_new = np.empty(nv)  # the trial point (swapped with x on acceptance)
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
    wait = stuck > 0.0  # a stuck start: no multipliers before progress (FIRST_PROGRESS)
    for _ in range(stop_outers):
        evals_before = evals
        start_violation = _violation(r, kinds) if wait else 0.0
        F = merit(r, kinds, lam, mu)
        for _ in range(stop_inners):
            F_prev = F
            step, grad = _step(J, indptr, indices, data, r, kinds, lam, mu, x, lo, hi, damping, max_step, n_triplets,
                               work)
            big = largest_abs(step)
            accepted = False
            for _try in range(STEP_TRIES):
                if evals >= stop_evals or big == 0 or stop[0] != 0:
                    break
                for j in range(nv):
                    x_new[j] = x[j] + step[j]
                nt, k = _evaluate_into(x_new, T, n, model, n_groups, objectives, queries, st, s0, trial, dense)
                ip_new, ix_new, d_new = no_csr if nt >= 0 and dense else _finish(
                    T, n, model, n_groups, objectives, st, trial, n_triplets, nt, k, no_csr)
                r_new, J_new = trial.r, trial.Jd
                evals += 1
                F_new = merit(r_new, kinds, lam, mu)
                if F_new <= F - 1e-4 * abs(grad @ step) or F_new < F - 1e-12:
                    x, x_new, r, J, F = x_new, x, r_new, J_new, F_new
                    indptr, indices, data = ip_new, ix_new, d_new
                    out, trial = trial, out
                    accepted = True
                    damping = max(damping * DAMPING_DOWN, 1e-4)
                    break
                damping *= DAMPING_UP
                step, grad = _step(J, indptr, indices, data, r, kinds, lam, mu, x, lo, hi, damping, max_step,
                                   n_triplets, work)
                big = largest_abs(step)
            if not accepted or big < stop_tol or evals >= stop_evals:
                break
            if F_prev - F < rel_dec * abs(F_prev):
                break
        violation = _violation(r, kinds)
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
        if not wait or violation <= FIRST_PROGRESS * start_violation:
            wait = False
            for i in range(rows):
                if kinds[i] != 0:
                    lam[i] += 2 * mu * r[i]
                    if kinds[i] == 2:
                        lam[i] = max(lam[i], 0.0)
                    lam[i] = min(max(lam[i], -lam_max), lam_max)
            if violation > 0.25 * prev_violation:
                mu = min(mu * mu_inc, mu_max)
        else:
            mu = min(mu * mu_inc, mu_max)
        prev_violation = violation
        damping = max(damping, damping0 * 0.1)
    summary = residual_summary(r, kinds, lam, mu)
    for j in range(nv):
        result[j] = x[j]
    result[nv], result[nv + 1] = evals, start
    for j in range(6):
        result[nv + 2 + j] = summary[j]
