"""Camera observations: spaces hold them in every mode, the vector env batches them bit for bit,
no entry a policy reads carries the object's pose, depth is metric, bad options fail clearly."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import manip_env  # noqa: F401
from manip_env.errors import InvalidOptionError
from manip_env.sensors import CameraRig

PNP = "manip_env/PandaPickAndPlace-v0"


@pytest.mark.parametrize("obs_mode", ["rgb", "depth", "rgbd"])
@pytest.mark.parametrize("cameras", [("front",), ("front", "wrist"), ("side", "top", "wrist")])
def test_image_observations_lie_in_their_space(obs_mode, cameras):
    env = gym.make(PNP, obs_mode=obs_mode, cameras=cameras, image_size=(48, 64))
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    obs, *_ = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    for cam in cameras:
        if obs_mode != "depth":
            assert obs[f"{cam}_rgb"].shape == (48, 64, 3) and obs[f"{cam}_rgb"].std() > 5  # a picture, not a blank
        if obs_mode != "rgb":
            assert obs[f"{cam}_depth"].shape == (48, 64, 1) and obs[f"{cam}_depth"].dtype == np.float32
    env.close()


def test_no_object_pose_where_a_camera_policy_reads():
    env = gym.make(PNP, obs_mode="rgbd")
    obs, _ = env.reset(seed=2)
    state = env.unwrapped.state_observation()["observation"]
    pose = state[22:29]
    policy_reads = [v for k, v in obs.items() if k != "achieved_goal"]  # HER's relabelling entry aside
    for v in policy_reads:
        flat = np.asarray(v, dtype=np.float64).ravel()
        assert not any(np.any(np.abs(flat - p) < 1e-6) for p in pose[:2])  # no x or y of the object anywhere
    np.testing.assert_array_equal(obs["proprio"], state[:22].astype(np.float32))
    np.testing.assert_array_equal(obs["achieved_goal"], state[22:25])


def test_the_vector_env_batches_images_as_single_envs_give_them():
    kwargs = dict(obs_mode="rgbd", cameras=("front", "wrist"), image_size=32)
    envs = gym.make_vec(PNP, num_envs=2, vectorization_mode="vector_entry_point", **kwargs)
    singles = [gym.make(PNP, **kwargs) for _ in range(2)]
    obs, _ = envs.reset(seed=5)
    actions = np.stack([envs.single_action_space.sample() for _ in range(2)])
    batch, *_ = envs.step(actions)
    for i, env in enumerate(singles):
        env.reset(seed=5 + i)
        o, *_ = env.step(actions[i])
        for key in o:
            np.testing.assert_array_equal(batch[key][i], o[key])
    envs.close()


def test_depth_is_the_distance_along_the_camera_axis():
    """The top camera looks straight down from 2.2 m: the table top (z = 0.65) lies 1.55 m away."""
    env = gym.make(PNP, obs_mode="depth", cameras=("top",), image_size=64, object_low=(0.3, 0.3),
                   object_high=(0.3, 0.3))
    obs, _ = env.reset(seed=0)
    depth = obs["top_depth"][..., 0]
    table = np.median(depth[:6, :6])  # a corner of the view: the table
    assert table == pytest.approx(2.2 - 0.65, abs=2e-3)
    assert depth.min() < table - 0.2  # the arm rises towards the camera


def test_the_fast_rig_renders_what_mujocos_renderer_renders():
    env = gym.make(PNP)
    env.reset(seed=0)
    u = env.unwrapped
    rig = CameraRig(u.model, ("wrist",), 48, 48, rgb=True, depth=True)
    _, depth = rig.render(u.data)
    ref = mujoco.Renderer(u.model, 48, 48)
    ref.enable_depth_rendering()
    ref.update_scene(u.data, camera="wrist")
    np.testing.assert_allclose(depth[0][..., 0], ref.render(), rtol=1e-4)
    ref.close()
    rig.close()


@pytest.mark.parametrize("kwargs, match", [
    (dict(obs_mode="image"), "obs_mode"),
    (dict(obs_mode="rgb", cameras=("front", "back")), "camera"),
    (dict(obs_mode="rgb", cameras=()), "cameras"),
    (dict(obs_mode="rgb", cameras=("front", "front")), "cameras"),
    (dict(obs_mode="rgb", image_size=4), "image_size"),
    (dict(obs_mode="rgb", image_size="84"), "image_size"),
    (dict(render_quality="ultra"), "render_quality"),
    (dict(visual_randomization={"colour": 0.1}), "visual_randomization"),
    (dict(visual_randomization={"camera_angle": -0.1}), "camera_angle"),
    (dict(visual_randomization={"lighting": float("nan")}), "lighting"),
    (dict(visual_randomization=0.2), "visual_randomization"),
    (dict(robot_look="cad"), "robot_look"),
])
def test_bad_camera_options_name_the_option(kwargs, match):
    with pytest.raises(InvalidOptionError, match=match):
        gym.make(PNP, **kwargs)


@pytest.mark.parametrize("shape, tol_mm", [("box", 10.0), ("cylinder", 10.0), ("capsule", 15.0)])
def test_depth_perception_fits_the_object_pose(shape, tol_mm):
    """The planner's depth perception on rendered scenes of held-out seeds: the fitted position
    within ``tol_mm``, a box's yaw (modulo its quarter-turn symmetry) within 10 degrees."""
    import dataclasses

    from scipy.spatial.transform import Rotation

    from manip_env.policies import PlannerPolicy, PlannerPolicyConfig

    env = gym.make(PNP, control_mode="joint_pos", object_shape=shape)
    policy = PlannerPolicy(env, dataclasses.replace(PlannerPolicyConfig(), perception="depth"))
    for seed in range(900, 905):
        obs, _ = env.reset(seed=seed)
        policy.reset(seed=seed)
        true, seen = obs["observation"], policy.sense(obs)["observation"]
        assert np.linalg.norm(true[22:25] - seen[22:25]) * 1e3 < tol_mm
        if shape == "box":
            turn = np.rad2deg((Rotation.from_quat(true[25:29], scalar_first=True).inv()
                               * Rotation.from_quat(seen[25:29], scalar_first=True)).magnitude())
            assert min(turn % 90, 90 - turn % 90) < 10.0
        np.testing.assert_array_equal(seen[:22], true[:22])  # the robot's entries stay as observed


