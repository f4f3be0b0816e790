"""Config: the planning model, a tree of frames with joints and shapes (rai's Config).

Frames carry a pose relative to their parent, an optional joint applied after that pose,
and optionally a shape (type, size, colour, contact flag, mass). ``add_file`` reads any MJCF
(bodies, joints, geoms, sites become frames, joints and shapes) through MuJoCo's compiler.
Forward kinematics and Jacobians are computed here for many configurations at once
(``Kinematics``), which is what KOMO evaluates every iteration; distances between shapes come
from coal.
"""

from __future__ import annotations

import copy as _copy
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Sequence

import numpy as np

from planners import kernels, narrowphase
from planners.errors import InvalidArgumentError, UnknownNameError

COMPILED = True  # evaluate with the numba kernels (False: the numpy reference code)


class ST(Enum):
    """Shape types (rai's spellings). Sizes are full lengths: box [sx, sy, sz], ssBox [sx, sy, sz, r],
    capsule / cylinder / ssCylinder [length, radius], sphere [r], marker [size]."""

    box = 0
    sphere = 1
    capsule = 2
    cylinder = 3
    ssBox = 4
    ssCylinder = 5
    marker = 6
    mesh = 7

    __hash__ = object.__hash__  # members are singletons; Enum's name hash is slow in hot lookups


class JT(Enum):
    """Joint types (rai's spellings)."""

    none = 0
    rigid = 1
    hingeX = 2
    hingeY = 3
    hingeZ = 4
    transX = 5
    transY = 6
    transZ = 7
    transXY = 8
    transXYPhi = 9
    free = 10
    quatBall = 11

    __hash__ = object.__hash__


SIZE_LENGTHS = {ST.box: (3,), ST.ssBox: (4,), ST.capsule: (2,), ST.cylinder: (2,), ST.ssCylinder: (2, 3),
                ST.sphere: (1,), ST.marker: (1,), ST.mesh: (0, 1, 2, 3, 4)}

# Each joint type as a list of DOFs: (kind, local axis), kind 't' translation or 'r' rotation.
_X, _Y, _Z = np.eye(3)
JOINT_DOFS: dict[JT, list[tuple[str, np.ndarray]]] = {
    JT.none: [], JT.rigid: [],
    JT.hingeX: [("r", _X)], JT.hingeY: [("r", _Y)], JT.hingeZ: [("r", _Z)],
    JT.transX: [("t", _X)], JT.transY: [("t", _Y)], JT.transZ: [("t", _Z)],
    JT.transXY: [("t", _X), ("t", _Y)],
    JT.transXYPhi: [("t", _X), ("t", _Y), ("r", _Z)],
    JT.free: [("t", _X), ("t", _Y), ("t", _Z), ("v", _X), ("v", _Y), ("v", _Z)],  # v: rotation vector
    JT.quatBall: [("v", _X), ("v", _Y), ("v", _Z)],
}


# --- rotation helpers (quaternions are (w, x, y, z)) ------------------------------------
def quat_to_mat(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def mat_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] to unit quaternions [..., 4] with w >= 0."""
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    q = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    i = np.argmax(q, axis=-1)
    out = np.empty(R.shape[:-2] + (4,))
    s = np.sqrt(np.maximum(np.take_along_axis(q, i[..., None], -1)[..., 0], 1e-12)) * 2
    r21, r12, r02, r20, r10, r01 = R[..., 2, 1], R[..., 1, 2], R[..., 0, 2], R[..., 2, 0], R[..., 1, 0], R[..., 0, 1]
    cand = np.stack([
        np.stack([s / 4, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s], -1),
        np.stack([(r21 - r12) / s, s / 4, (r01 + r10) / s, (r02 + r20) / s], -1),
        np.stack([(r02 - r20) / s, (r01 + r10) / s, s / 4, (r12 + r21) / s], -1),
        np.stack([(r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, s / 4], -1)], -2)
    out = np.take_along_axis(cand, i[..., None, None], -2)[..., 0, :]
    out *= np.where(out[..., :1] < 0, -1.0, 1.0)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def skew(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    o = np.zeros(v.shape[:-1] + (3, 3))
    o[..., 0, 1], o[..., 0, 2], o[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    o[..., 1, 0], o[..., 2, 0], o[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return o


def axis_angle_mat(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations about unit axes [..., 3] by angles [...] (Rodrigues)."""
    K = skew(axis)
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def rotvec_mat(v: np.ndarray) -> np.ndarray:
    th = np.linalg.norm(v, axis=-1)
    safe = np.where(th < 1e-12, 1.0, th)
    return axis_angle_mat(v / safe[..., None], th)


def rotvec_left_jacobian(v: np.ndarray) -> np.ndarray:
    """J with  d exp(v) exp(v)^T = skew(J dv): world angular velocity per rotation-vector rate."""
    th = np.linalg.norm(v, axis=-1)[..., None, None]
    K = skew(v)
    small = th < 1e-6
    th_s = np.where(small, 1.0, th)
    a = np.where(small, 0.5, (1 - np.cos(th_s)) / th_s**2)
    b = np.where(small, 1.0 / 6.0, (th_s - np.sin(th_s)) / th_s**3)
    return np.eye(3) + a * K + b * (K @ K)


# --- frames ------------------------------------------------------------------------------
@dataclass
class FrameData:
    name: str
    parent: str | None
    pos: np.ndarray = field(default_factory=lambda: np.zeros(3))  # relative to parent, before the joint
    quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0, 0, 0]))
    joint: JT = JT.none
    q: np.ndarray = field(default_factory=lambda: np.zeros(0))  # joint values
    limits: np.ndarray | None = None  # [dofs, 2]
    active: bool = True
    shape: ST | None = None
    size: np.ndarray = field(default_factory=lambda: np.zeros(0))
    color: np.ndarray = field(default_factory=lambda: np.array([0.7, 0.7, 0.7, 1.0]))
    contact: int = 0
    mass: float = 0.0


