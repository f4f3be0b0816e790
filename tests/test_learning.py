"""Learning paths on tiny budgets: they run end to end and save loadable models (results belong
to scripts/bench_learning.py)."""

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from episodes import run_episode

import manip_env  # noqa: F401
from manip_env.errors import InvalidOptionError, ManipEnvError
from manip_env.learning.residual import ResidualPlannerWrapper
from manip_env.policies import PlannerPolicy

ROOT = Path(__file__).resolve().parents[1]
PNP = "manip_env/PandaPickAndPlace-v0"


@pytest.fixture
def minari_path(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path / "minari"


def test_zoo_trains_with_our_config_and_enjoy_loads_it(tmp_path):
    logs = tmp_path / "logs"
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", "tqc", "--env", "manip_env/PandaPush-v0",
           "--gym-packages", "manip_env", "--conf-file", str(ROOT / "configs/rl/tqc.yml"), "-n", "300",
           "--eval-freq", "-1", "-f", str(logs), "--hyperparams", "learning_starts:100", "batch_size:64"]
    subprocess.run(cmd, check=True, capture_output=True, cwd=tmp_path, timeout=300)
    assert list(logs.glob("tqc/manip_env-PandaPush-v0_1/*.zip"))
    enjoy = [sys.executable, "-m", "rl_zoo3.enjoy", "--algo", "tqc", "--env", "manip_env/PandaPush-v0",
             "--gym-packages", "manip_env", "-f", str(logs), "-n", "50", "--no-render"]
    subprocess.run(enjoy, check=True, capture_output=True, cwd=tmp_path, timeout=300)


def test_zoo_optuna_tuning_runs_on_our_config(tmp_path):
    """rl-zoo3's -optimize (Optuna) with our config: two trials, and its report written."""
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", "sac", "--env", "manip_env/PandaReach-v0",
           "--gym-packages", "manip_env", "--conf-file", str(ROOT / "configs/rl/sac.yml"), "-optimize",
           "--n-trials", "2", "--n-jobs", "1", "--n-timesteps", "300", "--sampler", "random", "--pruner", "none",
           "--eval-episodes", "2", "--n-evaluations", "1", "-f", str(tmp_path / "logs")]
    subprocess.run(cmd, check=True, capture_output=True, cwd=tmp_path, timeout=300)
    report = list((tmp_path / "logs" / "sac").glob("report_manip_env-PandaReach-v0_2-trials-*.csv"))
    assert report and len(report[0].read_text().strip().splitlines()) == 3  # a header and one row per trial


@pytest.mark.parametrize("algo", ["sac", "tqc"])
def test_every_id_has_zoo_hyperparameters(algo):
    from manip_env.learning.rl import zoo_hyperparams

    for env_id in manip_env.ENV_IDS:
        hp = zoo_hyperparams(algo, env_id)
        assert hp["replay_buffer_class"].__name__ == "HerReplayBuffer" and hp["policy"] == "MultiInputPolicy"


def test_minari_dataset_round_trip_and_replay(minari_path):
    import minari

    from manip_env.learning.demos import collect, episode_metadata, replay, transitions

    collect(PNP, 2, seed=3, control_mode="ee_delta", out="test/pnp-v0", progress=False)
    ds = minari.load_dataset("test/pnp-v0")
    assert ds.total_episodes == 2 and ds.total_steps == 200
    meta = episode_metadata(ds)
    assert [m["seed"] for m in meta] == [3, 4] and all("planning_time_s" in m for m in meta)
    for i, m in enumerate(meta):  # the same seed and actions give the same outcome
        assert replay(ds, i) == bool(m["success"])
    tr = transitions(ds, successful_only=False)
    assert tr["actions"].shape == (200, 4) and tr["obs"]["observation"].shape[0] == 200
    np.testing.assert_array_equal(tr["obs"]["observation"][1], tr["next_obs"]["observation"][0])


