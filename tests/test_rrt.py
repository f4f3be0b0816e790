import subprocess
import sys

import numpy as np
import pytest

from manip_env import ObjectSpec, scene_path
from manip_env.scene import ContactCheck
from planners import ST, Config, ManipulationModelling
from planners.errors import InvalidArgumentError, PlanningFailed, UnknownNameError
from planners.motion.rrt import PathFinder, joint_reach, path_length
from planners.motion.trajectory import DDQ_MAX, DQ_MAX, time_parameterize

WALL_POS, WALL_SIZE = [0.0, 0.4, 0.85], [0.04, 0.35, 0.4]
Q0 = np.array([-0.8, 0.5, 0.0, -1.7, 0.0, 2.2, 0.5])
Q1 = np.array([0.8, 0.5, 0.0, -1.7, 0.0, 2.2, 0.5])


def wall_config(held: bool = False) -> Config:
    C = Config()
    C.add_file(scene_path("panda_single"))
    C.add_frame("wall").set_position(WALL_POS).set_shape(ST.box, WALL_SIZE).set_contact(1)
    if held:
        C.add_frame("held").set_shape(ST.box, [0.06, 0.06, 0.06]).set_contact(1)
        C.attach("l_gripper", "held")  # then placed at the gripper, as MujocoChecker places it
        C.get_frame("held").set_relative_position([0, 0, 0]).set_relative_quaternion([1, 0, 0, 0])
    return C


def MujocoChecker(held: bool) -> ContactCheck:
    """Dense re-check in MuJoCo itself: robot and held box against the wall and the table."""
    wall = ObjectSpec("wall", "box", tuple(WALL_SIZE), tuple(WALL_POS))
    return ContactCheck((wall,), ObjectSpec("held", "box", (0.06, 0.06, 0.06)) if held else None)


def check_pose_of_held(check: ContactCheck, q: np.ndarray) -> np.ndarray:
    check.collides(q)
    return check.d.geom("held").xpos.copy()


def _plan_around_the_wall(held: bool, planner: str) -> tuple[np.ndarray, np.ndarray]:
    pf = PathFinder(wall_config(held), Q0, Q1, max_time=2.0, planner=planner)
    return pf.solve(), pf.raw_path


