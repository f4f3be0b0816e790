"""PandaEnv: the Franka Panda on a table, one Gymnasium env for every task."""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from manip_env import observation as L
from manip_env import robot
from manip_env.control import CONTROL_MODES, make_controller
from manip_env.errors import InvalidOptionError, check_choice, check_number
from manip_env.randomization import VisualRandomizer, check_visual_randomization
from manip_env.scene import SceneSpec, build_scene, goal_site_name
from manip_env.sensors import CAMERAS, OBS_MODES, QUALITIES, CameraRig, check_cameras, check_image_size, image_keys
from manip_env.tasks import TASKS

RENDER_MODES = ("human", "rgb_array", "depth_array")
_PHYSICS_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                     mujoco.mjtWarning.mjWARN_BADQACC)
_WARNING_IDS = np.array([int(w) for w in _PHYSICS_WARNINGS])
SHAPE_IDS = {"box": 0, "cylinder": 1, "capsule": 2}
OBS_POS_BOUND = 10.0  # [m]: observations are clipped into the observation space's bounds
OBS_VEL_BOUND = 100.0  # [m/s], [rad/s]


def _static_observation(obj) -> np.ndarray:
    """An object's constant entries: its extents along its own axes [m] and its shape one-hot."""
    return np.concatenate([obj.extents(), np.eye(3)[SHAPE_IDS[obj.shape]]])


class _RenderModes(list):
    """The render modes, as metadata lists them. ``gym.make`` calls ``str`` methods on a
    render_mode it does not find here; a non-string (``render_mode=1``) is let through to the env,
    whose check names it and the valid modes, instead of crashing inside Gymnasium."""

    def __contains__(self, mode) -> bool:
        return not isinstance(mode, str) or super().__contains__(mode)


