import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import manip_env  # noqa: F401
from manip_env.errors import InvalidOptionError
from manip_env.vector import PandaVectorEnv

ID = "manip_env/PandaPickAndPlace-v0"


def _actions(space, n, steps, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.uniform(space.low, space.high).astype(space.dtype) for _ in range(steps)]


def _stack(obs_list):
    return {k: np.stack([o[k] for o in obs_list]) for k in obs_list[0]}


def _assert_same(batched, obs_list, where):
    for k, v in _stack(obs_list).items():
        np.testing.assert_array_equal(batched[k], v, err_msg=f"{where}: {k}")


@pytest.mark.parametrize("mode", ["joint_pos", "joint_delta", "ee_delta"])
def test_batched_env_is_bit_identical_to_separate_envs(mode):
    """NextStep autoreset over an episode boundary (limit 6 steps), seeds S + i, two threads."""
    n, limit = 3, 6
    venv = gym.make_vec(ID, num_envs=n, vectorization_mode="vector_entry_point", control_mode=mode,
                        max_episode_steps=limit, num_threads=2)
    assert isinstance(venv, PandaVectorEnv) and venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    envs = [gym.make(ID, control_mode=mode, max_episode_steps=limit) for _ in range(n)]
    obs, _ = venv.reset(seed=11)
    _assert_same(obs, [e.reset(seed=11 + i)[0] for i, e in enumerate(envs)], "reset")
    assert venv.observation_space.contains(obs)
    ended = np.zeros(n, dtype=bool)
    for t, a in enumerate(_actions(venv.action_space, n, 2 * limit + 2)):
        obs, reward, terminated, truncated, info = venv.step(a)
        singles = []
        for i, e in enumerate(envs):
            if ended[i]:  # the step after an episode's end resets it
                singles.append(e.reset()[0])
                assert reward[i] == 0 and not truncated[i]
                continue
            o, r, te, tr, inf = e.step(a[i])
            singles.append(o)
            assert (r, te, tr) == (reward[i], terminated[i], truncated[i]), (t, i)
            assert inf["is_success"] == info["is_success"][i]
        _assert_same(obs, singles, f"step {t}")
        ended = terminated | truncated
    assert venv.unwrapped.num_threads == 2
    venv.close()


def test_same_step_autoreset_reports_the_final_observation():
    venv = PandaVectorEnv(2, max_episode_steps=3, autoreset_mode="SameStep", task="reach")
    single = gym.make("manip_env/PandaReach-v0", max_episode_steps=3)
    venv.reset(seed=4)
    single.reset(seed=4)
    for a in _actions(venv.action_space, 2, 3):
        obs, _, _, truncated, info = venv.step(a)
        last, *_ = single.step(a[0])
    assert truncated.all() and info["_final_obs"].all()
    np.testing.assert_array_equal(info["final_obs"][0]["observation"], last["observation"])
    np.testing.assert_array_equal(obs["observation"][0], single.reset()[0]["observation"])  # reset at once


def test_disabled_autoreset_and_reset_mask():
    venv = PandaVectorEnv(2, max_episode_steps=2, autoreset_mode=AutoresetMode.DISABLED, task="reach")
    venv.reset(seed=0)
    for a in _actions(venv.action_space, 2, 2):
        venv.step(a)
    with pytest.raises(gym.error.ResetNeeded, match="reset_mask"):
        venv.step(venv.action_space.sample())
    venv.reset(seed=[5, None], options={"reset_mask": np.array([True, False])})
    with pytest.raises(gym.error.ResetNeeded):
        venv.step(venv.action_space.sample())
    venv.reset(options={"reset_mask": np.array([False, True])})
    venv.step(venv.action_space.sample())


def test_batched_compute_reward_matches_each_env():
    venv = PandaVectorEnv(2, task="push", reward_type="dense")
    obs, _ = venv.reset(seed=3)
    single = venv.envs[1]
    np.testing.assert_array_equal(venv.compute_reward(obs["achieved_goal"], obs["desired_goal"], {}),
                                  [single.compute_reward(obs["achieved_goal"][i], obs["desired_goal"][i], {})
                                   for i in range(2)])


