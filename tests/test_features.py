"""Finite-difference checks of every feature's Jacobian over random configurations."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from manip_env import scene_path
from planners import FS, JT, KOMO, OT, ST, Config

C0 = Config()
C0.add_file(scene_path("panda_single"))
C0.add_frame("box").set_position([-0.25, 0.3, 0.8]).set_shape(ST.ssBox, size=[0.06, 0.06, 0.06, 0.005]).set_contact(1)
C0.add_frame("cyl").set_position([0.1, 0.3, 0.7]).set_shape(ST.cylinder, size=[0.1, 0.03]).set_contact(1)
C0.add_frame("cam").set_position([0.0, 1.0, 1.5]).set_quaternion([0.0, 0.0, 0.7071, 0.7071])

PAIR = ["l_gripper", "panda_link3"]
CASES = [(f, ["l_gripper"], 0) for f in (FS.position, FS.quaternion, FS.vectorX, FS.vectorY, FS.vectorZ)] + \
    [(f, PAIR, 0) for f in (FS.positionDiff, FS.positionRel, FS.quaternionDiff, FS.quaternionRel, FS.poseRel,
                            FS.vectorXDiff, FS.vectorYDiff, FS.vectorZDiff, FS.planarMotion, FS.AlignYWithDiff)] + \
    [(FS[f"scalarProduct{a}{b}"], PAIR, 0) for a in "XYZ" for b in "XYZ"] + \
    [(FS.cameraLookAt, ["cam", "l_gripper"], 0), (FS.qItself, [], 0), (FS.qItself, [], 1), (FS.qItself, [], 2),
     (FS.qItself, ["panda_joint2"], 0), (FS.positionRel, ["l_gripper", "box"], 1), (FS.jointLimits, [], 0),
     (FS.distance, ["l_palm", "box"], 0), (FS.negDistance, ["panda_link3_coll", "table"], 0),
     (FS.distance, ["l_finger1_coll", "cyl"], 0), (FS.accumulatedCollisions, [], 0)]


def jacobian_error(feature, frames, order, x_seed, stable=False, config=C0):
    komo = KOMO()
    komo.set_config(config)
    komo.set_timing(3, 1, 1.0, 2)
    if stable:
        komo.add_frame_dof("grasp", "l_gripper", JT.free, True, init_name="box")
        komo.add_rigid_switch(2.0, ["grasp", "box"])
    komo.add_objective([], feature, frames, OT.eq, [1.0], None, order)
    M = komo._compile()
    rng = np.random.default_rng(x_seed)
    lo, hi = config.get_joint_limits()
    x = np.concatenate([(rng.uniform(lo, hi, (3, 7)) * 0.6).ravel(), rng.normal(size=M.m) * 0.1])
    r, J = komo.evaluate(x)
    J = J.toarray() if hasattr(J, "toarray") else J
    Jn = np.zeros_like(J)
    eps = 1e-6
    for i in range(len(x)):
        dx = np.zeros_like(x)
        dx[i] = eps
        Jn[:, i] = (komo.evaluate(x + dx)[0] - komo.evaluate(x - dx)[0]) / (2 * eps)
    return np.abs(J - Jn).max(), r


@pytest.mark.parametrize("feature, frames, order", CASES, ids=lambda v: getattr(v, "name", str(v)))
@settings(max_examples=4, deadline=None, derandomize=True)  # the same examples in every CI run
@given(seed=st.integers(0, 10_000))
def test_feature_jacobian(feature, frames, order, seed):
    err, _ = jacobian_error(feature, frames, order, seed)
    tol = 5e-4 if "cyl" in frames else 1e-5  # GJK on cylinders is only accurate to ~1e-5 m
    assert err < tol


@pytest.mark.parametrize("feature, frames", [(FS.positionRel, ["box", "l_gripper"]), (FS.poseRel, ["box", "table"]),
                                             (FS.distance, ["box", "table"]), (FS.accumulatedCollisions, [])])
def test_jacobian_with_stable_frame_and_switch(feature, frames):
    err, _ = jacobian_error(feature, frames, 0, 3, stable=True)
    assert err < 1e-5


def test_accumulated_collisions_jacobian_in_contact():
    C = C0.copy()
    C.add_frame("wall").set_position([0.0, 0.28, 1.27]).set_shape(ST.box, [0.3, 0.04, 0.3]).set_contact(1)
    komo = KOMO()
    komo.set_config(C)
    komo.set_timing(1, 1, 1.0, 0)
    komo.add_objective([], FS.accumulatedCollisions, [], OT.eq)
    x = C.get_joint_state()
    r, J = komo.evaluate(x)
    assert r[0] > 0.01  # the hand is inside the wall
    Jn = np.array([(komo.evaluate(x + e * 1e-6)[0] - komo.evaluate(x - e * 1e-6)[0]) / 2e-6 for e in np.eye(7)]).T
    np.testing.assert_allclose(J, Jn, atol=1e-5)


@pytest.mark.parametrize("slices", [1, 12], ids=["dense", "sparse"])
def test_kernels_match_numpy_reference(slices):
    """The numba kernels (kin/, komo/ and optim/kernels.py) compute what the numpy code computes,
    to rounding: every feature, orders 0-2, targets, vector and matrix scales, a stable free
    joint and a switch."""
    from planners import backend

    komo = KOMO()
    komo.set_config(C0)
    komo.set_timing(3, slices, 1.0, 2)
    komo.add_frame_dof("grasp", "l_gripper", JT.free, True, init_name="box")
    komo.add_rigid_switch(2.0, ["grasp", "box"])
    rng = np.random.default_rng(0)
    for i, (feature, frames, order) in enumerate(CASES):
        dim = komo.add_objective([], feature, frames, OT.sos, [1.0], None, order).dim
        scale = [rng.normal(size=dim), rng.normal(size=(2, dim)), [2.0]][i % 3]
        komo.add_objective([1.0, 3.0], feature, frames, OT.eq, scale, rng.normal(size=dim), (order + i) % 3)
    M = komo._compile()
    assert komo.n_vars > 160 if slices > 1 else komo.n_vars <= 160  # both assemblies
    lo, hi = C0.get_joint_limits()
    x = np.concatenate([(rng.uniform(lo, hi, (komo.T, 7)) * 0.6).ravel(), rng.normal(size=M.m) * 0.1])
    r1, J1 = komo.evaluate(x)
    with backend.numpy_reference():
        r2, J2 = komo.evaluate(x)
    J1, J2 = (J.toarray() if hasattr(J, "toarray") else J for J in (J1, J2))
    assert np.abs(J2).max() > 1.0  # a real comparison, not of zeros
    np.testing.assert_allclose(r1, r2, atol=1e-9)
    # Jacobians of distances come from witness points, which are not unique where shapes lie
    # parallel (a capsule along the table): coal and the closed forms may pick others there
    on_shapes = np.concatenate([np.full(len(komo._eval_slices(o)) * o.rows, o.feature in SHAPE_FEATURES)
                                for o in komo.objectives])
    np.testing.assert_allclose(J1[~on_shapes], J2[~on_shapes], atol=1e-9)


def test_a_feature_shared_by_consecutive_objectives_matches_numpy_reference():
    """Consecutive objectives on one feature, frames and slice (a grasp's equality and
    inequalities on one relative position) share its computation in the kernels: each still gets
    its own scale, target and rows, as the numpy code computes them, also after a shape feature and
    a joint feature between repeats."""
    from planners import backend

    komo = KOMO()
    komo.set_config(C0)
    komo.set_timing(1, 1, 1.0, 0)
    rel = (FS.positionRel, ["l_gripper", "box"])
    komo.add_objective([1.0], *rel, OT.eq, [[1.0, 0.0, 0.0]], [0.1, 0.0, 0.0])
    komo.add_objective([1.0], *rel, OT.ineq, [[0.0, 1.0, 0.0], [0.0, 0.0, -1.0]], [0.0, 0.02, 0.03])
    komo.add_objective([1.0], *rel, OT.ineq, [[0.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
    komo.add_objective([], FS.accumulatedCollisions, [], OT.eq)
    komo.add_objective([1.0], *rel, OT.sos, [2.0], [0.0, 0.1, 0.2])
    komo.add_objective([1.0], FS.qItself, [], OT.sos, [[1.0] * 7, [0.5] * 7])
    komo.add_objective([1.0], *rel, OT.eq, [3.0])
    komo.add_objective([1.0], FS.scalarProductXZ, ["l_gripper", "box"], OT.eq)
    komo.add_objective([1.0], FS.scalarProductXZ, ["l_gripper", "box"], OT.ineq, [2.0], [0.5])
    rng = np.random.default_rng(3)
    lo, hi = C0.get_joint_limits()
    for _ in range(3):
        x = rng.uniform(lo, hi) * 0.6
        r1, J1 = komo.evaluate(x)
        with backend.numpy_reference():
            r2, J2 = komo.evaluate(x)
        keep = np.concatenate([np.full(o.rows, o.feature != FS.accumulatedCollisions) for o in komo.objectives])
        np.testing.assert_allclose(r1, r2, atol=1e-12)
        np.testing.assert_allclose(J1[keep], J2[keep], atol=1e-12)  # (collisions: witness points may differ)
        assert np.abs(J1[keep]).max() > 0.1


SHAPE_FEATURES = (FS.distance, FS.negDistance, FS.accumulatedCollisions)


def test_closed_form_distances_match_coal():
    """narrowphase.narrow_phase (capsules, spheres, boxes) against coal on random pairs and poses:
    the same signed distances and normals; witness points lie on the shapes' surfaces."""
    from planners.geom import narrowphase
    from planners.kin.collision import pair_witnesses
    from planners.kin.model import KinematicModel

    C = C0.copy()
    C.add_frame("cube").set_position([0.2, 0.3, 0.9]).set_quaternion([0.9, 0.1, 0.3, 0.2]) \
        .set_shape(ST.box, size=[0.1, 0.06, 0.05]).set_contact(1)
    C.add_frame("ball").set_position([0.0, 0.4, 1.0]).set_shape(ST.sphere, size=[0.05]).set_contact(1)
    M = KinematicModel(C, 50)
    rng = np.random.default_rng(0)
    lo, hi = C.get_joint_limits()
    ks = M.forward(rng.uniform(lo, hi, (51, 7)))
    shapes = list(M.shapes)
    s, a, b = rng.integers(0, 51, 4000), rng.choice(shapes, 4000), rng.choice(shapes, 4000)
    s, a, b = s[a != b], a[a != b], b[a != b]
    below = np.full(len(s), np.inf)
    d, pa, pb, n, done = narrowphase.narrow_phase(ks.p, ks.R, s, a, b, *M.narrow_phase_arrays(), below)
    assert done.sum() > len(s) / 2 and (d[done] < 0).any() and (d[done] > 0).any()
    d2, _, _, n2 = pair_witnesses(ks, s[done], a[done], b[done], below[done])
    np.testing.assert_allclose(d[done], d2, atol=1e-8)
    np.testing.assert_allclose(n[done][d2 > 1e-4], n2[d2 > 1e-4], atol=1e-5)
    np.testing.assert_allclose(np.einsum("ni,ni->n", pb - pa, n)[done], d[done], atol=1e-9)  # a to b along n
    scratch = narrowphase.new_pair_scratch()  # the distance alone (validity checks): the same answers
    for i in range(0, len(s), 7):
        gap, gap_done = narrowphase.pair_gap(ks.p, ks.R, s[i], a[i], b[i], *M.narrow_phase_arrays(), *scratch)
        assert gap_done == done[i] and (not done[i] or abs(gap - d[i]) < 1e-12)


