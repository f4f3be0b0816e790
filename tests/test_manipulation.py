"""The seed's cells as tests (fixed seeds), each solution checked independently in MuJoCo."""

import numpy as np
import pytest

from manip_env import ObjectSpec, scene_path
from manip_env.scene import penetrations
from planners import FS, JT, OT, ST, Config, ManipulationModelling
from planners.errors import InvalidArgumentError, UnknownNameError

GRIPPER, PALM, BOX, TABLE = "l_gripper", "l_palm", "box", "table"
LO = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
HI = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])


@pytest.fixture
def C():
    C = Config()
    C.add_file(scene_path("panda_single"))
    C.add_frame(BOX).set_position([-0.25, 0.1, 1.0]).set_shape(ST.ssBox, size=[0.06, 0.06, 0.06, 0.005]).set_contact(1)
    C.add_frame("capsule").set_shape(ST.capsule, [0.2, 0.02]).set_position([0.25, 0.1, 1.0]).set_contact(1)
    return C


def independent_check(C, q, squeeze=True):
    """Joint limits, no robot penetration beyond 1 mm in MuJoCo, TCP between the box faces."""
    assert np.all(q >= LO - 1e-6) and np.all(q <= HI + 1e-6)
    C = C.copy()
    C.set_joint_state(q)
    b, c = C.get_frame(BOX), C.get_frame("capsule")
    objects = (ObjectSpec(BOX, "box", tuple(b.get_size()[:3]), tuple(b.get_position()), tuple(b.get_quaternion())),
               ObjectSpec("capsule", "capsule", tuple(c.get_size()), tuple(c.get_position()), tuple(c.get_quaternion())))
    assert penetrations(q, objects) == []
    if squeeze:
        Rb, pb = C.eval_frame(BOX)
        Rg, pg = C.eval_frame(GRIPPER)
        rel = Rb.T @ (pg - pb)
        axis = int(np.argmax(np.abs(Rb.T @ Rg[:, 0])))
        assert abs(abs(Rb[:, axis] @ Rg[:, 0]) - 1) < 2e-3 and abs(rel[axis]) < 2e-3
        assert np.all(np.abs(rel) <= b.get_size()[:3] / 2 + 1e-3)


@pytest.mark.parametrize("direction", ["xy", "xz", "yx", "yz", "zx", "zy"])
def test_grasp_top_box(C, direction):
    man = ManipulationModelling()
    man.setup_inverse_kinematics(C)
    man.grasp_top_box(1.0, GRIPPER, BOX, direction)
    pose = man.solve()
    assert man.feasible, man.report()
    independent_check(C, pose[0])
    np.testing.assert_allclose(C.copy().set_joint_state(pose[0]).get_frame(GRIPPER).get_position(),
                               C.get_frame(BOX).get_position(), atol=2e-3)


@pytest.mark.parametrize("direction", ["x", "y", "z"])
def test_grasp_box_with_bias(C, direction):
    rng = np.random.default_rng(7)
    for _ in range(3):
        man = ManipulationModelling()
        man.setup_inverse_kinematics(C)
        man.bias(1.0, LO + rng.uniform(1, 7) % (HI - LO), 1e0)
        man.grasp_box(1.0, GRIPPER, BOX, PALM, direction, margin=0.02)
        pose = man.solve()
        assert man.feasible, man.report()
        independent_check(C, pose[0])


