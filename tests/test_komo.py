import numpy as np
import pytest

from manip_env import scene_path
from planners import FS, JT, KOMO, OT, ST, Config
from planners.errors import InvalidArgumentError, NoDecisionVariablesError, UnknownNameError
from planners.kin.model import KinematicModel


@pytest.fixture(scope="module")
def C():
    C = Config()
    C.add_file(scene_path("panda_single"))
    C.add_frame("box").set_position([-0.25, 0.1, 1.0]).set_shape(ST.ssBox, size=[0.06, 0.06, 0.06, 0.005]) \
        .set_contact(1)
    return C


def komo(C, K=2.0, S=1, k=1):
    k_ = KOMO()
    k_.set_config(C)
    k_.set_timing(K, S, 1.0, k)
    return k_


@pytest.mark.parametrize("K, S, times, expected", [
    (2, 1, [1.0], [0]), (2, 1, [2.0], [1]), (2, 1, [], [0, 1]), (2, 1, [0.8, 1.0], [0]),
    (1, 50, [0.0, 0.2], list(range(10))), (1, 50, [0.8, 1.0], list(range(39, 50))), (1, 50, [1.0], [49]),
    (3, 4, [1.0, 2.0], [3, 4, 5, 6, 7]), (3, 4, [2.0, -1], list(range(7, 12))),
])
def test_time_to_slices(C, K, S, times, expected):
    assert komo(C, K, S).time_to_slices(times).tolist() == expected


def test_times_outside_phases_rejected(C):
    with pytest.raises(InvalidArgumentError, match="outside"):
        komo(C).time_to_slices([2.5])


def test_order_semantics_use_prefix(C):
    k = komo(C, 2, 1, 2)
    k.add_objective([1.0], FS.qItself, [], OT.sos, [1.0], None, 1)
    q0 = C.get_joint_state()
    x = np.concatenate([q0 + 0.1, q0 + 0.3])
    r, _ = k.evaluate(x)
    np.testing.assert_allclose(r, 0.1)  # slice 0 minus the prefix, over tau = 1


def test_matrix_scale_and_target(C):
    k = komo(C, 1, 1, 0)
    o = k.add_objective([], FS.position, ["l_gripper"], OT.eq, 2 * np.array([[1.0, 0, 0], [0, 1.0, 0]]), [0, 0.2, 0])
    r, J = k.evaluate(k._compile() and k._x)
    p = C.get_frame("l_gripper").get_position()
    np.testing.assert_allclose(r, 2 * (p[:2] - [0, 0.2]), atol=1e-12)
    assert o.rows == 2 and J.shape == (2, 7)


@pytest.mark.parametrize("call, error, match", [
    (lambda k: k.add_objective([], FS.position, ["nope"], OT.eq), UnknownNameError, "l_gripper"),
    (lambda k: k.add_objective([], "position", ["l_gripper"], OT.eq), UnknownNameError, "positionRel"),
    (lambda k: k.add_objective([], FS.position, ["l_gripper"], "eq"), UnknownNameError, "ineq"),
    (lambda k: k.add_objective([], FS.position, ["l_gripper", "box"], OT.eq), InvalidArgumentError, "takes 1"),
    (lambda k: k.add_objective([], FS.position, ["l_gripper"], OT.eq, [1, 2]), InvalidArgumentError, "dimension 3"),
    (lambda k: k.add_objective([], FS.position, ["l_gripper"], OT.eq, np.ones((2, 4))), InvalidArgumentError, "matrix"),
    (lambda k: k.add_objective([], FS.position, ["l_gripper"], OT.eq, [1], [np.nan, 0, 0]), InvalidArgumentError,
     "not finite"),
    (lambda k: k.add_objective([], FS.position, ["l_gripper"], OT.eq, [1], [0, 0]), InvalidArgumentError, "has 3"),
    (lambda k: k.add_objective([], FS.position, ["l_gripper"], OT.eq, [np.inf]), InvalidArgumentError, "not finite"),
    (lambda k: k.add_objective([], FS.distance, ["l_palm", "panda_link3"], OT.ineq), UnknownNameError, "shape"),
    (lambda k: k.add_objective([], FS.qItself, ["table"], OT.eq), UnknownNameError, "active joint"),
    (lambda k: k.set_timing(1, 0, 1.0, 1), InvalidArgumentError, "slices_per_phase"),
    (lambda k: k.set_timing(1, 1, 1.0, 3), InvalidArgumentError, "k_order"),
])
def test_bad_input_fails_at_construction(C, call, error, match):
    with pytest.raises(error, match=match):
        call(komo(C))


def test_no_decision_variables():
    C = Config()
    C.add_frame("a").set_shape(ST.sphere, [0.1])
    k = komo(C, 1, 1, 0)
    k.add_objective([], FS.position, ["a"], OT.sos)
    with pytest.raises(NoDecisionVariablesError):
        k.solve()