@pytest.mark.parametrize("env_id, control_mode, worst_mm", [(PNP, "joint_pos", 10.0),
                                                            ("manip_env/PandaPush-v0", "ee_delta", 30.0)])
def test_the_planner_acts_from_depth_through_occlusion(env_id, control_mode, worst_mm):
    """Pick-and-place and push from depth perception: every episode succeeds, and the perceived
    object stays near the true one at every step, while the hand hides part of it and while it is
    carried between the fingers: within 1 cm in pick-and-place; a pushed box turns several degrees
    a step while the hand hides most of it, and may be 3 cm off for a few steps (median error 5 mm)
    (docs/planner-policy.md: 100 % on 100 held-out seeds)."""
    import dataclasses

    from manip_env.policies import PlannerPolicy, PlannerPolicyConfig

    env = gym.make(env_id, control_mode=control_mode)
    policy = PlannerPolicy(env, dataclasses.replace(PlannerPolicyConfig(), perception="depth"))
    errors, wins = [], 0
    for seed in (22, 23, 24):
        obs, _ = env.reset(seed=seed)
        policy.reset(seed=seed)
        for _ in range(100):
            seen = policy.perception.observe(obs)["observation"]
            errors.append(float(np.linalg.norm(seen[22:25] - obs["observation"][22:25])) * 1e3)
            obs, _, _, _, info = env.step(policy(obs))
        wins += info["is_success"]
    assert wins == 3, policy.diag
    assert max(errors) < worst_mm and np.median(errors) < 5.0, (max(errors), np.median(errors))


def test_a_bad_perception_setting_names_the_valid_ones():
    from manip_env.policies import PlannerPolicyConfig

    with pytest.raises(InvalidOptionError, match="perception"):
        PlannerPolicyConfig(perception="lidar")
    with pytest.raises(InvalidOptionError, match="camera"):
        PlannerPolicyConfig(perception="depth", depth_cameras=("front", "back"))


