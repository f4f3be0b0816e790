"""Batched kinematics of a Config: ``KinematicModel`` (the compiled structure over many slices,
with re-parenting switches) and ``KinState`` (frame poses and the DOF axes Jacobians are built
from). The numba kernels it mirrors are in ``kin.kernels``."""

from __future__ import annotations

import itertools
import operator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np

from planners import backend
from planners.geom.rotations import cross, quat_to_mat, rotvec_left_jacobian
from planners.geom.shapes import ST, collision_shape
from planners.kin import kernels
from planners.kin.collision import box_columns
from planners.kin.config import size_ids, structure_ids
from planners.kin.joints import JOINT_DOFS, JT, _joint_group_transform, joint_transform

if TYPE_CHECKING:  # annotations only
    from planners.kin.config import Config, FrameData

_POS, _QUAT, _Q, _LIMITS = (operator.attrgetter(a) for a in ("pos", "quat", "q", "limits"))  # C-level reads
_STRUCTURES: dict[tuple, dict] = {}  # KinematicModel structures by Config structure (oldest dropped first)
_NOT_MOVED = (np.zeros(0, dtype=np.int64), np.zeros((0, 7)))  # KinematicModel._moved where no rows are replaced
_NO_DOFS = np.zeros(0)  # z0 without stable DOFs (shared: nothing can be written into it)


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
        # what does not depend on poses, joint values and shape sizes is shared by models of the
        # same structure; what depends on the sizes too, by models of the same structure and sizes
        key = (n_slices, tuple(stable), tuple(switches), frozenset(C.collision_excludes),
               structure_ids(frames))
        structure = _STRUCTURES.get(key)
        if structure is None:
            self._build_structure(C, frames, n_slices, stable, switches)
            structure = _STRUCTURES[key] = {k: v for k, v in self.__dict__.items()}
            if len(_STRUCTURES) > 64:
                del _STRUCTURES[next(iter(_STRUCTURES))]
        self.__dict__ = self._sized_structure(structure, frames).copy()  # (a dict's copy: no inserts, no resizes)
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
        # the shaped frames (every shape type but meshes has a coal geometry, whatever its size)
        self.shaped = [i for i, d in enumerate(frames) if d.shape is not None and collision_shape(d.shape, d.size) is not None]
        self.shape_is_box = np.zeros(F, dtype=bool)
        self.shape_is_capsule = np.zeros(F, dtype=bool)  # capsules along z: half length, radius
        for i in self.shaped:
            self.shape_is_box[i] = frames[i].shape in (ST.box, ST.ssBox)
            self.shape_is_capsule[i] = frames[i].shape == ST.capsule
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
        joint_of = {k for k, _, _ in self.joint_frames}
        self.passive_joints = [i for i, d in enumerate(frames) if d.joint not in (JT.none, JT.rigid) and i not in joint_of]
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
        self._layouts: dict = {}  # KOMO._program's layouts, by their objectives (structure: shared)
        self._sized: dict = {}  # _sized_structure's dicts by the shapes' sizes (structure: shared)
        self._values_memo: list = [None]  # _set_values' last (inputs, outputs) (structure: shared)
        self._moved_rows: list = [None]  # _set_values' last moved frames and their index array (shared; never written)
        self._bounds_memo: list = [None]  # KOMO's last (joint limits, variable bounds) without a fixed end (shared)
        self._wrist_dofs: dict = {}  # ManipulationModelling's wrist DOF by gripper frame (shared)
        self._wrist_shifts: dict = {}  # ManipulationModelling's wrist shifts by (wrist DOF, slices, turns) (shared)
        self.anc_stack = np.stack([mo.anc for mo in modes])  # [modes, F, D] which DOFs move each frame
        self._link_orders = np.stack(self.mode_link_order)  # [modes, F] as kernels.mode_transforms takes them
        self._parents = np.stack(self.mode_parents).astype(np.int64)
        self._switched = np.array(self.switched, dtype=np.int64)
        sliders = [i for i in self.passive_joints
                   if len(JOINT_DOFS[frames[i].joint]) == 1 and JOINT_DOFS[frames[i].joint][0][0] == "t"]
        self._passive = (np.array(sliders, dtype=np.int64), np.array([JOINT_DOFS[frames[i].joint][0][1] for i in sliders],
                                                                      dtype=float).reshape(-1, 3),
                         [i for i in self.passive_joints if i not in sliders])
        self._passive_set = frozenset(self.passive_joints)

    def _sized_structure(self, structure: dict, frames: list[FrameData]) -> dict:
        """The structure with what depends on the shapes' sizes: their coal geometry, bounding radii,
        box half extents, capsules, the narrow phase's arrays and the box columns of the collision
        pairs (built once per structure and sizes)."""
        sized, key = structure["_sized"], size_ids(list(map(frames.__getitem__, structure["shaped"])))
        out = sized.get(key)
        if out is None:
            self.__dict__ = dict(structure)  # what _build_sizes reads
            out = sized[key] = {**structure, **self._build_sizes(frames)}
            if len(sized) > 64:
                del sized[next(iter(sized))]
        return out

    def _build_sizes(self, frames: list[FrameData]) -> dict:
        F = self.F
        shapes = {i: collision_shape(frames[i].shape, frames[i].size) for i in self.shaped}  # coal geometry
        radius, half, capsule = np.zeros(F), np.zeros((F, 3)), np.zeros((F, 2))
        for i, sh in shapes.items():
            radius[i] = sh.radius
            if self.shape_is_box[i]:
                half[i] = frames[i].size[:3] / 2
            elif self.shape_is_capsule[i]:
                capsule[i] = frames[i].size[0] / 2, frames[i].size[1]
        out = dict(shapes=shapes, shape_radius=radius, shape_half=half, capsule=capsule,
                   _box_column_cache={},  # collision.box_columns, per pair list
                   _solver_pack=[])  # the compiled solver's packing of this structure and sizes (komo makes it)
        self.__dict__.update(out)
        boxes = [box_columns(self, pairs) for pairs in self.mode_pairs]
        out["pair_arrays"] = (  # every mode's collision pairs and box columns, as narrowphase.shape_queries takes them
            np.cumsum([0] + [len(pairs) for pairs in self.mode_pairs]).astype(np.int64),
            np.ascontiguousarray(np.concatenate(self.mode_pairs), dtype=np.int64),
            np.cumsum([0] + [len(bx[0]) for bx in boxes]).astype(np.int64),
            *(np.ascontiguousarray(np.concatenate([bx[i] for bx in boxes])) for i in range(5)))
        out["_narrow"] = self._narrow_phase_arrays(frames)
        return out

    def _set_values(self, C: Config, frames: list[FrameData], switches: list[tuple[int, str, str]]) -> None:
        """Joint values, limits and relative poses: the prefix state, and each mode's fixed
        transforms as ``kernels.forward`` takes them (the link form of every mode, ``modes``, is
        built from the same poses on first use: the compiled path needs only the transforms)."""
        active = list(map(C._frames.__getitem__, self.active_names))  # the frames' own names (structure)
        self.z0 = np.concatenate([C._frame_data(s).q for s in self.stable_names]) if self.stable_names else _NO_DOFS
        # the poses and joint values as the frames hold them: read-only arrays, replaced (not
        # written) when a frame changes, so the same arrays are the same values (a chain of
        # problems on one Config, or Configs of one scene)
        qs = list(map(_Q, active))
        inputs = (list(map(_POS, frames)), list(map(_QUAT, frames)), [frames[i].q for i in self.passive_joints],
                  list(map(_LIMITS, active)), qs)
        last = self._values_memo[0]  # (inputs, outputs) of the last model of this structure (one read: threads)
        same_q = last is not None and all(map(operator.is_, last[0][4], qs))
        self.q0 = last[1][3] if same_q else np.concatenate(qs) if active else np.zeros(0)
        if (last is not None and all(map(operator.is_, last[0][2], inputs[2]))
                and all(map(operator.is_, last[0][3], inputs[3]))):
            moved = map(operator.or_, map(operator.is_not, last[0][0], inputs[0]),
                        map(operator.is_not, last[0][1], inputs[1]))
            changed = list(itertools.compress(range(self.F), moved))  # the frames whose pose arrays differ
            if not changed:
                self._rel, self._kernels, self.joint_limits = last[1][:3]
                self._base_rel, self._moved = self._rel, _NOT_MOVED
                if not same_q:  # the memo's other values, with these joint values
                    self._values_memo[0] = (inputs, last[1][:3] + (self.q0,))
                return
            if len(changed) <= self.F // 4 and not self._passive_set.intersection(changed):
                # a few frames moved (the objects of a new problem in the same scene): the memo's
                # relative poses with theirs replaced, as the full path below computes them; kept
                # as the replaced rows, which the compiled solve applies (``_relative`` and
                # ``_kernel_arrays`` on first use), and the memo stays the model they replace rows of
                self._base_rel, _, self.joint_limits = last[1][:3]
                poses = [a for i in changed for a in (inputs[1][i], inputs[0][i])]
                rows = self._moved_rows[0]  # (the frames, their index array) of the last model with moved rows
                if rows is None or rows[0] != changed:  # (each numpy call costs ~10 us after a MuJoCo check)
                    rows = self._moved_rows[0] = (changed, np.array(changed, dtype=np.int64))
                self._moved = (rows[1], np.concatenate(poses, dtype=float).reshape(-1, 7))
                return
        # the active DOFs' limits [n, 2] (KOMO.bounds reads them; -inf, inf where a joint has none)
        self.joint_limits = np.concatenate([np.zeros((0, 2))] + [
            lim if lim is not None else np.tile([-np.inf, np.inf], (len(d.q), 1)) for d, lim in zip(active, inputs[3])])
        F = self.F
        rel_R = kernels.quats_to_mats(np.concatenate(inputs[1]).astype(float, copy=False).reshape(F, 4))
        rel_p = np.concatenate(inputs[0]).astype(float).reshape(F, 3)
        idx, axes, others = self._passive
        if len(idx):  # sliders (the fingers): a shift along their axis
            kernels.slide(rel_R, rel_p, idx, axes, np.array([frames[i].q[0] for i in idx.tolist()], dtype=float))
        for i in others:  # any other passive joint, folded into the relative pose
            Rj, pj = joint_transform(frames[i].joint, frames[i].q)
            rel_p[i] = rel_p[i] + rel_R[i] @ pj
            rel_R[i] = rel_R[i] @ Rj
        self._set_transforms(rel_R, rel_p, inputs)

    def _set_transforms(self, rel_R: np.ndarray, rel_p: np.ndarray, inputs: tuple) -> None:
        """Each mode's fixed transforms from the relative poses (passive joints folded in); the
        model's values are then remembered with their inputs for the next model of this structure."""
        self._rel = self._base_rel = (rel_R, rel_p)
        self._moved = _NOT_MOVED
        self._kernels = self._transforms()
        self._values_memo[0] = (inputs, (self._rel, self._kernels, self.joint_limits, self.q0))

    def _transforms(self) -> tuple:
        """``kernels.forward``'s model: the structure with the fixed transforms of every mode."""
        jp, dof0, ndof = self.joint_layout
        pre4, fix4 = kernels.mode_transforms(self._link_orders, self._parents, *self._base_rel, self._switched, jp,
                                             dof0, ndof, self.D, *self._moved)
        s = self._kernel_structure
        return s[:7] + (pre4, s[7], fix4)

    def _relative(self) -> tuple[np.ndarray, np.ndarray]:
        """The relative poses of every frame (passive joints folded in), rows of moved frames replaced."""
        rel = self.__dict__.get("_rel")
        if rel is None:
            (rel_R, rel_p), (moved, poses) = self._base_rel, self._moved
            rel_R, rel_p = rel_R.copy(), rel_p.copy()
            for i, pose in zip(moved.tolist(), poses):
                rel_R[i], rel_p[i] = quat_to_mat(pose[:4]), pose[4:]
            rel = self._rel = (rel_R, rel_p)
        return rel

    @property
    def modes(self) -> list[_Mode]:
        """Each mode's link form (``_Mode``) for the Config's relative poses; built on first use."""
        modes = self.__dict__.get("_modes")
        if modes is None:
            rel_R, rel_p = self._relative()
            modes = []
            for mi in range(len(self.mode_parents)):
                if mi:
                    rel_R, rel_p = rel_R.copy(), rel_p.copy()
                    c = self.switched[mi - 1]
                    rel_R[c], rel_p[c] = np.eye(3), np.zeros(3)
                mode = self._make_mode(mi, rel_R, rel_p)
                mode.pairs = self.mode_pairs[mi]
                modes.append(mode)
            self._modes = modes
        return modes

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
        cand = np.array([i for i in self.shaped if kinds[i][2] != 0], dtype=int)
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
        if backend.compiled():
            vals = np.ascontiguousarray(vals, dtype=float)
            modes = self.slice_mode[:S] if len(self.mode_parents) > 1 else np.zeros(S, dtype=np.int64)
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
        k = self.__dict__.get("_kernels")
        if k is None:
            k = self._kernels = self._transforms()
        return k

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
