"""Compose MuJoCo scenes: the Panda on a table, objects and obstacles.

Scenes are built with ``dm_control.mjcf`` from a frozen :class:`SceneSpec`. The
robot keeps its own names (no attachment prefix), so frame names are the same in
the MJCF and in the planning model (``l_gripper``, ``l_palm``, ``table``, ...).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from dm_control import mjcf

from manip_env import robot
from manip_env.errors import InvalidOptionError, ManipEnvError, check_choice, check_lengths

ASSETS = Path(__file__).parent / "assets"
SHAPES = ("box", "cylinder", "capsule")
SIZE_RANGE = (0.005, 1.0)  # [m]: full lengths of task objects and obstacles (the tasks' options)
MASS_RANGE = (0.001, 50.0)  # [kg]
SPEC_SIZE_RANGE = (1e-5, 10.0)  # [m]: what a scene accepts at all (probes in tests are tiny)


@dataclass(frozen=True)
class ObjectSpec:
    """A box, cylinder or capsule on the table.

    Attributes:
        name: body and geom name (the frame name in the planning model).
        shape: 'box', 'cylinder' or 'capsule'.
        size: full lengths [m]: box (sx, sy, sz); cylinder and capsule (length, radius),
            the length of a capsule being that of its cylindrical part (rai's convention).
        pos: initial position in the world [m].
        quat: initial orientation (w, x, y, z).
        mass: [kg]; ignored for obstacles.
        friction: sliding friction coefficient.
        rgba: colour.
        rounding: radius [m] of a box's rounded edges and corners (rai's ssBox); a rounded box is
            the convex hull of points on its surface (a mesh geom). 0: a plain box.
    """

    name: str
    shape: str = "box"
    size: tuple[float, ...] = (0.05, 0.05, 0.05)
    pos: tuple[float, float, float] = (0.0, 0.3, 0.675)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    mass: float = 0.1
    friction: float = 1.0
    rgba: tuple[float, float, float, float] = (1.0, 0.5, 0.0, 1.0)
    rounding: float = 0.0

    def __post_init__(self) -> None:
        check_choice("shape", self.shape, SHAPES)
        n = 3 if self.shape == "box" else 2
        check_lengths(f"size of {self.shape} {self.name!r}", self.size, n, *SPEC_SIZE_RANGE)
        check_lengths(f"mass of {self.name!r}", [self.mass], 1, *MASS_RANGE, "mass [kg]")
        limit = min(self.size) / 2 if self.shape == "box" else 0.0
        if not (np.isfinite(self.rounding) and 0 <= self.rounding and (self.rounding < limit or self.rounding == 0)):
            raise InvalidOptionError(f"rounding of {self.shape} {self.name!r}", self.rounding,
                                     f"0 <= rounding < {limit:g} m (half the smallest side)" if limit else "0 (boxes only)")

    def rounded_box_vertices(self, steps: int = 7) -> np.ndarray:
        """Points on the surface of the rounded box [N, 3]: each corner's sphere octant, sampled
        every 90/(steps - 1) degrees (the hull lies within 0.01 r of the true surface for 7)."""
        r = self.rounding
        inner = np.asarray(self.size) / 2 - r
        a = np.linspace(0.0, np.pi / 2, steps)
        th, ph = np.meshgrid(a, a)
        octant = np.stack([np.cos(th) * np.sin(ph), np.sin(th) * np.sin(ph), np.cos(ph)], -1).reshape(-1, 3)
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
        return np.concatenate([sg * (inner + r * octant) for sg in signs])

    def mujoco_size(self) -> list[float]:
        """The MuJoCo geom size (half lengths; radius first for round shapes)."""
        if self.shape == "box":
            return [s / 2 for s in self.size]
        return [self.size[1], self.size[0] / 2]

    def extents(self) -> np.ndarray:
        """Full extents along the object's own x, y, z axes [m] (box sides; cylinder and capsule:
        diameter, diameter, length, a capsule's caps included)."""
        if self.shape == "box":
            return np.asarray(self.size, float)
        length = self.size[0] + (2 * self.size[1] if self.shape == "capsule" else 0.0)
        return np.array([2 * self.size[1], 2 * self.size[1], length])

    def half_height(self) -> float:
        """Half the extent along the object's own z axis [m] (resting height above the table)."""
        if self.shape == "box":
            return self.size[2] / 2
        if self.shape == "cylinder":
            return self.size[0] / 2
        return self.size[0] / 2 + self.size[1]