def test_a_collected_rig_leaves_the_other_rigs_intact():
    """Rigs are isolated: one rendering, dropped and collected while another's context is current
    leaves the other's images unchanged."""
    import gc

    from manip_env.sensors import CameraRig

    env = gym.make(PNP)
    env.reset(seed=0)
    u = env.unwrapped
    a = CameraRig(u.model, ("front",), 64, 64, rgb=True, depth=True)
    rgb0, depth0 = (x[0].copy() for x in a.render(u.data))
    b = CameraRig(u.model, ("side",), 64, 64, rgb=True, depth=True)
    b.render(u.data)
    a.render(u.data)  # a's context is current when b goes
    del b
    gc.collect()
    rgb1, depth1 = (x[0].copy() for x in a.render(u.data))
    np.testing.assert_array_equal(rgb1, rgb0)
    np.testing.assert_array_equal(depth1, depth0)
    a.close()


RANDOM_VISUALS = {"colors": 0.3, "lighting": 0.4, "camera_position": 0.01, "camera_angle": 0.03}


def test_visual_randomization_changes_images_only_and_follows_the_seed():
    """Randomized visuals: the same physics and state observations as without, other images,
    the same images for the same seed (also after pickling), other ones for another seed."""
    import pickle

    from manip_env.policies import PlannerPolicy

    plain = gym.make(PNP, control_mode="ee_delta", obs_mode="rgb", observation="full")
    varied = gym.make(PNP, control_mode="ee_delta", obs_mode="rgb", observation="full",
                      visual_randomization=RANDOM_VISUALS)
    policy = PlannerPolicy(plain)
    (op, _), (ov, _) = plain.reset(seed=4), varied.reset(seed=4)
    first = ov["front_rgb"].copy()
    policy.reset(seed=4)
    for _ in range(30):
        assert np.abs(op["front_rgb"].astype(int) - ov["front_rgb"]).mean() > 2
        np.testing.assert_array_equal(plain.unwrapped.state_observation()["observation"],
                                      varied.unwrapped.state_observation()["observation"])
        a = policy(op)
        op, *_ = plain.step(a)
        ov, *_ = varied.step(a)
    copy = pickle.loads(pickle.dumps(varied.unwrapped))
    for key, value in varied.unwrapped.visuals.values().items():  # the visuals drawn travel with the env
        np.testing.assert_array_equal(copy.visuals.values()[key], value)
    assert not np.array_equal(varied.reset(seed=5)[0]["front_rgb"], first)
    np.testing.assert_array_equal(varied.reset(seed=4)[0]["front_rgb"], first)


@pytest.mark.parametrize("control_mode", ["ee_delta", "joint_pos", "joint_delta"])
def test_the_mesh_look_changes_the_pictures_not_the_physics(control_mode):
    """robot_look='mesh' draws the Franka's visual meshes; masses, inertias and every rollout stay
    bit for bit those of the primitive look."""
    plain = gym.make(PNP, control_mode=control_mode, obs_mode="rgb", cameras=("front",))
    meshed = gym.make(PNP, control_mode=control_mode, obs_mode="rgb", cameras=("front",), robot_look="mesh")
    mp, mm = plain.unwrapped.model, meshed.unwrapped.model
    np.testing.assert_array_equal(mp.body_mass, mm.body_mass)
    np.testing.assert_array_equal(mp.body_inertia, mm.body_inertia)
    (op, _), (om, _) = plain.reset(seed=3), meshed.reset(seed=3)
    assert np.abs(op["front_rgb"].astype(int) - om["front_rgb"]).mean() > 1  # another picture
    plain.action_space.seed(0)
    for _ in range(60):
        a = plain.action_space.sample()
        (op, *_), (om, *_) = plain.step(a), meshed.step(a)
        np.testing.assert_array_equal(plain.unwrapped.data.qpos, meshed.unwrapped.data.qpos)
        np.testing.assert_array_equal(op["proprio"], om["proprio"])
    assert plain.unwrapped.data.ncon == meshed.unwrapped.data.ncon
    assert meshed.unwrapped.scene_xml == plain.unwrapped.scene_xml  # what the planner reads
    from manip_env.policies import PlannerPolicy

    meshed.reset(seed=3)
    assert PlannerPolicy(meshed)(meshed.unwrapped.state_observation()).shape == meshed.action_space.shape