def test_demonstrations_resume_from_their_journal(minari_path, tmp_path, monkeypatch):
    """An interrupted recording resumes: the episodes in the journal are not recorded again, and the
    dataset equals one recorded in a single go."""
    import minari

    from manip_env.errors import ManipEnvError
    from manip_env.learning import demos

    journal = tmp_path / "journal"
    demos.collect(PNP, 3, seed=20, out="test/pnp-whole-v0", progress=False)
    demos.collect(PNP, 2, seed=20, out="test/pnp-part-v0", progress=False, journal=journal)  # "interrupted"
    recorded = []
    original = demos.record_episode
    monkeypatch.setattr(demos, "record_episode", lambda seed: recorded.append(seed) or original(seed))
    demos.collect(PNP, 3, seed=20, out="test/pnp-resumed-v0", progress=False, journal=journal)
    assert recorded == [22] and sorted(p.name for p in journal.glob("seed_*.pkl")) == [
        "seed_20.pkl", "seed_21.pkl", "seed_22.pkl"]
    whole, resumed = minari.load_dataset("test/pnp-whole-v0"), minari.load_dataset("test/pnp-resumed-v0")
    for a, b in zip(whole.iterate_episodes(), resumed.iterate_episodes()):
        np.testing.assert_array_equal(a.actions, b.actions)
        np.testing.assert_array_equal(a.observations["observation"], b.observations["observation"])
    with pytest.raises(ManipEnvError, match="other settings"):
        demos.collect(PNP, 3, seed=20, out="test/pnp-other-v0", progress=False, journal=journal, action_noise=0.1)


def test_noisy_demonstrations_keep_the_experts_labels(minari_path):
    """DART: the env executes the expert's action plus noise; the dataset keeps both, and replaying
    the executed actions reproduces each outcome."""
    import minari

    from manip_env.learning.demos import collect, episode_metadata, replay, transitions

    collect(PNP, 2, seed=7, control_mode="ee_delta", out="test/pnp-noisy-v0", progress=False, action_noise=0.15)
    ds = minari.load_dataset("test/pnp-noisy-v0")
    tr = transitions(ds, successful_only=False)
    arm = tr["actions"][:, :3] - tr["labels"][:, :3]
    assert 0.05 < arm.std() < 0.3  # the executed actions are the labels plus noise
    np.testing.assert_array_equal(tr["actions"][:, 3], tr["labels"][:, 3])  # the gripper is not perturbed
    for i, m in enumerate(episode_metadata(ds)):
        assert replay(ds, i) == bool(m["success"])


def test_residual_wrapper_passes_check_env_and_zero_residual_is_the_planner():
    from gymnasium.utils.env_checker import check_env

    env = ResidualPlannerWrapper(gym.make(PNP, control_mode="ee_delta"))
    check_env(env, skip_render_check=True)
    plain = gym.make(PNP, control_mode="ee_delta")
    policy = PlannerPolicy(plain)
    for seed in (11, 12):
        expected = run_episode(plain, policy, seed)
        obs, _ = env.reset(seed=seed)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(np.zeros(4, np.float32))
            done = terminated or truncated
        assert info["is_success"] == expected["is_success"]
        assert info["goal_distance"] == pytest.approx(expected["goal_distance"], abs=1e-9)
    r = env.compute_reward(np.zeros((5, 3)), np.ones((5, 3)), None)
    assert r.shape == (5,)
    with pytest.raises(InvalidOptionError, match="ee_delta"):
        ResidualPlannerWrapper(gym.make(PNP, control_mode="joint_pos"))


def test_residual_wrapper_can_show_the_planners_action():
    from gymnasium.utils.env_checker import check_env

    env = ResidualPlannerWrapper(gym.make(PNP, control_mode="ee_delta"), observe_planner_action=True)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    assert obs["observation"].shape == (env.unwrapped.observation_space["observation"].shape[0] + 4,)
    for _ in range(3):
        shown = obs["observation"][-4:].copy()
        obs, _, _, _, info = env.step(np.zeros(4, np.float32))
        np.testing.assert_array_equal(info["planner_action"], shown)  # the action shown is the one applied


