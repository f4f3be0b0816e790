"""Perception: the planner's model of the world (a planning Config built once from the env's scene)
synced from an observation, with optional seeded pose noise and bias modelling a camera's errors."""

from __future__ import annotations

import numpy as np

from manip_env import observation as L
from manip_env.policies.planner.config import PlannerPolicyConfig
from planners import Config

FINGER_JOINT = "l_panda_finger_joint1"


class Perception:
    """What the policy knows of the world: the robot's joints and the task's objects and obstacles
    (by their names in the scene and their blocks of the observation, ``env.layout``)."""

    def __init__(self, env, config: PlannerPolicyConfig, rng: np.random.Generator) -> None:
        u = env.unwrapped
        self.config, self.rng = config, rng
        self.layout = u.layout
        self.C0 = Config()  # built once from the env's scene (compiled afresh: the env's own model
        self.C0.add_mjcf(u.scene_xml)  # moves goal and obstacles at each reset)
        self.joint_limits = self.C0.get_joint_limits()

    def reset(self) -> None:
        """Start an episode (nothing to forget for the privileged state)."""

    def observe(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The observation with the objects as perception sees them, before any configured noise:
        the privileged state as it is."""
        return obs

    def sense(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The observation as perception reports it: with the configured pose noise on each object
        (x, y and yaw: objects rest on the table, whose height perception knows) and each obstacle's
        x, y; unchanged without noise."""
        c = self.config
        if not self.layout.objects or (c.pose_noise_position <= 0 and c.pose_noise_rotation <= 0
                                       and not any(c.pose_bias)):
            return obs
        from scipy.spatial.transform import Rotation

        o = obs["observation"].copy()
        for sl in self.layout.objects.values():
            o[sl.xy] += self.rng.normal(0.0, c.pose_noise_position, 2) + c.pose_bias
            R = Rotation.from_rotvec([0.0, 0.0, self.rng.normal(0.0, c.pose_noise_rotation)]) \
                * Rotation.from_quat(o[sl.quat], scalar_first=True)
            o[sl.quat] = R.as_quat(scalar_first=True)
        for sl in self.layout.obstacles.values():
            o[sl.xy] += self.rng.normal(0.0, c.pose_noise_position, 2) + c.pose_bias
        return {**obs, "observation": o}

    def joints(self, o: np.ndarray) -> np.ndarray:
        """The arm joints of an observation vector, within their limits: the simulated joints may pass
        them by a few mrad under load, which the planning model (and the RRT's start check) rejects."""
        return np.clip(o[L.JOINTS], *self.joint_limits)

    def perceive(self, obs: dict[str, np.ndarray]) -> Config:
        """The planning Config synced from an observation (robot joints, finger width, object and
        obstacle poses)."""
        o = obs["observation"]
        C = self.C0.copy()
        C.set_joint_state(self.joints(o))
        C.get_frame(FINGER_JOINT).set_joint_state([o[L.FINGER_WIDTH] / 2])
        for name, sl in self.layout.objects.items():
            C.get_frame(name).set_position(o[sl.pos]).set_quaternion(o[sl.quat])
        for name, sl in self.layout.obstacles.items():
            C.get_frame(name).set_position(o[sl.pos])
        return C


class DepthPerception(Perception):
    """Objects perceived from depth cameras instead of the privileged pose.

    At each ``sense`` the policy's own cameras (``config.depth_cameras``, rendered from the env's
    scene at ``config.depth_image_size`` px) give depth images; their pixels become world points
    through each camera's intrinsics and pose. The robot's own pixels are dropped (a self-filter
    from the robot's known model: the renderer's segmentation says which pixels are the robot's;
    occlusion by the arm stays), and so are the table's (points within 3 mm of its plane). The rest
    is clustered (points closer than 1.5 cm join), and each task object takes the cluster nearest
    to where it was last seen (at first: whose top lies nearest its resting top). The pose is
    fitted to the cluster's top face with the object's sizes from the task spec: a box's centre
    and yaw from the smallest rectangle around its top face, a standing cylinder's centre from its
    top disc, a lying capsule's axis from the principal direction of its points; the height from
    the top face. Where the hand hides part of the face, the fit is the pose consistent with the
    visible part (a box of the known size that holds every visible point, a disc of the known
    radius) nearest to the last estimate. An object between closed fingers moves with the hand: its
    pose relative to the TCP is kept from the moment the fingers closed on it until they open (or
    close on nothing: it slipped). Velocities are differences of successive estimates. Obstacles
    keep their observed pose. An object no camera sees keeps its last estimate (or the
    observation's, before any)."""

    def __init__(self, env, config: PlannerPolicyConfig, rng: np.random.Generator) -> None:
        super().__init__(env, config, rng)
        import mujoco

        from manip_env.sensors import CameraRig

        u = env.unwrapped
        self.env = u
        size = config.depth_image_size
        self.rig = CameraRig(u.model, tuple(config.depth_cameras), size, size, rgb=True, depth=True,
                             segmentation=True)
        m = u.model
        robot_root = m.body("panda_base").id
        self._drop_geom = (m.body_rootid[m.geom_bodyid] == robot_root) | (m.geom_bodyid == m.body("table").id)
        self._table_top = float(u.scene_spec.table_top)
        self._specs = {o.name: o for o in u.scene_spec.objects}
        self._cam_ids = [m.camera(c).id for c in config.depth_cameras]
        self._K = [self.rig.intrinsics(i) for i in range(len(self._cam_ids))]
        self._pixels = np.stack(np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5), -1).reshape(-1, 2)
        self._mujoco = mujoco
        self.reset()

    def reset(self) -> None:
        self.last: dict[str, tuple[np.ndarray, np.ndarray, float]] = {}  # name -> (pos, quat, sim time)
        self.held: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # name -> pose in the TCP frame
        self._seen: tuple[float, np.ndarray] | None = None  # (sim time, estimate): one render per state

    def points(self) -> np.ndarray:
        """World points [N, 3] of everything but the robot and the table, from every camera."""
        rgb, depth = self.rig.render(self.env.data)
        d, out = self.env.data, []
        for i, cam in enumerate(self._cam_ids):
            geom = self.rig.segment_geoms(i).ravel()
            keep = (geom >= 0)
            keep[keep] = ~self._drop_geom[geom[keep]]
            z = depth[i][..., 0].ravel()[keep]
            uv = self._pixels[keep]
            K = self._K[i]
            # camera frame: x right, y up, looking along -z; image rows run downwards
            local = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0] * z, -(uv[:, 1] - K[1, 2]) / K[1, 1] * z, -z], 1)
            out.append(d.cam_xpos[cam] + local @ d.cam_xmat[cam].reshape(3, 3).T)
        pts = np.concatenate(out) if out else np.zeros((0, 3))
        return pts[pts[:, 2] > self._table_top + 0.003]

    def sense(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return super().sense(self.observe(obs))  # the configured noise, if any, on top

    def observe(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        now = float(self.env.data.time)
        if self._seen is not None and self._seen[0] == now:
            return {**obs, "observation": self._seen[1]}
        o = obs["observation"].copy()
        pts = self.points()
        clusters = _clusters(pts, 0.015) if len(pts) else []
        for name, sl in self.layout.objects.items():
            spec = self._specs[name]
            prev = self.last.get(name)
            pred = prev[:2] if prev is not None else None  # the last estimate (extrapolating it drifts)
            pose = self._held_pose(name, spec, o, pred)
            if pose is None:
                pose = self._fit(spec, clusters, name, pred)
            if pose is None:
                pose = pred if pred is not None else (o[sl.pos].copy(), o[sl.quat].copy())
            pos, quat = pose
            vel = np.zeros(3)
            if prev is not None and 0 < now - prev[2] <= 0.2:
                vel = (pos - prev[0]) / (now - prev[2])
            o[sl.pos], o[sl.quat] = pos, quat
            o[sl.velocities] = np.concatenate([vel, np.zeros(3)])
            self.last[name] = (pos, quat, now)
        self._seen = (now, o)
        return {**obs, "observation": o}

    def _held_pose(self, name: str, spec, o: np.ndarray, pred) -> tuple[np.ndarray, np.ndarray] | None:
        """The pose of an object held between closed fingers: its pose in the TCP frame when they
        closed on it, carried along with the TCP; None when it is not held."""
        from scipy.spatial.transform import Rotation

        width = o[L.FINGER_WIDTH]
        tcp, R = o[L.TCP], Rotation.from_quat(o[L.TCP_QUAT], scalar_first=True)
        grip = min(spec.extents()[:2])  # the object's narrower side across the fingers
        closed_on_it = self.config.min_grasp_width < width < grip + 0.008
        if not closed_on_it:
            self.held.pop(name, None)
            return None
        if name not in self.held:
            if pred is None or np.linalg.norm(pred[0] - tcp) > 0.03:
                return None  # the fingers closed on something else
            self.held[name] = (R.inv().apply(pred[0] - tcp),
                               (R.inv() * Rotation.from_quat(pred[1], scalar_first=True)).as_quat(scalar_first=True))
        rel_pos, rel_quat = self.held[name]
        quat = (R * Rotation.from_quat(rel_quat, scalar_first=True)).as_quat(scalar_first=True)
        return tcp + R.apply(rel_pos), quat

    def _fit(self, spec, clusters: list[np.ndarray], name: str, pred=None) -> tuple[np.ndarray, np.ndarray] | None:
        from manip_env.tasks.base import Task, quat_mul, yaw_quat

        if not clusters:
            return None
        rest_top = Task.rest_height(spec) + spec.half_height() if spec.shape != "capsule" else \
            Task.rest_height(spec) + spec.size[1]
        if name in self.last:
            ref = self.last[name][0]
            cost = [np.linalg.norm(np.median(c, 0) - ref) for c in clusters]
        else:
            cost = [abs(np.percentile(c[:, 2], 95) - rest_top) for c in clusters]
        c = clusters[int(np.argmin(cost))]
        top = np.percentile(c[:, 2], 95)
        face = c[c[:, 2] > top - 0.006, :2]
        if len(face) < 5 and pred is None:
            return None
        base = np.asarray(spec.quat)
        if spec.shape == "box":  # every point of an upright box lies over its footprint: all constrain it
            centre, yaw = _min_rectangle(face, spec.size[0], spec.size[1]) if len(face) >= 5 else (None, 0.0)
            if pred is not None:  # part of it hidden: the box that holds its points nearest the prediction
                centre, yaw = _box_consistent(c[:, :2], spec.size[0], spec.size[1], centre, yaw, pred[0][:2],
                                              _yaw(pred[1], base))
            z = top - spec.size[2] / 2 if len(face) >= 5 else pred[0][2]  # (the top hidden: as before)
        elif spec.shape == "cylinder":  # the top disc, its rim's band left out (side points lie there)
            disc = c[c[:, 2] > top - 0.002, :2]
            centre, yaw = disc.mean(0) if len(disc) else pred[0][:2], 0.0
            z = top - spec.size[0] / 2 if len(face) >= 5 else pred[0][2]
            if pred is not None and (len(face) < 5 or np.linalg.norm(c[:, :2] - centre, axis=1).max()
                                     > spec.size[1] + 0.002):  # part of it hidden
                centre = _disc_consistent(c[:, :2], spec.size[1], pred[0][:2])
        else:  # capsule lying: its axis is the points' principal direction, its ridge the top band
            xy = c[:, :2]
            mean = xy.mean(0)
            _, v = np.linalg.eigh(np.cov((xy - mean).T))
            axis, across = v[:, -1], np.array([-v[1, -1], v[0, -1]])
            along = (xy - mean) @ axis
            ridge = (c[c[:, 2] > top - 0.002, :2] - mean) @ across
            centre = mean + axis * 0.5 * (along.max() + along.min()) + across * ridge.mean()
            yaw, z = float(np.arctan2(axis[1], axis[0])), top - spec.size[1]
            yaw = (yaw + np.pi / 2) % np.pi - np.pi / 2  # the capsule is symmetric end to end
            if pred is not None:  # its footprint: a length x diameter rectangle holding its points
                width, _, length = spec.extents()
                centre, yaw = _box_consistent(xy, length, width, centre, yaw, pred[0][:2], _yaw(pred[1], base))
        return np.array([centre[0], centre[1], z]), quat_mul(yaw_quat(yaw), base)


def _yaw(quat: np.ndarray, base: np.ndarray) -> float:
    """The turn about the vertical of ``quat`` relative to the object's resting orientation ``base``."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_quat(quat, scalar_first=True) * Rotation.from_quat(base, scalar_first=True).inv()
    x = R.apply([1.0, 0.0, 0.0])
    return float(np.arctan2(x[1], x[0]))


def _box_consistent(xy: np.ndarray, sx: float, sy: float, centre: np.ndarray | None, yaw: float,
                    pred_centre: np.ndarray, pred_yaw: float) -> tuple[np.ndarray, float]:
    """The pose of an ``sx`` x ``sy`` rectangle that holds all points ``xy`` nearest to a predicted
    one. Points that span the whole rectangle (to 4 mm) at the yaw of the top face's fit
    (``centre``, ``yaw``; None: too little of the face seen) fix it; else the yaw is the predicted
    one turned as little as the points demand (a partial outline's edges mislead a fit), and the
    centre the prediction clipped into the interval that the points leave along each axis."""
    if centre is not None:
        fitted, slack, _ = _rectangle_centre(xy, sx, sy, yaw, pred_centre)
        if slack <= 0.004:
            return fitted, yaw
    best = None
    for turn in sorted(np.linspace(-0.35, 0.35, 29), key=abs):
        c, _, overflow = _rectangle_centre(xy, sx, sy, pred_yaw + turn, pred_centre)
        if best is None or overflow < best[2] - 1e-4:
            best = (c, pred_yaw + turn, overflow)
        if overflow <= 0.001:
            break
    return best[0], float(best[1])


def _rectangle_centre(xy: np.ndarray, sx: float, sy: float, yaw: float,
                      pred_centre: np.ndarray) -> tuple[np.ndarray, float, float]:
    """(centre, slack, overflow) of the rectangle turned by ``yaw``: per axis, the centre
    coordinates that keep every point inside form an interval, into which the prediction is
    clipped; slack: the widest interval [m] (at most 0: the points fix the centre); overflow: how
    far the points spill over the rectangle, summed over both axes [m]."""
    coords, slack, overflow = [], -np.inf, 0.0
    axes = (np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)]))
    for axis, side in zip(axes, (sx, sy)):
        p = xy @ axis
        lo, hi = p.max() - side / 2, p.min() + side / 2
        slack, overflow = max(slack, hi - lo), overflow + max(lo - hi, 0.0)
        coords.append(float(np.clip(pred_centre @ axis, lo, hi)) if hi > lo else 0.5 * (lo + hi))
    return coords[0] * axes[0] + coords[1] * axes[1], float(slack), overflow


def _disc_consistent(points: np.ndarray, radius: float, pred_centre: np.ndarray) -> np.ndarray:
    """A centre within ``radius`` of every point (a disc of that radius holding them), nearest to a
    predicted centre (alternating projections)."""
    c = np.asarray(pred_centre, float).copy()
    for _ in range(20):
        d = points - c
        far = np.linalg.norm(d, axis=1)
        i = int(np.argmax(far))
        if far[i] <= radius + 1e-4:
            break
        c += d[i] * (far[i] - radius) / far[i]
    return c


def _clusters(pts: np.ndarray, radius: float) -> list[np.ndarray]:
    """Connected groups of points (neighbours closer than ``radius`` [m] join), largest first."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pairs = cKDTree(pts).query_pairs(radius, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(pts), len(pts)))
    n, labels = connected_components(graph, directed=False)
    groups = [pts[labels == k] for k in range(n)]
    return sorted([g for g in groups if len(g) >= 10], key=len, reverse=True)


def _min_rectangle(xy: np.ndarray, sx: float, sy: float) -> tuple[np.ndarray, float]:
    """The centre [m] and yaw [rad] of the smallest rectangle around points (rotating calipers on
    their convex hull); the yaw chosen so that the side along it best matches ``sx`` (of sx, sy)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = xy[ConvexHull(xy).vertices]
    except QhullError:
        return xy.mean(0), 0.0
    edges = np.diff(np.vstack([hull, hull[:1]]), axis=0)
    angles = np.unique(np.arctan2(edges[:, 1], edges[:, 0]) % (np.pi / 2))
    best = None
    for a in angles:
        R = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])  # into the rectangle's frame
        p = hull @ R.T
        lo, hi = p.min(0), p.max(0)
        area = np.prod(hi - lo)
        if best is None or area < best[0]:
            best = (area, a, R.T @ ((lo + hi) / 2), hi - lo)
    _, a, centre, sides = best
    if abs(sx - sy) < 0.002:  # square: a quarter turn is the same box
        return centre, float((a + np.pi / 4) % (np.pi / 2) - np.pi / 4)
    if abs(sides[0] - sy) + abs(sides[1] - sx) < abs(sides[0] - sx) + abs(sides[1] - sy):
        a += np.pi / 2  # the side along a is the box's y side
    return centre, float((a + np.pi / 2) % np.pi - np.pi / 2)