def test_bad_arguments_name_the_value():
    with pytest.raises(InvalidOptionError, match="num_envs"):
        PandaVectorEnv(0)
    with pytest.raises(InvalidOptionError, match="autoreset_mode"):
        PandaVectorEnv(1, autoreset_mode="sometimes")
    with pytest.raises(InvalidOptionError, match="render_mode"):
        PandaVectorEnv(1, render_mode="human")
    with pytest.raises(InvalidOptionError, match="control_mode"):
        PandaVectorEnv(1, control_mode="torque")
    venv = PandaVectorEnv(2, task="reach")
    with pytest.raises(gym.error.ResetNeeded, match="reset"):  # as a single env refuses
        venv.step(np.zeros((2, 3)))
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3,\); 2 envs expect \(2, 3\)"):
        venv.step(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        venv.step(np.full((2, 3), np.nan))


def test_sb3_trains_sac_her_on_the_batched_env():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import SAC, HerReplayBuffer
    from stable_baselines3.common.vec_env import DummyVecEnv

    from manip_env.learning.sb3_vec import make_sb3_vec_env

    env = make_sb3_vec_env("manip_env/PandaReach-v0", 2, seed=0)
    ref = DummyVecEnv([lambda: gym.make("manip_env/PandaReach-v0") for _ in range(2)])
    ref.seed(0)
    first = ref.reset()
    _assert_same(env.reset(), [{k: v[i] for k, v in first.items()} for i in range(2)], "reset")
    for t, a in enumerate(_actions(env.action_space, 2, 50, seed=1)):
        a = np.stack([a, a])
        obs, rew, done, infos = env.step(a)
        obs_r, rew_r, done_r, infos_r = ref.step(a)
        _assert_same(obs, [{k: v[i] for k, v in obs_r.items()} for i in range(2)], f"step {t}")
        np.testing.assert_array_equal(done, done_r)
        np.testing.assert_allclose(rew, rew_r)
    assert done.all() and infos[0]["TimeLimit.truncated"]  # Reach's 50-step limit
    np.testing.assert_array_equal(infos[0]["terminal_observation"]["observation"],
                                  infos_r[0]["terminal_observation"]["observation"])
    model = SAC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer, learning_starts=100, seed=0,
                batch_size=64, policy_kwargs={"net_arch": [32, 32]})
    model.learn(300)
    assert model.num_timesteps >= 300 and model.replay_buffer.size() > 0


@pytest.mark.parametrize("seed", [1.5, True, -1, [0, 1, 2], "0"])
def test_reset_refuses_seeds_that_are_not_seeds(seed):
    envs = PandaVectorEnv(2)
    with pytest.raises(InvalidOptionError, match="seed"):
        envs.reset(seed=seed)
    with pytest.raises(InvalidOptionError, match="options"):
        envs.reset(seed=0, options=[1])
    envs.reset(seed=[3, None])  # a list of seeds or None


def test_more_envs_than_memory_holds_are_refused():
    with pytest.raises(InvalidOptionError, match="num_envs"):
        PandaVectorEnv(10**9)


def test_compute_reward_refuses_goals_of_the_wrong_size():
    env = gym.make("manip_env/PandaPick-v0").unwrapped
    assert env.compute_reward(np.zeros((5, 3)), np.zeros(3), {}).shape == (5,)
    with pytest.raises(ValueError, match="3 entries"):
        env.compute_reward(np.zeros(2), np.zeros(3), {})


def test_a_non_finite_action_names_its_env_and_moves_no_env():
    envs = PandaVectorEnv(3)
    envs.reset(seed=0)
    before = [e.data.qpos.copy() for e in envs.envs]
    actions = np.zeros((3, 4))
    actions[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"env \[2\] have non-finite entries \[1\]"):
        envs.step(actions)
    assert all(np.array_equal(b, e.data.qpos) for b, e in zip(before, envs.envs))