@pytest.mark.parametrize("direction", ["x", "y", "z"])
def test_a_box_side_shorter_than_twice_the_margin_is_grasped_at_its_middle(C, direction):
    """rai's bound (half the side minus the margin) leaves no room on a 3 cm side with the 2 cm
    margin: the grasp goes to the middle of that side instead of being infeasible."""
    C.get_frame(BOX).set_shape(ST.ssBox, size=[0.03, 0.035, 0.06, 0.005])
    man = ManipulationModelling()
    man.setup_inverse_kinematics(C)
    man.grasp_box(1.0, GRIPPER, BOX, PALM, direction, margin=0.02)
    pose = man.solve()
    assert man.feasible, man.report()
    independent_check(C, pose[0])
    C2 = C.copy().set_joint_state(pose[0])
    Rb, pb = C2.eval_frame(BOX)
    tcp = Rb.T @ (C2.eval_frame(GRIPPER)[1] - pb)
    thin = [i for i, side in enumerate([0.03, 0.035, 0.06]) if side < 0.04]
    assert np.all(np.abs(tcp[thin]) < 2e-3), tcp  # at the middle of every side shorter than 4 cm


def test_grasp_cylinder(C):
    man = ManipulationModelling()
    man.setup_inverse_kinematics(C)
    man.grasp_cylinder(1.0, GRIPPER, "capsule", PALM)
    pose = man.solve()
    assert man.feasible
    independent_check(C, pose[0], squeeze=False)
    C2 = C.copy().set_joint_state(pose[0])
    Rc, pc = C2.eval_frame("capsule")
    Rg, pg = C2.eval_frame(GRIPPER)
    assert abs(Rg[:, 0] @ Rc[:, 2]) < 2e-3  # fingers squeeze normal to the axis
    assert np.linalg.norm((Rc.T @ (pg - pc))[:2]) < 2e-3  # TCP on the axis


def test_pick_and_place_waypoints_and_motions(C):
    man = ManipulationModelling()
    man.setup_pick_and_place_waypoints(C, GRIPPER, BOX)
    man.grasp_box(1.0, GRIPPER, BOX, PALM, "y")
    man.place_box(2.0, BOX, TABLE, PALM, "z")
    man.target_relative_xy_position(2.0, BOX, TABLE, [0.1, 0.2])
    q = man.solve()
    assert man.feasible, man.report()
    independent_check(C, q[0])
    C2 = C.copy()
    C2.set_joint_state(q[0])
    C2.attach(GRIPPER, BOX)
    C2.set_joint_state(q[1])
    box = C2.get_frame(BOX)
    np.testing.assert_allclose(box.get_position(), [0.1, 0.2, 0.65 + 0.03], atol=2e-3)
    assert abs(box.get_rotation_matrix()[2, 2]) > 0.999
    m2 = man.sub_motion(0)
    m2.retract([0.0, 0.2], GRIPPER)
    m2.approach([0.8, 1.0], GRIPPER)
    path = m2.solve()
    assert m2.feasible and path.shape == (50, 7)
    np.testing.assert_allclose(path[-1], q[0], atol=2e-3)
    for qt in path[::7]:
        independent_check(C, qt, squeeze=False)
    m3 = man.sub_motion(1)
    m3.no_collisions([], [TABLE, BOX], 0.0)
    path = m3.solve()
    assert m3.feasible
    np.testing.assert_allclose(path[-1], q[1], atol=2e-3)


def test_point_to_point_retract(C):
    man = ManipulationModelling()
    man.setup_inverse_kinematics(C)
    man.grasp_box(1.0, GRIPPER, BOX, PALM, "x")
    pose = man.solve()
    motion = ManipulationModelling()
    motion.setup_point_to_point_motion(C, pose[0])
    motion.retract([0.0, 0.2], GRIPPER)
    path = motion.solve()
    assert motion.feasible
    start = C.get_frame(GRIPPER)
    C2 = C.copy().set_joint_state(path[9])
    back = start.get_rotation_matrix().T @ (C2.get_frame(GRIPPER).get_position() - start.get_position())
    assert back[2] >= 0.03 - 1e-3  # moved back along the gripper's z by the retract distance


