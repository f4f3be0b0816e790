import os

import numpy as np

from planners.optim.nlp import EQ, INEQ, SOS, SolverOptions, solve


class Quadratic:
    """min (x0-2)^2 + (x1-2)^2  s.t.  x0 + x1 = 1,  x0 <= ineq,  x1 <= bound."""

    kinds = np.array([SOS, SOS, EQ, INEQ])

    def __init__(self, ineq: float, bound: float) -> None:
        self.ineq = ineq
        self.bounds = (np.array([-np.inf, -np.inf]), np.array([np.inf, bound]))

    def evaluate(self, x):
        r = np.array([x[0] - 2, x[1] - 2, 10 * (x[0] + x[1] - 1), x[0] - self.ineq])
        J = np.array([[1.0, 0], [0, 1.0], [10.0, 10.0], [1.0, 0]])
        return r, J


def test_active_bound():
    ret = solve(Quadratic(ineq=0.9, bound=0.3), np.zeros(2))
    assert ret.feasible
    np.testing.assert_allclose(ret.x, [0.7, 0.3], atol=3e-4)


def test_active_inequality():
    ret = solve(Quadratic(ineq=0.2, bound=np.inf), np.zeros(2))
    assert ret.feasible
    np.testing.assert_allclose(ret.x, [0.2, 0.8], atol=3e-4)


def test_unconstrained_optimum_inside():
    ret = solve(Quadratic(ineq=0.9, bound=np.inf), np.zeros(2))
    assert ret.feasible
    np.testing.assert_allclose(ret.x, [0.5, 0.5], atol=3e-4)


class Infeasible:
    kinds = np.array([EQ, EQ])
    bounds = None

    def evaluate(self, x):
        return np.array([x[0] - 1, x[0] + 1]), np.array([[1.0], [1.0]])


def test_infeasible_returns_not_feasible():
    ret = solve(Infeasible(), np.zeros(1), SolverOptions(stop_evals=50))
    assert not ret.feasible and ret.eq > 1.9 and ret.evals <= 50


def test_compiled_solver_takes_the_python_solvers_steps(monkeypatch):
    """compiled_solver.solve (the whole solve in one kernel call, coal answering from object mode)
    takes the steps of nlp's Python loop: the same evaluations and the same solution, on a box
    grasp beside a cylinder post (cylinders need coal), on pick-and-place waypoints (dense
    Jacobians), on a 50-slice motion past the post (a banded one: our banded Cholesky against
    LAPACK's, equal to rounding) and on a top-box grasp whose start is stuck on two alignments
    (both go on from the same wrist-turned start)."""
    from manip_env import scene_path
    from planners import ST, Config, ManipulationModelling
    from planners.komo import komo

    C = Config()
    C.add_file(scene_path("panda_single"))
    C.add_frame("box").set_position([-0.25, 0.1, 1.0]).set_shape(ST.ssBox, size=[0.06, 0.06, 0.06, 0.005]).set_contact(1)
    C.add_frame("post").set_position([-0.25, 0.1, 0.8]).set_shape(ST.cylinder, [0.3, 0.03]).set_contact(1)  # no closed form
    qb = np.array([1.0, 0.5, -1.0, -2.0, 0.5, 1.5, 0.3])
    problems = [lambda m: (m.setup_inverse_kinematics(C), m.bias(1.0, qb, 1.0), m.grasp_box(1.0, "l_gripper", "box", "l_palm", "x")),
                lambda m: (m.setup_pick_and_place_waypoints(C, "l_gripper", "box"), m.grasp_box(1.0, "l_gripper", "box", "l_palm", "y"),
                           m.place_box(2.0, "box", "table", "l_palm", "z")),
                lambda m: (m.setup_point_to_point_motion(C, qb), m.retract([0.0, 0.2], "l_gripper"))]
    stuck = Config()  # the top-box cell's state before its 'yx' grasp: a start stuck on two alignments
    stuck.add_file(scene_path("panda_single"))
    stuck.add_frame("box").set_position([-0.25, 0.1, 1.0]).set_shape(ST.ssBox, size=[0.06, 0.06, 0.06, 0.005]).set_contact(1)
    for orientation in ["xy", "xz"]:
        m = ManipulationModelling()
        m.setup_inverse_kinematics(stuck)
        m.grasp_top_box(1.0, "l_gripper", "box", orientation)
        stuck.set_joint_state(m.solve()[0])
    problems.append(lambda m: (m.setup_inverse_kinematics(stuck), m.grasp_top_box(1.0, "l_gripper", "box", "yx")))
    coal_calls = []
    answer = komo.compiled_solver.answer_open_pairs
    compiled_solves = []
    solve_compiled = komo._Problem.solve_compiled

    def solve(build, compiled: bool):
        man = ManipulationModelling()
        build(man)
        with monkeypatch.context() as mp:
            if compiled:  # counts the solves the kernel finished
                mp.setattr(komo._Problem, "solve_compiled",
                           lambda self, *a: compiled_solves.append(out := solve_compiled(self, *a)) or out)
            else:  # nlp's Python loop
                mp.setattr(komo._Problem, "solve_compiled", lambda self, *a: None)
            mp.setattr(komo.compiled_solver, "answer_open_pairs", lambda *a: coal_calls.append(compiled) or answer(*a))
            man.solve()
        return man.ret.evals, man.komo._x.copy(), man.feasible, man.ret.start

    sizes = []
    for build in problems:
        (ev_c, x_c, f_c, s_c), (ev_p, x_p, f_p, s_p) = solve(build, True), solve(build, False)
        assert ev_c == ev_p and f_c == f_p and s_c == s_p
        np.testing.assert_allclose(x_c, x_p, atol=1e-8)
        sizes.append(len(x_c))
    assert s_c > 0 and f_c  # the stuck start went on from a wrist turn, feasible
    assert 350 in sizes and compiled_solves and all(out is not None for out in compiled_solves)
    assert any(coal_calls)  # the object-mode path ran


