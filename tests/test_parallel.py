import json
import os

import numpy as np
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


def test_a_journal_with_a_torn_last_line_reruns_that_item(tmp_path, capsys):
    """A writer killed mid-line leaves a torn last line: it is skipped (said once), its item runs
    again, and the journal stays readable for the next run."""
    journal = tmp_path / "j.jsonl"
    run_tasks(lambda i: {"item": i}, range(3), journal=journal, progress=False)
    text = journal.read_text()
    journal.write_text(text[:-12])  # the last record cut short, no newline
    calls = []
    out = run_tasks(lambda i: calls.append(i) or {"item": i}, range(3), journal=journal, progress=False)
    assert calls == [2] and [r["item"] for r in out] == [0, 1, 2]
    assert "skipped 1 unreadable line" in capsys.readouterr().out
    calls.clear()
    run_tasks(lambda i: calls.append(i) or {"item": i}, range(3), journal=journal, progress=False)
    assert calls == []  # every line readable again


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray cluster with 2 CPUs, shared by this module's tests (run_tasks joins it)."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def _summary(tmp_path, name, *extra):
    path = tmp_path / f"{name}.json"
    rollout.main(["--env", "manip_env/PandaReach-v0", "--episodes", "4", "--seed", "40", "--control-mode", "ee_delta",
                  "--summary", str(path), *extra])
    s = json.loads(path.read_text())
    return s, [tuple(e[k] for k in OUTCOME) for e in s["episodes_detail"]]


def test_rollout_summary_is_the_same_on_every_backend_and_worker_count(tmp_path, local_ray):
    one, episodes = _summary(tmp_path, "one")
    two, episodes_two = _summary(tmp_path, "two", "--workers", "2")
    ray_s, episodes_ray = _summary(tmp_path, "ray", "--workers", "2", "--backend", "ray")
    assert episodes == episodes_two == episodes_ray
    assert [e[0] for e in episodes] == list(range(40, 44))
    assert one["success_rate"] == two["success_rate"] == ray_s["success_rate"] == 1.0
    assert ray_s["backend"] == "ray" and ray_s["failed_seeds"] == [] and ray_s["startup_s"] > 0


def test_demonstrations_recorded_on_ray_equal_the_local_ones(tmp_path, monkeypatch, local_ray):
    """Bit for bit between fresh worker processes (recorded in this pytest process after other
    tests, some actions differed in their last float32 bit)."""
    pytest.importorskip("minari")
    import minari

    from manip_env.learning.demos import collect, episode_metadata, transitions

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    kw = dict(episodes=2, seed=9, control_mode="ee_delta", progress=False)
    collect("manip_env/PandaPickAndPlace-v0", out="test/local-v0", workers=2, **kw)  # fresh processes, as Ray's
    collect("manip_env/PandaPickAndPlace-v0", out="test/ray-v0", backend="ray", workers=2, **kw)
    a, b = (minari.load_dataset(f"test/{n}-v0") for n in ("local", "ray"))
    assert [m["seed"] for m in episode_metadata(b)] == [9, 10]
    ta, tb = transitions(a, successful_only=False), transitions(b, successful_only=False)
    np.testing.assert_array_equal(ta["actions"], tb["actions"])
    np.testing.assert_array_equal(ta["obs"]["observation"], tb["obs"]["observation"])


def _slow_square(item):
    import time

    time.sleep(0.5)
    return {"item": item, "square": item * item, "pid": os.getpid()}


def test_ray_cluster_that_loses_a_node_reports_every_item_once():
    """A head and two worker nodes (Ray's own multi-node harness on one machine); one worker node
    is removed while the items run: its items run again on the surviving nodes, each reported once,
    with the results a local run gives."""
    import threading
    import time
    from pathlib import Path

    ray = pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    if ray.is_initialized():
        ray.shutdown()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    doomed = cluster.add_node(num_cpus=1)
    cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    # the workers import this test module (the task) from a copy of its folder
    ray.init(address=cluster.address, include_dashboard=False, log_to_driver=False,
             runtime_env={"working_dir": str(Path(__file__).parent), "excludes": ["__pycache__"]})
    finished, out = [], []
    try:
        runner = threading.Thread(target=lambda: out.extend(run_tasks(
            _slow_square, range(16), backend="ray", workers=2, progress=False,
            on_result=lambda i, r: finished.append(i))))
        runner.start()
        deadline = time.time() + 120
        while len(finished) < 3 and time.time() < deadline:  # some items done, others running
            time.sleep(0.05)
        cluster.remove_node(doomed)
        cluster.add_node(num_cpus=1)  # a replacement joins, as on a cloud cluster
        runner.join(timeout=300)
    finally:
        ray.shutdown()
        cluster.shutdown()
    assert len(finished) == 16 and sorted(finished) == list(range(16))  # each reported once
    assert [r.get("square") for r in out] == [i * i for i in range(16)], [r for r in out if failed(r)]