def test_box_box_gjk_matches_coal():
    """GJK on two boxes (narrowphase.box_box_distance) against coal on random poses and sizes:
    the same distance where they are apart, closest points that far apart, and a fallback (not a
    wrong answer) where they touch or overlap; a large box (a table) a few mm from a small one,
    where the simplex goes flat, answered too."""
    import coal

    from planners.geom import narrowphase
    from planners.geom.rotations import quat_to_mat

    rng = np.random.default_rng(1)
    req = coal.DistanceRequest()
    req.enable_signed_distance, req.gjk_tolerance = True, 1e-9
    apart = fallbacks = 0
    for _ in range(500):
        ha, hb = rng.uniform(0.005, 0.1, 3), rng.uniform(0.005, 0.1, 3)
        Ra, Rb = quat_to_mat(rng.normal(size=4)), quat_to_mat(rng.normal(size=4))
        ca, cb = rng.uniform(-0.15, 0.15, 3), rng.uniform(-0.15, 0.15, 3)
        d, pa, pb, ok = narrowphase.box_box_distance(Ra, ca, ha, Rb, cb, hb)
        T1, T2 = coal.Transform3s(), coal.Transform3s()
        T1.setRotation(Ra), T1.setTranslation(ca), T2.setRotation(Rb), T2.setTranslation(cb)
        d_coal = coal.distance(coal.Box(*(2 * ha)), T1, coal.Box(*(2 * hb)), T2, req, coal.DistanceResult())
        if d_coal <= 1e-6:
            assert not ok or d < 1e-6  # overlapping boxes are never reported apart
            continue
        apart += 1
        if not ok:
            fallbacks += 1
            continue
        assert abs(d - d_coal) < 1e-9
        assert abs(np.linalg.norm(pb - pa) - d) < 1e-9
        assert np.all(np.abs(Ra.T @ (pa - ca)) <= ha + 1e-9) and np.all(np.abs(Rb.T @ (pb - cb)) <= hb + 1e-9)
    assert apart > 300 and fallbacks <= apart // 50
    table = np.eye(3), np.array([0.0, 0.0, 0.6]), np.array([1.25, 1.25, 0.05])
    for _ in range(300):
        Rb, hb = quat_to_mat(rng.normal(size=4)), rng.uniform(0.005, 0.05, 3)
        gap = rng.uniform(1e-4, 0.02)
        cb = np.array([*rng.uniform(-1, 1, 2), 0.65 + np.abs(Rb[2]) @ hb + gap])
        d, pa, pb, ok = narrowphase.box_box_distance(*table, Rb, cb, hb)
        assert ok and abs(d - gap) < 1e-12


