"""Shape types and their collision geometry (coal), cached by type and size."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from enum import Enum

import numpy as np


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

SIZE_LENGTHS = {ST.box: (3,), ST.ssBox: (4,), ST.capsule: (2,), ST.cylinder: (2,), ST.ssCylinder: (2, 3),
                ST.sphere: (1,), ST.marker: (1,), ST.mesh: (0, 1, 2, 3, 4)}


@dataclass
class CollisionShape:
    geom: object  # coal geometry
    inflate: float  # sphere-swept radius added to the coal geometry (ssBox, ssCylinder)
    radius: float  # bounding-sphere radius about the frame origin


_SHAPES: dict[tuple, CollisionShape | None] = {}  # (type, size bytes) -> geometry; entries never change
_SHAPES_LOCK = threading.Lock()


def collision_shape(shape: ST, size: np.ndarray) -> CollisionShape | None:
    """The coal geometry of a shape (None for meshes: no distances), built once per type and size."""
    key = (shape, np.asarray(size, dtype=float).tobytes())
    if key not in _SHAPES:
        built = _build_collision_shape(shape, np.asarray(size, dtype=float))
        with _SHAPES_LOCK:
            _SHAPES.setdefault(key, built)
    return _SHAPES[key]


def _build_collision_shape(shape: ST, s: np.ndarray) -> CollisionShape | None:
    import coal

    if shape in (ST.box, ST.ssBox):
        r = float(s[3]) if shape == ST.ssBox and len(s) > 3 else 0.0
        inner = np.maximum(s[:3] - 2 * r, 1e-6)
        return CollisionShape(coal.Box(*inner), r, float(np.linalg.norm(s[:3]) / 2))
    if shape == ST.capsule:
        return CollisionShape(coal.Capsule(float(s[1]), float(s[0])), 0.0, float(s[0] / 2 + s[1]))
    if shape in (ST.cylinder, ST.ssCylinder):
        r = float(s[2]) if shape == ST.ssCylinder and len(s) > 2 else 0.0
        return CollisionShape(coal.Cylinder(max(float(s[1]) - r, 1e-6), max(float(s[0]) - 2 * r, 1e-6)), r,
                      float(np.hypot(s[0] / 2, s[1])))
    if shape == ST.sphere:
        return CollisionShape(coal.Sphere(float(s[0])), 0.0, float(s[0]))
    if shape == ST.marker:  # a point: distances to markers are distances to their origin
        return CollisionShape(coal.Sphere(1e-6), 0.0, 1e-6)
    return None  # meshes: no distances