class PandaEnv(gym.Env):
    """Franka Panda manipulation on a table (MuJoCo), goal-conditioned as Gymnasium-Robotics.

    Observation: ``Dict(observation, achieved_goal, desired_goal)``; goals are 3-D positions [m]
    (the TCP for reach, the object's centre otherwise; a task of several goal points concatenates them). ``observation`` (float32, computed in float64) holds:

    | slice   | content                                                        | unit  |
    |---------|----------------------------------------------------------------|-------|
    | 0:7     | arm joint positions panda_joint1..7                            | rad   |
    | 7:14    | arm joint velocities                                           | rad/s |
    | 14      | finger width (both fingers)                                    | m     |
    | 15:18   | TCP (``l_gripper``) position, world frame                      | m     |
    | 18:22   | TCP orientation quaternion (w, x, y, z), world frame           |       |
    | 22:25   | object position (tasks with an object)                         | m     |
    | 25:29   | object quaternion (w, x, y, z)                                 |       |
    | 29:32   | object linear velocity, world frame                            | m/s   |
    | 32:35   | object angular velocity, object frame                          | rad/s |
    | 35:38   | object extents along its own x, y, z axes (full lengths)       | m     |
    | 38:41   | object shape one-hot (box, cylinder, capsule)                  |       |
    | 41:44   | obstacle position (PandaPickAndPlaceObstacle only)             | m     |
    | 44:47   | obstacle extents (full lengths, axis-aligned)                  | m     |

    A task with several objects has one 19-entry block (22:41 above) per object, in the task's
    order, then one 6-entry block per obstacle: ``env.unwrapped.layout`` names each block's slices
    (``layout.objects["box"].pos``; ``manip_env.observation``).

    Reach observes by default only what panda-gym's Reach does (``observation="tcp"``): the TCP
    position (0:3, [m]) and linear velocity (3:6, [m/s], world frame); ``observation="full"`` gives
    it the first 22 entries above (what PlannerPolicy needs). Entries are clipped into the space's finite bounds (positions
    +-10 m, velocities +-100, quaternions +-1), which only a physics blow-up can reach. Actions depend on ``control_mode`` (see ``manip_env.control``):
    an action outside the space is clipped to it; NaN or inf raises ``ValueError``.

    Args:
        task: 'reach', 'pick', 'pick_and_place', 'push' or 'pick_and_place_obstacle'.
        control_mode: 'joint_pos', 'joint_delta', 'ee_delta' or 'ee_delta_yaw' (ee_delta with the hand's yaw).
        reward_type: 'sparse' (-1 / 0) or 'dense' (minus goal distance).
        object_shape: 'box', 'cylinder' or 'capsule'.
        success_threshold: goal distance counting as success [m].
        terminate_on_success: end the episode (terminated) at success.
        render_mode: None, 'rgb_array', 'depth_array' or 'human'.
        width: ``render()``'s image width [px].
        height: its height [px].
        camera: ``render()``'s camera: 'front', 'side', 'top' or 'wrist'.
        control_freq: control rate [Hz]; physics_dt: physics time step [s].
        max_joint_delta: joint_delta's largest target offset from the joints per step [rad];
        max_ee_delta: ee_delta's largest TCP move per step [m] (actions are normalized to these);
            max_yaw_delta: ee_delta_yaw's largest turn of the hand about the vertical per step [rad].
        start_pose: the arm at reset: 'ready' (TCP 0.2 m above the table, fingers down, the
            orientation ee_delta holds) or 'home' (rai's home posture of the planning scene).
        block_gripper: leave the gripper entry out of the action, fingers closed; None: blocked
            for reach only (as panda-gym's Reach).
        observation: 'full' (the table above) or 'tcp' (TCP position and velocity; reach only);
            None: 'tcp' for reach, 'full' otherwise.
        obs_mode: 'state' (the Dict above), or camera observations: 'rgb', 'depth', 'rgbd'. Then the
            Dict holds ``proprio`` (float32: the robot's 22 entries above: joints, joint
            velocities, finger width, TCP position and orientation), ``desired_goal``,
            ``achieved_goal`` (HER relabels with it: it is the object's position, which a camera
            policy must not read) and per camera ``{camera}_rgb`` (uint8 [H, W, 3]) and/or
            ``{camera}_depth`` (float32 [H, W, 1], metres along the camera's axis). The
            privileged state stays available to experts: ``env.unwrapped.state_observation()``.
        cameras: the cameras of the image modes, any of 'front', 'side', 'top', 'wrist'.
        image_size: their size [px]: an int (square) or (height, width).
        render_quality: 'high' (shadows, 4x multisampling: videos) or 'fast' (the observations'
            settings) for ``render()``.
        visual_randomization: None, or largest deviations drawn at every reset of what the cameras
            see, a dict of any of ``colors`` (objects' and table's RGB), ``lighting`` (relative
            intensity; the top light's tilt [rad]), ``camera_position`` [m] and ``camera_angle``
            [rad] (``manip_env.randomization``); physics and state observations stay as without.
        robot_look: 'primitive' (the collision capsules and boxes, as drawn so far) or 'mesh'
            (Franka visual meshes from the ``gymnasium-robotics`` package; collisions, masses and
            every rollout stay bit for bit those of 'primitive').
        **task_options: fields of the task's config (randomization ranges, e.g. ``object_low``).
    """

    metadata = {"render_modes": _RenderModes(RENDER_MODES), "render_fps": 25}

    def __init__(self, task: str = "pick_and_place", *, control_mode: str = "ee_delta",
                 reward_type: str = "sparse", object_shape: str = "box", success_threshold: float = 0.05,
                 terminate_on_success: bool = False, render_mode: str | None = None, width: int = 480,
                 height: int = 360, camera: str = "front", control_freq: float = 25.0,
                 physics_dt: float = 0.002, max_joint_delta: float = 0.1, max_ee_delta: float = 0.05,
                 max_yaw_delta: float = 0.15, start_pose: str = "ready", block_gripper: bool | None = None, observation: str | None = None,
                 obs_mode: str = "state", cameras: tuple[str, ...] = ("front", "wrist"), image_size: int = 84,
                 render_quality: str = "high", visual_randomization: dict | None = None, robot_look: str = "primitive",
                 **task_options: Any) -> None:
        check_choice("task", task, tuple(TASKS))
        check_choice("control_mode", control_mode, CONTROL_MODES)
        check_choice("render_mode", render_mode, (None,) + RENDER_MODES)
        check_choice("camera", camera, CAMERAS)
        check_choice("start_pose", start_pose, robot.START_POSES)
        check_choice("obs_mode", obs_mode, OBS_MODES)
        check_choice("render_quality", render_quality, tuple(QUALITIES))
        cameras = check_cameras(cameras)
        visuals = check_visual_randomization(visual_randomization)
        image_hw = check_image_size(image_size)
        control_freq = check_number("control_freq", control_freq, 1e-3, 1e4, "a rate [Hz]")
        # at 0.006 s and above the fingers pass through each other (to -2 mm) under bang-bang actions
        physics_dt = check_number("physics_dt", physics_dt, 1e-4, 0.005, "a physics time step [s]")
        max_joint_delta = check_number("max_joint_delta", max_joint_delta, 1e-6, np.pi, "radians per step")
        # max_ee_delta: the IK's target a step ahead, up to farther than the arm can go in one
        max_ee_delta = check_number("max_ee_delta", max_ee_delta, 1e-6, 0.5, "metres per step")
        max_yaw_delta = check_number("max_yaw_delta", max_yaw_delta, 1e-6, np.pi, "radians per step")
        if not 1.0 / (1000 * physics_dt) <= control_freq <= 1.0 / physics_dt:
            raise InvalidOptionError("control_freq", control_freq, f"between {1 / (1000 * physics_dt):g} and "
                                     f"{1 / physics_dt:g} Hz (1 to 1000 physics steps of {physics_dt} s per action)")
        if render_mode == "human" and not os.environ.get("DISPLAY") and sys.platform.startswith("linux"):
            raise InvalidOptionError("render_mode", render_mode, "'rgb_array' or 'depth_array' without a display "
                                     "(DISPLAY is not set; 'human' opens a window)")
        width = check_number("width", width, 1, 8192, "a pixel count", integer=True)
        height = check_number("height", height, 1, 8192, "a pixel count", integer=True)
        self._init_kwargs = dict(task=task, control_mode=control_mode, reward_type=reward_type,
                                 object_shape=object_shape, success_threshold=success_threshold,
                                 terminate_on_success=terminate_on_success, render_mode=render_mode,
                                 width=width, height=height, camera=camera, control_freq=control_freq,
                                 physics_dt=physics_dt, max_joint_delta=max_joint_delta,
                                 max_ee_delta=max_ee_delta, max_yaw_delta=max_yaw_delta, start_pose=start_pose,
                                 block_gripper=block_gripper, observation=observation, obs_mode=obs_mode,
                                 cameras=cameras, image_size=image_size, render_quality=render_quality,
                                 visual_randomization=visual_randomization, robot_look=robot_look, **task_options)
        task_cls, config_cls = TASKS[task]
        fields = {f.name for f in dataclasses.fields(config_cls)}
        for key in task_options:
            check_choice(f"option of task {task!r}", key, tuple(sorted(fields - {"reward_type", "object_shape",
                                                                                  "success_threshold"})))
        if isinstance(task_options.get("object_size"), (list, np.ndarray)):
            task_options["object_size"] = tuple(task_options["object_size"])  # hashable, as the config's
        config = config_cls(reward_type=reward_type, object_shape=object_shape,
                            success_threshold=success_threshold, **task_options)
        self.task = task_cls(config)
        self.control_mode = control_mode
        self.terminate_on_success = terminate_on_success
        self.render_mode = render_mode
        self.width, self.height, self.camera = int(width), int(height), camera
        self.render_quality = render_quality
        self.obs_mode, self.cameras, self.image_size = obs_mode, cameras, image_hw

        self.scene_spec: SceneSpec = dataclasses.replace(self.task.scene_spec(), timestep=physics_dt,
                                                         goal_markers=self.task.goal_size // 3, robot_look=robot_look)
        # scene_xml (what the planner and the tutorial read) is the primitive look's: the same physics
        self.scene_xml = build_scene(dataclasses.replace(self.scene_spec, robot_look="primitive")).to_xml_string(
            precision=8)
        if robot_look == "primitive":
            self.model = mujoco.MjModel.from_xml_string(self.scene_xml)
        else:
            scene = build_scene(self.scene_spec)
            self.model = mujoco.MjModel.from_xml_string(scene.to_xml_string(precision=8), scene.get_assets())
        self.data = mujoco.MjData(self.model)
        self._warning_counts = self.data.warning.number  # views of MjData's arrays, read every step
        self._qpos, self._qvel = self.data.qpos, self.data.qvel
        self._site_xpos, self._site_xmat = self.data.site_xpos, self.data.site_xmat
        self.n_substeps = max(1, int(round(1.0 / (control_freq * physics_dt))))
        self.dt = self.n_substeps * physics_dt  # control period [s], as MujocoEnv.dt
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.dt))}
        robot_model = mujoco.MjModel.from_xml_string(build_scene(SceneSpec(cameras=False)).to_xml_string())
        if block_gripper is None:
            block_gripper = not self.task.has_object  # Reach does not need the gripper
        if not isinstance(block_gripper, (bool, np.bool_)):
            raise InvalidOptionError("block_gripper", block_gripper, "True, False or None (blocked for reach only)")
        self.block_gripper = bool(block_gripper)
        self.controller = make_controller(control_mode, self.model, robot_model, max_joint_delta=max_joint_delta,
                                          max_ee_delta=max_ee_delta, max_yaw_delta=max_yaw_delta,
                                          block_gripper=self.block_gripper)
        self.action_space = self.controller.action_space
        self._act_low = self.action_space.low.astype(np.float64)
        self._act_high = self.action_space.high.astype(np.float64)

        m = self.model
        self._start_key = m.key(start_pose).id
        self._tcp = m.site(robot.TCP_SITE).id
        self._goal_sites = [m.site(goal_site_name(i)).id for i in range(self.task.goal_size // 3)]
        self._has_object = self.task.has_object
        self.layout = self.task.layout()  # the task's named blocks of the observation vector
        # each free object: (qpos address, dof address, its slices, extents and shape one-hot)
        self._object_blocks = [(m.joint(f"{o.name}_joint").qposadr[0], m.joint(f"{o.name}_joint").dofadr[0],
                                self.layout.objects[o.name], _static_observation(o)) for o in self.scene_spec.objects]
        self._object_pos = {o.name: self._qpos[a:a + 3] for o, (a, *_) in zip(self.scene_spec.objects,
                                                                               self._object_blocks)}
        self._obj_qadr, self._obj_vadr = self._object_blocks[0][:2] if self._object_blocks else (0, 0)  # the first object's
        self._obstacle_blocks = [(m.body(o.name).id, self.layout.obstacles[o.name], np.asarray(o.size, float))
                                 for o in self.scene_spec.obstacles]
        if observation is None:
            observation = "full" if self._has_object else "tcp"
        check_choice("observation", observation, ("full", "tcp") if not self._has_object else ("full",))
        self.observation_mode = observation
        self._tcp_vel = np.zeros(6)
        n_obs = 6 if observation == "tcp" else self.layout.size
        self._obs = np.zeros(n_obs)
        self._tcp_quat = np.zeros(4)
        self._obs_high = self._observation_bounds(n_obs)
        self._obs_low = -self._obs_high
        box = spaces.Box(-OBS_POS_BOUND, OBS_POS_BOUND, shape=(self.task.goal_size,), dtype=np.float32)
        self._state_space = spaces.Dict({  # float32, as panda-gym's and SB3's buffers (computed in float64)
            "observation": spaces.Box(-self._obs_high.astype(np.float32), self._obs_high.astype(np.float32),
                                      dtype=np.float32),
            "achieved_goal": box, "desired_goal": box})
        self.observation_space = self._state_space if obs_mode == "state" else self._image_space(box)
        self._rig: CameraRig | None = None  # made on the first image observation (after any fork)
        self.goal = np.zeros(self.task.goal_size)
        self._renderer: CameraRig | None = None
        self._viewer: Any = None
        self._state_size = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_INTEGRATION)
        self._last_good_state = np.zeros(self._state_size)
        self.visuals = VisualRandomizer(m, visuals, [m.geom(o.name).id for o in self.scene_spec.objects],
                                        m.material("table_mat").id) if visuals else None
        self._visual_rng: np.random.Generator | None = None  # its own stream: the task's samples stay as they are

    # --- observations ------------------------------------------------------------------
    def _observation_bounds(self, n_obs: int) -> np.ndarray:
        high = np.full(n_obs, OBS_POS_BOUND)
        if self.observation_mode == "tcp":  # position, velocity
            high[L.TCP_ONLY_VELOCITY] = OBS_VEL_BOUND
            return high
        high[L.JOINTS] = np.pi + 1.0  # joint positions [rad] (limits are within +-3.1)
        high[L.JOINT_VELOCITIES] = OBS_VEL_BOUND
        high[L.TCP_QUAT] = 1.0
        for sl in self.layout.objects.values():
            high[sl.quat] = 1.0
            high[sl.velocities] = OBS_VEL_BOUND
        return high

    def _image_space(self, goal_box: spaces.Box) -> spaces.Dict:
        h, w = self.image_size
        far = float(self.model.vis.map.zfar * self.model.stat.extent)
        entries = {"proprio": spaces.Box(-self._obs_high[:L.ROBOT_SIZE].astype(np.float32),
                                         self._obs_high[:L.ROBOT_SIZE].astype(np.float32), dtype=np.float32),
                   "achieved_goal": goal_box, "desired_goal": goal_box}
        for key in image_keys(self.obs_mode, self.cameras):
            entries[key] = spaces.Box(0, 255, (h, w, 3), np.uint8) if key.endswith("_rgb") else \
                spaces.Box(0.0, far, (h, w, 1), np.float32)
        return spaces.Dict(entries)

    def state_observation(self) -> dict[str, np.ndarray]:
        """The privileged state observation (``obs_mode='state'``'s Dict: the objects' poses
        included), whatever ``obs_mode`` is: what an expert such as PlannerPolicy reads."""
        return self._get_state_obs()

    def _get_obs(self) -> dict[str, np.ndarray]:
        state = self._get_state_obs()
        if self.obs_mode == "state":
            return state
        if self._rig is None:
            self._rig = CameraRig(self.model, self.cameras, *self.image_size, rgb=self.obs_mode != "depth",
                                  depth=self.obs_mode != "rgb", quality="fast")
        rgb, depth = self._rig.render(self.data)
        obs = {"proprio": state["observation"][:L.ROBOT_SIZE].astype(np.float32),
               "achieved_goal": state["achieved_goal"], "desired_goal": state["desired_goal"]}
        for i, cam in enumerate(self.cameras):
            if self.obs_mode != "depth":
                obs[f"{cam}_rgb"] = rgb[i].copy()
            if self.obs_mode != "rgb":
                obs[f"{cam}_depth"] = depth[i].copy()
        return obs

    def _get_state_obs(self) -> dict[str, np.ndarray]:
        d, o, high, low = self.data, self._obs, self._obs_high, self._obs_low
        qpos, qvel = self._qpos, self._qvel  # views: MjData's attributes build a new array per access
        tcp_pos = self._site_xpos[self._tcp]
        if self.observation_mode == "tcp":
            mujoco.mj_objectVelocity(self.model, d, mujoco.mjtObj.mjOBJ_SITE, self._tcp, self._tcp_vel, 0)
            o[L.TCP_ONLY] = tcp_pos
            o[L.TCP_ONLY_VELOCITY] = self._tcp_vel[3:6]
            np.minimum(np.maximum(o, low, out=o), high, out=o)  # np.clip, without its Python overhead
            achieved = np.minimum(np.maximum(tcp_pos, -OBS_POS_BOUND), OBS_POS_BOUND)
            return self._state_dict(o, achieved)
        o[L.JOINTS] = qpos[0:7]
        o[L.JOINT_VELOCITIES] = qvel[0:7]
        o[L.FINGER_WIDTH] = qpos[7] + qpos[8]
        o[L.TCP] = tcp_pos
        mujoco.mju_mat2Quat(self._tcp_quat, self._site_xmat[self._tcp])
        o[L.TCP_QUAT] = self._tcp_quat
        for a, v, sl, static in self._object_blocks:
            o[sl.pose] = qpos[a:a + 7]
            o[sl.velocities] = qvel[v:v + 6]
            o[sl.static] = static
        for body, sl, extents in self._obstacle_blocks:
            o[sl.pos] = self.model.body_pos[body]
            o[sl.extents] = extents
        np.minimum(np.maximum(o, low, out=o), high, out=o)
        achieved = self.task.achieved_goal(tcp_pos, self._object_pos)
        achieved = np.minimum(np.maximum(achieved, -OBS_POS_BOUND), OBS_POS_BOUND)
        return self._state_dict(o, achieved)

    def _state_dict(self, o: np.ndarray, achieved: np.ndarray) -> dict[str, np.ndarray]:
        return {"observation": o.astype(np.float32), "achieved_goal": achieved.astype(np.float32),
                "desired_goal": self.goal.astype(np.float32)}

    # --- Gymnasium API -----------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        m, d = self.model, self.data
        sample = self.task.sample(self.np_random)
        mujoco.mj_resetDataKeyframe(m, d, self._start_key)
        if self.block_gripper:  # the fingers start closed and stay so
            d.qpos[7:9] = 0.0
            d.ctrl[7] = 0.0
        for (a, *_), spec in zip(self._object_blocks, self.scene_spec.objects):
            d.qpos[a:a + 3], d.qpos[a + 3:a + 7] = sample.objects[spec.name]
        for (body, *_), spec in zip(self._obstacle_blocks, self.scene_spec.obstacles):
            m.body_pos[body] = sample.obstacles[spec.name]
        self._set_goal(sample.goal)
        if self.visuals is not None:
            if seed is not None or self._visual_rng is None:
                self._visual_rng = np.random.default_rng(None if seed is None else [seed, 1])
            self.visuals.apply(self._visual_rng)
        self.controller.reset()
        mujoco.mj_forward(m, d)
        mujoco.mj_getState(m, d, self._last_good_state, mujoco.mjtState.mjSTATE_INTEGRATION)
        obs = self._get_obs()
        if self.render_mode == "human":
            self.render()
        return obs, self._info(obs, None)

    def _set_goal(self, goal: np.ndarray) -> None:
        self.goal = np.array(goal, dtype=np.float64)
        for i, site in enumerate(self._goal_sites):
            self.model.site_pos[site] = self.goal[3 * i:3 * i + 3]

    def _check_action(self, action: Any) -> np.ndarray:
        try:
            a = np.asarray(action, dtype=np.float64)
        except (OverflowError, TypeError, ValueError) as exc:
            raise ValueError(f"action {action!r:.80} is not an array of {self.action_space.shape} numbers: {exc}") from None
        if a.shape != self.action_space.shape:
            if a.shape != (1,) + self.action_space.shape:  # one batched action is accepted, nothing else
                raise ValueError(f"action has shape {np.shape(action)}; {self.control_mode} expects "
                                 f"{self.action_space.shape}")
            a = a.reshape(-1)
        if not np.isfinite(a).all():
            bad = np.flatnonzero(~np.isfinite(a))[0]
            raise ValueError(f"action entry {bad} is {a[bad]}; actions must be finite")
        return np.minimum(np.maximum(a, self._act_low), self._act_high)

    def _physics_error(self) -> str | None:
        d = self.data
        if not self._warning_counts[_WARNING_IDS].any() and math.isfinite(self._qvel.sum() + self._qpos.sum()):
            return None  # the common case, checked cheaply
        for w in _PHYSICS_WARNINGS:
            if d.warning[w].number > 0:
                return f"MuJoCo warning {mujoco.mjtWarning(w).name} at t = {d.time:.3f} s"
        return "non-finite physics state"

    def step(self, action: Any):
        self._apply_action(action)
        mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)
        return self._finish_step()

    def _apply_action(self, action: Any) -> None:
        """The first part of a step: the action's actuator targets (``PandaVectorEnv`` runs the
        physics of many envs between this and ``_finish_step``)."""
        self.data.ctrl[:] = self.controller.ctrl(self._check_action(action), self.data.qpos[0:7])

    def _finish_step(self):
        """The rest of a step after the physics: a blow-up check, the observation, reward and info."""
        m, d = self.model, self.data
        error = self._physics_error()
        if error is not None:  # restore the last sane state and end the episode
            for w in _PHYSICS_WARNINGS:
                d.warning[w].number = 0
            mujoco.mj_setState(m, d, self._last_good_state, mujoco.mjtState.mjSTATE_INTEGRATION)
            mujoco.mj_forward(m, d)
        else:
            mujoco.mj_getState(m, d, self._last_good_state, mujoco.mjtState.mjSTATE_INTEGRATION)
        obs = self._get_obs()
        info = self._info(obs, error)
        reward = sum(v for k, v in info.items() if k in self.task.reward_term_names)
        terminated = self.terminate_on_success and info["is_success"]
        truncated = error is not None
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    def _info(self, obs: dict[str, np.ndarray], error: str | None) -> dict[str, Any]:
        distance = self.task.step_distance(obs["achieved_goal"], obs["desired_goal"])
        info: dict[str, Any] = {"is_success": distance < self.task.config.success_threshold,
                                "goal_distance": distance, **self.task.reward_terms(distance)}
        if error is not None:
            info["physics_error"] = error
        return info

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """Reward from goals alone (vectorized over leading axes), as HER needs it."""
        self._check_goals(achieved_goal, desired_goal)
        return self.task.compute_reward(achieved_goal, desired_goal)

    def _check_goals(self, achieved_goal, desired_goal) -> None:
        """Both goals end in the task's goal size and their leading axes broadcast."""
        a, d = np.shape(achieved_goal), np.shape(desired_goal)
        n = self.task.goal_size
        try:
            np.broadcast_shapes(a, d)
            ok = a[-1:] == (n,) and d[-1:] == (n,)
        except ValueError:  # leading axes that do not broadcast
            ok = False
        if not ok:
            raise ValueError(f"goals of shapes {a} and {d}: {self.task.name}'s goals have {n} entries "
                             f"along the last axis (leading axes broadcast)")

    def compute_terminated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        self._check_goals(achieved_goal, desired_goal)
        success = self.task.is_success(achieved_goal, desired_goal)
        return np.logical_and(success, self.terminate_on_success)

    def compute_truncated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        return np.zeros(np.shape(achieved_goal)[:-1], dtype=bool)

    # --- rendering ---------------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode to gym.make")
            return None
        if self.render_mode == "human":
            if self._viewer is None:
                from mujoco import viewer

                self._viewer = viewer.launch_passive(self.model, self.data)
            self._viewer.sync()
            return None
        if self._renderer is None:
            depth = self.render_mode == "depth_array"
            self._renderer = CameraRig(self.model, (self.camera,), self.height, self.width, rgb=not depth,
                                       depth=depth, quality=self.render_quality)
        rgb, depth = self._renderer.render(self.data)
        return rgb[0].copy() if self.render_mode == "rgb_array" else depth[0][..., 0].copy()

    def close(self) -> None:
        for rig in (self._renderer, self._rig):
            if rig is not None:
                rig.close()
        self._renderer = self._rig = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None

    # --- pickling: rebuild from the constructor's arguments, then restore the state ---
    def __getstate__(self) -> dict[str, Any]:
        state = np.zeros(self._state_size)
        mujoco.mj_getState(self.model, self.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        rng = self._np_random.bit_generator.state if self._np_random is not None else None
        obstacles = [self.model.body_pos[body].copy() for body, *_ in self._obstacle_blocks]
        visuals = None if self.visuals is None else (
            self.visuals.values(), self._visual_rng.bit_generator.state if self._visual_rng is not None else None)
        return {"kwargs": self._init_kwargs, "physics": state, "goal": self.goal, "rng": rng,
                "obstacles": obstacles, "last_good": self._last_good_state.copy(), "visuals": visuals}

    def __setstate__(self, s: dict[str, Any]) -> None:
        self.__init__(**s["kwargs"])
        if s["rng"] is not None:
            self._np_random = np.random.Generator(np.random.PCG64())
            self._np_random.bit_generator.state = s["rng"]
        for (body, *_), pos in zip(self._obstacle_blocks, s["obstacles"]):
            self.model.body_pos[body] = pos
        self._set_goal(s["goal"])
        if s.get("visuals") is not None:
            values, rng_state = s["visuals"]
            self.visuals.set_values(values)
            if rng_state is not None:
                self._visual_rng = np.random.Generator(np.random.PCG64())
                self._visual_rng.bit_generator.state = rng_state
        mujoco.mj_setState(self.model, self.data, s["physics"], mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(self.model, self.data)
        self._last_good_state[:] = s.get("last_good", s["physics"])  # where a physics error restores to
