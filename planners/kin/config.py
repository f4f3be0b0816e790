"""Config: the planning model, a tree of frames with joints and shapes (rai's Config).

Frames carry a pose relative to their parent, an optional joint applied after that pose,
and optionally a shape (type, size, colour, contact flag, mass). ``add_file`` reads any MJCF
(bodies, joints, geoms, sites become frames, joints and shapes) through MuJoCo's compiler
(``kin.mjcf``). Batched kinematics over many configurations is ``kin.model.KinematicModel``.
"""

from __future__ import annotations

import copy as _copy
import itertools
import operator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from planners.errors import InvalidArgumentError, UnknownNameError
from planners.geom.rotations import mat_to_quat, quat_to_mat
from planners.geom.shapes import SIZE_LENGTHS, ST
from planners.kin.joints import JOINT_DOFS, JT, joint_transform
from planners.kin.mjcf import add_mjcf, load_mjcf, render_config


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
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))  # centre of mass in the frame [m]
    inertia: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))  # about the com, frame axes [kg m^2]
    armature: float = 0.0  # the joint's rotor inertia [kg m^2] (MJCF armature)
    damping: float = 0.0  # the joint's viscous damping [N m s/rad] (MJCF damping)

    def __setattr__(self, name: str, value) -> None:
        """Arrays are stored as read-only copies: copies of a Config share them (``_copy_frame``),
        so a frame changes by assigning a new array, and a write in place fails."""
        if type(value) is np.ndarray:
            value = value.copy()
            value.flags.writeable = False
        object.__setattr__(self, name, value)
        if name in _STRUCTURE_FIELDS:
            self.__dict__.pop("_structure_id", None)
        elif name == "size":
            self.__dict__.pop("_size_id", None)

    def __getstate__(self) -> dict:  # the ids are this process's
        return {k: v for k, v in self.__dict__.items() if k not in ("_structure_id", "_size_id")}

    def __setstate__(self, state: dict) -> None:  # unpickled and deep-copied frames store theirs read-only too
        for name, value in state.items():
            setattr(self, name, value)

    def structure_id(self) -> int:
        """A number for (name, parent, joint, active, shape, contact), the same for equal ones in
        this process (kept until one of them is set): kinematic models key their structure on it."""
        i = self.__dict__.get("_structure_id")
        if i is None:
            i = self.__dict__["_structure_id"] = _interned(
                _STRUCTURE_IDS, (self.name, self.parent, self.joint, self.active, self.shape, self.contact))
        return i

    def size_id(self) -> int:
        """As ``structure_id``, for the shape's size."""
        i = self.__dict__.get("_size_id")
        if i is None:
            i = self.__dict__["_size_id"] = _interned(_SIZE_IDS, self.size.tobytes())
        return i


_STRUCTURE_FIELDS = frozenset(("name", "parent", "joint", "active", "shape", "contact"))
_STRUCTURE_IDS: dict[tuple, int] = {}  # FrameData.structure_id's numbers
_SIZE_IDS: dict[bytes, int] = {}  # FrameData.size_id's
_IDS = itertools.count()  # numbers are never reused, so a table may be emptied: equal values then get new ones


_STRUCTURE_ID, _SIZE_ID = operator.attrgetter("_structure_id"), operator.attrgetter("_size_id")


def structure_ids(frames: Sequence[FrameData]) -> tuple[int, ...]:
    """The frames' ``structure_id()``: read in one C-level pass where every frame holds its id
    (as copies and frames seen before do), computed where one does not."""
    try:
        return tuple(map(_STRUCTURE_ID, frames))
    except AttributeError:
        return tuple([d.structure_id() for d in frames])


def size_ids(frames: Sequence[FrameData]) -> tuple[int, ...]:
    """The frames' ``size_id()``, as ``structure_ids``."""
    try:
        return tuple(map(_SIZE_ID, frames))
    except AttributeError:
        return tuple([d.size_id() for d in frames])


def _interned(table: dict, key) -> int:
    i = table.get(key)
    if i is None:
        if len(table) >= 4096:
            table.clear()
        i = table[key] = next(_IDS)
    return i


_MJCF_SOURCES: dict[tuple, "Config"] = {}  # Configs of MJCF texts and files (by path, mtime, size), as add_mjcf read them


def _source_key(source) -> tuple | None:
    """The key of an MJCF source in ``_MJCF_SOURCES``: ("text", the text), or ("file", resolved
    path, modification time, size); None for an MjModel or a path that does not exist."""
    if isinstance(source, str) and source.lstrip().startswith("<"):
        return ("text", source)
    if isinstance(source, (str, Path)):
        try:
            path = Path(source).resolve()
            st = path.stat()
        except (OSError, ValueError):
            return None  # load_mjcf says what is wrong
        return ("file", str(path), st.st_mtime_ns, st.st_size)
    return None


