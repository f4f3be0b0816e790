"""PandaStack-v0: boxes stacked into a tower at a goal; its reward, success and batched
compute_reward; the planner stacks (two pick-and-place phases, place_box on the lower box) and its
ee_delta labels are a function of the state."""

import gymnasium as gym
import numpy as np
import pytest
from episodes import run_episode
from gymnasium.utils.env_checker import check_env

from manip_env.errors import InvalidOptionError
from manip_env.policies import PlannerPolicy

STACK = "manip_env/PandaStack-v0"


def test_stack_env_spaces_goals_and_check_env():
    env = gym.make(STACK)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    u = env.unwrapped
    assert list(u.layout.objects) == ["object1", "object2"]
    assert obs["desired_goal"].shape == (6,) and obs["observation"].shape == (22 + 2 * 19,)
    g = obs["desired_goal"].reshape(2, 3)
    np.testing.assert_allclose(g[0, :2], g[1, :2])  # one tower
    np.testing.assert_allclose(g[1, 2] - g[0, 2], 0.05, rtol=1e-6)  # the second box one box height above the first (float32)
    for i, name in enumerate(u.layout.objects):
        np.testing.assert_allclose(obs["achieved_goal"][3 * i:3 * i + 3], obs["observation"][u.layout.objects[name].pos])
        np.testing.assert_allclose(u.data.site_xpos[u._goal_sites[i]], g[i])
    xy = [obs["observation"][sl.xy] for sl in u.layout.objects.values()] + [g[0, :2]]
    assert min(np.linalg.norm(a - b) for i, a in enumerate(xy) for b in xy[i + 1:]) >= 0.1  # apart at reset
    assert not info["is_success"]


def test_stack_success_and_compute_reward_over_batches():
    env = gym.make(STACK, reward_type="sparse")
    u = env.unwrapped
    obs, _ = env.reset(seed=0)
    desired = np.tile(obs["desired_goal"], (4, 1))
    achieved = desired.copy()
    achieved[1, 3:] += [0.0, 0.0, 0.049]  # the upper box 4.9 cm above its place: still within the threshold
    achieved[2, 3:] += [0.06, 0.0, -0.05]  # the upper box beside the tower on the table: not stacked
    achieved[3, :3] += [0.0, 0.07, 0.0]  # the lower box off its place
    np.testing.assert_array_equal(u.compute_reward(achieved, desired, {}), [0.0, 0.0, -1.0, -1.0])
    np.testing.assert_allclose(u.task.goal_distance(achieved, desired), [0.0, 0.049, np.hypot(0.06, 0.05), 0.07],
                               atol=1e-6)
    for i in range(4):  # batched and one by one agree
        assert u.compute_reward(achieved[i], desired[i], {}) == u.compute_reward(achieved, desired, {})[i]
    dense = gym.make(STACK, reward_type="dense").unwrapped
    np.testing.assert_allclose(dense.compute_reward(achieved, desired, {}), -u.task.goal_distance(achieved, desired))


def test_stack_options_are_checked():
    with pytest.raises(InvalidOptionError, match="n_objects"):
        gym.make(STACK, n_objects=6)
    with pytest.raises(InvalidOptionError, match="object_shape"):
        gym.make(STACK, object_shape="capsule")
    env = gym.make(STACK, n_objects=3)
    obs, _ = env.reset(seed=1)
    assert obs["desired_goal"].shape == (9,) and list(env.unwrapped.layout.objects)[-1] == "object3"


@pytest.mark.parametrize("mode", ["joint_pos", "ee_delta"])
def test_planner_stacks_two_boxes(mode):
    env = gym.make(STACK, control_mode=mode)
    policy = PlannerPolicy(env)
    results = [run_episode(env, policy, seed)["is_success"] for seed in (21, 22)]
    assert all(results), policy.diag
    u = env.unwrapped
    o = u.state_observation()["observation"]
    lower, upper = (o[sl.pos] for sl in u.layout.objects.values())
    assert np.linalg.norm((upper - lower)[:2]) < 0.02 and upper[2] - lower[2] == pytest.approx(0.05, abs=0.005)


def test_planner_stacks_three_boxes():
    env = gym.make(STACK, control_mode="joint_pos", n_objects=3, max_episode_steps=300)
    policy = PlannerPolicy(env)
    assert run_episode(env, policy, 23)["is_success"], policy.diag


def test_stack_ee_delta_labels_are_a_function_of_the_state():
    """A second expert, asked only at every seventh state of the first one's stacking episode
    (and where the first one plans, so that both follow the same plans), gives the same labels:
    which box is next and its phase are read from the state, not from counters."""
    env = gym.make(STACK, control_mode="ee_delta")
    a, b = PlannerPolicy(env), PlannerPolicy(env)
    obs, _ = env.reset(seed=24)
    a.reset(), b.reset()
    boxes, asked = set(), 0
    for t in range(150):
        plans = [id(tracker.paths) for tracker in a.strategy.trackers]
        action = a.expert_action(obs)
        boxes.add(a.strategy.index)
        planned = plans != [id(tracker.paths) for tracker in a.strategy.trackers]
        if t % 7 == 0 or planned:
            np.testing.assert_allclose(b.expert_action(obs), action, atol=1e-6, err_msg=f"step {t}")
            asked += 1
        obs, _, _, _, info = env.step(action)
    assert boxes == {0, 1} and info["is_success"] and asked < 40