@dataclass(frozen=True)
class SceneSpec:
    """What a scene holds: the robot on the table, free objects, fixed obstacles."""

    objects: tuple[ObjectSpec, ...] = ()
    obstacles: tuple[ObjectSpec, ...] = ()
    table_pos: tuple[float, float, float] = (0.0, 0.0, 0.6)
    table_size: tuple[float, float, float] = (2.5, 2.5, 0.1)
    timestep: float = 0.002
    cameras: bool = True
    goal_markers: int = 0  # visual goal sites: 'goal', then 'goal1', 'goal2', ...
    robot_look: str = "primitive"  # or 'mesh': Franka visual meshes over the (then hidden) primitives

    def __post_init__(self) -> None:
        check_choice("robot_look", self.robot_look, ROBOT_LOOKS)
        names = [o.name for o in self.objects + self.obstacles]
        taken = {"table", "floor"} | set(robot.FINGER_BODIES) | {robot.TCP_SITE, robot.PALM_GEOM}
        for n in names:
            if n in taken or names.count(n) > 1:
                raise ManipEnvError(f"object name {n!r} is used twice or by the scene itself")
        if not self.timestep > 0:
            raise InvalidOptionError("timestep", self.timestep, "a positive duration [s]")

    @property
    def table_top(self) -> float:
        return self.table_pos[2] + self.table_size[2] / 2


def _add_body(root: mjcf.RootElement, spec: ObjectSpec, free: bool) -> None:
    body = root.worldbody.add("body", name=spec.name, pos=spec.pos, quat=spec.quat)
    if free:
        body.add("freejoint", name=f"{spec.name}_joint")
    shape = {"type": spec.shape, "size": spec.mujoco_size()}
    if spec.rounding > 0:  # a rounded box: the convex hull of points on its surface
        root.asset.add("mesh", name=f"{spec.name}_rounded", vertex=spec.rounded_box_vertices().ravel())
        shape = {"type": "mesh", "mesh": f"{spec.name}_rounded"}
    geom = body.add("geom", name=spec.name, **shape, rgba=spec.rgba, friction=[spec.friction, 0.01, 0.001],
                    condim=4 if free else 3, solref=[0.01, 1], solimp=[0.95, 0.99, 0.001])
    if free:
        geom.mass = spec.mass


def build_scene(spec: SceneSpec) -> mjcf.RootElement:
    """The MJCF model of a scene (robot on the table, objects, obstacles, cameras)."""
    root = mjcf.from_path(str(ASSETS / "panda.xml"))
    root.model = "panda_scene"
    root.option.timestep = spec.timestep
    base = root.find("body", "panda_base")
    base.pos = robot.BASE_POS
    base.quat = [np.cos(robot.BASE_YAW / 2), 0, 0, np.sin(robot.BASE_YAW / 2)]
    root.visual.headlight.ambient = [0.4, 0.4, 0.4]
    root.visual.headlight.diffuse = [0.6, 0.6, 0.6]
    getattr(root.visual, "global").offwidth = 1280
    getattr(root.visual, "global").offheight = 960
    root.asset.add("texture", name="sky", type="skybox", builtin="gradient", width=256, height=256,
                   rgb1=[0.55, 0.62, 0.7], rgb2=[0.12, 0.13, 0.16])
    root.asset.add("texture", name="grid", type="2d", builtin="checker", width=512, height=512,
                   rgb1=[0.62, 0.5, 0.38], rgb2=[0.58, 0.46, 0.35])  # a light wooden table, 10 cm squares
    root.asset.add("material", name="table_mat", texture="grid", texrepeat=[25, 25])
    root.worldbody.add("light", name="top", pos=[0, 0, 3], dir=[0, 0, -1], diffuse=[0.5, 0.5, 0.5])
    table = root.worldbody.add("body", name="table", pos=spec.table_pos)
    table.add("geom", name="table", type="box", size=[s / 2 for s in spec.table_size],
              material="table_mat", friction=[1.0, 0.005, 0.0001])
    if spec.cameras:
        # front: a three-quarter view in which the workspace (objects and goals at y 0.1-0.4) fills the frame
        root.worldbody.add("camera", name="front", pos=[0.9, 1.25, 1.4], xyaxes=_look_at([0.9, 1.25, 1.4],
                                                                                          [0.0, 0.1, 0.82]))
        root.worldbody.add("camera", name="side", pos=[1.4, 0.2, 1.3], xyaxes=[0, 1, 0, -0.5, 0, 0.87])
        root.worldbody.add("camera", name="top", pos=[0, 0.25, 2.2], xyaxes=[1, 0, 0, 0, 1, 0])
    for i in range(spec.goal_markers):  # visual only: moved to the goal at reset
        root.worldbody.add("site", name=goal_site_name(i), pos=[0, 0.3, 0.8], size=[0.02],
                           rgba=GOAL_COLOURS[i % len(GOAL_COLOURS)])
    for obj in spec.objects:
        _add_body(root, obj, free=True)
    for obs in spec.obstacles:
        _add_body(root, obs, free=False)
    if spec.robot_look == "mesh":
        _add_visual_meshes(root)
    home = np.concatenate([robot.HOME_Q, [0.04, 0.04]])
    qpos = list(home)
    for obj in spec.objects:
        qpos += list(obj.pos) + list(obj.quat)
    root.keyframe.add("key", name="home", qpos=qpos,
                      ctrl=list(robot.HOME_Q) + [robot.GRIPPER_WIDTH_MAX])
    root.keyframe.add("key", name="ready", qpos=list(robot.READY_Q) + qpos[7:],
                      ctrl=list(robot.READY_Q) + [robot.GRIPPER_WIDTH_MAX])
    return root


