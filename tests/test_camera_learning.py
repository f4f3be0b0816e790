"""Camera policies taught by the planner: the encoder's parts, image demonstrations in Minari, the
planner labelling camera envs, and a tiny camera BC run that manip-rollout evaluates (results belong
to docs/learning.md)."""

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import manip_env  # noqa: F401
from manip_env.errors import ManipEnvError
from manip_env.learning.vision import SpatialSoftmax, random_shift
from manip_env.policies import PlannerPolicy

PNP = "manip_env/PandaPickAndPlace-v0"
ROLLOUT = str(Path(sys.executable).parent / "manip-rollout")  # the installed command, beside the interpreter
CAMERA = {"obs_mode": "rgb", "cameras": ("front", "wrist")}


@pytest.fixture
def minari_path(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path / "minari"


def test_spatial_softmax_finds_each_maps_peak():
    x = torch.full((2, 3, 16, 16), -50.0)
    peaks = [(0, 0), (15, 15), (4, 11)]  # (row, column) of each map's peak
    for c, (r, col) in enumerate(peaks):
        x[:, c, r, col] = 50.0
    out = SpatialSoftmax()(x)
    assert out.shape == (2, 6)
    expected = [[-1 + 2 * col / 15 for _, col in peaks] + [-1 + 2 * r / 15 for r, _ in peaks]]
    np.testing.assert_allclose(out.numpy(), np.repeat(expected, 2, 0), atol=1e-5)


def test_random_shift_translates_each_image_within_its_pad():
    torch.manual_seed(0)
    x = torch.zeros(8, 1, 20, 20)
    x[:, 0, 10, 10] = 1.0  # one bright pixel in the middle
    y = random_shift(x, 3)
    assert y.shape == x.shape
    moved = [tuple(int(v) - 10 for v in torch.nonzero(img[0])[0]) for img in y]
    assert all(abs(dr) <= 3 and abs(dc) <= 3 for dr, dc in moved) and len(set(moved)) > 1
    torch.testing.assert_close(random_shift(x, 0), x)


def test_image_demonstrations_round_trip_through_minari_compressed(minari_path):
    """Image demonstrations are Minari datasets whose uint8 images are stored compressed (lossy, a few
    grey levels on average): 0.4-0.65 MB per 100-step episode with two 84 px cameras (docs/learning.md),
    against 4.3 MB raw."""
    import minari

    from manip_env.learning.demos import collect, transitions

    collect(PNP, 2, seed=3, control_mode="ee_delta", out="test/pnp-rgb-v0", progress=False, **CAMERA)
    ds = minari.load_dataset("test/pnp-rgb-v0")
    ep = next(ds.iterate_episodes())
    assert ep.observations["front_rgb"].shape == (101, 84, 84, 3) and ep.observations["front_rgb"].dtype == np.uint8
    assert "observation" not in ep.observations  # the object's pose is not in what a camera policy reads
    env = gym.make(PNP, control_mode="ee_delta", observation="full", **CAMERA)
    obs, _ = env.reset(seed=3)
    for k in ("front_rgb", "wrist_rgb"):
        assert np.abs(obs[k].astype(int) - ep.observations[k][0]).mean() < 8
    np.testing.assert_array_equal(obs["proprio"], ep.observations["proprio"][0])
    size = sum(p.stat().st_size for p in (minari_path / "test/pnp-rgb-v0").rglob("*") if p.is_file())
    raw = 2 * 101 * 2 * 84 * 84 * 3
    assert size < raw / 3, (size, raw)
    assert transitions(ds)["obs"]["wrist_rgb"].shape == (200, 84, 84, 3)


def test_the_planner_acts_on_a_camera_env_as_on_the_state():
    """PlannerPolicy given a camera env's observation acts on the env's privileged state: the same
    actions as on the state env, step by step."""
    state = gym.make(PNP, control_mode="ee_delta", observation="full")
    camera = gym.make(PNP, control_mode="ee_delta", observation="full", **CAMERA)
    ps, pc = PlannerPolicy(state), PlannerPolicy(camera)
    (os_, _), (oc, _) = state.reset(seed=5), camera.reset(seed=5)
    ps.reset(seed=5)
    pc.reset(seed=5)
    for _ in range(40):
        a, b = ps(os_), pc(oc)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(pc.expert_action(oc), b)
        os_, *_ = state.step(a)
        oc, *_ = camera.step(b)


def test_a_camera_policy_trains_reads_no_object_pose_and_runs_only_with_its_cameras(tmp_path, minari_path):
    from manip_env.learning.train import load_policy, train

    out = tmp_path / "bc_rgb"
    train("bc", PNP, "ee_delta", seed=0, minutes=0.4, out=out, demos=2, env_kwargs=dict(CAMERA))
    env, act = load_policy(out / "model.zip")
    assert env.unwrapped.obs_mode == "rgb"
    obs, _ = env.reset(seed=0)
    a = act(obs)
    assert a.shape == (4,) and np.all(np.abs(a) <= 1.0)
    moved = dict(obs, achieved_goal=obs["achieved_goal"] + 0.3)  # HER's object position: never read
    np.testing.assert_array_equal(act(moved), a)
    brighter = dict(obs, front_rgb=np.clip(obs["front_rgb"].astype(int) + 60, 0, 255).astype(np.uint8))
    assert not np.array_equal(act(brighter), a)  # the images are read

    with pytest.raises(ManipEnvError, match="--obs-mode rgb --cameras front wrist --image-size 84"):
        load_policy(out / "model.zip", gym.make(PNP, control_mode="ee_delta"))
    with pytest.raises(ManipEnvError, match="cameras"):
        load_policy(out / "model.zip", gym.make(PNP, control_mode="ee_delta", obs_mode="rgb", cameras=("front",)))
    with pytest.raises(ManipEnvError, match="--method bc or dagger"):
        train("sac_demos", PNP, "ee_delta", seed=0, minutes=0.1, out=tmp_path / "x", env_kwargs=dict(CAMERA))

    run = subprocess.run([ROLLOUT, "--policy", str(out / "model.zip"), "--env", PNP, "--episodes", "1",
                          "--obs-mode", "rgb", "--cameras", "front", "wrist"], capture_output=True, text=True)
    assert run.returncode == 0 and "success" in run.stdout, run.stdout + run.stderr
    run = subprocess.run([ROLLOUT, "--policy", str(out / "model.zip"), "--env", PNP, "--episodes", "1"],
                         capture_output=True, text=True)
    assert run.returncode != 0 and "--obs-mode rgb" in run.stderr and "Traceback" not in run.stderr


def test_a_state_dataset_cannot_teach_a_camera_policy(tmp_path, minari_path):
    from manip_env.learning.demos import collect
    from manip_env.learning.train import train

    collect(PNP, 1, seed=3, control_mode="ee_delta", out="test/pnp-state-v0", progress=False)
    with pytest.raises(ManipEnvError, match="same --obs-mode"):
        train("bc", PNP, "ee_delta", seed=0, minutes=0.2, out=tmp_path / "m", dataset="test/pnp-state-v0",
              env_kwargs=dict(CAMERA))
