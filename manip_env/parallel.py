"""Run independent tasks (episodes, dataset episodes, benchmark rows) on local processes or a Ray cluster.

``run_tasks(task, items, setup=..., backend="local" | "ray")`` calls ``setup(*setup_args)`` once
in each worker process, then ``task(item)`` for every item, and returns the results in the order
of ``items`` whichever worker finished first, so a summary built from them is the same for every
backend and worker count. A task that raises, or a worker that dies under it, does not stop the
others: its result is ``{"item": item, "error": "why"}``. With ``journal`` (a JSONL file) each
result is appended as it arrives, and a rerun with the same journal loads the items finished
without error instead of running them again.

On Ray, each worker is an actor holding its env and policy; what travels to it is the setup
arguments once and one item (an int seed) per task; what comes back is the task's result (a
small dict for an episode; the episode's arrays for demonstrations). ``address`` (or
``RAY_ADDRESS``) joins an existing cluster; without it a local one with ``workers`` CPUs starts.
An actor that dies with its node restarts on a surviving one, and the item it held runs again
(up to ``RAY_RETRIES`` times): every item is reported once, with the result a local run gives.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterable

from manip_env.errors import InvalidOptionError, ManipEnvError, check_choice

BACKENDS = ("local", "ray")


def _init_worker(setup: Callable | None, setup_args: tuple) -> None:
    if setup is not None:
        setup(*setup_args)


def _error(item: Any, why: str) -> dict:
    return {"item": item, "error": why}


def failed(result: Any) -> bool:
    """Whether a result of ``run_tasks`` is a failure record."""
    return isinstance(result, dict) and "error" in result and set(result) == {"item", "error"}


def run_tasks(task: Callable[[Any], Any], items: Iterable, *, setup: Callable | None = None, setup_args: tuple = (),
              backend: str = "local", workers: int = 1, address: str | None = None, journal: Path | None = None,
              progress: bool = True, desc: str = "tasks", timings: dict | None = None,
              on_result: Callable[[int, Any], None] | None = None, fresh_workers: bool = False) -> list[Any]:
    """``task(item)`` for every item (see the module doc); ``task`` and ``setup`` must be module-level
    functions (they are pickled by name). ``timings`` (a dict) receives ``startup_s`` (starting the
    workers: processes, a Ray cluster, their setup), ``run_s`` and ``reruns`` (items run again
    because their Ray worker was lost); ``on_result(index, result)`` is
    called as each result arrives; ``fresh_workers``: every task in a new process (local backend
    with several workers: long tasks that must not inherit each other's state, such as training runs)."""
    from tqdm import tqdm

    check_choice("backend", backend, BACKENDS)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InvalidOptionError("workers", workers, "a positive integer")
    items = list(items)
    done: dict[int, Any] = {}
    keys = [json.dumps(item, sort_keys=True, default=str) for item in items]
    if journal is not None and Path(journal).exists():
        logged, kept, torn = {}, [], 0
        for line in Path(journal).read_text().splitlines():
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                logged[rec["key"]] = rec["result"]
                kept.append(line)
            except (json.JSONDecodeError, KeyError, TypeError):  # a line cut by a killed writer
                torn += 1
        if torn:  # rewrite it whole, so that the next record does not land on the torn line
            tmp = Path(journal).with_suffix(".tmp")
            tmp.write_text("".join(f"{line}\n" for line in kept))
            os.replace(tmp, journal)
            print(f"journal {journal}: skipped {torn} unreadable line{'s' if torn > 1 else ''} (a write cut "
                  f"short); {'their items run' if torn > 1 else 'its item runs'} again")
        done = {i: logged[k] for i, k in enumerate(keys) if k in logged and not failed(logged[k])}
    todo = [i for i in range(len(items)) if i not in done]
    address = address or os.environ.get("RAY_ADDRESS")
    if backend == "ray" and address:
        check_reachable(address)  # before the progress bar: one clean line
    bar = tqdm(total=len(items), initial=len(done), desc=desc, unit="task", disable=not progress or not items)

    def record(i: int, result: Any) -> None:
        done[i] = result
        bar.update()
        if on_result is not None:
            on_result(i, result)
        if journal is not None:
            Path(journal).parent.mkdir(parents=True, exist_ok=True)
            with Path(journal).open("a") as fh:
                fh.write(json.dumps({"key": keys[i], "result": result}, default=str) + "\n")

    t0 = time.perf_counter()
    if todo:
        jobs = [(i, items[i]) for i in todo]
        if backend == "local":
            stamps = _run_local(task, jobs, setup, setup_args, workers, record, fresh_workers)
        else:
            stamps = _run_ray(task, jobs, setup, setup_args, workers, address, record)
    else:
        stamps = {"startup_s": 0.0}
    bar.close()
    if timings is not None:
        timings.update(startup_s=stamps["startup_s"], run_s=time.perf_counter() - t0 - stamps["startup_s"],
                       reruns=stamps.get("reruns", 0))
    return [done[i] for i in range(len(items))]


def _run_local(task, jobs, setup, setup_args, workers, record, fresh_workers) -> dict:
    t0 = time.perf_counter()
    if workers == 1:
        _init_worker(setup, setup_args)
        startup = time.perf_counter() - t0
        for i, item in jobs:
            try:
                record(i, task(item))
            except Exception as e:  # noqa: BLE001  (reported per item, the others go on)
                record(i, _error(item, f"{type(e).__name__}: {e}"))
        return {"startup_s": startup}
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    queue = list(jobs)

    def pool_of(n: int) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(n, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                                   initargs=(setup, setup_args), max_tasks_per_child=1 if fresh_workers else None)

    def collect(f, i, item) -> bool:
        """Record a finished future's result; False when its pool broke under it."""
        try:
            record(i, f.result())
        except BrokenProcessPool:
            return False
        except Exception as e:  # noqa: BLE001
            record(i, _error(item, f"{type(e).__name__}: {e}"))
        return True

    while queue:
        suspects = []  # running when a worker died: each runs again alone, so the one that kills its worker is known
        pool = pool_of(workers)
        running: dict = {}
        try:
            while (queue or running) and not (suspects and not running):
                while queue and len(running) < workers and not suspects:
                    i, item = queue.pop(0)
                    running[pool.submit(task, item)] = (i, item)
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for f in finished:
                    i, item = running.pop(f)
                    if not collect(f, i, item):
                        suspects.append((i, item))
        finally:
            pool.shutdown(wait=not suspects, cancel_futures=True)
        for i, item in suspects:
            alone = pool_of(1)
            try:
                if not collect(alone.submit(task, item), i, item):
                    record(i, _error(item, "its worker process died while running it"))
            finally:
                alone.shutdown(wait=False, cancel_futures=True)
    return {"startup_s": 0.0}  # the processes start while the first tasks are queued: not apart


RAY_RETRIES = 2  # an item whose Ray worker dies (a lost node) runs again this often before it is reported failed


RAY_RETRIES = 2  # an item whose Ray worker dies (a lost node) runs again this often before it is reported failed


def _restarted(ray, actor, actors: list, worker_class, timeout: float = 120.0):
    """``actor`` once Ray has restarted it (its node lost, or the process killed), or a new worker
    in its place (in ``actors`` too) when it does not come back within ``timeout`` seconds."""
    try:
        ray.get(actor.ready.remote(), timeout=timeout)
        return actor
    except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError):
        new = worker_class.remote()
        ray.get(new.ready.remote(), timeout=timeout)
        actors[actors.index(actor)] = new
        return new