def test_push_waypoints_and_pushing_motion():
    """The seed's random pushes (its box on its table spot, targets within 20 cm): most succeed."""
    C = Config()
    C.add_file(scene_path("panda_single"))
    C.add_frame(BOX, TABLE).set_joint(JT.rigid).set_shape(ST.ssBox, [0.15, 0.06, 0.06, 0.005]) \
        .set_relative_position([0.0, 0.245, 0.095]).set_contact(1)
    C.get_frame("l_panda_finger_joint1").set_joint_state([0.0])
    rng = np.random.default_rng(3)
    solved = 0
    for _ in range(5):
        man = ManipulationModelling()
        man.setup_pick_and_place_waypoints(C, GRIPPER, BOX, 1e-1, accumulated_collisions=False)
        helper = man.straight_push([1.0, 2.0], BOX, GRIPPER, TABLE)
        target = 0.4 * rng.random(3) - 0.2 + np.array([0.0, 0.3, 0.0])
        man.komo.add_objective([2.0], FS.position, [BOX], OT.eq, 1e1 * np.array([[1, 0, 0], [0, 1, 0]]), target)
        man.solve()
        if not man.feasible:
            continue
        sub = man.sub_motion(1, accumulated_collisions=False)
        sub.komo.add_objective([], FS.positionRel, [GRIPPER, helper], OT.eq, 1e1 * np.array([[1, 0, 0], [0, 0, 1]]))
        path = sub.solve()
        if not sub.feasible:
            continue
        C2, _, _ = man.komo.get_sub_problem(1)
        C2.set_joint_state(path[-1])
        np.testing.assert_allclose(C2.get_frame(BOX).get_position()[:2], target[:2], atol=2e-3)
        solved += 1
    assert solved >= 3


def test_target_relative_xy_position_does_not_mutate(C):
    pos = [0.1, 0.2]
    man = ManipulationModelling()
    man.setup_pick_and_place_waypoints(C, GRIPPER, BOX)
    man.target_relative_xy_position(2.0, BOX, TABLE, pos)
    assert pos == [0.1, 0.2]


def test_bad_directions_list_valid(C):
    man = ManipulationModelling()
    man.setup_inverse_kinematics(C)
    with pytest.raises(UnknownNameError, match="'xz'"):
        man.grasp_top_box(1.0, GRIPPER, BOX, "xx")
    with pytest.raises(UnknownNameError, match="'yNeg'"):
        man.place_box(1.0, BOX, TABLE, PALM, "up")
    with pytest.raises(UnknownNameError, match="'y'"):
        man.grasp_box(1.0, GRIPPER, BOX, PALM, "w")
    with pytest.raises(UnknownNameError, match="l_gripper"):
        man.grasp_top_box(1.0, "hand", BOX, "xz")
    with pytest.raises(InvalidArgumentError, match="pairs"):
        man.no_collisions([], [BOX])


def test_stable_frame_rejects_unknown_parent(C):
    man = ManipulationModelling()
    man.setup_inverse_kinematics(C)
    with pytest.raises(UnknownNameError):
        man.add_stable_frame(JT.free, "nowhere", "g", init_frame=BOX)


def test_restarts_recover_a_grasp_next_to_an_obstacle():
    """A box beside the capsule: from the home posture the arm ends against the capsule. Starts
    with the wrist turned (the default) find a feasible grasp, and so do seeded restarts from
    perturbed starts without them; each the same on every run."""
    from planners.optim.nlp import SolverOptions

    def solve(restarts, wrist_turns=ManipulationModelling.WRIST_TURNS):
        C = Config()
        C.add_file(scene_path("panda_single"))
        yaw = 2.7081616669127744
        C.add_frame(BOX).set_position([0.2965, 0.1198, 0.9156]).set_quaternion([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]) \
            .set_shape(ST.ssBox, size=[0.0492, 0.0393, 0.0621, 0.005]).set_contact(1)
        C.add_frame("capsule").set_shape(ST.capsule, [0.2, 0.02]).set_position([0.25, 0.1, 1.0]).set_contact(1)
        man = ManipulationModelling(options=SolverOptions(restarts=restarts), wrist_turns=wrist_turns)
        man.setup_inverse_kinematics(C)
        man.grasp_box(1.0, GRIPPER, BOX, PALM, "y", margin=0.01)
        return man, man.solve()

    plain, _ = solve(0, wrist_turns=())
    assert not plain.feasible
    (w, qw), (_, qw2) = solve(0), solve(0)
    assert w.feasible and w.ret.evals > 0
    np.testing.assert_array_equal(qw, qw2)
    (a, qa), (_, qb) = solve(2, wrist_turns=()), solve(2, wrist_turns=())
    assert a.feasible and a.ret.evals > plain.ret.evals
    np.testing.assert_array_equal(qa, qb)