def test_box_separation_bounds_the_distance():
    """narrowphase.box_separation (separating axes): never above coal's distance of two boxes,
    at most 0 where they overlap, and exact for a box above a table inside its extent."""
    import coal

    from planners.geom import narrowphase
    from planners.geom.rotations import quat_to_mat

    rng = np.random.default_rng(2)
    req = coal.DistanceRequest()
    req.enable_signed_distance, req.gjk_tolerance = True, 1e-9
    overlapping = 0
    for _ in range(500):
        ha, hb = rng.uniform(0.005, 0.1, 3), rng.uniform(0.005, 0.1, 3)
        Ra, Rb = quat_to_mat(rng.normal(size=4)), quat_to_mat(rng.normal(size=4))
        ca, cb = rng.uniform(-0.15, 0.15, 3), rng.uniform(-0.15, 0.15, 3)
        sep = narrowphase.box_separation(Ra, ca, ha, Rb, cb, hb)
        T1, T2 = coal.Transform3s(), coal.Transform3s()
        T1.setRotation(Ra), T1.setTranslation(ca), T2.setRotation(Rb), T2.setTranslation(cb)
        d = coal.distance(coal.Box(*(2 * ha)), T1, coal.Box(*(2 * hb)), T2, req, coal.DistanceResult())
        assert sep <= max(d, 0.0) + 1e-9
        overlapping += d < 0
        if d < 0:
            assert sep <= 1e-9
        else:
            assert sep > -1e-9 or d < 1e-3  # apart: some axis separates them (or they nearly touch)
    assert overlapping > 50
    table = np.eye(3), np.array([0.0, 0.0, 0.6]), np.array([1.25, 1.25, 0.05])
    for _ in range(100):
        Rb, hb = quat_to_mat(rng.normal(size=4)), rng.uniform(0.005, 0.05, 3)
        gap = rng.uniform(1e-4, 0.02)
        cb = np.array([*rng.uniform(-1, 1, 2), 0.65 + np.abs(Rb[2]) @ hb + gap])
        assert narrowphase.box_separation(*table, Rb, cb, hb) == pytest.approx(gap, abs=1e-12)


