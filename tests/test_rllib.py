"""RLlib on our envs (runs in .venv-rllib: ray[rllib] pins gymnasium 1.2.2; see manip_env/learning/rllib.py)."""

import json

import gymnasium as gym
import numpy as np
import pytest

from manip_env.learning import rllib


@pytest.fixture(scope="module")
def local_ray():
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_ppo_trains_one_iteration_with_two_env_runners(local_ray, tmp_path):
    rows = rllib.train("manip_env/PandaReach-v0", 1, out=tmp_path, verbose=False, env_runners=2, batch=400,
                       minibatch=100, epochs=2, eval_episodes=2, seed=0)
    (row,) = rows
    assert row["env_steps"] >= 400
    assert row["train_return"] < 0  # dense reward: minus the distance
    assert 0.0 <= row["eval_success"] <= 1.0
    assert json.loads((tmp_path / "progress.json").read_text()) == rows
    module = rllib.load_module(tmp_path / "checkpoint")
    result = rllib.evaluate(module, "manip_env/PandaReach-v0", episodes=2)
    assert result["episodes"] == 2 and 0.0 <= result["success_rate"] <= 1.0 and result["mean_return"] < 0
    again = rllib.evaluate(module, "manip_env/PandaReach-v0", episodes=2)
    assert again == result  # greedy and seeded: the same episodes
    with pytest.raises(FileNotFoundError, match="not a checkpoint"):
        rllib.load_module(tmp_path)


def test_connector_flattens_the_dict_observation():
    env = rllib.make_env({"env_id": "manip_env/PandaReach-v0", "env_kwargs": {"reward_type": "dense"}})
    assert isinstance(env.observation_space, gym.spaces.Dict)
    connector = rllib._flatten_observations()
    connector.input_observation_space = env.observation_space
    connector.input_action_space = env.action_space
    flat = connector.observation_space
    assert flat.shape == (gym.spaces.flatdim(env.observation_space),)
    assert np.issubdtype(flat.dtype, np.floating)
    # greedy_action flattens as the connector does (gymnasium's flatten of the Dict, keys sorted).
    from ray.rllib.utils.numpy import flatten_inputs_to_1d_tensor
    from ray.rllib.utils.spaces.space_utils import get_base_struct_from_space

    obs, _ = env.reset(seed=3)
    theirs = flatten_inputs_to_1d_tensor(obs, spaces_struct=get_base_struct_from_space(env.observation_space),
                                         batch_axis=False)
    np.testing.assert_allclose(gym.spaces.flatten(env.observation_space, obs), theirs, rtol=1e-6)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="PandaNope"):
        rllib.ppo_config("manip_env/PandaNope-v0")
    with pytest.raises(ValueError, match="batch=0"):
        rllib.ppo_config("manip_env/PandaReach-v0", batch=0)