def test_wrist_turn_retries_of_an_impossible_grasp_stay_short(monkeypatch):
    """Squeezing a box lying on the table across its height is impossible (a finger would be in
    the table): both wrist-turned retries run (in parallel threads), each within RETRY_EVALS
    evaluations, and the first solve's answer is kept."""
    from planners.optim import nlp

    C = Config()
    C.add_file(scene_path("panda_single"))
    C.add_frame(BOX).set_position([0.0, 0.3, 0.68]).set_shape(ST.ssBox, size=[0.15, 0.06, 0.06, 0.005]).set_contact(1)
    evals = []
    solve_once = nlp._solve_once

    def counted(*args):
        ret = solve_once(*args)
        evals.append(ret.evals)  # the first solve, then the retries in the order they finish
        return ret

    monkeypatch.setattr(nlp, "_solve_once", counted)
    man = ManipulationModelling()
    man.setup_inverse_kinematics(C)
    man.grasp_box(1.0, GRIPPER, BOX, PALM, "z")
    man.solve()
    assert not man.feasible and len(evals) == 1 + len(ManipulationModelling.WRIST_TURNS)
    assert max(evals[1:]) <= ManipulationModelling.RETRY_EVALS < evals[0]
    assert man.ret.evals == evals[0]


def top_box_cell(clearance: float = ManipulationModelling.LIMIT_CLEARANCE) -> list[ManipulationModelling]:
    """The tutorial's top-box cell: the six orientations in turn, each from the last feasible
    grasp (checked in MuJoCo); the solved problems."""
    C = Config()
    C.add_file(scene_path("panda_single"))
    C.add_frame(BOX).set_position([-0.25, 0.1, 1.0]).set_shape(ST.ssBox, size=[0.06, 0.06, 0.06, 0.005]).set_contact(1)
    C.add_frame("capsule").set_shape(ST.capsule, [0.2, 0.02]).set_position([0.25, 0.1, 1.0]).set_contact(1)
    out = []
    for orientation in ["xy", "xz", "yx", "yz", "zx", "zy"]:
        man = ManipulationModelling()
        man.LIMIT_CLEARANCE = clearance
        man.setup_inverse_kinematics(C)
        man.grasp_top_box(1.0, GRIPPER, BOX, orientation)
        q = man.solve()
        out.append(man)
        if man.feasible:
            independent_check(C, q[0], squeeze=False)
            C.set_joint_state(q[0])
    return out


def test_a_start_near_the_joint_limits_starts_inside_them(monkeypatch):
    """The tutorial's top-box cell: each of the six orientations from the last grasp. From some of
    those starts the solver runs into the joint bounds and stays (2 of 6 without the start moved
    inside the limits); with it, all six, deterministically, and at most one needs the retries."""
    from planners.komo.komo import KOMO

    retried = []
    solve_from = KOMO.solve_from
    monkeypatch.setattr(KOMO, "solve_from", lambda self, *a, **kw: (retried.append(1), solve_from(self, *a, **kw))[1])

    def cell(clearance: float) -> list[bool]:
        retried.clear()
        return [man.feasible for man in top_box_cell(clearance)]

    assert sum(cell(0.0)) <= 3  # 0 clearance moves no start
    assert cell(ManipulationModelling.LIMIT_CLEARANCE) == [True] * 6 and len(retried) <= 1