@pytest.mark.parametrize("method", ["bc", "sac_demos", "dagger", "residual"])
def test_training_methods_run_and_save_loadable_models(method, tmp_path, minari_path):
    from manip_env.learning.train import load_policy, train

    extra = {"select_episodes": 1, "bc_minutes": 0.1} if method == "sac_demos" else {}
    log = train(method, PNP, "ee_delta", seed=0, minutes=0.4, out=tmp_path / method, demos=2, **extra)
    assert (tmp_path / method / "model.zip").exists() and log["train_s"] < 24 + 30
    env, act = load_policy(tmp_path / method / "model.zip")
    obs, _ = env.reset(seed=0)
    a = act(obs)
    assert a.shape == (4,) and np.all(np.abs(a) <= 1.0)
    if method == "residual":
        assert isinstance(env, ResidualPlannerWrapper)
    assert (tmp_path / method / "model.zip").stat().st_size < 20e6  # no replay buffer or env pickled inside


def test_critic_warmup_keeps_the_actor_still_then_lets_it_learn():
    """Residual RL's critic warm-up: the actor's weights do not move during the first updates
    (the critic's do), and move after them."""
    import torch

    from manip_env.learning.rl import algo_class, sb3_defaults, with_actor_warmup

    env = gym.make("manip_env/PandaReach-v0")
    hp = {**sb3_defaults("sac"), "learning_starts": 50}
    model = with_actor_warmup(algo_class("sac"))(hp.pop("policy"), env, seed=0, **hp)
    model.actor_warmup = 40
    model.learn(60)
    actor0 = [p.detach().clone() for p in model.actor.parameters()]
    critic0 = [p.detach().clone() for p in model.critic.parameters()]
    model.learn(20, reset_num_timesteps=False)  # about 30 updates in all: still warming up
    assert 0 < model._n_updates < 40
    assert all(torch.equal(a, b) for a, b in zip(actor0, model.actor.parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(critic0, model.critic.parameters()))
    model.learn(40, reset_num_timesteps=False)
    assert not all(torch.equal(a, b) for a, b in zip(actor0, model.actor.parameters()))


def test_standardizer_adds_the_object_and_goal_offsets():
    import torch

    from manip_env.learning.normalize import StandardizedDictExtractor, standardizer_kwargs

    env = gym.make(PNP, control_mode="ee_delta")
    obs = {k: np.stack([env.reset(seed=s)[0][k] for s in range(4)]) for k in env.observation_space.spaces}
    kw = standardizer_kwargs(obs)["features_extractor_kwargs"]
    assert kw["relative"]
    ext = StandardizedDictExtractor(env.observation_space, **kw)
    x = ext({k: torch.as_tensor(v, dtype=torch.float32) for k, v in obs.items()})
    assert x.shape == (4, 41 + 3 + 3 + 9)
    o, g = obs["observation"], obs["desired_goal"]
    rel = x[:, -9:].numpy() * np.array(kw["std"]["relative"]) + np.array(kw["mean"]["relative"])
    np.testing.assert_allclose(rel[:, :3], o[:, 22:25] - o[:, 15:18], atol=1e-5)
    np.testing.assert_allclose(rel[:, 3:6], g - o[:, 22:25], atol=1e-5)


def test_q_filtered_bc_loss_pulls_the_actor_towards_the_demonstrations():
    """DemoSAC: with the behaviour-cloning loss, the actor's actions at demonstration states move
    towards the demonstrated ones; the Q-filter's share of kept demonstrations is logged."""
    import torch

    from manip_env.learning.qfilter import DemoSAC
    from manip_env.learning.rl import sb3_defaults

    env = gym.make("manip_env/PandaReach-v0")
    obs = {k: np.stack([env.reset(seed=s)[0][k] for s in range(64)]) for k in env.observation_space.spaces}
    demo = np.clip((obs["desired_goal"] - obs["observation"][:, :3]) / 0.05, -1, 1).astype(np.float32)  # towards the goal
    demo_obs = {k: torch.as_tensor(v, dtype=torch.float32) for k, v in obs.items()}
    errors = {}
    for weight in (0.0, 10.0):
        hp = dict(sb3_defaults("sac"), learning_starts=50)
        model = DemoSAC(hp.pop("policy"), env, seed=0, **hp)
        model.set_demonstrations(obs, demo, bc_weight=weight, batch_size=64)

        def error() -> float:
            with torch.no_grad():
                return float(((model.actor(demo_obs, deterministic=True).numpy() - demo) ** 2).mean())

        before = error()
        model.learn(250)
        errors[weight] = error()
    assert errors[10.0] < 0.6 * before and errors[10.0] < 0.6 * errors[0.0]
    kept = model.logger.name_to_value.get("train/q_filter_kept")
    assert kept is not None and 0.0 <= kept <= 1.0


def test_without_the_q_filter_every_demonstration_keeps_its_loss():
    from manip_env.learning.qfilter import DemoSAC
    from manip_env.learning.rl import sb3_defaults

    env = gym.make("manip_env/PandaReach-v0")
    obs = {k: np.stack([env.reset(seed=s)[0][k] for s in range(16)]) for k in env.observation_space.spaces}
    hp = dict(sb3_defaults("sac"), learning_starts=50)
    model = DemoSAC(hp.pop("policy"), env, seed=0, **hp)
    model.set_demonstrations(obs, np.zeros((16,) + env.action_space.shape, np.float32), batch_size=16)
    model.q_filter = False
    model.learn(80)
    assert model.logger.name_to_value["train/q_filter_kept"] == 1.0


def test_the_behaviour_cloned_actor_explores_with_a_small_std():
    import torch

    from manip_env.learning.methods.sac_demos import explore_near
    from manip_env.learning.rl import make_model, sb3_defaults

    env = gym.make("manip_env/PandaReach-v0")
    model = make_model("sac", env, sb3_defaults("sac"), seed=0)
    obs = model.policy.obs_to_tensor({k: v[None] for k, v in env.reset(seed=0)[0].items()})[0]
    explore_near(model, 0.1)
    with torch.no_grad():
        _, log_std, _ = model.actor.get_action_dist_params(obs)
    np.testing.assert_allclose(log_std.numpy(), np.log(0.1), rtol=1e-6)


def test_the_exploration_std_stays_fixed_and_the_actor_learns_at_its_own_rate():
    """sac_demos' RL phase: the log-std layer keeps explore_near's std while the actor's mean learns,
    at ``actor_lr`` (the critic at SAC's rate)."""
    import torch

    from manip_env.learning.methods.sac_demos import explore_near
    from manip_env.learning.qfilter import DemoSAC
    from manip_env.learning.rl import sb3_defaults

    env = gym.make("manip_env/PandaReach-v0")
    obs = {k: np.stack([env.reset(seed=s)[0][k] for s in range(16)]) for k in env.observation_space.spaces}
    hp = dict(sb3_defaults("sac"), learning_starts=60)
    model = DemoSAC(hp.pop("policy"), env, seed=0, **hp)
    model.set_demonstrations(obs, np.zeros((16, 3), np.float32), batch_size=16)
    model.actor_lr = 1e-5
    explore_near(model, 0.1)
    log_std0 = [p.detach().clone() for p in model.actor.log_std.parameters()]
    mu0 = [p.detach().clone() for p in model.actor.mu.parameters()]
    model.learn(100)
    assert all(torch.equal(a, b) for a, b in zip(log_std0, model.actor.log_std.parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(mu0, model.actor.mu.parameters()))
    assert {g["lr"] for g in model.actor.optimizer.param_groups} == {1e-5}
    assert {g["lr"] for g in model.critic.optimizer.param_groups} == {3e-4}


def test_model_selection_keeps_the_best_policy_seen(monkeypatch):
    """BestOfEvaluations: ``restore`` puts back the policy of the highest success (the earliest of
    equals), whatever came after it."""
    import torch

    from manip_env.learning import evaluation
    from manip_env.learning.rl import make_model, sb3_defaults

    env = gym.make("manip_env/PandaReach-v0")
    model = make_model("sac", env, sb3_defaults("sac"), seed=0)
    select = evaluation.BestOfEvaluations(env, every=10, episodes=2)
    states = []
    for rate in (0.5, 0.9, 0.9, 0.2):
        monkeypatch.setattr(evaluation, "evaluate", lambda *a, rate=rate, **k: rate)
        with torch.no_grad():
            for p in model.policy.parameters():
                p.add_(torch.randn_like(p))
        states.append({k: v.clone() for k, v in model.policy.state_dict().items()})
        select.evaluate_now(model)
    select.restore(model)
    assert select.best_rate == 0.9 and [r for _, r in select.curve] == [0.5, 0.9, 0.9, 0.2]
    assert all(torch.equal(v, states[1][k]) for k, v in model.policy.state_dict().items())
    with pytest.raises(ManipEnvError, match="episodes"):
        evaluation.BestOfEvaluations(env, every=10, episodes=0)


def test_sac_demos_saves_its_best_evaluated_policy(tmp_path, minari_path):
    """The selection curve starts at the behaviour-cloned policy (0 env steps) and ends after the
    last step; the saved model is the best of them, on seeds neither training nor evaluation use."""
    from manip_env.learning.evaluation import EVAL_SEED, SELECT_SEED
    from manip_env.learning.train import train

    log = train("sac_demos", "manip_env/PandaReach-v0", "ee_delta", seed=0, minutes=0.5, out=tmp_path / "sd",
                demos=2, bc_minutes=0.05, select_every=200, select_episodes=2, critic_warmup=50)
    sel = log["selection"]
    steps = [n for n, _ in sel["curve"]]
    assert steps[0] == 0 and steps[-1] == log["env_steps"] and len(steps) >= 3
    assert sel["best_success"] == max(r for _, r in sel["curve"])
    assert sel["seed"] == SELECT_SEED and abs(SELECT_SEED - EVAL_SEED) >= 10**6


def test_demo_sac_actor_waits_for_its_critic():
    """DemoSAC.actor_warmup: the actor's weights stay as behaviour cloning left them for the first
    gradient steps (the critic's move), then they learn."""
    import torch

    from manip_env.learning.qfilter import DemoSAC
    from manip_env.learning.rl import sb3_defaults

    env = gym.make("manip_env/PandaReach-v0")
    obs = {k: np.stack([env.reset(seed=s)[0][k] for s in range(16)]) for k in env.observation_space.spaces}
    hp = dict(sb3_defaults("sac"), learning_starts=60)  # HER samples after the first (50-step) episode
    model = DemoSAC(hp.pop("policy"), env, seed=0, **hp)
    model.set_demonstrations(obs, np.zeros((16, 3), np.float32), batch_size=16)
    model.actor_warmup = 30
    actor0 = [p.detach().clone() for p in model.actor.parameters()]
    critic0 = [p.detach().clone() for p in model.critic.parameters()]
    model.learn(80)  # 20 gradient steps
    assert all(torch.equal(a, b) for a, b in zip(actor0, model.actor.parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(critic0, model.critic.parameters()))
    model.learn(60, reset_num_timesteps=False)
    assert not all(torch.equal(a, b) for a, b in zip(actor0, model.actor.parameters()))


def test_one_episode_loop_for_evaluation_recording_and_rollouts():
    """manip_env.episodes.run_episode: the same seed and actions give the same episode, recorded
    whole (one observation more than actions), and evaluation refuses zero episodes."""
    from manip_env.episodes import run_episode
    from manip_env.errors import ManipEnvError
    from manip_env.learning.evaluation import evaluate

    env = gym.make("manip_env/PandaReach-v0")
    act = lambda obs: np.clip((obs["desired_goal"] - obs["observation"][:3]) / 0.05, -1, 1).astype(np.float32)  # noqa: E731
    a = run_episode(env, act, 3, record=True)
    b = run_episode(env, act, 3, record=True)
    assert a.steps == len(a.actions) == len(a.observations) - 1 == 50 and a.success
    np.testing.assert_array_equal(np.stack([o["observation"] for o in a.observations]),
                                  np.stack([o["observation"] for o in b.observations]))
    assert a.ret == b.ret == sum(a.rewards)
    assert evaluate(env, act, 3) == 1.0
    with pytest.raises(ManipEnvError, match="at least one"):
        evaluate(env, act, 0)


def test_every_method_is_one_registered_module():
    from manip_env.learning.methods import METHODS
    from manip_env.learning.settings import METHOD_NAMES, TrainSettings

    assert set(METHODS) == set(METHOD_NAMES)
    assert all(run.__module__.startswith("manip_env.learning.methods.") for run in METHODS.values())
    with pytest.raises(InvalidOptionError, match="method"):
        TrainSettings("ppo", "manip_env/PandaReach-v0")
    for bad, match in [({"actor_lr": 0.0}, "actor_lr 0.0"), ({"actor_lr": float("nan")}, "actor_lr nan"),
                       ({"bc_minutes": -1.0}, "bc_minutes -1.0"), ({"select_every": -5}, "select_every -5"),
                       ({"select_episodes": 0}, "select_episodes 0")]:
        with pytest.raises(ManipEnvError, match=match):
            TrainSettings("sac_demos", "manip_env/PandaReach-v0", **bad)


def test_dagger_mixture_executes_the_planners_action_with_probability_beta():
    """record_labelled's beta: at 1 the planner's actions run (the episode succeeds), at 0 the
    learner's (here: still, never); the labels are the planner's either way."""
    from manip_env.learning.methods.imitation import labelling_expert, record_labelled

    env = gym.make("manip_env/PandaReach-v0")
    expert = labelling_expert(env)
    still = lambda obs: np.zeros(3, np.float32)  # noqa: E731
    obs1, labels1, wins1 = record_labelled(env, still, expert, [0, 1], beta=1.0, rng=np.random.default_rng(0))
    obs0, labels0, wins0 = record_labelled(env, still, expert, [0, 1], beta=0.0)
    assert wins1 == 2 and wins0 == 0
    assert np.abs(labels0).max() > 0.1  # the planner's labels where the learner stood still


def test_a_model_saved_with_float64_observations_loads_on_the_float32_env(tmp_path):
    """Models saved before observations became float32 keep working (same shapes, other dtype)."""
    from gymnasium import spaces

    from manip_env.learning.rl import load_model, make_model, sb3_defaults

    env = gym.make("manip_env/PandaReach-v0")
    old = gym.wrappers.TransformObservation(env, lambda o: {k: v.astype(np.float64) for k, v in o.items()},
                                            spaces.Dict({k: spaces.Box(s.low.astype(np.float64), s.high.astype(np.float64),
                                                                       dtype=np.float64)
                                                         for k, s in env.observation_space.spaces.items()}))
    model = make_model("sac", old, dict(sb3_defaults("sac"), learning_starts=0, buffer_size=100), 0)
    model.save(tmp_path / "old.zip")
    loaded = load_model(tmp_path / "old.zip", gym.make("manip_env/PandaReach-v0"), "sac")
    obs, _ = gym.make("manip_env/PandaReach-v0").reset(seed=0)
    assert loaded.predict(obs, deterministic=True)[0].shape == (3,)
