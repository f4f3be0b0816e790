"""The installed commands refuse bad input up front: one line naming the argument on stderr, exit
status 2, no traceback (MANIP_DEBUG=1 shows it instead)."""

import pytest

from manip_env import rollout
from manip_env.learning import bench, demos, train


@pytest.mark.parametrize("main, argv, says", [
    (rollout.main, ["--seed", "-1"], "--seed"),
    (rollout.main, ["--seed", str(2**70)], "--seed"),
    (rollout.main, ["--episodes", "0"], "--episodes"),
    (rollout.main, ["--pose-bias", "nan", "0"], "--pose-bias"),
    (rollout.main, ["--policy", "no/such/model.zip", "--episodes", "1"], "no such file"),
    (rollout.main, ["--option", "n_objects"], "KEY=VALUE"),
    (rollout.main, ["--option", "object_shape=cylinder"], "use --object-shape cylinder"),
    (train.main, ["--method", "bc", "--env", "manip_env/PandaPick-v0", "--out", "x", "--option",
                  "control_mode=joint_pos"], "use --control-mode joint_pos"),
    (train.main, ["--method", "bc", "--env", "manip_env/PandaPick-v0", "--out", "x", "--minutes", "0"], "--minutes"),
    (train.main, ["--method", "bc", "--env", "manip_env/PandaPick-v0", "--out", "x", "--minutes", "nan"], "--minutes"),
    (demos.main, ["--env", "manip_env/PandaPick-v0", "--episodes", "-5"], "--episodes"),
    (demos.main, ["--env", "manip_env/PandaPick-v0", "--workers", "0"], "--workers"),
    (bench.main, ["--suite", "reach", "--methods", "bogus"], "no row of suite"),
    (rollout.main, ["--video-episodes", "0"], "--video-episodes"),
    (rollout.main, ["--summary", f"{__file__}/summary.json"], "is a file, not a folder"),
    (demos.main, ["--env", "manip_env/PandaReach-v0", "--journal", __file__], "--journal"),
    (rollout.main, ["--backend", "ray", "--address", "127.0.0.1:9", "--episodes", "1"], "no Ray cluster answers"),
    (demos.main, ["--env", "manip_env/PandaReach-v0", "--out", "a b c"], "not a Minari dataset id"),
    (train.main, ["--method", "bc", "--env", "manip_env/PandaReach-v0", "--out", "x", "--dataset", "no/such-v0"],
     "not a local Minari dataset"),
])
def test_bad_arguments_fail_with_one_line(main, argv, says, capsys, monkeypatch):
    monkeypatch.delenv("MANIP_DEBUG", raising=False)
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert says in err[-1] and not any("Traceback" in line for line in err)


def test_files_that_are_not_models_or_folders(tmp_path, capsys):
    text = tmp_path / "model.zip"
    text.write_text("not a zip")
    with pytest.raises(SystemExit) as exc:
        rollout.main(["--policy", str(text), "--episodes", "1"])
    assert exc.value.code == 2 and "is not an SB3 model" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        train.main(["--method", "bc", "--env", "manip_env/PandaPick-v0", "--out", str(text), "--minutes", "1"])
    assert exc.value.code == 2 and "is a file" in capsys.readouterr().err


def test_debug_shows_the_traceback(monkeypatch):
    from manip_env.errors import ManipEnvError

    monkeypatch.setenv("MANIP_DEBUG", "1")
    with pytest.raises(ManipEnvError, match="no such file"):
        rollout.main(["--policy", "no/such/model.zip", "--episodes", "1"])


def test_video_episodes_are_captioned_and_end_on_their_outcome():
    import numpy as np

    frames = [np.zeros((60, 80, 3), np.uint8)] * 3
    ok = rollout.captioned(frames, {"seed": 7, "success": True, "failure": None}, 0, 2, fps=5)
    bad = rollout.captioned(frames, {"seed": 8, "success": False, "failure": "no plan"}, 1, 2, fps=5)
    assert len(ok) == len(bad) == 3 + 5  # the outcome held for a second
    assert ok[0][:22].any() and not ok[0][30:].any()  # a band on top, the picture below untouched
    assert ok[-1][2, 2, 1] > ok[-1][2, 2, 0] and bad[-1][2, 2, 0] > bad[-1][2, 2, 1]  # green, red
    assert rollout.captioned([], {"seed": 9, "success": True, "failure": None}, 0, 1, fps=5) == []