def test_boxes_a_separating_axis_holds_apart_are_not_queried():
    """The collision broad phase drops two boxes that a separating axis holds apart, though their
    bounding spheres overlap: no pair query for them; residuals as the numpy reference's (coal on
    every candidate) apart and in contact."""
    from planners import backend
    from planners.komo import kernels

    def evaluate(gap):
        C = C0.copy()
        C.add_frame("paddle", "l_gripper").set_position([0.0, 0.0, 0.1]).set_shape(ST.box, [0.3, 0.3, 0.01]) \
            .set_contact(1)
        R, p = C.eval_frame("paddle")  # a plate as large, parallel, gap [m] off the paddle's face
        C.add_frame("plate").set_position(p + (0.01 + gap) * R[:, 2]) \
            .set_quaternion(C.get_frame("paddle").get_quaternion()).set_shape(ST.box, [0.3, 0.3, 0.01]).set_contact(1)
        komo = KOMO()
        komo.set_config(C)
        komo.set_timing(1, 1, 1.0, 0)
        komo.add_objective([], FS.accumulatedCollisions, [], OT.eq, [1.0])
        x = C.get_joint_state()
        M, prog = komo._compile(), komo._program()
        model, queries = komo._kernel_inputs(M, prog)
        out = kernels.Out(np.empty(prog.rows), np.zeros((prog.rows, 7)), *(np.empty(0, t) for t in (np.int64, np.int64, float)))
        w = kernels.evaluate_at(x, 1, 7, model, prog.arrays, prog.n_groups, queries, out)[2]
        pa, pb = M.index["paddle"], M.index["plate"]
        queried = any({a, b} == {pa, pb} for a, b in zip(w.a, w.b))
        r, J = komo.evaluate(x)
        with backend.numpy_reference():
            r2, J2 = komo.evaluate(x)
        np.testing.assert_allclose(r, r2, atol=1e-9)
        if r[0] == 0:  # (in contact the parallel faces' witness points are not unique: nor is J)
            np.testing.assert_array_equal(J, J2)
        return queried, r[0]

    assert evaluate(-0.004) == (True, pytest.approx(0.004, abs=1e-6))  # 4 mm deep: its term
    assert evaluate(0.02) == (False, 0.0)


