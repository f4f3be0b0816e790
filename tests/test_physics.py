import gymnasium as gym
import numpy as np
import pytest
from episodes import run_episode

from manip_env.policies import ScriptedPickPlace


def _drive(env, obs, target, grip, steps):
    for _ in range(steps):
        a = np.clip((target - obs["observation"][15:18]) / 0.05, -1, 1)
        obs, *_ = env.step(np.append(a, grip))
    return obs


@pytest.mark.parametrize("shape", ["box", "cylinder", "capsule"])
def test_grasp_lift_carry_holds_object(shape):
    env = gym.make("manip_env/PandaPick-v0", object_shape=shape, max_episode_steps=500)
    obs, _ = env.reset(seed=0)
    start = obs["observation"][22:25].copy()
    obs = _drive(env, obs, start + [0, 0, 0.1], 1.0, 40)
    obs = _drive(env, obs, start, 1.0, 30)
    obs = _drive(env, obs, start, -1.0, 15)
    width = obs["observation"][14]
    assert 0.03 < width < 0.075  # closed on the object, not on air
    obs = _drive(env, obs, start + [0, 0, 0.2], -1.0, 40)
    rel_lifted = obs["observation"][22:25] - obs["observation"][15:18]
    assert obs["observation"][24] - start[2] > 0.19
    for _ in range(15):  # carry sideways at 0.5 m/s
        obs, *_ = env.step(np.array([0.4, 0.0, 0.0, -1.0]))
    rel_carried = obs["observation"][22:25] - obs["observation"][15:18]
    assert np.linalg.norm(rel_carried - rel_lifted) < 0.01


def test_scripted_pick_and_place_succeeds():
    env = gym.make("manip_env/PandaPickAndPlace-v0", goal_in_air_prob=0.0)
    policy = ScriptedPickPlace(env)
    assert sum(run_episode(env, policy, seed)["is_success"] for seed in range(3)) >= 2


def test_gripper_closes_without_oscillation():
    env = gym.make("manip_env/PandaReach-v0", control_mode="joint_pos", block_gripper=False, observation="full").unwrapped
    env.reset(seed=0)
    a = np.append(env.data.qpos[:7], 0.0)
    widths = []
    for _ in range(10):
        obs, *_ = env.step(a)
        widths.append(obs["observation"][14])
    assert widths[-1] < 1e-3 and np.all(np.diff(widths[3:]) <= 1e-6)
