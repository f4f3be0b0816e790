import gymnasium as gym
import pytest

sb3 = pytest.importorskip("stable_baselines3", reason="the [rl] extra is not installed")


def test_sb3_check_env_without_warnings(recwarn):
    from stable_baselines3.common.env_checker import check_env

    # SB3's checker reads compute_reward off the env itself, which Gymnasium 1.x wrappers do not forward
    env = gym.make("manip_env/PandaPickAndPlace-v0").unwrapped
    check_env(env, warn=True)
    assert not recwarn.list, [str(w.message) for w in recwarn]


def test_sac_her_smoke(tmp_path):
    from stable_baselines3 import SAC, HerReplayBuffer

    env = gym.make("manip_env/PandaPickAndPlace-v0")
    model = SAC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
                learning_starts=200, batch_size=64, policy_kwargs=dict(net_arch=[64, 64]), seed=0, verbose=0)
    model.learn(total_timesteps=1000)
    model.save(tmp_path / "sac")
    loaded = SAC.load(tmp_path / "sac", env=env)
    obs, _ = env.reset(seed=0)
    action, _ = loaded.predict(obs, deterministic=True)
    assert env.action_space.contains(action)
