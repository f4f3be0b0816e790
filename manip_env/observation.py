"""The layout of PandaEnv's ``observation`` vector (``observation="full"``), defined once: the env
writes these slices and the policies, learners and tools read them (PandaEnv's docstring
tabulates them with their units).

The robot's 22 entries come first; then one block of ``OBJECT_SIZE`` entries for each of the
task's free objects, in the task's order; then one block of ``OBSTACLE_SIZE`` for each obstacle.
A task's :class:`Layout` names each block's slices (``layout.objects["box1"].pos``); the module
constants ``OBJECT``, ``OBJECT_QUAT``, ... are those of the first object, ``OBSTACLE``, ... of the
first obstacle (the layout of every single-object task).
"""

from __future__ import annotations

from dataclasses import dataclass

JOINTS = slice(0, 7)  # arm joint positions [rad]
JOINT_VELOCITIES = slice(7, 14)  # [rad/s]
FINGER_WIDTH = 14  # both fingers [m]
TCP = slice(15, 18)  # TCP position, world frame [m]
TCP_QUAT = slice(18, 22)  # (w, x, y, z)
ROBOT_SIZE = 22  # entries before the objects'

OBJECT_SIZE = 19  # entries of one object
OBSTACLE_SIZE = 6  # entries of one obstacle


@dataclass(frozen=True)
class ObjectSlices:
    """Where one free object's entries lie in the observation vector (``start`` is its first)."""

    name: str
    start: int

    def _at(self, a: int, b: int) -> slice:
        return slice(self.start + a, self.start + b)

    @property
    def pos(self) -> slice:  # position [m]
        return self._at(0, 3)

    @property
    def xy(self) -> slice:  # where perception noise acts: objects rest on the table
        return self._at(0, 2)

    @property
    def quat(self) -> slice:  # (w, x, y, z)
        return self._at(3, 7)

    @property
    def pose(self) -> slice:  # position and quaternion, as MuJoCo's free joint holds them
        return self._at(0, 7)

    @property
    def velocity(self) -> slice:  # linear, world frame [m/s]
        return self._at(7, 10)

    @property
    def angular_velocity(self) -> slice:  # object frame [rad/s]
        return self._at(10, 13)

    @property
    def velocities(self) -> slice:
        return self._at(7, 13)

    @property
    def extents(self) -> slice:  # full lengths along the object's own axes [m]
        return self._at(13, 16)

    @property
    def shape(self) -> slice:  # one-hot: box, cylinder, capsule
        return self._at(16, 19)

    @property
    def static(self) -> slice:  # extents and shape: constant over an episode
        return self._at(13, 19)


@dataclass(frozen=True)
class ObstacleSlices:
    """Where one obstacle's entries lie in the observation vector."""

    name: str
    start: int

    @property
    def pos(self) -> slice:  # position [m]
        return slice(self.start, self.start + 3)

    @property
    def xy(self) -> slice:
        return slice(self.start, self.start + 2)

    @property
    def extents(self) -> slice:  # full lengths, axis-aligned [m]
        return slice(self.start + 3, self.start + 6)


@dataclass(frozen=True)
class Layout:
    """The observation vector of a task: the robot, then its objects' and obstacles' blocks."""

    objects: dict[str, ObjectSlices]
    obstacles: dict[str, ObstacleSlices]
    size: int

    @classmethod
    def of(cls, object_names: tuple[str, ...], obstacle_names: tuple[str, ...]) -> "Layout":
        objects = {n: ObjectSlices(n, ROBOT_SIZE + i * OBJECT_SIZE) for i, n in enumerate(object_names)}
        start = ROBOT_SIZE + len(object_names) * OBJECT_SIZE
        obstacles = {n: ObstacleSlices(n, start + i * OBSTACLE_SIZE) for i, n in enumerate(obstacle_names)}
        return cls(objects, obstacles, start + len(obstacle_names) * OBSTACLE_SIZE)


_FIRST = ObjectSlices("object", ROBOT_SIZE)
OBJECT = _FIRST.pos
OBJECT_XY = _FIRST.xy
OBJECT_QUAT = _FIRST.quat
OBJECT_POSE = _FIRST.pose
OBJECT_VELOCITY = _FIRST.velocity
OBJECT_ANGULAR_VELOCITY = _FIRST.angular_velocity
OBJECT_VELOCITIES = _FIRST.velocities
OBJECT_EXTENTS = _FIRST.extents
OBJECT_SHAPE = _FIRST.shape
OBJECT_STATIC = _FIRST.static

_FIRST_OBSTACLE = ObstacleSlices("obstacle", ROBOT_SIZE + OBJECT_SIZE)  # after one object
OBSTACLE = _FIRST_OBSTACLE.pos
OBSTACLE_XY = _FIRST_OBSTACLE.xy
OBSTACLE_EXTENTS = _FIRST_OBSTACLE.extents

# observation="tcp" (Reach's default, as panda-gym's)
TCP_ONLY = slice(0, 3)
TCP_ONLY_VELOCITY = slice(3, 6)