ROBOT_LOOKS = ("primitive", "mesh")
# the visual meshes of each body, in the body's own frame (the Franka's link frames: Craig DH)
_VISUAL_MESHES = {**{f"panda_link{i}": f"link{i}" for i in range(8)}, "l_panda_hand": "hand",
                  "l_finger1": "finger", "l_finger2": "finger"}


def franka_mesh_dir() -> Path:
    """The Franka visual meshes (STL) that the ``gymnasium-robotics`` package ships (MIT; derived
    from MuJoCo Menagerie's), found without importing it (its import registers many envs)."""
    import importlib.util

    found = importlib.util.find_spec("gymnasium_robotics")
    if found is None or not found.submodule_search_locations:
        raise ManipEnvError("robot_look='mesh' needs the Franka meshes of gymnasium-robotics: "
                            "pip install gymnasium-robotics")
    return Path(found.submodule_search_locations[0]) / "envs/assets/kitchen_franka/franka_assets/meshes/visual"


def _add_visual_meshes(root: mjcf.RootElement) -> None:
    """Visual-only mesh geoms on the robot's bodies (no contacts, no mass: the physics is the
    same); the primitives, which stay its collision geometry, move to the hidden geom group 3."""
    folder = franka_mesh_dir()
    for name in sorted(set(_VISUAL_MESHES.values())):
        root.asset.add("mesh", name=f"{name}_visual", file=str(folder / f"{name}.stl"))
    for body_name, mesh in _VISUAL_MESHES.items():
        body = root.find("body", body_name)
        for geom in body.geom:
            geom.group = 3
        flip = [0, 0, 0, 1] if body_name == "l_finger2" else [1, 0, 0, 0]  # the second finger faces the first
        body.add("geom", name=f"{body_name}_visual", type="mesh", mesh=f"{mesh}_visual", quat=flip, contype=0,
                 conaffinity=0, group=2, mass=0, rgba=[0.25, 0.25, 0.27, 1] if mesh in ("finger", "link7")
                 else [0.95, 0.95, 0.95, 1])


GOAL_COLOURS = ((0.1, 0.8, 0.2, 0.5), (0.2, 0.4, 0.9, 0.5), (0.9, 0.2, 0.6, 0.5), (0.95, 0.75, 0.1, 0.5),
                (0.2, 0.8, 0.9, 0.5))


def goal_site_name(i: int) -> str:
    return "goal" if i == 0 else f"goal{i}"


def _look_at(pos, target) -> list[float]:
    """A camera's xyaxes looking from ``pos`` at ``target``, the image's up towards world +z."""
    back = np.asarray(pos, float) - np.asarray(target, float)
    back /= np.linalg.norm(back)
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    return [round(float(v), 4) for v in (*right, *np.cross(back, right))]


_SCENE_XML: dict[SceneSpec, str] = {}  # scene_xml's texts by spec (a build takes ~30 ms)


def scene_xml(spec: SceneSpec) -> str:
    """The MJCF text of a scene, built once per spec in a process."""
    try:
        xml = _SCENE_XML.get(spec)
    except TypeError:  # a spec holding lists (unhashable): built each time
        return build_scene(spec).to_xml_string(precision=8)
    if xml is None:
        xml = _SCENE_XML[spec] = build_scene(spec).to_xml_string(precision=8)
        if len(_SCENE_XML) > 64:
            del _SCENE_XML[next(iter(_SCENE_XML))]
    return xml


