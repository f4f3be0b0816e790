"""Bad input gets a typed error naming the value, or the documented clipping (issue: fuzzing)."""

import gymnasium as gym
import numpy as np
import pytest

import manip_env  # noqa: F401
from manip_env.errors import InvalidOptionError, ManipEnvError
from planners import FS, JT, OT, ST, Config, ManipulationModelling
from planners.errors import InvalidArgumentError

REACH = "manip_env/PandaReach-v0"


@pytest.mark.parametrize("kwargs, named", [(dict(control_freq=1e-6), "control_freq"),
                                           (dict(control_freq=1e6), "control_freq"),
                                           (dict(physics_dt=0.1), "physics_dt")])
def test_step_rate_options_are_bounded(kwargs, named):
    with pytest.raises(InvalidOptionError, match=named):
        gym.make(REACH, **kwargs)


def test_human_rendering_without_a_display_raises(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(InvalidOptionError, match="rgb_array"):
        gym.make(REACH, render_mode="human")


def test_huge_finite_actions_are_clipped_and_odd_shapes_refused():
    env = gym.make(REACH, control_mode="joint_delta").unwrapped
    env.reset(seed=0)
    env.step(np.full(7, 1e308))  # clipped, not an overflow
    env.step(np.zeros((1, 7)))  # one batched action is fine
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((7, 1)))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([0, 0, np.nan, 0, 0, 0, 0]))


def test_zero_quaternion_is_refused():
    C = Config()
    with pytest.raises(InvalidArgumentError, match="zero norm"):
        C.add_frame("f").set_quaternion([0, 0, 0, 0])


def test_nan_in_a_problem_is_never_feasible():
    C = Config()
    C.add_frame("base")
    C.add_frame("arm", "base").set_joint(JT.transX).set_shape(ST.sphere, size=[0.05])
    M = ManipulationModelling()
    M.setup_inverse_kinematics(C)
    try:
        M.komo.add_objective([], FS.position, ["arm"], OT.eq, [1e1], [np.nan, 0.0, 0.0])
    except InvalidArgumentError:
        return  # refused where it enters: as good
    M.solve()
    assert not M.feasible


def test_policy_settings_file_must_exist_and_defaults_are_packaged():
    from manip_env.policies.planner import DEFAULT_CONFIG, PlannerPolicyConfig

    assert DEFAULT_CONFIG.is_file() and "manip_env" in DEFAULT_CONFIG.parts
    with pytest.raises(ManipEnvError, match="does not exist"):
        PlannerPolicyConfig.from_yaml("no/such/file.yaml")


def test_config_takes_an_mjmodel_mjcf_text_or_a_path():
    """Config.add_mjcf: the same frames from a compiled model, its XML text and its file; copies
    share the model (IK works on it without loading files); bad sources name what is expected."""
    import mujoco

    from manip_env import scene_path
    from planners import Config

    path = scene_path("panda_single")
    text = open(path).read()
    configs = [Config().add_mjcf(src) for src in (mujoco.MjModel.from_xml_path(path), text, path)]
    names = configs[0].get_frame_names()
    assert len(names) > 20 and all(c.get_frame_names() == names for c in configs)
    np.testing.assert_allclose(configs[1].get_frame("l_gripper").get_position(),
                               configs[2].get_frame("l_gripper").get_position())
    assert configs[1].copy().mjcf_models[0] is configs[1].mjcf_models[0]
    with pytest.raises(InvalidArgumentError, match="does not compile"):
        Config().add_mjcf("<mujoco><worldbody><geom type='nonsense'/></worldbody></mujoco>")
    with pytest.raises(InvalidArgumentError, match="expected an MjModel"):
        Config().add_mjcf(42)


def test_scene_path_is_a_str_mujoco_loads():
    import mujoco

    from manip_env import scene_path

    path = scene_path("panda_single")
    assert isinstance(path, str)
    mujoco.MjModel.from_xml_path(path)
    mujoco.MjSpec.from_file(path)


@pytest.mark.parametrize("kwargs, named", [
    (dict(obstacle_xy=(np.nan, 0.25)), "obstacle_xy"), (dict(obstacle_xy=(20, 0.25)), "obstacle_xy"),
    (dict(obstacle_size=(1, 2)), "obstacle_size"), (dict(min_goal_distance=5), "min_goal_distance"),
    (dict(min_goal_distance=0.3, max_goal_distance=0.2), "max_goal_distance"),
    (dict(object_yaw_range=(np.nan, 1)), "object_yaw_range"), (dict(object_low=(-100, -100)), "object_low")])
def test_task_options_are_validated(kwargs, named):
    with pytest.raises(InvalidOptionError, match=named):
        gym.make("manip_env/PandaPickAndPlaceObstacle-v0", **kwargs)


