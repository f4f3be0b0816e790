"""Randomization of what the cameras see: object and table colours, lighting, camera poses.

``PandaEnv(visual_randomization={...})`` draws new visuals at every reset from a generator of its
own (seeded by ``reset(seed=...)``), so the physics, the task's samples and every state observation
are the same with and without it; only images change. Every entry is a largest deviation, drawn
uniformly in [-value, value]:

- ``colors``: each RGB channel of every object's and of the table's colour (0..1 units);
- ``lighting``: the relative intensity of the lights and the headlight (0.3: 70 % to 130 %), and
  the top light's direction tilted by up to as many radians;
- ``camera_position``: each camera's position along each axis [m];
- ``camera_angle``: each camera's orientation, turned about a random axis [rad].
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import mujoco
import numpy as np

from manip_env.errors import InvalidOptionError


@dataclass(frozen=True)
class VisualRandomization:
    """Largest deviations of the visuals (see the module's docstring); all 0: none."""

    colors: float = 0.0
    lighting: float = 0.0
    camera_position: float = 0.0
    camera_angle: float = 0.0

    def __bool__(self) -> bool:
        return any(v > 0 for v in asdict(self).values())


LIMITS = {"colors": 1.0, "lighting": 0.9, "camera_position": 0.2, "camera_angle": 0.5}


def check_visual_randomization(value) -> VisualRandomization:
    """A ``VisualRandomization`` from None, itself or a dict of its fields, each within ``LIMITS``."""
    if value is None:
        return VisualRandomization()
    if isinstance(value, VisualRandomization):
        value = asdict(value)
    names = tuple(f.name for f in fields(VisualRandomization))
    if not isinstance(value, dict) or not set(value) <= set(names):
        raise InvalidOptionError("visual_randomization", value, f"None or a dict with keys from {names}")
    for key, v in value.items():
        ok = isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool) and np.isfinite(v)
        if not ok or not 0 <= v <= LIMITS[key]:
            raise InvalidOptionError(f"visual_randomization[{key!r}]", v, f"a number from 0 to {LIMITS[key]}")
    return VisualRandomization(**{k: float(v) for k, v in value.items()})


class VisualRandomizer:
    """Applies a ``VisualRandomization`` to a model's visual fields (never to anything the physics
    reads); ``apply(rng)`` draws around the nominal values kept from construction."""

    def __init__(self, model: mujoco.MjModel, spec: VisualRandomization, object_geoms: list[int],
                 table_material: int) -> None:
        self.model, self.spec = model, spec
        self.object_geoms, self.table_material = object_geoms, table_material
        self.nominal = self.values()

    def values(self) -> dict[str, np.ndarray]:
        """The model's randomized fields now (copies)."""
        m = self.model
        return {"geom_rgba": m.geom_rgba[self.object_geoms].copy(), "mat_rgba": m.mat_rgba[self.table_material].copy(),
                "light_diffuse": m.light_diffuse.copy(), "light_dir": m.light_dir.copy(),
                "headlight": np.array([m.vis.headlight.ambient, m.vis.headlight.diffuse]),
                "cam_pos": m.cam_pos.copy(), "cam_quat": m.cam_quat.copy()}

    def set_values(self, v: dict[str, np.ndarray]) -> None:
        m = self.model
        m.geom_rgba[self.object_geoms] = v["geom_rgba"]
        m.mat_rgba[self.table_material] = v["mat_rgba"]
        m.light_diffuse[:], m.light_dir[:] = v["light_diffuse"], v["light_dir"]
        m.vis.headlight.ambient, m.vis.headlight.diffuse = v["headlight"]
        m.cam_pos[:], m.cam_quat[:] = v["cam_pos"], v["cam_quat"]

    def apply(self, rng: np.random.Generator) -> None:
        s, v = self.spec, {k: a.copy() for k, a in self.nominal.items()}
        if s.colors:
            v["geom_rgba"][:, :3] = np.clip(v["geom_rgba"][:, :3] + rng.uniform(-s.colors, s.colors,
                                                                               v["geom_rgba"][:, :3].shape), 0, 1)
            v["mat_rgba"][:3] = np.clip(v["mat_rgba"][:3] + rng.uniform(-s.colors, s.colors, 3), 0, 1)
        if s.lighting:
            v["light_diffuse"] *= rng.uniform(1 - s.lighting, 1 + s.lighting, (len(v["light_diffuse"]), 1))
            v["headlight"] *= rng.uniform(1 - s.lighting, 1 + s.lighting)
            v["light_dir"] = np.array([_turned(d, rng, s.lighting) for d in v["light_dir"]])
        if s.camera_position:
            v["cam_pos"] += rng.uniform(-s.camera_position, s.camera_position, v["cam_pos"].shape)
        if s.camera_angle:
            for i, q in enumerate(v["cam_quat"]):
                turn = np.zeros(4)
                mujoco.mju_axisAngle2Quat(turn, _unit(rng.normal(size=3)), rng.uniform(-s.camera_angle, s.camera_angle))
                mujoco.mju_mulQuat(v["cam_quat"][i], q, turn)  # about an axis of the camera's own frame
        self.set_values(v)


def _unit(x: np.ndarray) -> np.ndarray:
    return x / max(np.linalg.norm(x), 1e-12)


def _turned(direction: np.ndarray, rng: np.random.Generator, angle: float) -> np.ndarray:
    """``direction`` turned about a random axis by up to ``angle`` [rad]."""
    R = np.zeros(9)
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, _unit(rng.normal(size=3)), rng.uniform(-angle, angle))
    mujoco.mju_quat2Mat(R, q)
    return R.reshape(3, 3) @ direction