def test_box_penetration_matches_coal():
    """Overlapping boxes (narrowphase.box_penetration, separating axes): coal's penetration depth,
    witness points on the boxes' surfaces that far apart along the normal from a to b, and a
    normal that separates them when b moves along it by the depth."""
    from planners.geom import narrowphase
    from planners.geom.distance import coal_distances
    from planners.geom.rotations import quat_to_mat
    from planners.geom.shapes import collision_shape

    rng = np.random.default_rng(0)
    overlapping = 0
    for _ in range(300):
        ha, hb = rng.uniform(0.02, 0.2, 3), rng.uniform(0.02, 0.2, 3)
        Ra, Rb = (quat_to_mat(q / np.linalg.norm(q)) for q in rng.normal(size=(2, 4)))
        cb = rng.uniform(-0.25, 0.25, 3)
        depth, pa, pb, n = narrowphase.box_penetration(Ra, np.zeros(3), ha, Rb, cb, hb)
        box_a, box_b = collision_shape(ST.box, 2 * ha), collision_shape(ST.box, 2 * hb)
        d = coal_distances([box_a], Ra[None], np.zeros((1, 3)), [box_b], Rb[None], cb[None])[0]
        if d >= 0:
            assert depth <= 1e-9 and -depth <= d + 1e-9  # a separating axis: a lower bound of the distance
            continue
        overlapping += 1
        assert depth == pytest.approx(-d, abs=1e-9)
        assert abs(np.linalg.norm(n) - 1) < 1e-12 and (pa - pb) @ n == pytest.approx(depth, abs=1e-9)
        for R, h, c, point in ((Ra, ha, np.zeros(3), pa), (Rb, hb, cb, pb)):
            local = np.abs(R.T @ (point - c))
            assert np.all(local <= h + 1e-9) and np.any(np.abs(local - h) < 1e-9)  # on the surface
        moved = coal_distances([box_a], Ra[None], np.zeros((1, 3)), [box_b], Rb[None], (cb + (depth + 1e-6) * n)[None])[0]
        assert moved > 0
    assert overlapping > 100