def test_path_finder_and_ik_refuse_bad_numbers():
    from manip_env import scene_path
    from planners.motion.ik import solve_ik
    from planners.motion.rrt import PathFinder

    C = Config()
    C.add_file(scene_path("panda_single"))
    q = C.get_joint_state()
    for kwargs in (dict(step=-1), dict(step=0), dict(max_time=np.nan), dict(margin=-0.1)):
        with pytest.raises(InvalidArgumentError, match=next(iter(kwargs))):
            PathFinder(C, q, q, **kwargs)
    with pytest.raises(InvalidArgumentError, match="position"):
        solve_ik(C, "l_gripper", [np.nan, 0.0, 1.0])


def test_a_physics_error_after_unpickling_restores_the_last_good_state():
    import pickle

    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode="joint_delta").unwrapped
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.full(8, 0.5))
    q = env.data.qpos[:7].copy()
    copy = pickle.loads(pickle.dumps(env))
    copy.data.qvel[:] = np.nan  # a blow-up in the next step
    _, _, _, truncated, info = copy.step(np.zeros(8))
    assert truncated and "physics_error" in info
    np.testing.assert_allclose(copy.data.qpos[:7], q)  # not the all-zero state


def test_solver_options_are_validated():
    from planners.optim.nlp import SolverOptions

    SolverOptions(restarts=2, damping=0.0)
    for kwargs in (dict(stop_tolerance=-1), dict(stop_inners=0), dict(restarts=1.5), dict(mu_inc=0.5),
                   dict(damping=np.nan), dict(stop_evals="3"), dict(mu_max=1.0)):
        with pytest.raises(InvalidArgumentError, match=next(iter(kwargs))):
            SolverOptions(**kwargs)


@pytest.mark.parametrize("kwargs, named", [(dict(object_size=(1e-300, 0.05, 0.05)), "object_size"),
                                           (dict(object_size=(5.0, 5.0, 5.0)), "object_size"),
                                           (dict(object_size=("a", 1, 1)), "object_size"),
                                           (dict(obstacle_size=(1e300, 1, 1)), "obstacle_size"),
                                           (dict(object_mass=1e9), "object_mass"),
                                           (dict(object_low="xy"), "object_low")])
def test_sizes_and_masses_are_bounded(kwargs, named):
    with pytest.raises(InvalidOptionError, match=named):
        gym.make("manip_env/PandaPickAndPlaceObstacle-v0", **kwargs)


@pytest.mark.parametrize("kwargs, named", [(dict(success_threshold="0.05"), "success_threshold"),
                                           (dict(control_freq="25"), "control_freq"),
                                           (dict(width="abc"), "width"), (dict(height=2.5), "height"),
                                           (dict(physics_dt=0.01), "physics_dt"),
                                           (dict(max_ee_delta=True), "max_ee_delta"),
                                           (dict(object_size=0.05), "object_size"),
                                           (dict(render_mode=1), "render_mode")])
def test_numeric_options_refuse_strings_bools_and_unsafe_values(kwargs, named):
    with pytest.raises(InvalidOptionError, match=named):
        gym.make("manip_env/PandaPickAndPlace-v0", **kwargs)


def test_an_action_too_large_for_a_float_is_refused_with_its_shape():
    env = gym.make("manip_env/PandaPickAndPlace-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"not an array of \(4,\) numbers"):
        env.step([10**400, 0, 0, 0])


def test_planning_model_terms_refuse_wrong_shapes_and_values():
    from manip_env import scene_path

    C = Config()
    C.add_file(str(scene_path("panda_single")))
    C.add_frame("box").set_position([0, 0.3, 0.7]).set_shape(ST.ssBox, [0.05, 0.05, 0.05, 0.005]).set_contact(1)
    M = ManipulationModelling()
    M.setup_inverse_kinematics(C)
    with pytest.raises(InvalidArgumentError, match="is a ssBox"):
        M.grasp_cylinder(1.0, "l_gripper", "box", "l_palm")
    with pytest.raises(InvalidArgumentError, match="2 or 3 finite values"):
        M.target_relative_xy_position(1.0, "box", "table", [0.1])


def test_every_failed_episode_says_why(tmp_path):
    import json

    from manip_env.rollout import main

    main(["--env", "manip_env/PandaPush-v0", "--policy", "random", "--episodes", "2",
          "--summary", str(tmp_path / "s.json")])
    summary = json.loads((tmp_path / "s.json").read_text())
    failed = [e for e in summary["episodes_detail"] if not e["success"]]
    assert failed and all(e["failure"] == "episode ended, goal not reached" for e in failed)


def test_ik_far_out_of_reach_is_not_converged_rather_than_a_crash():
    from manip_env import scene_path
    from planners.motion.ik import solve_ik

    C = Config()
    C.add_file(scene_path("panda_single"))
    q, converged = solve_ik(C, "l_gripper", [0.0, 0.0, 6e7], iterations=20)
    assert not converged and np.isfinite(q).all()
