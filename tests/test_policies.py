import gymnasium as gym
import numpy as np
import pytest
from episodes import run_episode

from manip_env.errors import ManipEnvError
from manip_env.policies import PlannerPolicy


@pytest.mark.parametrize("shape", ["box", "cylinder", "capsule"])
def test_planner_pick_and_place_succeeds_in_physics(shape):
    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="joint_pos", object_shape=shape)
    policy = PlannerPolicy(env)
    results = [run_episode(env, policy, seed)["is_success"] for seed in (11, 12, 13)]
    assert sum(results) >= 2, policy.diag


@pytest.mark.parametrize("env_id", ["manip_env/PandaPick-v0", "manip_env/PandaPickAndPlaceObstacle-v0"])
def test_planner_pick_and_obstacle_tasks_succeed_in_physics(env_id):
    env = gym.make(env_id, control_mode="joint_pos")
    policy = PlannerPolicy(env)
    results = [run_episode(env, policy, seed)["is_success"] for seed in (11, 12, 13)]
    assert sum(results) >= 2, policy.diag


def test_planner_push_succeeds_in_physics():
    env = gym.make("manip_env/PandaPush-v0", control_mode="joint_pos")
    policy = PlannerPolicy(env)
    results = [run_episode(env, policy, seed)["is_success"] for seed in (11, 12, 13)]
    assert sum(results) >= 2, policy.diag


def test_perception_reads_the_observation():
    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="joint_pos")
    policy = PlannerPolicy(env)
    obs, _ = env.reset(seed=5)
    C = policy.perceive(obs)
    np.testing.assert_allclose(C.get_frame("object").get_position(), obs["observation"][22:25])
    moved = {k: v.copy() for k, v in obs.items()}
    moved["observation"][22] += 0.05  # a perturbed observation moves the plan with it
    C2 = policy.perceive(moved)
    np.testing.assert_allclose(C2.get_frame("object").get_position()[0], obs["observation"][22] + 0.05)
    M1, M2 = policy.strategy.waypoints(C, obs["desired_goal"]), policy.strategy.waypoints(C2, moved["desired_goal"])
    C.set_joint_state(M1.path[0])
    C2.set_joint_state(M2.path[0])
    dx = C2.get_frame("l_gripper").get_position() - C.get_frame("l_gripper").get_position()
    assert abs(dx[0] - 0.05) < 3e-3  # the grasp follows the perceived object


def test_failed_grasp_triggers_replan():
    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="joint_pos", goal_in_air_prob=0.0)
    policy = PlannerPolicy(env)
    obs, _ = env.reset(seed=21)
    policy.reset()
    u = env.unwrapped
    steps = 0
    while policy.grasp_check_at is None or policy.grasp_check_at > 0:
        obs, *_ = env.step(policy(obs))
        steps += 1
        if policy.grasp_check_at is not None and policy.grasp_check_at == policy.config.close_steps:
            u.data.qpos[u._obj_qadr:u._obj_qadr + 2] += [0.3, 0.0]  # snatch the object before the fingers close
            u.data.qvel[:] = 0
        assert steps < 200
    for _ in range(policy.config.close_steps + 2):
        obs, *_ = env.step(policy(obs))
    assert policy.diag.replans >= 1


def test_planner_in_joint_delta_mode_succeeds():
    """Planned targets become clipped deltas; the plan waits for the arm (episodes take longer)."""
    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="joint_delta", max_episode_steps=200)
    policy = PlannerPolicy(env)
    obs, _ = env.reset(seed=11)
    a = policy(obs)
    assert a.shape == env.action_space.shape and env.action_space.contains(a)
    assert run_episode(env, policy, 11)["is_success"], policy.diag


def test_pose_noise_moves_the_plan_and_is_seeded():
    import dataclasses

    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="joint_pos")
    obs, _ = env.reset(seed=5)
    exact = PlannerPolicy(env)
    config = dataclasses.replace(exact.config, pose_noise_position=0.01, pose_noise_rotation=0.1)
    noisy = [PlannerPolicy(env, config, seed=s) for s in (1, 1, 2)]
    sensed = [p.sense(obs)["observation"] for p in noisy]
    assert exact.sense(obs) is obs
    np.testing.assert_array_equal(sensed[0], sensed[1])  # same seed, same perception
    assert not np.allclose(sensed[0][22:24], sensed[2][22:24])
    assert np.allclose(sensed[0][24], obs["observation"][24])  # height kept: the object rests on the table
    assert 0 < np.linalg.norm(sensed[0][22:24] - obs["observation"][22:24]) < 0.06
    policies = [exact, noisy[0]]
    for _ in range(40):  # the first plan's reach: the grasp pose follows the perceived object
        actions = [p(obs) for p in policies]
    assert not np.allclose(actions[0], actions[1])


