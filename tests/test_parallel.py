import json
import os

import pytest

from manip_env import rollout
from manip_env.errors import InvalidOptionError
from manip_env.parallel import failed, run_tasks

OUTCOME = ("seed", "success", "return", "steps", "final_distance", "failure")  # what timing does not change


def _square_or_die(item):
    if item == 3:
        os._exit(1)  # a worker killed under its task
    if item == 4:
        raise RuntimeError("bad item 4")
    return {"item": item, "square": item * item}


def test_local_pool_survives_a_dying_worker_and_resumes_from_its_journal(tmp_path):
    journal = tmp_path / "j.jsonl"
    out = run_tasks(_square_or_die, range(6), workers=2, journal=journal, progress=False)
    assert [r["square"] for r in out if not failed(r)] == [0, 1, 4, 25], out
    assert out[3] == {"item": 3, "error": "its worker process died while running it"}
    assert out[4] == {"item": 4, "error": "RuntimeError: bad item 4"}
    calls = []
    again = run_tasks(lambda i: calls.append(i) or {"item": i, "square": -1}, range(6), journal=journal,
                      progress=False)
    assert calls == [3, 4]  # only the failed items run again
    assert [r["square"] for r in again] == [0, 1, 4, -1, -1, 25]
    with pytest.raises(InvalidOptionError, match="backend"):
        run_tasks(_square_or_die, [1], backend="slurm")


def _summary(tmp_path, name, *extra):
    path = tmp_path / f"{name}.json"
    rollout.main(["--env", "manip_env/PandaReach-v0", "--episodes", "4", "--seed", "40", "--control-mode", "ee_delta",
                  "--summary", str(path), *extra])
    s = json.loads(path.read_text())
    return s, [tuple(e[k] for k in OUTCOME) for e in s["episodes_detail"]]


def test_rollout_summary_is_the_same_on_every_backend_and_worker_count(tmp_path):
    pytest.importorskip("ray")
    one, episodes = _summary(tmp_path, "one")
    two, episodes_two = _summary(tmp_path, "two", "--workers", "2")
    ray_s, episodes_ray = _summary(tmp_path, "ray", "--workers", "2", "--backend", "ray")
    assert episodes == episodes_two == episodes_ray
    assert [e[0] for e in episodes] == list(range(40, 44))
    assert one["success_rate"] == two["success_rate"] == ray_s["success_rate"] == 1.0
    assert ray_s["backend"] == "ray" and ray_s["failed_seeds"] == [] and ray_s["startup_s"] > 0