def test_a_first_inner_loop_that_leaves_the_violation_sets_no_multipliers(monkeypatch):
    """The top-box cell's 'yx' grasp from its 'xz' grasp starts with a scalar product at ~1 that
    must be 0, where its gradient vanishes: the first inner loop hardly moves it. Multipliers set
    from there (2 mu h, as large as the penalty) drive the product past 0 to -1 and cost outer
    iterations; the solver raises the penalty instead (``kernels.FIRST_PROGRESS``): feasible
    both ways, in far fewer evaluations. The same in the compiled solver and nlp's Python loop."""
    from manip_env import scene_path
    from planners import ST, Config, ManipulationModelling
    from planners.komo import komo
    from planners.optim import nlp

    C = Config()
    C.add_file(scene_path("panda_single"))
    C.add_frame("box").set_position([-0.25, 0.1, 1.0]).set_shape(ST.ssBox, size=[0.06, 0.06, 0.06, 0.005]).set_contact(1)

    def grasp(orientation: str) -> ManipulationModelling:
        m = ManipulationModelling()
        m.setup_inverse_kinematics(C)
        m.grasp_top_box(1.0, "l_gripper", "box", orientation)
        m.solve()
        return m

    for orientation in ["xy", "xz"]:
        C.set_joint_state(grasp(orientation).path[0])
    compiled = grasp("yx")
    monkeypatch.setattr(komo._Problem, "solve_compiled", lambda self, *a: None)  # nlp's Python loop
    python = grasp("yx")
    monkeypatch.setattr(nlp, "FIRST_PROGRESS", np.inf)  # multipliers after every outer iteration
    always = grasp("yx")
    assert compiled.feasible and python.feasible and always.feasible
    assert compiled.ret.evals == python.ret.evals <= 10 < 15 <= always.ret.evals