@pytest.mark.parametrize("held,planner", [(False, "LBKPIECE1"), (True, "LBKPIECE1"), (True, "RRTConnect")])
def test_path_is_collision_free_in_mujoco(held, planner):
    """Planned in a fresh process: OMPL seeds its generator once per process, so in this one the
    path would depend on the RRT queries of whichever tests ran before (xdist's order varies; one
    such order gave a path whose held box clips the wall between the planner's discrete checks:
    accepted edges are not certified yet)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    C = wall_config(held)
    pf = PathFinder(C, Q0, Q1, max_time=2.0)
    assert not pf.edge_valid(Q0, Q1)  # the straight line hits the wall
    with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as ex:
        path, raw_path = ex.submit(_plan_around_the_wall, held, planner).result(timeout=300)
    np.testing.assert_allclose(path[0], Q0)
    np.testing.assert_allclose(path[-1], Q1)
    check = MujocoChecker(held)
    for a, b in zip(path[:-1], path[1:]):  # 10x denser than the planner's own resolution
        k = pf.n_checks(a, b) * 10
        for t in np.linspace(0, 1, k + 1):
            assert not check.collides(a + t * (b - a))
    assert path_length(path) <= path_length(raw_path) + 1e-9


def test_goal_inside_obstacle_raises_with_pair():
    C = wall_config()
    C.add_frame("block").set_position([0.39, 0.37, 0.83]).set_shape(ST.box, [0.2, 0.2, 0.2]).set_contact(1)
    q_goal = np.array([-0.6, 0.6, 0, -1.6, 0, 2.2, 0.8])
    with pytest.raises(PlanningFailed, match="goal configuration in collision") as exc:
        PathFinder(C, Q1, q_goal).solve()
    assert exc.value.query["q1"] == pytest.approx(q_goal.tolist())


def test_bad_queries_name_the_joint():
    C = wall_config()
    with pytest.raises(InvalidArgumentError, match="7"):
        PathFinder(C, Q0[:6], Q1)
    bad = Q1.copy()
    bad[3] = 0.5
    with pytest.raises(InvalidArgumentError, match="panda_link4"):
        PathFinder(C, Q0, bad)
    bad[3] = np.nan
    with pytest.raises(InvalidArgumentError, match="panda_link4"):
        PathFinder(C, Q0, bad)
    with pytest.raises(UnknownNameError, match="l_palm"):
        PathFinder(C, Q0, Q1, explicit_collision_pairs=["l_palm", "nowall"])
    with pytest.raises(InvalidArgumentError, match="'RRT'.*LBKPIECE1.*RRTConnect"):
        PathFinder(C, Q0, Q1, planner="RRT")
    with pytest.raises(InvalidArgumentError, match="extension -1"):
        PathFinder(C, Q0, Q1, extension=-1.0)


DETERMINISM = """
import numpy as np, sys
sys.path.insert(0, "tests")
from test_rrt import wall_config, Q0, Q1
from planners.motion.rrt import PathFinder
print(PathFinder(wall_config(), Q0, Q1, max_time=2.0, seed=3).solve().round(9).tolist())
"""


def test_same_seed_same_path():
    runs = [subprocess.run([sys.executable, "-c", DETERMINISM], capture_output=True, text=True, timeout=120).stdout
            .strip().splitlines()[-1] for _ in range(2)]
    assert runs[0] == runs[1]


def test_time_parameterization_respects_limits():
    path = PathFinder(wall_config(), Q0, Q1, max_time=2.0).solve()
    for speed in (1.0, 0.5):
        traj = time_parameterize(path, dt=0.01, speed=speed)
        assert np.all(np.abs(traj.dq) <= DQ_MAX * speed + 1e-6)
        assert np.all(np.abs(traj.ddq) <= DDQ_MAX * speed**2 + 1e-6)
        np.testing.assert_allclose(traj.q[0], path[0], atol=1e-6)
        np.testing.assert_allclose(traj.q[-1], path[-1], atol=1e-6)
    with pytest.raises(InvalidArgumentError, match="speed"):
        time_parameterize(path, speed=1.5)


def test_sub_rrt_for_a_phase():
    C = wall_config()
    C.add_frame("box").set_position([-0.35, 0.3, 0.68]).set_shape(ST.ssBox, [0.05, 0.05, 0.05, 0.005]).set_contact(1)
    man = ManipulationModelling()
    man.setup_pick_and_place_waypoints(C, "l_gripper", "box")
    man.grasp_box(1.0, "l_gripper", "box", "l_palm", "y")
    man.place_box(2.0, "box", "table", "l_palm", "z")
    man.target_relative_xy_position(2.0, "box", "table", [0.35, 0.3])
    man.solve()
    assert man.feasible
    pf = man.sub_rrt(1)
    path = pf.solve()
    assert pf.path_valid(path) and "box" in pf.C.get_frame_names()


def test_stop_and_go_respects_limits_and_ends():
    from planners.motion.trajectory import stop_and_go

    path = np.array([Q0, Q0 + 0.3, Q1, Q1])
    traj = stop_and_go(path, dt=0.01, speed=0.7)
    assert np.all(np.abs(traj.dq) <= DQ_MAX * 0.7 + 1e-6) and np.all(np.abs(traj.ddq) <= DDQ_MAX * 0.49 + 1e-6)
    np.testing.assert_allclose(traj.q[0], Q0)
    np.testing.assert_allclose(traj.q[-1], Q1, atol=1e-9)


def test_reach_bounds_hold_along_random_motions():
    """The travel bounds behind conservative advancement: no shape centre moves farther than
    reach @ |dq|, and no pair's distance changes by more than pair_reach @ |dq|."""
    from planners.kin.collision import pair_distances

    pf = PathFinder(wall_config(held=True), Q0, Q0)
    M = pf.model
    rng = np.random.default_rng(3)
    lo, hi = pf.lo, pf.hi
    qa = rng.uniform(lo, hi, (200, 7))
    qb = np.clip(qa + rng.normal(0, 0.05, qa.shape), lo, hi)
    ka, kb = M.forward(qa), M.forward(qb)
    shapes = np.array(sorted(M.shapes))
    travel = np.linalg.norm(kb.p[:, shapes] - ka.p[:, shapes], axis=-1).max(axis=1)
    assert np.all(travel <= np.abs(qb - qa) @ pf.reach + 1e-12)
    s = np.repeat(np.arange(200), len(pf.pairs))
    a, b = np.tile(pf.pairs[:, 0], 200), np.tile(pf.pairs[:, 1], 200)
    da, _ = pair_distances(ka, s, a, b, with_jacobian=False)
    db, _ = pair_distances(kb, s, a, b, with_jacobian=False)
    bound = (np.abs(qb - qa) @ pf.pair_reach.T).reshape(-1)
    assert np.all(np.abs(db - da) <= bound + 1e-9)
    reach = joint_reach(M)  # per shape and joint: any point of the shape's bounding sphere, one joint turning
    u = rng.normal(size=(20, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    for j in range(7):
        qj = qa.copy()
        qj[:, j] = np.clip(qj[:, j] + 0.3, lo[j], hi[j])
        kj = M.forward(qj)
        for f in shapes:
            off = M.shape_radius[f] * u  # points on the sphere, fixed on the frame
            xa = ka.p[:, f, None] + np.einsum("bij,kj->bki", ka.R[:, f], off)
            xb = kj.p[:, f, None] + np.einsum("bij,kj->bki", kj.R[:, f], off)
            moved = np.linalg.norm(xb - xa, axis=-1).max(axis=1)
            assert np.all(moved <= reach[f, j] * np.abs(qj[:, j] - qa[:, j]) + 1e-12)


def test_excluded_links_give_no_pairs():
    """The MJCF's <exclude body1="panda_link0" body2="panda_link2"/> holds although panda_link0 is
    welded to panda_base (its shapes' link is the base)."""
    pf = PathFinder(wall_config(), Q0, Q0)
    names = {frozenset((pf.model.names[a], pf.model.names[b])) for a, b in pf.pairs}
    assert frozenset(("panda_link0_coll", "panda_link2_coll")) not in names
    assert frozenset(("panda_link0_coll", "panda_link3_coll")) in names


def test_accepted_edges_are_free_in_continuum_in_mujoco():
    """Edges whose two ends are within 2 cm of the wall, the held (sharp) box included: every edge
    the certificate accepts stays free when MuJoCo re-checks it every 0.2 mm of travel (MuJoCo's
    own box geometry; penetration beyond the 1 mm tolerance counted as a collision)."""
    C = wall_config(held=True)
    pf = PathFinder(C, Q0, Q0)
    check = MujocoChecker(held=True)
    np.testing.assert_allclose(pf.model.forward(Q0[None]).p[0, pf.model.index["held"]],
                               check_pose_of_held(check, Q0), atol=1e-9)  # the same held box in both
    near_wall = (pf.pairs == pf.model.index["wall"]).any(axis=1)

    def near(q: np.ndarray) -> bool:
        return bool(pf.valid(q[None])[0]) and pf._clearances(q[None])[0][near_wall].min() < 0.02

    rng = np.random.default_rng(1)
    accepted = rejected = 0
    while accepted < 60:
        qa = rng.uniform(pf.lo, pf.hi)
        if not near(qa):
            continue
        qb = np.clip(qa + rng.normal(0, 0.15, 7), pf.lo, pf.hi)
        if not near(qb):
            continue
        if not pf.edge_valid(qa, qb):
            rejected += 1
            continue
        accepted += 1
        n = int(np.ceil(pf.reach @ np.abs(qb - qa) / 2e-4))
        for t in np.linspace(0, 1, n + 1):
            assert not check.collides(qa + t * (qb - qa)), (qa, qb, t)
    assert rejected >= 3  # the sample does reach into the wall


def test_edges_are_certified_not_sampled():
    """However coarse the first checks (step = 5 m of travel: both ends only), an edge through the
    wall is rejected: intervals are accepted by the clearance certificate, never by valid ends."""
    pf = PathFinder(wall_config(), Q0, Q1, step=5.0)
    assert pf.n_checks(Q0, Q1) == 1 and pf.valid(np.stack([Q0, Q1])).all()
    assert not pf.edge_valid(Q0, Q1)
    free = Q0 + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.2])  # only the hand turns, far from the wall
    assert pf.edge_valid(Q0, free)


