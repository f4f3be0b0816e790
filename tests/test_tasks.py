"""A task is one unit: a toy task with two objects and a two-point goal, defined and registered in
this file alone, runs through the env, the batched vector env and Gymnasium's check_env."""

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import manip_env
from manip_env.errors import ManipEnvError
from manip_env.scene import ObjectSpec
from manip_env.tasks import Task, TaskConfig, TaskSample, register_task

TOY_ID = "manip_env/ToyTwoBoxes-v0"


@dataclass(frozen=True)
class ToyConfig(TaskConfig):
    spread: float = 0.1  # [m]


class ToyTwoBoxes(Task):
    """Two boxes of different sizes; the goal: each box 5 cm higher than where it starts."""

    name = "toy_two_boxes"
    goal_size = 6

    def objects(self):
        return (ObjectSpec("box_a", "box", (0.04, 0.04, 0.04)),
                ObjectSpec("box_b", "box", (0.06, 0.05, 0.03), rgba=(0.2, 0.4, 0.9, 1.0)))

    def obstacles(self):
        return (ObjectSpec("post", "box", (0.03, 0.03, 0.1), pos=(0.3, 0.3, 0.7)),)

    def sample(self, rng):
        a, qa = self.sample_object_xy_quat(rng, (-0.2, 0.1), (-0.1, 0.2), (0, 0), self.objects()[0])
        b, qb = self.sample_object_xy_quat(rng, (0.1, 0.1), (0.2, 0.2), (0, 0), self.objects()[1])
        up = np.array([0.0, 0.0, 0.05])
        return TaskSample(np.concatenate([a + up, b + up]), objects={"box_a": (a, qa), "box_b": (b, qb)},
                          obstacles={"post": np.array([0.3, 0.35, 0.7])})

    def achieved_goal(self, tcp_pos, object_pos):
        return np.concatenate([object_pos["box_a"], object_pos["box_b"]])

    def goal_distance(self, achieved, desired):
        diff = (np.asarray(achieved) - np.asarray(desired)).reshape(np.shape(achieved)[:-1] + (2, 3))
        return np.linalg.norm(diff, axis=-1).max(axis=-1)


@pytest.fixture(autouse=True, scope="module")
def toy_registered():
    """The toy task registered for this module's tests, then removed (other tests iterate the ids)."""
    from manip_env.tasks import TASKS

    register_task(ToyTwoBoxes, ToyConfig, env_id=TOY_ID, max_episode_steps=20)
    yield
    del manip_env.ENV_IDS[TOY_ID], TASKS[ToyTwoBoxes.name], gym.registry[TOY_ID]


def test_a_task_defined_elsewhere_registers_and_passes_check_env():
    assert TOY_ID in manip_env.ENV_IDS
    env = gym.make(TOY_ID, spread=0.2)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    u = env.unwrapped
    assert obs["desired_goal"].shape == (6,) and obs["observation"].shape == (22 + 2 * 19 + 6,)
    a, b, post = u.layout.objects["box_a"], u.layout.objects["box_b"], u.layout.obstacles["post"]
    o = obs["observation"]
    np.testing.assert_allclose(o[a.pos], obs["achieved_goal"][:3])
    np.testing.assert_allclose(o[b.pos], obs["achieved_goal"][3:])
    np.testing.assert_allclose(o[b.extents], [0.06, 0.05, 0.03])
    np.testing.assert_allclose(o[post.pos], [0.3, 0.35, 0.7])
    np.testing.assert_allclose(u.model.site_pos[u.model.site("goal1").id], obs["desired_goal"][3:])
    # the goal distance is the farther box's: each starts 5 cm below its goal
    assert info["goal_distance"] == pytest.approx(0.05, abs=1e-6) and not info["is_success"]
    for _ in range(3):
        obs, reward, _, _, info = env.step(env.action_space.sample())
    assert reward == -1.0


def test_the_toy_task_in_the_vector_env_equals_single_envs():
    envs = gym.make_vec(TOY_ID, num_envs=2, vectorization_mode="vector_entry_point")
    singles = [gym.make(TOY_ID) for _ in range(2)]
    obs, _ = envs.reset(seed=3)
    for i, e in enumerate(singles):
        o, _ = e.reset(seed=3 + i)
        np.testing.assert_array_equal(obs["observation"][i], o["observation"])
    actions = np.stack([envs.single_action_space.sample() for _ in range(2)])
    obs, rewards, *_ = envs.step(actions)
    for i, e in enumerate(singles):
        o, r, *_ = e.step(actions[i])
        np.testing.assert_array_equal(obs["observation"][i], o["observation"])
        assert rewards[i] == r
    # compute_reward over a batch of goals, as HER asks for it
    achieved = np.zeros((4, 6))
    desired = np.zeros((4, 6))
    desired[1, 5] = 0.2  # the second box 20 cm off: not a success
    np.testing.assert_array_equal(envs.unwrapped.compute_reward(achieved, desired, {}), [0, -1, 0, 0])
    envs.close()


def test_register_task_refuses_what_it_cannot_use():
    with pytest.raises(ManipEnvError, match="Task subclass"):
        register_task(int, ToyConfig, env_id="manip_env/Bad-v0", max_episode_steps=10)

    class Other(Task):
        name = "toy_two_boxes"

    with pytest.raises(ManipEnvError, match="registered already"):
        register_task(Other, ToyConfig, env_id="manip_env/Bad-v0", max_episode_steps=10)


def test_nan_goals_are_no_success_reward():
    env = gym.make("manip_env/PandaPickAndPlace-v0")
    achieved = np.array([[np.nan, 0.0, 0.0], [0.0, 0.0, 0.0]])
    desired = np.zeros((2, 3))
    np.testing.assert_array_equal(env.unwrapped.compute_reward(achieved, desired, {}), [-1.0, 0.0])