def test_infeasible_solve_reports_instead_of_raising(C):
    k = komo(C, 1, 1, 0)
    k.add_objective([], FS.position, ["l_gripper"], OT.eq, [1e1], [3.0, 0, 1.0])  # out of reach
    k.solve()
    assert not k.ret.feasible
    report = k.report()
    assert report[0]["name"].startswith("position['l_gripper']") and report[0]["violation"] > 1


def test_stable_frame_and_switch_sub_problem(C):
    k = komo(C, 2, 1, 1)
    k.add_frame_dof("obj_grasp", "l_gripper", JT.free, True, init_name="box")
    k.add_rigid_switch(1.0, ["obj_grasp", "box"])
    k.add_objective([1.0], FS.positionDiff, ["l_gripper", "box"], OT.eq, [1e1])
    k.add_objective([2.0], FS.position, ["box"], OT.eq, [1e1], [0.1, 0.3, 0.9])
    k.add_control_objective([], 1, 1e-1)
    k.solve()
    assert k.ret.feasible
    assert k.get_path().shape == (2, 7) and k._compile().m == 6
    C1, q0, q1 = k.get_sub_problem(1)
    C1.set_joint_state(q1)
    np.testing.assert_allclose(C1.get_frame("box").get_position(), [0.1, 0.3, 0.9], atol=2e-4)
    C0, _, _ = k.get_sub_problem(0)
    np.testing.assert_allclose(C0.get_frame("box").get_position(), [-0.25, 0.1, 1.0], atol=1e-9)


def test_the_cached_problem_follows_the_objectives(C):
    """A KOMO caches its compiled problem on the objectives' identities: objectives are immutable
    (their arrays read-only), and replacing one in the list re-plans with the new one."""
    import dataclasses

    k = komo(C, 1, 1, 1)
    k.add_objective([], FS.position, ["l_gripper"], OT.eq, [1e1], [0.3, 0.3, 1.0])
    k.add_control_objective([], 0, 1e-2)
    target = np.array([0.3, 0.3, 1.0])
    assert k.objectives[0].target is not target  # a copy: the caller's array stays writable
    with pytest.raises(ValueError, match="read-only"):
        k.objectives[0].target[0] = 0.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        k.objectives[0].order = 1
    k.solve()
    assert k.ret.feasible
    k.objectives[0] = dataclasses.replace(k.objectives[0], target=np.array([0.1, 0.4, 0.9]))
    k.solve()
    assert k.ret.feasible
    np.testing.assert_allclose(k.get_frame("l_gripper", 1.0).position, [0.1, 0.4, 0.9], atol=2e-3)


def test_a_second_fixed_end_replaces_the_first(C):
    """The fixed end is held by the variables' bounds, so fixing it again (re-planning the same
    motion to another end) rebuilds the cached problem: the solve ends at the new end, not the first."""
    k = komo(C, 1, 10, 2)
    k.add_control_objective([], 2, 1e-1)
    q0 = C.get_joint_state()
    k.fix_end(q0 + 0.2)
    k.solve()
    np.testing.assert_allclose(k.get_path()[-1], q0 + 0.2)
    k.fix_end(q0 - 0.1)
    k.solve()
    np.testing.assert_allclose(k.get_path()[-1], q0 - 0.1)
    assert k.ret.feasible


def _evaluate_as_numpy_does(k: KOMO, x: np.ndarray) -> np.ndarray:
    """The compiled residuals at x, after checking them and the Jacobian against the numpy reference's."""
    from planners import backend

    r, J = k.evaluate(x)
    with backend.numpy_reference():
        r_np, J_np = k.evaluate(x)
    np.testing.assert_allclose(r, r_np, atol=1e-10)
    np.testing.assert_allclose(J, J_np, atol=1e-10)
    return r


def test_problems_sharing_a_program_layout_keep_their_own_values(C):
    """Problems with the same objective shapes share the compiled program's layout (cached per
    model structure); each still gets its own targets, scales, joint limits and tau: the compiled
    residuals and Jacobian equal the numpy reference's for each."""
    programs = []
    for target, scale, duration in (([0.3, 0.3, 0.9], 1.0, 1.0), ([-0.1, 0.2, 1.1], 3.0, 2.0)):
        k = KOMO()
        k.set_config(C)
        k.set_timing(2, 1, duration, 1)
        k.add_objective([1.0], FS.position, ["l_gripper"], OT.eq, [scale], target)
        k.add_objective([], FS.jointLimits, [], OT.ineq, [scale])
        k.add_control_objective([], 1, 0.5 * scale)
        x = np.tile(C.get_joint_state(), 2) + np.linspace(-0.2, 0.2, 2 * len(C.get_joint_state()))
        _evaluate_as_numpy_does(k, x)
        programs.append(k._program())
    assert programs[0].arrays.o_int is programs[1].arrays.o_int  # one layout
    assert not np.array_equal(programs[0].arrays.tg_flat, programs[1].arrays.tg_flat)


