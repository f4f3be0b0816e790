import mujoco
import numpy as np
import pytest

from manip_env import ObjectSpec, SceneSpec, build_scene, scene_path
from manip_env.errors import InvalidOptionError, ManipEnvError


def _model(spec=SceneSpec()):
    return mujoco.MjModel.from_xml_string(build_scene(spec).to_xml_string())


def test_home_tcp_pose_matches_rai():
    m = mujoco.MjModel.from_xml_path(str(scene_path("panda_single")))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_forward(m, d)
    site = d.site("l_gripper")
    np.testing.assert_allclose(site.xpos, [0.0, 0.2763, 1.2668], atol=1e-3)
    rai_rot = np.array([[0.282, -0.960, 0.0], [0.842, 0.247, -0.479], [0.460, 0.135, 0.878]])
    np.testing.assert_allclose(site.xmat.reshape(3, 3), rai_rot, atol=1e-3)


def test_seed_frame_names_exist():
    m = _model()
    assert m.site("l_gripper").id >= 0
    for geom in ("l_palm", "table"):
        assert m.geom(geom).id >= 0
    for body in ("l_finger1", "l_finger2", "table"):
        assert m.body(body).id >= 0


def test_home_has_no_contacts_and_limits():
    m = _model(SceneSpec(objects=(ObjectSpec("box", size=(0.06, 0.06, 0.06), pos=(-0.25, 0.1, 0.68)),)))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_forward(m, d)
    robot_bodies = set(np.flatnonzero(m.body_rootid == m.body("panda_base").id))
    assert len(robot_bodies) == 12
    touched = {m.geom_bodyid[c.geom1] for c in d.contact[:d.ncon]} | {m.geom_bodyid[c.geom2] for c in d.contact[:d.ncon]}
    assert not robot_bodies & touched and d.ncon <= 1  # at most the box resting on the table
    np.testing.assert_allclose(m.jnt_range[:7, 0], [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
    np.testing.assert_allclose(m.actuator_forcerange[:7, 1], [87] * 4 + [12] * 3)
    assert m.actuator_forcerange[7, 1] == 70


def test_objects_and_obstacles_compose():
    spec = SceneSpec(objects=(ObjectSpec("a", "cylinder", (0.1, 0.02)), ObjectSpec("b", "capsule", (0.1, 0.02))),
                     obstacles=(ObjectSpec("wall", "box", (0.04, 0.2, 0.1), pos=(0, 0.3, 0.7)),))
    m = _model(spec)
    assert m.geom("a").type == mujoco.mjtGeom.mjGEOM_CYLINDER
    np.testing.assert_allclose(m.geom("a").size[:2], [0.02, 0.05])
    assert m.body("wall").jntnum == 0 and m.body("a").jntnum == 1


@pytest.mark.parametrize("kwargs", [dict(shape="cone"), dict(shape="box", size=(0.1, 0.1)),
                                    dict(shape="capsule", size=(0.1, -0.1)), dict(mass=0.0),
                                    dict(size=(np.nan, 0.1, 0.1))])
def test_bad_object_specs(kwargs):
    with pytest.raises(InvalidOptionError):
        ObjectSpec("x", **kwargs)


def test_duplicate_and_reserved_names():
    with pytest.raises(ManipEnvError, match="table"):
        SceneSpec(objects=(ObjectSpec("table"),))
    with pytest.raises(ManipEnvError, match="'a'"):
        SceneSpec(objects=(ObjectSpec("a"), ObjectSpec("a")))


def test_unknown_scene_name_lists_valid():
    with pytest.raises(InvalidOptionError, match="panda_single"):
        scene_path("kitchen")


def test_rounded_box_is_its_hull_in_mujoco():
    """A box with rounding (rai's ssBox) is a mesh: the hull of points on its rounded surface. A
    probe off a corner, along the diagonal, is farther from it than from the sharp box by
    r (sqrt(3) - 1), as the planner's ssBox says."""
    r, delta, probe = 0.01, 0.01, 0.005
    box = ObjectSpec("box", "box", (0.06, 0.08, 0.04), (0.0, 0.4, 0.9), rounding=r)
    u = np.ones(3) / np.sqrt(3)
    tip = np.array(box.pos) + np.array(box.size) / 2
    ball = ObjectSpec("ball", "capsule", (1e-4, probe), tuple(tip + u * (delta + probe)))
    m = _model(SceneSpec(objects=(box,), obstacles=(ball,)))
    assert m.geom("box").type[0] == mujoco.mjtGeom.mjGEOM_MESH
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    dist = mujoco.mj_geomDistance(m, d, m.geom("box").id, m.geom("ball").id, 1.0, None)
    assert dist == pytest.approx(delta + r * (np.sqrt(3) - 1), abs=2e-4)  # the sharp box: delta


@pytest.mark.parametrize("kwargs", [dict(shape="box", size=(0.06, 0.06, 0.06), rounding=0.03),
                                    dict(shape="box", size=(0.06, 0.06, 0.06), rounding=-0.001),
                                    dict(shape="cylinder", size=(0.1, 0.03), rounding=0.005)])
def test_bad_rounding(kwargs):
    with pytest.raises(InvalidOptionError, match="rounding"):
        ObjectSpec("obj", **kwargs)


def test_contact_check_sees_obstacles_and_the_held_object():
    from manip_env import robot
    from manip_env.scene import ContactCheck, scene_xml

    q = robot.READY_Q
    m = mujoco.MjModel.from_xml_string(scene_xml(SceneSpec(cameras=False)))
    d = mujoco.MjData(m)
    d.qpos[:7] = q
    mujoco.mj_kinematics(m, d)
    tcp = d.site(robot.TCP_SITE).xpos.copy()
    assert not ContactCheck().collides(q)
    block = ObjectSpec("block", "box", (0.05, 0.05, 0.05), tuple(tcp + [0, 0, 0.12]))  # above the hand
    assert ContactCheck((block,)).collides(q)
    beside = ObjectSpec("beside", "box", (0.05, 0.05, 0.3), tuple(tcp + [0.2, 0, 0]))
    assert not ContactCheck((beside,)).collides(q)
    held = ObjectSpec("held", "box", (0.36, 0.05, 0.05))  # held at the TCP, reaching 18 cm to either side
    assert ContactCheck((beside,), held).collides(q)


def test_scene_xml_is_built_once_per_spec():
    """scene_xml keeps the text of each spec (a build takes ~30 ms); a spec holding lists (not
    hashable) is built each time, with the same text."""
    from manip_env.scene import scene_xml

    spec = SceneSpec(objects=(ObjectSpec("box", size=(0.05, 0.05, 0.05), pos=(0.1, 0.2, 0.68)),))
    assert scene_xml(spec) is scene_xml(SceneSpec(objects=(ObjectSpec("box", size=(0.05, 0.05, 0.05),
                                                                        pos=(0.1, 0.2, 0.68)),)))
    listed = SceneSpec(objects=(ObjectSpec("box", size=[0.05, 0.05, 0.05], pos=[0.1, 0.2, 0.68]),))
    assert scene_xml(listed) == scene_xml(spec)
    assert 'name="box"' in scene_xml(spec) and scene_xml(spec) != scene_xml(SceneSpec())