def check_reachable(address: str, timeout: float = 10.0) -> None:
    """Refuse, within ``timeout`` seconds, a cluster address where nothing listens (``ray.init``
    itself retries for minutes); 'auto' and 'local' are Ray's own lookups and pass."""
    import socket

    if address in ("auto", "local"):
        return
    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise InvalidOptionError("address", address, "HOST:PORT of a Ray cluster's head (or ray://HOST:PORT, auto)")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as e:
        raise ManipEnvError(f"no Ray cluster answers at --address {address} ({e}); start one with "
                            f"`ray start --head`, or leave --address out for a local one") from None


def _run_ray(task, jobs, setup, setup_args, workers, address, record) -> dict:
    try:
        import ray
    except ImportError as e:
        raise InvalidOptionError("backend", "ray", "'local' (Ray is not installed: pip install 'panda-manip[dist]')") \
            from e
    t0 = time.perf_counter()
    started_here = not ray.is_initialized()
    if started_here:
        if address:  # an existing cluster (run_tasks checked that it answers): ship this code
            # (its nodes need the dependencies installed)
            import planners

            code = [str(Path(__file__).resolve().parent), str(Path(planners.__file__).parent)]  # manip_env, planners
            kwargs: dict[str, Any] = {"address": address, "runtime_env": {
                "py_modules": code, "excludes": ["__pycache__"]}}  # numba compiles its kernels per node
        else:
            kwargs = {"num_cpus": workers}
        ray.init(**kwargs, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)

    @ray.remote(num_cpus=1, max_restarts=0)
    class Worker:
        def __init__(self) -> None:
            _init_worker(setup, setup_args)

        def ready(self) -> bool:
            return True

        def run(self, item):
            return task(item)

    actors = [Worker.remote() for _ in range(min(workers, len(jobs)))]
    ray.get([a.ready.remote() for a in actors])
    startup = time.perf_counter() - t0
    queue = list(jobs)
    running: dict = {}  # task ref -> (index, item, actor)
    starting: dict = {}  # ready() ref of a replacement worker -> the worker
    idle = list(actors)
    lost: dict[int, int] = {}  # item index -> how often its worker died under it
    try:
        while queue or running:
            while queue and idle:
                actor = idle.pop()
                i, item = queue.pop(0)
                running[actor.run.remote(item)] = (i, item, actor)
            if not running and not starting:  # every worker gone and none coming: report the rest
                for i, item in queue:
                    record(i, _error(item, "no Ray worker left to run it"))
                break
            ready, _ = ray.wait(list(running) + list(starting), num_returns=1)
            for ref in ready:
                if ref in starting:  # a replacement worker is up (or failed to start)
                    new = starting.pop(ref)
                    try:
                        ray.get(ref)
                        idle.append(new)
                    except ray.exceptions.RayError:
                        actors.remove(new)
                    continue
                i, item, actor = running.pop(ref)
                try:
                    record(i, ray.get(ref))
                    idle.append(actor)
                except ray.exceptions.RayActorError as e:
                    # its node was lost or its process killed: the surviving workers go on, a
                    # replacement starts wherever the cluster has room, and the item runs again
                    actors.remove(actor)
                    new = Worker.remote()
                    actors.append(new)
                    starting[new.ready.remote()] = new
                    lost[i] = lost.get(i, 0) + 1
                    if lost[i] <= RAY_RETRIES:
                        queue.insert(0, (i, item))
                        print(f"a Ray worker was lost while it ran item {item!r} ({str(e).splitlines()[0][:120]}): "
                              f"the item runs again, a replacement worker starts", file=sys.stderr, flush=True)
                    else:
                        record(i, _error(item, f"its Ray worker died {lost[i]} times: {str(e).splitlines()[0]}"))
                except ray.exceptions.RayTaskError as e:
                    cause = e.cause if getattr(e, "cause", None) is not None else e
                    record(i, _error(item, f"{type(cause).__name__}: {cause}"))
                    idle.append(actor)
    finally:
        for a in actors:
            ray.kill(a)
        if started_here:
            ray.shutdown()
    return {"startup_s": startup, "reruns": sum(lost.values())}