def test_pose_bias_offsets_the_perceived_object_and_rejects_bad_values():
    import dataclasses

    from manip_env import observation as L
    from manip_env.errors import InvalidOptionError

    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="ee_delta", observation="full")
    obs, _ = env.reset(seed=5)
    exact = PlannerPolicy(env)
    biased = PlannerPolicy(env, dataclasses.replace(exact.config, pose_bias=(0.02, -0.01)))
    o, seen = obs["observation"], biased.sense(obs)["observation"]
    np.testing.assert_allclose(seen[L.OBJECT_XY] - o[L.OBJECT_XY], [0.02, -0.01], atol=1e-6)  # float32 observations
    xy = np.arange(len(o))[L.OBJECT_XY]
    np.testing.assert_allclose(np.delete(seen, xy), np.delete(o, xy))  # the quaternion renormalized at most
    for bad in ((0.1,), (0.0, float("nan")), "xy", ("a", "b")):
        with pytest.raises(InvalidOptionError, match="pose_bias"):
            dataclasses.replace(exact.config, pose_bias=bad)


def test_joints_past_their_limits_are_perceived_at_the_limits():
    """Under load the simulated joints pass their limits by a few mrad (a residual learner pushed one
    there and the RRT's start check raised); the planner perceives them at the limits."""
    from manip_env import observation as L
    from planners.motion.rrt import PathFinder

    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="ee_delta", observation="full")
    obs, _ = env.reset(seed=2)
    policy = PlannerPolicy(env)
    lo, hi = policy.C0.get_joint_limits()
    o = obs["observation"].copy()
    o[L.JOINTS.start + 3] = lo[3] - 0.003
    obs = {**obs, "observation": o}
    C = policy.perceive(obs)
    q = C.get_joint_state()
    assert q[3] == lo[3] and np.all((q >= lo) & (q <= hi))
    goal = q.copy()
    goal[0] += 0.3
    assert len(PathFinder(C, q, goal).solve()) >= 2  # the start is accepted
    assert env.action_space.contains(policy(obs))


def test_slip_while_carrying_triggers_replan():
    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="joint_pos", goal_in_air_prob=0.0,
                   max_episode_steps=400)
    policy = PlannerPolicy(env)
    obs, _ = env.reset(seed=21)
    policy.reset()
    u = env.unwrapped
    steps = 0
    while not policy.carry_left or policy.carry_left > policy.carry_steps - 5:  # a few steps into the carry
        obs, *_ = env.step(policy(obs))
        steps += 1
        assert steps < 200
    assert policy.diag.replans == 0
    dropped = np.array([0.25, 0.35, 0.675])
    assert np.linalg.norm(dropped[:2] - obs["desired_goal"][:2]) > 0.1  # not a free success
    u.data.qpos[u._obj_qadr:u._obj_qadr + 3] = dropped  # the object drops out of the hand
    u.data.qvel[:] = 0
    for _ in range(3):
        obs, *_ = env.step(policy(obs))
    assert policy.diag.replans == 1 and policy.carry_left is None
    info = {}
    for _ in range(300):  # and the policy picks it up again
        obs, _, _, truncated, info = env.step(policy(obs))
        if truncated:
            break
    assert info["is_success"], policy.diag


@pytest.mark.parametrize("env_id, shape", [("manip_env/PandaPickAndPlace-v0", "box"),
                                            ("manip_env/PandaPickAndPlace-v0", "cylinder"),
                                            ("manip_env/PandaPush-v0", "box")])
def test_planner_acts_in_ee_delta(env_id, shape):
    """ee_delta: normalized TCP deltas towards the plan's TCP positions (orientation held by the IK)."""
    env = gym.make(env_id, control_mode="ee_delta", object_shape=shape)
    policy = PlannerPolicy(env)
    results = [run_episode(env, policy, seed)["is_success"] for seed in (11, 12, 13)]
    assert sum(results) >= 2, policy.diag