class Frame:
    """A handle to one frame of a Config; setters return the frame for chaining (as rai)."""

    def __init__(self, config: "Config", name: str) -> None:
        self._C, self.name = config, name

    @property
    def _d(self) -> FrameData:
        return self._C._frame_data(self.name)

    # setters ---------------------------------------------------------------------------
    def set_position(self, pos: Sequence[float]) -> "Frame":
        """Set the world position [m] (the relative pose is adjusted)."""
        pos = _vec(pos, 3, "position")
        R, p = self._C._world_of(self._d.parent)
        self._d.pos = R.T @ (pos - p)
        return self

    def set_quaternion(self, quat: Sequence[float]) -> "Frame":
        """Set the world orientation (w, x, y, z); normalized, a zero quaternion is refused."""
        quat = _vec(quat, 4, "quaternion")
        if np.linalg.norm(quat) < 1e-9:
            raise InvalidArgumentError(f"quaternion {list(quat)} has zero norm")
        quat = quat / np.linalg.norm(quat)
        R, _ = self._C._world_of(self._d.parent)
        self._d.quat = mat_to_quat(R.T @ quat_to_mat(quat))
        return self

    def set_relative_position(self, pos: Sequence[float]) -> "Frame":
        self._d.pos = _vec(pos, 3, "relative position")
        return self

    def set_relative_quaternion(self, quat: Sequence[float]) -> "Frame":
        q = _vec(quat, 4, "relative quaternion")
        if np.linalg.norm(q) < 1e-9:
            raise InvalidArgumentError(f"relative quaternion {list(quat)} has zero norm")
        self._d.quat = q / np.linalg.norm(q)
        return self

    def set_shape(self, shape: ST, size: Sequence[float]) -> "Frame":
        if not isinstance(shape, ST):
            raise UnknownNameError("shape type", shape, [s.name for s in ST])
        size = np.asarray(size, dtype=float).reshape(-1)
        if len(size) not in SIZE_LENGTHS[shape] or not np.all(np.isfinite(size)) or np.any(size < 0):
            raise InvalidArgumentError(f"size {size.tolist()} of {shape.name} {self.name!r}: expected "
                                       f"{' or '.join(map(str, SIZE_LENGTHS[shape]))} non-negative lengths [m]")
        self._d.shape, self._d.size = shape, size
        return self

    def set_color(self, color: Sequence[float]) -> "Frame":
        c = np.asarray(color, dtype=float).reshape(-1)
        if len(c) == 1:
            c = np.array([c[0], c[0], c[0], 1.0])
        elif len(c) == 3:
            c = np.append(c, 1.0)
        elif len(c) != 4:
            raise InvalidArgumentError(f"color {list(color)}: expected 1 (grey), 3 (rgb) or 4 (rgba) values")
        self._d.color = c
        return self

    def set_contact(self, contact: int) -> "Frame":
        self._d.contact = int(contact)
        return self

    def set_mass(self, mass: float) -> "Frame":
        if not (np.isfinite(mass) and mass >= 0):
            raise InvalidArgumentError(f"mass {mass} of {self.name!r}: expected a non-negative mass [kg]")
        self._d.mass = float(mass)
        return self

    def set_joint(self, joint: JT, limits: Sequence[float] | None = None) -> "Frame":
        if not isinstance(joint, JT):
            raise UnknownNameError("joint type", joint, [j.name for j in JT])
        d = self._d
        d.joint = joint
        n = len(JOINT_DOFS[joint])
        d.q = np.zeros(n)
        d.limits = None if limits is None else np.asarray(limits, dtype=float).reshape(n, 2)
        self._C._changed()
        return self

    def set_joint_state(self, q: Sequence[float]) -> "Frame":
        d = self._d
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != d.q.shape:
            raise InvalidArgumentError(f"joint state of {self.name!r} has {len(d.q)} values, got {q.tolist()}")
        d.q = q.copy()
        for other in self._C._coupled.get(self.name, []):
            self._C._frames[other].q = q.copy()
        return self

    # getters ---------------------------------------------------------------------------
    def get_position(self) -> np.ndarray:
        return self._C._world_of(self.name)[1].copy()

    def get_rotation_matrix(self) -> np.ndarray:
        return self._C._world_of(self.name)[0].copy()

    def get_quaternion(self) -> np.ndarray:
        return mat_to_quat(self._C._world_of(self.name)[0])

    def get_pose(self) -> np.ndarray:
        """World pose (x, y, z, qw, qx, qy, qz)."""
        return np.concatenate([self.get_position(), self.get_quaternion()])

    def get_relative_position(self) -> np.ndarray:
        return self._d.pos.copy()

    def get_relative_quaternion(self) -> np.ndarray:
        return self._d.quat.copy()

    def get_size(self) -> np.ndarray:
        return self._d.size.copy()

    def get_shape_type(self) -> ST | None:
        return self._d.shape

    def get_joint_state(self) -> np.ndarray:
        return self._d.q.copy()

    def get_parent(self) -> str | None:
        return self._d.parent

    def __repr__(self) -> str:
        return f"Frame({self.name!r}, parent={self._d.parent!r}, joint={self._d.joint.name}, shape={self._d.shape})"


