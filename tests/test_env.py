import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import manip_env
from manip_env.errors import InvalidOptionError

IDS = sorted(manip_env.ENV_IDS)
MODES = ["joint_pos", "joint_delta", "ee_delta", "ee_delta_yaw"]


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("mode", MODES)
def test_check_env(env_id, mode):
    env = gym.make(env_id, control_mode=mode)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's advice counts as a failure ...
        if mode == "joint_pos":  # ... but absolute joint targets [rad] are not a normalized space by design
            warnings.filterwarnings("ignore", message=".*symmetric and normalized space")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_smoke_reset_step(env_id):
    env = gym.make(env_id)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    steps = 0
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert {"is_success", "goal_distance"} <= set(info)
        assert reward == env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        steps += 1
        done = terminated or truncated
    assert steps == manip_env.ENV_IDS[env_id][1]  # TimeLimit of the registration


@pytest.mark.parametrize("mode", MODES)
def test_same_seed_same_rollout(mode):
    def rollout():
        env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode=mode)
        env.action_space.seed(3)
        obs, _ = env.reset(seed=7)
        out = [obs["observation"]]
        for _ in range(20):
            obs, *_ = env.step(env.action_space.sample())
            out.append(obs["observation"])
        return np.array(out), obs["desired_goal"]

    a, ga = rollout()
    b, gb = rollout()
    assert np.array_equal(a, b) and np.array_equal(ga, gb)


def test_different_seeds_differ():
    env = gym.make("manip_env/PandaPickAndPlace-v0")
    o1, _ = env.reset(seed=1)
    o2, _ = env.reset(seed=2)
    assert not np.array_equal(o1["desired_goal"], o2["desired_goal"])


def test_compute_reward_vectorized_and_dense():
    env = gym.make("manip_env/PandaPush-v0", reward_type="dense").unwrapped
    ach = np.zeros((5, 3))
    des = np.ones((5, 3))
    r = env.compute_reward(ach, des, [{}] * 5)
    np.testing.assert_allclose(r, -np.sqrt(3))
    sparse = gym.make("manip_env/PandaPush-v0").unwrapped
    np.testing.assert_array_equal(sparse.compute_reward(ach, ach + 0.01, None), 0.0)
    np.testing.assert_array_equal(sparse.compute_reward(ach, des, None), -1.0)


def test_terminate_on_success():
    env = gym.make("manip_env/PandaReach-v0", control_mode="joint_pos", terminate_on_success=True,
                   success_threshold=10.0)
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(env.action_space.sample())
    assert terminated and info["is_success"]


def test_pickle_roundtrip():
    env = gym.make("manip_env/PandaPickAndPlaceObstacle-v0").unwrapped
    env.reset(seed=4)
    for _ in range(3):
        env.step(env.action_space.sample())
    clone = pickle.loads(pickle.dumps(env))
    a = np.zeros(env.action_space.shape, dtype=np.float32)
    o1, *_ = env.step(a)
    o2, *_ = clone.step(a)
    assert np.array_equal(o1["observation"], o2["observation"])
    assert np.array_equal(env.reset(seed=None)[0]["desired_goal"], clone.reset(seed=None)[0]["desired_goal"])


def test_async_vector_env():
    envs = gym.vector.AsyncVectorEnv([lambda: gym.make("manip_env/PandaPush-v0") for _ in range(2)])
    obs, _ = envs.reset(seed=0)
    assert obs["observation"].shape == (2, 41)
    for _ in range(5):
        obs, reward, term, trunc, info = envs.step(envs.action_space.sample())
    assert reward.shape == (2,)
    envs.close()


def test_model_data_dt_exposed():
    env = gym.make("manip_env/PandaPick-v0", control_freq=10.0, physics_dt=0.005).unwrapped
    assert env.dt == pytest.approx(0.1) and env.n_substeps == 20
    assert env.model.opt.timestep == 0.005 and env.data.time == 0.0


@pytest.mark.parametrize("mode", ["rgb_array", "depth_array"])
def test_render_shapes(mode):
    env = gym.make("manip_env/PandaPickAndPlace-v0", render_mode=mode, width=64, height=48, camera="side")
    env.reset(seed=0)
    try:
        img = env.render()
    except Exception as exc:  # only a missing GL stack is a reason to skip
        if "gl" in str(exc).lower() or "egl" in str(exc).lower():
            pytest.skip(f"no OpenGL available: {exc}")
        raise
    assert img.shape == ((48, 64, 3) if mode == "rgb_array" else (48, 64))
    if mode == "depth_array":
        assert np.all(img > 0) and np.all(np.isfinite(img))
    else:
        assert img.std() > 0  # not a blank frame
    env.close()