def test_problems_whose_shapes_differ_in_size_share_the_layout_not_the_sizes(C):
    """A box of another size is the same model structure and program layout; its collision terms
    use its own size (the bounds that skip far pairs included): the compiled residuals and Jacobian
    equal the numpy reference's for each."""
    programs, dists = [], []
    near = C.get_frame("l_gripper").get_position() + [0.0, 0.0, 0.2]  # the big box reaches the hand
    for size, pos in (([0.06, 0.06, 0.06, 0.005], [-0.25, 0.1, 1.0]), ([0.3, 0.3, 0.3, 0.01], near)):
        D = C.copy()
        D.get_frame("box").set_shape(ST.ssBox, size=size).set_position(pos)
        k = KOMO()
        k.set_config(D)
        k.set_timing(1, 1, 1.0, 1)
        k.add_objective([], FS.accumulatedCollisions, [], OT.eq, [1e1])
        k.add_objective([1.0], FS.negDistance, ["l_palm", "box"], OT.ineq, [1e0], [-0.05])
        x = D.get_joint_state() + 0.1
        dists.append(_evaluate_as_numpy_does(k, x))
        programs.append(k._program())
    assert programs[0].arrays.o_int is programs[1].arrays.o_int  # one layout
    assert dists[0][0] == 0 and dists[1][0] > 0  # the big box collides with the hand, the small one not


def test_the_fixed_transforms_of_every_mode_are_link_forms_bit_for_bit(C):
    """``kin.kernels.mode_transforms`` (the compiled solve's fixed transforms, computed element by
    element) gives each mode's ``link_form`` transforms, which the numpy forward kinematics uses,
    bit for bit: three modes (two switches) with a moved frame's row replaced."""
    from planners.kin import kernels as kin_kernels

    D = C.copy()
    k = komo(D, K=3.0, S=1)
    k.add_rigid_switch(1.0, ["l_gripper", "box"])
    k.add_rigid_switch(2.0, ["table", "box"])
    k._compile()  # the model of the scene as it was: the moved one replaces rows of it
    D.get_frame("box").set_position([-0.2, 0.15, 0.95]).set_quaternion([0.9, 0.1, 0.0, 0.3])
    moved = KinematicModel(D, k.T, (), k.switches)
    assert len(moved._moved[0]) == 1 and len(moved.mode_parents) == 3
    jp, dof0, ndof = moved.joint_layout
    pre4, fix4 = kin_kernels.mode_transforms(moved._link_orders, moved._parents, *moved._base_rel, moved._switched,
                                             jp, dof0, ndof, moved.D, *moved._moved)
    for mi in range(3):
        pre, fix = moved._homogeneous(mi)  # link_form's, from the relative poses with the row replaced
        assert np.array_equal(pre4[mi], pre) and np.array_equal(fix4[mi], fix), mi


def test_the_compiled_solves_packed_inputs_unpack_to_the_kernels_model_objectives_and_queries(C):
    """``compiled_solver.solve`` takes the model's structure and the program's layout packed in a
    few buffers and the values apart; unpacked (with the fixed transforms computed from the
    relative poses and the moved frames' rows) they are, field by field and bit for bit, what
    ``KOMO._kernel_inputs`` builds for the other kernels: for a two-mode problem (a switch) with a
    distance objective, accumulated collisions and joint limits, after the box moved (a replaced row)."""
    from planners.komo import compiled_solver

    D = C.copy()
    D.add_frame("post").set_position([0.3, -0.2, 0.8]).set_shape(ST.capsule, [0.2, 0.03]).set_contact(1)
    for step in range(2):
        if step:
            D.get_frame("box").set_position([-0.2, 0.15, 0.95]).set_quaternion([0.9, 0.1, 0.0, 0.3])
        k = komo(D, K=2.0, S=2)
        k.add_objective([1.0, 2.0], FS.negDistance, ["l_palm", "post"], OT.ineq, [1.0], [-0.05])
        k.add_objective([], FS.accumulatedCollisions, [], OT.eq, [1e1])
        k.add_objective([], FS.jointLimits, [], OT.ineq, [1.0])
        k.add_objective([2.0], FS.positionDiff, ["l_gripper", "box"], OT.eq, [1e1])
        k.add_rigid_switch(1.0, ["l_gripper", "box"])
        problem = k._problem()
        assert problem.whole
        T, n, n_groups, n_triplets, *packed = problem.kernel_args
        unpacked = compiled_solver._unpack(*packed)
        M, prog = problem.model, problem.program
        assert len(M._moved[0]) == step  # the moved box: one replaced row
        model, queries = k._kernel_inputs(M, prog)
        for got, want in zip(unpacked, (model, prog.arrays, queries)):
            assert got._fields == want._fields
            for field, a, b in zip(want._fields, got, want):
                assert a.dtype == b.dtype and np.array_equal(a, b), field