def _copy_frame(d: FrameData) -> FrameData:
    """A copy of d that shares its (read-only) arrays; copying them took most of a KOMO problem's
    set-up. Its structure and size ids are taken first, so that copies of copies have them."""
    d.structure_id()
    d.size_id()
    c = FrameData.__new__(FrameData)
    c.__dict__ = d.__dict__.copy()
    return c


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
        if shape == ST.ssBox and size[3] > 0.5 * size[:3].min() + 1e-12:
            raise InvalidArgumentError(f"size {size.tolist()} of ssBox {self.name!r}: the corner radius {size[3]:g} "
                                       f"exceeds half the shortest side ({0.5 * size[:3].min():g} m)")
        if shape == ST.ssCylinder and len(size) == 3 and size[2] > min(size[1], 0.5 * size[0]) + 1e-12:
            raise InvalidArgumentError(f"size {size.tolist()} of ssCylinder {self.name!r}: the edge radius {size[2]:g} "
                                       "exceeds the radius or half the length")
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

    def set_mass(self, mass: float, com: Sequence[float] | None = None,
                 inertia: Sequence[float] | None = None) -> "Frame":
        """Mass [kg]; optionally the centre of mass in the frame [m] and the inertia about it
        [kg m^2] (3 principal values along the frame's axes, or a symmetric 3x3 matrix); the
        planner's inverse dynamics (``planners.motion.dynamics``) reads them."""
        if not (np.isfinite(mass) and mass >= 0):
            raise InvalidArgumentError(f"mass {mass} of {self.name!r}: expected a non-negative mass [kg]")
        self._d.mass = float(mass)
        if com is not None:
            self._d.com = _vec(com, 3, "centre of mass")
        if inertia is not None:
            inertia_m = np.asarray(inertia, dtype=float)
            inertia_m = np.diag(inertia_m) if inertia_m.shape == (3,) else inertia_m
            if (inertia_m.shape != (3, 3) or not np.all(np.isfinite(inertia_m))
                    or not np.allclose(inertia_m, inertia_m.T, atol=1e-12) or np.linalg.eigvalsh(inertia_m).min() < -1e-12):
                raise InvalidArgumentError(f"inertia {np.asarray(inertia).tolist()} of {self.name!r}: expected 3 "
                                           "non-negative principal values or a symmetric positive semi-definite 3x3 [kg m^2]")
            self._d.inertia = inertia_m
        return self

    def set_joint(self, joint: JT, limits: Sequence[float] | None = None) -> "Frame":
        if not isinstance(joint, JT):
            raise UnknownNameError("joint type", joint, [j.name for j in JT])
        d = self._d
        d.joint = joint
        n = len(JOINT_DOFS[joint])
        d.q = np.zeros(n)
        if limits is not None:
            lim = np.asarray(limits, dtype=float)
            if lim.size != 2 * n or np.any(np.isnan(lim)) or np.any(lim.reshape(n, 2)[:, 0] > lim.reshape(n, 2)[:, 1]):
                raise InvalidArgumentError(f"limits {np.asarray(limits).tolist()} of {joint.name} {self.name!r}: expected "
                                           f"{n} (lower, upper) pairs with lower <= upper (+-inf for none)")
            limits = lim.reshape(n, 2)
        d.limits = limits
        self._C._changed()
        return self

    def set_joint_state(self, q: Sequence[float]) -> "Frame":
        d = self._d
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != d.q.shape:
            raise InvalidArgumentError(f"joint state of {self.name!r} has {len(d.q)} values, got {q.tolist()}")
        if not np.all(np.isfinite(q)):
            raise InvalidArgumentError(f"joint state {q.tolist()} of {self.name!r} is not finite")
        d.q = q
        for other in self._C._coupled.get(self.name, []):
            self._C._frames[other].q = q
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
        self.mjcf_models: list = []  # the MuJoCo models added (motion.ik's mink works on the first); shared by copies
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

    def add_mjcf(self, source) -> "Config":
        """Add the bodies, joints, geoms and sites of an MJCF model as frames, joints and shapes:
        ``source`` is a ``mujoco.MjModel``, MJCF text (a str starting with '<') or a file path.

        Text or a file is compiled and read once per process (a file kept by path, modification
        time and size: an edit to a file it includes is not seen until the process restarts);
        adding it again to an empty Config copies those frames (~0.1 ms instead of ~17 ms for the
        Panda scene), and Configs made from one source share its MuJoCo model, as copies do."""
        key = _source_key(source)
        if key is not None and self._is_empty():
            template = _MJCF_SOURCES.get(key)
            if template is None:
                template = Config().add_mjcf(load_mjcf(source))
                _MJCF_SOURCES[key] = template
                if len(_MJCF_SOURCES) > 16:
                    del _MJCF_SOURCES[next(iter(_MJCF_SOURCES))]
            version = self._version
            self.__dict__.update(template.copy().__dict__)
            self._version = version
            self._changed()
            return self
        m = load_mjcf(source)
        add_mjcf(self, m)
        self.mjcf_models.append(m)
        self._changed()
        return self

    def _is_empty(self) -> bool:
        return not (self._frames or self.collision_excludes or self._joint_aliases or self._coupled or self.mjcf_models)

    def add_file(self, path: str | Path) -> "Config":
        """Add an MJCF file (rai's name for ``add_mjcf`` with a path)."""
        if isinstance(path, str) and path.lstrip().startswith("<"):
            raise InvalidArgumentError("add_file takes a path; MJCF text goes to add_mjcf")
        return self.add_mjcf(Path(path))

    def copy(self) -> "Config":
        """A copy that changes independently of this one; the MuJoCo models it was built from and
        the frames' read-only arrays are shared (nothing writes into them). Frames are copied field
        by field (``copy.deepcopy`` took ~2 ms for the Panda scene, which every KOMO problem copies);
        any other attribute goes through ``copy.deepcopy``."""
        C = type(self).__new__(type(self))  # a subclass stays one, as with deepcopy
        memo = {id(m): m for m in self.mjcf_models}
        known = {"_frames": lambda fs: {k: _copy_frame(d) for k, d in fs.items()},
                 "collision_excludes": set, "_joint_aliases": dict,
                 "_coupled": lambda c: {k: list(v) for k, v in c.items()}, "mjcf_models": list}
        C.__dict__ = {k: known[k](v) if k in known else _copy.deepcopy(v, memo) for k, v in self.__dict__.items()}
        return C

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
            d.q = q[i:i + len(d.q)]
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