def _vec(v: Sequence[float], n: int, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise InvalidArgumentError(f"{what} {list(np.atleast_1d(v))}: expected {n} finite numbers")
    return a


class Config:
    """The planning model: frames (tree), joints, shapes. See the module docstring."""

    def __init__(self) -> None:
        self._frames: dict[str, FrameData] = {}
        self.collision_excludes: set[frozenset[str]] = set()  # pairs of frame names (links)
        self._joint_aliases: dict[str, str] = {}  # MJCF joint name -> frame name
        self._coupled: dict[str, list[str]] = {}  # joint frame -> frames that mirror its state (gripper)
        self.mjcf_paths: list[Path] = []  # the files added (ik.py builds its mink model from them)
        self._version = 0

    # --- construction ------------------------------------------------------------------
    def _changed(self) -> None:
        self._version += 1

    def add_frame(self, name: str, parent: str | None = None) -> Frame:
        """Add a frame (at the parent's origin, or the world's)."""
        if not isinstance(name, str) or not name:
            raise InvalidArgumentError(f"frame name {name!r}: expected a non-empty string")
        if name in self._frames:
            raise InvalidArgumentError(f"frame {name!r} exists already")
        if parent is not None and parent != "":
            self._frame_data(parent)
        self._frames[name] = FrameData(name, parent or None)
        self._changed()
        return Frame(self, name)

    def del_frame(self, name: str) -> None:
        """Delete a frame; its children are re-parented to its parent keeping their world poses."""
        d = self._frame_data(name)
        for child in [c for c in self._frames.values() if c.parent == name]:
            self._reparent(child.name, d.parent)
        del self._frames[name]
        self.collision_excludes = {p for p in self.collision_excludes if name not in p}
        self._changed()

    def add_file(self, path: str | Path) -> "Config":
        """Add the bodies, joints, geoms and sites of an MJCF file as frames, joints and shapes."""
        add_mjcf(self, Path(path))
        self.mjcf_paths.append(Path(path))
        self._changed()
        return self

    def copy(self) -> "Config":
        return _copy.deepcopy(self)

    # --- access ------------------------------------------------------------------------
    def _frame_data(self, name: str) -> FrameData:
        try:
            return self._frames[self._joint_aliases.get(name, name)]
        except (KeyError, TypeError):
            raise UnknownNameError("frame", name, list(self._frames)) from None

    def get_frame(self, name: str, warn_if_missing: bool = True) -> Frame | None:
        """The frame called ``name``; raises UnknownNameError listing the frames (or None if not warn)."""
        name = self._joint_aliases.get(name, name)
        if name not in self._frames:
            if not warn_if_missing:
                return None
            self._frame_data(name)
        return Frame(self, name)

    def has_frame(self, name: str) -> bool:
        return name in self._frames

    def get_frame_names(self) -> list[str]:
        return list(self._frames)

    def frames(self) -> list[FrameData]:
        return list(self._frames.values())

    # --- joints --------------------------------------------------------------------------
    def active_joint_frames(self) -> list[FrameData]:
        return [d for d in self._frames.values() if d.active and JOINT_DOFS[d.joint]]

    def get_joint_names(self) -> list[str]:
        return [d.name for d in self.active_joint_frames()]

    def get_joint_state(self) -> np.ndarray:
        frames = self.active_joint_frames()
        return np.concatenate([d.q for d in frames]) if frames else np.zeros(0)

    def set_joint_state(self, q: Sequence[float], joints: Sequence[str] | None = None) -> "Config":
        frames = self.active_joint_frames() if joints is None else [self._frame_data(j) for j in joints]
        q = np.asarray(q, dtype=float).reshape(-1)
        n = sum(len(d.q) for d in frames)
        if q.shape != (n,):
            raise InvalidArgumentError(f"joint state has {q.size} values; the joints {[d.name for d in frames]} "
                                       f"have {n} DOFs")
        if not np.all(np.isfinite(q)):
            raise InvalidArgumentError(f"joint state {q.tolist()} is not finite")
        i = 0
        for d in frames:
            d.q = q[i:i + len(d.q)].copy()
            i += len(d.q)
        return self

    def get_joint_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) limits of the active DOFs; -inf/inf where a DOF has none."""
        lo, hi = [], []
        for d in self.active_joint_frames():
            n = len(d.q)
            lim = d.limits if d.limits is not None else np.tile([-np.inf, np.inf], (n, 1))
            lo += list(lim[:, 0])
            hi += list(lim[:, 1])
        return np.array(lo), np.array(hi)

    # --- poses -------------------------------------------------------------------------
    def _local(self, d: FrameData) -> tuple[np.ndarray, np.ndarray]:
        R, p = quat_to_mat(d.quat), d.pos.copy()
        Rj, pj = joint_transform(d.joint, d.q)
        return R @ Rj, p + R @ pj

    def _world_of(self, name: str | None) -> tuple[np.ndarray, np.ndarray]:
        if name is None:
            return np.eye(3), np.zeros(3)
        d = self._frame_data(name)
        R0, p0 = self._world_of(d.parent)
        R, p = self._local(d)
        return R0 @ R, R0 @ p + p0

    def _reparent(self, name: str, new_parent: str | None) -> None:
        """Change a frame's parent keeping its world pose; its joint becomes rigid."""
        R, p = self._world_of(name)
        d = self._frame_data(name)
        Rp, pp = self._world_of(new_parent)
        d.parent = new_parent
        d.joint, d.q, d.limits = JT.none, np.zeros(0), None
        d.pos = Rp.T @ (p - pp)
        d.quat = mat_to_quat(Rp.T @ R)

    def attach(self, parent: str, child: str) -> "Config":
        """Re-parent ``child`` to ``parent`` keeping its world pose (kinematic grasp or release)."""
        self._frame_data(parent)
        self._frame_data(child)
        if parent in self._ancestors(parent) | {child} or child in self._ancestors(parent):
            raise InvalidArgumentError(f"attaching {child!r} to {parent!r} would make a cycle")
        self._reparent(child, parent)
        self._changed()
        return self

    def _ancestors(self, name: str) -> set[str]:
        out, d = set(), self._frame_data(name)
        while d.parent is not None:
            out.add(d.parent)
            d = self._frame_data(d.parent)
        return out

    # --- viewing -----------------------------------------------------------------------
    def view(self, pause: bool = False, message: str | None = None, *, path: str | Path | None = None,
             width: int = 480, height: int = 360, camera: str | None = None):
        """Render the configuration; returns the image [H, W, 3] and saves it where ``path`` is given.

        Headless (no screen) this only renders; ``pause`` is accepted for the seed's signature.
        """
        img = render_config(self, width=width, height=height, camera=camera)
        if path is not None:
            import imageio.v2 as imageio

            imageio.imwrite(path, img)
        return img

    def eval_frame(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World (rotation matrix, position) of a frame."""
        R, p = self._world_of(name)
        return R.copy(), p.copy()


def joint_transform(joint: JT, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local (R, p) of a joint at values q (unbatched)."""
    dofs = JOINT_DOFS[joint]
    if len(dofs) == 1 and dofs[0][0] == "t":  # a slider (gripper fingers): no rotation
        return np.eye(3), float(np.asarray(q).reshape(-1)[0]) * dofs[0][1]
    R, p = joint_transform_batch(joint, np.asarray(q, dtype=float)[None])
    return R[0], p[0]


def joint_transform_batch(joint: JT, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R [B,3,3], p [B,3]) of a joint for values q [B, dofs]: translations first, then the rotation."""
    B = q.shape[0]
    R = np.broadcast_to(np.eye(3), (B, 3, 3)).copy()
    p = np.zeros((B, 3))
    dofs = JOINT_DOFS[joint]
    rotvec_cols = [i for i, (k, _) in enumerate(dofs) if k == "v"]
    for i, (kind, axis) in enumerate(dofs):
        if kind == "t":
            p += q[:, i:i + 1] * axis
        elif kind == "r":
            R = axis_angle_mat(np.broadcast_to(axis, (B, 3)), q[:, i])
    if rotvec_cols:
        R = rotvec_mat(q[:, rotvec_cols])
    return R, p


# --- MJCF import ---------------------------------------------------------------------------
def _axis_alignment(axis: np.ndarray) -> np.ndarray:
    """A rotation taking local z onto ``axis`` (unit)."""
    z = np.array([0.0, 0.0, 1.0])
    v, c = np.cross(z, axis), float(z @ axis)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    return axis_angle_mat(v / np.linalg.norm(v), np.arccos(np.clip(c, -1, 1)))


def add_mjcf(C: Config, path: Path) -> None:
    """Frames from an MJCF model compiled by MuJoCo, at its 'home' keyframe if it has one.

    Bodies become frames (a hinge/slide joint becomes hingeZ/transZ after turning the frame so
    that z is the joint axis; free-jointed bodies become fixed frames at their current pose);
    a geom becomes a shape on its body's frame when it has the body's name (or is the body's only
    unnamed geom) and sits at the body origin, else a child frame; sites and cameras become marker
    frames. Joints coupled by an equality constraint (the gripper's fingers) are passive.
    """
    import mujoco

    if not path.exists():
        raise InvalidArgumentError(f"MJCF file {str(path)!r} does not exist")
    m = mujoco.MjModel.from_xml_path(str(path))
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
            jname = m.joint(j).name
            if jname and jname != name and jname not in C._frames:
                C._joint_aliases[jname] = name
        fd.pos, fd.quat = p, mat_to_quat(R)
        fd.mass = float(m.body_mass[b])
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


# --- rendering ---------------------------------------------------------------------------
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


# --- batched kinematics ---------------------------------------------------------------
@dataclass
class _Mode:
    parent: np.ndarray  # [F] parent index, F for the world
    rel_R: np.ndarray  # [F, 3, 3] pose relative to the parent, before the joint
    rel_p: np.ndarray  # [F, 3]
    anc: np.ndarray  # [F, D] bool: DOF d moves frame f
    pairs: np.ndarray  # [P, 2] collision candidates (frame indices)
    # link form: every frame = (nearest joint-frame ancestor-or-self, or the world) o fixed transform
    joint_order: np.ndarray  # [J] positions into joint_frames, parents first
    joint_link: np.ndarray  # [J] link (position into joint_frames, J_all for the world) above each joint frame
    joint_pre_R: np.ndarray  # [J, 3, 3] fixed transform from that link to the joint frame's pre-joint pose
    joint_pre_p: np.ndarray  # [J, 3]
    frame_link: np.ndarray  # [F] link of each frame (J_all for the world)
    frame_fix_R: np.ndarray  # [F, 3, 3] fixed transform from the link's post-joint pose to the frame
    frame_fix_p: np.ndarray  # [F, 3]
    joint_pre: np.ndarray  # [J, 4, 4] the same transforms, homogeneous
    frame_fix: np.ndarray  # [F, 4, 4]


class KinematicModel:
    """Compiled kinematics of a Config over many slices: poses of every frame and Jacobians.

    DOFs: the Config's active joints (``n`` per slice) followed by the DOFs of ``stable`` frames
    (``m``, shared by all slices). ``switches`` (slice, parent, child) re-parent ``child`` to
    ``parent`` with zero relative transform from that slice on. Slice index 0 of every array is the
    prefix (the Config's own state, a constant), slice t of the problem is index t + 1.
    """

    def __init__(self, C: Config, n_slices: int, stable: Sequence[str] = (),
                 switches: Sequence[tuple[int, str, str]] = ()) -> None:
        frames = C.frames()
        switches = sorted(switches, key=lambda s: s[0])
        # what does not depend on poses and joint values is shared by models of the same structure
        key = (n_slices, tuple(stable), tuple(switches), frozenset(C.collision_excludes),
               tuple((d.name, d.parent, d.joint, d.active, d.shape, d.size.tobytes(), d.contact) for d in frames))
        structure = _STRUCTURES.get(key)
        if structure is None:
            self._build_structure(C, frames, n_slices, stable, switches)
            structure = _STRUCTURES[key] = {k: v for k, v in self.__dict__.items()}
            if len(_STRUCTURES) > 64:
                del _STRUCTURES[next(iter(_STRUCTURES))]
        else:
            self.__dict__.update(structure)
        self._set_values(C, frames, switches)

    def _build_structure(self, C: Config, frames: list[FrameData], n_slices: int, stable: Sequence[str],
                         switches: list[tuple[int, str, str]]) -> None:
        """Names, DOFs, shapes, the tree's link form and collision pairs of every mode: what
        depends on the Config's structure only (not on poses or joint values)."""
        self.names = [d.name for d in frames]
        self.index = {n: i for i, n in enumerate(self.names)}
        F = self.F = len(frames)
        stable = [s for s in stable if JOINT_DOFS[C._frame_data(s).joint]]
        active = [d for d in frames if d.active and JOINT_DOFS[d.joint] and d.name not in stable]
        self.active_names = [d.name for d in active]
        self.stable_names = stable
        dofs: list[tuple[int, str, np.ndarray, int]] = []  # frame, kind, axis, value index
        self.joint_frames: list[tuple[int, JT, np.ndarray]] = []  # frame, type, columns into [q | z]
        col = 0
        for d in active + [C._frame_data(s) for s in stable]:
            k = self.index[d.name]
            cols = np.arange(col, col + len(JOINT_DOFS[d.joint]))
            self.joint_frames.append((k, d.joint, cols))
            for (kind, axis), c in zip(JOINT_DOFS[d.joint], cols):
                dofs.append((k, kind, axis, c))
            col += len(cols)
        self.n = sum(len(d.q) for d in active)
        self.m = col - self.n
        self.D = col
        self.dofs = dofs
        self.dof_rot = np.array([k != "t" for _, k, _, _ in dofs], dtype=bool)
        self.n_slices = n_slices
        self._compile_groups()
        self.shapes = _collision_shapes(frames)
        self.shape_radius = np.zeros(F)
        self.shape_half = np.zeros((F, 3))
        self.shape_is_box = np.zeros(F, dtype=bool)
        self.shape_is_capsule = np.zeros(F, dtype=bool)  # capsules along z: half length, radius
        self.capsule = np.zeros((F, 2))
        for i, sh in self.shapes.items():
            self.shape_radius[i] = sh.radius
            if frames[i].shape in (ST.box, ST.ssBox):
                self.shape_is_box[i] = True
                self.shape_half[i] = frames[i].size[:3] / 2
            elif frames[i].shape == ST.capsule:
                self.shape_is_capsule[i] = True
                self.capsule[i] = frames[i].size[0] / 2, frames[i].size[1]
        # (joint, shape, contact) of every frame: a snapshot, the Config may change later
        self._link_info = ([(d.joint, d.shape, d.contact) for d in frames], frozenset(C.collision_excludes))
        parent = np.array([self.index[d.parent] if d.parent is not None else F for d in frames], dtype=int)
        self.mode_parents = [parent]
        self.slice_mode = np.zeros(n_slices + 1, dtype=int)
        for t0, par, child in switches:
            p2 = self.mode_parents[-1].copy()
            p2[self.index[child]] = self.index[par]
            self.mode_parents.append(p2)
            self.slice_mode[t0 + 1:] = len(self.mode_parents) - 1
        self.switched = [self.index[child] for _, _, child in switches]  # re-parented with zero transform
        jp = np.full(F, -1, dtype=np.int64)  # each frame's position among the joints, -1: none
        for ji, (k, _, _) in enumerate(self.joint_frames):
            jp[k] = ji
        self.joint_layout = (jp, np.array([cols[0] for _, _, cols in self.joint_frames], dtype=np.int64),
                             np.array([len(cols) for _, _, cols in self.joint_frames], dtype=np.int64))
        self.mode_link_order: list[np.ndarray] = []
        self.mode_order: list[np.ndarray] = []
        modes = [self._make_mode(mi, np.tile(np.eye(3), (F, 1, 1)), np.zeros((F, 3))) for mi in range(len(self.mode_parents))]
        self.mode_pairs = [self._collision_pairs(mo) for mo in modes]
        kind = {"t": kernels.DOF_T, "r": kernels.DOF_R, "v": kernels.DOF_V}
        self._kernel_structure = (
            np.array([kind[k] for _, k, _, _ in self.dofs], dtype=np.int64), np.ascontiguousarray(self._dof_axis, dtype=float),
            self._dof_joint.astype(np.int64), *self.joint_layout[1:],
            np.stack([mo.joint_order for mo in modes]).astype(np.int64), np.stack([mo.joint_link for mo in modes]).astype(np.int64),
            np.stack([mo.frame_link for mo in modes]).astype(np.int64))
        self._box_column_cache: dict = {}  # features._box_columns, per pair list (structure: shared)
        from planners.features import _box_columns  # features imports this module

        boxes = [_box_columns(self, pairs) for pairs in self.mode_pairs]
        self.pair_arrays = (  # every mode's collision pairs and box columns, as narrowphase.shape_queries takes them
            np.cumsum([0] + [len(pairs) for pairs in self.mode_pairs]).astype(np.int64),
            np.ascontiguousarray(np.concatenate(self.mode_pairs), dtype=np.int64),
            np.cumsum([0] + [len(bx[0]) for bx in boxes]).astype(np.int64),
            *(np.ascontiguousarray(np.concatenate([bx[i] for bx in boxes])) for i in range(5)))
        self.anc_stack = np.stack([mo.anc for mo in modes])  # [modes, F, D] which DOFs move each frame
        self._narrow = self._narrow_phase_arrays(frames)

    def _set_values(self, C: Config, frames: list[FrameData], switches: list[tuple[int, str, str]]) -> None:
        """Joint values and relative poses: the prefix state, and each mode's fixed transforms."""
        active = [C._frame_data(name) for name in self.active_names]
        self.q0 = np.concatenate([d.q for d in active]) if active else np.zeros(0)
        self.z0 = np.concatenate([C._frame_data(s).q for s in self.stable_names]) if self.stable_names else np.zeros(0)
        F = self.F
        # passive joints are folded into the relative pose
        joint_of = {k for k, _, _ in self.joint_frames}
        rel_R = kernels.quats_to_mats(np.array([d.quat for d in frames], dtype=float).reshape(F, 4))
        rel_p = np.array([d.pos for d in frames], dtype=float).reshape(F, 3)
        for i, d in enumerate(frames):
            if d.joint not in (JT.none, JT.rigid) and i not in joint_of:
                Rj, pj = joint_transform(d.joint, d.q)
                rel_p[i] = rel_p[i] + rel_R[i] @ pj
                rel_R[i] = rel_R[i] @ Rj
        modes = []
        for mi in range(len(self.mode_parents)):
            if mi:
                rel_R, rel_p = rel_R.copy(), rel_p.copy()
                c = self.switched[mi - 1]
                rel_R[c], rel_p[c] = np.eye(3), np.zeros(3)
            mode = self._make_mode(mi, rel_R, rel_p)
            mode.pairs = self.mode_pairs[mi]
            modes.append(mode)
        self.modes = modes
        s = self._kernel_structure  # kernels.forward's model: the structure with this Config's transforms
        one = len(modes) == 1
        self._kernels = s[:7] + (modes[0].joint_pre[None] if one else np.stack([mo.joint_pre for mo in modes]), s[7],
                                 modes[0].frame_fix[None] if one else np.stack([mo.frame_fix for mo in modes]))

    def _make_mode(self, mi: int, rel_R: np.ndarray, rel_p: np.ndarray) -> _Mode:
        """Mode mi's link form for these relative poses (the tree's order is structure)."""
        parent = self.mode_parents[mi]
        if len(self.mode_link_order) <= mi:  # frames parents first, and the joints' positions
            F, order, seen = self.F, [], np.zeros(self.F, dtype=bool)
            for i in range(F):
                chain, j = [], i
                while j != F and not seen[j]:
                    seen[j] = True
                    chain.append(j)
                    j = parent[j]
                order += chain[::-1]
            self.mode_link_order.append(np.array(order, dtype=np.int64))
        jp, dof0, ndof = self.joint_layout
        frame_link, fix_R, fix_p, pre_R, pre_p, joint_link, anc, pre4, fix4 = kernels.link_form(
            self.mode_link_order[mi], parent.astype(np.int64), np.ascontiguousarray(rel_R, dtype=float),
            np.ascontiguousarray(rel_p, dtype=float), jp, dof0, ndof, self.D)
        if len(self.mode_order) <= mi:  # joints parents first
            Jn = len(self.joint_frames)
            depth = np.zeros(Jn, dtype=int)
            for ji in range(Jn):
                d, link = 0, joint_link[ji]
                while link != Jn:
                    d, link = d + 1, joint_link[link]
                depth[ji] = d
            self.mode_order.append(np.argsort(depth, kind="stable"))
        return _Mode(parent, rel_R, rel_p, anc, np.zeros((0, 2), dtype=int), self.mode_order[mi],
                     joint_link, pre_R, pre_p, frame_link, fix_R, fix_p, pre4, fix4)

    def link_of(self, mode: _Mode, i: int) -> int:
        """The nearest ancestor-or-self frame with a joint (DOFs of any kind), or the root."""
        kinds = self._link_info[0]
        j = i
        while True:
            if kinds[j][0] not in (JT.none, JT.rigid) or mode.parent[j] == self.F:
                return j
            j = mode.parent[j]

    def _collision_pairs(self, mode: _Mode) -> np.ndarray:
        kinds, excludes = self._link_info
        cand = np.array([i for i in range(self.F) if kinds[i][2] != 0 and i in self.shapes], dtype=int)
        link = np.array([self.link_of(mode, i) for i in cand], dtype=int)
        moving = mode.anc[cand].any(1)
        holders: dict[str, list[int]] = {}  # body name -> shapes (positions in cand) at or below it up to their link
        for k, i in enumerate(cand):
            j = i
            holders.setdefault(self.names[link[k]], []).append(k)
            while j != link[k]:
                holders.setdefault(self.names[j], []).append(k)
                j = mode.parent[j]
        excluded = np.zeros((len(cand), len(cand)), dtype=bool)  # an exclude may name the link or any frame below
        for pair in excludes:
            x, y = tuple(pair) if len(pair) == 2 else (next(iter(pair)),) * 2
            for a in holders.get(x, ()):
                for b in holders.get(y, ()):
                    excluded[a, b] = excluded[b, a] = True
        parent_link = {la: self.link_of(mode, mode.parent[la]) if mode.parent[la] != self.F else -1 for la in set(link)}
        plink = np.array([parent_link[la] for la in link], dtype=int)
        a, b = np.triu_indices(len(cand), 1)
        keep = (link[a] != link[b]) & (moving[a] | moving[b]) & ~excluded[a, b]
        keep &= (plink[a] != link[b]) & (plink[b] != link[a])  # adjacent links never collide
        return np.stack([cand[a[keep]], cand[b[keep]]], 1).reshape(-1, 2)

    # --- forward kinematics -------------------------------------------------------------
    def forward(self, Q: np.ndarray, z: np.ndarray | None = None, poses_only: bool = False) -> "KinState":
        """Poses of all frames for slice configurations Q [S, n] (row 0 the prefix) and stable DOFs z;
        ``poses_only`` skips the DOF axes that Jacobians need (validity checks)."""
        Q = np.asarray(Q, dtype=float)
        z = self.z0 if z is None else np.asarray(z, dtype=float)
        vals = np.concatenate([Q, np.broadcast_to(z, (Q.shape[0], self.m))], axis=1) if self.m else Q
        return self.forward_values(vals, poses_only)

    def forward_values(self, vals: np.ndarray, poses_only: bool = False) -> "KinState":
        """``forward`` for the values of all DOFs [S, D] (slice DOFs, then the stable ones)."""
        S, F, Jn = vals.shape[0], self.F, len(self.joint_frames)
        if COMPILED:
            vals = np.ascontiguousarray(vals, dtype=float)
            modes = self.slice_mode[:S] if len(self.modes) > 1 else np.zeros(S, dtype=np.int64)
            R, p, dof_a, dof_o = kernels.forward(vals, modes, *self._kernel_arrays(), not poses_only)
            if poses_only:
                return KinState(self, R, p, None, None, vals)
            return KinState(self, R, p, dof_a, dof_o, vals)
        J = np.zeros((S, Jn, 4, 4))  # each joint's own transform, homogeneous
        J[..., 3, 3] = 1.0
        for jt, pos, cols in self._joint_groups:
            Rg, pg = _joint_group_transform(jt, vals[:, cols])
            J[:, pos, :3, :3], J[:, pos, :3, 3:] = Rg, pg[..., None]
        T = np.empty((S, Jn + 1, 4, 4))  # post-joint world poses of the joint frames, then the world
        T[:, Jn] = np.eye(4)
        Tpre = np.empty((S, Jn, 4, 4))  # pre-joint world poses (the DOF axes live there)
        W = np.empty((S, F, 4, 4))
        for mi, mode in enumerate(self.modes):
            pre, fix = self._homogeneous(mi)
            sl = np.flatnonzero(self.slice_mode[:S] == mi) if len(self.modes) > 1 else slice(None)
            Ts, Tps, Js = T[sl], Tpre[sl], J[sl]
            for ji in mode.joint_order:
                Tp = Ts[:, mode.joint_link[ji]] @ pre[ji]
                Tps[:, ji] = Tp
                Ts[:, ji] = Tp @ Js[:, ji]
            W[sl] = Ts[:, mode.frame_link] @ fix
            T[sl], Tpre[sl] = Ts, Tps
        R, p = W[..., :3, :3], W[..., :3, 3]
        Rpre, pL = Tpre[..., :3, :3], T[..., :3, 3]
        if poses_only:
            return KinState(self, R, p, None, None, vals)
        # world axes and origins of every DOF
        dof_a = np.einsum("sdij,dj->sdi", Rpre[:, self._dof_joint], self._dof_axis)
        if self._rotvec_dofs:
            for pos, cols in self._rotvec_dofs:  # value columns are DOF columns
                Jl = rotvec_left_jacobian(vals[:, cols])
                dof_a[:, cols] = np.swapaxes(Rpre[:, pos] @ Jl, 1, 2)
        dof_o = pL[:, self._dof_joint]
        return KinState(self, R, p, dof_a, dof_o, vals)

    def _kernel_arrays(self) -> tuple:
        """The model as ``kernels.forward`` takes it (after the values and slice modes)."""
        return self._kernels

    def narrow_phase_arrays(self) -> tuple:
        """Shapes as ``narrowphase.narrow_phase`` takes them: capsule-like (capsules, spheres and markers
        as capsules of zero length), boxes, capsule (half length, radius), box half extents and the
        sphere-swept radius of rounded shapes."""
        return self._narrow

    def _narrow_phase_arrays(self, frames: list[FrameData]) -> tuple:
        cap, caps = self.shape_is_capsule.copy(), self.capsule.copy()
        inflate = np.zeros(self.F)
        for i, sh in self.shapes.items():
            inflate[i] = sh.inflate
            if frames[i].shape in (ST.sphere, ST.marker):
                cap[i], caps[i] = True, (0.0, sh.radius)
        return cap, self.shape_is_box, caps, self.shape_half, inflate

    def _homogeneous(self, mi: int) -> tuple[np.ndarray, np.ndarray]:
        """Mode mi's fixed transforms as 4x4 matrices: link -> pre-joint [J], link -> frame [F]."""
        return self.modes[mi].joint_pre, self.modes[mi].frame_fix

    def _compile_groups(self) -> None:
        groups: dict[JT, list[int]] = {}
        for i, (_, jt, _) in enumerate(self.joint_frames):
            groups.setdefault(jt, []).append(i)
        self._joint_groups = [(jt, np.array(pos), np.stack([self.joint_frames[i][2] for i in pos]))
                              for jt, pos in groups.items()]
        pos_of_col = {}
        for i, (_, _, cols) in enumerate(self.joint_frames):
            for c in cols:
                pos_of_col[c] = i
        self._dof_joint = np.array([pos_of_col[c] for _, _, _, c in self.dofs], dtype=int)
        self._dof_axis = np.array([axis for _, _, axis, _ in self.dofs]).reshape(-1, 3)
        self._rotvec_dofs = []
        for i, (_, jt, cols) in enumerate(self.joint_frames):
            vcols = [c for (kind, _), c in zip(JOINT_DOFS[jt], cols) if kind == "v"]
            if vcols:
                self._rotvec_dofs.append((i, np.array(vcols)))


def _joint_group_transform(jt: JT, vals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R [S, G, 3, 3], p [S, G, 3]) of G joints of one type, values [S, G, dofs]."""
    S, G = vals.shape[:2]
    if jt in (JT.hingeX, JT.hingeY, JT.hingeZ):
        c, s = np.cos(vals[..., 0]), np.sin(vals[..., 0])
        R = np.zeros((S, G, 3, 3))
        a = {JT.hingeX: 0, JT.hingeY: 1, JT.hingeZ: 2}[jt]
        i, j = [(1, 2), (2, 0), (0, 1)][a]
        R[..., a, a] = 1.0
        R[..., i, i], R[..., j, j], R[..., i, j], R[..., j, i] = c, c, -s, s
        return R, np.zeros((S, G, 3))
    R, p = joint_transform_batch(jt, vals.reshape(S * G, -1))
    return R.reshape(S, G, 3, 3), p.reshape(S, G, 3)


class KinState:
    """Frame poses of all slices and the DOF axes that Jacobians are built from."""

    def __init__(self, model: KinematicModel, R, p, dof_a, dof_o, vals) -> None:
        self.model, self.R, self.p, self.dof_a, self.dof_o, self.vals = model, R, p, dof_a, dof_o, vals
        self._cache: dict = {}

    def _mask(self, s: np.ndarray, f: np.ndarray) -> np.ndarray:
        M = self.model
        if len(M.modes) == 1:
            return M.modes[0].anc[f]
        return np.stack([M.modes[mi].anc[fi] for mi, fi in zip(M.slice_mode[s], f)])

    def jac_pos(self, s: np.ndarray, f: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Jacobians [N, 3, D] of world points x [N, 3] fixed on frames f at slice indices s."""
        M = self.model
        mask = self._mask(s, f)
        if not mask.any():  # frames no DOF moves (static objects)
            return np.zeros((len(s), 3, M.D))
        a, o = self.dof_a[s], self.dof_o[s]
        lin = cross(a, x[:, None, :] - o)
        if not M.dof_rot.all():
            lin = np.where(M.dof_rot[None, :, None], lin, a)
        return np.swapaxes(lin * mask[..., None], 1, 2)

    def jac_rot(self, s: np.ndarray, f: np.ndarray) -> np.ndarray:
        """Angular-velocity Jacobians [N, 3, D] of frames f at slice indices s."""
        key = ("r", s.tobytes(), f.tobytes())
        if key not in self._cache:
            M = self.model
            ang = self.dof_a[s] if M.dof_rot.all() else np.where(M.dof_rot[None, :, None], self.dof_a[s], 0.0)
            self._cache[key] = np.swapaxes(ang * self._mask(s, f)[..., None], 1, 2)
        return self._cache[key]

    def jac_origin(self, s: np.ndarray, f: np.ndarray) -> np.ndarray:
        """Jacobians [N, 3, D] of the origins of frames f (cached per evaluation)."""
        key = ("p", s.tobytes(), f.tobytes())
        if key not in self._cache:
            self._cache[key] = self.jac_pos(s, f, self.p[s, f])
        return self._cache[key]


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross products along the last axis (faster than np.cross for small arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


# --- shapes for distances (coal) ------------------------------------------------------
@dataclass
class _Shape:
    geom: object  # coal geometry
    inflate: float  # sphere-swept radius added to the coal geometry (ssBox, ssCylinder)
    radius: float  # bounding-sphere radius about the frame origin


def _collision_shapes(frames: list[FrameData]) -> dict[int, _Shape]:
    out = {}
    for i, d in enumerate(frames):
        if d.shape is None:
            continue
        key = (d.shape, d.size.tobytes())
        if key not in _SHAPE_CACHE:
            _SHAPE_CACHE[key] = _collision_shape(d)
        if _SHAPE_CACHE[key] is not None:
            out[i] = _SHAPE_CACHE[key]
    return out


_SHAPE_CACHE: dict[tuple, _Shape | None] = {}  # (shape type, size) -> coal geometry (never mutated)
_STRUCTURES: dict[tuple, dict] = {}  # KinematicModel structures by Config structure (oldest dropped first)


def _collision_shape(d: FrameData) -> _Shape | None:
    import coal

    s = d.size
    if d.shape in (ST.box, ST.ssBox):
        r = float(s[3]) if d.shape == ST.ssBox and len(s) > 3 else 0.0
        inner = np.maximum(s[:3] - 2 * r, 1e-6)
        return _Shape(coal.Box(*inner), r, float(np.linalg.norm(s[:3]) / 2))
    if d.shape == ST.capsule:
        return _Shape(coal.Capsule(float(s[1]), float(s[0])), 0.0, float(s[0] / 2 + s[1]))
    if d.shape in (ST.cylinder, ST.ssCylinder):
        r = float(s[2]) if d.shape == ST.ssCylinder and len(s) > 2 else 0.0
        return _Shape(coal.Cylinder(max(float(s[1]) - r, 1e-6), max(float(s[0]) - 2 * r, 1e-6)), r,
                      float(np.hypot(s[0] / 2, s[1])))
    if d.shape == ST.sphere:
        return _Shape(coal.Sphere(float(s[0])), 0.0, float(s[0]))
    if d.shape == ST.marker:  # a point: distances to markers are distances to their origin
        return _Shape(coal.Sphere(1e-6), 0.0, 1e-6)
    return None  # meshes: no distances


def capsule_distances(ks: KinState, s: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Signed distances [N] between capsule frames a and b (axes along their z) at slices s: the
    closest points of the two axis segments (Ericson, Real-Time Collision Detection 5.1.9, all
    pairs at once) minus both radii."""
    M = ks.model
    ha, ra = M.capsule[a, 0, None], M.capsule[a, 1]
    hb, rb = M.capsule[b, 0, None], M.capsule[b, 1]
    d1, d2 = 2 * ha * ks.R[s, a][..., 2], 2 * hb * ks.R[s, b][..., 2]  # segment vectors
    p1, p2 = ks.p[s, a] - 0.5 * d1, ks.p[s, b] - 0.5 * d2  # segment starts
    r = p1 - p2
    aa, ee = np.sum(d1 * d1, -1), np.sum(d2 * d2, -1)
    bb, cc, ff = np.sum(d1 * d2, -1), np.sum(d1 * r, -1), np.sum(d2 * r, -1)
    aa_, ee_ = np.maximum(aa, 1e-18), np.maximum(ee, 1e-18)
    denom = aa * ee - bb * bb
    with np.errstate(divide="ignore", invalid="ignore"):
        sc = np.where(denom > 1e-12 * aa_ * ee_, np.clip((bb * ff - cc * ee) / denom, 0.0, 1.0), 0.0)
    tc = (bb * sc + ff) / ee_
    lo, hi = tc < 0, tc > 1
    sc = np.where(lo, np.clip(-cc / aa_, 0.0, 1.0), np.where(hi, np.clip((bb - cc) / aa_, 0.0, 1.0), sc))
    tc = np.clip(tc, 0.0, 1.0)
    gap = p1 + d1 * sc[:, None] - p2 - d2 * tc[:, None]
    return np.sqrt(np.sum(gap * gap, -1)) - ra - rb


def pair_distances(ks: KinState, s: np.ndarray, a: np.ndarray, b: np.ndarray,
                   with_jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Signed distances [N] between shapes of frames a and b at slice indices s, and their
    Jacobians [N, D] (from the witness points: d(dist) = n . (dp_b - dp_a))."""
    import coal

    M = ks.model
    N = len(s)
    dist = np.zeros(N)
    if not with_jacobian and COMPILED:  # distances only (validity checks): closed forms, coal for the rest
        below = np.full(N, -np.inf)  # no witness points
        d, pa, pb, nrm, done = narrowphase.narrow_phase(ks.p, ks.R, s, a, b, *M.narrow_phase_arrays(), below)
        answer_open_pairs(ks, s, a, b, below, d, pa, pb, nrm, done)
        return d, None
    req, res, T1, T2 = _coal_query()
    if not with_jacobian:  # distances only (validity checks): no witness points
        caps = M.shape_is_capsule[a] & M.shape_is_capsule[b]
        if caps.sum() >= 24:  # many capsule pairs in closed form (below ~24 the coal loop is quicker)
            dist[caps] = capsule_distances(ks, s[caps], a[caps], b[caps])
            rest = np.flatnonzero(~caps)
            dist[rest] = pair_distances(ks, s[rest], a[rest], b[rest], with_jacobian=False)[0]
            return dist, None
        Ra, pa_, Rb, pb_ = ks.R[s, a], ks.p[s, a], ks.R[s, b], ks.p[s, b]
        for i in range(N):
            sa, sb = M.shapes[a[i]], M.shapes[b[i]]
            T1.setRotation(Ra[i])
            T1.setTranslation(pa_[i])
            T2.setRotation(Rb[i])
            T2.setTranslation(pb_[i])
            res.clear()
            dist[i] = coal.distance(sa.geom, T1, sb.geom, T2, req, res) - sa.inflate - sb.inflate
        return dist, None
    dist, pa, pb, nrm = pair_witnesses(ks, s, a, b)
    if N == 0:
        return dist, None
    if COMPILED:
        return dist, kernels.pair_jacobians(s, a, b, pa, pb, nrm, M.slice_mode if len(M.modes) > 1 else
                                            np.zeros(len(ks.p), dtype=np.int64), M.anc_stack, ks.dof_a, ks.dof_o,
                                            M.dof_rot)
    Ja = ks.jac_pos(s, a, pa)
    Jb = ks.jac_pos(s, b, pb)
    return dist, np.einsum("ni,nid->nd", nrm, Jb - Ja)


def pair_witnesses(ks: KinState, s: np.ndarray, a: np.ndarray, b: np.ndarray,
                   below: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """Signed distances [N] of shape pairs and, for the pairs closer than ``below`` (all where
    None), their witness points on a and b and the unit normal from a to b [N, 3] (zeros else)."""
    import coal

    M = ks.model
    N = len(s)
    dist = np.zeros(N)
    pa, pb, nrm = np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3))
    req, res, T1, T2 = _coal_query()
    for i in range(N):
        sa, sb = M.shapes[a[i]], M.shapes[b[i]]
        T1.setRotation(ks.R[s[i], a[i]])
        T1.setTranslation(ks.p[s[i], a[i]])
        T2.setRotation(ks.R[s[i], b[i]])
        T2.setTranslation(ks.p[s[i], b[i]])
        res.clear()
        d = coal.distance(sa.geom, T1, sb.geom, T2, req, res) - sa.inflate - sb.inflate
        dist[i] = d
        if below is not None and not d < below[i]:
            continue
        n = np.asarray(res.normal, dtype=float)
        if not float(n @ n) > 0.25:  # no usable normal (NaN or degenerate): the centre line
            n = ks.p[s[i], b[i]] - ks.p[s[i], a[i]]
            n = n / max(np.linalg.norm(n), 1e-12)
        pa[i] = np.asarray(res.getNearestPoint1()) + sa.inflate * n
        pb[i] = np.asarray(res.getNearestPoint2()) - sb.inflate * n
        nrm[i] = n
    return dist, pa, pb, nrm


def answer_open_pairs(ks: KinState, s: np.ndarray, a: np.ndarray, b: np.ndarray, below: np.ndarray, d: np.ndarray,
                      pa: np.ndarray, pb: np.ndarray, nrm: np.ndarray, done: np.ndarray) -> None:
    """Coal's answers (``pair_witnesses``) into d, pa, pb, nrm for the pair queries that the
    closed forms of ``narrowphase.narrow_phase`` left open (``done`` False)."""
    q = np.flatnonzero(~done)
    if len(q):
        d[q], pa[q], pb[q], nrm[q] = pair_witnesses(ks, s[q], a[q], b[q], below[q])


_COAL_QUERY: tuple | None = None


def _coal_query() -> tuple:
    """One coal distance request, result and two transforms, reused by every query."""
    global _COAL_QUERY
    if _COAL_QUERY is None:
        import coal

        req = coal.DistanceRequest()
        req.enable_signed_distance = True
        req.gjk_tolerance = 1e-9  # coal's 1e-6 default: distances of curved shapes too noisy for gradients
        _COAL_QUERY = req, coal.DistanceResult(), coal.Transform3s(), coal.Transform3s()
    return _COAL_QUERY
