"""MJCF in and out of a Config: ``add_mjcf`` builds frames from a model compiled by MuJoCo;
``config_to_mjcf`` and ``render_config`` turn a Config back into a static MuJoCo scene."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from planners.errors import InvalidArgumentError
from planners.geom.rotations import axis_angle_mat, mat_to_quat, quat_to_mat
from planners.geom.shapes import ST
from planners.kin.joints import JT

if TYPE_CHECKING:  # annotations only: Config imports this module
    import mujoco

    from planners.kin.config import Config


def _axis_alignment(axis: np.ndarray) -> np.ndarray:
    """A rotation taking local z onto ``axis`` (unit)."""
    z = np.array([0.0, 0.0, 1.0])
    v, c = np.cross(z, axis), float(z @ axis)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    return axis_angle_mat(v / np.linalg.norm(v), np.arccos(np.clip(c, -1, 1)))


def load_mjcf(source) -> "mujoco.MjModel":
    """A compiled MuJoCo model from an ``MjModel`` (returned as it is), MJCF text (a str starting
    with '<') or a file path (str or Path)."""
    import mujoco

    if isinstance(source, mujoco.MjModel):
        return source
    if isinstance(source, str) and source.lstrip().startswith("<"):
        try:
            return mujoco.MjModel.from_xml_string(source)
        except ValueError as exc:
            raise InvalidArgumentError(f"MJCF text does not compile: {exc}") from None
    if not isinstance(source, (str, Path)):
        raise InvalidArgumentError(f"MJCF source {type(source).__name__}: expected an MjModel, MJCF text or a path")
    path = Path(source)
    if not path.exists():
        raise InvalidArgumentError(f"MJCF file {str(path)!r} does not exist")
    return mujoco.MjModel.from_xml_path(str(path))


def add_mjcf(C: Config, m: "mujoco.MjModel") -> None:
    """Frames from an MJCF model compiled by MuJoCo, at its 'home' keyframe if it has one.

    Bodies become frames (a hinge/slide joint becomes hingeZ/transZ after turning the frame so
    that z is the joint axis; free-jointed bodies become fixed frames at their current pose);
    a geom becomes a shape on its body's frame when it has the body's name (or is the body's only
    unnamed geom) and sits at the body origin, else a child frame; sites and cameras become marker
    frames. Joints coupled by an equality constraint (the gripper's fingers) are passive.
    """
    import mujoco

    d = mujoco.MjData(m)
    key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "home")
    if key >= 0:
        mujoco.mj_resetDataKeyframe(m, d, key)
    mujoco.mj_forward(m, d)
    coupled = set()
    for e in range(m.neq):
        if int(m.eq_type[e]) == int(mujoco.mjtEq.mjEQ_JOINT):
            coupled |= {int(m.eq_obj1id[e]), int(m.eq_obj2id[e])}

    def body_name(b: int) -> str:
        return m.body(b).name or f"body{b}"

    # frame of each body: rotation applied to its children's coordinates (axis alignment), anchor offset
    child_rot: dict[int, np.ndarray] = {0: np.eye(3)}
    child_off: dict[int, np.ndarray] = {0: np.zeros(3)}
    for b in range(1, m.nbody):
        name = body_name(b)
        if name in C._frames:
            raise InvalidArgumentError(f"MJCF body {name!r} clashes with an existing frame")
        par = int(m.body_parentid[b])
        Rpar_fix, off = child_rot[par], child_off[par]
        R = Rpar_fix.T @ quat_to_mat(m.body_quat[b])
        p = Rpar_fix.T @ (m.body_pos[b] - off)
        jnts = [j for j in range(m.njnt) if m.jnt_bodyid[j] == b]
        free = any(int(m.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_FREE) for j in jnts)
        fd = C.add_frame(name, None if (par == 0 or free) else body_name(par))._d
        fix, anchor = np.eye(3), np.zeros(3)
        if free:
            R, p = d.xmat[b].reshape(3, 3).copy(), d.xpos[b].copy()
        elif jnts:
            if len(jnts) > 1:
                raise InvalidArgumentError(f"MJCF body {name!r} has {len(jnts)} joints; one per body is supported")
            j = jnts[0]
            jt = int(m.jnt_type[j])
            anchor = m.jnt_pos[j].copy()
            p = p + R @ anchor
            qadr = m.jnt_qposadr[j]
            if jt in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
                fix = _axis_alignment(m.jnt_axis[j] / np.linalg.norm(m.jnt_axis[j]))
                R = R @ fix
                fd.joint = JT.hingeZ if jt == int(mujoco.mjtJoint.mjJNT_HINGE) else JT.transZ
                fd.q = np.array([d.qpos[qadr]])
                if m.jnt_limited[j]:
                    fd.limits = m.jnt_range[j].reshape(1, 2).copy()
            else:  # ball
                fd.joint, fd.q = JT.quatBall, np.zeros(3)
            fd.active = j not in coupled
            fd.armature, fd.damping = float(m.dof_armature[m.jnt_dofadr[j]]), float(m.dof_damping[m.jnt_dofadr[j]])
            jname = m.joint(j).name
            if jname and jname != name and jname not in C._frames:
                C._joint_aliases[jname] = name
        fd.pos, fd.quat = p, mat_to_quat(R)
        fd.mass = float(m.body_mass[b])
        Ri = fix.T @ quat_to_mat(m.body_iquat[b])  # inertial axes in the frame's (axis-aligned) axes
        fd.com = fix.T @ (m.body_ipos[b] - anchor)
        fd.inertia = Ri @ np.diag(m.body_inertia[b]) @ Ri.T
        child_rot[b], child_off[b] = fix, anchor

    for g in range(m.ngeom):
        b = int(m.geom_bodyid[g])
        shape = _mj_shape(m, g)
        if shape is None:
            continue
        st, size = shape
        gname = m.geom(g).name
        R = child_rot[b].T @ quat_to_mat(m.geom_quat[g])
        p = child_rot[b].T @ (m.geom_pos[g] - child_off[b])
        at_origin = np.allclose(p, 0, atol=1e-9) and np.allclose(R, np.eye(3), atol=1e-9)
        owner = body_name(b) if b > 0 else None
        unnamed_only = not gname and sum(m.geom_bodyid == b) == 1
        if owner is not None and at_origin and (gname == owner or unnamed_only) and C._frames[owner].shape is None:
            f = C._frames[owner]
        else:
            fname = gname or f"{owner or 'world'}_geom{g}"
            if fname in C._frames:
                fname = f"{fname}_shape"
            f = C.add_frame(fname, owner)._d
            f.pos, f.quat = p, mat_to_quat(R)
        f.shape, f.size = st, size
        f.color = m.geom_rgba[g].copy()
        f.contact = int(bool(m.geom_contype[g] or m.geom_conaffinity[g]))

    for kind, n, bodyid, pos, quat in (("site", m.nsite, m.site_bodyid, m.site_pos, m.site_quat),
                                       ("camera", m.ncam, m.cam_bodyid, m.cam_pos, m.cam_quat)):
        for i in range(n):
            b = int(bodyid[i])
            obj = m.site(i) if kind == "site" else m.cam(i)
            name = obj.name or f"{kind}{i}"
            if name in C._frames:
                continue
            f = C.add_frame(name, body_name(b) if b > 0 else None)._d
            f.pos = child_rot[b].T @ (pos[i] - child_off[b])
            f.quat = mat_to_quat(child_rot[b].T @ quat_to_mat(quat[i]))
            f.shape, f.size, f.contact = ST.marker, np.array([0.03]), 0

    for e in range(m.neq):  # joint equalities: the second joint mirrors the first
        if int(m.eq_type[e]) == int(mujoco.mjtEq.mjEQ_JOINT):
            a, b = (body_name(int(m.jnt_bodyid[m.eq_obj1id[e]])), body_name(int(m.jnt_bodyid[m.eq_obj2id[e]])))
            C._coupled.setdefault(a, []).append(b)
            C._coupled.setdefault(b, []).append(a)
    for sig in m.exclude_signature:
        b1, b2 = int(sig) >> 16, int(sig) & 0xFFFF
        C.collision_excludes.add(frozenset((body_name(b1), body_name(b2))))


def _mj_shape(m, g: int) -> tuple[ST, np.ndarray] | None:
    import mujoco

    t, s = int(m.geom_type[g]), m.geom_size[g]
    if t == int(mujoco.mjtGeom.mjGEOM_BOX):
        return ST.box, 2 * s[:3]
    if t == int(mujoco.mjtGeom.mjGEOM_CAPSULE):
        return ST.capsule, np.array([2 * s[1], s[0]])
    if t == int(mujoco.mjtGeom.mjGEOM_CYLINDER):
        return ST.cylinder, np.array([2 * s[1], s[0]])
    if t == int(mujoco.mjtGeom.mjGEOM_SPHERE):
        return ST.sphere, np.array([s[0]])
    if t == int(mujoco.mjtGeom.mjGEOM_ELLIPSOID):
        return ST.sphere, np.array([float(np.max(s[:3]))])
    return None  # planes, meshes, height fields: not part of the planning model


def config_to_mjcf(C: Config, markers: bool = False) -> str:
    """A static MJCF scene with every shape of the Config at its current world pose."""
    geoms = []
    for d in C.frames():
        if d.shape is None or (d.shape == ST.marker and not markers) or d.shape == ST.mesh:
            continue
        R, p = C._world_of(d.name)
        q = mat_to_quat(R)
        s = d.size
        if d.shape in (ST.box, ST.ssBox):
            typ, size = "box", s[:3] / 2
        elif d.shape in (ST.capsule, ST.cylinder, ST.ssCylinder):
            typ, size = ("capsule" if d.shape == ST.capsule else "cylinder"), [s[1], s[0] / 2]
        elif d.shape == ST.sphere:
            typ, size = "sphere", [s[0]]
        else:
            typ, size = "sphere", [0.005]
        rgba = " ".join(f"{c:.3f}" for c in d.color)
        geoms.append(f'<geom type="{typ}" size="{" ".join(f"{v:.6f}" for v in size)}" '
                     f'pos="{p[0]:.6f} {p[1]:.6f} {p[2]:.6f}" quat="{q[0]:.6f} {q[1]:.6f} {q[2]:.6f} {q[3]:.6f}" '
                     f'rgba="{rgba}" contype="0" conaffinity="0"/>')
    return ("<mujoco><visual><global offwidth=\"1280\" offheight=\"960\"/></visual><worldbody>"
            '<light pos="0 0 3" dir="0 0 -1" diffuse=".6 .6 .6"/>'
            '<camera name="view" pos="0 1.5 1.6" xyaxes="-1 0 0 0 -0.447 0.894"/>'
            + "".join(geoms) + "</worldbody></mujoco>")


def render_config(C: Config, width: int = 480, height: int = 360, camera: str | None = None) -> np.ndarray:
    import mujoco

    m = mujoco.MjModel.from_xml_string(config_to_mjcf(C))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    with mujoco.Renderer(m, height, width) as r:
        r.update_scene(d, camera=camera or "view")
        return r.render().copy()
