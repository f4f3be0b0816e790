"""A bounded hypothesis fuzz suite of the env and planner APIs: any input either works (finite
observations, the documented clipping) or raises one of our typed errors naming the value; never
a crash inside MuJoCo or numpy, never a hang (each example is small; the suite takes ~1 min)."""

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import manip_env  # noqa: F401
from manip_env.errors import ManipEnvError
from planners import Config
from planners.errors import PlannerError
from planners.optim.nlp import SolverOptions

FUZZ = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
TYPED = (ManipEnvError, PlannerError)
ANY_FLOAT = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6))
NUMBERS = st.one_of(ANY_FLOAT, st.text(max_size=3), st.none(), st.booleans())
ENV_IDS = sorted(manip_env.ENV_IDS)


def _assert_finite(obs: dict) -> None:
    for key, value in obs.items():
        assert np.isfinite(value).all(), key


@FUZZ
@given(env_id=st.sampled_from(ENV_IDS), option=st.sampled_from(
    ["control_freq", "physics_dt", "max_joint_delta", "max_ee_delta", "success_threshold", "object_mass",
     "goal_in_air_prob", "min_goal_distance", "max_goal_distance"]), value=NUMBERS)
def test_scalar_options(env_id, option, value):
    try:
        env = gym.make(env_id, **{option: value})
    except (TypeError,) + TYPED as exc:  # TypeError: gymnasium refuses an unknown keyword itself
        assert option in str(exc) or isinstance(exc, TYPED), exc
        return
    obs, _ = env.reset(seed=0)
    _assert_finite(obs)
    obs, *_ = env.step(env.action_space.sample())
    _assert_finite(obs)


@FUZZ
@given(option=st.sampled_from(["object_low", "object_high", "goal_low", "goal_high", "obstacle_xy",
                                "obstacle_size", "object_yaw_range", "object_size"]),
       value=st.lists(ANY_FLOAT, min_size=0, max_size=4))
def test_vector_options(option, value):
    try:
        env = gym.make("manip_env/PandaPickAndPlaceObstacle-v0", **{option: value})
    except TYPED as exc:
        assert option in str(exc), exc
        return
    obs, _ = env.reset(seed=1)
    _assert_finite(obs)


@FUZZ
@given(mode=st.sampled_from(["joint_pos", "joint_delta", "ee_delta"]),
       action=st.lists(ANY_FLOAT, min_size=1, max_size=9))
def test_actions(mode, action):
    env = gym.make("manip_env/PandaPickAndPlace-v0", control_mode=mode)
    env.reset(seed=0)
    a = np.asarray(action, dtype=float)
    try:
        obs, *_ = env.step(a)
    except ValueError as exc:  # the documented refusals: wrong shape, NaN or inf
        assert "shape" in str(exc) or "finite" in str(exc), exc
        return
    assert a.shape == env.action_space.shape
    _assert_finite(obs)


@FUZZ
@given(values=st.lists(ANY_FLOAT, min_size=0, max_size=5),
       setter=st.sampled_from(["set_position", "set_quaternion", "set_joint_state", "set_relative_position"]))
def test_frame_setters(values, setter):
    C = Config()
    f = C.add_frame("box").set_shape(manip_env_box(), size=[0.05, 0.05, 0.05, 0.005])
    try:
        getattr(f if setter != "set_joint_state" else C, setter)(values)
    except TYPED + (IndexError,) as exc:
        assert not isinstance(exc, IndexError) or setter == "set_joint_state", exc
        return
    assert np.isfinite(f.get_position()).all() and np.isfinite(f.get_quaternion()).all()


def manip_env_box():
    from planners import ST

    return ST.ssBox


@FUZZ
@given(field=st.sampled_from(["damping", "stop_tolerance", "lambda_max", "stop_inners", "stop_evals", "mu_init",
                              "mu_inc", "mu_max", "max_step", "stop_outers", "stop_stall", "restarts",
                              "restart_noise"]),
       value=NUMBERS)
def test_solver_options(field, value):
    try:
        SolverOptions(**{field: value})
    except PlannerError as exc:
        assert field in str(exc)


@pytest.fixture(scope="module")
def panda():
    from manip_env import scene_path

    C = Config()
    C.add_file(scene_path("panda_single"))
    return C


@FUZZ
@given(target=st.lists(ANY_FLOAT, min_size=0, max_size=4))
def test_ik_targets(panda, target):
    from planners.motion.ik import solve_ik

    try:
        q, _ = solve_ik(panda, "l_gripper", target, iterations=20)
    except TYPED as exc:
        assert "position" in str(exc), exc
        return
    assert np.isfinite(q).all()


@FUZZ
@given(kwargs=st.fixed_dictionaries({}, optional={"step": ANY_FLOAT, "max_time": ANY_FLOAT, "margin": ANY_FLOAT,
                                                  "tolerance": ANY_FLOAT}))
def test_path_finder_options(panda, kwargs):
    from planners.motion.rrt import PathFinder

    q = panda.get_joint_state()
    kwargs = {k: v for k, v in kwargs.items() if k != "max_time" or not (isinstance(v, (int, float)) and v > 1)}
    try:
        path = PathFinder(panda, q, q, **kwargs).solve()
    except TYPED as exc:
        assert any(k in str(exc) for k in kwargs) or "collision" in str(exc) or "path" in str(exc), exc
        return
    assert np.isfinite(path).all()
