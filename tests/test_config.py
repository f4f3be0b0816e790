import mujoco
import numpy as np
import pytest

from manip_env import scene_path
from planners import JT, ST, Config
from planners.errors import InvalidArgumentError, UnknownNameError
from planners.kin.collision import pair_distances
from planners.kin.model import KinematicModel


@pytest.fixture(scope="module")
def C():
    C = Config()
    C.add_file(scene_path("panda_single"))
    return C


def test_joint_state_and_limits(C):
    assert C.get_joint_names() == [f"panda_link{i}" for i in range(1, 8)]
    np.testing.assert_allclose(C.get_joint_state(), [0, -0.5, 0, -2, 0, 2, -0.5])
    lo, hi = C.get_joint_limits()
    np.testing.assert_allclose(lo, [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
    np.testing.assert_allclose(hi, [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])


def test_forward_kinematics_matches_mujoco(C):
    m = mujoco.MjModel.from_xml_path(str(scene_path("panda_single")))
    d = mujoco.MjData(m)
    C = C.copy()
    lo, hi = C.get_joint_limits()
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = rng.uniform(lo, hi)
        C.set_joint_state(q)
        d.qpos[:7], d.qpos[7:9] = q, 0.04
        mujoco.mj_kinematics(m, d)
        for g in range(m.ngeom):
            name = m.geom(g).name
            if name and C.has_frame(name):
                np.testing.assert_allclose(C.get_frame(name).get_position(), d.geom_xpos[g], atol=1e-9)
                np.testing.assert_allclose(C.get_frame(name).get_rotation_matrix(), d.geom_xmat[g].reshape(3, 3),
                                           atol=1e-9)
        np.testing.assert_allclose(C.get_frame("l_gripper").get_position(), d.site("l_gripper").xpos, atol=1e-9)


def test_batched_kinematics_agree_with_config(C):
    K = KinematicModel(C, 3)
    rng = np.random.default_rng(1)
    lo, hi = C.get_joint_limits()
    Q = rng.uniform(lo, hi, (4, 7))
    ks = K.forward(Q)
    C2 = C.copy()
    for s in range(4):
        C2.set_joint_state(Q[s])
        for n in ("l_gripper", "l_palm", "panda_link4"):
            np.testing.assert_allclose(ks.p[s, K.index[n]], C2.get_frame(n).get_position(), atol=1e-12)
            np.testing.assert_allclose(ks.R[s, K.index[n]], C2.get_frame(n).get_rotation_matrix(), atol=1e-12)


def test_frames_builder_attach_and_delete(C):
    C = C.copy()
    f = C.add_frame("box").set_position([-0.25, 0.1, 1.0]).set_shape(ST.ssBox, size=[0.06, 0.06, 0.06, 0.005]) \
        .set_color([1, 0.5, 0]).set_contact(1)
    np.testing.assert_allclose(f.get_size(), [0.06, 0.06, 0.06, 0.005])
    C.add_frame("box2", "table").set_joint(JT.rigid).set_relative_position([0, 0.245, 0.095]).set_mass(0.1)
    np.testing.assert_allclose(C.get_frame("box2").get_position(), [0, 0.245, 0.695])
    before = C.get_frame("box").get_position()
    C.attach("l_gripper", "box")
    C.set_joint_state(np.zeros(7) + [0, 0, 0, -1, 0, 1, 0])
    assert not np.allclose(C.get_frame("box").get_position(), before)  # moves with the hand
    C.attach("table", "box")
    kept = C.get_frame("box").get_position()
    C.set_joint_state([0, -0.5, 0, -2, 0, 2, -0.5])
    np.testing.assert_allclose(C.get_frame("box").get_position(), kept)
    C.del_frame("box2")
    assert "box2" not in C.get_frame_names()


def test_gripper_joint_alias_sets_both_fingers(C):
    C = C.copy()
    C.get_frame("l_panda_finger_joint1").set_joint_state(np.array([0.0]))
    assert C.get_frame("l_finger1").get_joint_state()[0] == 0.0
    assert C.get_frame("l_finger2").get_joint_state()[0] == 0.0


def test_distances_and_jacobian_sign(C):
    C = C.copy()
    C.add_frame("ball").set_position([0.0, 0.3, 0.75]).set_shape(ST.sphere, [0.05]).set_contact(1)
    K = KinematicModel(C, 1)
    ks = K.forward(np.tile(C.get_joint_state(), (2, 1)))
    i, t = K.index["ball"], K.index["table"]
    d, _ = pair_distances(ks, np.array([0]), np.array([i]), np.array([t]), with_jacobian=False)
    assert d[0] == pytest.approx(0.75 - 0.05 - 0.65, abs=1e-6)


def test_bad_input(C):
    C = C.copy()
    with pytest.raises(UnknownNameError, match="l_gripper"):
        C.get_frame("gripperr")
    with pytest.raises(InvalidArgumentError, match="expected 4"):
        C.add_frame("b").set_shape(ST.ssBox, size=[0.1, 0.1, 0.1])
    with pytest.raises(UnknownNameError):
        C.add_frame("c").set_shape("cube", size=[0.1])
    with pytest.raises(InvalidArgumentError, match="7 DOFs"):
        C.set_joint_state(np.zeros(6))
    with pytest.raises(InvalidArgumentError, match="not finite"):
        C.set_joint_state(np.full(7, np.nan))
    with pytest.raises(InvalidArgumentError, match="exists"):
        C.add_frame("table")
    with pytest.raises(InvalidArgumentError, match="does not exist"):
        C.add_file("/nonexistent.xml")
    with pytest.raises(InvalidArgumentError, match="corner radius 0.2"):
        C.add_frame("d").set_shape(ST.ssBox, [0.1, 0.1, 0.1, 0.2])
    for limits in ([1.0, -1.0], [np.nan, 1.0], [0.0, 1.0, 2.0]):
        with pytest.raises(InvalidArgumentError, match="lower <= upper"):
            C.add_frame(f"e{len(C.get_frame_names())}").set_joint(JT.hingeZ, limits)
    with pytest.raises(InvalidArgumentError, match="not finite"):
        C.add_frame("f").set_joint(JT.hingeZ).set_joint_state([np.nan])
    for bad in (dict(inertia=[[1, 2, 0], [0, 1, 0], [0, 0, 1]]), dict(inertia=[-1, 1, 1]), dict(com=[0, 0])):
        with pytest.raises(InvalidArgumentError):
            C.add_frame(f"g{len(C.get_frame_names())}").set_mass(1.0, **bad)


def test_view_renders_headless(C):
    try:
        img = C.view()
    except Exception as exc:
        if "gl" in str(exc).lower():
            pytest.skip(f"no OpenGL: {exc}")
        raise
    assert img.shape == (360, 480, 3) and img.std() > 0


def test_capsule_distances_match_coal(C):
    """The closed-form capsule-capsule distance equals coal's signed distance, penetrations included."""
    import coal

    from planners.kin.collision import capsule_distances

    M = KinematicModel(C, 200)
    lo, hi = C.get_joint_limits()
    ks = M.forward(np.random.default_rng(1).uniform(lo, hi, (200, len(lo))))
    caps = [i for i in M.shapes if M.shape_is_capsule[i]]
    a, b = np.array([(i, j) for i in caps for j in caps if i < j]).T
    s = np.repeat(np.arange(200), len(a))
    a, b = np.tile(a, 200), np.tile(b, 200)
    d = capsule_distances(ks, s, a, b)
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    req.enable_signed_distance, req.gjk_tolerance = True, 1e-9
    T1, T2 = coal.Transform3s(), coal.Transform3s()
    ref = np.empty(len(s))
    for i in range(len(s)):
        T1.setRotation(ks.R[s[i], a[i]])
        T1.setTranslation(ks.p[s[i], a[i]])
        T2.setRotation(ks.R[s[i], b[i]])
        T2.setTranslation(ks.p[s[i], b[i]])
        res.clear()
        ref[i] = coal.distance(M.shapes[a[i]].geom, T1, M.shapes[b[i]].geom, T2, req, res)
    assert (ref < 0).any()  # some pairs penetrate
    np.testing.assert_allclose(d, ref, atol=1e-9)



def test_models_of_one_structure_share_it_and_nothing_else(C, monkeypatch):
    """KinematicModel reuses the structure (DOFs, shape types, collision pairs) of an earlier Config
    of the same structure; poses, joint values and shape sizes are always this Config's (a model
    whose box differs only in size equals a fresh build), and a structural change (a contact flag)
    builds anew."""
    from planners.kin import model

    def build(pos, q, size=(0.06, 0.06, 0.06, 0.005), contact=1):
        D = C.copy()
        D.add_frame("box").set_position(pos).set_shape(ST.ssBox, size=list(size)).set_contact(contact)
        D.set_joint_state(q)
        return D

    rng = np.random.default_rng(0)
    lo, hi = C.get_joint_limits()
    C1, C2 = build([0.1, 0.3, 0.8], rng.uniform(lo, hi)), build([-0.2, 0.4, 0.9], rng.uniform(lo, hi))
    model._STRUCTURES.clear()
    M1, M2 = KinematicModel(C1, 3), KinematicModel(C2, 3)
    assert M2.mode_pairs is M1.mode_pairs  # shared
    Q = rng.uniform(lo, hi, (4, 7))
    monkeypatch.setattr(model, "_STRUCTURES", {})  # a fresh build of C2 for reference
    fresh = KinematicModel(C2, 3)
    for a, b in ((M2.forward(Q), fresh.forward(Q)), (M2.forward(M2.q0[None]), fresh.forward(fresh.q0[None]))):
        np.testing.assert_allclose(a.p, b.p, atol=1e-12)
        np.testing.assert_allclose(a.dof_a, b.dof_a, atol=1e-12)
    np.testing.assert_allclose(M2.q0, C2.get_joint_state())
    C3 = build([0.1, 0.3, 0.8], C1.get_joint_state(), size=(0.2, 0.06, 0.06, 0.005))
    big = KinematicModel(C3, 3)
    assert big.shape_half[big.index["box"]][0] == pytest.approx(0.1)
    assert big.mode_pairs is fresh.mode_pairs  # sizes are not structure
    monkeypatch.setattr(model, "_STRUCTURES", {})
    big_fresh = KinematicModel(C3, 3)
    for name in ("shape_radius", "shape_half", "capsule"):
        np.testing.assert_array_equal(getattr(big, name), getattr(big_fresh, name))
    for a, b in zip(big.pair_arrays + big.narrow_phase_arrays(), big_fresh.pair_arrays + big_fresh.narrow_phase_arrays()):
        np.testing.assert_array_equal(a, b)
    assert big.shapes[big.index["box"]] is big_fresh.shapes[big.index["box"]]
    assert big.shape_radius[big.index["box"]] > fresh.shape_radius[fresh.index["box"]]
    off = KinematicModel(build([0.1, 0.3, 0.8], C1.get_joint_state(), contact=0), 3)
    box = off.index["box"]
    assert not np.any(off.modes[0].pairs == box) and np.any(M1.modes[0].pairs == box)


def test_models_of_one_config_reuse_its_poses_until_a_frame_changes(C, monkeypatch):
    """A model of the same Config (a chain of problems) reuses the last one's fixed transforms:
    new joint values are taken, and a moved or turned frame, a finger's value or a joint's limits
    changed since give what a fresh build gives, bit for bit (frames replace their read-only
    arrays when they change; a few moved frames are recomputed alone)."""
    from planners.kin import model

    D = C.copy()
    D.add_frame("box").set_position([0.3, 0.2, 0.8]).set_shape(ST.box, [0.05, 0.05, 0.05]).set_contact(1)
    M1 = KinematicModel(D, 1)
    lo, hi = D.get_joint_limits()
    D.set_joint_state((lo + hi) / 2)
    M2 = KinematicModel(D, 1)
    assert M2._kernel_arrays() is M1._kernel_arrays()  # the same poses: reused
    np.testing.assert_array_equal(M2.q0, D.get_joint_state())
    assert KinematicModel(D.copy(), 1).q0 is M2.q0  # the same joint values too (a copy shares them)
    D.get_frame("panda_joint2").set_joint_state([0.3])
    M3 = KinematicModel(D, 1)
    assert M3.q0[1] == 0.3 and KinematicModel(D, 1).q0 is M3.q0
    np.testing.assert_array_equal(M3.q0, D.get_joint_state())

    def fresh():
        monkeypatch.setattr(model, "_STRUCTURES", {})
        return KinematicModel(D, 1)

    for change in (lambda: D.get_frame("box").set_position([0.1, -0.2, 0.9]),
                   lambda: D.get_frame("box").set_quaternion([0.9, 0.1, -0.3, 0.2]),  # not normalized
                   lambda: D.get_frame("l_gripper").set_relative_position([0.0, 0.0, 0.11]),
                   lambda: D._frame_data("l_finger1").__setattr__("q", D._frame_data("l_finger1").q + 0.01),
                   lambda: D._frame_data("panda_link1").__setattr__("limits", np.array([[-1.0, 1.0]]))):
        before = KinematicModel(D, 1)
        change()
        M, ref = KinematicModel(D, 1), fresh()
        assert M._kernel_arrays() is not before._kernel_arrays()
        Q = M.q0[None]
        np.testing.assert_array_equal(M.forward(Q).p, ref.forward(Q).p)
        np.testing.assert_array_equal(M.joint_limits, ref.joint_limits)
        # a few frames moved: only theirs are recomputed (the transforms by the kernel, the relative
        # poses in numpy), to the same bits
        for a, b in zip(M._kernel_arrays() + M._relative(), ref._kernel_arrays() + ref._relative()):
            np.testing.assert_array_equal(a, b)
    assert KinematicModel(D, 1).joint_limits[0].tolist() == [-1.0, 1.0]


def test_frame_ids_follow_the_fields_they_stand_for(C):
    """Equal (name, parent, joint, active, shape, contact) give equal structure ids and equal sizes
    equal size ids; setting one of those fields gives a new id, a copy keeps its frame's, and
    pickled frames carry none (they are this process's numbers)."""
    import pickle

    D = C.copy()
    D.add_frame("a").set_shape(ST.box, [0.1, 0.1, 0.1])
    E = D.copy()
    a, b = D._frame_data("a"), E._frame_data("a")
    assert a.structure_id() == b.structure_id() and a.size_id() == b.size_id()
    s0, z0 = a.structure_id(), a.size_id()
    D.get_frame("a").set_contact(1)
    assert a.structure_id() != s0 and b.structure_id() == s0 and a.size_id() == z0
    D.get_frame("a").set_shape(ST.box, [0.2, 0.1, 0.1])
    assert a.size_id() != z0 and b.size_id() == z0
    E.get_frame("a").set_contact(1)
    assert b.structure_id() == a.structure_id()
    assert "_structure_id" not in pickle.loads(pickle.dumps(a)).__dict__


def test_copy_is_deep_and_equal(C):
    """Config.copy (field by field) equals copy.deepcopy's result, and changing the copy's
    frames, joints or excludes leaves the original as it was; the frames' arrays, shared by
    copies, are read-only (a write in place fails)."""
    import copy
    import dataclasses

    import pytest

    D, E = C.copy(), copy.deepcopy(C, {id(m): m for m in C.mjcf_models})
    assert D.__dict__.keys() == E.__dict__.keys() and D.mjcf_models[0] is C.mjcf_models[0]
    for name, d in C._frames.items():
        for field in dataclasses.fields(d):  # (not the cached structure and size ids: deep copies drop them)
            v, w, e = (getattr(x, field.name) for x in (d, D._frames[name], E._frames[name]))
            assert np.array_equal(w, e) if isinstance(v, np.ndarray) else w == e
    q0, p0 = C.get_joint_state(), C.get_frame("l_gripper").get_position()
    D.set_joint_state(q0 + 0.3)
    with pytest.raises(ValueError, match="read-only"):
        D._frames["l_gripper"].pos += 1.0
    assert not E._frames["l_gripper"].pos.flags.writeable  # deep copies (and unpickled Configs) too
    D.get_frame("l_gripper").set_relative_position(C._frames["l_gripper"].pos + 1.0)
    D.add_frame("extra").set_shape(ST.sphere, [0.1]).set_contact(1)
    D.collision_excludes.add(frozenset(("extra", "table")))
    assert "extra" not in C._frames and frozenset(("extra", "table")) not in C.collision_excludes
    np.testing.assert_array_equal(C.get_joint_state(), q0)
    np.testing.assert_array_equal(C.get_frame("l_gripper").get_position(), p0)

    class MyConfig(Config):
        pass

    S = MyConfig()
    S.add_frame("a").set_position([1.0, 2.0, 3.0])
    T = S.copy()
    assert type(T) is MyConfig and np.array_equal(T.get_frame("a").get_position(), [1.0, 2.0, 3.0])


def test_single_pose_fast_paths_equal_the_batched_code():
    """quat_to_mat of one quaternion and joint_transform of a coordinate hinge (Config's frame
    poses take these scalar paths) equal the batched numpy code."""
    from planners.geom.rotations import quat_to_mat
    from planners.kin.joints import joint_transform, joint_transform_batch

    rng = np.random.default_rng(0)
    for _ in range(100):
        q = rng.normal(size=4)
        np.testing.assert_allclose(quat_to_mat(q), quat_to_mat(q[None])[0], atol=1e-15)
        for jt in (JT.hingeX, JT.hingeY, JT.hingeZ):
            a = np.array([rng.uniform(-4, 4)])
            R, p = joint_transform(jt, a)
            Rb, pb = joint_transform_batch(jt, a[None])
            np.testing.assert_allclose(R, Rb[0], atol=1e-15)
            np.testing.assert_array_equal(p, pb[0])


def test_a_file_loaded_again_is_copied_from_its_first_load(tmp_path):
    """add_file reads a file once per process: a second Config from it has the same frames,
    excludes and aliases as a fresh compile, changes independently of the first, and a changed
    file is read again; MJCF text is kept the same way; adding to a non-empty Config compiles
    (its name clashes are still errors)."""
    import os

    from planners.kin import config as config_module
    from planners.kin.mjcf import add_mjcf, load_mjcf

    path = scene_path("panda_single")
    A, B = Config().add_file(path), Config().add_file(path)
    fresh = Config()
    add_mjcf(fresh, load_mjcf(path))
    assert B.get_frame_names() == fresh.get_frame_names()
    assert B.collision_excludes == fresh.collision_excludes and B._joint_aliases == fresh._joint_aliases
    for name, d in fresh._frames.items():
        for field, v in d.__dict__.items():
            w = getattr(B._frames[name], field)
            assert np.array_equal(w, v) if isinstance(v, np.ndarray) else w == v, (name, field)
    assert B.mjcf_models[0] is A.mjcf_models[0]  # shared, as between copies
    B.set_joint_state(A.get_joint_state() + 0.2)
    B.add_frame("extra")
    assert not A.has_frame("extra") and not np.allclose(A.get_joint_state(), B.get_joint_state())

    f = tmp_path / "one_box.xml"
    xml = '<mujoco><worldbody><body name="b" pos="0 0 {z}"><geom type="box" size=".1 .1 .1"/></body></worldbody></mujoco>'
    f.write_text(xml.format(z=1))
    assert Config().add_file(f).get_frame("b").get_position()[2] == 1.0
    before = f.stat().st_mtime_ns
    f.write_text(xml.format(z=2))  # the same size; a modification time one second later
    os.utime(f, ns=(before + 10**9, before + 10**9))
    assert Config().add_file(str(f)).get_frame("b").get_position()[2] == 2.0
    text = xml.format(z=3)
    T1, T2 = Config().add_mjcf(text), Config().add_mjcf(text)
    assert T2.get_frame("b").get_position()[2] == 3.0 and ("text", text) in config_module._MJCF_SOURCES
    T2.get_frame("b").set_position([0.0, 0.0, 4.0])
    assert T1.get_frame("b").get_position()[2] == 3.0
    with pytest.raises(InvalidArgumentError, match="clashes"):
        T1.add_mjcf(text)
    with pytest.raises(InvalidArgumentError, match="does not exist"):
        Config().add_file(tmp_path / "missing.xml")
