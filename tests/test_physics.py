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


@pytest.mark.parametrize("mode", ["joint_pos", "joint_delta", "ee_delta"])
def test_joint_and_finger_limits_hold_on_both_sides_under_bang_bang_actions(mode):
    """Maximal random actions (every entry at a bound) for 4 episodes: the arm joints stay within
    0.02 rad of their limits and the finger width within [-1 mm, 0.085 m] (the closed limit is a
    soft constraint: each finger may pass it by half a millimetre, not through the other)."""
    from manip_env import observation as L

    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode=mode, observation="full")
    lo, hi = env.unwrapped.model.jnt_range[:7].T
    rng = np.random.default_rng(0)
    widths, overshoot = [], 0.0
    for seed in range(4):
        env.reset(seed=seed)
        done = False
        while not done:
            a = np.where(rng.random(env.action_space.shape) < 0.5, env.action_space.low, env.action_space.high)
            obs, _, terminated, truncated, info = env.step(a)
            o, done = obs["observation"], terminated or truncated
            widths.append(o[L.FINGER_WIDTH])
            overshoot = max(overshoot, float(np.max(np.maximum(lo - o[L.JOINTS], o[L.JOINTS] - hi))))
            assert info.get("physics_error") is None
    assert -1e-3 <= min(widths) and max(widths) <= 0.085, (min(widths), max(widths))
    assert overshoot <= 0.02, overshoot
    print(mode, f"width {min(widths) * 1e3:.3f} .. {max(widths) * 1e3:.2f} mm, joint overshoot {overshoot:.4f} rad")