def test_path_valid_is_every_edge_valid():
    """path_valid certifies all edges in shared batches; it agrees with edge_valid edge by edge."""
    pf = PathFinder(wall_config(held=True), Q0, Q0)
    rng = np.random.default_rng(5)
    seen = set()
    for _ in range(30):
        path = np.clip(Q0 + np.cumsum(rng.normal(0, 0.3, (6, 7)), axis=0), pf.lo, pf.hi)
        path[:, 0] = np.linspace(-1.0, 1.0, 6)  # swing across the wall's side
        path = path[pf.valid(path)]
        if len(path) < 2:
            continue
        want = all(pf.edge_valid(a, b) for a, b in zip(path[:-1], path[1:]))
        assert pf.path_valid(path) == want
        seen.add(want)
    assert seen == {True, False}


def test_compiled_checks_agree_with_the_numpy_reference():
    """The compiled clearances and edge certificate (planners.motion.kernels) give the numpy
    loop's verdicts: on random configurations and edges around the wall with a held sharp box
    (many touching and penetrating box pairs, which the compiled path answers without coal)."""
    from planners import backend

    pf = PathFinder(wall_config(held=True), Q0, Q0)
    rng = np.random.default_rng(3)
    Q = rng.uniform(pf.lo, pf.hi, (300, 7))
    valid = pf.valid(Q)
    with backend.numpy_reference():
        assert np.array_equal(pf.valid(Q), valid)
    assert 0 < valid.sum() < len(Q)
    verdicts = []
    for qa in Q[valid][:40]:
        qb = np.clip(qa + rng.normal(0, 0.4, 7), pf.lo, pf.hi)
        got = pf.edge_valid(qa, qb)
        with backend.numpy_reference():
            assert pf.edge_valid(qa, qb) == got
        verdicts.append(got)
    assert set(verdicts) == {True, False}