@pytest.mark.parametrize("mode", ["joint_pos", "joint_delta", "ee_delta", "ee_delta_yaw"])
def test_planner_reaches(mode):
    env = gym.make("manip_env/PandaReach-v0", control_mode=mode, observation="full")
    policy = PlannerPolicy(env)
    assert all(run_episode(env, policy, seed)["is_success"] for seed in (11, 12)), policy.diag


def test_expert_action_recovers_from_the_learners_actions():
    """DAgger's labels: after random actions push the arm off its path, the expert steers back
    and still succeeds."""
    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="ee_delta")
    policy = PlannerPolicy(env)
    obs, _ = env.reset(seed=21)
    policy.reset()
    rng = np.random.default_rng(0)
    for t in range(100):
        action = policy.expert_action(obs)
        if 10 <= t < 16:  # the learner's own (bad) actions for a few steps
            action = rng.uniform(-1, 1, 4).astype(np.float32)
            action[3] = 1.0
        obs, _, _, _, info = env.step(action)
    assert info["is_success"], policy.diag


def test_expert_action_replans_when_the_object_moved():
    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="ee_delta", goal_in_air_prob=0.0)
    policy = PlannerPolicy(env)
    obs, _ = env.reset(seed=21)
    policy.reset()
    u = env.unwrapped
    for t in range(100):
        if t == 5:  # before the grasp, the object is moved 8 cm
            u.data.qpos[u._obj_qadr:u._obj_qadr + 2] += [0.0, 0.08]
        obs, _, _, _, info = env.step(policy.expert_action(obs))
    assert policy.diag.expert_replans == 1
    assert info["is_success"], policy.diag


def test_ee_delta_expert_labels_are_a_function_of_the_state():
    """ee_delta pick-and-place: a second expert with the same plan, asked only at every fifth
    state of the first one's episode, gives the same labels (no step counters inside)."""
    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="ee_delta")
    a, b = PlannerPolicy(env), PlannerPolicy(env)
    obs, _ = env.reset(seed=4)
    a.reset(), b.reset()
    for t in range(80):
        action = a.expert_action(obs)
        if t % 5 == 0:
            np.testing.assert_allclose(b.expert_action(obs), action, atol=1e-6, err_msg=f"step {t}")
        obs, _, _, _, info = env.step(action)
    assert a.diag.replans == 0 and info["is_success"]


def test_ee_delta_yaw_planner_grasps_a_capsule_across_its_axis():
    """ee_delta holds the hand's yaw, so its fingers close along world x, along a capsule lying
    near world x; in ee_delta_yaw the plan turns the hand across it (and the labels follow the
    yaw of the planned path)."""
    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="ee_delta_yaw", object_shape="capsule")
    policy = PlannerPolicy(env)
    assert all(run_episode(env, policy, seed)["is_success"] for seed in (11, 12)), policy.diag
    fixed = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="ee_delta", object_shape="capsule")
    held = PlannerPolicy(fixed)
    assert not any(run_episode(fixed, held, seed)["is_success"] for seed in (11, 12))


def test_planner_needs_the_full_observation_except_for_reach_in_ee_delta():
    with pytest.raises(ManipEnvError, match="observation='full'"):
        PlannerPolicy(gym.make("manip_env/PandaReach-v0", control_mode="joint_pos"))
    with pytest.raises(ManipEnvError, match="manip_env's envs"):
        PlannerPolicy(gym.make("CartPole-v1"))
    env = gym.make("manip_env/PandaReach-v0")  # its default: the TCP alone, ee_delta
    policy = PlannerPolicy(env)
    assert all(run_episode(env, policy, seed)["is_success"] for seed in (11, 12))


def test_planner_rejects_an_unknown_control_mode():
    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="ee_delta")
    env.unwrapped.control_mode = "torque"
    with pytest.raises(ManipEnvError, match="ee_delta"):
        PlannerPolicy(env)