def test_a_start_stuck_on_an_alignment_goes_on_from_a_wrist_turn(monkeypatch):
    """The top-box cell's 'yx' grasp starts from the 'xz' grasp, whose gripper axes lie exactly
    along the box's where the new grasp wants them across: a scalar product at +-1, whose
    gradient vanishes. The solver sees the stuck rows and goes on from the better wrist-turned
    start: all six first solves feasible (none retried); with the turns withheld from the first
    solve, a later grasp ('zx') fails its first solve and needs the retries."""
    from planners.komo.komo import KOMO

    retried = []
    solve, solve_from = KOMO.solve, KOMO.solve_from
    monkeypatch.setattr(KOMO, "solve_from", lambda self, *a, **kw: (retried.append(1), solve_from(self, *a, **kw))[1])

    mans = top_box_cell()
    starts = [man.ret.start for man in mans]
    assert all(man.feasible for man in mans) and not retried
    assert starts[0] == starts[1] == 0 and starts[2] > 0  # from home nothing is stuck
    monkeypatch.setattr(KOMO, "solve", lambda self, options, shifts=None, clearance=0.0:
                        solve(self, options, clearance=clearance))  # no shifts
    mans = top_box_cell()
    assert all(man.feasible for man in mans) and retried and not any(man.ret.start for man in mans)


def test_the_infeasibility_report_names_the_call_units_and_unscaled_values(C, capsys):
    man = ManipulationModelling("far")
    man.setup_inverse_kinematics(C)
    man.grasp_box(1.0, GRIPPER, BOX, PALM, "y")
    man.target_relative_xy_position(1.0, GRIPPER, TABLE, [3.0, 0.0])  # 3 m out: out of reach
    man.solve()
    rows = man.report(print_out=True)
    worst = rows[0]
    assert not worst["feasible"] and worst["source"].startswith("target_relative_xy_position() at test_manipulation.py:")
    assert worst["unit"] == "m" and worst["max_unscaled"] == pytest.approx(worst["max"] / 10)  # its scale 1e1
    assert {r["source"].split("()")[0] for r in rows} >= {"grasp_box", "setup_inverse_kinematics"}
    printed = capsys.readouterr().out
    assert "added by" in printed and "unscaled" in printed and " m " in printed


def test_the_start_moved_inside_the_limits_is_the_same_compiled_and_in_numpy(C):
    """``_inside_limits``'s compiled kernel moves a start exactly as its numpy lines do: joints
    beyond, on and near their limits, a fixed end (lower = upper) and bounds closer than twice
    the clearance; None where every joint is already inside."""
    from planners import backend

    man = ManipulationModelling()
    man.setup_point_to_point_motion(C, np.zeros(7))
    man.komo.fix_end(np.full(7, 0.1))
    lo, hi = man.komo._program().kinds_bounds[1]
    assert np.array_equal(lo[-7:], hi[-7:]) and np.isfinite(lo).all()  # a fixed end among the bounds
    rng = np.random.default_rng(0)
    unmoved = 0
    for trial in range(60):
        x0 = rng.uniform(lo - 0.1, hi + 0.1)
        x0[rng.random(len(x0)) < 0.2] = lo[0]  # on a limit (the first joint's) or outside others
        if trial % 3 == 0:  # every joint 0.2 rad inside, the end where it is held
            x0 = np.clip(x0, lo + 0.2, hi - 0.2)
            x0[-7:] = lo[-7:]
        man.LIMIT_CLEARANCE = [0.05, 2.0][trial % 2]  # 2 rad: wider than half of every joint's range
        compiled = man._inside_limits(x0)
        with backend.numpy_reference():
            reference = man._inside_limits(x0)
        assert (compiled is None) == (reference is None)
        if compiled is None:
            unmoved += 1
        else:
            assert np.array_equal(compiled, reference) and not np.array_equal(compiled, x0)
    assert unmoved == 10  # the starts already 0.2 rad inside, with the clearance of 0.05