# --- bad input -------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_action_raises(bad):
    env = gym.make("manip_env/PandaPick-v0", control_mode="joint_delta")
    env.reset(seed=0)
    a = np.zeros(8)
    a[3] = bad
    with pytest.raises(ValueError, match="entry 3"):
        env.step(a)


def test_wrong_action_shape_raises():
    env = gym.make("manip_env/PandaPick-v0", control_mode="ee_delta")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(8))


def test_out_of_range_action_is_clipped():
    env = gym.make("manip_env/PandaReach-v0", control_mode="joint_pos", block_gripper=False).unwrapped
    env.reset(seed=0)
    env.step(np.full(8, 100.0))
    np.testing.assert_allclose(env.data.ctrl, env.action_space.high)


@pytest.mark.parametrize("mode, n", [("joint_pos", 7), ("joint_delta", 7), ("ee_delta", 3)])
def test_reach_blocks_the_gripper(mode, n):
    """Reach leaves the gripper out of the action (fingers closed), as panda-gym's Reach."""
    env = gym.make("manip_env/PandaReach-v0", control_mode=mode).unwrapped
    assert env.action_space.shape == (n,)
    obs, _ = env.reset(seed=0)
    assert env.data.qpos[7] + env.data.qpos[8] == 0.0
    env.step(env.action_space.sample())
    assert env.data.ctrl[7] == 0.0 and env.data.qpos[7] + env.data.qpos[8] < 1e-3
    with pytest.raises(InvalidOptionError, match="block_gripper"):
        gym.make("manip_env/PandaReach-v0", block_gripper="yes")


def test_ready_start_pose_holds_the_ee_delta_orientation():
    """The default start has the TCP top-down (l_gripper's rotation the identity), 0.2 m above the
    table, so ee_delta's first steps translate the TCP; 'home' is rai's posture."""
    env = gym.make("manip_env/PandaReach-v0", observation="full").unwrapped
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs["observation"][15:18], [0.0, 0.2, 0.85], atol=1e-3)
    np.testing.assert_allclose(env.data.site_xmat[env._tcp].reshape(3, 3), np.eye(3), atol=1e-3)
    tcp0 = obs["observation"][15:18].copy()
    obs, *_ = env.step(np.array([0.0, 1.0, 0.0], dtype=np.float32))
    assert obs["observation"][16] - tcp0[1] > 0.5 * 0.05  # over half the commanded 5 cm in one step
    home = gym.make("manip_env/PandaReach-v0", start_pose="home", observation="full").unwrapped
    np.testing.assert_allclose(home.reset(seed=0)[0]["observation"][0:7], [0, -.5, 0, -2, 0, 2, -.5])
    with pytest.raises(InvalidOptionError, match="ready"):
        gym.make("manip_env/PandaReach-v0", start_pose="rest")


def test_ee_delta_yaw_turns_the_hand_about_the_vertical():
    """ee_delta_yaw's 4th entry turns the hand about the vertical (fingers still down), a zero
    turn keeps the yaw; ee_delta's 4-entry action is unchanged."""
    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="ee_delta_yaw").unwrapped
    assert env.action_space.shape == (5,) and gym.make(IDS[0], control_mode="ee_delta").action_space.shape[0] <= 4
    env.reset(seed=0)

    def hand():
        R = env.data.site_xmat[env._tcp].reshape(3, 3)
        return np.arctan2(R[1, 0], R[0, 0]), R[:, 2]

    for _ in range(10):
        env.step(np.array([0, 0, 0, 1.0, 1.0], np.float32))  # 10 x 0.15 rad asked: the arm follows
    yaw, z = hand()
    assert 0.6 < yaw < 1.5 + 1e-6 and z[2] > 0.999
    for _ in range(10):
        env.step(np.array([0, 0, 0, 0.0, 1.0], np.float32))
    assert abs(hand()[0] - yaw) < 0.05
    with pytest.raises(InvalidOptionError, match="max_yaw_delta"):
        gym.make("manip_env/PandaPickAndPlace-v0", control_mode="ee_delta_yaw", max_yaw_delta=0.0)


@pytest.mark.parametrize("kwargs, listed", [
    (dict(control_mode="torque"), "ee_delta"), (dict(reward_type="shaped"), "dense"),
    (dict(object_shape="sphere"), "capsule"), (dict(render_mode="video"), "rgb_array"),
    (dict(camera="back"), "wrist"), (dict(goal_range=(0, 1)), "goal_low"),
])
def test_unknown_options_list_valid(kwargs, listed):
    with pytest.raises(InvalidOptionError, match=listed):
        gym.make("manip_env/PandaPickAndPlace-v0", **kwargs)