def test_segment_box_penetration_matches_coal():
    """A capsule's segment inside a box (narrowphase.segment_box_penetration): coal's penetration
    depth of the capsule less its radius, and witness points that far apart along the normal."""
    from planners.geom import narrowphase
    from planners.geom.distance import coal_distances
    from planners.geom.rotations import quat_to_mat
    from planners.geom.shapes import collision_shape

    rng = np.random.default_rng(0)
    inside = 0
    for _ in range(300):
        half, length, r = rng.uniform(0.02, 0.2, 3), rng.uniform(0.0, 0.3), 0.01
        Rc = quat_to_mat(rng.normal(size=4))
        c = rng.uniform(-0.2, 0.2, 3)
        A, B = c - 0.5 * length * Rc[:, 2], c + 0.5 * length * Rc[:, 2]
        depth, x, q, n = narrowphase.segment_box_penetration(A, B, half)
        d = coal_distances([collision_shape(ST.box, 2 * half)], np.eye(3)[None], np.zeros((1, 3)),
                           [collision_shape(ST.capsule, [length, r])], Rc[None], c[None])[0]
        if d > -r + 1e-6:  # the segment is outside the box
            assert depth <= 1e-9
            continue
        inside += 1
        assert -depth - r == pytest.approx(d, abs=1e-9)
        assert (q - x) @ n == pytest.approx(depth, abs=1e-9) and np.all(np.abs(q) <= half + 1e-9)
    assert inside > 50


def test_segment_box_distance_is_exact():
    """narrowphase._segment_box (a segment's distance to a box, piecewise quadratic in closed
    form): its point's distance is the minimum over 20,001 samples along the segment (to the
    sampling's resolution), on random segments, ones parallel to a face, inside the box, and
    degenerate ones (a point)."""
    from planners.geom import narrowphase

    rng = np.random.default_rng(1)
    t_grid = np.linspace(0.0, 1.0, 20001)
    cases = []
    for _ in range(300):
        half = rng.uniform(0.02, 0.2, 3)
        A, B = rng.uniform(-0.4, 0.4, 3), rng.uniform(-0.4, 0.4, 3)
        cases.append((A, B, half))
        cases.append((A, A.copy(), half))  # a point
        P = A.copy()
        P[2] = B[2] = half[2] + 0.05  # parallel to the top face: a flat stretch
        cases.append((P, B, half))
        cases.append((0.5 * A * half / 0.4, 0.5 * B * half / 0.4, half))  # inside
    for A, B, half in cases:
        t, d = narrowphase._segment_box(A, B, half)
        X = A + t_grid[:, None] * (B - A)
        brute = np.linalg.norm(np.maximum(np.abs(X) - half, 0.0), axis=1)
        x = A + t * (B - A)
        assert 0.0 <= t <= 1.0
        assert d == pytest.approx(np.linalg.norm(np.maximum(np.abs(x) - half, 0.0)), abs=1e-12)
        assert brute.min() - 1e-6 * np.linalg.norm(B - A) - 1e-12 <= d <= brute.min() + 1e-12


@pytest.mark.parametrize("feature, frames", [(FS.positionDiff, PAIR), (FS.scalarProductXZ, PAIR)])
def test_a_feature_without_compiled_form_is_evaluated_by_numpy(feature, frames, monkeypatch):
    """A new feature needs only its FeatureSpec: with ``kernel=None`` the compiled backend hands it
    to numpy (and solves outside the compiled loop) with the same values and Jacobians."""
    import dataclasses

    from planners.komo import features

    def residuals():
        komo = KOMO()
        komo.set_config(C0)
        komo.set_timing(1, 1, 1.0, 0)
        komo.add_objective([], feature, frames, OT.eq, [1.0], [0.1] * features.FEATURES[feature].dim)
        komo.add_objective([], FS.position, ["l_gripper"], OT.sos, [1.0], [0.3, 0.3, 0.9])
        x = C0.get_joint_state() + 0.1
        r, J = komo.evaluate(x)
        return r, J, komo.solve(), komo._program().numpy

    r, J, path, numpy_objectives = residuals()
    assert numpy_objectives == []
    monkeypatch.setitem(features.FEATURES, feature, dataclasses.replace(features.FEATURES[feature], kernel=None))
    r2, J2, path2, numpy_objectives = residuals()
    assert numpy_objectives == [0]
    np.testing.assert_allclose(r2, r, atol=1e-12)
    np.testing.assert_allclose(J2, J, atol=1e-12)
    np.testing.assert_allclose(path2, path, atol=1e-6)