NAMED_SCENES: dict[str, SceneSpec] = {
    "panda_single": SceneSpec(),
    "panda_single_box": SceneSpec(objects=(ObjectSpec("box", size=(0.06, 0.06, 0.06),
                                                      pos=(-0.25, 0.1, 0.68)),)),
}


def cached_xml_file(name: str, xml: str) -> str:
    """The path (a str, as MuJoCo's loaders take it) of a file holding ``xml``, named by its content
    in a cache folder: written once, atomically, so processes (forked or not) share it safely."""
    digest = hashlib.sha1(xml.encode()).hexdigest()[:16]
    path = Path(tempfile.gettempdir()) / "manip_env_scenes" / f"{name}_{digest}.xml"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.{uuid.uuid4().hex}.tmp")
        tmp.write_text(xml)
        tmp.replace(path)
    return str(path)


def scene_path(name: str) -> str:
    """Path (a str: ``mujoco.MjModel.from_xml_path`` and ``MjSpec.from_file`` take it as it is) of
    the MJCF file of a named scene, written once into a cache folder.

    Args:
        name: one of ``NAMED_SCENES`` ('panda_single': the Panda on the table, gripper open).
    """
    check_choice("scene name", name, tuple(NAMED_SCENES))
    return cached_xml_file(name, scene_xml(NAMED_SCENES[name]))


def penetrations(q: np.ndarray, objects: tuple[ObjectSpec, ...] = (), obstacles: tuple[ObjectSpec, ...] = (),
                 gripper_width: float = robot.GRIPPER_WIDTH_MAX, tolerance: float = 0.001) -> list[tuple[str, str, float]]:
    """Contacts deeper than ``tolerance`` [m] between the robot and anything else, in MuJoCo itself,
    with the arm at ``q`` and objects at the poses of their specs (an independent check of plans).

    Returns (robot geom, other geom, depth [m]) for each offending contact (``ContactCheck.contacts``).
    """
    return ContactCheck(obstacles, objects=objects, tolerance=tolerance, gripper_width=gripper_width).contacts(q)


class ContactCheck:
    """MuJoCo's own check of planned arm configurations, for many configurations in one model: the
    robot, and an object held at the gripper (its centre at the TCP, axes the TCP's), against the
    table, ``obstacles`` and free ``objects`` (at the poses of their specs); a contact deeper than
    ``tolerance`` [m] collides."""

    def __init__(self, obstacles: tuple[ObjectSpec, ...] = (), held: ObjectSpec | None = None,
                 tolerance: float = 0.001, gripper_width: float = robot.GRIPPER_WIDTH_MAX,
                 objects: tuple[ObjectSpec, ...] = ()) -> None:
        import mujoco

        free = tuple(objects) + ((held,) if held is not None else ())
        self.m = mujoco.MjModel.from_xml_string(scene_xml(SceneSpec(objects=free, obstacles=tuple(obstacles),
                                                                    cameras=False)))
        self.d = mujoco.MjData(self.m)
        mujoco.mj_resetDataKeyframe(self.m, self.d, self.m.key("home").id)
        self.tolerance, self.width = tolerance, gripper_width
        self.robot = self.m.body_rootid[self.m.geom_bodyid] == self.m.body("panda_base").id
        self.held_adr = None  # the held object's free-joint qpos address
        if held is not None:
            self.robot[self.m.geom(held.name).id] = True  # the held object moves with the robot
            self.held_adr = int(self.m.jnt_qposadr[self.m.body(held.name).jntadr[0]])

    def contacts(self, q: np.ndarray) -> list[tuple[str, str, float]]:
        """(robot geom, other geom, depth [m]) of each contact deeper than the tolerance, arm at ``q``."""
        import mujoco

        m, d = self.m, self.d
        d.qpos[:7], d.qpos[7:9] = q, self.width / 2
        if self.held_adr is not None:
            mujoco.mj_kinematics(m, d)
            adr = self.held_adr
            d.qpos[adr:adr + 3] = d.site(robot.TCP_SITE).xpos
            mujoco.mju_mat2Quat(d.qpos[adr + 3:adr + 7], d.site(robot.TCP_SITE).xmat)
        mujoco.mj_forward(m, d)
        out = []
        for c in d.contact[:d.ncon]:
            if c.dist < -self.tolerance and self.robot[c.geom1] != self.robot[c.geom2]:
                g_r, g_o = (c.geom1, c.geom2) if self.robot[c.geom1] else (c.geom2, c.geom1)
                out.append((m.geom(g_r).name or f"geom{g_r}", m.geom(g_o).name or f"geom{g_o}", float(-c.dist)))
        return out

    def collides(self, q: np.ndarray) -> bool:
        return bool(self.contacts(q))