def test_simbot_moves_within_limits_and_syncs():
    from manip_env.policies import SimBot
    from planners.motion.trajectory import DDQ_MAX, DQ_MAX

    env = gym.make("manip_env/PandaPick-v0", control_mode="joint_pos", max_episode_steps=1000)
    env.reset(seed=0)
    bot = SimBot(env)
    target = np.array([0.5, 0.0, 0.3, -1.8, 0.2, 2.2, 0.0])
    traj = bot.move_to(target)
    assert np.all(np.abs(traj.dq) <= DQ_MAX * bot.speed + 1e-6)
    assert np.all(np.abs(traj.ddq) <= DDQ_MAX * bot.speed**2 + 1e-6)
    bot.wait(15)
    np.testing.assert_allclose(bot.q, target, atol=2e-2)  # the servos track the streamed targets
    bot.gripper_close()
    assert bot.gripper_width() < 1e-3
    from manip_env import scene_path
    from planners import Config
    C = Config()
    C.add_file(scene_path("panda_single"))
    bot.sync(C)
    np.testing.assert_allclose(C.get_joint_state(), bot.q)


def test_policy_config_from_yaml(tmp_path):
    from manip_env.errors import InvalidOptionError
    from manip_env.policies import PlannerPolicyConfig
    from manip_env.policies.planner import DEFAULT_CONFIG

    assert PlannerPolicyConfig.from_yaml(DEFAULT_CONFIG) == PlannerPolicyConfig()  # the file states the defaults
    good = tmp_path / "good.yaml"
    good.write_text("speed: 0.9\ntasks: {pick_and_place_obstacle: {speed: 0.6}}\n")
    assert PlannerPolicyConfig.from_yaml(good).speed == 0.9
    assert PlannerPolicyConfig.from_yaml(good, "pick_and_place_obstacle").speed == 0.6
    bad = tmp_path / "bad.yaml"
    bad.write_text("sped: 0.5\n")
    with pytest.raises(InvalidOptionError, match="speed"):
        PlannerPolicyConfig.from_yaml(bad)


def test_ee_delta_push_expert_is_a_function_of_the_state():
    """ee_delta push: a feedback law on the line from the goal through the object; a fresh expert
    asked at any state answers the same, and a push knocked off course is taken up again."""
    env = gym.make("manip_env/PandaPush-v0", control_mode="ee_delta")
    expert = PlannerPolicy(env)
    obs, _ = env.reset(seed=4)
    u = env.unwrapped
    info = {}
    for t in range(100):
        action = expert.expert_action(obs)
        if t % 10 == 0:
            np.testing.assert_allclose(PlannerPolicy(env).expert_action(obs), action, atol=1e-6, err_msg=f"step {t}")
        if t == 25:  # mid-push, the object is moved 4 cm across the line
            u.data.qpos[u._obj_qadr:u._obj_qadr + 2] += [0.04, 0.0]
        obs, _, terminated, _, info = env.step(action)
        if terminated:
            break
    assert info["is_success"], expert.diag


def test_uncertified_komo_motions_are_planned_with_the_rrt(monkeypatch):
    """A KOMO motion that fails the between-slices certificate is not executed: the RRT plans it."""
    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="joint_pos")
    policy = PlannerPolicy(env)
    info = run_episode(env, policy, 11)
    assert info["is_success"] and policy.diag.uncertified_motions == 0  # the usual case: certified
    from manip_env.policies.planner.pick_and_place import PickAndPlace

    monkeypatch.setattr(PickAndPlace, "certified", staticmethod(lambda rrt, path: False))
    info = run_episode(env, policy, 11)
    assert policy.diag.uncertified_motions >= 2 and info["is_success"], policy.diag


def test_planner_refuses_observations_not_of_its_env():
    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="ee_delta")
    policy = PlannerPolicy(env)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ManipEnvError, match="Dict observation"):
        policy(obs["observation"])
    batch = {k: np.stack([v, v]) for k, v in obs.items()}
    with pytest.raises(ManipEnvError, match="one observation of 41 entries"):
        policy.expert_action(batch)


def test_planner_reports_its_trajectories_peak_torque():
    """diag.peak_torque: the planned trajectories' largest |torque| / limit (inverse dynamics with
    the carried object's mass); a heavier object needs more, and torque_limits keeps it <= 1."""
    from manip_env.policies import PlannerPolicyConfig

    peaks = {}
    for mass in (0.1, 3.0):
        env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="joint_pos", object_mass=mass)
        policy = PlannerPolicy(env, PlannerPolicyConfig(torque_limits=True))
        assert run_episode(env, policy, 11)["is_success"], policy.diag
        peaks[mass] = policy.diag.peak_torque
    assert 0.05 < peaks[0.1] < peaks[3.0] <= 1.0