def test_uncovered_shapes_fall_back_to_coal():
    """A cylinder has no closed form: the compiled checks leave its pairs open and the verdicts
    still match the numpy reference (coal) along edges past a cylinder post."""
    from planners import backend

    C = Config()
    C.add_file(scene_path("panda_single"))
    C.add_frame("post").set_position([0.0, 0.4, 0.85]).set_shape(ST.cylinder, [0.4, 0.05]).set_contact(1)
    pf = PathFinder(C, Q0, Q0)
    rng = np.random.default_rng(4)
    verdicts = []
    for _ in range(25):
        qa = Q0 + rng.normal(0, 0.2, 7)
        qa = np.clip(qa, pf.lo, pf.hi)
        if not pf.valid(qa[None])[0]:
            continue
        qb = np.clip(Q1 + rng.normal(0, 0.2, 7), pf.lo, pf.hi)
        got = pf.edge_valid(qa, qb)
        with backend.numpy_reference():
            assert pf.edge_valid(qa, qb) == got
        verdicts.append(got)
    assert False in verdicts


def test_certified_edges_are_not_certified_twice():
    """An edge certified free is remembered: asking again (OMPL's simplifier, the final check of
    the smoothed path) costs no checks; an edge in collision is checked again each time."""
    pf = PathFinder(wall_config(), Q0, Q1)
    free = Q0 + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.2])
    assert pf.edge_valid(Q0, free)
    checks = pf.checks
    assert pf.edge_valid(Q0, free) and pf.path_valid(np.stack([Q0, free])) and pf.checks == checks
    assert not pf.edge_valid(Q0, Q1)
    checks = pf.checks
    assert not pf.edge_valid(Q0, Q1) and pf.checks > checks