@pytest.mark.parametrize("name", ["max_joint_delta", "max_ee_delta", "control_freq"])
def test_nonpositive_scales_rejected(name):
    with pytest.raises(InvalidOptionError, match=name):
        gym.make("manip_env/PandaPick-v0", **{name: 0.0})


def test_max_joint_delta_scales_joint_delta_actions():
    for delta in (0.1, 0.25):
        env = gym.make("manip_env/PandaPick-v0", control_mode="joint_delta", max_joint_delta=delta).unwrapped
        env.reset(seed=0)
        q = env.data.qpos[0].copy()
        a = np.zeros(8, dtype=np.float32)
        a[0] = 1.0
        env.step(a)
        assert abs(env.data.ctrl[0] - (q + delta)) < 1e-6  # the target moved by the full delta


def test_bad_range_rejected():
    with pytest.raises(InvalidOptionError, match="object_low"):
        gym.make("manip_env/PandaPick-v0", object_low=(0.3, 0.1), object_high=(0.1, 0.2))


def test_unknown_env_id():
    with pytest.raises(gym.error.Error, match="PandaPick"):
        gym.make("manip_env/PandaPik-v0")


def test_physics_blowup_truncates():
    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="joint_pos")
    env.reset(seed=0)
    u = env.unwrapped
    u.data.qvel[u._obj_vadr] = 1e12  # an absurd velocity: MuJoCo flags the state as bad
    obs, reward, terminated, truncated, info = env.step(u.action_space.sample())
    assert truncated and "physics_error" in info
    assert np.all(np.isfinite(obs["observation"])) and np.abs(obs["observation"]).max() < 1e3


def test_reach_observes_the_tcp_as_panda_gym():
    """Reach's default observation: TCP position and linear velocity (6 entries); 'full' on request."""
    env = gym.make("manip_env/PandaReach-v0").unwrapped
    obs, _ = env.reset(seed=0)
    assert obs["observation"].shape == (6,)
    np.testing.assert_allclose(obs["observation"][0:3], obs["achieved_goal"])
    np.testing.assert_allclose(obs["observation"][3:6], 0.0, atol=1e-9)
    p0 = obs["observation"][0:3].copy()
    obs, *_ = env.step(np.array([1.0, 0.0, 0.0], np.float32))
    obs, *_ = env.step(np.array([1.0, 0.0, 0.0], np.float32))
    assert obs["observation"][3] > 0.1 and obs["observation"][0] > p0[0]  # moving along +x [m/s]
    assert gym.make("manip_env/PandaReach-v0", observation="full").observation_space["observation"].shape == (22,)
    with pytest.raises(InvalidOptionError, match="full"):
        gym.make("manip_env/PandaPush-v0", observation="tcp")


def test_ee_delta_ik_equals_mink_solve_ik():
    """The ee_delta controller's own QP assembly returns mink.solve_ik's targets bit for bit."""
    import mink

    from manip_env import robot
    from manip_env.control import TOP_DOWN

    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="ee_delta")
    env.reset(seed=0)
    c = env.unwrapped.controller
    cfg = c.configuration
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = rng.uniform(robot.Q_MIN, robot.Q_MAX)
        action = rng.uniform(-1, 1, 4).astype(np.float32)
        got = c.ctrl(action, q)
        # mink's own solve_ik with the same tasks and limit, as the controller did before.
        qq = np.zeros(cfg.model.nq)
        qq[:7] = q
        cfg.update(qq)
        pos = cfg.data.site_xpos[c._site] + action[:3] * c.max_ee_delta
        c.frame_task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(TOP_DOWN), pos))
        for _ in range(c.iterations):
            vel = mink.solve_ik(cfg, [c.frame_task, c.posture_task], c.DT, "daqp", damping=c.DAMPING,
                                limits=[c.limit])
            cfg.integrate_inplace(vel, c.DT)
        want = np.append(np.clip(cfg.q[:7], robot.Q_MIN, robot.Q_MAX), c.width(action))
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("mode", ["joint_pos", "ee_delta"])
def test_observations_and_actions_are_float32(mode):
    """panda-gym's and SB3's convention: every observation entry and action space float32; the
    reward and success read the float32 goals, so compute_reward agrees with the step's."""
    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode=mode)
    obs, _ = env.reset(seed=0)
    assert env.action_space.dtype == np.float32
    for key, space in env.observation_space.spaces.items():
        assert space.dtype == np.float32 and obs[key].dtype == np.float32, key
    assert env.observation_space.contains(obs)
    obs, reward, *_, info = env.step(env.action_space.sample())
    assert reward == env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