def test_banded_cholesky_solves_as_lapack():
    """optim.kernels.banded_cholesky_solve: scipy's solveh_banded's answers on random banded
    positive definite systems, and LinAlgError on an indefinite one."""
    import pytest
    import scipy.linalg

    from planners.optim.kernels import banded_cholesky_solve

    rng = np.random.default_rng(3)
    for n, u in ((1, 0), (7, 0), (30, 3), (60, 20)):
        A = np.triu(np.tril(rng.normal(size=(n, n)), u), -u)
        H = A @ A.T + 0.1 * np.eye(n)  # bandwidth 2u: keep u of it
        H = np.triu(np.tril(H, u), -u) + 2 * u * np.eye(n)
        ab = np.zeros((u + 1, n))
        for i in range(n):
            for j in range(i, min(n, i + u + 1)):
                ab[u + i - j, j] = H[i, j]
        b = rng.normal(size=n)
        np.testing.assert_allclose(banded_cholesky_solve(ab, b), scipy.linalg.solveh_banded(ab, b), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(H @ banded_cholesky_solve(ab, b), b, atol=1e-9)
    with pytest.raises(np.linalg.LinAlgError):
        banded_cholesky_solve(np.array([[0.0, 1.0, 1.0], [1.0, -1.0, 1.0]]), np.ones(3))


def test_the_dense_step_kernel_takes_the_numpy_step():
    """optim.kernels.gauss_newton_step (loops over the nonzeros up to SMALL_DENSE variables or for
    sparse rows, BLAS for dense ones; a Cholesky up to CHOLESKY_MAX variables, LAPACK above)
    against nlp's numpy step: inactive inequalities, variables at a bound that the gradient pushes
    outward (fixed) and the step cap included."""
    from planners.optim import kernels, nlp

    rng = np.random.default_rng(5)
    cases = [(nv, False) for nv in (1, 7, kernels.SMALL_DENSE, kernels.SMALL_DENSE + 1, 28, kernels.CHOLESKY_MAX + 2)]
    for nv, sparse in cases + [(20, True), (kernels.CHOLESKY_MAX + 2, True)]:
        R = 3 * nv + 2
        J, r = rng.normal(size=(R, nv)), rng.normal(size=R)
        if sparse:  # each row touches 4 columns (a waypoint problem's rows: one slice's joints)
            J *= np.array([np.isin(np.arange(nv), rng.choice(nv, 4, replace=False)) for _ in range(R)])
        kinds = rng.integers(0, 3, R).astype(np.int64)
        lam = np.where(kinds == 0, 0.0, rng.normal(size=R))
        lo, hi = -np.ones(nv), np.ones(nv)
        x = rng.uniform(-1, 1, nv)
        x[0] = lo[0]  # at a bound
        work = kernels.new_step_work(R, nv)  # one solve's buffers, reused by both steps
        for max_step in (10.0, 0.05):
            options = nlp.SolverOptions(max_step=max_step)
            merit = nlp._Merit(kinds, options)
            merit.lam, merit.mu = lam, 3.0
            step, grad = kernels.gauss_newton_step(J, r, kinds, lam, 3.0, x, lo, hi, 0.01, max_step, work)
            ref_step, ref_grad = nlp._step(J, r, merit, x, lo, hi, 0.01, options, False, kinds)
            np.testing.assert_allclose(grad, ref_grad, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(step, ref_step, rtol=1e-8, atol=1e-10)


def test_a_stalled_solve_ends_early_with_the_same_verdict(monkeypatch):
    """stop_stall ends a solve stuck at the penalty cap (an infeasible grasp: squeezing a box that
    lies on the table across its height puts a finger into the table) in fewer evaluations, with
    the same verdict and nearly the same violation; the compiled solver and nlp's Python loop
    stop at the same evaluation."""
    from planners import ManipulationModelling
    from planners.komo import komo

    C = _lying_box_scene()

    def solve(stall: int, compiled: bool = True):
        man = ManipulationModelling(options=SolverOptions(stop_stall=stall), wrist_turns=())
        man.setup_inverse_kinematics(C)
        man.grasp_box(1.0, "l_gripper", "box", "l_palm", "z")
        with monkeypatch.context() as mp:
            if not compiled:
                mp.setattr(komo._Problem, "solve_compiled", lambda self, *a: None)
            man.solve()
        return man.ret

    full, stalled, python = solve(0), solve(8), solve(8, compiled=False)
    assert not full.feasible and not stalled.feasible
    assert stalled.evals < full.evals
    assert stalled.max_eq + stalled.max_ineq <= 1.05 * (full.max_eq + full.max_ineq)
    assert python.evals == stalled.evals and np.allclose(python.x, stalled.x, atol=1e-9)


def test_starts_solved_in_parallel_give_the_sequential_answer(monkeypatch):
    """nlp.solve_starts runs the starts in threads (one per core) and returns what solving them
    one after the other returns: the same solutions, evaluations and verdicts, up to the first
    feasible start."""
    import threading

    from planners.komo import komo
    from planners.optim import nlp

    man = _lying_box_grasp()
    x0 = man.komo._x.copy() if man.komo.n_vars else None
    rng = np.random.default_rng(0)
    starts = [x0 + rng.normal(0, s, len(x0)) for s in (2.0, 2.0, 0.0, 0.1)]  # two far off, then the plain start
    problem = komo._Problem(man.komo)
    threads = set()
    solve_once = nlp._solve_once
    monkeypatch.setattr(nlp, "_solve_once", lambda *a: threads.add(threading.current_thread().name) or solve_once(*a))
    parallel = nlp.solve_starts(problem, starts, nlp.SolverOptions())
    # in the pool's threads (how many of its two take a start depends on the machine's load)
    assert threads and all(t.startswith("nlp-starts") for t in threads)
    monkeypatch.setattr(nlp.os, "cpu_count", lambda: 1)
    sequential = nlp.solve_starts(problem, starts, nlp.SolverOptions())
    assert [r.feasible for r in parallel] == [r.feasible for r in sequential] and parallel[-1].feasible
    assert len(parallel) < len(starts)  # none after the first feasible one
    for p, s in zip(parallel, sequential):
        assert p.evals == s.evals and np.array_equal(p.x, s.x)


def test_a_stopped_solve_ends_at_its_next_evaluation(monkeypatch):
    """A solve whose stop flag is set (solve_starts sets it for the starts after a feasible one)
    ends at its next evaluation, compiled or in nlp's loop; one stopped from another thread while
    it runs takes fewer evaluations than the whole solve."""
    import threading

    from planners import ManipulationModelling
    from planners.komo import komo
    from planners.optim import nlp

    man = ManipulationModelling(wrist_turns=())  # squeezing the lying box across its height: impossible
    man.setup_inverse_kinematics(_lying_box_scene())
    man.grasp_box(1.0, "l_gripper", "box", "l_palm", "z")
    x0 = man.komo._x.copy() if man.komo.n_vars else None
    problem = komo._Problem(man.komo)
    opt = nlp.SolverOptions(stop_stall=0)  # no stall test: the infeasible solve runs long
    full = nlp._solve_once(problem, x0, opt).evals
    assert full > 50
    assert nlp._solve_once(problem, x0, opt, np.ones(1, dtype=np.int64)).evals == 1
    with monkeypatch.context() as mp:
        mp.setattr(komo._Problem, "solve_compiled", lambda self, *a: None)
        assert nlp._solve_once(problem, x0, opt, np.ones(1, dtype=np.int64)).evals == 1
    # From another thread: set at once, as a whole solve takes ~2 ms, shorter than any sleep could be
    # trusted to be; on a loaded machine the worker may finish before the flag is set, so up to 20 tries.
    evals = []
    for _ in range(20):
        stop, out = np.zeros(1, dtype=np.int64), []
        worker = threading.Thread(target=lambda: out.append(nlp._solve_once(problem, x0, opt, stop)))
        worker.start()
        stop[0] = 1
        worker.join(timeout=60)
        assert out and 1 <= out[0].evals <= full
        evals.append(out[0].evals)
        if evals[-1] < full:
            break
    assert min(evals) < full, evals


def test_parallel_starts_work_in_a_forked_process():
    """A process forked after the thread pool was made (a rollout worker) makes its own: the
    parent's threads do not exist there, and waiting on them would hang."""
    import multiprocessing

    from planners.optim import nlp

    _ = _parallel_starts_feasible()  # the parent's pool exists now
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(1) as pool:
        assert pool.apply_async(_parallel_starts_feasible).get(timeout=120)
    assert os.getpid() in nlp._POOL


def _parallel_starts_feasible() -> bool:
    from planners.komo import komo
    from planners.optim import nlp

    man = _lying_box_grasp()
    x0 = man.komo._x.copy() if man.komo.n_vars else None
    rets = nlp.solve_starts(komo._Problem(man.komo), [x0 + 2.0, x0], nlp.SolverOptions())
    return bool(rets[-1].feasible)


def _lying_box_scene():
    """A long box lying on the table: squeezing it across its height ('z') is impossible."""
    from manip_env import scene_path
    from planners import ST, Config

    C = Config()
    C.add_file(scene_path("panda_single"))
    C.add_frame("box").set_position([0.0, 0.3, 0.68]).set_shape(ST.ssBox, size=[0.15, 0.06, 0.06, 0.005]).set_contact(1)
    return C


def _lying_box_grasp():
    """The feasible 'y' grasp of that box, set up, not solved."""
    from planners import ManipulationModelling

    man = ManipulationModelling()
    man.setup_inverse_kinematics(_lying_box_scene())
    man.grasp_box(1.0, "l_gripper", "box", "l_palm", "y")
    return man


class Arctan:
    """min atan(x)^2 from x = 3: the Gauss-Newton step (to -9.5) overshoots into a worse point."""

    kinds = np.array([SOS])
    bounds = None

    def evaluate(self, x):
        return np.arctan(x), np.array([[1.0 / (1.0 + x[0] ** 2)]])


def test_a_rejected_step_is_solved_again_with_more_damping():
    """Levenberg-Marquardt: a step that raises the merit is not taken; the step is solved again
    with the damping raised, which shortens it, until one is accepted (here the fourth)."""
    trials = []

    class Traced(Arctan):
        def evaluate(self, x):
            trials.append(float(x[0]))
            return super().evaluate(x)

    ret = solve(Traced(), np.array([3.0]), SolverOptions(max_step=100.0, damping=1e-4))
    assert abs(ret.x[0]) < 1e-3 and ret.evals < 20
    steps = np.array(trials[1:4]) - 3.0  # from x = 3: the undamped step overshoots, then shorter ones
    assert steps[0] < -12 and np.all(np.diff(np.abs(steps)) < 0) and np.all(steps < 0)
    assert abs(np.arctan(trials[4])) < abs(np.arctan(3.0))  # the accepted one lowers the merit
